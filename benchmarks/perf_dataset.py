"""Time to generate the paper-size dataset from nothing: race lines, one batched simulation of the whole
grid, windowing, writing the cache (into a temporary directory) and materialising the arrays.

`python -m benchmarks.perf_dataset [--repeats N]`; `run(repeats)` returns the figures: the median of
min(repeats, 3) generations (each takes seconds), after a warm-up on a tiny grid so that numba's
compilation is not counted. Goal: under 5 s.
"""

from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np

from benchmarks.dataset import DatasetConfig, load_dataset
from f1race_env.track import Track

GOAL_S = 5.0
MAX_REPEATS = 3


def _warm_up() -> None:
    with tempfile.TemporaryDirectory() as folder:
        load_dataset(DatasetConfig(track=Track.circle(12.0, name="warm-up"), laps=0.2), cache_dir=folder)


def run(repeats: int = 5, config: DatasetConfig | None = None) -> dict:
    """Median wall-clock seconds of generating `config` (default: the paper-size grid) from nothing."""
    config = config or DatasetConfig()
    _warm_up()
    totals, stages, samples, steps = [], [], 0, 0
    repeats = max(1, min(int(repeats), MAX_REPEATS))
    for _ in range(repeats):
        timings: dict = {}
        with tempfile.TemporaryDirectory() as folder:
            t0 = time.perf_counter()
            ds = load_dataset(config, cache_dir=folder, timings=timings)
            totals.append(time.perf_counter() - t0)
            t1 = time.perf_counter()
            load_dataset(config, cache_dir=folder, timings=(hit := {}))
            hit["total"] = time.perf_counter() - t1
        stages.append({**timings, "cache_hit": hit["total"]})
        samples, steps = len(ds), int(ds.trace_meta["length"].max())
    median = {k: float(np.median([s[k] for s in stages])) for k in stages[0] if k != "total"}
    physics_steps = steps * ds.n_traces
    return {
        "track": ds.tracks[0],
        "samples": samples,
        "traces": ds.n_traces,
        "repeats": repeats,
        "batched_steps": steps,
        "generate_s": float(np.median(totals)),
        "goal_s": GOAL_S,
        "stages_s": median,
        "sim_us_per_batched_step": 1e6 * median["simulation"] / steps,
        "car_steps_per_s": physics_steps / median["simulation"],
    }


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.perf_dataset", description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3, help="timed generations (the median is reported)")
    args = parser.parse_args(argv)
    figures = run(args.repeats)
    for key, value in figures.items():
        if isinstance(value, dict):
            value = ", ".join(f"{k} {v:.3f}" for k, v in value.items())
        elif isinstance(value, float):
            value = f"{value:,.3f}" if value < 1000 else f"{value:,.0f}"
        print(f"{key}: {value}")
    return figures


if __name__ == "__main__":
    main()
