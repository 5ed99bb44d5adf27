"""Tactical actions for F1Race-v0: the agent picks where across the track to drive and how fast; a built-in
Stanley controller steers.

`TacticalActions(env)` replaces the wrapped env's [steering angle, speed] action by [offset, pace] in
[-1, 1]^2, decided at the env's decision rate:

- **offset**: the lateral position to drive at, as a share of the usable room on that side of the
  centerline (the track's half-width there minus half the car's width and `TacticalConfig.margin`): -1 the
  right edge of that room, 0 the centerline, +1 its left edge. The car's target offset moves towards it
  smoothly, at no more than `lateral_speed` m/s and `lateral_accel` m/s^2, braking so as to arrive without
  overshoot (`move_target`): a lane change, not a jump, since a step across the track at racing speed would
  ask for more grip than the tyres have. It starts where the car is at reset.
- **pace**: the speed, as a factor of the centerline's speed profile at the car (`race_line(track,
  "center")`, the fastest the car can take each point of the centerline), linear from `pace_range[0]` at -1
  to `pace_range[1]` at +1, and never above the env's `max_speed`.

Each decision, a Stanley controller steers the front axle onto the path at the target offset, with the
path's curvature as feed-forward (`tactical_command`); its corrective terms are scaled down at speed so that
one decision never turns the car by more than `TacticalConfig.loop_gain` of its heading error, since the
command is held for the whole decision. The env then holds the command for its `action_repeat` simulator
steps, through the F1TENTH steering and speed controllers as any high-level action. Learning which line and
pace win a place is the task left to the agent, instead of learning to keep a car on the track at all.
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np
from numba import njit

from f1race_env.core import race_line
from f1race_env.path import interp_periodic, project_point_local, tangent_at
from f1race_env.validation import coerce_finite_fields


@dataclass(frozen=True)
class TacticalConfig:
    """Settings of `TacticalActions` (module docstring)."""

    pace_range: tuple[float, float] = (0.5, 1.1)
    """Speed factors of the centerline's speed profile at pace -1 and +1."""
    margin: float = 0.25
    """Metres kept between the car's side and the track edge at offset +-1 (room for the tracking error in
    corners)."""
    lateral_speed: float = 1.0
    """Fastest sideways motion of the target offset (m/s)."""
    lateral_accel: float = 2.0
    """Largest change of that sideways speed (m/s^2)."""
    max_slope: float = 0.15
    """Largest sideways speed per forward speed (the tangent of the angle to the centerline at which the
    target moves): a slow car changes lane gently, since a car at a steep angle near the edge touches it
    with a corner."""
    stanley_gain: float = 5.0
    """Stanley's cross-track gain k (1/s)."""
    softening: float = 1.0
    """Stanley's softening speed (m/s) in atan(k e / (softening + v))."""
    loop_gain: float = 0.7
    """Largest share of the heading error one decision corrects: the Stanley terms are scaled by
    min(1, loop_gain L / (v T)) for wheelbase L, speed v and decision time T, since a car turns by about
    v T / L times its steering angle while one command is held. Unscaled, that gain reaches 1.2 at 8 m/s and
    20 Hz, and the car oscillated off the track at pace factors 0.9 (sweeper, chicane) to 1.0 (speedway,
    hairpin); with loop_gain 1.2 it did again at 1.0 on speedway, sweeper and hairpin, with 0.7 on none."""

    def __post_init__(self) -> None:
        positive = ("lateral_speed", "lateral_accel", "max_slope", "stanley_gain", "softening", "loop_gain")
        coerce_finite_fields(self, ("margin", *positive))
        pace = tuple(float(p) for p in self.pace_range)
        if len(pace) != 2 or not (np.all(np.isfinite(pace)) and 0.0 < pace[0] <= pace[1] <= 2.0):
            raise ValueError(f"pace_range must be (low, high) with 0 < low <= high <= 2, got {self.pace_range!r}")
        object.__setattr__(self, "pace_range", pace)
        if self.margin < 0 or any(getattr(self, name) <= 0 for name in positive):
            raise ValueError(
                f"need margin >= 0 and {', '.join(positive)} > 0, got margin {self.margin!r}, "
                + ", ".join(f"{name} {getattr(self, name)!r}" for name in positive)
            )


class TacticalActions(gym.ActionWrapper, gym.utils.RecordConstructorArgs):
    """F1Race-v0 (or F1RaceOvertake-v0) with [offset, pace] actions (module docstring).

    ## Action Space

    ``Box(-1, 1, (2,), float32)``: [offset, pace]; out-of-range actions are clipped, NaN raises ValueError.
    The wrapped env must take normalised high-level actions (its default).

    ## Info

    The wrapped env's, plus ``tactical_command``: the [steering angle (rad), speed (m/s)] the last action
    became, and ``target_offset``: where across the track (m, left positive) the car is heading now.
    """

    def __init__(self, env: gym.Env, config: TacticalConfig | None = None):
        gym.utils.RecordConstructorArgs.__init__(self, config=config)
        gym.ActionWrapper.__init__(self, env)
        core = env.unwrapped.core
        if core.action_type != "highlevel" or not core.config.normalize_actions:
            raise ValueError(
                "TacticalActions needs the env's normalised high-level actions (action_type='highlevel', "
                f"normalize_actions=True), got action_type={core.action_type!r}, "
                f"normalize_actions={core.config.normalize_actions!r}"
            )
        if config is not None and not isinstance(config, TacticalConfig):
            raise TypeError(f"config must be a TacticalConfig or None, got {config!r}")
        self.config = config or TacticalConfig()
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self._core = core
        self._tables = CenterlineTables.of(core.track, race_line(core.track, "center", core.vehicle))
        self._command = np.zeros(2)
        self._decision_dt = core.config.action_repeat * core.config.dt
        self._target, self._rate = 0.0, 0.0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        observation, info = self.env.reset(seed=seed, options=options)
        self._target, self._rate = float(self._core.sim.d[0]), 0.0
        info["target_offset"] = self._target
        return observation, info

    def step(self, action):
        observation, reward, terminated, truncated, info = super().step(action)
        info["tactical_command"] = self._command.copy()
        info["target_offset"] = self._target
        return observation, reward, terminated, truncated, info

    def action(self, action) -> np.ndarray:
        """The wrapped env's normalised [steering, speed] action for a tactical [offset, pace]."""
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (2,) or not np.all(np.isfinite(a)):
            raise ValueError(f"action must be 2 finite numbers [offset, pace], got {action!r}")
        offset, pace = np.clip(a, -1.0, 1.0)
        core, cfg = self._core, self.config
        s_car = float(core.sim.s[0])
        wanted = offset * usable_room(core.track, s_car, offset, core.vehicle, cfg)
        speed = float(core.sim.state[0, 3])
        self._target, self._rate = move_target(self._target, self._rate, wanted, speed, self._decision_dt, cfg)
        self._command = tactical_command(
            core.sim.state[0],
            s_car,
            self._target,
            self._rate,
            pace,
            self._tables,
            core.vehicle,
            cfg,
            self._decision_dt,
        )
        self._command[1] = min(self._command[1], core.config.max_speed)
        return core.normalize(self._command[None])[0].astype(np.float32)


def pace_factor(cfg: TacticalConfig, pace: float) -> float:
    """The factor of the speed profile that the pace action `pace` in [-1, 1] drives at (linear in
    `cfg.pace_range`)."""
    low, high = cfg.pace_range
    return low + (pace + 1.0) / 2.0 * (high - low)


def pace_for_factor(cfg: TacticalConfig, factor: float) -> float:
    """The pace action in [-1, 1] whose factor of the speed profile is `factor` (inside `cfg.pace_range`)."""
    low, high = cfg.pace_range
    if not low <= factor <= high:
        raise ValueError(f"factor must lie in pace_range {cfg.pace_range}, got {factor!r}")
    return 2.0 * (factor - low) / (high - low) - 1.0


def usable_room(track, s: float, side: float, vehicle, cfg: TacticalConfig) -> float:
    """Metres the car's centre can move from the centerline at arc length `s` towards the left (`side` >= 0)
    or the right edge and keep `cfg.margin` to it."""
    widths = track.width_left_grid if side >= 0 else track.width_right_grid
    return max(interp_periodic(widths, track.ds, s) - vehicle.width / 2 - cfg.margin, 0.0)


def move_target(
    target: float, rate: float, wanted: float, speed: float, dt: float, cfg: TacticalConfig
) -> tuple[float, float]:
    """One decision of the target offset's motion towards `wanted` for a car at `speed`: (new offset, new
    sideways speed). The sideways speed heads for the fastest from which steps of lateral_accel dt can still
    stop at `wanted` (a dt (sqrt(1 + 8 |gap| / (a dt^2)) - 1) / 2, about sqrt(2 a |gap|)), at most
    min(lateral_speed, max_slope speed), changing by at most lateral_accel dt; it lands exactly on `wanted`
    once within one step of it."""
    gap = wanted - target
    fastest = min(cfg.lateral_speed, cfg.max_slope * max(speed, 0.0))
    step = cfg.lateral_accel * dt
    stoppable = step * (np.sqrt(1.0 + 8.0 * abs(gap) / (step * dt)) - 1.0) / 2.0
    desired = np.sign(gap) * min(fastest, stoppable)
    rate += float(np.clip(desired - rate, -cfg.lateral_accel * dt, cfg.lateral_accel * dt))
    if abs(gap) <= abs(rate) * dt and rate * gap >= 0:
        return wanted, 0.0
    return target + rate * dt, rate


@dataclass(frozen=True)
class CenterlineTables:
    """What the tactical controller reads of a track, sampled on its centerline's dense grid (spacing `ds`):
    the points, the curvature, the widths to both edges and the centerline's profile speed."""

    ds: float
    xy: np.ndarray
    curvature: np.ndarray
    width_left: np.ndarray
    width_right: np.ndarray
    speed: np.ndarray

    @classmethod
    def of(cls, track, profile) -> CenterlineTables:
        """The tables of `track`, with the speed profile of `profile` (a race line) at each grid point."""
        s_line, _ = profile.path.to_frenet(track.xy_grid)
        return cls(
            track.ds,
            *(
                np.ascontiguousarray(a, dtype=np.float64)
                for a in (track.xy_grid, track.curvature_grid, track.width_left_grid, track.width_right_grid)
            ),
            np.ascontiguousarray(profile.speed(s_line), dtype=np.float64),
        )


def tactical_command(
    state: np.ndarray,
    s_guess: float,
    target: float,
    rate: float,
    pace: float,
    tables: CenterlineTables,
    vehicle,
    cfg: TacticalConfig,
    decision_dt: float,
) -> np.ndarray:
    """[steering angle, speed] that drive a car in `state` (7,) (near centerline arc length `s_guess`) along
    the lateral offset `target` (m, left positive; kept within the usable room), moving sideways at `rate`
    m/s, at `pace` in [-1, 1], on the track of `tables`, for a command held `decision_dt` seconds.

    Steering: Stanley from the front axle on the path at offset `target` (heading error against the path's
    heading, which includes the sideways motion atan(rate / v), and the cross-track term
    atan(k e / (softening + v))), both scaled by min(1, loop_gain L / (v decision_dt)), plus the path's
    curvature as feed-forward, atan(L kappa / (1 - kappa d)).
    Speed: the pace's factor of the profile speed at the front axle's projection.
    """
    if not decision_dt > 0:
        raise ValueError(f"decision_dt must be > 0 s, got {decision_dt!r}")
    params = np.array(
        [
            vehicle.lf,
            vehicle.lr,
            vehicle.width / 2 + cfg.margin,
            cfg.stanley_gain,
            cfg.softening,
            vehicle.s_min,
            vehicle.s_max,
            pace_factor(cfg, pace),
            cfg.loop_gain * (vehicle.lf + vehicle.lr) / decision_dt,
        ]
    )
    out = np.empty(2)
    _command(
        np.ascontiguousarray(state, dtype=np.float64),
        s_guess,
        target,
        rate,
        tables.xy,
        tables.ds,
        tables.curvature,
        tables.width_left,
        tables.width_right,
        tables.speed,
        params,
        out,
    )
    return out


@njit(cache=True)
def _command(state, s_guess, target, rate, grid, ds, curvature, width_left, width_right, speed, params, out):
    lf, lr, keep, gain, softening = params[0], params[1], params[2], params[3], params[4]
    s_min, s_max, factor, turn_limit = params[5], params[6], params[7], params[8]
    x, y, v, psi = state[0], state[1], state[3], state[4]
    c, s = np.cos(psi), np.sin(psi)
    s_front, d_front = project_point_local(grid, ds, x + lf * c, y + lf * s, s_guess, int(np.ceil(2.0 / ds)))
    widths = width_left if target >= 0.0 else width_right
    limit = max(interp_periodic(widths, ds, s_front) - keep, 0.0)
    target = min(max(target, -limit), limit)
    tx, ty = tangent_at(grid, ds, s_front)
    path_heading = np.arctan2(ty, tx) + np.arctan2(rate, max(v, 1.0))
    error = path_heading - psi
    error = np.arctan2(np.sin(error), np.cos(error))
    kappa = interp_periodic(curvature, ds, s_front)
    feed_forward = np.arctan((lf + lr) * kappa / max(1.0 - kappa * target, 0.1))
    cross = np.arctan(gain * (d_front - target) / (softening + max(v, 0.0)))
    scale = min(1.0, turn_limit / max(v, 1e-3))
    out[0] = min(max(scale * (error - cross) + feed_forward, s_min), s_max)
    out[1] = factor * interp_periodic(speed, ds, s_front)
