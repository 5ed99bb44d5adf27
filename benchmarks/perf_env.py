"""Throughput of the PettingZoo ParallelEnv and the time from a fresh process to its first observation.

`run(repeats)` measures `env.step(actions)` per second at 1, 2 and 8 cars, with the default state
observation and with `observation="state+lidar"` (1080 beams), as the median of `repeats` replays of one
recorded race: scripted drivers (pure pursuit on the left / right lines matching the grid columns, speed
factor 0.85) drive the cars once, their commands are stored as the normalised action dicts the env
takes, and each timed replay resets with the same seed and feeds the stored dicts (so no action is built
inside the timed loop and every replay drives the same race). It also spawns
`python -c "import f1race_env; env = f1race_env.parallel_env(); env.reset(seed=0)"` a few times (after
one untimed run that fills numba's caches) and reports the median wall time of the whole process. The
first step of a fresh checkout (`FIRST_STEP_CODE`: make, reset, one step) is timed the same way in a fresh
process, cold (`NUMBA_CACHE_DIR` pointed at a new empty folder, so every kernel compiles) and cached (the
folder that cold run filled), as wall time and as the process's CPU time (less sensitive to other load).

Goals against the F1TENTH gym measured on the development machine (4,046 / 588 / 28 env steps/s with
LiDAR at 1 / 2 / 8 cars): 2x, 10x and 20x with LiDAR, 20,000 steps/s at 2 cars without, first
observation within 3 s, first step of a fresh checkout within 5 s.

`run_rl(repeats)` (section "rl") times decisions of the RL task, ``gym.make("F1RaceOvertake-v0")`` (speedway,
20 Hz decisions of 5 simulator steps) with all 3 opponents on the track: unwrapped, and in
`PredictionObservation` with the predictions of CV, CTRV, PCMP (fitted for one epoch on 256 random samples:
its speed does not depend on its weights) and the `TrueFuture` oracle, torch on one thread. Each figure is
the median of `repeats` replays of one recorded episode (`recorded_decisions`: the ego car driven by a
scripted driver, pure pursuit on the centerline at 1.2 x its speed profile slowing behind a car ahead, for
`RL_DECISIONS` decisions, its commands stored as the env's normalised actions); each replay resets with the
same seed and feeds the stored actions, so every replay drives the same race, in which the ego car catches
and passes the opponents, all 3 predicted on every decision. The arms take turns, so that a change of the
machine's load affects them alike. Per arm: ``decisions_per_s`` (env.step calls per wall-clock second,
resets not timed), ``decisions_per_cpu_s`` (per second of the process's CPU time, less sensitive to other
load), and for the wrapped arms ``predictor_ms`` (the predictor's time per decision,
`PredictionObservation.seconds / calls` over the timed steps) and ``predictor_share`` (of the decision).
Goal (issue 10): with PCMP predictions for 3 opponents, at least 2,000 decisions/s on one core.
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import tempfile
import time

import gymnasium as gym
import numpy as np
import torch

import predictors
from f1race_env.controllers import DriverBatch, DriverSpec, ScriptedCars
from f1race_env.core import race_line
from f1race_env.overtake import OvertakeTask
from f1race_env.parallel import RaceParallelEnv
from f1race_env.predictions import PredictionObservation, TrueFuture
from f1race_env.racelines import make_raceline
from predictors.base import Samples

CAR_COUNTS = (1, 2, 8)
TRACK = "sweeper"
STEPS = {False: 2000, True: 1000}
F1TENTH_LIDAR_STEPS_PER_S = {1: 4046.0, 2: 588.0, 8: 28.0}
GOAL_FACTOR = {1: 2.0, 2: 10.0, 8: 20.0}
GOAL_NO_LIDAR_2_CARS = 20_000.0
GOAL_FIRST_OBS_S = 3.0
GOAL_FIRST_STEP_COLD_S = 5.0
FIRST_OBS_CODE = "import f1race_env; env = f1race_env.parallel_env(); env.reset(seed=0)"
FIRST_STEP_CODE = (
    "import numpy as np, f1race_env; env = f1race_env.parallel_env(); env.reset(seed=0); "
    "env.step({a: np.zeros(env.action_space(a).shape, np.float32) for a in env.agents})"
)
RL_ENV_ID = "F1RaceOvertake-v0"
RL_SEED = 2  # an episode in which the ego car passes all 3 opponents without touching them
RL_DECISIONS = 300  # the task's whole episode (15 s)
RL_ARMS = ("unwrapped", "cv", "ctrv", "pcmp", "true_future")
GOAL_PCMP_DECISIONS_PER_S = 2_000.0


def recorded_actions(env: RaceParallelEnv, steps: int, seed: int = 0) -> list[dict]:
    """Drive every car with a scripted driver once and return the normalised action dicts it sent."""
    track, vehicle, core = env.track, env.core.vehicle, env.core
    lines = {kind: make_raceline(track, kind, vehicle=vehicle) for kind in ("left", "right")}
    specs = [DriverSpec(lines["left" if k % 2 == 0 else "right"], "pure_pursuit", 0.85) for k in range(core.n_cars)]
    drivers = DriverBatch(specs, vehicle=vehicle)
    env.reset(seed=seed)
    drivers.reset(env.sim.state)
    recorded = []
    for _ in range(steps):
        normalised = core.normalize(drivers.act(env.sim.state)).astype(np.float32)
        actions = {agent: normalised[k] for k, agent in enumerate(env.possible_agents)}
        recorded.append(actions)
        env.step(actions)
        if not env.agents:
            break
    return recorded


def steps_per_second(n_cars: int, lidar: bool, repeats: int) -> float:
    """Median env steps/s of `repeats` replays of a recorded race."""
    env = RaceParallelEnv(track=TRACK, n_cars=n_cars, observation="state+lidar" if lidar else "state", max_steps=None)
    actions = recorded_actions(env, STEPS[lidar])
    rates = []
    for _ in range(repeats):
        env.reset(seed=0)
        step = env.step
        t0 = time.perf_counter()
        for a in actions:
            step(a)
        rates.append(len(actions) / (time.perf_counter() - t0))
    return float(np.median(rates))


def first_observation_seconds(repeats: int) -> float:
    """Median wall time of a fresh Python process that imports f1race_env and resets a ParallelEnv."""
    subprocess.run([sys.executable, "-c", FIRST_OBS_CODE], check=True)  # fills numba's caches
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", FIRST_OBS_CODE], check=True)
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def _timed_process(code: str, env: dict) -> tuple[float, float]:
    """(wall s, CPU s) of a fresh Python process running `code` with environment `env`."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", code], check=True, env=env)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def first_step_seconds(repeats: int) -> dict:
    """Median wall and CPU seconds of `FIRST_STEP_CODE` in a fresh process, cold and cached (module doc)."""
    cold, cached = [], []
    for _ in range(repeats):
        with tempfile.TemporaryDirectory(prefix="f1race-numba-") as cache_dir:
            env = {**os.environ, "NUMBA_CACHE_DIR": cache_dir}
            cold.append(_timed_process(FIRST_STEP_CODE, env))
            cached.append(_timed_process(FIRST_STEP_CODE, env))
    return {
        "cold_wall": float(np.median([t[0] for t in cold])),
        "cold_cpu": float(np.median([t[1] for t in cold])),
        "cached_wall": float(np.median([t[0] for t in cached])),
        "cached_cpu": float(np.median([t[1] for t in cached])),
    }


def run(repeats: int = 5) -> dict:
    figures: dict = {"track": TRACK}
    with_lidar, without = {}, {}
    for n in CAR_COUNTS:
        without[str(n)] = steps_per_second(n, False, repeats)
        with_lidar[str(n)] = steps_per_second(n, True, repeats)
    figures["steps_per_s_state"] = without
    figures["steps_per_s_lidar_1080"] = with_lidar
    figures["speedup_vs_f1tenth_lidar"] = {
        str(n): with_lidar[str(n)] / F1TENTH_LIDAR_STEPS_PER_S[n] for n in CAR_COUNTS
    }
    figures["speedup_goal"] = {str(n): GOAL_FACTOR[n] for n in CAR_COUNTS}
    figures["first_observation_s"] = first_observation_seconds(max(3, min(repeats, 5)))
    figures["first_step_s"] = first_step_seconds(max(1, min(repeats, 3)))
    goals = [with_lidar[str(n)] >= GOAL_FACTOR[n] * F1TENTH_LIDAR_STEPS_PER_S[n] for n in CAR_COUNTS]
    goals.append(without["2"] >= GOAL_NO_LIDAR_2_CARS)
    goals.append(figures["first_observation_s"] <= GOAL_FIRST_OBS_S)
    goals.append(figures["first_step_s"]["cold_wall"] <= GOAL_FIRST_STEP_COLD_S)
    figures["goals_met"] = all(goals)
    return figures


def make_rl_env(arm: str) -> gym.Env:
    """The overtaking task with all 3 opponents, unwrapped or with `arm`'s predictions in the observations."""
    env = gym.make(RL_ENV_ID, overtake=OvertakeTask(opponents=(3, 3)))
    if arm == "unwrapped":
        return env
    if arm == "true_future":
        return PredictionObservation(env, TrueFuture())
    predictor = predictors.make(arm)
    if arm == "pcmp":
        rng = np.random.default_rng(0)
        samples = Samples(rng.random((256, 10, 5)), rng.random((256, 6)), rng.random((256, 60, 4)))
        predictor.fit(samples, samples, epochs=1, progress=False)
    return PredictionObservation(env, predictor)


def recorded_decisions(env: gym.Env, decisions: int = RL_DECISIONS, seed: int = RL_SEED) -> list[np.ndarray]:
    """Drive the ego car with a scripted driver (module docstring) once; the normalised actions it sent."""
    base = env.unwrapped
    core = base.core
    spec = DriverSpec(race_line(core.track, "center", core.vehicle), "pure_pursuit", 1.2)
    driver = ScriptedCars([spec], [0], core.n_cars, core.vehicle)
    env.reset(seed=seed)
    driver.reset(base.sim.state)
    actions = []
    for _ in range(decisions):
        action = core.normalize(driver.act(base.sim))[0].astype(np.float32)
        actions.append(action)
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            break
    return actions


def replay_decisions(env: gym.Env, actions: list[np.ndarray]) -> tuple[float, float, float]:
    """One timed replay: (wall seconds, CPU seconds of this process, the predictor's seconds per decision)."""
    wrapped = isinstance(env, PredictionObservation)
    env.reset(seed=RL_SEED)
    seconds, calls = (env.seconds, env.calls) if wrapped else (0.0, 0)
    step = env.step
    wall, cpu = time.perf_counter(), time.process_time()
    for action in actions:
        step(action)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    predictor = (env.seconds - seconds) / (env.calls - calls) if wrapped else 0.0
    return wall, cpu, predictor


def run_rl(repeats: int = 5) -> dict:
    """The "rl" section: decisions/s of the overtaking task per arm (module docstring)."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        envs = {arm: make_rl_env(arm) for arm in RL_ARMS}
        actions = {arm: recorded_decisions(env) for arm, env in envs.items()}  # (also the warm-up)
        runs: dict[str, list] = {arm: [] for arm in RL_ARMS}
        for _ in range(repeats):  # the arms take turns, so that a change of the machine's load hits them all
            for arm in RL_ARMS:
                runs[arm].append(replay_decisions(envs[arm], actions[arm]))
    finally:
        torch.set_num_threads(previous)

    figures: dict = {"env": f"{RL_ENV_ID}, 3 opponents, seed {RL_SEED}, {RL_DECISIONS} decisions", "torch_threads": 1}
    names = ("decisions_per_s", "decisions_per_cpu_s", "predictor_ms", "predictor_share")
    figures.update({name: {} for name in names})
    for arm in RL_ARMS:
        wall, cpu, predictor = np.array(runs[arm]).T  # per replay
        n = len(actions[arm])
        figures["decisions_per_s"][arm] = float(np.median(n / wall))
        figures["decisions_per_cpu_s"][arm] = float(np.median(n / cpu))
        if arm != "unwrapped":
            figures["predictor_ms"][arm] = 1e3 * float(np.median(predictor))
            figures["predictor_share"][arm] = float(np.median(predictor * n / wall))
    rate = figures["decisions_per_s"]
    figures["pcmp_decisions_per_s"] = {"measured": rate["pcmp"], "goal": GOAL_PCMP_DECISIONS_PER_S}
    figures["goals_met"] = rate["pcmp"] >= GOAL_PCMP_DECISIONS_PER_S
    return figures


if __name__ == "__main__":
    import json

    print(json.dumps(run(), indent=2))
