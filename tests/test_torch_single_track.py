"""Differentiable single-track model (predictors.single_track) against the numba model (f1race_env.vehicle) and
the F1TENTH gym's reference vectors: derivatives on both branches and at the limits, 60-step rollouts in float64
and float32, the high-level controllers, gradcheck, and finite gradients where the unused branch is singular."""

from pathlib import Path

import numpy as np
import pytest
import torch

from f1race_env import vehicle as vh
from f1race_env.vehicle import DEFAULT_PARAMS, VehicleParams
from predictors import single_track as st

P = DEFAULT_PARAMS
REFERENCE = Path(__file__).parent / "data" / "f1tenth_st_reference.npz"
DELTA, V = vh.DELTA, vh.V


@pytest.fixture(scope="module")
def ref():
    with np.load(REFERENCE, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


def _t(a, dtype=torch.float64, grad=False):
    return torch.tensor(np.asarray(a), dtype=dtype, requires_grad=grad)


def _random_states(rng, n):
    """States over every regime: reverse, standstill, the kinematic branch, the dynamic branch, above v_switch
    and beyond v_max; steering inside, exactly at and beyond its limits; some speeds exactly on the thresholds."""
    v = np.concatenate(
        [
            rng.uniform(P.v_min - 1.0, 0.0, n // 8),
            rng.uniform(0.0, P.kinematic_speed, n // 4),
            rng.uniform(P.kinematic_speed, P.v_switch, n // 4),
            rng.uniform(P.v_switch, P.v_max + 2.0, n - n // 8 - 2 * (n // 4)),
        ]
    )
    v[rng.choice(n, 40, replace=False)] = np.repeat([0.0, P.kinematic_speed, P.v_switch, P.v_min, P.v_max], 8)
    delta = rng.uniform(P.s_min - 0.1, P.s_max + 0.1, n)
    at_limit = rng.choice(n, n // 10, replace=False)
    delta[at_limit] = rng.choice([P.s_min, P.s_max], at_limit.size)
    return np.column_stack(
        [
            rng.uniform(-100, 100, (n, 2)),
            delta,
            rng.permutation(v),
            rng.uniform(-2 * np.pi, 2 * np.pi, n),
            rng.normal(0.0, 1.5, n),
            rng.normal(0.0, 0.2, n),
        ]
    )


def _random_inputs(rng, shape):
    """Raw inputs well beyond the limits (|v_delta| up to 2 sv_max, |a| up to 2 a_max), with some exact zeros."""
    u = np.stack([rng.uniform(-6.4, 6.4, shape), rng.uniform(-19.0, 19.0, shape)], axis=-1)
    u[rng.random(shape) < 0.05, 0] = 0.0
    u[rng.random(shape) < 0.05, 1] = 0.0
    return u


# --------------------------------------------------------------------------------------------- derivative


def test_derivative_equals_numba_model_on_both_branches_and_at_the_limits():
    rng = np.random.default_rng(0)
    x = _random_states(rng, 4000)
    u = _random_inputs(rng, (4000,))
    # Every branch and limit is exercised, so a wrong one cannot hide.
    v = x[:, V]
    assert np.mean(v < P.kinematic_speed) > 0.3 and np.mean(v < 0.0) > 0.1
    assert np.mean(v > P.v_switch) > 0.3 and np.any(v > P.v_max) and np.any(v == P.kinematic_speed)
    assert np.mean((x[:, DELTA] == P.s_max) | (x[:, DELTA] == P.s_min)) > 0.05
    limited = vh.constrain_inputs(x, u)
    assert np.mean(np.abs(limited - u) > 1e-3) > 0.3  # the limits change a good share of the inputs

    got = st.constrain_inputs(_t(x), _t(u)).numpy()
    np.testing.assert_array_equal(got, limited)
    expected = vh.single_track_derivative(x, u)
    got = st.derivative(_t(x), _t(u)).numpy()
    assert np.abs(got - expected).max() < 1e-10
    np.testing.assert_array_equal(got[:, [DELTA, V]], limited)  # the constraints apply inside


def test_derivative_batch_shapes_broadcast_and_float32():
    rng = np.random.default_rng(1)
    x = _random_states(rng, 120)
    u = _random_inputs(rng, (120,))
    flat = st.derivative(_t(x), _t(u))
    nested = st.derivative(_t(x).reshape(4, 30, 7), _t(u).reshape(4, 30, 2))
    assert nested.shape == (4, 30, 7)
    torch.testing.assert_close(nested.reshape(120, 7), flat, rtol=0, atol=0)
    one_input = st.derivative(_t(x), _t(u[7]))  # one input for every state
    torch.testing.assert_close(one_input[3], st.derivative(_t(x[3]), _t(u[7])), rtol=0, atol=0)
    # float32 stays float32 and agrees to float32 rounding, away from the thresholds (a state within
    # float32 rounding of a switch or limit may fall on the other side of it). One evaluation rounds terms of up
    # to ~100 (the yaw acceleration's tyre terms) to u = 6e-8: measured 1.1e-6 relative to 1 + |dx|, bound 1e-5.
    away = (np.abs(x[:, V] - P.kinematic_speed) > 1e-3) & (np.abs(x[:, V] - P.v_switch) > 1e-3)
    away &= (np.abs(np.abs(x[:, DELTA]) - P.s_max) > 1e-3) & (np.abs(x[:, V] - P.v_max) > 1e-3)
    away &= np.abs(x[:, V] - P.v_min) > 1e-3
    f32 = st.derivative(_t(x[away], torch.float32), _t(u[away], torch.float32))
    assert f32.dtype == torch.float32
    expected = vh.single_track_derivative(x[away], u[away])
    assert (np.abs(f32.double().numpy() - expected) / (1.0 + np.abs(expected))).max() < 1e-5
    with pytest.raises(ValueError, match="state"):
        st.derivative(torch.zeros(3, 6), torch.zeros(3, 2))


# --------------------------------------------------------------------------------------------- rollouts


def _rollout_case(seed, n=48, steps=60):
    """Initial states and input sequences over all regimes; cars 12-23 start at 0.5-2 m/s and brake hard, so
    that they slow through the low-speed threshold (and most go on into reverse)."""
    rng = np.random.default_rng(seed)
    q = n // 4
    v0 = np.concatenate(
        [
            rng.uniform(-2.0, P.kinematic_speed, q),
            rng.uniform(P.kinematic_speed, 2.0, q),
            rng.uniform(2.0, P.v_switch, q),
            rng.uniform(P.v_switch, 12.0, n - 3 * q),
        ]
    )
    x0 = np.column_stack(
        [
            rng.uniform(-50, 50, (n, 2)),
            rng.uniform(P.s_min, P.s_max, n),
            v0,
            rng.uniform(-np.pi, np.pi, n),
            rng.normal(0.0, 0.5, n),
            rng.normal(0.0, 0.05, n),
        ]
    )
    u = _random_inputs(rng, (n, steps))
    u[q : 2 * q, :, 1] = rng.uniform(-12.0, -3.0, (q, steps))
    return x0, u


def _numba_rollout(x0, u, dt, substeps, method):
    out = np.empty(u.shape[:2] + (7,))
    x = x0
    for t in range(u.shape[1]):
        x = vh.step_single_track(x, u[:, t], dt, substeps=substeps, method=method)
        out[:, t] = x
    return out


@pytest.mark.parametrize(("method", "substeps"), [("rk4", 1), ("euler", 1), ("rk4", 3), ("euler", 2)])
def test_rollout_equals_step_single_track_iterated(method, substeps):
    x0, u = _rollout_case(2)
    expected = _numba_rollout(x0, u, 0.01, substeps, method)
    # The batch covers the regimes: slowing through the threshold, steering hitting its limit, above v_switch.
    v = expected[..., V]
    crossed = (x0[:, V] > P.kinematic_speed) & (v[:, -1] < P.kinematic_speed)
    assert crossed.sum() >= 10
    assert np.any(np.abs(expected[..., DELTA]) >= P.s_max, axis=1).sum() >= 10
    assert np.any(v > P.v_switch, axis=1).sum() >= 10

    got = st.rollout(_t(x0), _t(u), P, 0.01, substeps, method)
    assert got.shape == (48, 60, 7) and got.dtype == torch.float64
    assert np.abs(got.numpy() - expected).max() < 1e-6
    module = st.SingleTrack(P, 0.01, substeps, method)
    torch.testing.assert_close(module(_t(x0), _t(u)), got, rtol=0, atol=0)

    # float32 (unit roundoff u = 2^-24 = 6e-8): the yaw acceleration is a difference of tyre-force terms of up
    # to ~100 rad/s^2 that nearly cancel around the quasi-steady yaw rate, so each evaluation carries ~100 u =
    # 6e-6 rad/s^2 of rounding, a few 1e-6 rad/s once integrated over the 0.6 s; on top, the state itself is
    # rounded at every step (60 roundings: ~60 u = 4e-6 relative). Measured at most 1.1e-5 relative to 1 + |x|
    # (yaw rate, Euler with 2 substeps), 5e-6 for the other components; the bound 5e-5 leaves a 5x margin.
    got32 = st.rollout(_t(x0, torch.float32), _t(u, torch.float32), P, 0.01, substeps, method)
    assert got32.dtype == torch.float32
    assert (np.abs(got32.double().numpy() - expected) / (1.0 + np.abs(expected))).max() < 5e-5


def test_rollout_validation():
    x0, u = _rollout_case(3, n=4, steps=5)
    x0, u = _t(x0), _t(u)
    with pytest.raises(ValueError, match="method"):
        st.rollout(x0, u, method="rk45")
    with pytest.raises(ValueError, match="substeps"):
        st.rollout(x0, u, substeps=0)
    with pytest.raises(ValueError, match="dt"):
        st.rollout(x0, u, dt=0.0)
    with pytest.raises(ValueError, match="state0"):
        st.rollout(x0[:3], u)
    with pytest.raises(ValueError, match="inputs"):
        st.rollout(x0, u[..., :1])
    assert st.rollout(x0, u[:, :0]).shape == (4, 0, 7)


# --------------------------------------------------------------------------------------------- high level


def test_highlevel_to_raw_equals_numba_controllers():
    rng = np.random.default_rng(4)
    n = 2000
    x = _random_states(rng, n)
    x[: n // 10, V] = 0.0  # standing still takes the v <= 0 gains
    steer = x[:, DELTA] + rng.choice([-1.0, 1.0], n) * rng.uniform(0.0, 3 * vh.STEER_DEADBAND, n)
    steer[rng.random(n) < 0.3] = rng.uniform(-0.5, 0.5)
    speed = x[:, V] + rng.uniform(-6.0, 6.0, n)
    expected = vh.highlevel_to_raw(x, steer, speed)
    # Both sides of the dead band, both gains on both sides of v = 0.
    assert np.mean(expected[:, 0] == 0.0) > 0.1 and np.mean(expected[:, 0] == P.sv_max) > 0.1
    assert np.mean(expected[:, 0] == -P.sv_max) > 0.1
    for forward in (x[:, V] > 0.0, x[:, V] <= 0.0):
        for up in (speed > x[:, V], speed < x[:, V]):
            assert np.sum(forward & up) > 50
    got = st.highlevel_to_raw(_t(x), _t(steer), _t(speed))
    np.testing.assert_array_equal(got.numpy(), expected)
    # float32: against the controllers at the float32-rounded inputs, where the decisions (signs of float32
    # differences) are exact; only the rounding of dv and kp dv remain (2 roundings, 1.2e-7 relative).
    x32, steer32, speed32 = (a.astype(np.float32) for a in (x, steer, speed))
    got32 = st.highlevel_to_raw(_t(x32, torch.float32), _t(steer32, torch.float32), _t(speed32, torch.float32))
    assert got32.dtype == torch.float32
    expected32 = vh.highlevel_to_raw(x32.astype(np.float64), steer32.astype(np.float64), speed32.astype(np.float64))
    clear = np.abs(np.abs(steer32.astype(np.float64) - x32[:, DELTA]) - vh.STEER_DEADBAND) > 1e-6
    assert clear.mean() > 0.95
    np.testing.assert_allclose(got32.double().numpy()[clear], expected32[clear], rtol=3e-7, atol=0)


@pytest.mark.parametrize(("method", "substeps"), [("rk4", 2), ("euler", 1)])
def test_rollout_highlevel_equals_step_single_track_highlevel_iterated(method, substeps):
    rng = np.random.default_rng(5)
    x0, _ = _rollout_case(6, n=16, steps=1)
    steer = np.repeat(rng.uniform(-0.5, 0.5, (16, 3)), 20, axis=1)
    speed = np.repeat(rng.uniform(-2.0, 9.0, (16, 3)), 20, axis=1)
    expected = np.empty((16, 60, 7))
    x = x0
    for t in range(60):
        x = vh.step_single_track_highlevel(x, steer[:, t].copy(), speed[:, t].copy(), 0.01, P, substeps, method)
        expected[:, t] = x
    got = st.rollout_highlevel(_t(x0), _t(steer), _t(speed), P, 0.01, substeps, method).numpy()
    assert np.abs(got - expected).max() < 1e-6


# --------------------------------------------------------------------------------------------- gym reference


def _gym_params(ref):
    """The reference's parameters as a VehicleParams (the fields it does not list keep their defaults)."""
    return VehicleParams(**{str(k): float(v) for k, v in zip(ref["params_names"], ref["params_values"], strict=True)})


def test_derivative_matches_gym_reference(ref):
    x, u = ref["deriv_x"], ref["deriv_u"]
    assert np.mean(x[:, V] < P.kinematic_speed) > 0.1 and np.any(x[:, V] > P.v_switch)
    got = st.derivative(_t(x), _t(u), _gym_params(ref)).numpy()
    np.testing.assert_allclose(got, ref["deriv_dx"], rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("method", ["rk4", "euler"])
def test_rollouts_match_gym_reference(ref, method):
    params, dt = _gym_params(ref), float(ref["roll_dt"])
    x0, states, inputs = ref["roll_x0"], ref[f"roll_{method}_states"][:, 1:], ref[f"roll_{method}_inputs"]
    # Open loop through the gym's raw inputs (300 steps) ...
    got = st.rollout(_t(x0), _t(inputs), params, dt, 1, method).numpy()
    np.testing.assert_allclose(got, states, rtol=1e-9, atol=1e-9)
    # ... and closed loop from its high-level commands, which must reproduce those raw inputs on the way.
    got = st.rollout_highlevel(_t(x0), _t(ref["roll_cmd_steer"]), _t(ref["roll_cmd_speed"]), params, dt, 1, method)
    np.testing.assert_allclose(got.numpy(), states, rtol=1e-9, atol=1e-9)
    previous = torch.cat([_t(x0)[:, None], got[:, :-1]], dim=1)
    raw = st.highlevel_to_raw(previous, _t(ref["roll_cmd_steer"]), _t(ref["roll_cmd_speed"]), params)
    np.testing.assert_allclose(raw.numpy(), inputs, rtol=1e-9, atol=1e-9)


# --------------------------------------------------------------------------------------------- gradients


def _smooth_points(rng, n, v_range):
    """States and inputs strictly inside all limits and away from the branch switches, so that a 1e-6
    perturbation of gradcheck crosses no kink."""
    x = np.column_stack(
        [
            rng.uniform(-5, 5, (n, 2)),
            rng.uniform(-0.3, 0.3, n),
            rng.uniform(*v_range, n),
            rng.uniform(-np.pi, np.pi, n),
            rng.normal(0.0, 0.5, n),
            rng.normal(0.0, 0.05, n),
        ]
    )
    u = np.column_stack([rng.uniform(-2.5, 2.5, n), rng.uniform(-8.0, 8.0, n)])
    return x, u


@pytest.mark.parametrize(
    "v_range", [(0.05, 0.45), (-3.0, -0.5), (1.0, 7.0), (8.0, 15.0)], ids=["kinematic", "reverse", "dynamic", "fast"]
)
def test_derivative_gradcheck(v_range):
    rng = np.random.default_rng(7)
    x, u = _smooth_points(rng, 6, v_range)
    if v_range[0] > P.v_switch:
        u[:3, 1] = rng.uniform(12.0, 15.0, 3)  # clipped to the speed-dependent limit a_max v_switch / v
        assert np.all(vh.constrain_inputs(x[:3], u[:3])[:, 1] < u[:3, 1] - 1.0)
    assert np.array_equal(vh.constrain_inputs(x[3:], u[3:]), u[3:])  # the rest strictly inside the limits
    assert torch.autograd.gradcheck(lambda s, c: st.derivative(s, c), (_t(x, grad=True), _t(u, grad=True)))


@pytest.mark.parametrize("method", ["rk4", "euler"])
def test_rollout_gradcheck(method):
    rng = np.random.default_rng(8)
    x0, _ = _smooth_points(rng, 2, (2.0, 5.0))
    u = np.stack([rng.uniform(-2.0, 2.0, (2, 5)), rng.uniform(-4.0, 4.0, (2, 5))], axis=-1)
    # 5 steps of 0.01 s keep |delta| < 0.3 + 0.1 < s_max and 1.8 m/s < v < 5.2 m/s: no limit or switch reached.
    states = st.rollout(_t(x0), _t(u), method=method).numpy()
    assert np.abs(states[..., DELTA]).max() < P.s_max - 0.01
    assert states[..., V].min() > P.kinematic_speed + 1.0 and states[..., V].max() < P.v_switch
    assert torch.autograd.gradcheck(
        lambda s, c: st.rollout(s, c, P, 0.01, 1, method), (_t(x0, grad=True), _t(u, grad=True))
    )


def test_rollout_highlevel_gradcheck():
    # Gradients reach the states and the speed commands through the P speed controller; the bang-bang steering
    # is piecewise constant in its command, so the steering command's gradient is zero (gradcheck checks that
    # too). Commands 0.3 rad from the steering angle keep v_delta at +-sv_max over the 4 steps (away from the
    # dead band), speed errors of 0.1-1.5 m/s keep a = kp dv inside +-a_max and away from the gain switch at dv = 0.
    rng = np.random.default_rng(9)
    x0, _ = _smooth_points(rng, 2, (2.0, 5.0))
    x0[:, DELTA] = rng.uniform(-0.1, 0.1, 2)
    steer = x0[:, DELTA, None] + np.array([[0.3], [-0.3]]) + rng.uniform(-0.05, 0.05, (2, 4))
    speed = x0[:, V, None] + np.array([[1.0], [-0.25]]) + rng.uniform(-0.1, 0.1, (2, 4))
    raw = np.stack([vh.highlevel_to_raw(x0, steer[:, t], speed[:, t]) for t in range(4)], axis=1)
    assert np.all(np.abs(raw[..., 0]) == P.sv_max) and np.abs(raw[..., 1]).max() < P.a_max
    assert torch.autograd.gradcheck(
        lambda s, c, w: st.rollout_highlevel(s, c, w, P, 0.01, 1, "rk4"),
        (_t(x0, grad=True), _t(steer, grad=True), _t(speed, grad=True)),
    )


def test_gradients_finite_where_the_unused_branch_is_singular():
    # At standstill the dynamic branch's 1 / v and the acceleration limit's a_max v_switch / v are infinite;
    # torch.where alone would turn their zero upstream gradient into 0 * inf = NaN.
    x = np.array([[1.0, 2.0, 0.1, 0.0, 0.3, 0.2, 0.01], [0.0, 0.0, -0.2, 0.0, -1.0, 0.0, 0.0]])
    u = np.array([[1.0, 2.0], [-1.0, -3.0]])
    s, c = _t(x, grad=True), _t(u, grad=True)
    st.rollout(s, c[:, None].expand(2, 10, 2), method="rk4").sum().backward()
    assert torch.isfinite(s.grad).all() and torch.isfinite(c.grad).all()
    assert s.grad.abs().sum() > 0 and c.grad.abs().sum() > 0
    s = _t(x, grad=True)
    st.derivative(s, _t(u)).sum().backward()
    assert torch.isfinite(s.grad).all()


# --- the fused rollout (predictors.single_track_fused): forward kernel and hand-written backward -------------


def test_the_fused_forward_is_the_numba_models_steps_bit_for_bit():
    from predictors.single_track_fused import rollout_states

    rng = np.random.default_rng(11)
    state0, u = _random_states(rng, 200), _random_inputs(rng, (200, 60))
    states = rollout_states(state0, u)
    x = state0
    for t in range(60):
        x = vh.step_single_track(x, u[:, t], 0.01)
        np.testing.assert_array_equal(states[:, t + 1], x)


@pytest.mark.parametrize(
    "speeds, steps",
    [((P.kinematic_speed + 0.3, P.v_switch), 40), ((P.v_switch, P.v_max + 2.0), 40), ((0.02, 0.45), 8)],
    ids=["dynamic", "above v_switch", "kinematic"],
)
def test_the_fused_backward_equals_autograd_through_the_torch_model(speeds, steps):
    """The same vector-Jacobian products as autograd through `single_track.rollout`, in float64, for inputs that
    cross every limit. The speeds keep clear of the branch switch, where the model jumps."""
    from predictors.single_track_fused import fused_rollout

    rng = np.random.default_rng(12)
    state0 = _random_states(rng, 128)
    state0[:, V] = rng.uniform(*speeds, 128)
    state0[:, DELTA] = rng.uniform(P.s_min + 0.02, P.s_max - 0.02, 128)
    scale = 1.0 if speeds[0] > P.kinematic_speed else 0.1  # the kinematic branch: stay below its speed
    u = _random_inputs(rng, (128, steps)) * scale
    weights = _t(rng.normal(size=(128, steps, 7)))
    grads = []
    for rollout in (lambda x, v: st.rollout(x, v, P), lambda x, v: fused_rollout(x, v, P)):
        x, v = _t(state0, grad=True), _t(u, grad=True)
        out = rollout(x, v)
        (out * weights).sum().backward()
        grads.append((out.detach(), x.grad, v.grad))
    (ref_out, ref_x, ref_u), (out, gx, gu) = grads
    if speeds[0] < P.kinematic_speed:
        assert (ref_out[..., V] < P.kinematic_speed).all()  # the case stayed on its branch
    np.testing.assert_allclose(out.numpy(), ref_out.numpy(), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(gx.numpy(), ref_x.numpy(), rtol=1e-9, atol=1e-9 * np.abs(ref_x.numpy()).max())
    np.testing.assert_allclose(gu.numpy(), ref_u.numpy(), rtol=1e-9, atol=1e-9 * np.abs(ref_u.numpy()).max())


def test_the_fused_rollout_passes_gradcheck_and_keeps_the_dtype():
    from predictors.single_track_fused import fused_rollout

    rng = np.random.default_rng(13)
    state0 = _random_states(rng, 64)[:6]
    state0[:, V] = rng.uniform(1.0, 9.0, 6)
    state0[:, DELTA] = rng.uniform(-0.3, 0.3, 6)
    u = _random_inputs(rng, (6, 5)) * 0.3  # inside the limits: finite differences need smooth inputs
    assert torch.autograd.gradcheck(lambda x, v: fused_rollout(x, v, P), (_t(state0, grad=True), _t(u, grad=True)))
    out = fused_rollout(_t(state0, torch.float32), _t(u, torch.float32))
    assert out.dtype == torch.float32 and out.shape == (6, 5, 7)
    with pytest.raises(ValueError, match=r"state0 \(B, 7\) and inputs \(B, T, 2\)"):
        fused_rollout(_t(state0[:, :5]), _t(u))


def test_the_fused_rollout_returns_the_columns_asked_for_with_the_same_gradients():
    """`columns` (PCMP-ST's pose) gives exactly the full states' columns, in their order, and exactly the
    gradients of selecting them afterwards."""
    from predictors.single_track_fused import fused_rollout

    rng = np.random.default_rng(14)
    state0 = _random_states(rng, 64)  # every regime, at and beyond the limits
    u = _random_inputs(rng, (64, 20))
    columns = (0, 1, 4, 3)
    weights = _t(rng.normal(size=(64, 20, len(columns))), torch.float32)
    results = []
    for picked in (True, False):
        x, v = _t(state0, torch.float32, grad=True), _t(u, torch.float32, grad=True)
        out = fused_rollout(x, v, P, columns=columns) if picked else fused_rollout(x, v, P)[..., list(columns)]
        (out * weights).sum().backward()
        results.append((out.detach(), x.grad, v.grad))
    for a, b in zip(*results, strict=True):
        assert torch.equal(a, b)
    with pytest.raises(ValueError, match="columns must be state columns in \\[0, 7\\), got \\(0, 7\\)"):
        fused_rollout(_t(state0), _t(u), columns=(0, 7))
