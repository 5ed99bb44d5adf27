"""Cost of one LiDAR scan of all cars (1080 beams each, with noise) along a recorded race.

The cars are driven once by scripted drivers on the first built-in track; their states every few steps are
recorded, and each timed run scans every recorded step. Figures are medians over `repeats` runs after a
warm-up (the numba kernels compile or load from the cache on the first call).
"""

from __future__ import annotations

import time

import numpy as np

from f1race_env.controllers import DRIVER_KINDS, DriverBatch, DriverSpec
from f1race_env.lidar import Lidar
from f1race_env.racelines import RACELINE_KINDS, standard_lines
from f1race_env.sim import RaceSim, states_on_path
from f1race_env.tracks import list_tracks, load_track

CAR_COUNTS = (1, 2, 8)
N_BEAMS = 1080
SIM_STEPS = 3000
RECORD_EVERY = 5
SPEED_FACTORS = (1.0, 0.9, 0.8, 0.7, 0.95, 0.85)


def _recorded_states(track, lines, n_cars: int) -> tuple[np.ndarray, np.ndarray]:
    """States (T, N, 7) and active flags (T, N) of a scripted race, every RECORD_EVERY steps."""
    specs = [
        DriverSpec(lines[RACELINE_KINDS[i % 4]], DRIVER_KINDS[i % 2], SPEED_FACTORS[i % len(SPEED_FACTORS)])
        for i in range(n_cars)
    ]
    sim = RaceSim(track, n_cars)
    grid = track.position(-4.0 * np.arange(n_cars))  # 4 m apart, every car on its own line
    sim.reset(
        np.concatenate(
            [states_on_path(spec.line.path, spec.line.path.to_frenet(grid[i])[0]) for i, spec in enumerate(specs)]
        )
    )
    drivers = DriverBatch(specs)
    drivers.reset(sim.state)
    states, active = [], []
    for k in range(SIM_STEPS):
        sim.step(drivers.act(sim.state))
        if k % RECORD_EVERY == 0:
            states.append(sim.state.copy())
            active.append(sim.active.copy())
    return np.stack(states), np.stack(active)


def _median_us(fn, states: np.ndarray, active: np.ndarray, repeats: int) -> float:
    """Median over `repeats` runs of the mean time (us) of fn(states[t], active[t]) over the recording."""
    fn(states[0], active[0])  # warm-up: compile or load the kernels
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for st, act in zip(states, active, strict=True):
            fn(st, act)
        times.append((time.perf_counter() - t0) / len(states))
    return 1e6 * float(np.median(times))


def run(repeats: int = 5) -> dict:
    """Median scan time per step (us) at 1, 2 and 8 cars x 1080 beams: with noise (`scan`, what the envs
    call), per car, and the noise-free kernel alone (`distances`)."""
    track_name = list_tracks()[0]
    track = load_track(track_name)
    lines = standard_lines(track)
    lidar = Lidar(track, n_beams=N_BEAMS)
    figures: dict = {"track": track_name, "beams": N_BEAMS, "wall_segments": sum(len(w) for w in lidar.walls)}
    scan_us, per_car_us, kernel_us = {}, {}, {}
    for n in CAR_COUNTS:
        states, active = _recorded_states(track, lines, n)
        rng = np.random.default_rng(0)

        def noisy_scan(st, act, rng=rng):
            return lidar.scan(st, act, rng)

        scan_us[str(n)] = _median_us(noisy_scan, states, active, repeats)
        per_car_us[str(n)] = scan_us[str(n)] / n
        kernel_us[str(n)] = _median_us(lidar.distances, states, active, repeats)
    figures["scan_us"] = scan_us
    figures["scan_us_per_car"] = per_car_us
    figures["distances_us"] = kernel_us
    return figures


if __name__ == "__main__":
    print(run())
