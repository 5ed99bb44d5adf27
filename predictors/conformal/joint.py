"""Joint regions over the whole horizon from one max-normalised score: exact coverage, no union bound.

A union (Bonferroni) bound over D dimensions and T steps calibrates each of the D T intervals at
delta / (D T): valid but conservative, and it needs n >= D T / delta - 1 calibration samples to be finite.
Here instead (the family of Cleaveland, Lee, Pappas and Lindemann, with weights fixed from data):

1. on the fitting split, per step t and dimension j: the median c and the delta / 2, 1 - delta / 2 quantiles
   q_low, q_high of the signed errors, giving a lower scale h_low = c - q_low and an upper scale
   h_high = q_high - c (skewed errors get skewed scales); one-sided dims (a radius): c = 0, h_high = the
   1 - delta quantile;
2. one score per calibration trajectory, S = max over (t, j) of max((c - s) / h_low, (s - c) / h_high):
   how far, in units of its own scale, the worst step strayed from its median;
3. Q = the conformal quantile of S at level 1 - delta (one number for the horizon);
4. the region of every (t, j): [c - Q h_low, c + Q h_high]. A trajectory lies in all of them exactly when
   S <= Q, so the joint coverage is >= 1 - delta and, for continuous scores, < 1 - delta + 1 / (n + 1).
"""

from __future__ import annotations

import numpy as np

#: Scales below this fraction of the largest one are raised to it (a degenerate step would divide by 0).
SCALE_FLOOR = 1e-9


def _mask(one_sided, d: int) -> np.ndarray:
    return np.zeros(d, dtype=bool) if one_sided is None else np.asarray(one_sided, dtype=bool).reshape(d)


def joint_fit(fit_errors: np.ndarray, delta: float, one_sided=None) -> tuple[np.ndarray, np.ndarray]:
    """(center (T, D), scales (2, T, D) = [h_low, h_high]) from fitting errors (N, T, D); scales floored > 0."""
    e = np.asarray(fit_errors, dtype=np.float64)
    if not 0.0 < delta < 1.0:
        raise ValueError(f"delta must lie in (0, 1), got {delta!r}")
    mask = _mask(one_sided, e.shape[-1])
    q_low, center, q_high = np.quantile(e, [0.5 * delta, 0.5, 1.0 - 0.5 * delta], axis=0)
    h_low, h_high = center - q_low, q_high - center
    if mask.any():
        center[:, mask] = 0.0
        h_low[:, mask] = 1.0
        h_high[:, mask] = np.quantile(e[:, :, mask], 1.0 - delta, axis=0)
    scales = np.stack([h_low, h_high])
    floor = SCALE_FLOOR * max(float(np.max(scales)), 0.0) + 1e-15
    return center, np.maximum(scales, floor)


def joint_scores(errors: np.ndarray, center: np.ndarray, scales: np.ndarray, one_sided=None) -> np.ndarray:
    """Trajectory scores S (N,) = max over (t, j) of max((c - s) / h_low, (s - c) / h_high) (one-sided: s / h)."""
    e = np.asarray(errors, dtype=np.float64)
    mask = _mask(one_sided, e.shape[-1])
    r = np.maximum((center - e) / scales[0], (e - center) / scales[1])
    if mask.any():
        r[..., mask] = (e / scales[1])[..., mask]
    return r.reshape(len(r), -1).max(axis=1)
