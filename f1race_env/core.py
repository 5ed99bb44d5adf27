"""The race both environments share: simulator, action mapping, observations, rewards, episode end, frames.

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
"""

from __future__ import annotations

import inspect
from collections.abc import Sequence

import numpy as np
from gymnasium import spaces
from numba import njit

from f1race_env.observations import DEFAULT_CURVATURE_DISTANCES, Observer
from f1race_env.rewards import RewardConfig, reward_config, step_outcomes
from f1race_env.sim import ACTION_TYPES, CRASH_MODES, RaceSim
from f1race_env.starts import START_KINDS, GridLayout, start_states
from f1race_env.track import Track
from f1race_env.vehicle import STATE_DIM, VehicleParams

#: Default top speed (m/s) of the normalised speed action: the F1TENTH race lines' speed cap.
DEFAULT_MAX_SPEED = 8.0


def resolve_track(track) -> Track:
    """A Track from a built-in name, a Track, or an F1TENTH centerline CSV path (see `get_track`)."""
    from f1race_env.tracks import get_track

    return get_track(track)


class RaceCore:
    """N cars on one track with everything an env needs. See the module docstring for the actions.

    The keyword arguments are the race options both envs pass through (`RACE_OPTIONS`: all of them but
    `integrator`); this is where they are documented.

    Args:
        track: built-in name, `Track`, or path of an F1TENTH centerline CSV.
        n_cars: number of cars.
        vehicle: `VehicleParams` of every car (default: F1TENTH).
        action_type: ``"highlevel"`` (default) or ``"raw"``.
        normalize_actions: [-1, 1] actions (True, default) or physical units (False).
        max_speed: top of the speed action range (m/s), in (0, vehicle.v_max] (default 8).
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
        max_speed: float = DEFAULT_MAX_SPEED,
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
        self.track = resolve_track(track)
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
        self._renderer = None

    def _start_path(self, line):
        if line is None:
            return None
        if isinstance(line, str):
            from f1race_env.racelines import make_raceline

            return make_raceline(self.track, line, vehicle=self.vehicle).path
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

    # --- drawing --------------------------------------------------------------------------------
    def frame(self, overlays=(), labels=None, lines=None, size: tuple[int, int] = (800, 800)) -> np.ndarray:
        """An RGB frame (H, W, 3) uint8 of the race (the renderer is built on the first call)."""
        if self._renderer is None:
            from f1race_env.render import Renderer

            self._renderer = Renderer(self.track, lines=lines, width=size[0], height=size[1],
                                      vehicle=self.vehicle)
        return self._renderer.render(self.sim.state, self.sim.active, overlays=overlays, labels=labels)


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


class Display:
    """Rendering for an env: ``"rgb_array"`` frames, a ``"human"`` window, and overlays.

    The simulator runs at 1 / dt (100 Hz by default); frames are shown at `fps` (`render_fps` of the env's
    metadata), so in human mode every `frame_skip = round(1 / (dt * fps))`-th step is drawn (every second
    step at 50 fps). `render()` in rgb_array mode returns the current frame whenever it is called.
    """

    def __init__(self, core: RaceCore, render_mode: str | None, render_modes: Sequence[str], fps: int,
                 labels: Sequence[str] | None = None, lines=None, size: tuple[int, int] = (800, 800)):
        if render_mode is not None and render_mode not in render_modes:
            raise ValueError(f"render_mode must be one of {list(render_modes)} or None, got {render_mode!r}")
        self.core = core
        self.render_mode = render_mode
        self.fps = int(fps)
        self.frame_skip = max(1, round(1.0 / (core.sim.dt * fps)))
        self.labels = list(labels) if labels is not None else None
        self.lines = lines
        self.size = (int(size[0]), int(size[1]))
        self.overlays: list = []
        self._window = None

    def frame(self) -> np.ndarray:
        return self.core.frame(tuple(self.overlays), self.labels, self.lines, self.size)

    def show(self) -> None:
        if self._window is None:
            from f1race_env.render import HumanWindow

            self._window = HumanWindow()
        self._window.show(self.frame(), self.fps)

    def render(self):
        """The frame (rgb_array), or None after showing it (human) / warning (no render mode)."""
        if self.render_mode == "rgb_array":
            return self.frame()
        if self.render_mode == "human":
            self.show()
            return None
        import warnings

        warnings.warn("render() called without a render_mode; pass render_mode='rgb_array' or 'human' "
                      "to the env constructor", stacklevel=3)
        return None

    def after_step(self) -> None:
        """Human mode: draw every `frame_skip`-th step (call after each step)."""
        if self.render_mode == "human" and self.core.sim.step_count % self.frame_skip == 0:
            self.show()

    def close(self) -> None:
        if self._window is not None:
            self._window.close()
            self._window = None


class CoreEnvMixin:
    """What both envs expose of their `core` (a `RaceCore`) and `_display` (its `Display`): the simulator,
    the track, the feature names, rendering and overlays."""

    core: RaceCore
    _display: Display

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

    def render(self):
        return self._display.render()

    def close(self):
        self._display.close()

    # --- overlays -------------------------------------------------------------------------------
    def set_overlays(self, overlays) -> None:
        """Replace the overlays drawn on every frame (objects with a ``draw(canvas)`` method)."""
        self._display.overlays = list(overlays)

    def add_overlay(self, overlay) -> None:
        """Draw `overlay` (an object with ``draw(canvas)``) on every frame from now on."""
        self._display.overlays.append(overlay)

    def clear_overlays(self) -> None:
        self._display.overlays = []

    @property
    def overlays(self) -> list:
        return self._display.overlays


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
