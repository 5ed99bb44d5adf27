"""Predictor performance: training throughput, one paper-size epoch, inference latency, rollout variants.

`run(repeats)` returns medians over `repeats` timed runs (after a warm-up):
- `train_samples_per_s`: one iteration of the training loop at batch 512 (`noisy_history` + `train_step`:
  gather and noise, forward, backward, optimiser step) under `fit_module`'s CPU settings (`training_cpu`: one
  thread, the training default, and subnormals flushed), for each
  learned predictor; `train_samples_per_s_2_threads` for PCMP with two threads.
- `paper_epoch_s`: one full epoch of `fit` (34,686 training samples, shuffling, noise, validation on 4,336).
- `predict_batch1_us` and `predict_batch4096_ms`: `predict` on numpy input, per predictor, with torch's
  default thread count (`predict` runs numba kernels, not torch, so the setting does not matter;
  `predict_batch1_us_1_thread`: PCMP with torch set to one thread).
- `rollout_fwd_bwd_ms`: the 60-step RK4 rollout at batch 512, fused (analytic backward) vs the step-by-step
  loop through autograd.
Goals: PCMP training >= 50,000 samples/s (a paper epoch under a second) and one PCMP prediction < 1 ms;
`pcmp_st` (the single-track PCMP, its fused rollout) training >= 30,000 samples/s and one prediction < 1 ms.
Run alone with `python -m benchmarks.perf_predictors`.

`run_latency(repeats)` (the section "predict_latency", `python -m benchmarks.perf --only predict_latency`):
`predict_us[<name>]`, the time of one `predict` call on numpy input at the small batches of live prediction
and at 64 (B = 1, 3, 8, 64; history (B, 10, 5), context (B, 6)) for every registered predictor, on one torch
thread, the learned ones with the shape of a trained network (untrained weights, fitted normalisation: the
time does not depend on the values). Goal: B = 3 (an RL decision with three opponents) under 250 us for every
predictor, so that a wrapped environment can make 2,000 decisions a second on one core.
"""

from __future__ import annotations

import os
import statistics
import time
from collections.abc import Callable

import numpy as np
import torch

import predictors
from f1race_env.integrate import rk4_step
from f1race_env.integrate import rollout as np_rollout
from f1race_env.layout import DT, HISTORY_LEN, HORIZON, PREDICTION_CURVATURE_DISTANCES
from f1race_env.vehicle import DEFAULT_PARAMS, kinematic_bicycle_derivative
from predictors import Samples
from predictors.bicycle import rollout, rollout_loop
from predictors.neural import NeuralPredictor
from predictors.train import TrainConfig, fit_module, make_optimizer, noisy_history, train_step, training_cpu

LEARNED = ("lstm", "pcmp", "pcmp_paper", "pcmp_st")
ALL = ("cv", "ctrv", "lstm", "pcmp", "pcmp_st")
BATCH = 512
PAPER_TRAIN, PAPER_VAL = 34_686, 4_336
GOALS = {
    "pcmp_train_samples_per_s": 50_000.0,
    "pcmp_predict_batch1_ms": 1.0,
    "pcmp_st_train_samples_per_s": 30_000.0,
    "pcmp_st_predict_batch1_ms": 1.0,
    "predict_batch3_us": 250.0,
}
LATENCY_BATCHES = {1: 400, 3: 300, 8: 200, 64: 50}  # batch size: calls per timed run


def synthetic_samples(n: int, seed: int = 0) -> Samples:
    """Plausible windows: kinematic-bicycle drives with smooth random controls, [x, y, theta, v, d] + 6 context."""
    rng = np.random.default_rng(seed)
    p0 = np.column_stack([rng.uniform(-50, 50, (n, 2)), rng.uniform(-np.pi, np.pi, n), rng.uniform(2, 8, n)])
    steps, n_curv = HISTORY_LEN + HORIZON, len(PREDICTION_CURVATURE_DISTANCES)
    steer = rng.uniform(-0.3, 0.3, (n, 1)) + 0.05 * np.cumsum(rng.normal(0, 0.1, (n, steps)), axis=1)
    accel = rng.uniform(-3, 3, (n, 1)) + np.zeros((n, steps))
    deriv = lambda p, u: kinematic_bicycle_derivative(p, u, DEFAULT_PARAMS)  # noqa: E731
    poses = np_rollout(rk4_step, deriv, p0, np.stack([steer, accel], -1), DT)[:, 1:]
    history = np.concatenate([poses[:, :HISTORY_LEN], rng.normal(0, 0.3, (n, HISTORY_LEN, 1))], axis=-1)
    context = np.column_stack([rng.normal(0, 0.1, (n, n_curv)), rng.uniform(0, 300, n)])
    return Samples(history, context, poses[:, HISTORY_LEN:])


def _median_time(fn: Callable[[], object], repeats: int, inner: int) -> float:
    """Median over `repeats` of the mean time of `inner` calls, after a warm-up of `inner` calls."""
    for _ in range(inner):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(inner):
            fn()
        times.append((time.perf_counter() - t0) / inner)
    return statistics.median(times)


def _trained_shape(name: str, data: Samples):
    p = predictors.make(name, n_features=data.n_features, context_dim=data.context_dim)
    p.module.fit_normalizer(
        torch.from_numpy(data.history), torch.from_numpy(data.context), torch.from_numpy(data.future)
    )
    return p


def _ready(name: str, data: Samples):
    """A registered predictor that can predict: learned ones with the shape of a trained network."""
    p = predictors.make(name)
    return _trained_shape(name, data) if isinstance(p, NeuralPredictor) else p


def _train_step_fn(name: str, data: Samples) -> Callable[[], None]:
    """One iteration of `fit_module`'s inner loop: gather a noisy batch, forward, backward, optimiser step."""
    p = _trained_shape(name, data)
    module = p.module.train()
    cfg = p.train_config()
    opt = make_optimizer(module.parameters(), cfg)
    weights = torch.tensor(cfg.loss_weights)
    history, context, future = (torch.from_numpy(a) for a in (data.history, data.context, data.future))
    gen = torch.Generator().manual_seed(0)
    index = torch.randperm(len(data), generator=gen)[:BATCH]

    def step() -> None:
        batch = noisy_history(history, index, cfg.noise_std, gen)
        train_step(
            module, opt, batch, context.index_select(0, index), future.index_select(0, index), weights, cfg.grad_clip
        ).item()

    return step


def _with_threads(n: int, fn: Callable[[], float]) -> float:
    previous = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        return fn()
    finally:
        torch.set_num_threads(previous)


def run(repeats: int = 5) -> dict:
    data = synthetic_samples(4096)
    figures: dict = {
        "torch": torch.__version__,
        "default_threads": torch.get_num_threads(),
        "load_1min": round(os.getloadavg()[0], 2),
    }  # other processes skew every figure below

    train_rate = {}
    for name in LEARNED:
        step = _train_step_fn(name, data)
        with training_cpu(1):  # fit_module's CPU settings: one thread, subnormals flushed
            train_rate[name] = BATCH / _median_time(step, repeats, 20)
    figures["train_samples_per_s"] = train_rate
    step = _train_step_fn("pcmp", data)
    with training_cpu(2):
        figures["train_samples_per_s_2_threads"] = {"pcmp": BATCH / _median_time(step, repeats, 20)}

    big = synthetic_samples(PAPER_TRAIN + PAPER_VAL, seed=1)
    train, val = big.subset(slice(0, PAPER_TRAIN)), big.subset(slice(PAPER_TRAIN, None))
    epoch = {}
    for name in ("lstm", "pcmp"):
        times = []
        for r in range(max(1, min(repeats, 3))):
            p = _trained_shape(name, train)
            cfg = TrainConfig(**{**p.train_config().__dict__, "epochs": 1, "seed": r})
            t0 = time.perf_counter()
            fit_module(p.module, train, val, cfg, progress=False)
            times.append(time.perf_counter() - t0)
        epoch[name] = statistics.median(times)
    figures["paper_epoch_s"] = epoch

    batch1, batch4096 = {}, {}
    for name in ALL:
        p = _trained_shape(name, data) if name in LEARNED else predictors.make(name)
        h1, c1 = data.history[0], data.context[0]
        batch1[name] = 1e6 * _median_time(lambda p=p, h1=h1, c1=c1: p.predict(h1, c1), repeats, 200)
        batch4096[name] = 1e3 * _median_time(lambda p=p: p.predict(data.history, data.context), repeats, 3)
    figures["predict_batch1_us"] = batch1
    pcmp = _trained_shape("pcmp", data)
    figures["predict_batch1_us_1_thread"] = {
        "pcmp": 1e6
        * _with_threads(1, lambda: _median_time(lambda: pcmp.predict(data.history[0], data.context[0]), repeats, 200))
    }
    figures["predict_batch4096_ms"] = batch4096

    p0 = torch.from_numpy(data.history[:BATCH, -1, :4].copy())
    u = (torch.rand(BATCH, HORIZON, 2) - 0.5) * torch.tensor([0.8, 10.0])
    rollout_ms = {}
    for label, fn in (("fused", rollout), ("loop_autograd", rollout_loop)):

        def fwd_bwd(fn=fn) -> None:
            uu = u.clone().requires_grad_(True)
            fn(p0, uu).abs().sum().backward()

        rollout_ms[label] = 1e3 * _with_threads(1, lambda fwd_bwd=fwd_bwd: _median_time(fwd_bwd, repeats, 10))
    figures["rollout_fwd_bwd_ms"] = rollout_ms

    figures["goals"] = {}
    for name in ("pcmp", "pcmp_st"):
        train_goal, predict_goal = GOALS[f"{name}_train_samples_per_s"], GOALS[f"{name}_predict_batch1_ms"]
        figures["goals"][f"{name}_train_samples_per_s"] = {
            "goal": train_goal,
            "value": train_rate[name],
            "met": train_rate[name] >= train_goal,
        }
        figures["goals"][f"{name}_predict_batch1_ms"] = {
            "goal": predict_goal,
            "value": batch1[name] / 1e3,
            "met": batch1[name] / 1e3 < predict_goal,
        }
    return figures


def run_latency(repeats: int = 5) -> dict:
    """`predict_us[<name>]` per registered predictor and batch size, and the B = 3 goal (module docstring)."""
    data = synthetic_samples(max(LATENCY_BATCHES), seed=2)
    latency = {}
    for name in predictors.available():
        p = _ready(name, data)
        cells = {}
        for batch, inner in LATENCY_BATCHES.items():
            h, c = data.history[:batch].copy(), data.context[:batch].copy()

            def timed(p=p, h=h, c=c, inner=inner) -> float:
                return _median_time(lambda: p.predict(h, c), repeats, inner)

            cells[f"B={batch}"] = 1e6 * _with_threads(1, timed)
        latency[name] = cells
    worst = max(cells["B=3"] for cells in latency.values())
    goal = GOALS["predict_batch3_us"]
    return {
        "torch_threads": 1,
        "load_1min": round(os.getloadavg()[0], 2),  # other processes skew every figure
        **{f"predict_us[{name}]": cells for name, cells in latency.items()},
        "goals": {"predict_batch3_us_every_predictor": {"goal": goal, "value": worst, "met": worst < goal}},
    }


if __name__ == "__main__":
    import argparse
    import json

    parser = argparse.ArgumentParser(description="predictor performance figures")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--latency", action="store_true", help="only the predict latency figures (run_latency)")
    args = parser.parse_args()
    print(json.dumps((run_latency if args.latency else run)(args.repeats), indent=2))
