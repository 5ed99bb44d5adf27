"""Throughput of the exact box IoU (`benchmarks.metrics.box_iou`) on one core.

Two workloads of N x T = 40,000 x 60 = 2.4 million pose pairs: predictions whose errors grow over the
horizon as a real predictor's do (Gaussian, standard deviation rising to 0.3 m per axis and 0.15 rad at the
last step; most pairs overlap, the rest are rejected early), and predictions so close (0.05 m, 0.05 rad)
that practically every pair overlaps and needs the full polygon clipping; both overlap fractions are
reported. Figures are medians over `repeats` calls after a warm-up call (numba compiles or loads its cache),
with numba limited to one thread (the kernel is serial). Goal: 10 million pairs/s.
"""

from __future__ import annotations

import time

import numba
import numpy as np

from benchmarks.metrics import box_iou

GOAL_PAIRS_PER_S = 1e7
SAMPLES, HORIZON = 40_000, 60


def _workload(rng: np.random.Generator, position_sigma: float, heading_sigma: float) -> tuple[np.ndarray, ...]:
    """Truth poses (SAMPLES, HORIZON, 4) and predictions whose error sigma grows linearly to the given ones."""
    truth = np.concatenate(
        [
            rng.uniform(-100.0, 100.0, (SAMPLES, HORIZON, 2)),
            rng.uniform(-np.pi, np.pi, (SAMPLES, HORIZON, 1)),
            rng.uniform(0.0, 10.0, (SAMPLES, HORIZON, 1)),
        ],
        axis=-1,
    )
    growth = (np.arange(1, HORIZON + 1) / HORIZON)[None, :, None]
    pred = truth.copy()
    pred[..., :2] += position_sigma * growth * rng.standard_normal((SAMPLES, HORIZON, 2))
    pred[..., 2:3] += heading_sigma * growth * rng.standard_normal((SAMPLES, HORIZON, 1))
    return pred, truth


def _median_rate(pred: np.ndarray, truth: np.ndarray, repeats: int) -> tuple[float, float]:
    """Median pairs/s of box_iou(pred, truth) over `repeats` calls, and the fraction of overlapping pairs."""
    iou = box_iou(pred, truth)  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        box_iou(pred, truth)
        times.append(time.perf_counter() - t0)
    return pred.shape[0] * pred.shape[1] / float(np.median(times)), float((iou > 0.0).mean())


def run(repeats: int = 5) -> dict:
    """Median box-IoU pairs/s on the realistic and the all-overlapping workload, on one numba thread."""
    rng = np.random.default_rng(0)
    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        realistic, overlap = _median_rate(*_workload(rng, 0.3, 0.15), repeats)
        heavy, heavy_overlap = _median_rate(*_workload(rng, 0.05, 0.05), repeats)
    finally:
        numba.set_num_threads(threads)
    return {
        "box IoU, pairs/s": realistic,
        "box IoU, overlapping fraction": overlap,
        "box IoU, all overlapping, pairs/s": heavy,
        "box IoU, all overlapping, overlapping fraction": heavy_overlap,
        "pairs": SAMPLES * HORIZON,
        "goal pairs/s": GOAL_PAIRS_PER_S,
    }


if __name__ == "__main__":
    print(run())
