"""Differentiable, batched torch version of the F1TENTH single-track model (`f1race_env.vehicle`).

State (..., 7) = `[x, y, delta, v, psi, psi_dot, beta]` (CoG position, steering angle, speed, yaw, yaw rate,
slip angle at the CoG); raw input (..., 2) = `[v_delta, a]` (steering rate, longitudinal acceleration). The
equations, branches and limits are those of `f1race_env.vehicle.single_track_derivative` (the F1TENTH gym
v1.0.0 model); every vehicle constant is read from one `VehicleParams`.

Input constraints (`constrain_inputs`), applied inside the derivative at every integrator stage:

- steering rate: 0 when pushing further past a steering limit (delta <= s_min and v_delta <= 0, or
  delta >= s_max and v_delta >= 0), else clipped to [sv_min, sv_max];
- acceleration: 0 when pushing further past a speed limit (v <= v_min and a <= 0, or v >= v_max and a >= 0),
  else clipped to [-a_max, upper] with upper = a_max v_switch / v above v_switch (no wheel spin), a_max below.

Dynamic branch (v >= kinematic_speed), linear tyres, with L = lf + lr, glr = g lr - a h, glf = g lf + a h:

    x' = v cos(psi + beta), y' = v sin(psi + beta), delta' = v_delta, v' = a, psi' = psi_dot,
    psi_dot' = mu m / (I L) [lf C_Sf glr delta + (lr C_Sr glf - lf C_Sf glr) beta
                             - (lf^2 C_Sf glr + lr^2 C_Sr glf) psi_dot / v],
    beta' = mu / (v L) [C_Sf glr delta - (C_Sr glf + C_Sf glr) beta + (C_Sr glf lr - C_Sf glr lf) psi_dot / v]
            - psi_dot.

Kinematic branch (v < kinematic_speed, signed speed: every reverse speed takes it), CoG reference, with the
no-slip angle b = atan(lr / L tan delta) and b' = lr / L v_delta / (cos^2 delta (1 + (lr / L tan delta)^2)):

    x' = v cos(psi + b), y' = v sin(psi + b), delta' = v_delta, v' = a, psi' = v cos(b) tan(delta) / L,
    psi_dot' = (a cos(beta) tan(delta) - v sin(beta) tan(delta) b' + v cos(beta) v_delta / cos^2 delta) / L,
    beta' = b'.

Both branches are evaluated for every element and the result is chosen with `torch.where`; the dynamic
branch divides by a speed that is replaced by `kinematic_speed` where the kinematic branch is chosen (and the
acceleration limit by `v_switch` below it), so that the unused branch never produces inf or NaN, not even in
the backward pass. The limits are clamps and `torch.where`s: the model is differentiable almost everywhere
(subgradients at the clamps, zero gradient with respect to an input pushed past its limit) and jumps where the
branch switches, at v = kinematic_speed (psi_dot' and beta' differ in kind there, as in the gym).

`rollout` integrates raw inputs held over each step with `f1race_env.integrate.rk4_step` / `euler_step` in
`substeps` equal substeps, as `f1race_env.vehicle.step_single_track` does (same stage arithmetic; the yaw is
not wrapped and nothing is applied between substeps). `rollout_highlevel` converts (steering angle, speed)
commands to raw inputs once per step at the state at the start of the step (`highlevel_to_raw`, the gym's
bang-bang steering and P speed controllers), as `step_single_track_highlevel` does; its steering is
piecewise constant in the command, so no gradient flows to the steering command (the speed command and the
states do get gradients).

Any float dtype (float64 reproduces the numba model to rounding; float32 works too).
"""

from __future__ import annotations

import torch
from torch import Tensor

from f1race_env.integrate import euler_step, rk4_step
from f1race_env.layout import DT
from f1race_env.vehicle import (
    BETA,
    DEFAULT_PARAMS,
    DELTA,
    GRAVITY,
    INPUT_DIM,
    PSI,
    PSI_DOT,
    SPEED_GAIN_FORWARD,
    SPEED_GAIN_REVERSE,
    STATE_DIM,
    STEER_DEADBAND,
    V,
    VehicleParams,
)

__all__ = [
    "METHODS",
    "SingleTrack",
    "constrain_inputs",
    "derivative",
    "highlevel_to_raw",
    "rollout",
    "rollout_highlevel",
    "step",
]

METHODS = ("rk4", "euler")


def _split_inputs(state: Tensor, inputs: Tensor) -> tuple[Tensor, Tensor]:
    """`state` (..., 7) and `inputs` (..., 2) broadcast to one batch shape."""
    if state.shape[-1:] != (STATE_DIM,) or inputs.shape[-1:] != (INPUT_DIM,):
        raise ValueError(
            f"state must have shape (..., {STATE_DIM}) and inputs (..., {INPUT_DIM}), "
            f"got {tuple(state.shape)} and {tuple(inputs.shape)}"
        )
    batch = torch.broadcast_shapes(state.shape[:-1], inputs.shape[:-1])
    return state.expand(batch + (STATE_DIM,)), inputs.expand(batch + (INPUT_DIM,))


def constrain_inputs(state: Tensor, inputs: Tensor, params: VehicleParams = DEFAULT_PARAMS) -> Tensor:
    """Raw inputs (..., 2) `[v_delta, a]` after the gym's steering-rate and acceleration limits at `state` (..., 7).

    The torch twin of `f1race_env.vehicle.constrain_inputs` (module docstring).
    """
    state, inputs = _split_inputs(state, inputs)
    p = params
    delta, v = state[..., DELTA], state[..., V]
    v_delta, a = inputs[..., 0], inputs[..., 1]
    steer_blocked = ((delta <= p.s_min) & (v_delta <= 0.0)) | ((delta >= p.s_max) & (v_delta >= 0.0))
    v_delta = torch.where(steer_blocked, 0.0, v_delta.clamp(p.sv_min, p.sv_max))
    fast = v > p.v_switch
    # a_max v_switch / v above v_switch; the placeholder speed keeps the unused quotient finite below it. (A
    # Python number divided by a tensor is computed as number * (1 / tensor), one rounding more: divide tensors.)
    upper = torch.where(fast, v.new_tensor(p.a_max * p.v_switch) / torch.where(fast, v, p.v_switch), p.a_max)
    speed_blocked = ((v <= p.v_min) & (a <= 0.0)) | ((v >= p.v_max) & (a >= 0.0))
    a = torch.where(speed_blocked, 0.0, torch.minimum(a.clamp(min=-p.a_max), upper))
    return torch.stack([v_delta, a], dim=-1)


def derivative(state: Tensor, inputs: Tensor, params: VehicleParams = DEFAULT_PARAMS) -> Tensor:
    """d state / dt (..., 7) of the single-track model at `state` (..., 7) under raw `inputs` (..., 2).

    The input constraints are applied first (`constrain_inputs`), as in `f1race_env.vehicle.single_track_derivative`;
    then the kinematic branch for v < kinematic_speed and the dynamic one elsewhere (module docstring).
    """
    state, inputs = _split_inputs(state, inputs)
    p = params
    v_delta, a = constrain_inputs(state, inputs, p).unbind(-1)
    delta, v, psi, psi_dot, beta = (state[..., k] for k in (DELTA, V, PSI, PSI_DOT, BETA))
    lwb = p.lf + p.lr
    kinematic = v < p.kinematic_speed

    # Kinematic branch: slip and yaw rate follow from the steering angle.
    tan_d = torch.tan(delta)
    cos_d = torch.cos(delta)
    ratio = p.lr / lwb
    b = torch.atan(ratio * tan_d)
    cos_d2 = cos_d * cos_d
    b_dot = ratio * v_delta / (cos_d2 * (1.0 + (ratio * tan_d) ** 2))
    cos_beta = torch.cos(beta)
    kin_psi_ddot = (a * cos_beta * tan_d - v * torch.sin(beta) * tan_d * b_dot + v * cos_beta * v_delta / cos_d2) / lwb
    kin_heading = psi + b

    # Dynamic branch (linear tyres); 1 / v on a placeholder speed where the kinematic branch is chosen.
    glr = GRAVITY * p.lr - a * p.h
    glf = GRAVITY * p.lf + a * p.h
    front = p.C_Sf * glr
    rear = p.C_Sr * glf
    inv_v = 1.0 / torch.where(kinematic, p.kinematic_speed, v)
    dyn_psi_ddot = (
        p.mu
        * p.m
        / (p.I * lwb)
        * (
            p.lf * front * delta
            + (p.lr * rear - p.lf * front) * beta
            - (p.lf * p.lf * front + p.lr * p.lr * rear) * psi_dot * inv_v
        )
    )
    dyn_beta_dot = (
        p.mu * inv_v / lwb * (front * delta - (rear + front) * beta + (rear * p.lr - front * p.lf) * psi_dot * inv_v)
        - psi_dot
    )

    heading = torch.where(kinematic, kin_heading, psi + beta)
    return torch.stack(
        [
            v * torch.cos(heading),
            v * torch.sin(heading),
            v_delta,
            a,
            torch.where(kinematic, v * torch.cos(b) * tan_d / lwb, psi_dot),
            torch.where(kinematic, kin_psi_ddot, dyn_psi_ddot),
            torch.where(kinematic, b_dot, dyn_beta_dot),
        ],
        dim=-1,
    )


def highlevel_to_raw(
    state: Tensor, steer_cmd: Tensor | float, speed_cmd: Tensor | float, params: VehicleParams = DEFAULT_PARAMS
) -> Tensor:
    """Gym controllers: steering-angle and speed commands (...) at `state` (..., 7) -> raw inputs (..., 2).

    v_delta = sv_max sign(err) when |err| > STEER_DEADBAND (err = steer_cmd - delta), else 0; a = kp (speed_cmd - v)
    with kp = 10 a_max / v_max speeding up and 10 a_max / -v_min slowing down while v > 0, and gains 2 instead of
    10 for v <= 0. Before the limits (those apply inside `derivative`), as `f1race_env.vehicle.highlevel_to_raw`.
    """
    if state.shape[-1:] != (STATE_DIM,):
        raise ValueError(f"state must have shape (..., {STATE_DIM}), got {tuple(state.shape)}")
    p = params
    delta, v = state[..., DELTA], state[..., V]
    err = steer_cmd - delta
    dv = speed_cmd - v
    dtype = dv.dtype
    # Constants as tensors of the working dtype: torch.where of two Python floats would give float32.
    v_delta = p.sv_max * ((err > STEER_DEADBAND).to(dtype) - (err < -STEER_DEADBAND).to(dtype))
    speeding_up = dv > 0.0

    def gain(scale: float) -> Tensor:
        up, down = dv.new_tensor(scale * p.a_max / p.v_max), dv.new_tensor(scale * p.a_max / (-p.v_min))
        return torch.where(speeding_up, up, down)

    kp = torch.where(v > 0.0, gain(SPEED_GAIN_FORWARD), gain(SPEED_GAIN_REVERSE))
    v_delta, a = torch.broadcast_tensors(v_delta, kp * dv)
    return torch.stack([v_delta, a], dim=-1)


def _check_step(dt: float, substeps: int, method: str) -> None:
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if not dt > 0.0:
        raise ValueError(f"dt must be > 0, got {dt!r}")
    if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
        raise ValueError(f"substeps must be an integer >= 1, got {substeps!r}")


def step(
    state: Tensor,
    inputs: Tensor,
    params: VehicleParams = DEFAULT_PARAMS,
    dt: float = DT,
    substeps: int = 1,
    method: str = "rk4",
) -> Tensor:
    """Advance `state` (..., 7) by dt with raw `inputs` (..., 2) held, in `substeps` RK4 or Euler steps.

    The torch twin of `f1race_env.vehicle.step_single_track`; the yaw is not wrapped.
    """
    _check_step(dt, substeps, method)
    integrate = rk4_step if method == "rk4" else euler_step
    h = dt / substeps

    def deriv(x: Tensor, u: Tensor) -> Tensor:
        return derivative(x, u, params)

    for _ in range(substeps):
        state = integrate(deriv, state, inputs, h)
    return state


def _check_rollout(state0: Tensor, commands: Tensor, width: int | None, name: str) -> None:
    """state0 must be (B, 7) and `commands` (B, T) (width None) or (B, T, width)."""
    ndim = 2 if width is None else 3
    ok = (
        state0.ndim == 2
        and state0.shape[1] == STATE_DIM
        and commands.ndim == ndim
        and commands.shape[0] == state0.shape[0]
        and (width is None or commands.shape[2] == width)
    )
    if not ok:
        want = "(B, T)" if width is None else f"(B, T, {width})"
        raise ValueError(
            f"rollout needs state0 (B, {STATE_DIM}) and {name} {want}, got {tuple(state0.shape)} and "
            f"{tuple(commands.shape)}"
        )


def rollout(
    state0: Tensor,
    inputs: Tensor,
    params: VehicleParams = DEFAULT_PARAMS,
    dt: float = DT,
    substeps: int = 1,
    method: str = "rk4",
) -> Tensor:
    """Open-loop rollout: state0 (B, 7) and raw inputs (B, T, 2), each held over one step of dt -> the states
    (B, T, 7) after every step (state0 not repeated). Equals `step_single_track` iterated T times."""
    _check_rollout(state0, inputs, INPUT_DIM, "inputs")
    _check_step(dt, substeps, method)
    states = []
    x = state0
    for t in range(inputs.shape[1]):
        x = step(x, inputs[:, t], params, dt, substeps, method)
        states.append(x)
    if not states:
        return state0.new_empty((state0.shape[0], 0, STATE_DIM))
    return torch.stack(states, dim=1)


def rollout_highlevel(
    state0: Tensor,
    steer_cmd: Tensor,
    speed_cmd: Tensor,
    params: VehicleParams = DEFAULT_PARAMS,
    dt: float = DT,
    substeps: int = 1,
    method: str = "rk4",
) -> Tensor:
    """Closed-loop rollout from (steering angle, speed) commands (B, T) each: state0 (B, 7) -> states (B, T, 7).

    Every step converts the commands to raw inputs once, at the state at the start of the step
    (`highlevel_to_raw`), then holds them over the `substeps`: `step_single_track_highlevel` iterated T times.
    No gradient flows to `steer_cmd` (bang-bang steering).
    """
    _check_rollout(state0, steer_cmd, None, "steer_cmd")
    _check_rollout(state0, speed_cmd, None, "speed_cmd")
    if steer_cmd.shape != speed_cmd.shape:
        raise ValueError(f"steer_cmd and speed_cmd must have one shape, got {steer_cmd.shape} and {speed_cmd.shape}")
    _check_step(dt, substeps, method)
    states = []
    x = state0
    for t in range(steer_cmd.shape[1]):
        raw = highlevel_to_raw(x, steer_cmd[:, t], speed_cmd[:, t], params)
        x = step(x, raw, params, dt, substeps, method)
        states.append(x)
    if not states:
        return state0.new_empty((state0.shape[0], 0, STATE_DIM))
    return torch.stack(states, dim=1)


class SingleTrack(torch.nn.Module):
    """The raw-input rollout as a module with fixed parameters: forward(state0 (B, 7), inputs (B, T, 2)) -> (B, T, 7).

    Args:
        params: vehicle constants (default: the F1TENTH car).
        dt: step (s) over which each input is held.
        substeps: integrator substeps per step.
        method: "rk4" or "euler".
    """

    def __init__(
        self, params: VehicleParams = DEFAULT_PARAMS, dt: float = DT, substeps: int = 1, method: str = "rk4"
    ) -> None:
        super().__init__()
        _check_step(dt, substeps, method)
        self.params = params
        self.dt = float(dt)
        self.substeps = int(substeps)
        self.method = method

    def forward(self, state0: Tensor, inputs: Tensor) -> Tensor:
        return rollout(state0, inputs, self.params, self.dt, self.substeps, self.method)

    def extra_repr(self) -> str:
        return f"method={self.method!r}, dt={self.dt}, substeps={self.substeps}"
