"""Gymnasium F1Race-v0: one learning car among scripted opponents."""

from __future__ import annotations

from collections.abc import Sequence

import gymnasium as gym
import numpy as np

from f1race_env.config import RaceConfig, env_config
from f1race_env.controllers import DRIVER_KINDS, SPEED_FACTORS, DriverSpec, ScriptedCars
from f1race_env.core import CoreEnvMixin, RaceCore, race_line
from f1race_env.display import RENDER_MODES, Display, DisplayMixin, with_render_fps
from f1race_env.line_changes import LineChangingCars
from f1race_env.overtake import TASKS, OvertakeTask, PassCounter, chase_potential, overtake_start
from f1race_env.racelines import RACELINE_KINDS
from f1race_env.starts import start_states
from f1race_env.validation import check_int

#: The race of F1Race-v0 when no config is given: 3 opponents on a shuffled grid, a decision every 5 simulator
#: steps (20 Hz), no step limit of its own (``gym.make`` adds a ``TimeLimit`` of 1200 decisions = 60 s).
DEFAULT_CONFIG = RaceConfig(n_cars=4, start="shuffled_grid", max_steps=None, action_repeat=5)
#: Race lines the opponents pick from by default: all four standard lines (`RACELINE_KINDS`), the
#: minimum-curvature "race" line included (built once per track and vehicle, in about 0.1 s, then cached).
DEFAULT_OPPONENT_LINES = RACELINE_KINDS
DEFAULT_SPEED_FACTORS = SPEED_FACTORS

_EGO = np.zeros(1, dtype=np.int64)


class F1RaceEnv(CoreEnvMixin, DisplayMixin, gym.Env):
    """One learning ("ego") F1TENTH car racing scripted opponents (Gymnasium API, id ``F1Race-v0``).

    The ego car is car 0 of a `RaceSim`; the opponents (cars 1..M) follow race lines with pure pursuit or
    Stanley controllers at speed factors of the line's speed profile. Each opponent's driver, line and
    speed factor are drawn from ``self.np_random`` at every reset. With ``opponent_follow`` (default) an
    opponent caps its speed behind a car straight ahead (`follow_speed_limits`: a simple adaptive cruise
    control) and behind a car about to merge into its line (`merge_speed_limits`: where two lines cross,
    the car behind yields), so that scripted cars do not run into each other or the ego car; they never
    overtake where their lines come close (`f1race_env.controllers.ScriptedCars`).
    Observation, reward and episode-end code is the ParallelEnv's (`f1race_env.core.RaceCore`).

    ## Action Space

    ``Box(-1, 1, (2,), float32)``: [steering angle, speed] mapped linearly onto [-0.4189, 0.4189] rad and
    [0, max_speed] m/s (8 by default); ``action_type="raw"``: [steering rate, acceleration] on
    [-3.2, 3.2] rad/s and [-9.51, 9.51] m/s^2. Out-of-range actions are clipped; NaN raises ValueError.
    Each action is held for ``action_repeat`` (default 5) simulator steps of 0.01 s: one decision every
    0.05 s (20 Hz); the scripted opponents still act every 0.01 s.

    ## Observation Space

    As the ParallelEnv's (see `f1race_env.observations`): by default a flat float32 ``Box`` of 28 features
    (own speed, yaw rate, slip, steering, Frenet offset, heading error, room to both edges, curvature at
    0/1/2/4/8 m ahead, then 3 opponent slots of present, dx, dy, dheading, dspeed, nearest first, padded
    with [0, 20, 0, 0, 0]), clipped into finite bounds; optional LiDAR (``observation="lidar"``,
    ``"state+lidar"`` or ``"dict"``).

    ## Rewards

    As the ParallelEnv's, summed over the held simulator steps of the decision: named terms weighted by
    ``reward`` (`RewardConfig`): ``progress`` (1)
    x metres of centerline progress this step, ``collision`` (10) x -1 while touching another car,
    ``off_track`` (10) x -1 while a body corner is off the track, ``step`` (0) x -1 every step, ``finish``
    (0) x +1 on completing the race; ``reward_fn`` replaces them (see `f1race_env.rewards`).
    ``info["reward_terms"]`` holds the ego car's terms of the step.

    ## Starting State

    ``start="shuffled_grid"`` (default): all cars on a staggered grid behind s = 0, the ego car's slot and
    the opponents' order drawn from the seed, at rest; each opponent is then moved sideways onto its own
    race line (level with its slot), so that no scripted car swerves across the grid. ``"grid"`` puts the
    ego car on pole; ``"random"`` spreads the cars along the centerline (opponents then moved onto their
    lines). ``options={"states": (M + 1, 7)}`` places every car exactly as given (speeds and steering within
    the vehicle's ranges, cars on or near the track: else ValueError, see `RaceSim.check_states`).

    ## Episode End

    Terminated when the ego car completes ``laps`` laps (default 1) or, with ``crash_mode`` "stop"
    (default) or "remove", touches a wall or another car (the held steps of that decision stop there).
    Truncated by Gymnasium's ``TimeLimit`` (``max_episode_steps=1200`` decisions = 60 s for
    ``gym.make("F1Race-v0")``), or after ``max_steps`` decisions if given.
    Crashed opponents stay as obstacles ("stop") or leave ("remove"); the episode goes on.

    ## The overtaking task

    ``task="overtake"`` (registered as ``F1RaceOvertake-v0``: speedway, 3 opponents, no finish line, 300
    decisions = 15 s, ``crash_mode="ignore"``: contacts and leaving the track are penalised, not fatal): a
    rolling start with the ego car behind 1 to 3 opponents at speed factors 0.7 to 0.9
    on their own lines (`f1race_env.overtake.OvertakeTask`, ``overtake=``); a pass counts once the ego car
    has stayed ahead in Frenet progress for 1 s, and the reward gains the term ``overtake`` (+10 per pass,
    -10 per place lost again), and with ``OvertakeTask(chase=w)`` the potential-based shaping term ``chase``
    (w per metre of lead gained on each opponent, leads clipped to +-10 m). With
    ``OvertakeTask(line_changes=r)`` each opponent heads for another of the ``opponent_lines`` r times a
    second on average, at random moments (`f1race_env.line_changes`). ``info`` adds ``overtakes``,
    ``places_lost`` and ``opponents_ahead``.

    ## Info

    ``lap``, ``progress`` (m), ``lap_times`` (s), ``collided``, ``off_track``, ``crashed``, ``time`` (s) of
    the ego car; ``ego_state`` (7,), ``opponent_states`` (M, 7) ``[x, y, delta, v, psi, psi_dot, beta]``,
    ``opponent_poses`` (M, 4) ``[x, y, theta, v]``, ``opponent_active`` (M,), ``opponent_progress`` (M,):
    new arrays every step, so a predictor can keep them; ``contacts`` and ``off_track_decisions`` (decisions
    so far that ended touching another car, or with a body corner off the track); after a step also
    ``reward_terms``.

    ## Arguments

    ``config``: a `RaceConfig` (default `DEFAULT_CONFIG`: "sweeper", 4 cars, ``start="shuffled_grid"``,
    ``max_steps=None``), or a track as a shorthand for ``track=``; keyword overrides of its fields
    (documented in `RaceConfig`) replace them, and an unknown keyword raises TypeError. ``n_opponents``
    (default: the config's cars but one; sets ``n_cars = n_opponents + 1``), ``opponent_drivers``
    (pure_pursuit, stanley), ``opponent_lines`` (center, left, right, race), ``opponent_speed_factors``
    (0.75, 0.85, 1.0), ``opponent_follow`` (True), ``task`` ("race" or "overtake"), ``overtake`` (an
    `OvertakeTask`), ``render_mode`` (``"rgb_array"``, or ``"human"`` where
    pygame is installed; ``metadata["render_modes"]`` lists it only then, so that Gymnasium's
    ``check_env`` passes without pygame) and ``render_size`` ((800, 800)).

    ## Rendering

    Frames show the track surface and boundaries, the start line, the race lines the opponents pick from
    (``opponent_lines``: by default all four standard lines) with a legend, and the cars as oriented boxes
    labelled ``ego``, ``opp_1``, ... The lines are built on the first frame (cached per track).
    ``metadata["render_fps"]`` is the decision rate ``1 / (action_repeat * dt)`` (20 by default), so one
    frame per step (``RecordVideo``) plays at real speed; the human window draws at most 50 frames a
    second. ``add_overlay`` / ``set_overlays`` add objects with ``draw(canvas)`` to every frame.
    """

    metadata = {"render_modes": RENDER_MODES, "render_fps": 50}

    def __init__(
        self,
        config: RaceConfig | None = None,
        *,
        n_opponents: int | None = None,
        opponent_drivers: Sequence[str] = DRIVER_KINDS,
        opponent_lines: Sequence[str] = DEFAULT_OPPONENT_LINES,
        opponent_speed_factors: Sequence[float] = DEFAULT_SPEED_FACTORS,
        opponent_follow: bool = True,
        task: str = "race",
        overtake: OvertakeTask | None = None,
        render_mode: str | None = None,
        render_size: tuple[int, int] = (800, 800),
        **overrides,
    ):
        if n_opponents is not None:
            if "n_cars" in overrides:
                raise TypeError("give n_opponents or n_cars (= n_opponents + 1), not both")
            overrides["n_cars"] = check_int("n_opponents", n_opponents, 0) + 1
        for label, values, allowed in (
            ("opponent_drivers", opponent_drivers, DRIVER_KINDS),
            ("opponent_lines", opponent_lines, RACELINE_KINDS),
        ):
            bad = [v for v in values if v not in allowed]
            if not values or bad:
                raise ValueError(f"{label} must be a non-empty subset of {allowed}, got {list(values)}")
        if task not in TASKS:
            raise ValueError(f"task must be one of {TASKS}, got {task!r}")
        if overtake is not None and not isinstance(overtake, OvertakeTask):
            raise TypeError(f"overtake must be an OvertakeTask or None, got {overtake!r}")
        factors = [float(f) for f in opponent_speed_factors]
        if not factors or not all(0.0 < f <= 2.0 for f in factors):
            raise ValueError(f"opponent_speed_factors must be non-empty and in (0, 2], got {factors}")
        self.core = RaceCore(env_config(config, DEFAULT_CONFIG, overrides))
        self.n_opponents = self.core.n_cars - 1
        self.opponent_drivers = tuple(opponent_drivers)
        self.opponent_lines = tuple(opponent_lines)
        self.opponent_speed_factors = tuple(factors)
        self.opponent_follow = bool(opponent_follow)
        #: ``"race"`` or ``"overtake"`` (`f1race_env.overtake`)
        self.task = task
        self.overtake = overtake or OvertakeTask()
        if task == "overtake" and self.n_opponents < 1:
            raise ValueError("the overtaking task needs n_opponents >= 1")
        if task == "overtake" and self.overtake.line_changes and len(set(self.opponent_lines)) < 2:
            raise ValueError(
                f"line changes need at least two opponent_lines to change between, got {list(self.opponent_lines)}"
            )
        #: the overtakes of the episode (task "overtake"), else None
        self.passes: PassCounter | None = None
        self._head_start = np.zeros(self.n_opponents)  # metres each opponent started ahead of the ego car
        self.observation_space = self.core.observer.make_space()
        self.action_space = self.core.make_action_space()
        self.render_mode = render_mode
        self.metadata = with_render_fps(self.metadata, self.core.config)
        labels = ["ego"] + [f"opp_{k}" for k in range(1, self.n_opponents + 1)]
        drawn = [kind for kind in RACELINE_KINDS if kind in self.opponent_lines]
        self._display = Display(
            self.core,
            render_mode,
            self.metadata["render_modes"],
            labels=labels,
            lines=drawn,
            size=render_size,
        )
        self.opponent_specs: list[DriverSpec] = []
        #: the scripted opponents (cars 1..M) of the current episode (None without opponents)
        self.opponents: ScriptedCars | LineChangingCars | None = None
        #: physical inputs (M + 1, 2) of the last step, the ego car's first
        self.inputs = np.zeros((self.core.n_cars, 2))
        self._started = False
        self._contacts = 0
        self._off_track_decisions = 0

    @property
    def max_steps(self) -> int | None:
        """Steps after which the episode is truncated by the env itself (None: never)."""
        return self.core.config.max_steps

    # --- API ------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode. Everything is checked before anything changes: a reset that raises (bad `seed`,
        `options["states"]` or `options["start"]`) leaves the env, its generator included, as it was."""
        before = (self._np_random, self._np_random_seed)
        saved = None if self._np_random is None else self._np_random.bit_generator.state
        try:
            return self._reset(seed, options)
        except BaseException:
            self._np_random, self._np_random_seed = before
            if saved is not None:
                self._np_random.bit_generator.state = saved
            raise

    def _reset(self, seed: int | None, options: dict | None):
        super().reset(seed=seed)
        rng = self.np_random
        options = options or {}
        core = self.core
        states = options.get("states")
        if states is not None:
            core.sim.check_states(states, "options['states']")  # before the opponents are replaced
        overtaking = self.task == "overtake"
        specs = []
        for _ in range(self.n_opponents):
            kind = self.opponent_drivers[int(rng.integers(len(self.opponent_drivers)))]
            line = self.opponent_lines[int(rng.integers(len(self.opponent_lines)))]
            if overtaking:
                factor = float(rng.uniform(*self.overtake.speed_factors))
            else:
                factor = self.opponent_speed_factors[int(rng.integers(len(self.opponent_speed_factors)))]
            specs.append(DriverSpec(race_line(core.track, line, core.vehicle), kind, factor))
        opponents = None
        if specs:
            opponents = ScriptedCars(specs, range(1, core.n_cars), core.n_cars, core.vehicle, self.opponent_follow)
        head_start, absent = np.zeros(self.n_opponents), np.zeros(0, dtype=np.int64)
        if overtaking:
            task = self.overtake
            gaps = rng.uniform(*task.gap, size=self.n_opponents)
            fewest, most = task.opponents[0], min(task.opponents[1], self.n_opponents)
            present = int(rng.integers(min(fewest, most), most + 1))
            absent = np.arange(1 + present, core.n_cars)
            if states is None:
                s_ego = float(rng.uniform(0.0, core.track.length))
                factors = np.array([spec.speed_factor for spec in specs])
                states = overtake_start(core.track, [spec.line for spec in specs], factors, gaps, s_ego)
            if task.line_changes:  # drawn last, so that the start is the same with and without line changes
                lines = [race_line(core.track, kind, core.vehicle) for kind in self.opponent_lines]
                seed = int(rng.integers(2**63))
                opponents = LineChangingCars(
                    opponents, core.n_cars, lines, task.line_changes, np.random.default_rng(seed)
                )
        elif states is None:
            states = start_states(
                options.get("start") or core.config.start,
                core.track,
                core.n_cars,
                rng,
                core.vehicle,
                core.config.grid,
                core.start_line,
            )
            if opponents is not None:  # each opponent starts on its own line, level with its slot: no one swerves
                states = opponents.on_their_lines(states)
        inputs = core.reset(rng, states=states)  # checks the states, then commits them
        if overtaking:  # where each opponent starts relative to the ego car, wrapped to within half a lap
            length = core.track.length
            head_start = np.mod(core.sim.s[1:] - core.sim.s[0] + 0.5 * length, length) - 0.5 * length
        if len(absent):
            core.retire(absent)  # this episode's count of opponents: the others leave the track
        self.opponent_specs, self.opponents, self.inputs = specs, opponents, inputs
        self.passes = PassCounter(self.n_opponents, self.overtake.hold) if overtaking else None
        self._head_start = head_start
        self._last_lead = self.lead_over_opponents() if overtaking else None  # the chase term's previous leads
        self._contacts = 0
        self._off_track_decisions = 0
        if opponents is not None:
            opponents.reset(core.sim.state)
        self._started = True
        observation = core.observer.row(core.observe(rng), 0)
        info = self._info()
        self._display.after_reset()
        return observation, info

    def step(self, action):
        if not self._started:
            raise RuntimeError("call reset() before step()")
        core = self.core
        a = np.asarray(action)
        if a.dtype.kind not in "biuf":
            raise ValueError(f"action must be a real-valued numeric array of shape (2,), got {action!r}")
        a = a.astype(np.float64, copy=False)
        if a.shape != (2,):
            raise ValueError(f"action must have shape (2,), got shape {a.shape}: {action!r}")
        inputs = self.inputs
        if core.map_actions(a.reshape(1, 2), _EGO, inputs) >= 0:
            raise ValueError(f"action of the ego car must be finite, got {action!r}")
        drive = None if self.opponents is None else self._drive_opponents
        result = core.step_held(inputs, drive=drive, watch=_EGO)
        observation = core.observer.row(core.observe(self.np_random), 0)
        reward = float(result.reward[0])
        terms = {name: float(value[0]) for name, value in result.reward_terms.items()}
        self._contacts += bool(core.sim.collided[0])
        self._off_track_decisions += bool(core.sim.off_track[0])
        if self.passes is not None:
            sim = core.sim
            lead, racing = self.lead_over_opponents(), sim.active[1:] & ~sim.crashed[1:]
            terms["overtake"] = self._count_passes(lead, racing)
            reward += terms["overtake"]
            if self.overtake.chase:
                terms["chase"] = self._chase(lead, racing)
                reward += terms["chase"]
        info = self._info()
        info["reward_terms"] = terms
        self._display.after_step()
        return observation, reward, bool(result.terminated[0]), result.truncated, info

    def _count_passes(self, lead: np.ndarray, racing: np.ndarray) -> float:
        """Update the overtake count after a step from the ego car's `lead` over each opponent and which are
        `racing`; returns the step's ``overtake`` reward term."""
        gained, lost = self.passes.update(lead, racing, self.core.sim.time)
        return self.overtake.reward * (gained - lost)

    def _chase(self, lead: np.ndarray, racing: np.ndarray) -> float:
        """The step's ``chase`` shaping term: `chase` times the change of `chase_potential`, both ends taken
        over the opponents `racing` now (an opponent that crashes leaves both)."""
        reach = self.overtake.chase_reach
        before, self._last_lead = chase_potential(self._last_lead, racing, reach), lead
        return self.overtake.chase * (chase_potential(lead, racing, reach) - before)

    def _drive_opponents(self, inputs: np.ndarray) -> None:
        """Write the scripted opponents' inputs (rows 1..M of `inputs`) in the env's action type."""
        inputs[1:] = self.opponents.inputs(self.core.sim, self.core.action_type)

    def _info(self) -> dict:
        sim = self.core.sim
        info = {
            "lap": int(sim.laps[0]),
            "progress": float(sim.progress[0]),
            "lap_times": list(sim.lap_times[0]),
            "collided": bool(sim.collided[0]),
            "off_track": bool(sim.off_track[0]),
            "crashed": bool(sim.crashed[0]),
            "time": float(sim.time),
            "ego_state": sim.state[0].copy(),
            "opponent_states": sim.state[1:].copy(),
            "opponent_poses": sim.poses[1:],
            "opponent_active": sim.active[1:].copy(),
            "opponent_progress": sim.progress[1:].copy(),
            "contacts": self._contacts,
            "off_track_decisions": self._off_track_decisions,
        }
        if self.passes is not None:
            info["overtakes"] = self.passes.overtakes
            info["places_lost"] = self.passes.places_lost
            info["opponents_ahead"] = int(np.count_nonzero((self.lead_over_opponents() < 0) & sim.active[1:]))
        return info

    def lead_over_opponents(self) -> np.ndarray:
        """(M,) metres of centerline progress by which the ego car is ahead of each opponent (task "overtake")."""
        sim = self.core.sim
        return sim.progress[0] - (self._head_start + sim.progress[1:])
