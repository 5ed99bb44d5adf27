"""Run the harness's tasks as Ray tasks: `--backend ray`, on a local Ray or on a cluster (`--address`).

Each task is one Ray task with one CPU (`num_cpus=1`); it trains on one torch thread as the local workers do,
stores its result under its own key in the stage cache and returns it, so the results are those of the
local backend for the same profile and seeds. On a cluster the output folder (which holds the stage cache)
and the dataset cache (`F1RACE_CACHE_DIR`) must be on storage every node sees, and every node needs the
project installed in the same Python environment, as for any Ray job that imports local packages.

Ray is an optional extra (`pip install -e ".[ray]"`); this module imports it only when a run asks for it.
"""

from __future__ import annotations

import importlib
import os
from collections.abc import Callable, Sequence
from pathlib import Path

from tqdm.auto import tqdm

from benchmarks.cache import CACHE_ENV
from benchmarks.run.executor import TaskError, task_label

INSTALL_HINT = 'the Ray backend needs Ray: pip install -e ".[ray]"'


def import_ray():
    """The `ray` module, or an ImportError that says how to install it."""
    try:
        return importlib.import_module("ray")
    except ImportError as error:
        raise ImportError(INSTALL_HINT) from error


def _run_one(fn: Callable, task, cache: Path, imports: Sequence[str], dataset_cache: str | None):
    """The body of one Ray task: the driver's dataset cache folder, the plug-in imports, then the task itself
    (no per-task progress bar)."""
    if dataset_cache is None:
        os.environ.pop(CACHE_ENV, None)
    else:
        os.environ[CACHE_ENV] = dataset_cache
    for name in imports:
        importlib.import_module(name)
    return fn(task, cache, None)


def run_tasks_on_ray(
    fn: Callable,
    tasks: Sequence,
    cache: Path,
    address: str | None = None,
    imports: Sequence[str] = (),
    desc: str = "tasks",
    progress: bool = True,
) -> list:
    """`[fn(task, cache, None) for task in tasks]`, each as a Ray task with one CPU, with an overall bar.

    Joins the Ray cluster at `address` (``"auto"`` finds a running one), or starts a local Ray with every CPU
    when `address` is None and Ray is not initialised yet (a test may call `ray.init(num_cpus=2)` first).
    A failed task cancels the others and raises `TaskError` naming it; finished tasks stay cached.
    """
    ray = import_ray()
    tasks = list(tasks)
    if not tasks:
        return []
    if not ray.is_initialized():
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
    # a task whose worker or node dies is retried (it resumes from its checkpoints); one that raises is not
    remote = ray.remote(num_cpus=1, max_retries=2, retry_exceptions=False)(_run_one)
    cache = Path(cache).resolve()
    dataset_cache = os.environ.get(CACHE_ENV)  # where the driver generated the datasets: the tasks read them
    refs = [remote.remote(fn, task, cache, tuple(imports), dataset_cache) for task in tasks]
    index = {ref: i for i, ref in enumerate(refs)}
    results: list = [None] * len(tasks)
    pending = list(refs)
    with tqdm(total=len(tasks), desc=desc, unit="task", disable=not progress, mininterval=2.0) as bar:
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                i = index[ref]
                try:
                    results[i] = ray.get(ref)
                except Exception as error:
                    for other in pending:
                        ray.cancel(other)
                    cause = getattr(error, "cause", None) or error
                    raise TaskError(
                        f"task {task_label(tasks[i])} failed on Ray: {type(cause).__name__}: {cause}"
                    ) from error
                bar.set_postfix_str(task_label(tasks[i]))
                bar.update()
    return results
