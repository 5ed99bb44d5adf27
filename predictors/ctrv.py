"""Physics baselines without learning: constant velocity (CV) and constant turn rate and velocity (CTRV).

Both extrapolate from the observed history only (the context is ignored) and return [x, y, theta, v] at
t_k = k dt, k = 1..n after the last observed step.

CTRV moves on a circular arc: theta(t) = theta_0 + omega t and, in closed form (stable as omega -> 0),
x(t) = x_0 + v t sinc(omega t / 2) cos(theta_0 + omega t / 2) (sin for y), sinc(u) = sin(u) / u.
Its modes choose the state it starts from:

- ``"lsq"`` (default, the fair baseline): a least-squares straight line through the whole history of theta
  gives the yaw rate omega (its slope) and theta_0 (its value at the last step); another through the speeds
  gives v (its value at the last step, which follows an accelerating car without lag). The position is
  the last observed one.
- ``"paper"`` (the authors' code): omega = (theta[-1] - theta[-2]) / dt, v and theta_0 from the last
  step; with sensor noise sigma = 0.01 this yaw rate carries about 1.4 rad/s of noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from f1race_env.validation import check_int
from predictors.base import DT, HORIZON, BasePredictor, config_from_kwargs

CTRV_MODES = ("lsq", "paper")


@dataclass
class CVConfig:
    horizon: int = HORIZON
    dt: float = DT

    def __post_init__(self) -> None:
        self.horizon = _check_horizon(self.horizon, self.dt)


@dataclass
class CTRVConfig:
    horizon: int = HORIZON
    dt: float = DT
    mode: str = "lsq"

    def __post_init__(self) -> None:
        self.horizon = _check_horizon(self.horizon, self.dt)
        if self.mode not in CTRV_MODES:
            raise ValueError(f"CTRV mode must be one of {CTRV_MODES}, got {self.mode!r}")


def _check_horizon(horizon: int, dt: float) -> int:
    """The horizon as an int, after checking it and the time step."""
    if not dt > 0.0:
        raise ValueError(f"dt must be > 0, got {dt!r}")
    return check_int("horizon", horizon, 1)


@njit(cache=True)
def _arc_poses(x0, y0, theta0, v, omega, dt, out):
    """`ctrv_poses` into out (B, n, 4) of any float dtype (computed in float64, rounded on the store)."""
    for b in range(out.shape[0]):
        for k in range(out.shape[1]):
            t = dt * (k + 1)
            half = 0.5 * omega[b] * t
            u = half / np.pi  # np.sinc's formula: sin(pi u) / (pi u), with u = 1e-20 standing for 0
            y = np.pi * (u if u != 0.0 else 1e-20)
            chord = v[b] * t * (np.sin(y) / y)
            mid = theta0[b] + half
            out[b, k, 0] = x0[b] + chord * np.cos(mid)
            out[b, k, 1] = y0[b] + chord * np.sin(mid)
            out[b, k, 2] = theta0[b] + omega[b] * t
            out[b, k, 3] = v[b]


def ctrv_poses(x0, y0, theta0, v, omega, horizon: int, dt: float, dtype=np.float64) -> np.ndarray:
    """Poses (B, horizon, 4) on the CTRV arc from per-sample (B,) start values; omega = 0 is a straight line.
    Computed in float64 and returned as `dtype`."""
    x0, y0, theta0, v, omega = (np.ascontiguousarray(a, dtype=np.float64) for a in (x0, y0, theta0, v, omega))
    out = np.empty((x0.shape[0], horizon, 4), dtype=dtype)
    _arc_poses(x0, y0, theta0, v, omega, float(dt), out)
    return out


@njit(cache=True)
def _line_fits(values, dt, level, slope):
    n = values.shape[1]
    t_mean = dt * (-(n - 1) / 2.0)  # times (k - n + 1) dt, k = 0..n-1
    tt = 0.0
    for k in range(n):
        tc = dt * (k - (n - 1)) - t_mean
        tt += tc * tc
    for b in range(values.shape[0]):
        mean = 0.0
        for k in range(n):
            mean += values[b, k]
        mean /= n
        st = 0.0
        for k in range(n):
            st += (values[b, k] - mean) * (dt * (k - (n - 1)) - t_mean)
        slope[b] = st / tt
        level[b] = mean + slope[b] * -t_mean


def line_fit_at_end(values: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares line through (B, l) samples at times (k - l + 1) dt: (value at the last step, slope)."""
    values = np.ascontiguousarray(values, dtype=np.float64)
    level, slope = np.empty(values.shape[0]), np.empty(values.shape[0])
    _line_fits(values, float(dt), level, slope)
    return level, slope


class ConstantVelocity(BasePredictor):
    """CV: keeps the last observed heading and speed (straight line)."""

    kind = "cv"
    config_cls = CVConfig

    def __init__(self, **config) -> None:
        super().__init__(config_from_kwargs(CVConfig, self.kind, config))

    def _predict(self, history: np.ndarray, context: np.ndarray) -> np.ndarray:
        x0, y0, theta0, v = history[:, -1, :4].T
        zero = np.zeros(len(history))
        return ctrv_poses(x0, y0, theta0, v, zero, self.cfg.horizon, self.cfg.dt, np.float32)


class CTRV(BasePredictor):
    """CTRV: constant yaw rate and speed fitted to the history (see the module docstring for the modes)."""

    kind = "ctrv"
    config_cls = CTRVConfig

    def __init__(self, **config) -> None:
        super().__init__(config_from_kwargs(CTRVConfig, self.kind, config))

    def estimate(self, history: np.ndarray) -> dict[str, np.ndarray]:
        """The CTRV start state per sample: x0, y0, theta0, v, omega (each (B,))."""
        h = np.asarray(history, dtype=np.float64)
        dt = self.cfg.dt
        if self.cfg.mode == "paper":
            theta0, v = h[:, -1, 2], h[:, -1, 3]
            omega = (h[:, -1, 2] - h[:, -2, 2]) / dt
        else:
            theta0, omega = line_fit_at_end(h[:, :, 2], dt)
            v, _ = line_fit_at_end(h[:, :, 3], dt)
        return {"x0": h[:, -1, 0], "y0": h[:, -1, 1], "theta0": theta0, "v": v, "omega": omega}

    def _predict(self, history: np.ndarray, context: np.ndarray) -> np.ndarray:
        s = self.estimate(history)
        return ctrv_poses(s["x0"], s["y0"], s["theta0"], s["v"], s["omega"], self.cfg.horizon, self.cfg.dt, np.float32)
