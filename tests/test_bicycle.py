"""Differentiable kinematic bicycle (predictors.bicycle): agreement with the simulator's numpy model, the
closed-form circle, convergence order, analytic gradients, and finite gradients at saturated controls."""

import numpy as np
import pytest
import torch

from f1race_env.integrate import euler_step, rk4_step
from f1race_env.integrate import rollout as np_rollout
from f1race_env.vehicle import DEFAULT_PARAMS, kinematic_bicycle_derivative
from predictors import bicycle as bk
from predictors.pcmp import PAPER_BOUNDS, PCMPNet

L, LR = DEFAULT_PARAMS.wheelbase, DEFAULT_PARAMS.lr
NP_STEPS = {"rk4": rk4_step, "euler": euler_step}


def _random_case(seed: int, batch: int = 24, steps: int = 60, steer: float = 0.6, accel: float = 12.0):
    rng = np.random.default_rng(seed)
    p0 = np.column_stack(
        [rng.uniform(-300, 300, (batch, 2)), rng.uniform(-20, 20, batch), rng.uniform(0.0, 9.0, batch)]
    )
    u = np.stack([rng.uniform(-steer, steer, (batch, steps)), rng.uniform(-accel, accel, (batch, steps))], -1)
    return p0, u


def _numpy_rollout(p0, u, dt, integrator):
    deriv = lambda p, c: kinematic_bicycle_derivative(p, c, DEFAULT_PARAMS)  # noqa: E731
    return np_rollout(NP_STEPS[integrator], deriv, p0, u, dt)[:, 1:]


def _circle(p0, delta, t):
    """CoG kinematic bicycle at constant steering and speed: a circle of radius L / (cos beta tan delta)."""
    tan_d = np.tan(delta)
    beta = np.arctan(LR / L * tan_d)
    omega = p0[3] * np.cos(beta) * tan_d / L
    radius = p0[3] / omega
    a0 = p0[2] + beta
    return np.stack(
        [
            p0[0] + radius * (np.sin(a0 + omega * t) - np.sin(a0)),
            p0[1] - radius * (np.cos(a0 + omega * t) - np.cos(a0)),
            p0[2] + omega * t,
            np.full_like(t, p0[3]),
        ],
        axis=-1,
    )


@pytest.mark.parametrize("integrator", bk.INTEGRATORS)
def test_rollouts_equal_the_numpy_kinematic_model_in_float64(integrator):
    p0, u = _random_case(0)
    ref = _numpy_rollout(p0, u, 0.01, integrator)
    fused = bk.rollout(torch.tensor(p0), torch.tensor(u), 0.01, integrator=integrator).numpy()
    loop = bk.rollout_loop(torch.tensor(p0), torch.tensor(u), 0.01, integrator=integrator).numpy()
    assert fused.shape == loop.shape == (24, 60, 4)
    np.testing.assert_allclose(fused, ref, rtol=0, atol=1e-10)
    np.testing.assert_allclose(loop, ref, rtol=0, atol=1e-10)
    # and the derivative itself
    d = bk.derivative(torch.tensor(p0), torch.tensor(u[:, 0])).numpy()
    np.testing.assert_allclose(d, kinematic_bicycle_derivative(p0, u[:, 0], DEFAULT_PARAMS), rtol=0, atol=1e-12)


@pytest.mark.parametrize("variant", bk.VARIANTS)
@pytest.mark.parametrize("integrator", bk.INTEGRATORS)
def test_fused_rollout_equals_the_step_by_step_loop(variant, integrator):
    p0, u = _random_case(1, steer=1.3, accel=20.0)
    a = bk.rollout(torch.tensor(p0), torch.tensor(u), 0.02, 0.5, 0.2, variant, integrator)
    b = bk.rollout_loop(torch.tensor(p0), torch.tensor(u), 0.02, 0.5, 0.2, variant, integrator)
    np.testing.assert_allclose(a.numpy(), b.numpy(), rtol=0, atol=1e-10)


def test_paper_variant_adds_half_a_wheelbase_to_the_speed():
    p0 = torch.tensor([[1.0, 2.0, 0.3, 4.0]], dtype=torch.float64)
    u = torch.zeros(1, 60, 2, dtype=torch.float64)
    t = 0.01 * np.arange(1, 61)
    for variant, speed in (("paper", 4.0 + L / 2), ("cog", 4.0), ("rear", 4.0)):
        out = bk.rollout(p0, u, variant=variant).numpy()[0]
        np.testing.assert_allclose(out[:, 0], 1.0 + speed * np.cos(0.3) * t, atol=1e-12)
        np.testing.assert_allclose(out[:, 1], 2.0 + speed * np.sin(0.3) * t, atol=1e-12)
    # the measurable difference over the 0.6 s horizon: L/2 * 0.6 s = 0.099 m along the path
    diff = bk.rollout(p0, u, variant="paper") - bk.rollout(p0, u, variant="cog")
    assert float(torch.linalg.vector_norm(diff[0, -1, :2])) == pytest.approx(L / 2 * 0.6, rel=1e-9)


def test_rk4_follows_the_closed_form_circle_of_constant_steering():
    p0 = np.array([3.0, -2.0, 0.7, 6.0])
    out = bk.rollout(torch.tensor(p0[None]), torch.tensor(np.tile([0.4, 0.0], (1, 60, 1))), 0.01).numpy()[0]
    ref = _circle(p0, 0.4, 0.01 * np.arange(1, 61))
    np.testing.assert_allclose(out, ref, rtol=0, atol=1e-7)  # measured 1.6e-8 (global error ~ dt^4)
    assert np.abs(out[:, :2] - ref[:, :2]).max() > 1e-12  # a numerical solution, not the formula


@pytest.mark.parametrize("fused", [True, False])
@pytest.mark.parametrize(("integrator", "order"), [("rk4", 4.0), ("euler", 1.0)])
def test_convergence_order(integrator, order, fused):
    """Max position error on the circle over 0.96 s vs dt: log-log slope 4 for RK4 and 1 for Euler."""
    p0 = np.array([3.0, -2.0, 0.7, 6.0])
    fn = bk.rollout if fused else bk.rollout_loop
    dts = np.array([0.08, 0.04, 0.02, 0.01])
    errors = []
    for dt in dts:
        n = int(round(0.96 / dt))
        out = fn(
            torch.tensor(p0[None]), torch.tensor(np.tile([0.4, 0.0], (1, n, 1))), float(dt), integrator=integrator
        ).numpy()[0]
        errors.append(np.abs(out[:, :2] - _circle(p0, 0.4, dt * np.arange(1, n + 1))[:, :2]).max())
    slope = np.polyfit(np.log(dts), np.log(errors), 1)[0]
    assert slope == pytest.approx(order, abs=0.15), (slope, errors)


def test_convergence_order_with_acceleration_against_a_fine_reference():
    """Speed changing within every step (a spiral, no closed form): RK4 still converges at fourth order."""
    p0 = torch.tensor([[0.0, 0.0, 0.2, 2.0]], dtype=torch.float64)
    control = torch.tensor([0.3, 6.0], dtype=torch.float64)
    reference = bk.rollout_loop(p0, control.expand(1, 1536, 2), 0.96 / 1536)[0, -1]
    errors, dts = [], []
    for n in (12, 24, 48, 96):
        out = bk.rollout(p0, control.expand(1, n, 2), 0.96 / n)[0, -1]
        errors.append(float(torch.linalg.vector_norm(out[:2] - reference[:2])))
        dts.append(0.96 / n)
    slope = np.polyfit(np.log(dts), np.log(errors), 1)[0]
    assert slope == pytest.approx(4.0, abs=0.2), (slope, errors)


@pytest.mark.parametrize("variant", bk.VARIANTS)
@pytest.mark.parametrize("integrator", bk.INTEGRATORS)
def test_analytic_backward_passes_gradcheck(variant, integrator):
    p0, u = _random_case(2, batch=3, steps=9, steer=1.2, accel=15.0)
    p0 = torch.tensor(p0, requires_grad=True)
    u = torch.tensor(u, requires_grad=True)
    assert torch.autograd.gradcheck(lambda p, c: bk.rollout(p, c, 0.05, 0.4, 0.15, variant, integrator), (p0, u))


@pytest.mark.parametrize("variant", bk.VARIANTS)
def test_analytic_gradients_equal_autograd_through_the_loop(variant):
    p0, u = _random_case(3, batch=8, steps=60)
    outs = []
    for fn in (bk.rollout, bk.rollout_loop):
        p = torch.tensor(p0, requires_grad=True)
        c = torch.tensor(u, requires_grad=True)
        y = fn(p, c, variant=variant)
        loss = (y * torch.linspace(-1, 2, 4, dtype=torch.float64)).sum() + (y[..., :2] ** 2).mean()
        outs.append(torch.autograd.grad(loss, (p, c)))
    for a, b in zip(*outs, strict=True):
        np.testing.assert_allclose(a.numpy(), b.numpy(), rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("logit", [1e4, -1e4, 1e30])
def test_gradients_are_finite_through_a_60_step_rollout_at_saturated_controls(logit):
    torch.manual_seed(0)
    net = PCMPNet(n_features=5, context_dim=6, bounds=PAPER_BOUNDS)
    with torch.no_grad():
        net.head[-1].bias.fill_(logit)
        net.head[-1].bias[::3] = -logit  # mix both bounds
    history = torch.randn(16, 10, 5)
    history[..., :2] += 400.0  # world coordinates far from the origin
    history[..., 3] = history[..., 3].abs() * 3
    net.train()
    poses, controls = net.forward_with_controls(history, torch.randn(16, 6))
    steer_bound, accel_bound = PAPER_BOUNDS
    assert torch.isclose(controls[..., 0].abs(), torch.tensor(steer_bound)).all()  # saturated
    assert (controls[..., 1].abs() <= accel_bound).all()
    loss = poses.abs().mean() + poses[..., 2].abs().mean()
    loss.backward()
    grads = [p.grad for p in net.parameters()]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)
    assert torch.isfinite(poses).all()


@pytest.mark.parametrize("batch", [2, 512])
def test_the_speed_helpers_give_the_plain_torch_results(batch):
    from predictors.tensor_ops import stack_last, tiled

    parts = [torch.randn(batch, 60) for _ in range(4)]
    assert torch.equal(stack_last(parts), torch.stack(parts, dim=-1))
    x, w = torch.randn(batch, 60, 4), torch.randn(4)
    assert torch.equal(x * tiled(w, x), x * w)


def test_rollout_rejects_bad_arguments():
    p0 = torch.zeros(2, 4)
    with pytest.raises(ValueError, match="variant"):
        bk.rollout(p0, torch.zeros(2, 5, 2), variant="front")
    with pytest.raises(ValueError, match="integrator"):
        bk.rollout(p0, torch.zeros(2, 5, 2), integrator="rk45")
    with pytest.raises(ValueError, match=r"\(B, T, 2\)"):
        bk.rollout(p0, torch.zeros(3, 5, 2))
    with pytest.raises(ValueError, match="wheelbase"):
        bk.KinematicBicycle(wheelbase=0.0)
    with pytest.raises(ValueError, match="rear_axle"):
        bk.KinematicBicycle(wheelbase=0.3, rear_axle=0.5)


def test_module_geometry_defaults_come_from_vehicle_params():
    b = bk.KinematicBicycle()
    assert (b.wheelbase, b.rear_axle) == (DEFAULT_PARAMS.wheelbase, DEFAULT_PARAMS.lr)
    swept = bk.KinematicBicycle(wheelbase=1.0)  # the paper's wheelbase sweep keeps the axle ratio
    assert swept.rear_axle == pytest.approx(DEFAULT_PARAMS.lr / DEFAULT_PARAMS.wheelbase)
