"""Tests of the generic integrators, and that the fused numba kernel agrees with them."""

from __future__ import annotations

from math import factorial
from pathlib import Path

import numpy as np
import pytest

from f1race_env.integrate import euler_step, rk4_step, rollout
from f1race_env.vehicle import single_track_derivative, step_single_track

REFERENCE = Path(__file__).parent / "data" / "f1tenth_st_reference.npz"


@pytest.fixture(scope="module")
def ref():
    with np.load(REFERENCE, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


def _linear_system(seed=0, n=3, m=2):
    rng = np.random.default_rng(seed)
    a, b = rng.normal(size=(n, n)), rng.normal(size=(n, m))
    return a, b, (lambda x, u: x @ a.T + u @ b.T)


def test_steps_on_linear_system_equal_their_taylor_polynomials():
    # For x' = A x + B u with u held, Euler is the degree-1 and RK4 exactly the degree-4 Taylor polynomial
    # of the exact step: x(h) = sum_k (hA)^k/k! x + sum_{k>=1} h^k A^(k-1)/k! B u.
    a, b, deriv = _linear_system()
    rng = np.random.default_rng(1)
    x, u, h = rng.normal(size=(5, 3)), rng.normal(size=(5, 2)), 0.1

    def taylor(order):
        out = x.copy()
        for k in range(1, order + 1):
            ak = np.linalg.matrix_power(a, k - 1)
            out = out + h**k / factorial(k) * (x @ (ak @ a).T + u @ (ak @ b).T)
        return out

    np.testing.assert_allclose(euler_step(deriv, x, u, h), taylor(1), rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(rk4_step(deriv, x, u, h), taylor(4), rtol=1e-13, atol=1e-14)
    assert np.abs(rk4_step(deriv, x, u, h) - taylor(5)).max() > 1e-8  # degree 4, not more


def test_input_is_held_over_the_step():
    def deriv(x, u):
        return u + 0.0 * x

    x, u = np.zeros((2, 2)), np.array([[1.0, -2.0], [0.5, 3.0]])
    np.testing.assert_array_equal(rk4_step(deriv, x, u, 0.5), 0.5 * u)
    np.testing.assert_array_equal(euler_step(deriv, x, u, 0.5), 0.5 * u)


def test_rollout_shapes_and_steps():
    _, _, deriv = _linear_system()
    rng = np.random.default_rng(2)
    x0, inputs = rng.normal(size=(4, 3)), rng.normal(size=(4, 6, 2))
    traj = rollout(rk4_step, deriv, x0, inputs, 0.05)
    assert traj.shape == (4, 7, 3)
    np.testing.assert_array_equal(traj[:, 0], x0)
    x = x0
    for t in range(6):
        x = rk4_step(deriv, x, inputs[:, t], 0.05)
        np.testing.assert_array_equal(traj[:, t + 1], x)
    single = rollout(euler_step, deriv, x0[1], inputs[1], 0.05)
    np.testing.assert_array_equal(single, rollout(euler_step, deriv, x0, inputs, 0.05)[1])
    with pytest.raises(ValueError, match="inputs"):
        rollout(rk4_step, deriv, x0, inputs[:2], 0.05)


@pytest.mark.parametrize("method", ["rk4", "euler"])
def test_generic_open_loop_rollout_reproduces_gym(ref, method):
    step = rk4_step if method == "rk4" else euler_step
    traj = rollout(step, single_track_derivative, ref["roll_x0"], ref[f"roll_{method}_inputs"], float(ref["roll_dt"]))
    np.testing.assert_allclose(traj, ref[f"roll_{method}_states"], rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize(("method", "step"), [("rk4", rk4_step), ("euler", euler_step)])
@pytest.mark.parametrize("substeps", [1, 4])
def test_numba_kernel_matches_generic_integrator(ref, method, step, substeps):
    # All 3000 reference states: both branches, steering limits, above v_switch, inputs past the limits.
    x, u, dt = ref["deriv_x"], ref["deriv_u"], 0.01
    expected = x
    for _ in range(substeps):
        expected = step(single_track_derivative, expected, u, dt / substeps)
    got = step_single_track(x, u, dt, substeps=substeps, method=method)
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12)
    assert np.abs(got - x).max() > 1e-3  # the states really moved
