"""Statistics of the harness's tables: means over runs, paired bootstrap intervals, correlations (numpy).

A table cell is the mean +- standard deviation, over every (training seed, noise seed) run, of that run's
mean over the test samples. A paired comparison takes, for every test sample, the difference of two
predictors' errors (each averaged over its runs) and a 95% percentile bootstrap interval of the mean
difference. Windows of one trace overlap in time (a 70-step span every 10 steps) and their errors are
correlated, so the bootstrap resamples clusters of `CLUSTER_WINDOWS` consecutive windows of a trace, not
single windows; an interval that excludes 0 marks a real gap.
"""

from __future__ import annotations

import numpy as np

CLUSTER_WINDOWS = 10  # consecutive windows (1 s of a trace, more than the 7-window overlap) per cluster


def cell(values: np.ndarray) -> dict:
    """{"mean", "std"} of the per-run means; `values` is (runs, N) per-sample values."""
    per_run = np.asarray(values, dtype=np.float64).mean(axis=1)
    return {"mean": float(per_run.mean()), "std": float(per_run.std(ddof=1)) if len(per_run) > 1 else 0.0}


def clusters(trace: np.ndarray, window: np.ndarray, size: int = CLUSTER_WINDOWS) -> np.ndarray:
    """(N,) cluster number of every sample: its trace and its block of `size` consecutive windows."""
    keys = np.stack([np.asarray(trace, np.int64), np.asarray(window, np.int64) // size], axis=1)
    return np.unique(keys, axis=0, return_inverse=True)[1].reshape(-1)


def paired_bootstrap(
    a: np.ndarray, b: np.ndarray, cluster: np.ndarray, n_boot: int = 2000, seed: int = 0, level: float = 0.95
) -> dict:
    """Mean of a - b over samples and its cluster-bootstrap percentile interval at `level`.

    `a`, `b`: (N,) per-sample values of the same test samples; `cluster`: (N,) cluster of each sample.
    """
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"paired values must be two (N,) arrays of the same samples, got {a.shape} and {b.shape}")
    diff = a - b
    cluster = np.asarray(cluster).reshape(-1)
    if cluster.shape != diff.shape:
        raise ValueError(f"cluster must have shape {diff.shape}, got {cluster.shape}")
    _, cluster = np.unique(cluster, return_inverse=True)
    k = int(cluster.max()) + 1
    sums = np.bincount(cluster, weights=diff, minlength=k)
    counts = np.bincount(cluster, minlength=k).astype(np.float64)
    rng = np.random.default_rng(seed)
    draws = rng.integers(0, k, size=(n_boot, k))
    weights = np.stack([np.bincount(row, minlength=k) for row in draws]).astype(np.float64)
    means = (weights @ sums) / (weights @ counts)
    tail = 100.0 * (1.0 - level) / 2.0
    low, high = np.percentile(means, [tail, 100.0 - tail])
    return {
        "diff": float(diff.mean()),
        "low": float(low),
        "high": float(high),
        "n_clusters": k,
        "n_samples": int(len(diff)),
        "significant": bool(low > 0 or high < 0),
    }


def pearson(x, y) -> float:
    """Pearson correlation coefficient of two equal-length sequences (nan for fewer than 3 points)."""
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    if len(x) < 3 or x.std() == 0 or y.std() == 0:
        return float("nan")
    return float(np.corrcoef(x, y)[0, 1])
