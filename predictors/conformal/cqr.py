"""Conformalized quantile regression (CQR, Romano et al. 2019) with constant per-step quantiles, as in PCMP.

For every future step t and dimension j, independently:

1. on the fitting split, the empirical delta_bar / 2 and 1 - delta_bar / 2 quantiles q_low, q_high of the
   signed errors s (one-sided dimensions such as a radius: q_low = 0 and q_high at 1 - delta_bar);
2. on the calibration split, the nonconformity scores R = max(q_low - s, s - q_high) (one-sided: s - q_high);
3. E = the conformal quantile of R at level 1 - delta_bar (`conformal_quantile`: the k-th smallest,
   k = ceil((n + 1)(1 - delta_bar)); +inf when k > n);
4. the region [q_low - E, q_high + E] (one-sided: [0, q_high + E]), which covers a new exchangeable error
   with probability >= 1 - delta_bar. R <= E is the same event as the error lying in the region.

The quantiles of step 1 may come from any data independent of the calibration split (validity only needs
the calibration and test errors to be exchangeable); they only shape the region.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from predictors.conformal.quantile import conformal_quantile, conformal_rank


def _check_errors(errors, name: str) -> np.ndarray:
    e = np.asarray(errors, dtype=np.float64)
    if e.ndim != 3:
        raise ValueError(f"{name} must have shape (N, T, D), got {e.shape}")
    if len(e) == 0:
        raise ValueError(f"{name} is empty: at least one sample is needed")
    bad = ~np.isfinite(e)
    if bad.any():
        i = int(np.argwhere(bad)[0][0])
        raise ValueError(
            f"{name} contain non-finite values (first in sample {i}): a prediction or a target is NaN or infinite"
        )
    return e


def _one_sided_mask(one_sided, d: int) -> np.ndarray:
    mask = np.zeros(d, dtype=bool) if one_sided is None else np.asarray(one_sided, dtype=bool).reshape(-1)
    if mask.shape != (d,):
        raise ValueError(f"one_sided must have {d} entries, got {mask.shape}")
    return mask


def fit_quantiles(fit_errors: np.ndarray, delta_bar: float, one_sided=None) -> tuple[np.ndarray, np.ndarray]:
    """Per (t, j) empirical quantiles (q_low, q_high), each (T, D), of fitting errors (N, T, D).

    Two-sided dimensions: the delta_bar / 2 and 1 - delta_bar / 2 quantiles (numpy's linear interpolation);
    one-sided: q_low = 0 and q_high the 1 - delta_bar quantile.
    """
    e = _check_errors(fit_errors, "fitting errors")
    mask = _one_sided_mask(one_sided, e.shape[2])
    if not 0.0 < delta_bar < 1.0:
        raise ValueError(f"delta_bar must lie in (0, 1), got {delta_bar!r}")
    q = np.quantile(e, [0.5 * delta_bar, 1.0 - 0.5 * delta_bar], axis=0)
    q_low, q_high = q[0], q[1]
    if mask.any():
        q_low[:, mask] = 0.0
        q_high[:, mask] = np.quantile(e[:, :, mask], 1.0 - delta_bar, axis=0)
    return q_low, q_high


def cqr_residuals(errors: np.ndarray, q_low: np.ndarray, q_high: np.ndarray, one_sided=None) -> np.ndarray:
    """Nonconformity scores R (N, T, D) = max(q_low - s, s - q_high) (one-sided: s - q_high)."""
    e = np.asarray(errors, dtype=np.float64)
    mask = _one_sided_mask(one_sided, e.shape[-1])
    r = np.maximum(q_low - e, e - q_high)
    if mask.any():
        r[..., mask] = (e - q_high)[..., mask]
    return r


@dataclass(frozen=True)
class CQRFit:
    """The result of `fit_cqr`.

    Attributes:
        q_low, q_high: (T, D) fitting quantiles.
        threshold: (T, D) E, the conformal quantile of the residuals (+inf where the region is unbounded).
        residuals: (n_cal, T, D) calibration residuals R, sorted ascending along the sample axis.
        delta_bar: the per-(t, j) miscoverage level.
        k: the rank of E among the n_cal residuals (k > n_cal: unbounded).
        n_fit, n_cal: sample counts.
    """

    q_low: np.ndarray
    q_high: np.ndarray
    threshold: np.ndarray
    residuals: np.ndarray
    delta_bar: float
    k: int
    n_fit: int
    n_cal: int

    @property
    def unbounded(self) -> bool:
        return self.k > self.n_cal

    def bounds(self, one_sided=None) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) (T, D): [q_low - E, q_high + E], one-sided dims [0, q_high + E]."""
        mask = _one_sided_mask(one_sided, self.q_low.shape[-1])
        lower = np.where(mask, 0.0, self.q_low - self.threshold)
        return lower, self.q_high + self.threshold


def fit_cqr(
    fit_errors: np.ndarray, cal_errors: np.ndarray, delta_bar: float, one_sided=None, fit_level: float | None = None
) -> CQRFit:
    """CQR on signed errors (N, T, D): quantiles from `fit_errors`, E from `cal_errors` at 1 - delta_bar.

    `fit_level` sets the miscoverage of the fitting quantiles if it should differ from `delta_bar`.
    """
    fit = _check_errors(fit_errors, "fitting errors")
    cal = _check_errors(cal_errors, "calibration errors")
    if fit.shape[1:] != cal.shape[1:]:
        raise ValueError(f"fitting errors (T, D) = {fit.shape[1:]} and calibration errors {cal.shape[1:]} differ")
    q_low, q_high = fit_quantiles(fit, delta_bar if fit_level is None else fit_level, one_sided)
    residuals = np.sort(cqr_residuals(cal, q_low, q_high, one_sided), axis=0)
    threshold = conformal_quantile(residuals, delta_bar, axis=0, presorted=True)
    return CQRFit(
        q_low=q_low,
        q_high=q_high,
        threshold=threshold,
        residuals=residuals,
        delta_bar=float(delta_bar),
        k=conformal_rank(len(cal), delta_bar),
        n_fit=len(fit),
        n_cal=len(cal),
    )
