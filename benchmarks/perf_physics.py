"""Batched physics throughput: `step_single_track_highlevel` (RK4, 1 substep, dt 0.01) in car-steps/s.

Run `python -m benchmarks.perf_physics`. Goal: >= 2.8 M car-steps/s at 1024 cars on the 2-core machine
(the F1TENTH gym's jitted dynamics in a compiled loop).
"""

from __future__ import annotations

import json
import time

import numpy as np

from f1race_env.vehicle import STATE_DIM, V, step_single_track_highlevel

CAR_COUNTS = (1, 8, 64, 1024)
DT = 0.01
# Calls per timed run: enough that one run lasts about 0.1 s or more at every size.
CALLS = {1: 50_000, 8: 30_000, 64: 5_000, 1024: 400}


def _cars(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cars driving in the dynamic regime with steering and speed commands."""
    rng = np.random.default_rng(seed)
    states = np.zeros((n, STATE_DIM))
    states[:, :2] = rng.uniform(-50.0, 50.0, (n, 2))
    states[:, V] = rng.uniform(2.0, 8.0, n)
    states[:, 4] = rng.uniform(-np.pi, np.pi, n)
    return states, rng.uniform(-0.3, 0.3, n), rng.uniform(2.0, 8.0, n)


def _time_run(n: int, calls: int) -> float:
    """Seconds for `calls` consecutive steps of n cars (the state fed back, as in the simulator)."""
    states, steer, speed = _cars(n)
    start = time.perf_counter()
    for _ in range(calls):
        states = step_single_track_highlevel(states, steer, speed, DT)
    return time.perf_counter() - start


def run(repeats: int = 5) -> dict:
    """Median car-steps per second over `repeats` runs at each car count (compiled and warmed up first)."""
    throughput = {}
    for n in CAR_COUNTS:
        calls = CALLS.get(n, max(100, 100_000 // n))
        _time_run(n, max(10, calls // 10))  # compile (or load the cache) and warm up
        seconds = np.median([_time_run(n, calls) for _ in range(repeats)])
        throughput[str(n)] = float(n * calls / seconds)
    return {"physics_car_steps_per_s": throughput}


if __name__ == "__main__":
    print(json.dumps(run(), indent=2))
