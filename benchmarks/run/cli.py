"""`python -m benchmarks.run`: generate the dataset, train and evaluate every predictor, write the leaderboard.

Stages (each cached under `<out>/cache/` by a hash of its inputs, so an interrupted run resumes where it
stopped and a finished run re-renders its report in seconds): dataset -> train -> predict + metrics ->
conformal regions -> report (`results.json`, `leaderboard.md`, figures).
"""

from __future__ import annotations

import argparse
import importlib
import os
import platform
import shlex
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from benchmarks.dataset import DEFAULT_TRACK
from benchmarks.run import figures, report
from benchmarks.run.executor import run_tasks
from benchmarks.run.plan import SPLITS, Plan, build_plan, factory_of, problems_of, track_source
from benchmarks.run.profiles import DEFAULT_PROFILE, PROFILES, Profile
from benchmarks.run.publish import publish
from benchmarks.run.store import read_arrays, write_json
from benchmarks.run.tasks import ConformalTask, conformal, examples_path, load_eval, train_eval
from f1race_env.storage import atomic_write_text

DEFAULT_JOBS = max(1, os.cpu_count() or 1)
RESULTS_FILE, LEADERBOARD_FILE = "results.json", "leaderboard.md"
BACKENDS = ("local", "ray")


@dataclass(frozen=True)
class RunOptions:
    """One run of the harness (the command line's options)."""

    profile: Profile
    """What to measure and at what scale (`benchmarks.run.profiles`)."""
    track: str = DEFAULT_TRACK
    """Built-in name, generated-<seed>, F1TENTH centerline CSV, or a racetracks-collection folder."""
    predictors: tuple[str, ...] | None = None
    """Registered names or package.module:factory plug-ins; None for the profile's (all registered)."""
    jobs: int = DEFAULT_JOBS
    """Worker processes for independent tasks (each on one torch thread; results do not depend on it)."""
    backend: str = "local"
    """Where the tasks run: "local" (`jobs` worker processes) or "ray" (one Ray task each, one CPU)."""
    address: str | None = None
    """Ray cluster to join with the "ray" backend ("auto": a running one); None starts a local Ray."""
    out: Path | None = None
    """Output folder (default runs/<profile>-<track>)."""
    figures: bool = True
    """Draw the PNG figures."""
    imports: tuple[str, ...] = ()
    """Modules imported first (and in every worker), e.g. ones that call `predictors.register`."""
    progress: bool = True
    """Show progress bars."""
    command: str = "python -m benchmarks.run"
    """The command line recorded in the results."""
    publish: bool = False
    """Make this run the repository's leaderboard (`benchmarks.run.publish`)."""

    def __post_init__(self):
        if self.backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {self.backend!r}")
        if self.address is not None and self.backend != "ray":
            raise ValueError(f"address is for the ray backend, got address={self.address!r} with {self.backend!r}")

    def run_tasks(self, fn, tasks, cache: Path, desc: str) -> list:
        """`[fn(task, cache, position) for task in tasks]` on this run's backend."""
        if self.backend == "ray":
            from benchmarks.run.ray_backend import run_tasks_on_ray

            return run_tasks_on_ray(fn, tasks, cache, self.address, self.imports, desc, self.progress)
        return run_tasks(fn, tasks, cache, self.jobs, self.imports, desc, self.progress)


def run_benchmark(options: RunOptions) -> dict:
    """Run every stage (reusing what is cached) and write results.json, leaderboard.md and the figures.

    Returns the results (the content of results.json).
    """
    started = time.time()
    for name in options.imports:
        importlib.import_module(name)
    profile = options.profile
    source = track_source(options.track)
    refs = options.predictors or profile.default_predictors()
    for ref in refs:
        factory_of(ref)  # unknown names and broken plug-ins fail now, before any work
    out = Path(options.out or Path("runs") / f"{profile.name}-{source.name}{profile.speeds_suffix}")
    cache = out / "cache"
    problems = problems_of(source)
    if problems:
        print(
            f"warning: track {source.name!r} has problems (reported in the leaderboard): " + "; ".join(problems),
            file=sys.stderr,
        )
    plan = build_plan(profile, source, tuple(refs))
    _log(
        options,
        f"{len(plan.tasks)} trainings ({len(set(t.train_key() for t in plan.tasks))} distinct) on "
        f"{source.name}; output {out}",
    )
    ds = plan.data.load(progress=options.progress)
    if plan.cross_data is not None:
        plan.cross_data.load(progress=options.progress)
    unique = _unique(plan.tasks)
    done = options.run_tasks(train_eval, unique, cache, "train + evaluate")
    by_key = {t.train_key(): r for t, r in zip(unique, done, strict=True)}
    results = [by_key[t.train_key()] for t in plan.tasks]
    conformal_tasks = _conformal_tasks(plan, profile, cache, results)
    regions = options.run_tasks(conformal, conformal_tasks, cache, "conformal regions")
    conformal_by_label = {t.entry.label: r for t, r in zip(conformal_tasks, regions, strict=True)}
    tables, curves = report.build_tables(plan, cache, results, profile, conformal_by_label)
    payload = {
        "profile": profile.name,
        "track": source.name,
        "command": options.command,
        "commit": current_commit(),
        "machine": {
            "cpus": os.cpu_count(),
            "platform": platform.platform(),
            "python": platform.python_version(),
            "jobs": options.jobs,
            "backend": options.backend,
        },
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z", time.localtime(started)),
        "duration_s": 0.0,
        "config": {
            **asdict(profile),
            "profile_description": profile.description,
            "n_samples": len(ds),
            "duration_s": ds.config.duration,
            "track_spec": options.track,
            "predictors": list(refs),
            "splits": {name: SPLITS[name].description for name in profile.splits},
            **(
                {
                    "cross_train_tracks": list(profile.cross_tracks[0]),
                    "cross_test_tracks": list(profile.cross_tracks[1]),
                }
                if plan.cross
                else {}
            ),
        },
        "track_problems": problems,
        "tables": tables,
        "curves": curves,
    }
    figure_paths = _figures(options, plan, payload, conformal_tasks, cache, out) if options.figures else {}
    payload["figures"] = figure_paths
    payload["duration_s"] = time.time() - started
    write_json(out / RESULTS_FILE, payload)
    atomic_write_text(out / LEADERBOARD_FILE, report.render_leaderboard(payload, figure_paths))
    if options.publish:
        written = "its section of leaderboard.md" if profile.speeds else "leaderboard.md and README.md's headline"
        print(f"published {publish(out)} and {written}", file=sys.stderr)
    print(report.terminal_summary(payload))
    print(
        f"\nwrote {out / RESULTS_FILE}, {out / LEADERBOARD_FILE}"
        + (f" and {len(figure_paths)} figures in {out / 'figures'}" if figure_paths else "")
    )
    return payload


def _unique(tasks):
    seen, out = set(), []
    for t in tasks:
        if t.train_key() not in seen:
            seen.add(t.train_key())
            out.append(t)
    return out


def _conformal_tasks(plan: Plan, profile: Profile, cache: Path, results: list[dict]) -> list[ConformalTask]:
    """Regions for the best `conformal_top` predictors by in-distribution ADE, and CTRV."""
    by = {(t.entry.label, t.split, t.seed): t for t in plan.main}
    if not any(s == "id" for _, s, _ in by) or not any(s == "ood_line" for _, s, _ in by):
        return []
    ade = {}
    for t in plan.main:
        if t.split == "id" and t.seed == 0:
            ade[t.entry.label] = float(load_eval(t, cache)["test.ade"].mean())
    chosen = sorted(ade, key=ade.get)[: profile.conformal_top]
    if "ctrv" in ade and "ctrv" not in chosen:
        chosen.append("ctrv")
    return [
        ConformalTask(
            by[(label, "id", 0)].entry,
            by[(label, "id", 0)],
            by[(label, "ood_line", 0)],
            fit_fraction=profile.conformal_fit_fraction,
        )
        for label in chosen
    ]


def _figures(options, plan, payload, conformal_tasks, cache, out) -> dict[str, str]:
    folder = out / "figures"
    made: dict[str, str] = {}
    tables, curves = payload["tables"], payload["curves"]

    def add(name: str, caption: str) -> None:
        made[caption] = f"figures/{name}"

    if conformal_tasks:
        best = conformal_tasks[0]
        examples = read_arrays(examples_path(cache, best), {"key": best.key()})
        if examples is not None:
            add(
                "predictions.png",
                figures.predictions(examples, plan.data.tracks[0].load(), best.entry.label, folder / "predictions.png"),
            )
        add(
            "coverage_vs_horizon.png",
            figures.coverage_vs_horizon(tables["coverage"], best.entry.label, folder / "coverage_vs_horizon.png"),
        )
    add(
        "error_vs_horizon.png",
        figures.error_vs_horizon(curves["horizon"], ("id", "ood"), folder / "error_vs_horizon.png"),
    )
    physics = report.best_physics(tables.get("id", {}))
    if curves.get("along_track") and physics:
        labels = [label for label in (physics, "lstm", "cv") if label in tables["id"]]
        add("along_track.png", figures.along_track(curves["along_track"], labels, folder / "along_track.png"))
    if tables.get("wheelbase"):
        add("wheelbase.png", figures.wheelbase(tables["wheelbase"], folder / "wheelbase.png"))
    if any(log.get("epoch") for log in curves["training"].values()):
        add("training.png", figures.training(curves["training"], folder / "training.png"))
    return made


def current_commit() -> str:
    try:
        sha = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
            cwd=Path(__file__).parent,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            cwd=Path(__file__).parent,
        ).stdout.strip()
        return sha + ("-dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _log(options: RunOptions, message: str) -> None:
    if options.progress:
        print(message, file=sys.stderr, flush=True)


def parser() -> argparse.ArgumentParser:
    profiles = "; ".join(f"{p.name}: {p.description}" for p in PROFILES.values())
    p = argparse.ArgumentParser(
        prog="python -m benchmarks.run", description=__doc__.splitlines()[0], epilog=f"Profiles: {profiles}."
    )
    p.add_argument(
        "--profile",
        choices=sorted(PROFILES),
        default=DEFAULT_PROFILE,
        help=f"scale of the run (default: {DEFAULT_PROFILE})",
    )
    p.add_argument(
        "--track",
        default=DEFAULT_TRACK,
        help="built-in name, generated-<seed>, an F1TENTH centerline "
        "CSV, or a racetracks folder <Name>/<Name>_centerline.csv (+ <Name>_raceline.csv as the race "
        f"line) (default: {DEFAULT_TRACK})",
    )
    p.add_argument(
        "--predictors",
        default=None,
        help="comma-separated registered names or package.module:factory "
        "plug-ins (default: the profile's, i.e. every registered predictor for quick and paper)",
    )
    p.add_argument(
        "--seeds", type=int, default=None, help="training seeds of the paper's tables (default: the profile's)"
    )
    p.add_argument(
        "--noise-seeds", type=int, default=None, help="noise seeds of every test set (default: the profile's)"
    )
    p.add_argument(
        "--epochs", type=int, default=None, help="training epochs of every learned predictor (default: the profile's)"
    )
    p.add_argument(
        "--speeds",
        default=None,
        help="comma-separated speed factors of every dataset's grid, at least two (e.g. 0.32,0.36,0.42: about the "
        "paper's mean speed on the default track) (default: the dataset's, 0.75,0.85,1.0)",
    )
    p.add_argument(
        "--jobs",
        type=int,
        default=DEFAULT_JOBS,
        help="parallel worker processes, one torch thread "
        f"each; the results do not depend on it (default: the number of CPUs, {DEFAULT_JOBS} here)",
    )
    p.add_argument(
        "--backend",
        choices=BACKENDS,
        default="local",
        help="where the trainings run: local worker processes (--jobs), or Ray tasks of one CPU each, on a "
        "local Ray or the cluster at --address; needs the [ray] extra (default: local)",
    )
    p.add_argument(
        "--address",
        default=None,
        help="with --backend ray: the Ray cluster to join, e.g. 'auto' or 'ray://head:10001' "
        "(default: start a local Ray)",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="output folder (default runs/<profile>-<track>, plus -speeds-<factors> with --speeds)",
    )
    p.add_argument(
        "--import",
        dest="imports",
        action="append",
        default=[],
        metavar="MODULE",
        help="import MODULE first, in every worker too (e.g. one that calls predictors.register); "
        "repeatable (default: none)",
    )
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument(
        "--publish",
        action="store_true",
        help="make this run the repository's leaderboard: write "
        "leaderboard.md, benchmarks/results/ and README.md's headline table",
    )
    return p


def main(argv: list[str] | None = None) -> dict:
    args = parser().parse_args(argv)
    profile = PROFILES[args.profile]
    changes = {}
    for flag, field_name in (("seeds", "train_seeds"), ("noise_seeds", "noise_seeds"), ("epochs", "epochs")):
        value = getattr(args, flag)
        if value is not None:
            if value < 1:
                parser().error(f"--{flag.replace('_', '-')} must be >= 1, got {value}")
            changes[field_name] = value
    if "epochs" in changes:
        changes["side_epochs"] = None  # --epochs sets every training's epochs
    if args.speeds is not None:
        try:
            changes["speeds"] = tuple(float(v) for v in args.speeds.split(","))
            profile.replace(speeds=changes["speeds"])
        except ValueError as error:
            parser().error(f"--speeds {args.speeds!r}: {error}")
    if args.jobs < 1:
        parser().error(f"--jobs must be >= 1, got {args.jobs}")
    if args.address is not None and args.backend != "ray":
        parser().error("--address needs --backend ray")
    refs = None
    if args.predictors is not None:
        refs = tuple(r.strip() for r in args.predictors.split(",") if r.strip())
        if not refs:
            parser().error("--predictors needs at least one name")
    argv_list = sys.argv[1:] if argv is None else list(argv)
    options = RunOptions(
        profile=profile.replace(**changes) if changes else profile,
        track=args.track,
        predictors=refs,
        jobs=args.jobs,
        backend=args.backend,
        address=args.address,
        out=args.out,
        figures=not args.no_figures,
        imports=tuple(args.imports),
        progress=not args.no_progress,
        publish=args.publish,
        command=shlex.join(["python", "-m", "benchmarks.run", *argv_list]),
    )
    try:
        return run_benchmark(options)
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        raise SystemExit(2) from error


if __name__ == "__main__":
    main()
