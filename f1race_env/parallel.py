"""PettingZoo ParallelEnv: N caller-controlled F1TENTH cars racing on one track."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv

from f1race_env.config import RaceConfig, env_config
from f1race_env.core import CoreEnvMixin, RaceCore
from f1race_env.display import RENDER_MODES, Display, DisplayMixin, with_render_fps
from f1race_env.racelines import RACELINE_KINDS

#: The ParallelEnv's race when no config is given: `RaceConfig()` (sweeper, 2 cars, grid, 1 lap, 6000 steps).
DEFAULT_CONFIG = RaceConfig()


class RaceParallelEnv(CoreEnvMixin, DisplayMixin, ParallelEnv):
    """N F1TENTH cars on one track, all controlled by the caller (PettingZoo Parallel API).

    Agents are ``car_0`` ... ``car_{N-1}``; agent ``car_k`` drives car k of the simulator (`RaceSim`,
    F1TENTH single-track dynamics, RK4, dt = 0.01 s, 2-step steering delay, true body-box collisions).

    ## Action Space

    Per agent ``Box(-1, 1, (2,), float32)``. With ``action_type="highlevel"`` (default) the components are
    [steering angle, speed], mapped linearly onto [s_min, s_max] = [-0.4189, 0.4189] rad and
    [0, max_speed] m/s (max_speed 8 by default; [v_min, max_speed] with ``allow_reverse=True``).
    With ``action_type="raw"`` they are [steering rate, acceleration] on [-3.2, 3.2] rad/s and
    [-9.51, 9.51] m/s^2. ``normalize_actions=False`` makes the Box the physical range itself.
    Actions outside the Box are clipped into it; a NaN or infinite action raises ValueError.

    ## Observation Space

    ``observation="state"`` (default): a flat ``Box`` float32 of 8 + C + 5 K features
    (`f1race_env.observations`; names in ``env.feature_names``): speed, yaw rate, slip, steering angle,
    Frenet offset, heading error, room to the left and right edges, centerline curvature at C distances
    ahead (default 0, 1, 2, 4, 8 m), and for the K (``observed_opponents``, default 3) nearest other cars
    within ``opponent_range`` (20 m): present flag, dx, dy in the car's frame, heading difference and
    speed difference. Empty opponent slots hold [0, R, 0, 0, 0]. Every value is clipped into finite,
    realistic bounds (see the module `f1race_env.observations`). ``"lidar"``: the LiDAR ranges only
    (``lidar=`` settings: beams 1080, fov 4.7 rad, range 30 m, noise std 0.01 m, noise drawn from the
    env's seeded generator; walls and other cars are seen); ``"state+lidar"``: both in one Box;
    ``"dict"``: ``Dict(state=..., lidar=...)``.

    ## Rewards

    The sum of named terms, each weighted by ``reward`` (`RewardConfig`, see `f1race_env.rewards`):
    ``progress`` (1) x metres of centerline progress this step, ``collision`` (10) x -1 while touching
    another car, ``off_track`` (10) x -1 while a body corner is off the track, ``step`` (0) x -1 every step,
    ``finish`` (0) x +1 on completing the race. ``reward_fn`` replaces them with a custom function
    ``reward_fn(transition) -> {name: (N,) array}``. ``info["reward_terms"]`` holds each agent's terms.

    ## Starting State

    ``start="grid"`` (default): car k in slot k of a staggered grid behind s = 0 (1.5 m apart, 0.4 m left
    and right of the centerline), at rest. ``"shuffled_grid"``: slots in an order drawn from the seed.
    ``"random"``: random places along the centerline (or ``start_line``) at least 1.5 m apart, from the
    seed. ``reset(options={"states": (N, 7) array})`` places the cars exactly; ``options={"start": kind}``
    overrides the start kind for one reset. Other option keys are ignored. Given states must be physical
    (see `RaceSim.check_states`), and a grid or random start must fit on the track (ValueError when the env
    is made, naming the largest number of cars that fits); a reset that raises changes nothing.

    ## Episode End

    An agent terminates when it completes ``laps`` laps (its car then leaves the track) or, with
    ``crash_mode`` ``"stop"`` (default: the car stays as a stopped obstacle) or ``"remove"`` (the car is
    taken out), when it hits a wall or another car; ``"ignore"`` only penalises contacts. All remaining
    agents are truncated after ``max_steps`` env steps (default 6000 = 60 s at ``action_repeat=1``; PettingZoo's
    ``max_cycles=`` is accepted for it). With ``action_repeat=k`` every env step holds the actions for k
    simulator steps, summing the rewards; a car that ends its race on one of them sits out the rest of the
    decision. As PettingZoo requires, a done
    agent is reported (terminated / truncated True) in the step's dicts once, then leaves ``agents`` and
    the following steps' dicts.

    ## Info

    Per agent: ``lap`` (completed laps), ``progress`` (metres since its start), ``collided`` and
    ``off_track`` (this step); after a step also ``reward_terms`` (the weighted terms, summing to the reward).

    ## Arguments

    ``config``: a `RaceConfig` (default `DEFAULT_CONFIG`: "sweeper", 2 cars, ``max_steps`` 6000), or a track
    as a shorthand for ``track=``; keyword overrides of its fields (``track``, ``n_cars``, ``start``, the
    actions, observations, ``reward``, ``laps``, ``crash_mode``, ``max_steps``, ``vehicle``, ``dt``, ...,
    each documented in `RaceConfig`) replace them; an unknown keyword raises TypeError. ``render_mode``
    (``"rgb_array"``, or ``"human"`` where pygame is installed: ``metadata["render_modes"]`` lists
    ``"human"`` only then, and asking for it without pygame raises ``DependencyNotInstalled``) and
    ``render_size`` ((800, 800)).

    ## Global state

    ``state()`` returns one flat float32 vector in ``state_space`` for centralized critics: per car, in agent
    order, `f1race_env.observations.GLOBAL_FEATURES` (x, y, cos and sin of the yaw, speed, yaw rate, slip,
    steering, Frenet s as a fraction of the lap, offset d, and 1 while the car is still racing), clipped into
    the space's bounds (the track's bounding box, widened by its widest half-width + 1 m, for x and y).

    ## Rendering

    Frames show the track surface and boundaries, the start line, the four standard race lines
    (`f1race_env.racelines.standard_lines`: center, left, right, race; built on the first frame and cached
    per track), a legend, and the cars as oriented boxes labelled with their agent names.
    ``metadata["render_fps"]`` is the decision rate ``1 / (action_repeat * dt)`` (100 at the default
    ``action_repeat=1``), so one frame per step plays at real speed; the human window draws at most 50
    frames a second (every second step at 100 Hz).
    Overlays (objects with ``draw(canvas)``) are added with ``add_overlay`` / ``set_overlays``.
    """

    metadata = {
        "name": "f1race_v0",
        "render_modes": RENDER_MODES,
        "render_fps": 100,
        "is_parallelizable": True,
    }

    def __init__(
        self,
        config: RaceConfig | None = None,
        *,
        render_mode: str | None = None,
        render_size: tuple[int, int] = (800, 800),
        **overrides,
    ):
        self.core = RaceCore(env_config(config, DEFAULT_CONFIG, overrides))
        self.possible_agents = [f"car_{k}" for k in range(self.core.n_cars)]
        self.agents: list[str] = []
        self._index = {a: k for k, a in enumerate(self.possible_agents)}
        self.observation_spaces = {a: self.core.observer.make_space() for a in self.possible_agents}
        self.action_spaces = {a: self.core.make_action_space() for a in self.possible_agents}
        #: the space of `state()`, the global state for centralized critics
        self.state_space = self.core.observer.make_state_space(self.core.n_cars)
        self.render_mode = render_mode
        self.metadata = with_render_fps(self.metadata, self.core.config)
        self._display = Display(
            self.core,
            render_mode,
            self.metadata["render_modes"],
            labels=self.possible_agents,
            lines=RACELINE_KINDS,
            size=render_size,
        )
        self._np_random: np.random.Generator | None = None
        self._np_random_seed: int | None = None
        self._has_reset = False  # reading np_random before reset() creates a generator, not a race
        self._live_rows: list[int] = []
        self._live_idx = np.zeros(0, dtype=np.int64)
        self._inputs = np.zeros((self.core.n_cars, 2))

    @property
    def max_steps(self) -> int | None:
        """Steps after which every agent is truncated (None: never)."""
        return self.core.config.max_steps

    # --- spaces and properties ------------------------------------------------------------------
    def observation_space(self, agent: str):
        return self.observation_spaces[agent]

    def action_space(self, agent: str):
        return self.action_spaces[agent]

    def state(self) -> np.ndarray:
        """The global state (in `state_space`): every car's row of `f1race_env.observations.GLOBAL_FEATURES`
        (world pose, speed, yaw rate, slip, steering, lap fraction, offset, still racing), car 0 first."""
        if not self._has_reset:
            raise RuntimeError("call reset() before state()")
        return self.core.observer.global_state(self.core.sim, self.core.live)

    @property
    def np_random(self) -> np.random.Generator:
        """The env's generator (start positions, LiDAR noise); seeded by `reset(seed=...)`."""
        if self._np_random is None:
            self._np_random, self._np_random_seed = seeding.np_random()
        return self._np_random

    # --- API ------------------------------------------------------------------------------------
    def reset(self, seed: int | None = None, options: dict | None = None):
        """Start a race. Everything is checked before anything changes: a reset that raises (bad `seed`,
        `options["states"]` or `options["start"]`) leaves the env, its generator included, as it was."""
        if seed is not None or self._np_random is None:
            rng, rng_seed = seeding.np_random(seed)  # kept only if the reset succeeds
        else:
            rng, rng_seed = self._np_random, self._np_random_seed
        options = options or {}
        saved = rng.bit_generator.state
        try:
            self._inputs = self.core.reset(rng, states=options.get("states"), start=options.get("start"))
        except BaseException:
            rng.bit_generator.state = saved
            raise
        self._np_random, self._np_random_seed = rng, rng_seed
        self._has_reset = True
        self._set_agents()
        observations = self._rows(self.core.observe(self._np_random))
        infos = self._infos()
        self._display.after_reset()
        return observations, infos

    def step(self, actions: dict):
        agents = self.agents
        if not agents:
            if not self._has_reset:
                raise RuntimeError("call reset() before step()")
            return {}, {}, {}, {}, {}  # everyone is done (PettingZoo wrappers may still step once)
        core = self.core
        if not isinstance(actions, Mapping):
            raise TypeError(f"actions must be a dict mapping each live agent to its action, got {actions!r}")
        bad = core.map_actions(self._stack(actions), self._live_idx, self._inputs)
        if bad >= 0:
            agent = agents[bad]
            raise ValueError(f"action of agent {agent!r} must be finite, got {actions[agent]!r}")
        result = core.step_held(self._inputs, retire_finishers=True)  # finishers leave the track
        observations = self._rows(core.observe(self._np_random))
        rewards = dict(zip(agents, self._of_agents(result.reward), strict=True))
        if result.n_ended:
            terminations = dict(zip(agents, self._of_agents(result.terminated), strict=True))
        else:
            terminations = dict.fromkeys(agents, False)
        truncations = dict.fromkeys(agents, result.truncated)
        infos = self._infos(result.reward_terms)
        if result.n_ended or result.truncated:
            self._set_agents()
        self._display.after_step()
        return observations, rewards, terminations, truncations, infos

    # --- helpers --------------------------------------------------------------------------------
    def _set_agents(self) -> None:
        """The agents whose cars are still racing."""
        rows = np.flatnonzero(self.core.live).tolist()
        self.agents = [self.possible_agents[k] for k in rows]
        self._live_rows = rows
        self._live_idx = np.array(rows, dtype=np.int64)

    def _of_agents(self, values: np.ndarray) -> list:
        """The entries of the agents (before the step's ends) of a per-car array, as a list."""
        return (values if len(self._live_rows) == self.core.n_cars else values[self._live_idx]).tolist()

    def _stack(self, actions: dict) -> np.ndarray:
        """The live agents' actions as one (M, 2) float64 array (ValueError naming a bad one)."""
        agents = self.agents
        try:
            stacked = np.array([actions[a] for a in agents])
            if stacked.dtype.kind not in "biuf":  # complex, object, strings: not actions
                stacked = None
            elif stacked.dtype != np.float64:
                stacked = stacked.astype(np.float64)
        except KeyError:
            missing = [a for a in agents if a not in actions]
            raise ValueError(f"step() needs an action for every live agent; missing {missing}") from None
        except (TypeError, ValueError):
            stacked = None
        if stacked is None or stacked.shape != (len(agents), 2):
            self._raise_bad_shape(actions)
        return stacked

    def _rows(self, batch) -> dict:
        agents = self.agents
        if self.core.observer.kind == "dict":
            state, lidar = batch["state"], batch["lidar"]
            return {a: {"state": state[k], "lidar": lidar[k]} for a, k in zip(agents, self._live_rows, strict=True)}
        return {a: batch[k] for a, k in zip(agents, self._live_rows, strict=True)}

    def _infos(self, reward_terms: dict | None = None) -> dict:
        sim = self.core.sim
        laps, progress = sim.laps.tolist(), sim.progress.tolist()
        collided, off_track = sim.collided.tolist(), sim.off_track.tolist()
        if reward_terms is None:
            return {
                a: {"lap": laps[k], "progress": progress[k], "collided": collided[k], "off_track": off_track[k]}
                for a, k in zip(self.agents, self._live_rows, strict=True)
            }
        names = tuple(reward_terms)
        terms = list(zip(*(value.tolist() for value in reward_terms.values()), strict=True)) if names else None
        return {
            a: {
                "lap": laps[k],
                "progress": progress[k],
                "collided": collided[k],
                "off_track": off_track[k],
                "reward_terms": dict(zip(names, terms[k], strict=True)) if names else {},
            }
            for a, k in zip(self.agents, self._live_rows, strict=True)
        }

    def _raise_bad_shape(self, actions: dict):
        for a in self.agents:
            try:
                if np.asarray(actions[a]).dtype.kind not in "biuf":
                    raise TypeError
                shape = np.shape(np.asarray(actions[a], dtype=np.float64))
            except (TypeError, ValueError):
                raise ValueError(
                    f"action of agent {a!r} must be a real-valued numeric array of shape (2,), got {actions[a]!r}"
                ) from None
            if shape != (2,):
                raise ValueError(f"action of agent {a!r} must have shape (2,), got shape {shape}: {actions[a]!r}")
        raise ValueError(f"actions must map each live agent to an array of shape (2,), got {actions!r}")
