"""Opponents' predicted trajectories as observations: `PredictionObservation` (Gymnasium) and
`ParallelPredictionObservation` (PettingZoo).

Each wrapper takes any object with the predictor protocol's ``predict(history, context) -> (B, n, 4)``
(duck-typed: this package does not import `predictors` or torch). On every decision it:

1. picks the cars of the observation's opponent slots: the `observed_opponents` nearest other cars within
   `opponent_range` that are still on the track, nearest first (the rule of `f1race_env.observations`);
2. takes their last 10 observed poses from the env's `PoseHistory` (recorded every 0.01 s simulator step,
   `RaceCore.record_history`) and adds the dataset's sensor noise, N(0, `sigma`) on x, y, theta and v of
   every step, drawn from the env's seeded generator (``env.unwrapped.np_random``);
3. predicts all of them in one batched call;
4. appends, per slot, the predicted positions every `every`-th step (steps 10, 20, ..., 60 by default) as
   (dx, dy) in the observing car's frame (x ahead, y left), and, with `regions` (an object with
   ``region(prediction, last_pose)`` returning bounds ``lower`` and ``upper`` (B, n, D), such as a
   `predictors.conformal.ConformalRegions`), the region's half-widths at the same steps (half of
   ``upper - lower`` per dimension; a circle's radius). An empty slot holds dx = `opponent_range`, dy = 0
   (as the base observation pads) and zero widths.

Split-conformal regions have the same widths for every prediction: their features are constants unless
the regions adapt (ACI). ``info["predictions"]`` holds what was predicted (the cars, the noisy inputs, the
world-frame trajectories and widths). The predictor's cost is kept in `seconds` and `calls` of the wrapper
and, with ``timing=True``, reported per decision in ``info["prediction_seconds"]`` (off by default: a
wall time differs between two runs of the same seed, and Gymnasium's ``check_env`` compares infos).

An object with ``future_of(env, cars) -> (B, n, 4)`` instead of ``predict`` (like `TrueFuture`, the
oracle) is asked directly for the cars' futures.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from functools import cached_property

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numba import njit
from pettingzoo.utils import BaseParallelWrapper

from f1race_env.layout import HISTORY_LEN, HORIZON, NOISY_FEATURES
from f1race_env.sim import POSE_COLUMNS


@dataclass(frozen=True)
class PredictionLayout:
    """What the prediction features of one observation hold (see the module docstring)."""

    slots: int
    """Opponent slots (the base observation's `observed_opponents`)."""
    reach: float
    """`opponent_range` (m): the padding of an empty slot, and the bound of the positions with `span`."""
    every: int = 10
    """Every how many predicted steps a position is observed."""
    horizon: int = HORIZON
    """Predicted steps."""
    region_dims: int = 0
    """Half-widths per observed step (0: no regions; 2 for rectangle and Frenet regions, 1 for circles)."""
    span: float = 8.0
    """How far (m) a predicted point may lie beyond `reach` before it is clipped (v_max x the horizon)."""

    def __post_init__(self) -> None:
        if not 1 <= self.every <= self.horizon:
            raise ValueError(f"every must be in [1, horizon={self.horizon}], got {self.every!r}")

    @property
    def steps(self) -> np.ndarray:
        """The observed predicted steps (0-based indices into the horizon): every-1, 2 every-1, ..."""
        return np.arange(self.every - 1, self.horizon, self.every)

    @property
    def per_slot(self) -> int:
        return len(self.steps) * (2 + self.region_dims)

    @property
    def size(self) -> int:
        return self.slots * self.per_slot

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(low, high) float32 of the features: positions within reach + span, widths in [0, 2 (reach + span)]."""
        far = self.reach + self.span
        per_step_low = [-far, -far] + [0.0] * self.region_dims
        per_step_high = [far, far] + [2 * far] * self.region_dims
        n = len(self.steps) * self.slots
        return np.tile(per_step_low, n).astype(np.float32), np.tile(per_step_high, n).astype(np.float32)

    def features(self, me: np.ndarray, futures: np.ndarray, widths: np.ndarray | None, filled: int) -> np.ndarray:
        """The features (size,) float32 of one observing car with pose `me` [x, y, yaw]: `futures` (B, n, 2)
        of its `filled` (= B) slot cars, world frame, nearest first; `widths` (B, n, region_dims) or None."""
        out = np.empty(self.size, dtype=np.float32)
        me = np.asarray(me, dtype=np.float64)
        futures = np.asarray(futures, dtype=np.float64)
        widths = _NO_WIDTHS if widths is None or not self.region_dims else np.asarray(widths, dtype=np.float64)
        low, high = self._clip_bounds
        per_step, reach = 2 + self.region_dims, float(self.reach)
        _slot_features(me, futures, widths, int(filled), self._steps, per_step, reach, low, high, out)
        return out

    @cached_property
    def _steps(self) -> np.ndarray:
        return self.steps

    @cached_property
    def _clip_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return tuple(bound.astype(np.float64) for bound in self.bounds())


_NO_WIDTHS = np.zeros((0, 0, 0))


@njit(cache=True)
def _slot_features(me, futures, widths, filled, steps, per_step, reach, low, high, out):
    """`PredictionLayout.features` into `out` (size,) float32 with numpy's operations in numpy's order: per
    slot and observed step, (c dx + s dy, -s dx + c dy) of the point's offset (dx, dy) from `me` (c, s: cos
    and sin of its yaw) and the `per_step - 2` half-widths, or (reach, 0, ...) for an empty slot; each value
    clipped as `np.clip` does (NaN kept, else raised to `low`, then lowered to `high`), then rounded."""
    c, s = np.cos(me[2]), np.sin(me[2])
    n_steps = steps.shape[0]
    for slot in range(out.shape[0] // (n_steps * per_step)):
        for k in range(n_steps):
            at = (slot * n_steps + k) * per_step
            for j in range(per_step):
                if slot >= filled:
                    value = reach if j == 0 else 0.0
                elif j < 2:
                    dx, dy = futures[slot, steps[k], 0] - me[0], futures[slot, steps[k], 1] - me[1]
                    value = c * dx + s * dy if j == 0 else -s * dx + c * dy
                else:
                    value = widths[slot, steps[k], j - 2]
                if not np.isnan(value):
                    value = value if value > low[at + j] else low[at + j]
                    value = value if value < high[at + j] else high[at + j]
                out[at + j] = value


def nearest_cars(state: np.ndarray, visible: np.ndarray, me: int, k: int, reach: float) -> np.ndarray:
    """The up to `k` nearest `visible` cars other than `me` within `reach` metres, nearest first."""
    d2 = np.sum((state[:, :2] - state[me, :2]) ** 2, axis=1)
    near = visible.copy()
    near[me] = False
    near &= d2 <= reach * reach
    cars = np.flatnonzero(near)
    return cars[np.argsort(d2[cars], kind="stable")][:k]


def half_widths(region) -> np.ndarray:
    """(B, n, D) half of each region's extent per dimension (a circle's radius), 0 where empty, inf-free."""
    lower, upper = np.asarray(region.lower), np.asarray(region.upper)
    extent = np.maximum(upper - lower, 0.0)
    half = extent if extent.shape[-1] == 1 else 0.5 * extent
    return np.nan_to_num(half, nan=0.0, posinf=np.finfo(np.float32).max)


class _Predictions:
    """What both wrappers share: the noisy inputs, the one batched call, the regions."""

    def __init__(self, base_env, predictor, regions, sigma: float):
        if not (hasattr(predictor, "predict") or hasattr(predictor, "future_of")):
            raise TypeError(f"predictor must have predict(history, context) or future_of(env, cars), got {predictor!r}")
        if regions is not None and not hasattr(regions, "region"):
            raise TypeError(f"regions must have region(prediction, last_pose), got {regions!r}")
        sigma = float(sigma)
        if not (np.isfinite(sigma) and sigma >= 0):
            raise ValueError(f"sigma must be a finite number >= 0, got {sigma!r}")
        self.env = base_env
        self.predictor = predictor
        self.regions = regions
        self.sigma = sigma
        self.history = base_env.core.record_history(HISTORY_LEN)
        self.seconds = 0.0
        self.calls = 0

    def region_dims(self) -> int:
        """Half-widths per step of the regions (from one probe region), 0 without regions."""
        if self.regions is None:
            return 0
        probe = np.zeros((1, HORIZON, 4))
        return int(np.asarray(self.regions.region(probe, np.zeros((1, 3))).lower).shape[-1])

    def predict(self, cars: np.ndarray) -> tuple[dict, float]:
        """Predictions of `cars`: (dict of ``cars``, noisy ``history`` and ``context``, ``trajectories``
        (B, n, 4) and ``half_widths`` (B, n, D) or None; the predictor's wall time in seconds)."""
        history, context = self.history.inputs()
        history, context = history[cars], context[cars]
        if self.sigma:
            noise = self.env.np_random.standard_normal((len(cars), history.shape[1], NOISY_FEATURES))
            noisy = history.astype(np.float64)
            noisy[..., :NOISY_FEATURES] += self.sigma * noise
            history = noisy.astype(np.float32)
        start = time.perf_counter()
        if not len(cars):
            trajectories = np.zeros((0, HORIZON, 4))
        elif hasattr(self.predictor, "future_of"):
            trajectories = np.asarray(self.predictor.future_of(self.env, cars), dtype=np.float64)
        else:
            trajectories = np.asarray(self.predictor.predict(history, context), dtype=np.float64)
        widths = None
        if self.regions is not None and len(cars):
            widths = half_widths(self.regions.region(trajectories, history[:, -1, :3]))
        seconds = time.perf_counter() - start
        self.seconds += seconds
        self.calls += 1
        if trajectories.shape != (len(cars), HORIZON, 4):
            raise ValueError(
                f"the predictor returned shape {trajectories.shape} for {len(cars)} cars; expected ({len(cars)}, "
                f"{HORIZON}, 4)"
            )
        found = {
            "cars": cars,
            "history": history,
            "context": context,
            "trajectories": trajectories,
            "half_widths": widths,
        }
        return found, seconds


def _layout_of(base_env, region_dims: int, every: int) -> PredictionLayout:
    config = base_env.config
    span = config.vehicle.v_max * HORIZON * config.dt
    return PredictionLayout(config.observed_opponents, config.opponent_range, every, HORIZON, region_dims, span)


def _extended_box(base: spaces.Space, layout: PredictionLayout) -> spaces.Box:
    if not isinstance(base, spaces.Box) or len(base.shape) != 1:
        raise ValueError(f"the prediction wrappers extend a flat Box observation; got {base} (use observation='state')")
    low, high = layout.bounds()
    return spaces.Box(np.concatenate([base.low, low]), np.concatenate([base.high, high]), dtype=np.float32)


class _CostMixin:
    _source: _Predictions

    @property
    def seconds(self) -> float:
        """The predictor's wall time so far (s)."""
        return self._source.seconds

    @property
    def calls(self) -> int:
        """Batched predictor calls so far (one per decision)."""
        return self._source.calls


class PredictionObservation(_CostMixin, gym.Wrapper, gym.utils.RecordConstructorArgs):
    """F1Race-v0 with the opponents' predicted trajectories appended to the observation (module docstring).

    Args:
        env: an F1Race-v0 env (``gym.make("F1Race-v0", ...)`` or ``F1RaceOvertake-v0``) with a flat Box
            observation (``observation="state"`` or ``"state+lidar"``).
        predictor: ``predict(history (B, 10, 5), context (B, K + 1)) -> (B, 60, 4)``, or ``future_of``.
        regions: optional conformal regions (``region(prediction, last_pose)``) whose half-widths are appended.
        every: every how many predicted steps a position is observed (10: six points over 0.6 s).
        sigma: standard deviation of the sensor noise on the predictor's inputs (the dataset's 0.01).
        timing: report the predictor's wall time per decision in ``info["prediction_seconds"]``.
    """

    def __init__(self, env: gym.Env, predictor, regions=None, every: int = 10, sigma: float = 0.01, timing=False):
        gym.utils.RecordConstructorArgs.__init__(
            self, predictor=predictor, regions=regions, every=every, sigma=sigma, timing=timing
        )
        gym.Wrapper.__init__(self, env)
        base = env.unwrapped
        self.timing = bool(timing)
        self._source = _Predictions(base, predictor, regions, sigma)
        self.layout = _layout_of(base, self._source.region_dims(), every)
        self.observation_space = _extended_box(env.observation_space, self.layout)

    def _observe(self, observation: np.ndarray, info: dict) -> tuple[np.ndarray, dict]:
        base = self.env.unwrapped
        sim = base.sim
        cars = nearest_cars(sim.state, sim.active, 0, self.layout.slots, self.layout.reach)
        found, seconds = self._source.predict(cars)
        me = sim.state[0, [0, 1, 4]]
        features = self.layout.features(me, found["trajectories"], found["half_widths"], len(cars))
        info = {**info, "predictions": found}
        if self.timing:
            info["prediction_seconds"] = seconds
        return np.concatenate([observation, features]).astype(np.float32), info

    def reset(self, *, seed=None, options=None):
        observation, info = self.env.reset(seed=seed, options=options)
        return self._observe(observation, info)

    def step(self, action):
        observation, reward, terminated, truncated, info = self.env.step(action)
        observation, info = self._observe(observation, info)
        return observation, reward, terminated, truncated, info


class ParallelPredictionObservation(_CostMixin, BaseParallelWrapper):
    """The ParallelEnv with every agent's view of the other cars' predicted trajectories appended.

    Each car is predicted once per decision (one batched call for every car in some agent's slots); each
    agent then sees the predictions of its own nearest cars in its own frame. Arguments as
    `PredictionObservation` (an oracle ``future_of`` is not supported: the future depends on the agents).
    """

    def __init__(self, env, predictor, regions=None, every: int = 10, sigma: float = 0.01, timing: bool = False):
        super().__init__(env)
        self.timing = bool(timing)
        if not hasattr(predictor, "predict"):
            raise TypeError(f"predictor must have predict(history, context), got {predictor!r}")
        base = env.unwrapped
        self._source = _Predictions(base, predictor, regions, sigma)
        self.layout = _layout_of(base, self._source.region_dims(), every)
        self.observation_spaces = {
            agent: _extended_box(env.observation_space(agent), self.layout) for agent in env.possible_agents
        }

    def observation_space(self, agent):
        return self.observation_spaces[agent]

    def _observe(self, observations: dict, infos: dict) -> tuple[dict, dict]:
        base = self.env.unwrapped
        sim = base.sim
        index = {agent: k for k, agent in enumerate(base.possible_agents)}
        slots = {
            a: nearest_cars(sim.state, sim.active, index[a], self.layout.slots, self.layout.reach) for a in observations
        }
        cars = np.unique(np.concatenate([*slots.values(), np.zeros(0, dtype=np.int64)])).astype(np.int64)
        found, seconds = self._source.predict(cars)
        row = {car: k for k, car in enumerate(cars.tolist())}
        out, new_infos = {}, {}
        for agent, observation in observations.items():
            rows = [row[c] for c in slots[agent].tolist()]
            widths = None if found["half_widths"] is None else found["half_widths"][rows]
            me = sim.state[index[agent], [0, 1, 4]]
            features = self.layout.features(me, found["trajectories"][rows], widths, len(rows))
            out[agent] = np.concatenate([observation, features]).astype(np.float32)
            new_infos[agent] = dict(infos.get(agent, {}))
            if self.timing:
                new_infos[agent]["prediction_seconds"] = seconds
        return out, new_infos

    def reset(self, seed=None, options=None):
        observations, infos = self.env.reset(seed=seed, options=options)
        return self._observe(observations, infos)

    def step(self, actions):
        observations, rewards, terminations, truncations, infos = self.env.step(actions)
        if not observations:
            return observations, rewards, terminations, truncations, infos
        observations, infos = self._observe(observations, infos)
        return observations, rewards, terminations, truncations, infos


class TrueFuture:
    """The oracle of the RL benchmark: the cars' true next 60 steps in F1Race-v0, simulated ahead on a copy
    of the race with the ego car holding its last command and the scripted opponents driving as they will.

    (The ego car's own future actions are unknown, so where an opponent reacts to the ego car, by slowing
    behind it, the oracle is exact only while the ego car holds its command.)
    """

    def future_of(self, env, cars: np.ndarray) -> np.ndarray:
        """(B, 60, 4) [x, y, theta, v] of `cars` (rows of the race) over the next `HORIZON` simulator steps."""
        core = env.core
        sim = core.sim.copy()
        opponents = None if env.opponents is None else env.opponents.copy()
        inputs = env.inputs.copy()
        states = np.empty((HORIZON, len(cars), sim.state.shape[1]))
        for k in range(HORIZON):
            if opponents is not None:
                inputs[1:] = opponents.inputs(sim, core.action_type)
            sim.advance(inputs, core.action_type)
            states[k] = sim.state[cars]
        return states.take(POSE_COLUMNS, axis=2).transpose(1, 0, 2).copy()  # (B, n, 4) poses, C order
