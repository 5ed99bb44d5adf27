"""The race both environments share: `RaceCore(config)`, then `step(inputs) -> StepResult` and `observe`.

`RaceCore` holds a `RaceSim` of N cars and knows nothing about agents or Gymnasium/PettingZoo: the
ParallelEnv (`f1race_env.parallel`) maps agents to cars and the single-agent env (`f1race_env.single`)
drives all cars but one with scripted drivers. Both step the same core, so observations, rewards and
terminations are computed by the same code. The actions are described in `f1race_env.config`, the rewards
in `f1race_env.rewards`, the observations in `f1race_env.observations`.

A car races until it finishes (completes `laps` laps), crashes (a crash mode other than ``"ignore"``) or the
race is truncated (`max_steps`); then it is no longer `live` and its rewards are 0. Drawing is kept apart
(`f1race_env.display`).
"""

from __future__ import annotations

import weakref
from collections.abc import Callable
from typing import NamedTuple

import numpy as np
from gymnasium import spaces
from numba import njit

from f1race_env.config import RaceConfig
from f1race_env.history import PoseHistory
from f1race_env.layout import HISTORY_LEN
from f1race_env.observations import Observer
from f1race_env.racelines import RaceLine, make_raceline
from f1race_env.rewards import REWARD_TERMS, Transition
from f1race_env.sim import RaceSim
from f1race_env.starts import check_start_fits, start_states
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


class StepResult(NamedTuple):
    """What one `RaceCore.step` did. Arrays (N,) over all cars; cars that were no longer racing hold 0 / False."""

    reward: np.ndarray
    """Reward of every car: the sum of `reward_terms`."""
    reward_terms: dict[str, np.ndarray]
    """The weighted reward terms by name (those of non-zero weight, or the custom reward's)."""
    terminated: np.ndarray
    """The car's race ended on this step: it finished or crashed."""
    truncated: bool
    """The race reached `max_steps` (every car's race ends)."""
    finished: np.ndarray
    """The car completed the race on this step."""
    crashed: np.ndarray
    """The car's race ended by a crash on this step."""
    n_ended: int
    """How many cars' races ended on this step (finished or crashed)."""


class RaceCore:
    """N cars on one track with everything an env needs, set up by a `RaceConfig`."""

    def __init__(self, config: RaceConfig):
        self.config = config
        self.track = get_track(config.track)
        self.vehicle = v = config.vehicle
        self.n_cars = n = config.n_cars
        self.action_type = config.action_type
        self.start_line = self._start_path(config.start_line)
        check_start_fits(config.start, self.track, n, config.grid, self.start_line)
        self.sim = RaceSim(
            self.track,
            n,
            vehicle=v,
            dt=config.dt,
            integrator=config.integrator,
            steer_delay=config.steer_delay,
            crash_mode=config.crash_mode,
        )
        self.observer = Observer(
            self.track,
            v,
            config.observation,
            config.lidar,
            config.curvature_distances,
            config.observed_opponents,
            config.opponent_range,
        )
        if config.action_type == "highlevel":
            low = np.array([v.s_min, v.v_min if config.allow_reverse else 0.0])
            high = np.array([v.s_max, config.max_speed])
        else:
            low = np.array([v.sv_min, -v.a_max])
            high = np.array([v.sv_max, v.a_max])
        #: physical range of each action component (low, high)
        self.action_low, self.action_high = low, high
        if config.normalize_actions:
            self._box = np.array([[-1.0, -1.0], [1.0, 1.0]])
            self._scale, self._offset = 0.5 * (high - low), 0.5 * (high + low)
        else:
            self._box = np.array([low, high], dtype=np.float32).astype(np.float64)
            self._scale, self._offset = np.ones(2), np.zeros(2)
        #: cars still racing
        self.live = np.ones(n, dtype=np.bool_)
        self._n_live = n
        self._flags = np.zeros((2, n), dtype=np.bool_)  # finished, crashed on this step (`_end_of_race`)
        self._flags_set = False
        self._nobody = np.zeros(n, dtype=np.bool_)  # shared by the results of steps on which no race ended
        self._nobody.flags.writeable = False
        self._zero = np.zeros(n)  # what a term returns when it is 0 for every car
        self._zero.flags.writeable = False
        self._transition = self._new_transition()
        #: the built-in reward terms of non-zero weight: (name, function, weight)
        self._terms = [(name, term, w) for name, term in REWARD_TERMS.items() if (w := getattr(config.reward, name))]
        self._end_on_crash = config.crash_mode != "ignore"
        #: simulator steps after which the race is truncated (`max_steps` counts env steps)
        self._max_sim_steps = None if config.max_steps is None else config.max_steps * config.action_repeat
        #: the last observed poses of every car, recorded after every simulator step once
        #: `record_history` was called (the inputs of motion predictors), else None
        self.history: PoseHistory | None = None

    def _new_transition(self) -> Transition:
        sim = self.sim
        return Transition(sim, sim.progress_gain, self._flags[0], self._flags[1], self.live, self._zero)

    def _start_path(self, line):
        if line is None:
            return None
        if isinstance(line, str):
            return race_line(self.track, line, self.vehicle).path
        if isinstance(line, RaceLine) and not _same_track(line.track, self.track):
            raise ValueError(
                f"start_line {line!r} was made for track {line.track.name!r}, not for this race's "
                f"track {self.track.name!r}"
            )
        path = getattr(line, "path", line)
        s, d = self.track.to_frenet(path.xy_grid)
        off = np.flatnonzero((d > self.track.width_left(s)) | (-d > self.track.width_right(s)))
        if len(off):
            raise ValueError(
                f"start_line leaves the track {self.track.name!r} (at {path.xy_grid[off[0]]}): "
                "it must lie on the race's track"
            )
        return path

    # --- actions --------------------------------------------------------------------------------
    def make_action_space(self) -> spaces.Box:
        """A new action space object for one car."""
        return spaces.Box(self._box[0].astype(np.float32), self._box[1].astype(np.float32), dtype=np.float32)

    def map_actions(self, actions: np.ndarray, cars: np.ndarray, inputs: np.ndarray) -> int:
        """Write the physical inputs of `actions` (M, 2) of `cars` (M,) into those rows of `inputs` (N, 2).

        Actions are clipped into the Box. Returns -1, or the position of the first action that is not
        finite (nothing is written after it).
        """
        return _map_actions(actions, cars, self._box, self._scale, self._offset, inputs)

    def normalize(self, inputs: np.ndarray) -> np.ndarray:
        """The actions (M, 2) that map to physical `inputs` (M, 2) (the inverse of `map_actions`, unclipped)."""
        return (np.asarray(inputs, dtype=np.float64) - self._offset) / self._scale

    # --- episode --------------------------------------------------------------------------------
    def reset(self, rng: np.random.Generator, states: np.ndarray | None = None, start: str | None = None) -> np.ndarray:
        """Place the cars (explicit `states` (N, 7), else a start of kind `start` or the configured one).

        Returns the inputs (N, 2) that hold every car as it is (its steering angle, no acceleration),
        for the env to fill with actions.
        """
        config = self.config
        given = states
        if states is None:
            states = start_states(
                start or config.start, self.track, self.n_cars, rng, self.vehicle, config.grid, self.start_line
            )
        else:
            states = np.asarray(states, dtype=np.float64)
            if states.shape != (self.n_cars, STATE_DIM):
                raise ValueError(f"options['states'] must have shape ({self.n_cars}, {STATE_DIM}), got {states.shape}")
        self.sim.reset(states, label="start states" if given is None else "options['states']")
        self.live[:] = True
        self._n_live = self.n_cars
        self._flags[:] = False
        self._flags_set = False
        self._transition = self._new_transition()  # the simulator's arrays are new
        if self.history is not None:
            self.history.fill_past(self.sim)
        inputs = np.zeros((self.n_cars, 2))
        if self.action_type == "highlevel":
            inputs[:, 0] = self.sim.state[:, 2]
        return inputs

    def step(self, inputs: np.ndarray) -> StepResult:
        """Advance the race by one control period with physical `inputs` (N, 2), finite (as `map_actions`
        writes them, in the configured action type); the inputs of cars no longer racing are ignored."""
        sim = self.sim
        config = self.config
        if inputs.shape != (self.n_cars, 2):
            raise ValueError(f"inputs must have shape ({self.n_cars}, 2), got {inputs.shape}")
        sim.advance(inputs, self.action_type)
        n_ended = 0
        if sim.n_laps_completed or sim.n_crashed_now or self._flags_set:  # a race can only end on such a step
            n_ended = _end_of_race(sim.laps, sim.crashed, self.live, config.laps, self._end_on_crash, self._flags)
            self._flags_set = n_ended > 0
        t = self._transition
        if config.reward_fn is None:
            terms = {name: term(t, weight) for name, term, weight in self._terms}
        else:
            terms = config.reward_fn(t)
        zero = self._zero
        values = [value for value in terms.values() if value is not zero]
        reward = np.array(values[0], dtype=np.float64) if values else np.zeros(self.n_cars)
        for value in values[1:]:
            reward += value
        if self._n_live < self.n_cars:  # cars that were no longer racing get 0 from every term
            out = ~self.live
            reward[out] = 0.0
            if config.reward_fn is None:  # the built-in terms are new arrays (or `zero`): zero them in place
                for value in values:
                    value[out] = 0.0
            else:
                terms = {name: value if value is zero else np.where(out, 0.0, value) for name, value in terms.items()}
        truncated = self._max_sim_steps is not None and sim.step_count >= self._max_sim_steps
        if truncated:
            self.live[:] = False
            self._n_live = 0
        if n_ended:
            finished, crashed = self._flags.copy()
            ended = finished | crashed
            self.live[ended] = False
            self._n_live = int(np.count_nonzero(self.live))
            return StepResult(reward, terms, ended, truncated, finished, crashed, n_ended)
        return StepResult(reward, terms, self._nobody, truncated, self._nobody, self._nobody, 0)

    def step_held(
        self,
        inputs: np.ndarray,
        *,
        drive: Callable[[np.ndarray], None] | None = None,
        watch: np.ndarray | None = None,
        retire_finishers: bool = False,
    ) -> StepResult:
        """One env step (a decision): hold `inputs` (N, 2) for ``config.action_repeat`` simulator steps.

        Args:
            drive: called with `inputs` before every simulator step, to rewrite the rows of scripted cars.
            watch: the cars whose decision this is (default: all); the held steps stop early once none of
                them is racing, or when the race is truncated.
            retire_finishers: take cars off the track on the step they finish (the ParallelEnv's rule).

        Returns the steps' `StepResult` summed: rewards and terms added up, ``terminated``, ``finished``
        and ``crashed`` true where they happened on any step, ``truncated`` of the last step.
        """
        watch = slice(None) if watch is None else watch
        results = []
        for k in range(self.config.action_repeat):
            if drive is not None:
                drive(inputs)
            result = self.step(inputs)
            if retire_finishers and result.n_ended and result.finished.any():
                self.retire(np.flatnonzero(result.finished))
            if self.history is not None:
                self.history.push_sim(self.sim)
            results.append(result)
            # `live` changes only on a step on which a race ended (or all were truncated): check it then
            if result.truncated or ((k == 0 or result.n_ended) and not self.live[watch].any()):
                break
        return results[0] if len(results) == 1 else _add_results(results)

    def record_history(self, length: int = HISTORY_LEN) -> PoseHistory:
        """Record the last `length` poses of every car from now on (`history`); returns the `PoseHistory`.

        At every reset (and now) the history is filled with the constant-velocity past of each car
        (`PoseHistory.fill_past`), so that predictions can start on the first step.
        """
        if self.history is None or self.history.length != length:
            self.history = PoseHistory(self.track, self.n_cars, length)
            self.history.fill_past(self.sim)
        return self.history

    def retire(self, cars) -> None:
        """Take cars off the track (they finished): no more physics, contacts, laps or visibility."""
        self.sim.remove(cars)

    def observe(self, rng: np.random.Generator | None):
        """Fresh observations of all cars (see `Observer.observe`)."""
        return self.observer.observe(self.sim, rng)


class CoreEnvMixin:
    """What both envs expose of their `core` (a `RaceCore`): the config, the simulator, the track and the
    feature names. Rendering and overlays come from `f1race_env.display.DisplayMixin`."""

    core: RaceCore

    @property
    def config(self) -> RaceConfig:
        """The env's `RaceConfig`."""
        return self.core.config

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


def _same_track(a: Track, b: Track) -> bool:
    """Whether two tracks are the same one (the same object, or equal points and widths)."""
    return a is b or (
        a.points.shape == b.points.shape
        and np.array_equal(a.points, b.points)
        and np.array_equal(a.point_width_left, b.point_width_left)
        and np.array_equal(a.point_width_right, b.point_width_right)
    )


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


def _add_results(results: list[StepResult]) -> StepResult:
    """Consecutive simulator steps' results as one (see `RaceCore.step_held`): the sums in step order."""
    first, last = results[0], results[-1]
    reward = first.reward + results[1].reward
    for result in results[2:]:
        reward += result.reward  # in place: the same sums as (a + b) + c
    terms = {}
    for name in dict.fromkeys(name for result in results for name in result.reward_terms):
        total = first.reward_terms.get(name, 0.0)
        for result in results[1:]:
            total = total + result.reward_terms.get(name, 0.0)
        terms[name] = total
    flags = ("terminated", "finished", "crashed")
    n_ended = sum(result.n_ended for result in results)
    if n_ended:
        terminated, finished, crashed = (np.logical_or.reduce([getattr(r, flag) for r in results]) for flag in flags)
    else:  # nothing ended on any step: every flag is False
        terminated, finished, crashed = (np.zeros(len(reward), dtype=np.bool_) for _ in flags)
    return StepResult(reward, terms, terminated, last.truncated, finished, crashed, n_ended)


def _end_of_race(laps, crashed, live, target_laps, end_on_crash, flags) -> int:
    """Which live cars finished (`flags[0]`) or crashed (`flags[1]`) on this step; returns how many.

    Plain numpy: it runs only on steps with a lap or a crash, so a numba kernel would save little per call
    and cost a compilation on the first run of a fresh checkout (docs/performance.md).
    """
    if target_laps > 0:
        np.logical_and(live, laps >= target_laps, out=flags[0])
    else:
        flags[0] = False
    if end_on_crash:
        np.logical_and(live, crashed, out=flags[1])
    else:
        flags[1] = False
    return int(np.count_nonzero(flags[0] | flags[1]))
