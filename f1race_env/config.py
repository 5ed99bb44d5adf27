"""`RaceConfig`: everything that defines a race, in one frozen, validated dataclass.

Both envs take one (``parallel_env(config, **overrides)``, ``gym.make("F1Race-v0", **overrides)``): keyword
overrides replace fields, as ``config.replace(laps=3)`` does.

Actions (per car, float32 Box of shape (2,)):

- ``action_type="highlevel"`` (default): [steering angle, speed]. Normalised actions in [-1, 1] map
  linearly onto [s_min, s_max] rad and [0, max_speed] m/s ([v_min, max_speed] with `allow_reverse`); the
  simulator turns them into steering rate and acceleration with the F1TENTH bang-bang / P controllers.
- ``action_type="raw"``: [steering rate, acceleration], mapped onto [sv_min, sv_max] rad/s and
  [-a_max, a_max] m/s^2.
- ``normalize_actions=False``: the Box is the physical range itself and actions pass through unscaled.

Actions outside the Box are clipped into it (as Gymnasium's envs do); a NaN or infinite action raises a
ValueError.

Control rate: the simulator steps at ``dt`` (100 Hz); each env step holds the action for ``action_repeat``
simulator steps (a decision every ``action_repeat * dt`` seconds). Scripted cars still act every simulator
step. Rewards are summed over the held steps, ``max_steps`` counts env steps, and ``metadata["render_fps"]``
is the decision rate ``1 / (action_repeat * dt)``, so that one frame per env step plays at real speed.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from f1race_env.observations import DEFAULT_CURVATURE_DISTANCES, OBSERVATION_TYPES, LidarConfig, lidar_config
from f1race_env.path import ClosedPath
from f1race_env.racelines import PROFILE_V_MAX, RACELINE_KINDS, RaceLine
from f1race_env.rewards import RewardConfig, reward_config
from f1race_env.sim import ACTION_TYPES, CRASH_MODES, INTEGRATORS, check_dt
from f1race_env.starts import START_KINDS, GridLayout
from f1race_env.track import Track
from f1race_env.validation import check_int
from f1race_env.vehicle import DEFAULT_PARAMS, VehicleParams


def _one_of(name: str, value, allowed: tuple) -> None:
    if value not in allowed:
        raise ValueError(f"{name} must be one of {allowed}, got {value!r}")


def _positive(name: str, value) -> float:
    number = not isinstance(value, bool) and isinstance(value, int | float | np.integer | np.floating)
    if not (number and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class RaceConfig:
    """A race: track, cars, start, actions, observations, rewards and episode end (see the module docstring)."""

    track: str | Track = "sweeper"
    """Built-in name, ``"generated-<seed>"``, a `Track`, or an F1TENTH centerline CSV path (`get_track`)."""
    n_cars: int = 2
    """Number of cars (>= 1)."""
    vehicle: VehicleParams = DEFAULT_PARAMS
    """Parameters of every car (size, limits, dynamics); None: the F1TENTH defaults."""
    start: str = "grid"
    """Where the cars start: one of `START_KINDS` (see `f1race_env.starts`)."""
    grid: GridLayout = GridLayout()
    """Geometry of the grid, and the spacing and speed of a ``"random"`` start (None: the defaults)."""
    start_line: str | RaceLine | ClosedPath | None = None
    """The line a ``"random"`` start places the cars on: a race-line kind, a `RaceLine`, a path (None: centerline)."""
    action_type: str = "highlevel"
    """``"highlevel"`` [steering angle, speed] or ``"raw"`` [steering rate, acceleration]."""
    normalize_actions: bool = True
    """Actions in [-1, 1] (True) or in physical units (False)."""
    max_speed: float = PROFILE_V_MAX
    """Top of the speed action range (m/s), in (0, vehicle.v_max]."""
    allow_reverse: bool = False
    """Let the speed action go down to vehicle.v_min instead of 0."""
    observation: str = "state"
    """One of `OBSERVATION_TYPES`: ``"state"``, ``"lidar"``, ``"state+lidar"`` or ``"dict"``."""
    lidar: LidarConfig | None = None
    """LiDAR settings (a dict of `LidarConfig` fields or True also do); None: defaults where a LiDAR is observed."""
    curvature_distances: tuple[float, ...] = DEFAULT_CURVATURE_DISTANCES
    """Distances ahead (m, >= 0) at which the centerline curvature is observed."""
    observed_opponents: int = 3
    """Opponent slots in the observation (>= 0)."""
    opponent_range: float = 20.0
    """How far (m) an opponent can be and still fill a slot."""
    reward: RewardConfig = RewardConfig()
    """Weights of the reward terms (a dict of its fields also does; None: the defaults)."""
    reward_fn: Callable | None = None
    """Custom reward replacing the weighted terms: ``reward_fn(transition) -> {name: (N,) array}`` (`rewards`)."""
    laps: int = 1
    """Laps to finish (0: no finish line)."""
    crash_mode: str = "stop"
    """``"stop"`` (a crashed car stays as an obstacle), ``"remove"`` or ``"ignore"`` (see `RaceSim`)."""
    max_steps: int | None = 6000
    """Env steps (decisions) after which the race is truncated (None: never); they last
    ``max_steps * action_repeat * dt`` seconds."""
    dt: float = 0.01
    """Simulator step (s), in (0, 2 m / vehicle.v_max] (0.1 s for the F1TENTH car; see `f1race_env.sim.check_dt`)."""
    action_repeat: int = 1
    """Simulator steps each action is held for: one env step (a decision) lasts ``action_repeat * dt``
    seconds, and its reward is the sum of the simulator steps' rewards (`RaceCore.step_held`)."""
    steer_delay: int = 2
    """Control periods by which the steering channel of the actions acts late."""
    integrator: str = "rk4"
    """``"rk4"`` or ``"euler"``."""

    def __post_init__(self) -> None:
        put = object.__setattr__
        if not isinstance(self.track, str | Track) and not hasattr(self.track, "__fspath__"):
            raise TypeError(f"track must be a track name, a Track or a CSV path, got {self.track!r}")
        put(self, "n_cars", check_int("n_cars", self.n_cars, 1))
        if self.vehicle is None:
            put(self, "vehicle", DEFAULT_PARAMS)
        if not isinstance(self.vehicle, VehicleParams):
            raise TypeError(f"vehicle must be a VehicleParams, got {type(self.vehicle).__name__}")
        _one_of("start", self.start, START_KINDS)
        if self.grid is None:
            put(self, "grid", GridLayout())
        if not isinstance(self.grid, GridLayout):
            raise TypeError(f"grid must be a GridLayout, got {type(self.grid).__name__}")
        line = self.start_line
        if isinstance(line, str):
            _one_of("start_line", line, RACELINE_KINDS)
        elif line is not None and not isinstance(line, RaceLine | ClosedPath):
            raise TypeError(f"start_line must be a race-line kind, a RaceLine, a ClosedPath or None, got {line!r}")
        _one_of("action_type", self.action_type, ACTION_TYPES)
        put(self, "normalize_actions", bool(self.normalize_actions))
        max_speed = _positive("max_speed", self.max_speed)
        if max_speed > self.vehicle.v_max:
            raise ValueError(f"max_speed must be in (0, {self.vehicle.v_max}] m/s, got {self.max_speed!r}")
        put(self, "max_speed", max_speed)
        put(self, "allow_reverse", bool(self.allow_reverse))
        _one_of("observation", self.observation, OBSERVATION_TYPES)
        lidar = lidar_config(self.lidar)
        if self.observation == "state" and lidar is not None:
            raise ValueError(
                f"LiDAR settings were given but observation='state' has no LiDAR; use one of {OBSERVATION_TYPES[1:]}"
            )
        put(self, "lidar", lidar)
        try:
            dists = tuple(float(x) for x in np.asarray(self.curvature_distances, dtype=np.float64).reshape(-1))
        except (TypeError, ValueError):
            dists = (math.nan,)
        if not all(math.isfinite(x) and x >= 0 for x in dists):
            raise ValueError(f"curvature_distances must be finite and >= 0, got {self.curvature_distances!r}")
        put(self, "curvature_distances", dists)
        put(self, "observed_opponents", check_int("observed_opponents", self.observed_opponents, 0))
        put(self, "opponent_range", _positive("opponent_range", self.opponent_range))
        put(self, "reward", reward_config(self.reward))
        if self.reward_fn is not None and not callable(self.reward_fn):
            raise TypeError(f"reward_fn must be callable or None, got {self.reward_fn!r}")
        put(self, "laps", check_int("laps", self.laps, 0))
        _one_of("crash_mode", self.crash_mode, CRASH_MODES)
        put(self, "max_steps", check_int("max_steps", self.max_steps, 1, allow_none=True))
        put(self, "dt", check_dt(self.dt, self.vehicle))
        put(self, "action_repeat", check_int("action_repeat", self.action_repeat, 1))
        put(self, "steer_delay", check_int("steer_delay", self.steer_delay, 0))
        _one_of("integrator", self.integrator, INTEGRATORS)

    def replace(self, **overrides) -> RaceConfig:
        """A copy with the given fields replaced (validated again); an unknown name raises TypeError."""
        for name in overrides:
            if name not in FIELD_NAMES:
                raise TypeError(f"unknown race option {name!r}; RaceConfig fields are {list(FIELD_NAMES)}")
        return dataclasses.replace(self, **overrides)


#: The names of the `RaceConfig` fields: the keyword overrides the envs accept.
FIELD_NAMES = tuple(f.name for f in dataclasses.fields(RaceConfig))


def env_config(config: RaceConfig | object | None, defaults: RaceConfig, overrides: dict) -> RaceConfig:
    """An env's config: `config` (default `defaults`) with keyword `overrides` of its fields.

    A `config` that is not a RaceConfig is taken as the track (``RaceParallelEnv("hairpin")``).
    """
    if config is not None and not isinstance(config, RaceConfig):
        if "track" in overrides:
            raise TypeError("the track was given twice: as the first argument and as track=")
        overrides = {"track": config, **overrides}
        config = None
    base = defaults if config is None else config
    return base.replace(**overrides) if overrides else base
