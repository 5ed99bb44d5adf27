"""F1TENTH single-track vehicle model: parameters, input constraints, derivatives and fast stepping.

State per car (`STATE_DIM = 7`): `[x, y, delta, v, psi, psi_dot, beta]` -- CoG position, steering angle,
speed, yaw, yaw rate and slip angle at the CoG. Raw input per car: `[v_delta, a]` (steering rate,
longitudinal acceleration). The model, its limits and its high-level controller follow the F1TENTH gym
(v1.0.0) and are checked against reference vectors produced by it.

All public functions are pure and batched: numpy in, numpy out, float64, batch first; a single car may be
passed as a 1-D row and comes back as a 1-D row. The per-car work runs in numba kernels, never in a Python
loop per car. `VehicleParams` is the single source of truth for vehicle size, wheelbase and limits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import NamedTuple

import numpy as np
from numba import njit, types
from numba.extending import overload

from f1race_env.validation import coerce_finite_fields

__all__ = [
    "BETA",
    "DEFAULT_PARAMS",
    "DELTA",
    "GRAVITY",
    "INPUT_DIM",
    "INPUT_NAMES",
    "PSI",
    "PSI_DOT",
    "STATE_DIM",
    "STATE_NAMES",
    "STEER_DEADBAND",
    "V",
    "X",
    "Y",
    "ParamTuple",
    "VehicleParams",
    "constrain_inputs",
    "highlevel_to_raw",
    "kinematic_bicycle_derivative",
    "single_track_derivative",
    "step_single_track",
    "step_single_track_highlevel",
    "wrap_angle",
]

GRAVITY = 9.81
"""Gravitational acceleration in m/s^2, as in the F1TENTH gym."""

X, Y, DELTA, V, PSI, PSI_DOT, BETA = range(7)
STATE_DIM = 7
STATE_NAMES = ("x", "y", "delta", "v", "psi", "psi_dot", "beta")
INPUT_DIM = 2
INPUT_NAMES = ("v_delta", "a")

# Threshold of the high-level steering controller: below this angle error the steering rate is zero.
STEER_DEADBAND = 1e-4
#: Gains of the gym's P speed controller (`highlevel_to_raw`) in units of a_max / v_max when speeding up and
#: a_max / -v_min when slowing down: 10 while driving forward (v > 0), 2 while standing or reversing.
SPEED_GAIN_FORWARD = 10.0
SPEED_GAIN_REVERSE = 2.0


class ParamTuple(NamedTuple):
    """`VehicleParams` as a plain tuple of floats, the form numba kernels accept."""

    mu: float
    C_Sf: float
    C_Sr: float
    lf: float
    lr: float
    h: float
    m: float
    I: float
    s_min: float
    s_max: float
    sv_min: float
    sv_max: float
    v_switch: float
    a_max: float
    v_min: float
    v_max: float
    width: float
    length: float
    kinematic_speed: float


_POSITIVE = (
    "mu",
    "C_Sf",
    "C_Sr",
    "lf",
    "lr",
    "m",
    "I",
    "sv_max",
    "v_switch",
    "a_max",
    "v_max",
    "width",
    "length",
    "kinematic_speed",
)
_ORDERED = (("s_min", "s_max"), ("sv_min", "sv_max"), ("v_min", "v_max"))


@dataclass(frozen=True)
class VehicleParams:
    """F1TENTH 1/10-scale car (gym defaults). SI units, angles in radians.

    `kinematic_speed` is the speed below which the single-track model uses its kinematic branch.
    """

    mu: float = 1.0489
    C_Sf: float = 4.718
    C_Sr: float = 5.4562
    lf: float = 0.15875
    lr: float = 0.17145
    h: float = 0.074
    m: float = 3.74
    I: float = 0.04712
    s_min: float = -0.4189
    s_max: float = 0.4189
    sv_min: float = -3.2
    sv_max: float = 3.2
    v_switch: float = 7.319
    a_max: float = 9.51
    v_min: float = -5.0
    v_max: float = 20.0
    width: float = 0.31
    length: float = 0.58
    kinematic_speed: float = 0.5

    def __post_init__(self) -> None:
        coerce_finite_fields(self)
        for name in _POSITIVE:
            if not getattr(self, name) > 0.0:
                raise ValueError(f"VehicleParams.{name} must be > 0, got {getattr(self, name)!r}")
        if self.h < 0.0:
            raise ValueError(f"VehicleParams.h must be >= 0, got {self.h!r}")
        for lo, hi in _ORDERED:
            if not getattr(self, lo) < getattr(self, hi):
                raise ValueError(
                    f"VehicleParams.{lo} must be < {hi}, got {lo}={getattr(self, lo)!r}, {hi}={getattr(self, hi)!r}"
                )
        if not self.v_min < 0.0:
            raise ValueError(f"VehicleParams.v_min must be < 0 (it sets a braking gain), got {self.v_min!r}")
        if not self.kinematic_speed < self.v_max:
            raise ValueError(
                f"VehicleParams.kinematic_speed must be < v_max={self.v_max!r}, got {self.kinematic_speed!r}"
            )
        # Built once, so that no call converts them again. The batched kernels take the vector: numba
        # types an array argument faster than a named tuple (docs/performance.md).
        values = ParamTuple(*(getattr(self, f.name) for f in fields(self)))
        vector = np.array(values, dtype=np.float64)
        vector.flags.writeable = False
        object.__setattr__(self, "_tuple", values)
        object.__setattr__(self, "_vector", vector)

    @property
    def wheelbase(self) -> float:
        """Distance between the axles, lf + lr (m)."""
        return self.lf + self.lr

    def as_tuple(self) -> ParamTuple:
        """The parameters as a `ParamTuple` (cached; numba kernels take it)."""
        return self._tuple


DEFAULT_PARAMS = VehicleParams()


# ---------------------------------------------------------------------------------------------------------
# Per-car numba kernels (scalars in, tuples out)
# ---------------------------------------------------------------------------------------------------------


@njit(cache=True, inline="always")
def _constrain(delta, v, v_delta, a, p):
    """Gym input constraints: steering-rate and acceleration limits at the current state."""
    if (delta <= p.s_min and v_delta <= 0.0) or (delta >= p.s_max and v_delta >= 0.0):
        v_delta = 0.0
    elif v_delta < p.sv_min:
        v_delta = p.sv_min
    elif v_delta > p.sv_max:
        v_delta = p.sv_max
    upper = p.a_max * p.v_switch / v if v > p.v_switch else p.a_max
    if (v <= p.v_min and a <= 0.0) or (v >= p.v_max and a >= 0.0):
        a = 0.0
    elif a < -p.a_max:
        a = -p.a_max
    elif a > upper:
        a = upper
    return v_delta, a


@njit(cache=True, inline="always")
def _rhs(s, v_delta_raw, a_raw, p):
    """Single-track derivative of the state tuple `s`, constraints applied; returns a 7-tuple."""
    delta, v, psi, psi_dot, beta = s[2], s[3], s[4], s[5], s[6]
    v_delta, a = _constrain(delta, v, v_delta_raw, a_raw, p)
    lwb = p.lf + p.lr
    if v < p.kinematic_speed:
        # Kinematic branch, CoG reference: slip and yaw rate follow from the steering angle.
        tan_d = math.tan(delta)
        cos_d = math.cos(delta)
        ratio = p.lr / lwb
        b = math.atan(ratio * tan_d)
        b_dot = ratio * v_delta / (cos_d * cos_d * (1.0 + (ratio * tan_d) ** 2))
        cos_beta = math.cos(beta)
        psi_ddot = (
            a * cos_beta * tan_d - v * math.sin(beta) * tan_d * b_dot + v * cos_beta * v_delta / (cos_d * cos_d)
        ) / lwb
        return (
            v * math.cos(psi + b),
            v * math.sin(psi + b),
            v_delta,
            a,
            v * math.cos(b) * tan_d / lwb,
            psi_ddot,
            b_dot,
        )
    glr = GRAVITY * p.lr - a * p.h
    glf = GRAVITY * p.lf + a * p.h
    front = p.C_Sf * glr
    rear = p.C_Sr * glf
    inv_v = 1.0 / v
    psi_ddot = (
        p.mu
        * p.m
        / (p.I * lwb)
        * (
            p.lf * front * delta
            + (p.lr * rear - p.lf * front) * beta
            - (p.lf * p.lf * front + p.lr * p.lr * rear) * psi_dot * inv_v
        )
    )
    beta_dot = (
        p.mu * inv_v / lwb * (front * delta - (rear + front) * beta + (rear * p.lr - front * p.lf) * psi_dot * inv_v)
        - psi_dot
    )
    return (v * math.cos(psi + beta), v * math.sin(psi + beta), v_delta, a, psi_dot, psi_ddot, beta_dot)


@njit(cache=True)
def _highlevel(delta, v, steer_cmd, speed_cmd, p):
    """Gym conversion of (steering angle, speed) commands to raw (v_delta, a)."""
    err = steer_cmd - delta
    if err > STEER_DEADBAND:
        v_delta = p.sv_max
    elif err < -STEER_DEADBAND:
        v_delta = -p.sv_max
    else:
        v_delta = 0.0
    dv = speed_cmd - v
    gain = SPEED_GAIN_FORWARD if v > 0.0 else SPEED_GAIN_REVERSE
    kp = gain * p.a_max / p.v_max if dv > 0.0 else gain * p.a_max / (-p.v_min)
    return v_delta, kp * dv


@njit(cache=True, inline="always")
def _axpy(s, c, k):
    """s + c * k for 7-tuples."""
    return (
        s[0] + c * k[0],
        s[1] + c * k[1],
        s[2] + c * k[2],
        s[3] + c * k[3],
        s[4] + c * k[4],
        s[5] + c * k[5],
        s[6] + c * k[6],
    )


@njit(cache=True, inline="always")
def _add_scaled(acc, w, k):
    """acc + w * k for 7-tuples."""
    return (
        acc[0] + w * k[0],
        acc[1] + w * k[1],
        acc[2] + w * k[2],
        acc[3] + w * k[3],
        acc[4] + w * k[4],
        acc[5] + w * k[5],
        acc[6] + w * k[6],
    )


@njit(cache=True)
def _advance_car(states, i, v_delta, a, dt, substeps, rk4, p, out):
    """Integrate car i over dt in `substeps` equal classical RK4 (or explicit Euler) steps, raw input held,
    into out[i].

    The stages run in a loop around one derivative call: the arithmetic of the written-out formula
    s + h / 6 (k1 + 2 k2 + 2 k3 + k4), operation for operation, with one copy of the derivative to compile.
    """
    s = (states[i, 0], states[i, 1], states[i, 2], states[i, 3], states[i, 4], states[i, 5], states[i, 6])
    h = dt / substeps
    stages = 4 if rk4 else 1
    for _ in range(substeps):
        slope = s
        acc = s
        for stage in range(stages):
            x = s if stage == 0 else _axpy(s, (0.5 if stage < 3 else 1.0) * h, slope)
            slope = _rhs(x, v_delta, a, p)
            acc = slope if stage == 0 else _add_scaled(acc, 2.0 if stage < 3 else 1.0, slope)
        s = _axpy(s, h / 6.0, acc) if rk4 else _axpy(s, h, slope)
    for k in range(7):
        out[i, k] = s[k]


# ---------------------------------------------------------------------------------------------------------
# Batched numba kernels (one call covers all cars). They take the parameters as the float64 vector
# `VehicleParams._vector` (field order of ParamTuple) and write into a preallocated `out`.
# ---------------------------------------------------------------------------------------------------------


@njit(cache=True)
def _unpack(pv):
    """ParamTuple from its float64 vector."""
    return ParamTuple(
        pv[0],
        pv[1],
        pv[2],
        pv[3],
        pv[4],
        pv[5],
        pv[6],
        pv[7],
        pv[8],
        pv[9],
        pv[10],
        pv[11],
        pv[12],
        pv[13],
        pv[14],
        pv[15],
        pv[16],
        pv[17],
        pv[18],
    )


@njit(cache=True)
def _constrain_batch(states, inputs, pv, out):
    p = _unpack(pv)
    for i in range(states.shape[0]):
        out[i, 0], out[i, 1] = _constrain(states[i, 2], states[i, 3], inputs[i, 0], inputs[i, 1], p)


@njit(cache=True)
def _deriv_batch(states, inputs, pv, out):
    p = _unpack(pv)
    for i in range(states.shape[0]):
        s = (states[i, 0], states[i, 1], states[i, 2], states[i, 3], states[i, 4], states[i, 5], states[i, 6])
        f = _rhs(s, inputs[i, 0], inputs[i, 1], p)
        for k in range(7):
            out[i, k] = f[k]


@njit(cache=True)
def _highlevel_batch(states, steer_cmd, speed_cmd, pv, out):
    p = _unpack(pv)
    for i in range(states.shape[0]):
        out[i, 0], out[i, 1] = _highlevel(states[i, 2], states[i, 3], steer_cmd[i], speed_cmd[i], p)


# The stepping kernels are serial on purpose: a parallel (prange) twin was slower below 64 cars and much
# slower whenever another process kept a core busy (docs/performance.md).
@njit(cache=True)
def _step_raw(states, inputs, dt, pv, substeps, rk4, out):
    p = _unpack(pv)
    for i in range(states.shape[0]):
        _advance_car(states, i, inputs[i, 0], inputs[i, 1], dt, substeps, rk4, p, out)


@njit(cache=True)
def _step_hl(states, steer_cmd, speed_cmd, dt, pv, substeps, rk4, out):
    """Fused high-level step; returns False (writing nothing) when the shapes do not fit."""
    n = states.shape[0]
    if states.shape[1] != 7 or steer_cmd.shape[0] != n or speed_cmd.shape[0] != n or out.shape != (n, 7):
        return False
    p = _unpack(pv)
    for i in range(n):
        v_delta, a = _highlevel(states[i, 2], states[i, 3], steer_cmd[i], speed_cmd[i], p)
        _advance_car(states, i, v_delta, a, dt, substeps, rk4, p, out)
    return True


# ---------------------------------------------------------------------------------------------------------
# Public batched functions
# ---------------------------------------------------------------------------------------------------------

_METHODS = {"rk4": True, "euler": False}
_F64 = np.dtype(np.float64)


def _rows(a, width: int, name: str) -> tuple[np.ndarray, bool]:
    """`a` as a C-contiguous float64 (N, width) array, and whether it was a single 1-D row."""
    arr = np.ascontiguousarray(a, dtype=np.float64)
    if arr.ndim == 1 and arr.shape[0] == width:
        return arr[None, :], True
    if arr.ndim != 2 or arr.shape[1] != width:
        raise ValueError(f"{name} must have shape ({width},) or (N, {width}), got {arr.shape}")
    return arr, False


def _match(a, n: int, width: int | None, name: str) -> np.ndarray:
    """`a` broadcast to n rows ((n,) when width is None, else (n, width)) as contiguous float64."""
    arr = np.asarray(a, dtype=np.float64)
    shape = (n,) if width is None else (n, width)
    try:
        return np.ascontiguousarray(np.broadcast_to(arr, shape))
    except ValueError:
        raise ValueError(f"{name} must broadcast to shape {shape}, got {arr.shape}") from None


def _method(method: str) -> bool:
    try:
        return _METHODS[method]
    except (KeyError, TypeError):
        raise ValueError(f"method must be one of {sorted(_METHODS)}, got {method!r}") from None


def _check_step(dt: float, substeps: int) -> None:
    if not dt > 0.0 or not math.isfinite(dt):
        raise ValueError(f"dt must be a positive finite number, got {dt!r}")
    if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) or substeps < 1:
        raise ValueError(f"substeps must be an integer >= 1, got {substeps!r}")


def wrap_angle(a: float | np.ndarray) -> float | np.ndarray:
    """Wrap angles to (-pi, pi]."""
    arr = np.asarray(a, dtype=np.float64)
    out = np.pi - np.mod(np.pi - arr, 2.0 * np.pi)
    out = np.where(out <= -np.pi, out + 2.0 * np.pi, out)  # mod may round up to exactly 2 pi
    return float(out) if out.ndim == 0 else out


@overload(wrap_angle, jit_options={"cache": True})
def _wrap_angle_nopython(a):
    """Lets numba kernels call `vehicle.wrap_angle` on a scalar: its formula, bit for bit, to (-pi, pi]."""
    if isinstance(a, types.Float | types.Integer):

        def impl(a):
            out = np.pi - np.mod(np.pi - float(a), 2.0 * np.pi)
            return out + 2.0 * np.pi if out <= -np.pi else out

        return impl
    return None


def constrain_inputs(states: np.ndarray, inputs: np.ndarray, params: VehicleParams = DEFAULT_PARAMS) -> np.ndarray:
    """Raw inputs `[v_delta, a]` after the gym's steering and acceleration limits at `states`.

    Steering rate: 0 when pushing further past s_min/s_max, else clipped to [sv_min, sv_max].
    Acceleration: 0 when pushing further past v_min/v_max, else clipped to [-a_max, upper] with
    upper = a_max * v_switch / v above v_switch (no wheel spin) and a_max below.
    """
    x, single = _rows(states, STATE_DIM, "states")
    u = _match(inputs, x.shape[0], INPUT_DIM, "inputs")
    out = np.empty((x.shape[0], INPUT_DIM))
    _constrain_batch(x, u, params._vector, out)
    return out[0] if single else out


def single_track_derivative(
    states: np.ndarray, inputs: np.ndarray, params: VehicleParams = DEFAULT_PARAMS
) -> np.ndarray:
    """State derivative of the F1TENTH single-track model, input constraints applied inside.

    Dynamic (linear-tyre) branch for v >= kinematic_speed, kinematic CoG branch for v < kinematic_speed.
    The switch tests the signed speed, as the gym v1.0.0 does (`if V < 0.5`), so every reverse speed uses
    the kinematic branch; the dynamic branch's 1/v terms are meant for forward driving. (The older 0.x gym
    tested abs(v) with a rear-axle kinematic branch.) The reference vectors fix the v1.0.0 CoG kinematic
    branch but cannot tell the two switches apart: their negative speeds all lie in (-0.5, 0), where both
    choose the kinematic branch.
    """
    x, single = _rows(states, STATE_DIM, "states")
    u = _match(inputs, x.shape[0], INPUT_DIM, "inputs")
    out = np.empty((x.shape[0], STATE_DIM))
    _deriv_batch(x, u, params._vector, out)
    return out[0] if single else out


def kinematic_bicycle_derivative(
    poses: np.ndarray, controls: np.ndarray, params: VehicleParams = DEFAULT_PARAMS
) -> np.ndarray:
    """CoG kinematic bicycle: poses `[x, y, theta, v]`, controls `[steering_angle, accel]` -> d pose / dt.

    beta = atan(lr / L tan(delta)); x' = v cos(theta + beta); y' = v sin(theta + beta);
    theta' = v cos(beta) tan(delta) / L; v' = a. Any leading batch shape; no input limits.
    """
    poses = np.asarray(poses, dtype=np.float64)
    controls = np.asarray(controls, dtype=np.float64)
    if poses.shape[-1:] != (4,) or controls.shape[-1:] != (2,):
        raise ValueError(
            f"poses must have shape (..., 4) and controls (..., 2), got {poses.shape} and {controls.shape}"
        )
    theta, v = poses[..., 2], poses[..., 3]
    delta, accel = controls[..., 0], controls[..., 1]
    wheelbase = params.wheelbase
    tan_d = np.tan(delta)
    beta = np.arctan(params.lr / wheelbase * tan_d)
    heading = theta + beta
    return np.stack(
        np.broadcast_arrays(v * np.cos(heading), v * np.sin(heading), v * np.cos(beta) * tan_d / wheelbase, accel),
        axis=-1,
    )


def highlevel_to_raw(
    states: np.ndarray, steer_cmd: np.ndarray, speed_cmd: np.ndarray, params: VehicleParams = DEFAULT_PARAMS
) -> np.ndarray:
    """Gym controllers: (steering angle, speed) commands -> raw `[v_delta, a]` (before the limits).

    Steering: v_delta = sv_max * sign(err) when |err| > 1e-4, else 0 (bang-bang). Speed: a = kp (v_cmd - v)
    with kp = 10 a_max / v_max when speeding up and 10 a_max / (-v_min) when slowing down while v > 0;
    for v <= 0 (reversing or standing) the gains are 2 a_max / v_max (towards forward) and
    2 a_max / (-v_min) (towards reverse).
    """
    x, single = _rows(states, STATE_DIM, "states")
    n = x.shape[0]
    out = np.empty((n, INPUT_DIM))
    _highlevel_batch(
        x, _match(steer_cmd, n, None, "steer_cmd"), _match(speed_cmd, n, None, "speed_cmd"), params._vector, out
    )
    return out[0] if single else out


def step_single_track(
    states: np.ndarray,
    inputs: np.ndarray,
    dt: float,
    params: VehicleParams = DEFAULT_PARAMS,
    substeps: int = 1,
    method: str = "rk4",
) -> np.ndarray:
    """Advance all cars by dt with raw inputs held, in `substeps` RK4 or Euler steps. Yaw is not wrapped."""
    rk4 = _method(method)
    _check_step(dt, substeps)
    x, single = _rows(states, STATE_DIM, "states")
    n = x.shape[0]
    u = _match(inputs, n, INPUT_DIM, "inputs")
    out = np.empty((n, STATE_DIM))
    _step_raw(x, u, float(dt), params._vector, int(substeps), rk4, out)
    return out[0] if single else out


def step_single_track_highlevel(
    states: np.ndarray,
    steer_cmd: np.ndarray,
    speed_cmd: np.ndarray,
    dt: float,
    params: VehicleParams = DEFAULT_PARAMS,
    substeps: int = 1,
    method: str = "rk4",
) -> np.ndarray:
    """Advance all cars by one control period dt from (steering angle, speed) commands.

    The commands become raw inputs once (`highlevel_to_raw`, at the state at the start of the period);
    the raw input is then held over `substeps` RK4 or Euler steps. Yaw is not wrapped. This is the
    simulator's hot path: arrays of shape (N, 7), (N,), (N,), a float dt and an int substeps go straight
    to the kernel without any conversion.
    """
    rk4 = _METHODS.get(method) if method.__class__ is str else None
    try:
        fast = (
            rk4 is not None
            and dt.__class__ is float
            and 0.0 < dt < math.inf
            and substeps.__class__ is int
            and substeps >= 1
            and states.ndim == 2
            and steer_cmd.ndim == 1
            and speed_cmd.ndim == 1
            and states.dtype is _F64
            and steer_cmd.dtype is _F64
            and speed_cmd.dtype is _F64
        )
    except AttributeError:  # not arrays
        fast = False
    if fast:
        n = states.shape[0]
        out = np.empty((n, STATE_DIM))
        if _step_hl(states, steer_cmd, speed_cmd, dt, params._vector, substeps, rk4, out):
            return out
    # General path: validate and convert everything, then the same kernel.
    rk4 = _method(method)
    _check_step(dt, substeps)
    x, single = _rows(states, STATE_DIM, "states")
    n = x.shape[0]
    steer = _match(steer_cmd, n, None, "steer_cmd")
    speed = _match(speed_cmd, n, None, "speed_cmd")
    out = np.empty((n, STATE_DIM))
    _step_hl(x, steer, speed, float(dt), params._vector, int(substeps), rk4, out)
    return out[0] if single else out
