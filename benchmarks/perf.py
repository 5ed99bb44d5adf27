"""Performance figures: `python -m benchmarks.perf [--json PATH] [--repeats N] [--only SECTION ...]`.

Every figure is the median of `--repeats` timed runs after a warm-up (numba compiles on the first call).
Sections: physics (batched dynamics throughput), sim (one RaceSim.step), lidar (one scan of 1080 beams),
env (ParallelEnv steps/s and the first observation of a fresh process), dataset (the paper-size grid
generated from nothing), predictors (training samples/s and inference latency), predict_latency (`predict`
of every registered predictor at B = 1, 3, 8, 64 on one thread), metrics (exact box-IoU pairs/s on one core),
rl (decisions/s of F1RaceOvertake-v0 unwrapped and with CV, CTRV, PCMP and TrueFuture predictions).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from collections.abc import Callable

from benchmarks import perf_dataset, perf_env, perf_lidar, perf_metrics, perf_physics, perf_predictors, perf_sim
from f1race_env.storage import atomic_write_text

SECTIONS: dict[str, Callable[[int], dict]] = {
    "physics": perf_physics.run,
    "sim": perf_sim.run,
    "lidar": perf_lidar.run,
    "env": perf_env.run,
    "dataset": perf_dataset.run,
    "predictors": perf_predictors.run,
    "predict_latency": perf_predictors.run_latency,
    "metrics": perf_metrics.run,
    "rl": perf_env.run_rl,
}


def _print_section(name: str, figures: dict) -> None:
    print(f"[{name}]")
    for key, value in figures.items():
        if isinstance(value, dict):
            cells = ", ".join(f"{k}: {_fmt(v)}" for k, v in value.items())
            print(f"  {key}: {cells}")
        else:
            print(f"  {key}: {_fmt(value)}")


def _fmt(value) -> str:
    if isinstance(value, float):
        return f"{value:,.3g}" if abs(value) < 1000 else f"{value:,.0f}"
    return str(value)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.perf", description=__doc__.splitlines()[0])
    parser.add_argument("--json", metavar="PATH", help="also write the figures as JSON to PATH")
    parser.add_argument("--repeats", type=int, default=5, help="timed runs per figure (median reported)")
    parser.add_argument("--only", nargs="+", choices=sorted(SECTIONS), help="run only these sections")
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error(f"--repeats must be >= 1, got {args.repeats}")
    results: dict = {
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count(), "platform": platform.platform()},
        "repeats": args.repeats,
        "started": time.strftime("%Y-%m-%dT%H:%M:%S"),
    }
    for name in args.only or SECTIONS:
        figures = SECTIONS[name](args.repeats)
        results[name] = figures
        _print_section(name, figures)
        sys.stdout.flush()
    if args.json:
        atomic_write_text(args.json, json.dumps(results, indent=2))
        print(f"wrote {args.json}")
    return results


if __name__ == "__main__":
    main()
