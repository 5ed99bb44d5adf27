"""Tests of the F1TENTH single-track model against the gym's reference vectors and closed-form facts."""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from f1race_env import vehicle as vh
from f1race_env.integrate import rk4_step
from f1race_env.vehicle import (
    BETA,
    DEFAULT_PARAMS,
    DELTA,
    PSI,
    PSI_DOT,
    STATE_DIM,
    STATE_NAMES,
    V,
    VehicleParams,
    constrain_inputs,
    highlevel_to_raw,
    kinematic_bicycle_derivative,
    single_track_derivative,
    step_single_track,
    step_single_track_highlevel,
    wrap_angle,
)

P = DEFAULT_PARAMS
REFERENCE = Path(__file__).parent / "data" / "f1tenth_st_reference.npz"


@pytest.fixture(scope="module")
def ref():
    with np.load(REFERENCE, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


# --------------------------------------------------------------------------------------------- parameters


def test_defaults_match_gym_reference(ref):
    for name, value in zip(ref["params_names"], ref["params_values"], strict=True):
        assert getattr(P, str(name)) == value, name


def test_param_tuple_mirrors_dataclass():
    names = [f.name for f in dataclasses.fields(VehicleParams)]
    tup = P.as_tuple()
    assert list(vh.ParamTuple._fields) == names
    assert tuple(tup) == tuple(getattr(P, n) for n in names)
    assert all(type(v) is float for v in tup)
    assert P.as_tuple() is tup  # cached
    assert vh._unpack(P._vector) == tup  # the vector the batched kernels take holds the same values
    # The per-car numba kernels accept the tuple directly.
    assert vh._constrain(0.0, 1.0, 10.0, 100.0, tup) == (P.sv_max, P.a_max)


def test_wheelbase_frozen_and_coercion():
    assert P.wheelbase == P.lf + P.lr
    with pytest.raises(dataclasses.FrozenInstanceError):
        P.m = 1.0
    p = VehicleParams(m=4, lf=np.float32(0.2))
    assert type(p.m) is float and p.m == 4.0
    assert p.wheelbase == pytest.approx(0.2 + P.lr)
    assert dataclasses.replace(P, mu=0.8).as_tuple().mu == 0.8


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"m": -1.0}, "m"),
        ({"lf": 0.0}, "lf"),
        ({"I": float("nan")}, "I"),
        ({"mu": float("inf")}, "mu"),
        ({"h": -0.1}, "h"),
        ({"width": -0.31}, "width"),
        ({"length": 0.0}, "length"),
        ({"s_min": 0.5}, "s_min"),
        ({"sv_min": 4.0}, "sv_min"),
        ({"v_min": 30.0}, "v_min"),
        ({"v_min": 1.0}, "v_min"),
        ({"kinematic_speed": 0.0}, "kinematic_speed"),
        ({"kinematic_speed": 25.0}, "kinematic_speed"),
        ({"a_max": -9.51}, "a_max"),
    ],
)
def test_params_validation_names_field_and_value(changes, field):
    value = changes[field]
    with pytest.raises(ValueError, match=re.escape(f"VehicleParams.{field}")) as info:
        VehicleParams(**changes)
    assert repr(float(value)) in str(info.value)


@pytest.mark.parametrize("bad", ["1.0", True, None])
def test_params_reject_non_numbers(bad):
    with pytest.raises(TypeError, match=r"VehicleParams\.mu"):
        VehicleParams(mu=bad)


def test_state_layout():
    assert STATE_DIM == len(STATE_NAMES) == 7
    assert [STATE_NAMES[i] for i in (vh.X, vh.Y, DELTA, V, PSI, PSI_DOT, BETA)] == list(STATE_NAMES)


# --------------------------------------------------------------------------------------------- derivative


def test_derivative_matches_gym_reference(ref):
    x, u = ref["deriv_x"], ref["deriv_u"]
    # The reference covers every branch, so a wrong branch or limit cannot hide.
    assert np.mean(x[:, V] < P.kinematic_speed) > 0.1 and np.any(x[:, V] < 0.0)
    assert np.any(x[:, V] > P.v_switch)
    assert np.any(np.isclose(np.abs(x[:, DELTA]), P.s_max))
    np.testing.assert_allclose(single_track_derivative(x, u), ref["deriv_dx"], rtol=1e-9, atol=1e-12)


def test_derivative_applies_constraints_inside(ref):
    x, u = ref["deriv_x"], ref["deriv_u"]
    dx = single_track_derivative(x, u)
    np.testing.assert_array_equal(dx[:, [DELTA, V]], constrain_inputs(x, u))
    assert not np.allclose(constrain_inputs(x, u), u)  # the limits are active in the reference


def test_single_row_and_broadcast_inputs(ref):
    x, u = ref["deriv_x"][:5], ref["deriv_u"][:5]
    batch = single_track_derivative(x, u)
    np.testing.assert_array_equal(single_track_derivative(x[2], u[2]), batch[2])
    assert single_track_derivative(x[2], u[2]).shape == (7,)
    np.testing.assert_array_equal(single_track_derivative(x, u[0])[3], single_track_derivative(x[3], u[0]))
    with pytest.raises(ValueError, match="states"):
        single_track_derivative(np.zeros((3, 6)), np.zeros((3, 2)))
    with pytest.raises(ValueError, match="inputs"):
        single_track_derivative(np.zeros((3, 7)), np.zeros((2, 2)))


def _kinematic_values(delta, v, params=P):
    """Slip angle and yaw rate of the kinematic (no tyre slip) model at the CoG."""
    beta = np.arctan(params.lr / params.wheelbase * np.tan(delta))
    return beta, v * np.cos(beta) * np.tan(delta) / params.wheelbase


def test_switch_uses_signed_speed():
    # Reversing at 2 m/s with a yaw rate that disagrees with the kinematic one: the gym v1.0.0 takes the
    # kinematic branch (signed test v < 0.5), so psi' is the kinematic yaw rate, not the state's psi_dot.
    # An abs(v) switch would take the dynamic branch and return psi' = psi_dot = 0.7.
    state = np.array([0.0, 0.0, 0.2, -2.0, 0.3, 0.7, 0.0])
    dx = single_track_derivative(state, np.zeros(2))
    _, yaw_rate = _kinematic_values(0.2, -2.0)
    assert dx[PSI] == pytest.approx(yaw_rate, rel=1e-12)
    assert abs(dx[PSI] - 0.7) > 1.0
    forward = state.copy()
    forward[V] = 2.0
    assert single_track_derivative(forward, np.zeros(2))[PSI] == 0.7  # dynamic branch: psi' = psi_dot


def test_continuity_across_low_speed_switch():
    # The kinematic branch drops the tyre-slip dynamics: it sets beta and psi_dot to their no-slip values
    # beta = atan(lr/L tan delta) and psi_dot = v cos(beta) tan(delta) / L. Only for such consistent states
    # do the two branches agree, and then only in the pose part [x, y, delta, v, psi]: psi_dot' and beta'
    # differ in kind (the kinematic branch gives the time derivatives of the no-slip values, the dynamic
    # one tyre forces, which vanish at zero slip), so the gym's model jumps there and we do not test them.
    rng = np.random.default_rng(7)
    n = 64
    ks = P.kinematic_speed
    eps = 1e-9
    delta = rng.uniform(P.s_min + 0.01, P.s_max - 0.01, n)
    psi = rng.uniform(-np.pi, np.pi, n)
    inputs = np.column_stack([rng.uniform(P.sv_min, P.sv_max, n), rng.uniform(-P.a_max, P.a_max, n)])
    pose = [vh.X, vh.Y, DELTA, V, PSI]

    def states(v, beta_offset=0.0):
        beta, yaw_rate = _kinematic_values(delta, v)
        return np.column_stack([np.zeros(n), np.zeros(n), delta, np.full(n, v), psi, yaw_rate, beta + beta_offset])

    below = single_track_derivative(states(ks - eps), inputs)
    above = single_track_derivative(states(ks), inputs)
    np.testing.assert_allclose(below[:, pose], above[:, pose], rtol=0, atol=1e-8)
    # Teeth: an inconsistent slip angle makes x', y' jump, so the agreement above is not automatic.
    below = single_track_derivative(states(ks - eps, 0.05), inputs)
    above = single_track_derivative(states(ks, 0.05), inputs)
    assert np.abs(below[:, :2] - above[:, :2]).max() > 1e-2


# --------------------------------------------------------------------------------------------- inputs

VSW = P.a_max * P.v_switch / 10.0


@pytest.mark.parametrize(
    ("delta", "v", "u", "expected"),
    [
        (P.s_max, 1.0, (1.0, 0.0), (0.0, 0.0)),  # at the steering limit, pushing out
        (P.s_max, 1.0, (-1.0, 0.0), (-1.0, 0.0)),  # at the limit, coming back
        (P.s_max, 1.0, (-10.0, 0.0), (P.sv_min, 0.0)),  # coming back, rate clipped
        (P.s_min, 1.0, (-1.0, 0.0), (0.0, 0.0)),
        (P.s_min, 1.0, (1.0, 0.0), (1.0, 0.0)),
        (P.s_max + 0.1, 1.0, (2.0, 0.0), (0.0, 0.0)),  # beyond the limit
        (0.0, 1.0, (10.0, 0.0), (P.sv_max, 0.0)),
        (0.0, 1.0, (-10.0, 0.0), (P.sv_min, 0.0)),
        (0.0, P.v_max, (0.0, 1.0), (0.0, 0.0)),  # at top speed, accelerating
        (0.0, P.v_max, (0.0, -1.0), (0.0, -1.0)),  # at top speed, braking
        (0.0, P.v_min, (0.0, -1.0), (0.0, 0.0)),  # at top reverse speed
        (0.0, P.v_min, (0.0, 1.0), (0.0, 1.0)),
        (0.0, P.v_max + 1.0, (0.0, 5.0), (0.0, 0.0)),
        (0.0, 1.0, (0.0, -100.0), (0.0, -P.a_max)),
        (0.0, 1.0, (0.0, 100.0), (0.0, P.a_max)),
        (0.0, P.v_switch, (0.0, 100.0), (0.0, P.a_max)),  # the limit drops only above v_switch
        (0.0, 10.0, (0.0, 100.0), (0.0, VSW)),  # above v_switch: a_max v_switch / v
        (0.0, 10.0, (0.0, VSW - 0.5), (0.0, VSW - 0.5)),
        (0.0, 10.0, (0.0, -100.0), (0.0, -P.a_max)),  # braking is not reduced
        (0.0, -4.9, (0.0, -100.0), (0.0, -P.a_max)),
    ],
)
def test_constraints_at_edges(delta, v, u, expected):
    state = np.array([0.0, 0.0, delta, v, 0.0, 0.0, 0.0])
    assert tuple(constrain_inputs(state, np.array(u))) == pytest.approx(expected, rel=1e-15, abs=0.0)


GAIN_UP, GAIN_DOWN = 10.0 * P.a_max / P.v_max, 10.0 * P.a_max / -P.v_min
REV_UP, REV_DOWN = 2.0 * P.a_max / P.v_max, 2.0 * P.a_max / -P.v_min


@pytest.mark.parametrize(
    ("delta", "v", "steer_cmd", "speed_cmd", "expected"),
    [
        (0.1, 2.0, 0.1 + 2e-4, 2.0, (P.sv_max, 0.0)),
        (0.1, 2.0, 0.1 - 2e-4, 2.0, (-P.sv_max, 0.0)),
        (0.1, 2.0, 0.1 + 5e-5, 2.0, (0.0, 0.0)),  # inside the dead band
        (0.0, 2.0, 0.0, 4.0, (0.0, GAIN_UP * 2.0)),  # forward, speeding up
        (0.0, 2.0, 0.0, 1.0, (0.0, -GAIN_DOWN)),  # forward, slowing down
        (0.0, -1.0, 0.0, 0.0, (0.0, REV_UP)),  # reversing, command towards forward
        (0.0, -1.0, 0.0, -3.0, (0.0, -2.0 * REV_DOWN)),  # reversing faster
        (0.0, 0.0, 0.0, 1.0, (0.0, REV_UP)),  # standing still uses the v <= 0 gains
    ],
)
def test_highlevel_to_raw(delta, v, steer_cmd, speed_cmd, expected):
    state = np.array([0.0, 0.0, delta, v, 0.0, 0.0, 0.0])
    raw = highlevel_to_raw(state, steer_cmd, speed_cmd)
    assert tuple(raw) == pytest.approx(expected, rel=1e-14, abs=0.0)


# --------------------------------------------------------------------------------------------- stepping


@pytest.mark.parametrize("method", ["rk4", "euler"])
def test_closed_loop_rollouts_match_gym_reference(ref, method):
    dt = float(ref["roll_dt"])
    steer, speed = ref["roll_cmd_steer"], ref["roll_cmd_speed"]
    states, inputs = ref[f"roll_{method}_states"], ref[f"roll_{method}_inputs"]
    x = ref["roll_x0"].copy()
    fused = x.copy()
    for t in range(steer.shape[1]):
        raw = highlevel_to_raw(x, steer[:, t], speed[:, t])
        np.testing.assert_allclose(raw, inputs[:, t], rtol=1e-9, atol=1e-9)
        x = step_single_track(x, raw, dt, method=method)
        np.testing.assert_allclose(x, states[:, t + 1], rtol=1e-9, atol=1e-9)
        fused = step_single_track_highlevel(fused, steer[:, t].copy(), speed[:, t].copy(), dt, method=method)
    np.testing.assert_allclose(fused, x, rtol=0, atol=1e-12)
    assert np.abs(states[:, -1, PSI]).max() > np.pi  # yaw is not wrapped in the reference, nor by us


def _fine_reference(x0, inputs, hold_time):
    """DOP853 (rtol = atol = 1e-12) through piecewise-constant inputs (N, pieces, 2), car by car."""
    x = x0.copy()
    for j in range(inputs.shape[1]):
        for i in range(x.shape[0]):
            sol = solve_ivp(
                lambda _t, s, u=inputs[i, j]: single_track_derivative(s, u),
                (0.0, hold_time),
                x[i],
                method="DOP853",
                rtol=1e-12,
                atol=1e-12,
            )
            x[i] = sol.y[:, -1]
    return x


def test_rk4_step_matches_fine_reference():
    # 1 s of random piecewise-constant inputs in the dynamic regime: speeds stay in [1, 8] m/s and the
    # steering well inside its limits, so no constraint switches on within a step.
    rng = np.random.default_rng(3)
    n, dt, hold, pieces = 6, 0.01, 10, 10
    x0 = np.column_stack(
        [
            rng.uniform(-5, 5, (n, 2)),
            rng.uniform(-0.1, 0.1, n),
            rng.uniform(3, 6, n),
            rng.uniform(-np.pi, np.pi, n),
            np.zeros((n, 2)),
        ]
    )
    inputs = np.stack([rng.uniform(-0.25, 0.25, (n, pieces)), rng.uniform(-2, 2, (n, pieces))], axis=-1)
    truth = _fine_reference(x0, inputs, hold * dt)

    def run(method, substeps):
        x = x0.copy()
        for k in range(hold * pieces):
            x = step_single_track(x, inputs[:, k // hold], dt, substeps=substeps, method=method)
        return np.abs(x - truth)

    pose = [vh.X, vh.Y, DELTA, V, PSI]
    err = run("rk4", 1)
    assert err[:, pose].max() <= 1e-6
    # The yaw-rate mode is fast (eigenvalue about -35/s at 3 m/s, h*lambda = 0.35), so at h = 0.01 its
    # RK4 error is a few 1e-6; two substeps bring the whole state under 1e-6.
    assert err.max() <= 1e-5
    assert run("rk4", 2).max() <= 1e-6
    assert run("euler", 1).max() > 1e-3  # the comparison is sharp enough to catch a first-order method


@pytest.mark.parametrize(
    ("method", "substeps", "lo", "hi"),
    [("rk4", (50, 100, 200, 400), 3.7, 4.3), ("euler", (400, 800, 1600, 3200), 0.9, 1.1)],
)
def test_convergence_order(method, substeps, lo, hi):
    # Smooth manoeuvre: steering ramps 0 -> 0.25 rad while accelerating from 4 m/s, dynamic branch all along.
    x0 = np.array([0.0, 0.0, 0.0, 4.0, 0.3, 0.0, 0.0])
    u = np.array([0.25, 1.0])
    truth = solve_ivp(
        lambda _t, s: single_track_derivative(s, u), (0.0, 1.0), x0, method="DOP853", rtol=1e-13, atol=1e-13
    ).y[:, -1]
    errors = [np.abs(step_single_track(x0, u, 1.0, substeps=k, method=method) - truth).max() for k in substeps]
    slope = np.polyfit(np.log(1.0 / np.array(substeps)), np.log(errors), 1)[0]
    assert lo <= slope <= hi, (slope, errors)


def test_highlevel_step_converts_once_then_holds():
    rng = np.random.default_rng(11)
    n = 50
    x = np.column_stack(
        [
            rng.normal(size=(n, 2)),
            rng.uniform(P.s_min, P.s_max, n),
            rng.uniform(-1, 8, n),
            rng.normal(size=n),
            rng.normal(scale=0.5, size=n),
            rng.normal(scale=0.1, size=n),
        ]
    )
    steer, speed = rng.uniform(-0.4, 0.4, n), rng.uniform(0, 8, n)
    for method in ("rk4", "euler"):
        expected = step_single_track(x, highlevel_to_raw(x, steer, speed), 0.02, substeps=3, method=method)
        got = step_single_track_highlevel(x, steer, speed, 0.02, substeps=3, method=method)
        np.testing.assert_array_equal(got, expected)
    # The general path (lists, float32, scalars, single rows) gives the same numbers as the fast one.
    fast = step_single_track_highlevel(x, steer, speed, 0.01)
    np.testing.assert_array_equal(step_single_track_highlevel(x.tolist(), steer.tolist(), speed, 0.01), fast)
    np.testing.assert_array_equal(step_single_track_highlevel(x[4], steer[4], speed[4], 0.01), fast[4])
    x32 = x.astype(np.float32)
    np.testing.assert_array_equal(
        step_single_track_highlevel(x32, steer, speed, 0.01),
        step_single_track_highlevel(x32.astype(np.float64), steer, speed, 0.01),
    )
    np.testing.assert_array_equal(
        step_single_track_highlevel(x, steer, speed, 1, substeps=np.int64(1)),
        step_single_track_highlevel(x, steer, speed, 1.0),
    )
    np.testing.assert_array_equal(
        step_single_track_highlevel(x[:3], 0.1, 2.0, 0.01),
        step_single_track_highlevel(x[:3], np.full(3, 0.1), np.full(3, 2.0), 0.01),
    )
    np.testing.assert_array_equal(step_single_track(x[4], highlevel_to_raw(x[4], steer[4], speed[4]), 0.01), fast[4])


@pytest.mark.parametrize("fn", ["raw", "highlevel"])
def test_step_validation(fn):
    x = np.zeros((3, 7))
    x[:, V] = 1.0

    def call(states=x, dt=0.01, substeps=1, method="rk4", n=3):
        if fn == "raw":
            return step_single_track(states, np.zeros((n, 2)), dt, substeps=substeps, method=method)
        return step_single_track_highlevel(states, np.zeros(n), np.ones(n), dt, substeps=substeps, method=method)

    assert call().shape == (3, 7)
    with pytest.raises(ValueError, match="method"):
        call(method="rk45")
    with pytest.raises(ValueError, match="substeps"):
        call(substeps=0)
    with pytest.raises(ValueError, match="substeps"):
        call(substeps=1.5)
    with pytest.raises(ValueError, match="dt"):
        call(dt=0.0)
    with pytest.raises(ValueError, match="dt"):
        call(dt=float("nan"))
    with pytest.raises(ValueError, match="states"):
        call(states=np.zeros((3, 5)))
    with pytest.raises(ValueError, match="steer_cmd|inputs"):
        call(n=2)


def test_yaw_is_continuous_not_wrapped():
    x = np.array([[0.0, 0.0, 0.0, 2.0, 3.0, 0.0, 0.0]])
    psi = []
    for _ in range(600):
        x = step_single_track_highlevel(x, np.array([0.3]), np.array([2.0]), 0.01)
        psi.append(x[0, PSI])
    psi = np.array(psi)
    assert psi.max() > 3.0 + 2.0 * np.pi
    assert np.abs(np.diff(psi)).max() < 0.1


# --------------------------------------------------------------------------------------------- kinematic


def test_kinematic_bicycle_follows_closed_form_circle():
    # Constant steering and speed: the CoG moves on a circle of radius R = lr / sin(beta), which equals
    # L / (cos(beta) tan(delta)) and sqrt(lr^2 + (L / tan delta)^2); the yaw rate is v / R (signed R).
    lr, wheelbase = P.lr, P.wheelbase
    for delta, v, theta0 in [(0.3, 2.0, 0.4), (-0.2, 1.0, -2.0), (P.s_max, 3.0, 1.0), (0.05, 6.0, 0.0)]:
        beta = math.atan(lr / wheelbase * math.tan(delta))
        radius = lr / math.sin(beta)
        assert radius == pytest.approx(wheelbase / (math.cos(beta) * math.tan(delta)), rel=1e-12)
        assert abs(radius) == pytest.approx(math.hypot(lr, wheelbase / math.tan(delta)), rel=1e-12)
        steps = 1000
        dt = 2.0 * math.pi * abs(radius) / v / steps
        pose = np.array([[1.0, -2.0, theta0, v]])
        control = np.array([[delta, 0.0]])
        centre = pose[0, :2] + radius * np.array([-math.sin(theta0 + beta), math.cos(theta0 + beta)])
        worst = 0.0
        for k in range(1, steps + 1):
            pose = rk4_step(lambda p, c: kinematic_bicycle_derivative(p, c), pose, control, dt)
            theta = theta0 + v * k * dt / radius
            exact = centre + radius * np.array([math.sin(theta + beta), -math.cos(theta + beta)])
            worst = max(worst, np.abs(pose[0, :2] - exact).max(), abs(pose[0, 2] - theta))
        assert worst < 1e-6
        np.testing.assert_allclose(pose[0], [1.0, -2.0, theta0 + math.copysign(2.0 * math.pi, delta), v], atol=1e-6)


def test_kinematic_bicycle_shapes():
    rng = np.random.default_rng(5)
    poses, controls = rng.normal(size=(3, 4, 4)), rng.normal(size=(3, 4, 2))
    out = kinematic_bicycle_derivative(poses, controls)
    assert out.shape == (3, 4, 4)
    np.testing.assert_array_equal(out[1, 2], kinematic_bicycle_derivative(poses[1, 2], controls[1, 2]))
    np.testing.assert_array_equal(out[..., 3], controls[..., 1])
    with pytest.raises(ValueError, match="poses"):
        kinematic_bicycle_derivative(np.zeros((2, 3)), np.zeros((2, 2)))


def test_wrap_angle():
    # nextafter(pi, 4): np.mod rounds up to exactly 2 pi there, so pi - mod(pi - a, 2 pi) alone gives -pi.
    a = np.array(
        [0.0, np.pi, -np.pi, 3 * np.pi, -3 * np.pi, 2 * np.pi, 1e-17, -1e-17, 7.0, -7.0, 1e6, np.nextafter(np.pi, 4.0)]
    )
    w = wrap_angle(a)
    assert np.all(w > -np.pi) and np.all(w <= np.pi)
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-9)
    np.testing.assert_allclose(np.sin(w), np.sin(a), atol=1e-9)
    assert w[1] == np.pi and w[2] == np.pi and w[3] == pytest.approx(np.pi)
    assert wrap_angle(7.0) == pytest.approx(7.0 - 2 * np.pi, rel=1e-15)
    assert isinstance(wrap_angle(1.0), float)
