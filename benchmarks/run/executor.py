"""Run the harness's tasks: in this process (`jobs=1`) or in up to `jobs` worker processes.

Workers are started with "spawn" (no state forked from the parent), import the modules named in `imports`
(plug-ins that call `predictors.register`) and each takes a row for its progress bars. Every task runs on
one torch thread and stores its result under its own key, so the results do not depend on `jobs` or on the
order in which tasks finish, and an interrupted run resumes from the tasks that completed.
"""

from __future__ import annotations

import importlib
import multiprocessing
import os
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path

from tqdm.auto import tqdm

_position = None  # this worker's progress-bar row


def _init_worker(imports: Sequence[str], counter) -> None:
    global _position
    threading.Thread(target=_exit_with_parent, args=(os.getppid(),), daemon=True).start()
    for name in imports:
        importlib.import_module(name)
    with counter.get_lock():
        counter.value += 1
        _position = counter.value


def _exit_with_parent(parent: int) -> None:
    """End this worker when the run that started it is gone (killed, not only interrupted): a training
    must not go on, orphaned, for minutes. What the worker finished stays cached."""
    while os.getppid() == parent:
        time.sleep(1.0)
    os._exit(1)


def _call(fn: Callable, task, cache: Path):
    return fn(task, cache, _position)


class TaskError(RuntimeError):
    """A task of the harness failed; the message names it. Finished tasks stay cached."""


def run_tasks(
    fn: Callable,
    tasks: Sequence,
    cache: Path,
    jobs: int = 1,
    imports: Sequence[str] = (),
    desc: str = "tasks",
    progress: bool = True,
) -> list:
    """`[fn(task, cache, position) for task in tasks]`, in parallel when `jobs` > 1, with an overall bar."""
    tasks = list(tasks)
    results: list = [None] * len(tasks)
    bar = tqdm(total=len(tasks), desc=desc, unit="task", position=0, disable=not progress, mininterval=2.0)
    try:
        if jobs <= 1 or len(tasks) <= 1:
            for i, task in enumerate(tasks):
                bar.set_postfix_str(task_label(task))
                results[i] = _guarded(fn, task, cache, 1)
                bar.update()
            return results
        context = multiprocessing.get_context("spawn")
        counter = context.Value("i", 0)
        with ProcessPoolExecutor(
            max_workers=jobs, mp_context=context, initializer=_init_worker, initargs=(tuple(imports), counter)
        ) as pool:
            futures = {pool.submit(_call, fn, task, cache): i for i, task in enumerate(tasks)}
            pending = set(futures)
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    i = futures[future]
                    error = future.exception()
                    if error is not None:
                        for other in pending:
                            other.cancel()
                        raise TaskError(
                            f"task {task_label(tasks[i])} failed: {type(error).__name__}: {error}"
                        ) from error
                    results[i] = future.result()
                    bar.set_postfix_str(task_label(tasks[i]))
                    bar.update()
        return results
    finally:
        bar.close()


def _guarded(fn: Callable, task, cache: Path, position: int):
    try:
        return fn(task, cache, position)
    except (KeyboardInterrupt, TaskError):
        raise
    except Exception as error:
        raise TaskError(f"task {task_label(task)} failed: {type(error).__name__}: {error}") from error


def task_label(task) -> str:
    """The name of a task in progress bars and errors."""
    return getattr(task, "label", None) or getattr(getattr(task, "entry", None), "label", str(task))
