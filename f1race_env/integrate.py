"""Generic explicit integrators over any batched derivative function: the one home of `euler_step` and `rk4_step`.

`deriv(x, u) -> dx` maps states (N, n) and inputs (N, m) to derivatives (N, n); the input is held constant
over a step. The steps use only `+` and `*`, so they integrate numpy arrays and torch tensors alike (the
predictors' differentiable reference rollout can use them). These are readable reference implementations;
`vehicle.step_single_track` is the fast fused numba path for the single-track model and is tested to agree
with them.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

Deriv = Callable[[np.ndarray, np.ndarray], np.ndarray]
StepFn = Callable[[Deriv, np.ndarray, np.ndarray, float], np.ndarray]


def euler_step(deriv: Deriv, x: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    """One explicit Euler step: x + dt f(x, u)."""
    return x + dt * deriv(x, u)


def rk4_step(deriv: Deriv, x: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    """One classical fourth-order Runge-Kutta step with u held over the step."""
    k1 = deriv(x, u)
    k2 = deriv(x + 0.5 * dt * k1, u)
    k3 = deriv(x + 0.5 * dt * k2, u)
    k4 = deriv(x + dt * k3, u)
    return x + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def rollout(step_fn: StepFn, deriv: Deriv, x0: np.ndarray, inputs: np.ndarray, dt: float) -> np.ndarray:
    """Open-loop rollout: x0 (N, n) and inputs (N, T, m) -> states (N, T + 1, n), x0 first.

    A single trajectory, x0 (n,) with inputs (T, m), gives (T + 1, n).
    """
    x = np.asarray(x0, dtype=np.float64)
    u = np.asarray(inputs, dtype=np.float64)
    single = x.ndim == 1
    if single:
        x, u = x[None], u[None]
    if x.ndim != 2 or u.ndim != 3 or u.shape[0] != x.shape[0]:
        raise ValueError(
            f"x0 must be (N, n) with inputs (N, T, m) (or (n,) with (T, m)), got {np.shape(x0)} and {np.shape(inputs)}"
        )
    out = np.empty((x.shape[0], u.shape[1] + 1, x.shape[1]))
    out[:, 0] = x
    for t in range(u.shape[1]):
        x = step_fn(deriv, x, u[:, t], dt)
        out[:, t + 1] = x
    return out[0] if single else out
