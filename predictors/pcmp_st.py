"""PCMP-ST: PCMP (`predictors.pcmp`) with the F1TENTH single-track model as its physics layer.

The network, its bounding, the training loop (`predictors.train`) and save / load are PCMP's (`PCMPST` is a
`PCMP`, `PCMPSTNet` a `PCMPNet` that overrides only the physics). The physics layer is the differentiable
single-track model of `predictors.single_track` (slip, yaw rate, load transfer, the gym's input limits),
integrated with RK4 (default) or Euler at the sample time step from the last observed pose; the vehicle comes
from one `VehicleParams` (`vehicle=`; default the F1TENTH car), so a friction or wheelbase sweep is one
argument. Predictions are the model's poses [x, y, psi, v].

Controls (``controls``):

- ``"raw"`` (default): per step the raw inputs [steering rate v_delta, acceleration a], bounded as PCMP's,
  w tanh(z / 2) with w = (sv_max, a_max) of the `VehicleParams`.
- ``"highlevel"``: per step [steering angle command, speed command] (steering bounded by s_max, speed by the
  last observed speed +- v_max / SPEED_GAIN_FORWARD * 2, twice the speed error that saturates the gym's
  P controller), turned into raw inputs by the gym's controllers (`single_track.highlevel_to_raw`) at every
  step. Its steering is bang-bang, so no gradient reaches the steering command: only the speed learns.

Initial state: the model needs a start pose and the steering angle delta, yaw rate psi_dot and slip beta at
the last observed step, which the history (x, y, theta, v, d; noisy) does not hold.

Start pose (``start``):

- ``"fit"`` (default): the end values of least-squares lines through the history's x, y, theta and v
  (`predictors.start_pose.fitted_last_pose`, shared with PCMP): with the sensor noise sigma on every sample,
  its error is 0.59 sigma instead of sigma.
  (Every predictor here that starts from the last sample, the LSTM included, carries the full noise of that
  sample at the first horizon step: about 0.0125 m at sigma 0.01.)
- ``"last"``: the last (noisy) sample.

Hidden states (``initial_state``):

- ``"history"``: estimated from the history (`estimate_initial_state`, linear filters of the samples,
  `fit_filters`): psi_dot is the slope of a least-squares polynomial of degree ``fit_degree`` through the
  headings (at the last step); beta is the direction of the CoG velocity minus the heading, both from line
  fits at the middle of the window (one time for both; the slip varies slowly); delta follows from the
  kinematic relation psi_dot = v cos(beta) tan(delta) / L, clipped to the steering limits.
- ``"network"``: the history estimate plus corrections the network predicts (3 more head outputs, bounded by
  w tanh(z / 2) with w = `STATE_CORRECTION`).
- ``"network_pose"`` (default): as ``"network"``, and corrections to the start pose too (4 more outputs:
  along and across its heading, the heading, the speed; bounds `POSE_CORRECTION`).

How the choices were made. First (chicane track, `DatasetConfig(track="chicane", laps=0.5)`, "id" split:
4,917 training / 754 validation / 754 test samples; default training, seed 0, one thread; ADE in m on the
clean validation histories and on the test histories with sensor noise sigma 0.01, as the harness
evaluates; start from the last sample):

    6 epochs                          val (clean)   test (noisy)
    raw, history, degree 2              0.040         0.096
    raw, network, degree 2              0.039         0.098
    highlevel, history, degree 2        0.099         0.119   validation loss flat (0.466 -> 0.481)
    raw, history, degree 1 (*)          0.054         0.066
    raw, network, degree 1 (*)          0.045         0.063
    pcmp (kinematic bicycle)            0.056         0.068

    10 epochs, val_noise=True         val (clean)   val (noisy)   test (noisy)
    raw, history, degree 1              0.040         0.050         0.059
    raw, history, degree 1 (*)          0.042         0.050         0.059
    raw, history, degree 2              0.042         0.089         0.093

(*: an earlier estimate whose slip compared the window's mean velocity direction with the heading at the
end, a bias of 0.045 s x psi_dot; now both are taken at the middle.) Then the start pose, on the harness's
quick scale (speedway, the paper's grid, 43,344 windows, "id" split, 20 epochs, raw controls, degree 1; test
ADE and FDE in m, mean of noise seeds 0-4; training seeds 0 and 1):

    start, initial_state              ADE seed 0 / 1     FDE seed 0 / 1     error at step 1 / 10 / 60
    last, history (the old default)   0.0346 / 0.0346    0.0707 / 0.0694    0.0129 / 0.0171 / 0.0707
    fit, history                      0.0331 / 0.0326    0.0714 / 0.0706    0.0080 / 0.0133 / 0.0714
    fit, network                      0.0316 / 0.0323    0.0691 / 0.0707    0.0080 / 0.0127 / 0.0691
    fit, network_pose                 0.0306 / 0.0316    0.0657 / 0.0688    0.0084 / 0.0126 / 0.0657
    lstm (for reference)              0.0347 / 0.0351    0.0700 / 0.0716    0.0125 / 0.0160 / 0.0700

(the step errors are seed 0's). Fitting x, y and v but taking the heading from the last sample ("fit,
history" otherwise) gave 0.0335 against 0.0331 with the heading fitted too (seed 0). Hence:

- ``controls="raw"``: the high-level commands cannot learn to steer (bang-bang controller, zero gradient).
- ``fit_degree=1``: with the noise of the data (sigma 0.01 on theta every 0.01 s) the quadratic's yaw rate
  at the end has 0.33 rad/s mean error against 0.16 rad/s for the line, whose clean-data bias (it gives the
  yaw rate 0.045 s late: 0.13 rad/s mean error on chicane traces) the controls absorb better than noise.
- ``start="fit"`` and ``initial_state="network_pose"``: together 0.0035 m (10%) below the old default in
  both seeds. The harness's ablations (`benchmarks.run.plan.ABLATIONS`) measure both choices at the scale
  of the quick and paper profiles' side tables.

`predict` runs without torch's autograd: the network by PCMP's numba kernels, the estimate by a numba kernel,
the rollout by `f1race_env.vehicle.step_single_track` (float64), so every sample's prediction is the same
whatever the batch it is in; it equals the torch module's float32 forward pass to float32 rounding.

Speed: the raw-input RK4 rollout runs in `predictors.single_track_fused` (the numba model's steps forward, a
hand-written adjoint backward; the torch loop of `single_track.rollout` stays the reference and serves Euler
and the high-level controls). Figures (`benchmarks.perf_predictors`) are in docs/performance.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch
from numba import njit
from torch import Tensor, nn

from f1race_env.vehicle import (
    BETA,
    DEFAULT_PARAMS,
    DELTA,
    PSI,
    PSI_DOT,
    SPEED_GAIN_FORWARD,
    STATE_DIM,
    V,
    VehicleParams,
    step_single_track,
    step_single_track_highlevel,
)
from predictors import single_track as st
from predictors.base import DT
from predictors.neural import NeuralConfig
from predictors.pcmp import PCMP, PCMPNet
from predictors.single_track_fused import fused_rollout, rollout_states
from predictors.start_pose import POSE_CORRECTION, STARTS, Array, array_module, check_start, fit_filters

CONTROLS = ("raw", "highlevel")
INITIAL_STATES = ("history", "network", "network_pose")
#: Degree of the least-squares polynomials whose end-point derivatives estimate the yaw rate and velocity.
FIT_DEGREE = 1
#: Bounds of the network's corrections to the estimated (delta, psi_dot, beta) (initial_state "network" and
#: "network_pose").
STATE_CORRECTION = (0.1, 1.0, 0.05)
#: Pose columns [x, y, theta, v] of the single-track state.
POSE_COLUMNS = (0, 1, PSI, V)


def vehicle_params(vehicle: VehicleParams | dict | None) -> VehicleParams:
    """A `VehicleParams` from itself, a dict of its fields (a saved config) or None (the F1TENTH car)."""
    if vehicle is None:
        return DEFAULT_PARAMS
    if isinstance(vehicle, VehicleParams):
        return vehicle
    if isinstance(vehicle, dict):
        return VehicleParams(**vehicle)
    raise TypeError(f"vehicle must be a VehicleParams, a dict of its fields or None, got {type(vehicle).__name__}")


@njit(cache=True)
def _estimate_kernel(history, end, mid, wheelbase, s_min, s_max, min_speed, out):
    for b in range(history.shape[0]):
        last = history.shape[1] - 1
        x_last, y_last = np.float64(history[b, last, 0]), np.float64(history[b, last, 1])
        heading = psi_dot = vx = vy = 0.0
        for k in range(history.shape[1]):
            theta = np.float64(history[b, k, 2])
            psi_dot += end[1, k] * theta
            heading += mid[0, k] * theta
            vx += mid[1, k] * (np.float64(history[b, k, 0]) - x_last)
            vy += mid[1, k] * (np.float64(history[b, k, 1]) - y_last)
        c, s = math.cos(heading), math.sin(heading)
        beta = math.atan2(c * vy - s * vx, c * vx + s * vy) if math.hypot(vx, vy) > min_speed else 0.0
        speed = max(np.float64(history[b, last, 3]) * math.cos(beta), min_speed)
        delta = math.atan(psi_dot * wheelbase / speed)
        out[b, 0] = min(max(delta, s_min), s_max)
        out[b, 1] = psi_dot
        out[b, 2] = beta


def estimate_initial_state(
    history: np.ndarray, dt: float = DT, params: VehicleParams = DEFAULT_PARAMS, degree: int = FIT_DEGREE
) -> np.ndarray:
    """(B, 3) float64 [delta, psi_dot, beta] at the last step of histories (B, l, >= 4) [x, y, theta, v, ...]
    (module docstring): psi_dot at the end of a polynomial fit of `degree`; beta from line fits at the middle
    of the window (heading and velocity at one time; the slip varies slowly). Below `kinematic_speed` the slip
    is 0 and the steering angle uses that speed."""
    if history.ndim != 3 or history.shape[2] < 4 or history.shape[1] < degree + 1:
        raise ValueError(f"history must be (B, l > {degree}, >= 4), got {history.shape}")
    length = history.shape[1]
    out = np.empty((history.shape[0], 3))
    end = fit_filters(length, dt, degree)
    mid = fit_filters(length, dt, 1, at=-0.5 * (length - 1) * dt)
    _estimate_kernel(history, end, mid, params.wheelbase, params.s_min, params.s_max, params.kinematic_speed, out)
    return out


def initial_states(
    pose: Array, estimate: Array, correction: Array | None = None, params: VehicleParams = DEFAULT_PARAMS
) -> Array:
    """Single-track states (B, 7) at the last observed step: the start `pose` (B, 4) [x, y, theta, v]
    (`predictors.start_pose`) and the estimated [delta, psi_dot, beta] (B, 3) plus the network's `correction`
    (B, 3) if any, the steering angle clipped to its limits. Tensors or numpy arrays, all of one kind."""
    xp = array_module(pose)
    x, y, theta, v = (pose[..., k] for k in range(4))
    if correction is not None:
        estimate = estimate + correction
    delta, psi_dot, beta = (estimate[..., k] for k in range(3))
    columns = {0: x, 1: y, DELTA: xp.clip(delta, params.s_min, params.s_max), V: v, PSI: theta}
    columns.update({PSI_DOT: psi_dot, BETA: beta})
    return xp.stack([columns[k] for k in range(STATE_DIM)], -1)


@dataclass
class PCMPSTConfig(NeuralConfig):
    vehicle: Any = None
    controls: str = "raw"
    initial_state: str = "network_pose"
    fit_degree: int = FIT_DEGREE
    integrator: str = "rk4"
    start: str = "fit"

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.fit_degree not in (1, 2) or self.fit_degree >= self.history_len:
            raise ValueError(f"fit_degree must be 1 or 2 (and < history_len), got {self.fit_degree!r}")
        self.vehicle = vehicle_params(self.vehicle)
        for name, choices in (("controls", CONTROLS), ("initial_state", INITIAL_STATES), ("start", STARTS)):
            if getattr(self, name) not in choices:
                raise ValueError(f"{name} must be one of {choices}, got {getattr(self, name)!r}")
        if self.integrator not in st.METHODS:
            raise ValueError(f"integrator must be one of {st.METHODS}, got {self.integrator!r}")


def control_bounds(params: VehicleParams, controls: str) -> tuple[float, float]:
    """(w_1, w_2) of the network's outputs: (sv_max, a_max) for raw inputs, (s_max, speed offset) for commands."""
    if controls == "raw":
        return params.sv_max, params.a_max
    return params.s_max, 2.0 * params.v_max / SPEED_GAIN_FORWARD


class PCMPSTNet(PCMPNet):
    """PCMP's intent network + the single-track model: forward(history, context) -> world-frame poses (B, n, 4)."""

    def __init__(
        self,
        *network,
        dt: float = DT,
        params: VehicleParams = DEFAULT_PARAMS,
        controls: str = "raw",
        initial_state: str = "network_pose",
        integrator: str = "rk4",
        fit_degree: int = FIT_DEGREE,
        start: str = "fit",
    ):
        """`network`: the arguments of `PCMPNet.build_network` (n_features, context_dim, horizon, hidden, layers, mlp,
        context_mode, frame, standardize), as `PCMPST.network_args` gives them."""
        nn.Module.__init__(self)
        corrections = {"history": (), "network": STATE_CORRECTION, "network_pose": POSE_CORRECTION + STATE_CORRECTION}
        extra = len(corrections[initial_state])
        self.build_network(*network, extra_outputs=extra)
        self.params, self.dt, self.method, self.fit_degree = params, float(dt), integrator, int(fit_degree)
        self.highlevel = controls == "highlevel"
        self.start = check_start(start)
        self.register_buffer("bounds", torch.tensor(control_bounds(params, controls), dtype=torch.float32))
        self.register_buffer("correction_bounds", torch.tensor(corrections[initial_state], dtype=torch.float32))

    def _estimate(self, history: np.ndarray) -> np.ndarray:
        return estimate_initial_state(history, self.dt, self.params, self.fit_degree)

    def first_state(self, history: Array, correction: Array | None) -> Array:
        """(B, 7) the single-track state the rollout starts from: the start pose (`PCMPNet.first_pose`) and the
        estimated hidden states, with the bounded `correction` (B, 0, 3 or 7: pose corrections first) applied.
        Tensors (training) or float64 numpy arrays (`physics_numpy`), all of one kind."""
        if isinstance(history, np.ndarray):
            estimate = self._estimate(history)
        else:
            estimate = torch.from_numpy(self._estimate(history.detach().numpy())).to(history.dtype)
        n_pose = len(POSE_CORRECTION) if correction is not None and correction.shape[-1] > 3 else 0
        pose = self.first_pose(history, correction[:, :n_pose] if n_pose else None)
        state_correction = None if correction is None else correction[:, n_pose:]
        return initial_states(pose, estimate, state_correction, self.params)

    def physics(self, history: Tensor, u: Tensor, extra: Tensor | None) -> Tensor:
        state0 = self.first_state(history, self.correction(extra))
        if self.highlevel:
            speed = u[..., 1] + history[:, -1:, 3]
            states = st.rollout_highlevel(state0, u[..., 0], speed, self.params, self.dt, 1, self.method)
        elif self.method == "rk4":  # the fused kernels: the same poses, a hand-written backward
            return fused_rollout(state0, u, self.params, self.dt, POSE_COLUMNS)
        else:
            states = st.rollout(state0, u, self.params, self.dt, 1, self.method)
        return states[..., list(POSE_COLUMNS)]

    def physics_numpy(self, history: np.ndarray, u: np.ndarray, extra: np.ndarray | None) -> np.ndarray:
        """`physics` in float64 without autograd: the numba estimate, then `f1race_env.vehicle`'s numba steps
        (for raw controls and RK4, all 60 in one call of the fused rollout's forward kernel).
        `extra` holds the bounded corrections (the kernel applies the bounds)."""
        correction = None if extra is None else extra.astype(np.float64)
        state = self.first_state(history.astype(np.float64), correction)
        u = u.astype(np.float64)
        if not self.highlevel and self.method == "rk4":  # one kernel call, the same steps
            return rollout_states(state, u, self.params, self.dt)[:, 1:, POSE_COLUMNS].astype(np.float32)
        poses = np.empty(u.shape[:2] + (4,), dtype=np.float32)
        last_speed = history[:, -1, 3].astype(np.float64)
        for t in range(u.shape[1]):
            if self.highlevel:
                steer, speed = np.ascontiguousarray(u[:, t, 0]), u[:, t, 1] + last_speed
                state = step_single_track_highlevel(state, steer, speed, self.dt, self.params, 1, self.method)
            else:
                state = step_single_track(state, u[:, t], self.dt, self.params, 1, self.method)
            poses[:, t] = state[:, POSE_COLUMNS]
        return poses

    def extra_repr(self) -> str:
        kind = "highlevel" if self.highlevel else "raw"
        return f"controls={kind!r}, corrections={self.correction_bounds.numel()}, start={self.start!r}"


class PCMPST(PCMP):
    """PCMP on the single-track model (module docstring). `predict_with_controls` gives the intent: raw
    [steering rate, acceleration] or [steering angle, speed] commands, as `controls` says."""

    kind = "pcmp_st"
    config_cls = PCMPSTConfig
    presets: ClassVar[dict[str, dict[str, Any]]] = {}

    def build_module(self) -> nn.Module:
        c = self.cfg
        return PCMPSTNet(
            *self.network_args(),
            dt=c.dt,
            params=c.vehicle,
            controls=c.controls,
            initial_state=c.initial_state,
            integrator=c.integrator,
            fit_degree=c.fit_degree,
            start=c.start,
        )

    @property
    def bounds(self) -> tuple[float, float]:
        """Bounds of the two predicted controls (`control_bounds`)."""
        return control_bounds(self.cfg.vehicle, self.cfg.controls)
