"""`python -m f1race_env`: race scripted drivers on a track and print the classification.

Example: `python -m f1race_env --track hairpin --laps 3 --cars 6`.
"""

from __future__ import annotations

import argparse
import itertools
import time

import numpy as np

from f1race_env.controllers import DRIVER_KINDS, SPEED_FACTORS, DriverSpec, ScriptedCars
from f1race_env.racelines import RACELINE_KINDS, standard_lines
from f1race_env.sim import RaceSim
from f1race_env.starts import GridLayout, start_states
from f1race_env.tracks import get_track, list_tracks


def race(
    track_spec: str, n_cars: int, laps: int, seed: int, follow: bool = True
) -> tuple[RaceSim, list[DriverSpec], float]:
    """Run one race of `n_cars` scripted drivers (line, controller, speed drawn from `seed`)."""
    track = get_track(track_spec)
    lines = standard_lines(track)
    rng = np.random.default_rng(seed)
    combos = list(itertools.product(RACELINE_KINDS, DRIVER_KINDS, SPEED_FACTORS))
    picks = rng.choice(len(combos), size=n_cars, replace=n_cars > len(combos))
    specs = [DriverSpec(lines[combos[k][0]], combos[k][1], combos[k][2]) for k in picks]
    sim = RaceSim(track, n_cars, crash_mode="remove")  # a crashed car leaves the race
    # one car every 1.5 m behind the line, each on its own line level with its slot; slower behind other cars
    cars = ScriptedCars(specs, range(n_cars), n_cars, follow=follow)
    slots = start_states("grid", track, n_cars, rng, layout=GridLayout(column_offset=0.0))
    sim.reset(cars.on_their_lines(slots))
    cars.reset(sim.state)
    start = time.perf_counter()
    max_steps = int(laps * track.length / 0.5 / sim.dt)
    for _ in range(max_steps):
        sim.step(cars.act(sim))
        finished_now = sim.active & (sim.laps >= laps)
        if finished_now.any():
            sim.remove(np.flatnonzero(finished_now))  # off to the pits: finishers leave the track
        if not sim.active.any():
            break
    return sim, specs, time.perf_counter() - start


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m f1race_env", description=__doc__.splitlines()[0])
    parser.add_argument("--track", default="sweeper", help=f"built-in ({', '.join(list_tracks())}) or CSV path")
    parser.add_argument("--cars", type=int, default=6, help="number of cars (default 6)")
    parser.add_argument("--laps", type=int, default=2, help="laps to race (default 2)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the driver draw (default 0)")
    parser.add_argument("--no-follow", action="store_true", help="drivers do not slow down behind other cars")
    args = parser.parse_args(argv)
    if args.cars < 1 or args.laps < 1:
        parser.error(f"--cars and --laps must be >= 1, got {args.cars} and {args.laps}")
    sim, specs, wall = race(args.track, args.cars, args.laps, args.seed, follow=not args.no_follow)
    print(
        f"{sim.track!r}: {args.cars} cars, {args.laps} laps, {sim.step_count} steps "
        f"({sim.time:.1f} s simulated in {wall:.2f} s wall, {sim.step_count / wall:,.0f} steps/s)"
    )
    order = sorted(range(args.cars), key=lambda i: (-sim.laps[i], sum(sim.lap_times[i]) or np.inf))
    print(
        f"{'pos':>3} {'car':>4} {'driver':<13} {'line':<7} {'speed':>5} {'laps':>4} {'total s':>8} "
        f"{'best lap s':>10}  status"
    )
    for pos, i in enumerate(order, 1):
        spec, times = specs[i], sim.lap_times[i]
        status = "finished" if sim.laps[i] >= args.laps else "crashed" if sim.crashed[i] else "running"
        total = f"{sum(times[: args.laps]):8.2f}" if len(times) >= args.laps else f"{'-':>8}"
        best = f"{min(times):10.2f}" if times else f"{'-':>10}"
        print(
            f"{pos:>3} {i:>4} {spec.kind:<13} {spec.line.name:<7} {spec.speed_factor:>5.2f} "
            f"{sim.laps[i]:>4} {total} {best}  {status}"
        )


if __name__ == "__main__":
    main()
