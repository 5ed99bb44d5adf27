"""The split-conformal order statistic: which one (`conformal_rank`) and its value (`conformal_quantile`).

With n exchangeable calibration scores and a miscoverage level alpha, the region {score <= q} with q the
k-th smallest score, k = ceil((n + 1)(1 - alpha)), covers a new exchangeable score with probability at least
1 - alpha (and, for continuous scores, less than 1 - alpha + 1 / (n + 1)); given the calibration set its
coverage F(q) is Beta(k, n + 1 - k) distributed. Two ends:

- k > n (alpha < 1 / (n + 1), in particular alpha <= 0): no order statistic is large enough; the region is
  unbounded and the quantile is +inf. It is never clipped to the largest score, which would cover only
  n / (n + 1) on average.
- k < 1 (alpha >= 1): the region is empty and the quantile is -inf (adaptive conformal inference, ACI, uses
  this when its level drifts to 1 or above).

`np.quantile(scores, k / n, method="lower")` selects the same order statistic; the "higher" form of some
tutorials, `np.quantile(scores, ceil((n + 1)(1 - alpha)) / n, method="higher")`, takes the (k + 1)-th (still
valid, one step conservative). Here the k-th is taken directly with `np.partition`.
"""

from __future__ import annotations

import math

import numpy as np

from f1race_env.validation import check_int

#: Relative tolerance of the ceiling guard: (n + 1)(1 - alpha) within this of an integer counts as that integer.
CEIL_RTOL = 1e-9


def guarded_ceil(x: float, rtol: float = CEIL_RTOL) -> int:
    """ceil(x), except that an x within `rtol` (relative) of an integer is that integer.

    A product such as (1 - 0.1)(1 + 1/99) 99 is 90 in exact arithmetic but 90.00000000000001 in floats, and
    a plain ceil would pick the 91st order statistic instead of the 90th.
    """
    x = float(x)
    if not math.isfinite(x):
        raise ValueError(f"cannot take the ceiling of {x!r}")
    nearest = round(x)
    if abs(x - nearest) <= rtol * max(1.0, abs(x)):
        return int(nearest)
    return int(math.ceil(x))


def conformal_rank(n: int, alpha: float) -> int:
    """k = ceil((n + 1)(1 - alpha)) (float-guarded): the rank of the conformal quantile among n scores.

    The result may exceed n (an unbounded region) or be below 1 (an empty region); see the module docstring.
    """
    n = check_int("n", n, 0)
    alpha = float(alpha)
    if not math.isfinite(alpha):
        raise ValueError(f"alpha must be a finite number, got {alpha!r}")
    return guarded_ceil((int(n) + 1) * (1.0 - alpha))


def min_calibration_size(alpha: float) -> int:
    """The smallest n for which the conformal quantile at level alpha is finite (k <= n): ceil(1/alpha) - 1."""
    alpha = float(alpha)
    if not 0.0 < alpha < 1.0:
        raise ValueError(f"alpha must lie in (0, 1), got {alpha!r}")
    n = max(0, guarded_ceil(1.0 / alpha) - 1)
    while conformal_rank(n, alpha) > n:  # the guard may round differently than 1/alpha: settle it exactly
        n += 1
    return n


def conformal_quantile(scores: np.ndarray, alpha: float, axis: int = 0, presorted: bool = False) -> np.ndarray:
    """The k-th smallest of the n scores along `axis`, k = `conformal_rank(n, alpha)`; +inf if k > n, -inf if k < 1.

    Args:
        scores: calibration scores; the other axes are independent calibrations (e.g. steps, dimensions).
        alpha: miscoverage level (any finite value; see the module docstring for the ends).
        axis: the axis holding the n calibration samples.
        presorted: the scores are already sorted ascending along `axis` (then this is an index, O(1)).

    Returns:
        An array of the scores' shape without `axis` (a 0-d array for 1-D scores), float64.
    """
    s = np.asarray(scores, dtype=np.float64)
    if s.ndim == 0:
        raise ValueError("scores must have at least one axis (the calibration samples)")
    s = np.moveaxis(s, axis, 0)
    n = s.shape[0]
    if np.isnan(s).any():
        raise ValueError("calibration scores contain NaN (a prediction or a target is not finite)")
    k = conformal_rank(n, alpha)
    if k > n:
        return np.full(s.shape[1:], np.inf)
    if k < 1:
        return np.full(s.shape[1:], -np.inf)
    if presorted:
        return s[k - 1].copy()
    return np.partition(s, k - 1, axis=0)[k - 1]


def coverage_distribution(n: int, alpha: float) -> tuple[int, int]:
    """(a, b) of the Beta(a, b) law of the coverage given the calibration set: (k, n + 1 - k).

    Valid for continuous scores and 1 <= k <= n; raises otherwise (the coverage is then 1 or 0).
    """
    k = conformal_rank(n, alpha)
    if not 1 <= k <= n:
        raise ValueError(f"k = {k} lies outside 1..{n}: the coverage is deterministic, not Beta distributed")
    return k, n + 1 - k
