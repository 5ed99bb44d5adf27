"""PettingZoo ParallelEnv: N caller-controlled F1TENTH cars racing on one track."""

from __future__ import annotations

import numpy as np
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv

from f1race_env.core import CoreEnvMixin, RaceCore, check_max_steps, check_race_options
from f1race_env.display import Display, DisplayMixin
from f1race_env.racelines import RACELINE_KINDS

DEFAULT_TRACK = "sweeper"
DEFAULT_MAX_STEPS = 6000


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

    Per step: ``progress`` x metres of centerline progress - ``collision`` if touching another car
    - ``off_track`` if a body corner is off the track - ``step`` + ``finish`` on completing the race
    (`RewardConfig`, defaults 1, 10, 10, 0, 0).

    ## Starting State

    ``start="grid"`` (default): car k in slot k of a staggered grid behind s = 0 (1.5 m apart, 0.4 m left
    and right of the centerline), at rest. ``"shuffled_grid"``: slots in an order drawn from the seed.
    ``"random"``: random places along the centerline (or ``start_line``) at least 1.5 m apart, from the
    seed. ``reset(options={"states": (N, 7) array})`` places the cars exactly; ``options={"start": kind}``
    overrides the start kind for one reset. Other option keys are ignored.

    ## Episode End

    An agent terminates when it completes ``laps`` laps (its car then leaves the track) or, with
    ``crash_mode`` ``"stop"`` (default: the car stays as a stopped obstacle) or ``"remove"`` (the car is
    taken out), when it hits a wall or another car; ``"ignore"`` only penalises contacts. All remaining
    agents are truncated after ``max_steps`` steps (default 6000 = 60 s). As PettingZoo requires, a done
    agent is reported (terminated / truncated True) in the step's dicts once, then leaves ``agents`` and
    the following steps' dicts.

    ## Info

    Per agent: ``lap`` (completed laps), ``progress`` (metres since its start), ``collided`` and
    ``off_track`` (this step).

    ## Arguments

    ``track`` (built-in name, ``"generated-<seed>"`` for `generate_track(seed)`, `Track` or F1TENTH
    centerline CSV path, as `f1race_env.tracks.get_track` reads it; default "sweeper"), ``n_cars`` (2),
    ``max_steps`` (6000; None: never truncate), ``render_mode`` ("human" or "rgb_array"), ``render_size``
    ((800, 800)), and as keywords the race options (`f1race_env.core.RACE_OPTIONS`: ``start``, actions,
    observations, ``reward``, ``laps``, ``crash_mode``, ``vehicle``, ``dt``, ...), documented with their
    defaults in `f1race_env.core.RaceCore`. An unknown keyword raises TypeError.

    ## Rendering

    Frames show the track surface and boundaries, the start line, the four standard race lines
    (`f1race_env.racelines.standard_lines`: center, left, right, race; built on the first frame and cached
    per track), a legend, and the cars as oriented boxes labelled with their agent names.
    ``render_fps`` is 50: the simulator runs at 100 Hz, so human mode draws every second step.
    Overlays (objects with ``draw(canvas)``) are added with ``add_overlay`` / ``set_overlays``.
    """

    metadata = {
        "name": "f1race_v0",
        "render_modes": ["human", "rgb_array"],
        "render_fps": 50,
        "is_parallelizable": True,
    }

    def __init__(
        self,
        track=DEFAULT_TRACK,
        n_cars: int = 2,
        *,
        max_steps: int | None = DEFAULT_MAX_STEPS,
        render_mode: str | None = None,
        render_size: tuple[int, int] = (800, 800),
        **race_options,
    ):
        check_race_options(type(self).__name__, race_options)
        self.max_steps = check_max_steps(max_steps)
        self.core = RaceCore(track, n_cars, **race_options)
        self.possible_agents = [f"car_{k}" for k in range(self.core.n_cars)]
        self.agents: list[str] = []
        self._index = {a: k for k, a in enumerate(self.possible_agents)}
        self.observation_spaces = {a: self.core.observer.make_space() for a in self.possible_agents}
        self.action_spaces = {a: self.core.make_action_space() for a in self.possible_agents}
        self.render_mode = render_mode
        self._display = Display(self.core, render_mode, self.metadata["render_modes"],
                                self.metadata["render_fps"], labels=self.possible_agents, lines=RACELINE_KINDS,
                                size=render_size)
        self._np_random: np.random.Generator | None = None
        self._np_random_seed: int | None = None
        self._live_rows: list[int] = []
        self._live_idx = np.zeros(0, dtype=np.int64)

    # --- spaces and properties ------------------------------------------------------------------
    def observation_space(self, agent: str):
        return self.observation_spaces[agent]

    def action_space(self, agent: str):
        return self.action_spaces[agent]

    @property
    def np_random(self) -> np.random.Generator:
        """The env's generator (start positions, LiDAR noise); seeded by `reset(seed=...)`."""
        if self._np_random is None:
            self._np_random, self._np_random_seed = seeding.np_random()
        return self._np_random

    # --- API ------------------------------------------------------------------------------------
    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None or self._np_random is None:
            self._np_random, self._np_random_seed = seeding.np_random(seed)
        options = options or {}
        self.core.reset(self._np_random, states=options.get("states"), start=options.get("start"))
        self.agents = self.possible_agents[:]
        self._live_rows = list(range(len(self.agents)))
        self._live_idx = np.arange(len(self.agents), dtype=np.int64)
        batch = self.core.observe(self._np_random)
        observations = self._rows(batch)
        infos = self._infos()
        self._display.after_step()
        return observations, infos

    def step(self, actions: dict):
        agents = self.agents
        if not agents:
            if self._np_random is None:
                raise RuntimeError("call reset() before step()")
            return {}, {}, {}, {}, {}  # everyone is done (PettingZoo wrappers may still step once)
        core = self.core
        try:
            stacked = np.array([actions[a] for a in agents], dtype=np.float64)
        except KeyError:
            missing = [a for a in agents if a not in actions]
            raise ValueError(f"step() needs an action for every live agent; missing {missing}") from None
        except (TypeError, ValueError):
            stacked = None
        if stacked is None or stacked.shape != (len(agents), 2):
            self._raise_bad_shape(actions)
        bad = core.set_actions(stacked, self._live_idx)
        if bad >= 0:
            agent = agents[bad]
            raise ValueError(f"action of agent {agent!r} must be finite, got {actions[agent]!r}")
        n_done = core.step()
        if n_done:
            finished = core.finished
            if finished.any():
                core.retire(np.flatnonzero(finished))
            done = finished | core.crashed_now
            done_list = (done if len(agents) == core.n_cars else done[self._live_idx]).tolist()
        batch = core.observe(self._np_random)
        truncate = self.max_steps is not None and core.sim.step_count >= self.max_steps
        reward = core.reward
        reward_list = (reward if len(agents) == core.n_cars else reward[self._live_idx]).tolist()
        observations = self._rows(batch)
        rewards = dict(zip(agents, reward_list, strict=True))
        terminations = dict(zip(agents, done_list, strict=True)) if n_done else dict.fromkeys(agents, False)
        truncations = dict.fromkeys(agents, truncate)
        infos = self._infos()
        if truncate:
            self._set_live([])
        elif n_done:
            self._set_live([a for a, d in zip(agents, done_list, strict=True) if not d])
        self._display.after_step()
        return observations, rewards, terminations, truncations, infos

    # --- helpers --------------------------------------------------------------------------------
    def _set_live(self, agents: list[str]) -> None:
        self.core.live[:] = False
        rows = [self._index[a] for a in agents]
        self.core.live[rows] = True
        self.agents = agents
        self._live_rows = rows
        self._live_idx = np.array(rows, dtype=np.int64)

    def _rows(self, batch) -> dict:
        agents = self.agents
        if self.core.observer.kind == "dict":
            state, lidar = batch["state"], batch["lidar"]
            return {a: {"state": state[k], "lidar": lidar[k]}
                    for a, k in zip(agents, self._live_rows, strict=True)}
        return {a: batch[k] for a, k in zip(agents, self._live_rows, strict=True)}

    def _infos(self) -> dict:
        sim = self.core.sim
        laps, progress = sim.laps.tolist(), sim.progress.tolist()
        collided, off_track = sim.collided.tolist(), sim.off_track.tolist()
        return {
            a: {"lap": laps[k], "progress": progress[k], "collided": collided[k], "off_track": off_track[k]}
            for a, k in zip(self.agents, self._live_rows, strict=True)
        }

    def _raise_bad_shape(self, actions: dict):
        for a in self.agents:
            try:
                shape = np.shape(np.asarray(actions[a], dtype=np.float64))
            except (TypeError, ValueError):
                raise ValueError(f"action of agent {a!r} must be a numeric array of shape (2,), "
                                 f"got {actions[a]!r}") from None
            if shape != (2,):
                raise ValueError(f"action of agent {a!r} must have shape (2,), got shape {shape}: "
                                 f"{actions[a]!r}")
        raise ValueError(f"actions must map each live agent to an array of shape (2,), got {actions!r}")
