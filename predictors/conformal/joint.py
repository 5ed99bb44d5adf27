"""Joint regions over the whole horizon from one max-normalised score: exact coverage, no union bound.

A union (Bonferroni) bound over D dimensions and T steps calibrates each of the D T intervals at
delta / (D T): valid but conservative, and it needs n >= D T / delta - 1 calibration samples to be finite.
Here instead (the family of Cleaveland, Lee, Pappas and Lindemann, with fixed weights):

1. on the fitting split, per (t, j) quantiles q_low, q_high at delta / 2 and 1 - delta / 2 (one-sided:
   [0, q_high at 1 - delta]) and the scale h = (q_high - q_low) / 2 (one-sided: h = q_high);
2. one score per calibration trajectory, S = max over (t, j) of R_tj / h_tj with R the CQR residual
   max(q_low - s, s - q_high): how far (in units of its own scale) the worst step left its band;
3. Q = the conformal quantile of S at level 1 - delta (one number for the horizon);
4. the region of every (t, j): [q_low - Q h, q_high + Q h]. A trajectory lies in all of them exactly when
   S <= Q, so the joint coverage is >= 1 - delta and, for continuous scores, < 1 - delta + 1 / (n + 1).
"""

from __future__ import annotations

import numpy as np

#: Scales below this fraction of the largest one are raised to it (a degenerate step would divide by 0).
SCALE_FLOOR = 1e-9


def joint_scales(q_low: np.ndarray, q_high: np.ndarray, one_sided=None) -> np.ndarray:
    """Per (t, j) scales h (T, D): half the fitting band, the radius itself for one-sided dims; floored > 0."""
    mask = np.zeros(q_low.shape[-1], dtype=bool) if one_sided is None else np.asarray(one_sided, dtype=bool)
    h = np.where(mask, q_high, 0.5 * (q_high - q_low))
    floor = SCALE_FLOOR * max(float(np.max(h)), 0.0) + 1e-15
    return np.maximum(h, floor)


def joint_scores(residuals: np.ndarray, scales: np.ndarray) -> np.ndarray:
    """Trajectory scores S (N,) = max over (t, j) of residuals (N, T, D) / scales (T, D)."""
    r = np.asarray(residuals, dtype=np.float64)
    return (r / scales).reshape(len(r), -1).max(axis=1)
