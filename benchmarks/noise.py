"""Read-time sensor noise on the dataset's inputs (see "Sensor noise" in `benchmarks.dataset`).

Gaussian noise of standard deviation sigma goes on x, y, theta and v (the first `NOISY_FEATURES` history
features) of every input step. It is drawn from `numpy.random.default_rng(seed)` for all samples of the
dataset first loaded and indexed by `sample_id`, so a sample's noise depends only on (seed, sample_id).
"""

from __future__ import annotations

import numpy as np

from f1race_env.layout import NOISY_FEATURES  # noise goes on the first four history features: x, y, theta, v


def sensor_noise(seed: int, sigma: float, sample_id: np.ndarray, base_size: int, steps: int) -> np.ndarray:
    """(len(sample_id), steps, 4) float64 noise of the samples `sample_id` among `base_size` drawn ones."""
    sigma = float(sigma)
    if not (np.isfinite(sigma) and sigma >= 0):
        raise ValueError(f"sigma must be >= 0, got {sigma!r}")
    shape = (len(sample_id), steps, NOISY_FEATURES)
    if sigma == 0.0:
        return np.zeros(shape)
    rng = np.random.default_rng(seed)
    draw = rng.standard_normal((base_size, *shape[1:]))
    return sigma * draw[sample_id]


def add_noise(clean: np.ndarray, noise: np.ndarray) -> np.ndarray:
    """`clean` history (N, l, F) with `noise` (N, l, 4) added to x, y, theta, v (in float64), same dtype."""
    out = clean.astype(np.float64, copy=True)
    out[..., :NOISY_FEATURES] += noise
    return np.ascontiguousarray(out, dtype=clean.dtype)
