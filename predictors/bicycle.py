"""Differentiable kinematic bicycle on prediction poses `p = [x, y, theta, v]` with controls `u = [delta, a]`.

Three variants of the surrogate dynamics, all with the wheelbase `L` as a parameter:

- ``"cog"`` (default): the standard kinematic bicycle referenced at the centre of gravity, identical to
  `f1race_env.vehicle.kinematic_bicycle_derivative` (the simulator's pose is the CoG):
  beta = atan(l_r / L tan delta), x' = v cos(theta + beta), y' = v sin(theta + beta),
  theta' = v cos(beta) tan(delta) / L, v' = a.
- ``"rear"``: the simple form referenced at the rear axle (beta = 0): x' = v cos theta, y' = v sin theta,
  theta' = v tan(delta) / L, v' = a.
- ``"paper"``: the equation as printed in the PCMP paper and run by the authors' code:
  x' = (v + L/2) cos theta, y' = (v + L/2) sin theta, theta' = v tan(delta) / L, v' = a. The L/2 is a
  dimensionally inconsistent constant speed offset (0.165 m/s for the F1TENTH car), kept so that its effect
  can be measured.

All three share one form, x' = (v + c) cos(theta + beta), y' = (v + c) sin(theta + beta),
theta' = v cos(beta) tan(delta) / L, v' = a, with (beta, c) = (atan(l_r / L tan delta), 0), (0, 0), (0, L/2).

Two rollouts integrate a control sequence from an initial pose with the control held over each step:

- `rollout_loop`: the textbook loop, one `f1race_env.integrate.rk4_step` / `euler_step` (they take torch
  tensors as well as numpy arrays) per time step over any derivative function (the reference; works for any
  dynamics model).
- `rollout`: the same numbers from a handful of tensor operations over the whole horizon. The right-hand
  side above does not depend on x or y, and v' = a does not depend on the state, so within every RK4 step
  the speeds of all four stages are known from the controls alone (v, v + h a / 2, v + h a), the heading
  increment is exact, h kappa (v + h a / 2) with kappa = cos(beta) tan(delta) / L, and the stage headings
  follow from a cumulative sum. The positions are then one more cumulative sum of the stage-weighted
  velocity components. This is classical RK4 (or Euler), not an approximation: tests check it against the
  loop and against the numpy model to 1e-10 in float64. It replaces T x 4 sequential derivative
  evaluations by about 30 vectorised operations, and its backward pass is written by hand (checked by
  gradcheck) instead of recording ~100 autograd nodes; this is what makes PCMP training fast on a CPU
  (figures: docs/performance.md). The slip angle is applied once per step to the stage sums rather than to
  every stage, and the (B, T, 4) output is written component-wise (`predictors.tensor_ops.stack_last`).

`rollout_numpy` is `rollout`'s forward pass as a numba kernel on numpy arrays, one sample and step at a time
with the same operations in the same order (cumulative sums accumulated in float64 as `torch.cumsum` does on
CPU): PCMP's `predict` path, where torch's per-op overhead would be most of the time at small batches. It
equals `rollout` to float32 rounding (tan, sin and cos come from the C library, not torch's).

Everything is batched: poses (B, 4), controls (B, T, 2) -> future poses (B, T, 4) (the initial pose is not
repeated in the output). Any float dtype; no input limits are applied (bound the controls upstream).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
from numba import njit
from torch import Tensor

from f1race_env.integrate import euler_step, rk4_step
from f1race_env.layout import DT
from f1race_env.vehicle import DEFAULT_PARAMS
from predictors.tensor_ops import stack_last

VARIANTS = ("cog", "rear", "paper")
INTEGRATORS = ("rk4", "euler")

#: Wheelbase and CoG-to-rear-axle distance of the F1TENTH car (from `VehicleParams`, the single source).
DEFAULT_WHEELBASE = DEFAULT_PARAMS.wheelbase
DEFAULT_REAR_AXLE = DEFAULT_PARAMS.lr

Deriv = Callable[[Tensor, Tensor], Tensor]


def check_variant(variant: str) -> str:
    if variant not in VARIANTS:
        raise ValueError(f"bicycle variant must be one of {VARIANTS}, got {variant!r}")
    return variant


def check_integrator(integrator: str) -> str:
    if integrator not in INTEGRATORS:
        raise ValueError(f"integrator must be one of {INTEGRATORS}, got {integrator!r}")
    return integrator


def resolve_geometry(wheelbase: float | None, rear_axle: float | None) -> tuple[float, float]:
    """(L, l_r) with defaults: L from `VehicleParams`, l_r keeping the F1TENTH ratio l_r / L when not given."""
    length = DEFAULT_WHEELBASE if wheelbase is None else float(wheelbase)
    if not length > 0.0:
        raise ValueError(f"wheelbase must be > 0, got {wheelbase!r}")
    rear = length * DEFAULT_REAR_AXLE / DEFAULT_WHEELBASE if rear_axle is None else float(rear_axle)
    if not 0.0 <= rear <= length:
        raise ValueError(f"rear_axle (CoG to rear axle) must lie in [0, wheelbase={length}], got {rear_axle!r}")
    return length, rear


def _slip_and_offset(tan_delta: Tensor, wheelbase: float, rear_axle: float, variant: str):
    """(cos beta, sin beta or None, speed offset c) of a variant; beta = 0 gives (1, None, c)."""
    if variant == "cog":
        u = (rear_axle / wheelbase) * tan_delta
        cos_beta = torch.rsqrt(1.0 + u * u)  # cos(atan u), without the slow atan / cos
        return cos_beta, u * cos_beta, 0.0
    return None, None, (0.5 * wheelbase if variant == "paper" else 0.0)


def derivative(
    poses: Tensor,
    controls: Tensor,
    wheelbase: float = DEFAULT_WHEELBASE,
    rear_axle: float = DEFAULT_REAR_AXLE,
    variant: str = "cog",
) -> Tensor:
    """d pose / dt for poses (..., 4) = [x, y, theta, v] and controls (..., 2) = [delta, a]."""
    check_variant(variant)
    theta, v = poses[..., 2], poses[..., 3]
    delta, accel = controls[..., 0], controls[..., 1]
    tan_d = torch.tan(delta)
    cos_beta, sin_beta, offset = _slip_and_offset(tan_d, wheelbase, rear_axle, variant)
    speed = v + offset
    cos_t, sin_t = torch.cos(theta), torch.sin(theta)
    if cos_beta is None:
        return torch.stack([speed * cos_t, speed * sin_t, v * tan_d / wheelbase, accel], dim=-1)
    cos_h = cos_t * cos_beta - sin_t * sin_beta  # cos(theta + beta)
    sin_h = sin_t * cos_beta + cos_t * sin_beta
    return torch.stack([speed * cos_h, speed * sin_h, v * cos_beta * tan_d / wheelbase, accel], dim=-1)


def rollout_loop(
    p0: Tensor,
    controls: Tensor,
    dt: float = DT,
    wheelbase: float = DEFAULT_WHEELBASE,
    rear_axle: float = DEFAULT_REAR_AXLE,
    variant: str = "cog",
    integrator: str = "rk4",
    deriv: Deriv | None = None,
) -> Tensor:
    """Reference rollout, one integrator step per control: p0 (B, 4), controls (B, T, m) -> (B, T, 4).

    `deriv(poses, controls)` defaults to the kinematic bicycle `derivative` of `variant`; any other batched
    derivative function may be passed.
    """
    step = rk4_step if check_integrator(integrator) == "rk4" else euler_step
    if deriv is None:
        check_variant(variant)

        def deriv(p: Tensor, u: Tensor) -> Tensor:
            return derivative(p, u, wheelbase, rear_axle, variant)

    poses = []
    p = p0
    for t in range(controls.shape[1]):
        p = step(deriv, p, controls[:, t], dt)
        poses.append(p)
    return torch.stack(poses, dim=1)


def _reverse_cumsum(g: Tensor) -> Tensor:
    """Adjoint of a cumulative sum over dim 1: out[:, j] = sum of g[:, i] for i >= j."""
    return g.flip(1).cumsum(1).flip(1)


def _rollout_forward(p0, controls, h, wheelbase, rear_axle, variant, rk4):
    """Forward pass of `rollout`: (poses (B, T, 4), tensors kept for the backward pass).

    Stage quantities are laid out as (K, B, T) (K = 4 RK4 stages, 1 for Euler) so that the stage sums are
    plain additions of contiguous blocks. The slip angle beta is held over a step, so the stage directions
    theta_k + beta are applied as one rotation by beta of the step's sums sum_k w_k (cos theta_k, sin theta_k)
    instead of rotating every stage.
    """
    x0, y0, theta0, v0 = p0.unsqueeze(2).unbind(1)  # (B, 1) each
    delta, accel = controls.unbind(2)
    # Speeds at the start, midpoint (stages 2 and 3) and end (stage 4) of every step.
    v_end = torch.cumsum(accel, 1).mul_(h).add_(v0)
    v_start = v_end - h * accel
    tan_d = torch.tan(delta)
    if variant == "cog":
        u = tan_d * (rear_axle / wheelbase)
        cos_b = torch.rsqrt(u * u + 1.0)  # cos(atan u): no slow atan / cos needed
        sin_b = u * cos_b
        hk = (cos_b * tan_d).mul_(h / wheelbase)  # h kappa, theta' = kappa v
    else:
        cos_b = sin_b = None
        hk = tan_d * (h / wheelbase)
    offset = 0.5 * wheelbase if variant == "paper" else 0.0
    if rk4:
        v_mid = torch.add(v_start, accel, alpha=0.5 * h)
        d_theta = hk * v_mid  # exact: theta' is linear in time within a step
    else:
        v_mid = v_start  # unused placeholder
        d_theta = hk * v_start
    theta_end = torch.cumsum(d_theta, 1).add_(theta0)
    theta_start = theta_end - d_theta
    if rk4:
        half = 0.5 * hk
        # Stage headings theta, theta + h/2 k1, theta + h/2 k2, theta + h k3 (the last is theta_end), and the
        # stage weights: RK4's h/6 (1, 2, 2, 1) times the stage speeds (+ the paper variant's offset).
        angles = torch.stack(
            [theta_start, torch.addcmul(theta_start, half, v_start), torch.addcmul(theta_start, half, v_mid), theta_end]
        )
        weights = torch.stack([v_start, v_mid, v_mid, v_end])
    else:
        angles, weights = theta_start.unsqueeze(0), v_start.unsqueeze(0).clone()
    if offset:
        weights.add_(offset)
    if rk4:
        weights[1:3].mul_(2.0)  # (1, 2, 2, 1) h / 6
    weights.mul_(h / 6.0 if rk4 else h)
    cos_a, sin_a = torch.cos(angles), torch.sin(angles)
    dx, dy = (weights * cos_a).sum(0), (weights * sin_a).sum(0)
    if cos_b is not None:  # directions theta + beta: rotate the step's sums by beta
        dx, dy = cos_b * dx - sin_b * dy, sin_b * dx + cos_b * dy
    poses = stack_last([dx.cumsum(1).add_(x0), dy.cumsum(1).add_(y0), theta_end, v_end])
    saved = (
        tan_d,
        tan_d if cos_b is None else cos_b,
        tan_d if sin_b is None else sin_b,
        hk,
        v_start,
        v_mid,
        cos_a,
        sin_a,
        weights,
    )
    return poses, saved


class _Rollout(torch.autograd.Function):
    """`rollout` with a hand-written backward pass."""

    @staticmethod
    def forward(ctx, p0, controls, h, wheelbase, rear_axle, variant, rk4):
        poses, saved = _rollout_forward(p0, controls, h, wheelbase, rear_axle, variant, rk4)
        ctx.save_for_backward(*saved)
        ctx.setup = (h, wheelbase, rear_axle, variant, rk4)
        return poses

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad):
        tan_d, cos_b, sin_b, hk, v_start, v_mid, cos_a, sin_a, weights = ctx.saved_tensors
        h, wheelbase, rear_axle, variant, rk4 = ctx.setup
        g_x, g_y, g_theta, g_v = grad.unbind(-1)
        # x = x0 + cumsum(dx), (dx, dy) = R(beta) sum_k w_k (cos theta_k, sin theta_k): adjoints of the
        # increments, of the unrotated sums (g_c, g_s) and of the stage weights and headings.
        g_dx, g_dy = _reverse_cumsum(g_x), _reverse_cumsum(g_y)
        if variant == "cog":
            g_c, g_s = cos_b * g_dx + sin_b * g_dy, cos_b * g_dy - sin_b * g_dx
        else:
            g_c, g_s = g_dx, g_dy
        g_w = torch.addcmul(g_c * cos_a, g_s, sin_a)
        g_psi = torch.addcmul(g_s * cos_a, g_c, sin_a, value=-1.0).mul_(weights)
        g_psi_total = g_psi.sum(0)  # also the gradient on beta, which every stage direction contains
        g_theta_end = g_theta + g_psi_total  # stages 1-3 reach theta_end through theta_start, stage 4 directly
        if rk4:
            g1, g2, g3, _ = g_psi.unbind(0)
            gw1, gw2, gw3, gw4 = g_w.unbind(0)
            g_d_theta = _reverse_cumsum(g_theta_end) - (g1 + g2 + g3)
            g_hk = 0.5 * (g2 * v_start + g3 * v_mid) + g_d_theta * v_mid
            g_v_mid = 0.5 * hk * g3 + (h / 3.0) * (gw2 + gw3) + hk * g_d_theta
            g_v_start = 0.5 * hk * g2 + (h / 6.0) * gw1 + g_v_mid
            g_v_end = g_v + (h / 6.0) * gw4 + g_v_start
            g_accel = (0.5 * h) * g_v_mid
        else:
            g_d_theta = _reverse_cumsum(g_theta_end) - g_psi_total
            g_hk = g_d_theta * v_start
            g_v_start = hk * g_d_theta + h * g_w[0]
            g_v_end = g_v + g_v_start
            g_accel = 0.0
        g_accel = g_accel - h * g_v_start + h * _reverse_cumsum(g_v_end)
        # h kappa and beta as functions of t = tan(delta); then dt / d delta = 1 + t^2.
        if variant == "cog":
            cos_b2 = cos_b * cos_b  # d(h kappa)/dt = h cos^3(beta) / L, d beta / dt = (l_r / L) cos^2(beta)
            g_tan = g_hk * cos_b2 * cos_b * (h / wheelbase) + g_psi_total * cos_b2 * (rear_axle / wheelbase)
        else:
            g_tan = g_hk * (h / wheelbase)
        g_delta = g_tan * (1.0 + tan_d * tan_d)
        g_p0 = None  # the initial pose is data when training a predictor: its gradient is rarely needed
        if ctx.needs_input_grad[0]:
            g_p0 = torch.stack([g_dx[:, 0], g_dy[:, 0], g_theta_end.sum(1), g_v_end.sum(1)], dim=-1)
        return g_p0, stack_last([g_delta, g_accel]), None, None, None, None, None


def rollout(
    p0: Tensor,
    controls: Tensor,
    dt: float = DT,
    wheelbase: float = DEFAULT_WHEELBASE,
    rear_axle: float = DEFAULT_REAR_AXLE,
    variant: str = "cog",
    integrator: str = "rk4",
) -> Tensor:
    """Kinematic bicycle rollout as whole-horizon tensor operations: p0 (B, 4), controls (B, T, 2) -> (B, T, 4).

    The same numbers as `rollout_loop` (the module docstring explains why the RK4 stages vectorise over
    time), with an analytic backward pass (checked by `torch.autograd.gradcheck` in the tests) that reuses
    the forward trigonometry instead of recording some 100 autograd nodes.
    """
    check_variant(variant)
    check_integrator(integrator)
    if (
        p0.ndim != 2
        or p0.shape[1] != 4
        or controls.ndim != 3
        or controls.shape[2] != 2
        or controls.shape[0] != p0.shape[0]
    ):
        raise ValueError(
            f"rollout needs p0 (B, 4) and controls (B, T, 2), got {tuple(p0.shape)} and {tuple(controls.shape)}"
        )
    args = (float(dt), float(wheelbase), float(rear_axle), variant, integrator == "rk4")
    if torch.is_grad_enabled() and (p0.requires_grad or controls.requires_grad):
        return _Rollout.apply(p0, controls, *args)
    return _rollout_forward(p0, controls, *args)[0]  # no graph needed: skip the autograd.Function


@njit(cache=True, error_model="numpy")
def _rollout_kernel(p0, controls, consts, variant, rk4, out):
    """`_rollout_forward` per sample and step; consts = (h, h / L, l_r / L, h / 2, speed offset, RK4's h / 6
    or Euler's h, 1, 1 / 2, 2) in the dtype of the poses. The cumulative sums run in float64 and are rounded
    to the output dtype at every step, as `torch.cumsum` on CPU."""
    h, h_over_l, rear_over_l, half_h, offset, scale = consts[0], consts[1], consts[2], consts[3], consts[4], consts[5]
    one, half, two = consts[6], consts[7], consts[8]
    rounded = np.empty(4, dtype=out.dtype)  # the sums rounded to the output dtype
    for b in range(p0.shape[0]):
        x0, y0, theta0, v0 = p0[b, 0], p0[b, 1], p0[b, 2], p0[b, 3]
        sum_a = sum_dtheta = sum_dx = sum_dy = 0.0
        for t in range(controls.shape[1]):
            delta, accel = controls[b, t, 0], controls[b, t, 1]
            sum_a += accel
            rounded[0] = sum_a
            v_end = rounded[0] * h + v0
            v_start = v_end - h * accel
            tan_d = np.tan(delta)
            cos_b = sin_b = one
            if variant == 0:  # "cog"
                u = tan_d * rear_over_l
                cos_b = one / np.sqrt(u * u + one)
                sin_b = u * cos_b
                hk = (cos_b * tan_d) * h_over_l
            else:
                hk = tan_d * h_over_l
            v_mid = v_start + half_h * accel
            d_theta = hk * v_mid if rk4 else hk * v_start
            sum_dtheta += d_theta
            rounded[1] = sum_dtheta
            theta_end = rounded[1] + theta0
            theta_start = theta_end - d_theta
            if rk4:
                half_hk = half * hk
                a1, a2, a3 = theta_start, theta_start + half_hk * v_start, theta_start + half_hk * v_mid
                w1, w2, w3, w4 = v_start, v_mid, v_mid, v_end
                if offset != 0.0:
                    w1, w2, w3, w4 = w1 + offset, w2 + offset, w3 + offset, w4 + offset
                w1, w2, w3, w4 = w1 * scale, (w2 * two) * scale, (w3 * two) * scale, w4 * scale
                dx = ((w1 * np.cos(a1) + w2 * np.cos(a2)) + w3 * np.cos(a3)) + w4 * np.cos(theta_end)
                dy = ((w1 * np.sin(a1) + w2 * np.sin(a2)) + w3 * np.sin(a3)) + w4 * np.sin(theta_end)
            else:
                w1 = v_start + offset if offset != 0.0 else v_start
                w1 = w1 * scale
                dx, dy = w1 * np.cos(theta_start), w1 * np.sin(theta_start)
            if variant == 0:  # directions theta + beta
                dx, dy = cos_b * dx - sin_b * dy, sin_b * dx + cos_b * dy
            sum_dx += dx
            sum_dy += dy
            rounded[2] = sum_dx
            rounded[3] = sum_dy
            out[b, t, 0] = rounded[2] + x0
            out[b, t, 1] = rounded[3] + y0
            out[b, t, 2] = theta_end
            out[b, t, 3] = v_end


def rollout_numpy(
    p0: np.ndarray,
    controls: np.ndarray,
    dt: float = DT,
    wheelbase: float = DEFAULT_WHEELBASE,
    rear_axle: float = DEFAULT_REAR_AXLE,
    variant: str = "cog",
    integrator: str = "rk4",
) -> np.ndarray:
    """`rollout` on numpy arrays without torch (module docstring): p0 (B, 4), controls (B, T, 2) -> (B, T, 4) in
    the dtype of p0 (float32 or float64)."""
    check_variant(variant)
    rk4 = check_integrator(integrator) == "rk4"
    p0 = np.ascontiguousarray(p0)
    if p0.dtype not in (np.float32, np.float64):
        raise ValueError(f"rollout_numpy needs float32 or float64 poses, got {p0.dtype}")
    controls = np.ascontiguousarray(controls, dtype=p0.dtype)
    if p0.ndim != 2 or p0.shape[1] != 4 or controls.ndim != 3 or controls.shape[2] != 2 or len(controls) != len(p0):
        raise ValueError(f"rollout needs p0 (B, 4) and controls (B, T, 2), got {p0.shape} and {controls.shape}")
    h = float(dt)
    offset = 0.5 * wheelbase if variant == "paper" else 0.0
    consts = np.array(
        [h, h / wheelbase, rear_axle / wheelbase, 0.5 * h, offset, h / 6.0 if rk4 else h, 1.0, 0.5, 2.0], p0.dtype
    )
    out = np.empty(controls.shape[:2] + (4,), dtype=p0.dtype)
    _rollout_kernel(p0, controls, consts, VARIANTS.index(variant), rk4, out)
    return out


class KinematicBicycle(torch.nn.Module):
    """The rollout as a module with fixed geometry: forward(p0 (B, 4), controls (B, T, 2)) -> (B, T, 4).

    Args:
        wheelbase: L (m); default from `VehicleParams`.
        rear_axle: CoG to rear axle l_r (m); default keeps the F1TENTH ratio l_r / L (used by "cog" only).
        variant: "cog", "rear" or "paper" (module docstring).
        integrator: "rk4" or "euler".
        dt: step (s).
        fused: use the vectorised `rollout` (default) or the step-by-step `rollout_loop`.
    """

    def __init__(
        self,
        wheelbase: float | None = None,
        rear_axle: float | None = None,
        variant: str = "cog",
        integrator: str = "rk4",
        dt: float = DT,
        fused: bool = True,
    ):
        super().__init__()
        self.wheelbase, self.rear_axle = resolve_geometry(wheelbase, rear_axle)
        self.variant = check_variant(variant)
        self.integrator = check_integrator(integrator)
        if not dt > 0.0:
            raise ValueError(f"dt must be > 0, got {dt!r}")
        self.dt = float(dt)
        self.fused = bool(fused)

    def forward(self, p0: Tensor, controls: Tensor) -> Tensor:
        fn = rollout if self.fused else rollout_loop
        return fn(p0, controls, self.dt, self.wheelbase, self.rear_axle, self.variant, self.integrator)

    def rollout_numpy(self, p0: np.ndarray, controls: np.ndarray) -> np.ndarray:
        """`forward` on numpy arrays with the numba kernel (`rollout_numpy`)."""
        return rollout_numpy(p0, controls, self.dt, self.wheelbase, self.rear_axle, self.variant, self.integrator)

    def extra_repr(self) -> str:
        return (
            f"variant={self.variant!r}, integrator={self.integrator!r}, wheelbase={self.wheelbase:.4f}, "
            f"rear_axle={self.rear_axle:.4f}, dt={self.dt}"
        )
