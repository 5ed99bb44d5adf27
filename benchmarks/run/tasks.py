"""The harness's units of work, run in worker processes: train + evaluate one entry, and calibrate regions.

`train_eval(task, cache)` trains a predictor on its split (resuming from its checkpoints when a run was
interrupted), saves it, reloads it, predicts every test set under every noise seed and stores per-sample
metrics. `conformal(task, cache)` calibrates conformal regions around a trained predictor and measures them.
Both read what an earlier run stored under the same key instead of recomputing it (`benchmarks.run.store`),
and both run on one torch thread, so results do not depend on how many run at once.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from benchmarks.metrics import trajectory_metrics
from benchmarks.run.plan import SPLITS, Entry, Task, digest, split_indices
from benchmarks.run.store import read_arrays, read_json, write_arrays, write_json
from predictors.base import HORIZON
from predictors.conformal import (
    DIMS,
    ConformalRegions,
    Trajectories,
    UnboundedRegionWarning,
    level_divisor,
    min_calibration_size,
)
from predictors.tensor_ops import torch_threads

METRICS = ("ade", "fde", "iou", "heading", "miss")
STEP_METRICS = ("error_step", "iou_step")


def train_folder(cache: Path, task: Task) -> Path:
    return Path(cache) / "train" / task.train_key()


def trained(task: Task, cache: Path, ds=None, parts=None, position: int | None = None):
    """(predictor, training record): trained now (resuming its checkpoints) or loaded from the cache."""
    folder = train_folder(cache, task)
    key = task.train_key()
    record = read_json(folder / "done.json")
    if record is None or record.get("key") != key:
        if ds is None:
            ds = task.load_data()
            parts = split_indices(ds, task.split, task.test_tracks)
        train, val = ds.subset(parts["train"]), ds.subset(parts["val"])
        predictor = task.entry.make()
        fit_kw = {"seed": task.seed, "checkpoint_dir": folder / "checkpoints", "progress": False}
        if task.epochs is not None:
            fit_kw["epochs"] = task.epochs
        total = task.epochs or _epochs_of(predictor)
        bar = tqdm(
            total=total,
            desc=f"train {task.label}",
            unit="epoch",
            position=position,
            leave=False,
            disable=None,
            mininterval=1.0,
        )

        def advance(epoch, log):
            bar.n = epoch + 1
            bar.refresh()

        t0 = time.perf_counter()
        log = predictor.fit(train, val, callback=advance, **fit_kw)
        bar.close()
        predictor.save(folder / "model")
        learned = len(log) > 0
        record = {
            "key": key,
            "task": task.train_identity(),
            "learned": learned,
            "seconds": time.perf_counter() - t0,
            "n_parameters": int(getattr(predictor, "n_parameters", 0)),
            "n_train": len(train),
            "n_val": len(val),
            "log": log.to_dict() if hasattr(log, "to_dict") else {},
        }
        write_json(folder / "done.json", record)
    predictor = task.entry.make()
    predictor.load(folder / "model")  # evaluate what was saved, whether trained now or earlier
    return predictor, record


def _epochs_of(predictor) -> int | None:
    config = getattr(predictor, "train_config", None)
    return getattr(config(), "epochs", None) if callable(config) else None


def train_eval(task: Task, cache: Path, position: int | None = None) -> dict:
    """Train (or load) the task's predictor and score it on every test set of its split at every noise seed.

    Returns a summary: keys of both stages, whether the predictor learns, its training record's figures.
    """
    with torch_threads(1):
        ds = task.load_data()
        parts = split_indices(ds, task.split, task.test_tracks)
        predictor, record = trained(task, cache, ds, parts, position)
        path = Path(cache) / "eval" / f"{task.eval_key()}.npz"
        meta = {"key": task.eval_key(), "train_key": task.train_key()}
        if read_arrays(path, meta) is None:
            write_arrays(path, evaluate(predictor, ds, parts, task), meta)
    return {
        "train_key": task.train_key(),
        "eval_key": task.eval_key(),
        "learned": record["learned"],
        "seconds": record["seconds"],
        "n_parameters": record["n_parameters"],
        "n_train": record["n_train"],
    }


def evaluate(predictor, ds, parts: dict[str, np.ndarray], task: Task) -> dict[str, np.ndarray]:
    """Per-sample metrics `<test>.<metric>` (noise seeds, N) and per-step means `<test>.<step metric>` (noise
    seeds, T), plus each test sample's `sample_id`, `trace` and `window`."""
    arrays: dict[str, np.ndarray] = {}
    for test in SPLITS[task.split].tests:
        sub = ds.subset(parts[test])
        rows = {name: [] for name in METRICS + STEP_METRICS}
        for seed in task.noise_seeds:
            prediction = predictor.predict(sub.history_noisy(seed), sub.context)
            m = trajectory_metrics(prediction, sub.future, miss_threshold=task.miss_threshold)
            for name in rows:
                rows[name].append(np.asarray(getattr(m, name), dtype=np.float64))
        for name, values in rows.items():
            arrays[f"{test}.{name}"] = np.stack(values)
        for name in ("sample_id", "trace", "window"):
            arrays[f"{test}.{name}"] = np.asarray(sub.meta[name], dtype=np.int64)
    return arrays


def load_eval(task: Task, cache: Path) -> dict[str, np.ndarray]:
    """The stored metrics of a finished task (KeyError if the task has not run)."""
    path = Path(cache) / "eval" / f"{task.eval_key()}.npz"
    arrays = read_arrays(path, {"key": task.eval_key(), "train_key": task.train_key()})
    if arrays is None:
        raise KeyError(f"no stored metrics for {task.label} ({path})")
    return arrays


def load_record(task: Task, cache: Path) -> dict:
    record = read_json(train_folder(cache, task) / "done.json")
    if record is None:
        raise KeyError(f"no training record for {task.label}")
    return record


# --- conformal regions -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ConformalTask:
    """Regions around one entry: calibrated on the validation windows of its "ood_line" model (center, left
    and right lines) and measured on those lines' test windows ("id") and on the race line ("ood"); and
    calibrated and measured on the "id" split model (every line: "all_lines", the paper's setting)."""

    entry: Entry
    id_task: Task
    ood_task: Task
    kinds: tuple[str, ...] = ("rectangle", "frenet", "circle")
    levels: tuple[str, ...] = ("single", "multi", "joint")
    delta: float = 0.05
    fit_fraction: float = 0.4
    noise_seed: int = 0
    aci_gamma: float = 0.005
    aci_delay: int = 6  # windows: 60 steps at stride 10
    n_examples: int = 3

    @property
    def label(self) -> str:
        return f"regions {self.entry.label}"

    def key(self) -> str:
        return digest(
            {
                "id": self.id_task.train_key(),
                "ood": self.ood_task.train_key(),
                "config": {k: v for k, v in asdict(self).items() if k not in ("entry", "id_task", "ood_task")},
                "code": self.id_task.code,
            }
        )


def conformal(task: ConformalTask, cache: Path, position: int | None = None) -> dict:
    """Coverage and size of every region kind and level, ACI on the race-line stream, and example regions."""
    path = Path(cache) / "conformal" / f"{task.key()}.json"
    stored = read_json(path)
    if (
        stored is not None
        and stored.get("key") == task.key()
        and read_arrays(examples_path(cache, task), {"key": task.key()}) is not None
    ):
        return stored
    with torch_threads(1), warnings.catch_warnings():
        warnings.simplefilter("ignore", UnboundedRegionWarning)  # reported in the tables instead
        out = {"key": task.key(), "entry": task.entry.label, "coverage": {}, "aci": {}}
        track = None
        for setting, model_task, tests in (
            ("all_lines", task.id_task, {"all_lines": "test"}),
            ("ood_line", task.ood_task, {"id": "test_id", "ood": "test_ood"}),
        ):
            ds = model_task.load_data()
            track = model_task.data.tracks[0].load()
            parts = split_indices(ds, model_task.split, model_task.test_tracks)
            predictor, _ = trained(model_task, cache, ds, parts, position)
            val = _trajectories(predictor, ds, parts["val"], task.noise_seed)
            tested = {
                name: _trajectories(predictor, ds, parts[split], task.noise_seed) for name, split in tests.items()
            }
            levels = dict.fromkeys([*task.levels, "single", "joint"])  # the ACI and the figure need these two
            calibrated = {
                (kind, level): _calibrate(task, val, track, kind, level) for kind in task.kinds for level in levels
            }
            for kind in task.kinds:
                for level in task.levels:
                    regions = calibrated[kind, level]
                    cell = out["coverage"].setdefault(kind, {}).setdefault(level, {})
                    for name, traj in tested.items():
                        cell[name] = {
                            **_report(regions.evaluate(None, traj)),
                            "fit_fraction": fit_fraction_for(task, kind, level, len(val)),
                        }
                if setting == "ood_line":
                    joint = calibrated[kind, "joint"]
                    run = joint.adaptive(gamma=task.aci_gamma).run(
                        _in_time_order(tested["ood"], ds, parts["test_ood"]), delay=task.aci_delay
                    )
                    out["aci"][kind] = {
                        "static_coverage": 1.0 - float(np.mean(run.static_errors)),
                        "aci_coverage": 1.0 - run.mean_error,
                        "bound": run.bound,
                        "within_bound": bool(abs(run.mean_error - run.alpha) <= run.bound),
                        "unbounded_fraction": float(np.mean(run.unbounded)),
                        "gamma": task.aci_gamma,
                        "delay": task.aci_delay,
                        "n": len(run.errors),
                    }
            if setting == "all_lines":
                examples = _examples(
                    predictor, ds, parts["test"], task, {k: calibrated[k, "single"] for k in task.kinds}
                )
        out["track"] = track.name
        write_arrays(examples_path(cache, task), examples, {"key": task.key()})
        write_json(path, out)
    return out


def _calibrate(task: ConformalTask, val: Trajectories, track, kind: str, level: str) -> ConformalRegions:
    """Regions of (kind, level) calibrated on the validation trajectories `val`."""
    fraction = fit_fraction_for(task, kind, level, len(val))
    return ConformalRegions.calibrate(
        None, val, kind=kind, level=level, delta=task.delta, track=track, fit_fraction=fraction, seed=0
    )


def fit_fraction_for(task: ConformalTask, kind: str, level: str, n_val: int) -> float:
    """The task's fitting share, lowered where the level needs more calibration windows than it leaves (the
    "multi" level's union bound over 60 steps and 2 dimensions needs 2,399 at delta 0.05): the calibration part
    then keeps 10% more than the minimum, while the fitting part keeps at least 10% of the windows."""
    needed = min_calibration_size(task.delta / level_divisor(level, len(DIMS[kind]), HORIZON))
    room = 1.0 - 1.1 * needed / n_val
    return float(min(task.fit_fraction, max(room, 0.1)))


def examples_path(cache: Path, task: ConformalTask) -> Path:
    return Path(cache) / "conformal" / f"{task.key()}.examples.npz"


def _trajectories(predictor, ds, index: np.ndarray, noise_seed: int) -> Trajectories:
    return Trajectories.from_data(predictor, ds.subset(index).noisy(noise_seed))


def _in_time_order(traj: Trajectories, ds, index: np.ndarray) -> Trajectories:
    order = np.lexsort((ds.meta["window"][index], ds.meta["trace"][index]))
    return traj.subset(order)


def _report(report) -> dict:
    promised = report.single if report.level == "single" else report.trajectory
    return {
        "coverage": promised,
        "single": report.single,
        "trajectory": report.trajectory,
        "area_m2": report.area,
        "single_dim": report.single_dim.tolist(),
        "step": report.step.tolist(),
        "area_step": [float(a) for a in report.area_step],
        "unbounded_fraction": report.unbounded_fraction,
        "n": report.n,
        "n_cal": report.n_cal,
        "delta_bar": report.delta_bar,
        "dims": list(report.dims),
    }


def _examples(predictor, ds, index: np.ndarray, task: ConformalTask, single: dict) -> dict:
    """A few test windows in the sharpest bends, with the prediction and its single-step regions of each kind."""
    sub = ds.subset(index).noisy(task.noise_seed)
    bend = np.abs(sub.context[:, 2])  # curvature 2 m ahead
    chosen = np.sort(np.argsort(-bend, kind="stable")[: max(1, task.n_examples * 20)][::20][: task.n_examples])
    pick = sub.subset(chosen)
    prediction = np.asarray(predictor.predict(pick.history, pick.context), dtype=np.float64)
    arrays = {
        "history": pick.history[..., :3].astype(np.float64),
        "truth": pick.future[..., :3].astype(np.float64),
        "prediction": prediction,
    }
    for kind in task.kinds:
        arrays[f"region.{kind}"] = single[kind].region(prediction, pick.history[:, -1, :3]).polygons()
    return arrays
