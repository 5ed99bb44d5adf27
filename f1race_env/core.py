"""The race both environments share: simulator, action mapping, observations, rewards, episode end.

`RaceCore` holds a `RaceSim` of N cars and knows nothing about agents or Gymnasium/PettingZoo: the
ParallelEnv (`f1race_env.parallel`) maps agents to cars and the single-agent env (`f1race_env.single`)
drives all cars but one with scripted drivers. Both step the same core, so observations, rewards and
terminations are computed by the same code.

Actions (per car, float32 Box of shape (2,)):

- ``action_type="highlevel"`` (default): [steering angle, speed]. Normalised actions in [-1, 1] map
  linearly onto [s_min, s_max] rad and [0, max_speed] m/s ([v_min, max_speed] with `allow_reverse`); the
  simulator turns them into steering rate and acceleration with the F1TENTH bang-bang / P controllers.
- ``action_type="raw"``: [steering rate, acceleration], mapped onto [sv_min, sv_max] rad/s and
  [-a_max, a_max] m/s^2.
- ``normalize_actions=False``: the Box is the physical range itself and actions pass through unscaled.

Actions outside the Box are clipped into it (as Gymnasium's envs do); a NaN or infinite action raises a
ValueError.

Drawing is kept apart: `f1race_env.display` turns a `RaceCore` into frames and windows, `f1race_env.render`
draws them.
"""

from __future__ import annotations

import inspect
import weakref
from collections.abc import Sequence

import numpy as np
from gymnasium import spaces
from numba import njit

from f1race_env.observations import DEFAULT_CURVATURE_DISTANCES, Observer
from f1race_env.racelines import PROFILE_V_MAX, RaceLine, make_raceline
from f1race_env.rewards import RewardConfig, reward_config, step_outcomes
from f1race_env.sim import ACTION_TYPES, CRASH_MODES, RaceSim
from f1race_env.starts import START_KINDS, GridLayout, start_states
from f1race_env.track import Track
from f1race_env.tracks import get_track
from f1race_env.vehicle import STATE_DIM, VehicleParams

# Race lines built so far, per track (weakly: a track that goes away takes its lines with it).
_LINES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def race_line(track: Track, kind: str, vehicle: VehicleParams) -> RaceLine:
    """The standard race line `kind` of `track` for `vehicle` (`make_raceline` defaults), built once and cached.

    The envs share this cache: opponents' lines, ``start_line`` kinds and the lines drawn by `render()`.
    """
    per_track = _LINES.setdefault(track, {})
    key = (kind, vehicle)
    if key not in per_track:
        per_track[key] = make_raceline(track, kind, vehicle=vehicle)
    return per_track[key]


class RaceCore:
    """N cars on one track with everything an env needs. See the module docstring for the actions.

    The keyword arguments are the race options both envs pass through (`RACE_OPTIONS`: all of them but
    `integrator`); this is where they are documented.

    Args:
        track: anything `f1race_env.tracks.get_track` takes: built-in name, ``"generated-<seed>"``, `Track`,
            or path of an F1TENTH centerline CSV.
        n_cars: number of cars.
        vehicle: `VehicleParams` of every car (default: F1TENTH).
        action_type: ``"highlevel"`` (default) or ``"raw"``.
        normalize_actions: [-1, 1] actions (True, default) or physical units (False).
        max_speed: top of the speed action range (m/s), in (0, vehicle.v_max] (default
            `racelines.PROFILE_V_MAX`, 8: the race lines' speed cap).
        allow_reverse: let the speed action go down to vehicle.v_min instead of 0 (default False).
        observation, lidar, curvature_distances, observed_opponents, opponent_range: see `Observer`
            (defaults "state", no LiDAR, (0, 1, 2, 4, 8) m, 3 opponents, 20 m).
        reward: `RewardConfig` or dict of its fields (default: `RewardConfig()`).
        laps: laps to finish (default 1; 0: no finish line).
        crash_mode: ``"stop"`` (default), ``"remove"`` or ``"ignore"`` (see `RaceSim`); the first two end the
            race of a crashing car.
        start: one of `START_KINDS` (default ``"grid"``); `grid` sets its geometry (`GridLayout`);
            `start_line` is the line a ``"random"`` start places the cars on: a race-line kind ("center",
            "left", "right", "race"), a `RaceLine` or a `ClosedPath` (default: the centerline).
        dt, steer_delay, integrator: simulator settings (see `RaceSim`; defaults 0.01 s, 2 steps, "rk4").
    """

    def __init__(
        self,
        track,
        n_cars: int,
        *,
        vehicle: VehicleParams | None = None,
        action_type: str = "highlevel",
        normalize_actions: bool = True,
        max_speed: float = PROFILE_V_MAX,
        allow_reverse: bool = False,
        observation: str = "state",
        lidar=None,
        curvature_distances: Sequence[float] = DEFAULT_CURVATURE_DISTANCES,
        observed_opponents: int = 3,
        opponent_range: float = 20.0,
        reward: RewardConfig | dict | None = None,
        laps: int = 1,
        crash_mode: str = "stop",
        start: str = "grid",
        grid: GridLayout | None = None,
        start_line=None,
        dt: float = 0.01,
        steer_delay: int = 2,
        integrator: str = "rk4",
    ):
        self.track = get_track(track)
        self.vehicle = vehicle or VehicleParams()
        if isinstance(n_cars, bool) or int(n_cars) != n_cars or int(n_cars) < 1:
            raise ValueError(f"n_cars must be an integer >= 1, got {n_cars!r}")
        if action_type not in ACTION_TYPES:
            raise ValueError(f"action_type must be one of {ACTION_TYPES}, got {action_type!r}")
        if crash_mode not in CRASH_MODES:
            raise ValueError(f"crash_mode must be one of {CRASH_MODES}, got {crash_mode!r}")
        if start not in START_KINDS:
            raise ValueError(f"start must be one of {START_KINDS}, got {start!r}")
        if isinstance(laps, bool) or int(laps) != laps or int(laps) < 0:
            raise ValueError(f"laps must be an integer >= 0 (0: no finish), got {laps!r}")
        if not (np.isfinite(max_speed) and 0 < max_speed <= self.vehicle.v_max):
            raise ValueError(f"max_speed must be in (0, {self.vehicle.v_max}] m/s, got {max_speed!r}")
        self.n_cars = int(n_cars)
        self.action_type = action_type
        self.normalize_actions = bool(normalize_actions)
        self.max_speed = float(max_speed)
        self.allow_reverse = bool(allow_reverse)
        self.laps = int(laps)
        self.crash_mode = crash_mode
        self.start = start
        self.grid = grid or GridLayout()
        self.start_line = self._start_path(start_line)
        self.reward_config = reward_config(reward)
        self.sim = RaceSim(self.track, self.n_cars, vehicle=self.vehicle, dt=dt, integrator=integrator,
                           steer_delay=steer_delay, crash_mode=crash_mode)
        self.observer = Observer(self.track, self.vehicle, observation, lidar, curvature_distances,
                                 observed_opponents, opponent_range)

        v = self.vehicle
        if action_type == "highlevel":
            low = np.array([v.s_min, v.v_min if self.allow_reverse else 0.0])
            high = np.array([v.s_max, self.max_speed])
        else:
            low = np.array([v.sv_min, -v.a_max])
            high = np.array([v.sv_max, v.a_max])
        #: physical range of each action component (low, high)
        self.action_low, self.action_high = low, high
        if self.normalize_actions:
            self._box = np.array([[-1.0, -1.0], [1.0, 1.0]])
            self._scale, self._offset = 0.5 * (high - low), 0.5 * (high + low)
        else:
            self._box = np.array([low, high], dtype=np.float32).astype(np.float64)
            self._scale, self._offset = np.ones(2), np.zeros(2)
        self._weights = self.reward_config.as_array()
        n = self.n_cars
        self.inputs = np.zeros((n, 2))
        self.live = np.ones(n, dtype=np.bool_)
        self.reward = np.zeros(n)
        self.finished = np.zeros(n, dtype=np.bool_)
        self.crashed_now = np.zeros(n, dtype=np.bool_)
        self._last_progress = np.zeros(n)

    def _start_path(self, line):
        if line is None:
            return None
        if isinstance(line, str):
            return race_line(self.track, line, self.vehicle).path
        return getattr(line, "path", line)

    # --- actions --------------------------------------------------------------------------------
    def make_action_space(self) -> spaces.Box:
        """A new action space object for one car."""
        return spaces.Box(self._box[0].astype(np.float32), self._box[1].astype(np.float32), dtype=np.float32)

    def set_actions(self, actions: np.ndarray, cars: np.ndarray) -> int:
        """Write actions (M, 2) of `cars` (M,) into `self.inputs` as physical inputs, clipped to the Box.

        Returns -1, or the position of the first action that is not finite (nothing is written after it).
        """
        return _map_actions(actions, cars, self._box, self._scale, self._offset, self.inputs)

    def to_physical(self, actions: np.ndarray) -> np.ndarray:
        """Physical inputs (M, 2) of actions (M, 2) in the action Box (clipped)."""
        a = np.clip(np.asarray(actions, dtype=np.float64), self._box[0], self._box[1])
        return self._offset + self._scale * a

    # --- episode --------------------------------------------------------------------------------
    def reset(self, rng: np.random.Generator, states: np.ndarray | None = None,
              start: str | None = None) -> None:
        """Place the cars (explicit `states` (N, 7), else a start of kind `start` or the configured one)."""
        if states is None:
            states = start_states(start or self.start, self.track, self.n_cars, rng, self.vehicle, self.grid,
                                  self.start_line)
        else:
            states = np.asarray(states, dtype=np.float64)
            if states.shape != (self.n_cars, STATE_DIM):
                raise ValueError(f"options['states'] must have shape ({self.n_cars}, {STATE_DIM}), "
                                 f"got {states.shape}")
        self.sim.reset(states)
        self.inputs[:, 0] = self.sim.state[:, 2]
        self.inputs[:, 1] = 0.0
        self.live[:] = True
        self._last_progress[:] = 0.0
        self.reward[:] = 0.0
        self.finished[:] = False
        self.crashed_now[:] = False

    def step(self) -> int:
        """Advance the race by one control period with `self.inputs`; fills reward, finished, crashed_now.

        Returns the number of live cars whose race ended on this step.
        """
        sim = self.sim
        sim.step(self.inputs, self.action_type)
        return step_outcomes(sim.progress, self._last_progress, sim.laps, sim.collided, sim.off_track,
                             sim.crashed, self.live, self.laps, self.crash_mode != "ignore", self._weights,
                             self.reward, self.finished, self.crashed_now)

    def retire(self, cars) -> None:
        """Take cars off the track (they finished): no more physics, contacts, laps or visibility."""
        self.sim.remove(cars)

    def observe(self, rng: np.random.Generator | None):
        """Fresh observations of all cars (see `Observer.observe`)."""
        return self.observer.observe(self.sim, rng)


#: The `RaceCore` keywords the env constructors accept and pass through ("race options").
RACE_OPTIONS = tuple(name for name in inspect.signature(RaceCore).parameters
                    if name not in ("track", "n_cars", "integrator"))


def check_race_options(env: str, options: dict) -> None:
    """Raise a TypeError, worded as Python's own, naming the first of the keyword `options` given to the env
    class named `env` that is not one of `RACE_OPTIONS`."""
    for name in options:
        if name not in RACE_OPTIONS:
            raise TypeError(f"{env}.__init__() got an unexpected keyword argument {name!r}")


def check_max_steps(max_steps) -> int | None:
    """An env's step limit as an int, or None (never truncate)."""
    if max_steps is None:
        return None
    if isinstance(max_steps, bool) or int(max_steps) != max_steps or max_steps < 1:
        raise ValueError(f"max_steps must be an integer >= 1 or None, got {max_steps!r}")
    return int(max_steps)


class CoreEnvMixin:
    """What both envs expose of their `core` (a `RaceCore`): the simulator, the track and the feature names.

    Rendering and overlays come from `f1race_env.display.DisplayMixin`."""

    core: RaceCore

    @property
    def feature_names(self) -> tuple[str, ...]:
        """Names of the state features, in observation order."""
        return self.core.observer.feature_names

    @property
    def sim(self) -> RaceSim:
        """The underlying `RaceSim` (read its arrays; do not step it directly)."""
        return self.core.sim

    @property
    def track(self) -> Track:
        return self.core.track


@njit(cache=True)
def _map_actions(actions, cars, box, scale, offset, out):
    for k in range(actions.shape[0]):
        row = cars[k]
        for c in range(2):
            a = actions[k, c]
            if not np.isfinite(a):
                return k
            if a < box[0, c]:
                a = box[0, c]
            elif a > box[1, c]:
                a = box[1, c]
            out[row, c] = offset[c] + scale[c] * a
    return -1
