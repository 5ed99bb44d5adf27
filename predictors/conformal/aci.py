"""Adaptive conformal inference (ACI, Gibbs and Candes 2021) for regions whose data drift.

The miscoverage level used for the next region moves with the errors seen so far:

    alpha_{t+1} = alpha_t + gamma (alpha - err_t)

with err_t = 1 if the t-th resolved prediction was not covered (for "single" regions: the fraction of its
steps not covered). alpha_t is never clipped: alpha_t <= 0 gives an unbounded region (err = 0 for sure),
alpha_t >= 1 an empty one (err = 1 for sure), and that is what keeps the long-run error rate on target with
no assumption on the data: with feedback delayed by d predictions (a trajectory resolves only when its
horizon has passed: d = 60 when predicting every 0.01 s step, 6 for the dataset's windows of stride 10),
after T updates

    |mean err - alpha| <= (max(alpha_1, 1 - alpha_1) + (d + 1) gamma) / (gamma T),

deterministically, because alpha_t stays within (-(d + 1) gamma, 1 + (d + 1) gamma).

`AdaptiveRegions` runs ACI on top of a `ConformalRegions` calibration (its fitting quantiles stay fixed; the
level of the conformal quantile moves), either with the stored calibration residuals or, with `window`, with
the residuals of the `window` most recently resolved predictions (a sliding calibration set).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from f1race_env.validation import check_int


class AdaptiveConformal:
    """The ACI level update on its own: `alpha_t`, `update(err)`, the long-run bound.

    Args:
        alpha: target miscoverage, in (0, 1).
        gamma: step size > 0.
        alpha_init: alpha_1 (default `alpha`).
    """

    def __init__(self, alpha: float, gamma: float, alpha_init: float | None = None):
        self.alpha = float(alpha)
        if not 0.0 < self.alpha < 1.0:
            raise ValueError(f"alpha must lie in (0, 1), got {alpha!r}")
        self.gamma = float(gamma)
        if not (np.isfinite(self.gamma) and self.gamma > 0.0):
            raise ValueError(f"gamma must be a finite number > 0, got {gamma!r}")
        self.alpha_init = self.alpha if alpha_init is None else float(alpha_init)
        if not np.isfinite(self.alpha_init):
            raise ValueError(f"alpha_init must be finite, got {alpha_init!r}")
        self.alpha_t = self.alpha_init
        self.n_updates = 0
        self.error_sum = 0.0

    def __repr__(self) -> str:
        return (
            f"AdaptiveConformal(alpha={self.alpha:g}, gamma={self.gamma:g}, alpha_t={self.alpha_t:.4g}, "
            f"{self.n_updates} updates)"
        )

    def update(self, err: float) -> float:
        """Feed the error (in [0, 1]) of one resolved prediction; returns the new alpha_t."""
        err = float(err)
        if not 0.0 <= err <= 1.0:
            raise ValueError(f"an error indicator lies in [0, 1], got {err!r}")
        self.alpha_t += self.gamma * (self.alpha - err)
        self.n_updates += 1
        self.error_sum += err
        return self.alpha_t

    @property
    def mean_error(self) -> float:
        """Mean error over the updates so far (NaN before the first)."""
        return self.error_sum / self.n_updates if self.n_updates else float("nan")

    def bound(self, delay: int = 0) -> float:
        """The deterministic bound on |mean_error - alpha| after the updates so far, feedback delayed by `delay`."""
        if self.n_updates == 0:
            return float("inf")
        a1 = self.alpha_init
        return (max(a1, 1.0 - a1) + (int(delay) + 1) * self.gamma) / (self.gamma * self.n_updates)


@dataclass
class ACIRun:
    """The result of `AdaptiveRegions.run` over N predictions in order.

    Attributes:
        alphas: (N,) the level each region was built at.
        errors: (N,) its error (1 = not covered; "single": fraction of steps not covered).
        static_errors: (N,) the errors of the fixed calibrated regions, for comparison.
        unbounded, empty: (N,) regions issued unbounded (alpha_t too small) or empty (alpha_t >= 1).
        delay: feedback delay in predictions; n_updates: resolved predictions (N - delay).
        mean_error: mean error of the resolved predictions; bound: the ACI bound on |mean_error - alpha|.
        area: (N,) mean area over the steps of each region (inf if unbounded).
    """

    alphas: np.ndarray
    errors: np.ndarray
    static_errors: np.ndarray
    unbounded: np.ndarray
    empty: np.ndarray
    area: np.ndarray
    alpha: float
    gamma: float
    delay: int
    n_updates: int
    mean_error: float
    bound: float

    @property
    def coverage(self) -> float:
        """1 - mean error over all N predictions (ACI regions)."""
        return float(1.0 - self.errors.mean())

    @property
    def static_coverage(self) -> float:
        return float(1.0 - self.static_errors.mean())

    def summary(self) -> str:
        return (
            f"ACI (gamma {self.gamma:g}, delay {self.delay}): coverage {100 * self.coverage:.2f}% vs static "
            f"{100 * self.static_coverage:.2f}% (target {100 * (1 - self.alpha):.1f}%); |mean err - alpha| = "
            f"{abs(self.mean_error - self.alpha):.4f} <= bound {self.bound:.4f}; alpha_t in "
            f"[{self.alphas.min():.4f}, {self.alphas.max():.4f}]; {int(self.unbounded.sum())} unbounded, "
            f"{int(self.empty.sum())} empty regions"
        )


class AdaptiveRegions:
    """ACI over a calibration: `region(prediction, last_pose)` at the current level, `observe(region, truth)`
    when the truth of an issued region is known (in any order: every observation is one update).

    Args:
        base: a `ConformalRegions`; its `delta` is the target miscoverage and its level sets what counts as
            an error (whole trajectory for "multi", "paper", "joint"; the fraction of steps for "single").
        gamma: ACI step size.
        alpha_init: alpha_1 (default `base.delta`).
        window: None to keep the calibration residuals; an int to use the residuals of the `window` most
            recently resolved predictions instead (started with `window` of the calibration residuals).
        seed: order in which the initial window is taken from the calibration residuals.
    """

    def __init__(
        self, base, gamma: float = 0.005, alpha_init: float | None = None, window: int | None = None, seed: int = 0
    ):
        self.base = base
        self.aci = AdaptiveConformal(base.delta, gamma, alpha_init)
        self.window = check_int("window", window, 1, allow_none=True)
        self._buffer = None
        self._next = 0
        if self.window is not None:
            order = np.random.default_rng(seed).permutation(base.n_cal)[: self.window]
            self._buffer = base.residuals[order].copy()

    def __repr__(self) -> str:
        return f"AdaptiveRegions({self.base!r}, {self.aci!r}, window={self.window})"

    @property
    def alpha_t(self) -> float:
        return self.aci.alpha_t

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) (T, D) at the current level."""
        return self.base.bounds_at(self.aci.alpha_t, self._buffer)

    def region(self, prediction: np.ndarray, last_pose: np.ndarray | None = None):
        """The region of a prediction at the current alpha_t (its `alpha` attribute records it)."""
        return self.base.region(prediction, last_pose, alpha=self.aci.alpha_t, residuals=self._buffer)

    def error_of(self, inside: np.ndarray) -> np.ndarray:
        """Errors (B,) from membership (B, T, D): trajectory miss, or step-miss fraction for "single"."""
        step_in = inside.all(axis=-1)
        if self.base.level == "single":
            return 1.0 - step_in.mean(axis=-1)
        return 1.0 - step_in.all(axis=-1).astype(np.float64)

    def observe(self, region, truth: np.ndarray) -> np.ndarray:
        """Resolve an issued region with the true positions: one ACI update per prediction; returns the errors."""
        inside = region.contains(truth)
        errors = np.atleast_1d(self.error_of(inside[None] if region.single else inside))
        if self._buffer is not None:
            e = region.errors(truth)
            self._push(self.base.residuals_of(e[None] if region.single else e))
        for err in errors:
            self.aci.update(err)
        return errors

    def _push(self, residuals: np.ndarray) -> None:
        for r in residuals:
            self._buffer[self._next] = r
            self._next = (self._next + 1) % len(self._buffer)

    def run(self, trajectories, delay: int) -> ACIRun:
        """Replay trajectories in order: region i at alpha_i, then the truth of prediction i - delay resolves.

        Args:
            trajectories: `Trajectories` in time order (e.g. the windows of a trace, in order).
            delay: predictions between issuing a region and knowing its truth (>= 0).
        """
        delay = int(delay)
        if delay < 0:
            raise ValueError(f"delay must be >= 0, got {delay!r}")
        errors_all = self.base.errors(trajectories)  # (N, T, D)
        n = len(errors_all)
        a1 = self.aci.alpha_t
        static_in = (self.base.lower <= errors_all) & (errors_all <= self.base.upper)
        static_err = self.error_of(static_in)
        alphas, errs = np.empty(n), np.empty(n)
        lowers, uppers = np.empty_like(errors_all), np.empty_like(errors_all)
        residuals = self.base.residuals_of(errors_all) if self._buffer is not None else None
        for i in range(n):
            lowers[i], uppers[i] = self.bounds()
            alphas[i] = self.aci.alpha_t
            e = errors_all[i]
            errs[i] = self.error_of(((lowers[i] <= e) & (e <= uppers[i]))[None])[0]
            j = i - delay
            if j >= 0:
                self.aci.update(errs[j])
                if residuals is not None:
                    self._push(residuals[j : j + 1])
        region = self.base.region(trajectories.prediction, trajectories.last_pose)
        region = type(region)(
            region.kind,
            lowers,
            uppers,
            region.prediction,
            region.last_pose,
            region.track,
            region.prediction_frenet,
            level=region.level,
            delta=region.delta,
        )
        resolved = errs[: max(n - delay, 0)]
        return ACIRun(
            alphas=alphas,
            errors=errs,
            static_errors=static_err,
            unbounded=region.unbounded.any(axis=1),
            empty=region.empty.any(axis=1),
            area=region.area().mean(axis=1),
            alpha=self.aci.alpha,
            gamma=self.aci.gamma,
            delay=delay,
            n_updates=len(resolved),
            mean_error=float(resolved.mean()) if len(resolved) else float("nan"),
            bound=self._bound(a1, len(resolved), delay),
        )

    def _bound(self, a1: float, n_updates: int, delay: int) -> float:
        if n_updates == 0:
            return float("inf")
        g = self.aci.gamma
        return (max(a1, 1.0 - a1) + (delay + 1) * g) / (g * n_updates)
