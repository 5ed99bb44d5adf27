"""The single-track rollout in two numba kernels: forward steps and a hand-written backward (adjoint) pass.

`fused_rollout(state0 (B, 7), inputs (B, T, 2), params, dt)` gives the same states as
`predictors.single_track.rollout(..., method="rk4", substeps=1)`, differentiable with respect to `state0` and
the raw `inputs`, without building an autograd graph of thousands of small torch operations per step:

- **Forward**: `f1race_env.vehicle`'s own RK4 step of the single-track model (its `_rhs`, input constraints
  inside), in float64 whatever the tensors' dtype; the states after every step and the three inner stage
  states of every step are kept for the backward pass. `columns` picks the state columns returned (PCMP-ST
  needs the pose only), so that no gather of the (B, T, 7) states runs in torch, nor its backward.
- **Backward**: reverse-mode through each RK4 step. For x' = x + dt / 6 (k1 + 2 k2 + 2 k3 + k4) with
  k1 = f(x, u), k2 = f(x + dt/2 k1, u), k3 = f(x + dt/2 k2, u), k4 = f(x + dt k3, u), the adjoint of
  x' (lambda) gives the stages' adjoints g4 = dt/6 lambda, then for k = 4, 3, 2, 1 the vector-Jacobian product
  of f at that stage (`_rhs_vjp`: both branches, the limits as in `_constrain`) adds to the adjoints of x,
  of u and of the previous stage, at the stage states the forward pass kept.

`_rhs_vjp` differentiates `_rhs` by hand, branch by branch; the limits give subgradients as torch's clamps
and `where`s do (1 inside a clamp's range, 0 outside it, 0 for an input pushed past a limit). A test checks
the gradients against torch's autograd through `single_track.rollout` in float64, in both branches and at
the limits, and `torch.autograd.gradcheck` against finite differences.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from numba import njit
from torch import Tensor

from f1race_env.layout import DT
from f1race_env.vehicle import DEFAULT_PARAMS, GRAVITY, STATE_DIM, VehicleParams, _rhs, _unpack

#: Every column of the state.
ALL_COLUMNS = tuple(range(STATE_DIM))


def fused_rollout(
    state0: Tensor,
    inputs: Tensor,
    params: VehicleParams = DEFAULT_PARAMS,
    dt: float = DT,
    columns: tuple[int, ...] = ALL_COLUMNS,
) -> Tensor:
    """The state `columns` (B, T, len(columns); all 7 by default) after each of T RK4 steps of dt from `state0`
    (B, 7) with raw `inputs` (B, T, 2) held over each step (module docstring); differentiable with respect to
    both."""
    if state0.ndim != 2 or state0.shape[1] != STATE_DIM or inputs.ndim != 3 or inputs.shape[0] != state0.shape[0]:
        raise ValueError(
            f"fused_rollout needs state0 (B, 7) and inputs (B, T, 2), got {tuple(state0.shape)} and "
            f"{tuple(inputs.shape)}"
        )
    if inputs.shape[2] != 2 or not dt > 0:
        raise ValueError(f"inputs must be (B, T, 2) and dt > 0, got {tuple(inputs.shape)} and dt={dt!r}")
    if not columns or any(not 0 <= c < STATE_DIM for c in columns):
        raise ValueError(f"columns must be state columns in [0, {STATE_DIM}), got {columns!r}")
    return _FusedRollout.apply(state0, inputs, params, float(dt), np.asarray(columns, dtype=np.int64))


def rollout_states(state0: np.ndarray, inputs: np.ndarray, params: VehicleParams = DEFAULT_PARAMS, dt: float = DT):
    """float64 states (B, T + 1, 7), `state0` first, of the forward kernel (no autograd): bit for bit
    `f1race_env.vehicle.step_single_track` iterated T times."""
    return _run_forward(state0, inputs, params, dt, keep_stages=False)[0]


def _run_forward(state0, inputs, params: VehicleParams, dt: float, keep_stages: bool):
    """(states (B, T + 1, 7), stages (B, T, 3, 7) or an empty array) of the forward kernel, in float64."""
    u = np.ascontiguousarray(inputs, dtype=np.float64)
    states = np.empty((u.shape[0], u.shape[1] + 1, STATE_DIM))
    states[:, 0] = state0
    stages = np.empty(u.shape[:2] + (3, STATE_DIM) if keep_stages else (0, 0, 3, STATE_DIM))
    _forward(states, stages, u, float(dt), params._vector)
    return states, stages


class _FusedRollout(torch.autograd.Function):
    @staticmethod
    def forward(ctx, state0, inputs, params, dt, columns):
        u = np.ascontiguousarray(inputs.detach().numpy(), dtype=np.float64)
        states, stages = _run_forward(state0.detach().numpy(), u, params, dt, keep_stages=True)
        ctx.save_for_backward(torch.from_numpy(states), torch.from_numpy(stages), torch.from_numpy(u))
        ctx.params, ctx.dt, ctx.dtype, ctx.columns = params, dt, state0.dtype, columns
        return torch.from_numpy(states[:, 1:, columns]).to(state0.dtype)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad):
        states, stages, u = ctx.saved_tensors
        g = np.zeros(u.shape[:2] + (STATE_DIM,))
        g[..., ctx.columns] = grad.numpy()
        g_state0 = np.empty((u.shape[0], STATE_DIM))
        g_inputs = np.empty(u.shape)
        _backward(states.numpy(), stages.numpy(), u.numpy(), g, ctx.dt, ctx.params._vector, g_state0, g_inputs)
        return torch.from_numpy(g_state0).to(ctx.dtype), torch.from_numpy(g_inputs).to(ctx.dtype), None, None, None


# --- kernels -----------------------------------------------------------------------------------------------


@njit(cache=True, inline="always")
def _axpy(s, c, k):
    return (s[0] + c * k[0], s[1] + c * k[1], s[2] + c * k[2], s[3] + c * k[3], s[4] + c * k[4], s[5] + c * k[5],
            s[6] + c * k[6])  # fmt: skip


@njit(cache=True, inline="always")
def _row(a, i, t):
    return (a[i, t, 0], a[i, t, 1], a[i, t, 2], a[i, t, 3], a[i, t, 4], a[i, t, 5], a[i, t, 6])


@njit(cache=True, inline="always")
def _rk4_stages(s, vd, a, h, p):
    """The four stage states and slopes of one RK4 step from `s`."""
    x1 = s
    k1 = _rhs(x1, vd, a, p)
    x2 = _axpy(s, 0.5 * h, k1)
    k2 = _rhs(x2, vd, a, p)
    x3 = _axpy(s, 0.5 * h, k2)
    k3 = _rhs(x3, vd, a, p)
    x4 = _axpy(s, h, k3)
    k4 = _rhs(x4, vd, a, p)
    return x1, x2, x3, x4, k1, k2, k3, k4


@njit(cache=True)
def _forward(states, stages, u, h, pv):
    """RK4 steps from states[:, 0] into states[:, 1:]; the stage states x2, x3, x4 of every step into `stages`
    (B, T, 3, 7) unless it is empty."""
    p = _unpack(pv)
    keep = stages.shape[0] > 0
    for i in range(states.shape[0]):
        for t in range(u.shape[1]):
            s = _row(states, i, t)
            _, x2, x3, x4, k1, k2, k3, k4 = _rk4_stages(s, u[i, t, 0], u[i, t, 1], h, p)
            for k in range(7):
                states[i, t + 1, k] = s[k] + h / 6.0 * (k1[k] + 2.0 * k2[k] + 2.0 * k3[k] + k4[k])
                if keep:
                    stages[i, t, 0, k], stages[i, t, 1, k], stages[i, t, 2, k] = x2[k], x3[k], x4[k]


@njit(cache=True, inline="always")
def _combo(cx, x, cy, y):
    """cx x + cy y for 7-tuples."""
    return (cx * x[0] + cy * y[0], cx * x[1] + cy * y[1], cx * x[2] + cy * y[2], cx * x[3] + cy * y[3],
            cx * x[4] + cy * y[4], cx * x[5] + cy * y[5], cx * x[6] + cy * y[6])  # fmt: skip


@njit(cache=True)
def _backward(states, stages, u, grad, h, pv, g_state0, g_inputs):
    p = _unpack(pv)
    for i in range(states.shape[0]):
        lam = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # the adjoint of the state after step t
        for t in range(u.shape[1] - 1, -1, -1):
            lam = _combo(1.0, lam, 1.0, _row(grad, i, t))  # plus the loss's own gradient on that state
            vd, a = u[i, t, 0], u[i, t, 1]
            kept = stages[i]  # (T, 3, 7): this sample's stage states x2, x3, x4 of every step
            x1, x2, x3, x4 = _row(states, i, t), _row(kept, t, 0), _row(kept, t, 1), _row(kept, t, 2)
            # x' = x + h/6 (k1 + 2 k2 + 2 k3 + k4), stage k+1 evaluated at x + c h k_k: backwards from k4
            gx4, gvd4, ga4 = _rhs_vjp(x4, vd, a, _combo(h / 6.0, lam, 0.0, lam), p)
            gx3, gvd3, ga3 = _rhs_vjp(x3, vd, a, _combo(h / 3.0, lam, h, gx4), p)
            gx2, gvd2, ga2 = _rhs_vjp(x2, vd, a, _combo(h / 3.0, lam, 0.5 * h, gx3), p)
            gx1, gvd1, ga1 = _rhs_vjp(x1, vd, a, _combo(h / 6.0, lam, 0.5 * h, gx2), p)
            lam = _combo(1.0, _combo(1.0, lam, 1.0, gx1), 1.0, _combo(1.0, gx2, 1.0, _combo(1.0, gx3, 1.0, gx4)))
            g_inputs[i, t, 0] = gvd1 + gvd2 + gvd3 + gvd4
            g_inputs[i, t, 1] = ga1 + ga2 + ga3 + ga4
        for k in range(7):
            g_state0[i, k] = lam[k]


@njit(cache=True, inline="always")
def _constrain_vjp(delta, v, vd_raw, a_raw, p):
    """The constrained (v_delta, a) of `_constrain` and their derivatives: (v_delta, d v_delta / d v_delta_raw,
    a, d a / d a_raw, d a / d v)."""
    if (delta <= p.s_min and vd_raw <= 0.0) or (delta >= p.s_max and vd_raw >= 0.0):
        vd, dvd = 0.0, 0.0
    elif vd_raw < p.sv_min:
        vd, dvd = p.sv_min, 0.0
    elif vd_raw > p.sv_max:
        vd, dvd = p.sv_max, 0.0
    else:
        vd, dvd = vd_raw, 1.0
    fast = v > p.v_switch
    upper = p.a_max * p.v_switch / v if fast else p.a_max
    if (v <= p.v_min and a_raw <= 0.0) or (v >= p.v_max and a_raw >= 0.0):
        a, da, dav = 0.0, 0.0, 0.0
    elif a_raw < -p.a_max:
        a, da, dav = -p.a_max, 0.0, 0.0
    elif a_raw > upper:
        a, da, dav = upper, 0.0, (-p.a_max * p.v_switch / (v * v) if fast else 0.0)
    else:
        a, da, dav = a_raw, 1.0, 0.0
    return vd, dvd, a, da, dav


@njit(cache=True)
def _rhs_vjp(s, vd_raw, a_raw, g, p):
    """g^T d f / d s (a 7-tuple) and g^T d f / d (v_delta_raw, a_raw) of the single-track derivative f = `_rhs`
    at state `s` and raw inputs; the branch is `_rhs`'s."""
    delta, v, psi, psi_dot, beta = s[2], s[3], s[4], s[5], s[6]
    vd, dvd, a, da, dav = _constrain_vjp(delta, v, vd_raw, a_raw, p)
    lwb = p.lf + p.lr
    gd = gv = gpsi = gpd = gb = 0.0  # adjoints of delta, v, psi, psi_dot, beta
    gvd = g[2]  # delta' = v_delta
    ga = g[3]  # v' = a
    if v < p.kinematic_speed:
        tan_d, cos_d, sin_d = math.tan(delta), math.cos(delta), math.sin(delta)
        ratio = p.lr / lwb
        den = cos_d * cos_d + ratio * ratio * sin_d * sin_d  # cos^2 (1 + (ratio tan)^2)
        q = ratio / den  # d b / d delta
        dq = -ratio * 2.0 * sin_d * cos_d * (ratio * ratio - 1.0) / (den * den)
        b = math.atan(ratio * tan_d)
        sec2 = 1.0 / (cos_d * cos_d)
        head = psi + b
        ch, sh = math.cos(head), math.sin(head)
        # x' = v cos(psi + b), y' = v sin(psi + b)
        gv += g[0] * ch + g[1] * sh
        gpsi += -g[0] * v * sh + g[1] * v * ch
        gd += (-g[0] * v * sh + g[1] * v * ch) * q
        # psi' = v cos(b) tan(delta) / L
        cb, sb = math.cos(b), math.sin(b)
        gv += g[4] * cb * tan_d / lwb
        gd += g[4] * v / lwb * (-sb * q * tan_d + cb * sec2)
        # psi_dot' = (a cos(beta) tan - v sin(beta) tan q vd + v cos(beta) vd sec^2) / L
        cbe, sbe = math.cos(beta), math.sin(beta)
        w = g[5] / lwb
        ga += w * cbe * tan_d
        gvd += w * (-v * sbe * tan_d * q + v * cbe * sec2)
        gv += w * (-sbe * tan_d * q * vd + cbe * vd * sec2)
        gb += w * (-a * sbe * tan_d - v * cbe * tan_d * q * vd - v * sbe * vd * sec2)
        gd += w * (a * cbe * sec2 - v * sbe * vd * (sec2 * q + tan_d * dq) + v * cbe * vd * 2.0 * sec2 * tan_d)
        # beta' = q vd
        gvd += g[6] * q
        gd += g[6] * vd * dq
    else:
        head = psi + beta
        ch, sh = math.cos(head), math.sin(head)
        gv += g[0] * ch + g[1] * sh
        turn = -g[0] * v * sh + g[1] * v * ch
        gpsi += turn
        gb += turn
        gpd += g[4]  # psi' = psi_dot
        glr = GRAVITY * p.lr - a * p.h
        glf = GRAVITY * p.lf + a * p.h
        front, rear = p.C_Sf * glr, p.C_Sr * glf
        dfront, drear = -p.C_Sf * p.h, p.C_Sr * p.h  # d / d a
        inv_v = 1.0 / v
        # psi_dot' = K [lf front delta + (lr rear - lf front) beta - (lf^2 front + lr^2 rear) psi_dot / v]
        k5 = g[5] * p.mu * p.m / (p.I * lwb)
        damp = p.lf * p.lf * front + p.lr * p.lr * rear
        gd += k5 * p.lf * front
        gb += k5 * (p.lr * rear - p.lf * front)
        gpd += -k5 * damp * inv_v
        gv += k5 * damp * psi_dot * inv_v * inv_v
        ga += k5 * (
            p.lf * dfront * delta
            + (p.lr * drear - p.lf * dfront) * beta
            - (p.lf * p.lf * dfront + p.lr * p.lr * drear) * psi_dot * inv_v
        )
        # beta' = mu / (v L) [front delta - (rear + front) beta + (rear lr - front lf) psi_dot / v] - psi_dot
        k6 = g[6] * p.mu / lwb
        cross = rear * p.lr - front * p.lf
        bracket = front * delta - (rear + front) * beta + cross * psi_dot * inv_v
        gd += k6 * inv_v * front
        gb += -k6 * inv_v * (rear + front)
        gpd += k6 * inv_v * cross * inv_v - g[6]
        gv += -k6 * inv_v * inv_v * bracket - k6 * inv_v * cross * psi_dot * inv_v * inv_v
        ga += k6 * inv_v * (dfront * delta - (drear + dfront) * beta + (drear * p.lr - dfront * p.lf) * psi_dot * inv_v)
    gv += ga * dav  # the acceleration limit above v_switch depends on v
    return (0.0, 0.0, gd, gv, gpsi, gpd, gb), gvd * dvd, ga * da
