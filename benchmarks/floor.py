"""Physics floor: the best ADE / FDE / IoU any network could reach through each physics layer.

A physics-constrained predictor (PCMP, `predictors.pcmp`; PCMP-ST, `predictors.pcmp_st`) can only output
trajectories its physics layer produces from bounded controls, integrated from its start pose. Whatever the
network, its error is at least that of the best such trajectory. `fit_controls` finds it per
sample: the 60 x 2 control sequence fitted directly to the true future by a batched optimiser, with the
controls bounded and parameterised as the predictors bound them (w tanh(z / 2)) and the rollout started from
what the predictor starts from:

- "cog", "paper", "rear": the kinematic bicycle variants (`predictors.bicycle`; wheelbase and l_r from
  `VehicleParams`) on [steering angle, acceleration], w = (s_max, a_max) (PCMP's ``bounds="vehicle"``), from
  the default PCMP's start: the pose fitted to the noisy history (`predictors.start_pose.fitted_last_pose`);
- "single_track": the single-track model (`predictors.single_track`, RK4) on raw [steering rate,
  acceleration], w = (sv_max, a_max), from the 7-state pcmp_st builds from the noisy history by default:
  the same fitted start pose and delta, psi_dot, beta estimated by line fits (`estimate_initial_state`).

The default PCMP's and pcmp_st's networks also correct that start by a little (`POSE_CORRECTION`, and
pcmp_st's `STATE_CORRECTION`), which this fit leaves fixed: their floors can lie a little lower.

The objective is the mean Euclidean position error over the horizon (the ADE itself, smoothed by 1e-6 m at
0) summed over the samples, which decouples them: every sample is its own problem, batched for speed. The
controls start from a hold (steering at the history's estimate, zero acceleration / steering rate); every
sample keeps the best iterate it reached. Measured choices are in `docs/harness.md` ("Physics floor").

`physics_floor` scores the fitted trajectories with the harness's metrics (`benchmarks.metrics`) on a fixed
random subset (seeded) of the test set of the paper's split ("id": window-interleaved 80 / 10 / 10), under
one sensor-noise draw, next to constant velocity on the same samples. Intervals are 95% cluster-bootstrap
intervals of the mean over the samples (`benchmarks.run.stats`, clusters of consecutive windows of a trace).

    python -m benchmarks.floor [--track speedway] [--samples 500] [--iterations N] [--out PATH]

builds (or reads from the cache) the harness's dataset of the track, prints a markdown table and writes the
JSON (default `benchmarks/results/floor-<track>.json`).
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

import predictors
from benchmarks.dataset import RacingDataset
from benchmarks.metrics import trajectory_metrics
from benchmarks.run.cli import current_commit
from benchmarks.run.plan import DataSpec, split_indices, track_source
from benchmarks.run.profiles import PAPER_SAMPLES
from benchmarks.run.publish import FLOOR_END, FLOOR_START, ROOT, set_section
from benchmarks.run.stats import clusters, paired_bootstrap
from f1race_env.storage import atomic_write_text
from f1race_env.vehicle import DEFAULT_PARAMS, VehicleParams
from predictors import bicycle
from predictors import single_track as st
from predictors.base import DT
from predictors.pcmp_st import POSE_COLUMNS, control_bounds, estimate_initial_state, initial_states
from predictors.start_pose import fitted_last_pose
from predictors.tensor_ops import torch_threads

LAYERS = ("cog", "paper", "rear", "single_track")
LOSSES = ("ade", "l1", "mse")
OPTIMIZERS = ("adam", "lbfgs")
METRICS = ("ade", "fde", "iou")
#: Defaults of `fit_controls` (measured: docs/harness.md, "Physics floor").
ITERATIONS = 300
LEARNING_RATE = 0.3
DEFAULT_SAMPLES = 500
_SMOOTH = 1e-12  # squared metres added under the square root of the position error: smooth at 0


@dataclass(frozen=True)
class FloorFit:
    """Fitted trajectories of one layer: `poses` (B, T, 4) [x, y, theta, v], `controls` (B, T, 2) (bounded),
    `loss` (B,) the best per-sample objective, `losses` the batch mean objective at every iteration."""

    poses: np.ndarray
    controls: np.ndarray
    loss: np.ndarray
    losses: np.ndarray


@dataclass(frozen=True)
class _Physics:
    """A layer as the fit sees it: the controls' bounds (2,) and the rollout of bounded controls -> poses."""

    bounds: Tensor
    warm: Tensor  # (B, T, 2) controls to start from
    rollout: Callable[[Tensor], Tensor]


def check_layer(layer: str) -> str:
    if layer not in LAYERS:
        raise ValueError(f"layer must be one of {LAYERS}, got {layer!r}")
    return layer


def _physics(
    layer: str, history: np.ndarray, horizon: int, params: VehicleParams, dt: float, dtype: torch.dtype
) -> _Physics:
    """The layer's bounds, warm start and rollout from the start of `history` (B, l, >= 4) (module docstring)."""
    estimate = estimate_initial_state(history, dt, params)  # [delta, psi_dot, beta]
    pose = torch.from_numpy(fitted_last_pose(history, dt)).to(dtype)  # the default PCMP's and pcmp_st's start
    if layer == "single_track":
        state0 = initial_states(pose, torch.from_numpy(estimate).to(dtype), None, params)

        def roll(u: Tensor) -> Tensor:
            return st.rollout(state0, u, params, dt)[..., list(POSE_COLUMNS)]

        bounds = control_bounds(params, "raw")
    else:

        def roll(u: Tensor) -> Tensor:
            return bicycle.rollout(pose, u, dt, params.wheelbase, params.lr, layer)

        bounds = (params.s_max, params.a_max)
    # Start by holding the estimated steering angle and the speed (zero steering rate on the single track).
    start = np.zeros((len(history), horizon, 2))
    if layer != "single_track":
        start[..., 0] = estimate[:, :1]
    return _Physics(torch.tensor(bounds, dtype=dtype), torch.from_numpy(start).to(dtype), roll)


def _sample_loss(poses: Tensor, target: Tensor, loss: str) -> Tensor:
    """(B,) objective of every sample: mean over the horizon of its position error."""
    diff = poses[..., :2] - target[..., :2]
    if loss == "ade":
        return (diff.square().sum(-1) + _SMOOTH).sqrt().mean(-1)
    if loss == "l1":
        return diff.abs().sum(-1).mean(-1)
    return diff.square().sum(-1).mean(-1)


def fit_controls(
    layer: str,
    history: np.ndarray,
    future: np.ndarray,
    *,
    params: VehicleParams = DEFAULT_PARAMS,
    dt: float = DT,
    iterations: int = ITERATIONS,
    optimizer: str = "adam",
    lr: float = LEARNING_RATE,
    loss: str = "ade",
    dtype: torch.dtype = torch.float64,
) -> FloorFit:
    """The control sequences that bring `layer` (`LAYERS`) closest to each true `future` (B, T, >= 2).

    The rollout starts from the pose fitted to `history` (B, l, >= 4) [x, y, theta, v, ...] (pass the noisy
    history the predictors see), as the default PCMP and pcmp_st start, and for "single_track" from pcmp_st's
    default initial state: that pose and the estimated hidden states. Controls u = w tanh(z / 2) per step
    (module docstring), z fitted by Adam (`lr`, cosine decay to lr / 100) or L-BFGS (strong Wolfe line
    search) over `iterations`, minimising the sum over the samples of their mean position error: `loss` "ade"
    (Euclidean), "l1" (|dx| + |dy|, as the predictors train) or "mse" (squared). Every sample keeps its best
    iterate.
    """
    check_layer(layer)
    if loss not in LOSSES:
        raise ValueError(f"loss must be one of {LOSSES}, got {loss!r}")
    if optimizer not in OPTIMIZERS:
        raise ValueError(f"optimizer must be one of {OPTIMIZERS}, got {optimizer!r}")
    history, future = np.asarray(history, np.float64), np.asarray(future, np.float64)
    if history.ndim != 3 or future.ndim != 3 or len(history) != len(future) or future.shape[2] < 2:
        raise ValueError(f"history (B, l, >= 4) and future (B, T, >= 2) needed, got {history.shape} and {future.shape}")
    physics = _physics(layer, history, future.shape[1], params, dt, dtype)
    target = torch.from_numpy(np.ascontiguousarray(future[..., :2])).to(dtype)
    ratio = (physics.warm / physics.bounds).clamp(-0.999, 0.999)
    z = (2.0 * torch.atanh(ratio)).requires_grad_(True)

    def evaluate() -> tuple[Tensor, Tensor, Tensor]:
        """(per-sample objective (B,), bounded controls (B, T, 2), poses (B, T, 4)) at the current z."""
        u = physics.bounds * torch.tanh(0.5 * z)
        poses = physics.rollout(u)
        return _sample_loss(poses, target, loss), u, poses

    best_loss = torch.full((len(future),), math.inf, dtype=dtype)
    best_z = z.detach().clone()
    losses = []

    def keep_best(per_sample: Tensor) -> None:
        better = per_sample.detach() < best_loss
        best_loss[better] = per_sample.detach()[better]
        best_z[better] = z.detach()[better]
        losses.append(float(per_sample.detach().mean()))

    if optimizer == "adam":
        opt = torch.optim.Adam([z], lr=lr)
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, max(iterations, 1), eta_min=lr / 100.0)
        for _ in range(iterations):
            opt.zero_grad(set_to_none=True)
            per_sample = evaluate()[0]
            keep_best(per_sample)
            per_sample.sum().backward()
            opt.step()
            sched.step()
    else:
        opt = torch.optim.LBFGS([z], lr=1.0, max_iter=iterations, history_size=20, line_search_fn="strong_wolfe")

        def closure() -> Tensor:
            opt.zero_grad(set_to_none=True)
            per_sample = evaluate()[0]
            keep_best(per_sample)
            total = per_sample.sum()
            total.backward()
            return total

        opt.step(closure)
    with torch.no_grad():
        z.copy_(best_z)
        per_sample, u, poses = evaluate()
        keep_best(per_sample)
    return FloorFit(poses.numpy(), u.numpy(), best_loss.numpy(), np.asarray(losses))


def _interval(values: np.ndarray, cluster: np.ndarray, seed: int) -> dict:
    """{"mean", "low", "high"}: the mean over the samples and its 95% cluster-bootstrap interval."""
    boot = paired_bootstrap(values, np.zeros_like(values), cluster, seed=seed)
    return {"mean": boot["diff"], "low": boot["low"], "high": boot["high"]}


def _scores(poses: np.ndarray, future: np.ndarray, cluster: np.ndarray, params: VehicleParams, seed: int) -> dict:
    m = trajectory_metrics(poses, future, params)
    return {name: _interval(np.asarray(getattr(m, name), np.float64), cluster, seed) for name in (*METRICS, "heading")}


def floor_subset(dataset: RacingDataset, subset_size: int = DEFAULT_SAMPLES, seed: int = 0) -> np.ndarray:
    """Sorted positions in `dataset` of `subset_size` test samples of the paper's split ("id"), drawn with `seed`
    (all of them when the test set is smaller)."""
    test = split_indices(dataset, "id")["test"]
    if len(test) == 0:
        raise ValueError("the dataset's 'id' split has no test samples")
    size = min(int(subset_size), len(test))
    return np.sort(np.random.default_rng(seed).choice(test, size, replace=False))


def physics_floor(
    dataset: RacingDataset,
    subset_size: int = DEFAULT_SAMPLES,
    seed: int = 0,
    noise_seed: int = 0,
    iterations: int = ITERATIONS,
    layers: tuple[str, ...] = LAYERS,
    params: VehicleParams = DEFAULT_PARAMS,
    threads: int | None = 1,
) -> dict:
    """ADE / FDE / IoU (and heading error) of every layer's fitted trajectories (`fit_controls`) and of constant
    velocity on the fixed subset `floor_subset(dataset, subset_size, seed)`, from the histories with the sensor
    noise of `noise_seed`: {"layers": {layer: {metric: {"mean", "low", "high"}, "seconds", "loss"}},
    "cv": {...}, "samples", "sample_ids", settings}. Intervals: module docstring."""
    for layer in layers:
        check_layer(layer)
    idx = floor_subset(dataset, subset_size, seed)
    clean = dataset.subset(idx)
    noisy = clean.noisy(noise_seed)
    future = np.asarray(clean.future, np.float64)
    cluster = clusters(clean.meta["trace"], clean.meta["window"])
    out = {
        "samples": len(idx),
        "sample_ids": clean.meta["sample_id"].tolist(),
        "seed": int(seed),
        "noise_seed": int(noise_seed),
        "iterations": int(iterations),
        "optimizer": "adam",
        "loss": "ade",
        "lr": LEARNING_RATE,
        "layers": {},
    }
    with torch_threads(threads):
        for layer in layers:
            start = time.perf_counter()
            fit = fit_controls(layer, noisy.history, future, params=params, dt=dataset.config.dt, iterations=iterations)
            seconds = time.perf_counter() - start
            scores = _scores(fit.poses, future, cluster, params, seed)
            out["layers"][layer] = {**scores, "seconds": seconds, "loss": float(fit.loss.mean())}
        cv = predictors.make("cv", dt=dataset.config.dt, horizon=future.shape[1])
        out["cv"] = _scores(cv.predict(noisy.history, noisy.context), future, cluster, params, seed)
    return out


def _cell(stats: dict, digits: int) -> str:
    return f"{stats['mean']:.{digits}f} [{stats['low']:.{digits}f}, {stats['high']:.{digits}f}]"


def markdown_table(result: dict) -> str:
    """The floor as a markdown table: one row per layer, then constant velocity."""
    lines = [
        "| physics layer | ADE (m) | FDE (m) | IoU | heading (rad) | fit (s) |",
        "|---|---|---|---|---|---|",
    ]
    rows = [(layer, r, f"{r['seconds']:.1f}") for layer, r in result["layers"].items()]
    rows.append(("constant velocity (reference)", result["cv"], ""))
    for name, r, seconds in rows:
        cells = [_cell(r["ade"], 4), _cell(r["fde"], 4), _cell(r["iou"], 3), _cell(r["heading"], 3), seconds]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def section(result: dict) -> str:
    """The leaderboard's physics-floor section of a floor run."""
    layers, cv = result["layers"], result["cv"]
    best = min(layers, key=lambda name: layers[name]["ade"]["mean"])
    worst = max(layers, key=lambda name: layers[name]["ade"]["mean"])
    return "\n".join(
        [
            FLOOR_START,
            "## Physics floor: the best any network could do through each physics layer",
            "",
            f"`{result['command']}` at commit `{result['commit']}`, {result['seconds'] / 60:.0f} min. For each of "
            f"{result['samples']} test windows of the paper's split on `{result['track']}` (a seeded subset, noise "
            f"seed {result['noise_seed']}), the 60 x 2 controls of each layer are fitted directly to the true "
            f"future from the same noisy history the predictors see ({result['iterations']} Adam iterations on the "
            "ADE, controls bounded as the predictors bound them). Cells: mean [95% cluster-bootstrap interval]. "
            "The single-track fit is not fully converged: its row bounds that floor from above.",
            "",
            markdown_table(result),
            "",
            f"The ADE floors run from {layers[best]['ade']['mean']:.4f} m (`{best}`) to "
            f"{layers[worst]['ade']['mean']:.4f} m (`{worst}`), against {cv['ade']['mean']:.4f} m for constant "
            "velocity on the same windows. Where a trained predictor's ADE in the tables above lies far above its "
            "layer's floor, the remaining error is the network's, not the physics'.",
            FLOOR_END,
        ]
    )


def publish(result: dict, root: Path = ROOT) -> Path:
    """Write `result` to `benchmarks/results/floor-<track>.json` and its section into `leaderboard.md`."""
    target = root / "benchmarks" / "results" / f"floor-{result['track']}.json"
    atomic_write_text(target, json.dumps({**result, "table": markdown_table(result)}, indent=1) + "\n")
    board = root / "leaderboard.md"
    text = board.read_text() if board.exists() else ""
    atomic_write_text(board, set_section(text, FLOOR_START, FLOOR_END, section(result)))
    return target


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.floor", description=__doc__.split("\n\n")[0])
    ap.add_argument("--track", default="speedway", help="track of the harness's dataset (as benchmarks.run)")
    ap.add_argument("--samples", type=int, default=DEFAULT_SAMPLES, help="test samples in the fixed subset")
    ap.add_argument("--iterations", type=int, default=ITERATIONS, help="Adam iterations of every fit")
    ap.add_argument("--seed", type=int, default=0, help="seed of the subset (and of the bootstrap)")
    ap.add_argument("--noise-seed", type=int, default=0, help="sensor-noise draw of the histories")
    ap.add_argument("--data-samples", type=int, default=PAPER_SAMPLES, help="windows of the dataset")
    ap.add_argument("--out", default=None, help="JSON path (default runs/floor-<track>.json)")
    ap.add_argument(
        "--publish",
        action="store_true",
        help="also make this run the repository's: benchmarks/results/floor-<track>.json and the floor section "
        "of leaderboard.md",
    )
    return ap


def main(argv: list[str] | None = None) -> dict:
    args = parser().parse_args(argv)
    start = time.perf_counter()
    source = track_source(args.track)
    dataset = DataSpec((source,), args.data_samples).load(progress=True)
    loaded = time.perf_counter() - start
    result = physics_floor(dataset, args.samples, args.seed, args.noise_seed, args.iterations)
    total = time.perf_counter() - start
    result.update(
        track=source.name,
        dataset=dataset.key,
        dataset_samples=len(dataset),
        seconds=total,
        commit=current_commit(),
        command=shlex.join(["python", "-m", "benchmarks.floor", *(sys.argv[1:] if argv is None else argv)]),
    )
    table = markdown_table(result)
    print(
        f"Physics floor on {source.name}: {result['samples']} test samples of the 'id' split (seed {args.seed}), "
        f"noise seed {args.noise_seed}, {args.iterations} Adam iterations; mean [95% cluster-bootstrap interval]\n"
    )
    print(table)
    out = Path(args.out) if args.out else ROOT / "runs" / f"floor-{source.name}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out, json.dumps({**result, "table": table}, indent=1) + "\n")
    print(f"\ndataset {loaded:.1f} s, fits {total - loaded:.1f} s, total {total:.1f} s; wrote {out}")
    if args.publish:
        print(f"published {publish(result)}")
    return result


if __name__ == "__main__":
    main()
