"""Cost of one `RaceSim.step` (physics, Frenet update, laps, off-track and car-to-car collisions)."""

from __future__ import annotations

import time

import numpy as np

from f1race_env.controllers import DRIVER_KINDS, DriverBatch, DriverSpec
from f1race_env.racelines import standard_lines
from f1race_env.sim import RaceSim, states_on_path
from f1race_env.tracks import list_tracks, load_track

CAR_COUNTS = (1, 8)
STEPS = 2000


def _recorded_race(n_cars: int, track_name: str) -> tuple[RaceSim, np.ndarray, np.ndarray]:
    """Drive `n_cars` scripted cars once and record their actions, so timing replays the same race."""
    track = load_track(track_name)
    lines = standard_lines(track)
    # one line, one speed factor: nobody catches up, so no crash changes the work done per step
    specs = [DriverSpec(lines["center"], DRIVER_KINDS[i % 2], 0.85) for i in range(n_cars)]
    sim = RaceSim(track, n_cars)  # collisions on, crash mode "stop", steering delay 2: the defaults
    # each car on its own line, 10 m apart: far enough not to crash into each other
    start = np.concatenate([states_on_path(spec.line.path, [-10.0 * i]) for i, spec in enumerate(specs)])
    sim.reset(start)
    drivers = DriverBatch(specs)
    drivers.reset(sim.state)
    actions = np.empty((STEPS, n_cars, 2))
    for k in range(STEPS):
        actions[k] = drivers.act(sim.state)
        sim.step(actions[k])
    if sim.crashed.any():
        raise RuntimeError(f"the recorded race crashed cars {np.flatnonzero(sim.crashed)}; the timing would be off")
    return sim, start, actions


def run(repeats: int = 5) -> dict:
    track_name = list_tracks()[0]
    figures: dict = {"track": track_name}
    step_us = {}
    for n in CAR_COUNTS:
        sim, start, actions = _recorded_race(n, track_name)
        times = []
        for _ in range(repeats):
            sim.reset(start)
            t0 = time.perf_counter()
            for a in actions:
                sim.step(a)
            times.append((time.perf_counter() - t0) / STEPS)
        step_us[str(n)] = 1e6 * float(np.median(times))
    figures["racesim_step_us"] = step_us
    return figures


if __name__ == "__main__":
    print(run())
