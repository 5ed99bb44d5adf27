"""`python -m benchmarks.rl`: does seeing the opponents' predicted trajectories help a PPO agent overtake?

Trains Stable-Baselines3 PPO on `F1RaceOvertake-v0` in every arm (`benchmarks.rl.arms`) with the same budget
of environment steps and several seeds, evaluates each run on fixed held-out start seeds, and writes
`results.json`, `rl.md` (the leaderboard section) and the learning curves to `--out`. `--publish` makes the
run the repository's: `benchmarks/results/rl-<profile>.json`, its figure, and the RL section of
`leaderboard.md`.

`--backend rllib` trains multi-agent PPO on the ParallelEnv through RLlib instead (every car learning, one
shared policy or one per car: `benchmarks.rl.rllib_backend`) and writes `rllib-results.json` and its learning
curves; it needs the `[ray]` extra.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import os
import platform
import shutil
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

from benchmarks.rl import report
from benchmarks.rl.assets import ROOT, prepare
from benchmarks.rl.profiles import ACTIONS, ARMS, DEFAULT_ARMS, FORECAST_EVERY, PROFILES
from benchmarks.rl.rllib_backend import POLICY_MODES, RLLIB_ARMS, RLlibRun
from benchmarks.rl.rllib_backend import curves_figure as rllib_curves
from benchmarks.rl.rllib_backend import train as rllib_train
from benchmarks.rl.scripted import present_state_information
from benchmarks.rl.train import RLTask, run
from benchmarks.run.cli import DEFAULT_TRACK, current_commit
from benchmarks.run.executor import run_tasks
from benchmarks.run.publish import RL_END, RL_START, set_section
from benchmarks.run.report import duration_text
from benchmarks.run.store import read_json, write_json
from f1race_env.layout import HORIZON
from f1race_env.overtake import OvertakeTask
from f1race_env.rewards import RewardConfig
from f1race_env.storage import atomic_write_text


@dataclass(frozen=True)
class RLOptions:
    """The command line of one run (see `--help`)."""

    profile: str = "quick"
    """Profile name (`benchmarks.rl.profiles.PROFILES`)."""
    arms: tuple[str, ...] | None = None
    """Arms to train (None: every arm of the backend)."""
    seeds: int | None = None
    """Seeds per arm (None: the profile's)."""
    timesteps: int | None = None
    """Environment steps per run (None: the profile's)."""
    actions: str | None = None
    """The agent's actions, "tactical" or "steer" (None: the profile's)."""
    contact_cost: float | None = None
    """Penalty per 0.01 s of contact with another car (None: the profile's, `RL_REWARD.collision`)."""
    pass_reward: float | None = None
    """Reward per counted pass (None: the profile's, `RL_OVERTAKE.reward`)."""
    chase: float | None = None
    """Shaping reward per metre of lead gained on an opponent (`OvertakeTask.chase`; None: the profile's, 1)."""
    ent_coef: float | None = None
    """PPO's entropy bonus (None: the profile's, `PPOConfig.ent_coef`)."""
    line_changes: float | None = None
    """Line changes per second of each opponent (`OvertakeTask.line_changes`; None: the profile's, 0)."""
    forecast_every: int | None = None
    """Every how many predicted steps the forecast arms observe a position (`RLProfile.forecast_every`; None:
    the profile's, 10)."""
    predictor: str | None = None
    """The learned arms' predictor (None: the harness's best learned one)."""
    jobs: int = os.cpu_count() or 1
    """Runs trained at once, each in its own process on one torch thread."""
    out: str | None = None
    """Output folder (None: runs/rl-<profile>)."""
    harness_out: str | None = None
    """The harness run folder whose stage cache trains or holds the predictor (None: runs/<profile>-<track>)."""
    tensorboard: str | None = None
    """A TensorBoard log folder (None: no TensorBoard logs)."""
    progress_bar: bool = False
    """SB3's own progress bar per training (with jobs 1)."""
    publish: bool = False
    """Make the run the repository's RL results (`leaderboard.md`)."""
    backend: str = "sb3"
    """"sb3": single-agent SB3 PPO on F1RaceOvertake-v0; "rllib": multi-agent RLlib PPO on the ParallelEnv."""
    policies: str = "shared"
    """With rllib: "shared" (one policy for every car) or "per_car"."""
    cars: int = 3
    """With rllib: cars in the race, all learning."""
    env_runners: int = 0
    """With rllib: env-runner actors sampling in parallel (0: in the learner's process)."""
    address: str | None = None
    """With rllib: the Ray cluster to join (None: a local Ray)."""


def run_rl(options: RLOptions) -> dict:
    """Run the benchmark of `options`; returns the results written to `<out>/results.json`."""
    started = time.time()
    if options.tensorboard and importlib.util.find_spec("tensorboard") is None:
        raise ValueError(
            f"--tensorboard {options.tensorboard} needs TensorBoard, which is not installed: "
            'pip install -e ".[rl,tensorboard]"'
        )
    profile = PROFILES[options.profile]
    overrides = (
        ("seeds", options.seeds),
        ("timesteps", options.timesteps),
        ("actions", options.actions),
        ("forecast_every", options.forecast_every),
    )
    changes = {k: v for k, v in overrides if v is not None}
    if options.contact_cost is not None:
        changes["reward"] = replace(profile.reward, collision=options.contact_cost)
    task_changes = {"reward": options.pass_reward, "chase": options.chase, "line_changes": options.line_changes}
    task_changes = {k: v for k, v in task_changes.items() if v is not None}
    if task_changes:
        changes["overtake"] = replace(profile.overtake, **task_changes)
    if options.ent_coef is not None:
        changes["ppo"] = replace(profile.ppo, ent_coef=options.ent_coef)
    profile = profile.replace(**changes) if changes else profile
    known = RLLIB_ARMS if options.backend == "rllib" else ARMS
    arms = options.arms or (RLLIB_ARMS if options.backend == "rllib" else DEFAULT_ARMS)
    unknown = [arm for arm in arms if arm not in known]
    if unknown:
        raise ValueError(f"unknown arms {unknown} for the {options.backend} backend; expected some of {known}")
    track = DEFAULT_TRACK
    out = Path(options.out or ROOT / "runs" / study_name(profile.name, profile.overtake.line_changes))
    harness_out = Path(options.harness_out or ROOT / "runs" / f"{profile.harness_profile}-{track}")
    assets = None
    if any(arm.startswith("learned") for arm in arms):
        print(f"learned arms: the {profile.harness_profile} harness predictor (cache {harness_out / 'cache'})")
        assets = prepare(profile.harness_profile, track, harness_out / "cache", out, options.predictor)
        print(f"learned predictor: {assets.predictor} ({assets.chosen_by})")
    if options.backend == "rllib":
        return run_rllib(options, profile, arms, track, assets, out, started)
    tasks = [
        RLTask(arm, seed, profile, track, assets, options.tensorboard, options.progress_bar and options.jobs == 1)
        for seed in range(profile.seeds)
        for arm in arms
    ]
    results = run_tasks(run, tasks, out / "cache", jobs=options.jobs, desc="PPO runs")
    summary = report.summarize(results)
    print("measuring what a 0.6 s forecast can add to the present state (scripted `fast` policy)")
    information = present_state_information(profile.eval_episodes, overtake=profile.overtake)
    figure = report.curves_figure(results, profile.timesteps, profile.curve_points, out / "rl_learning_curves.png")
    payload = {
        "profile": profile.name,
        "profile_config": {
            "timesteps": profile.timesteps,
            "seeds": profile.seeds,
            "eval_episodes": profile.eval_episodes,
            "actions": profile.actions,
            "reward": asdict(profile.reward),
            "overtake": asdict(profile.overtake),
            "ppo": asdict(profile.ppo),
        },
        "track": track,
        "commit": current_commit(),
        "command": command_of(options),
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
        "jobs": options.jobs,
        "duration_s": time.time() - started,
        "predictor": None if assets is None else {"name": assets.predictor, "chosen_by": assets.chosen_by},
        "summary": summary,
        "present_state_information": information,
        "runs": results,
        "figure": Path(figure).name,
    }
    write_json(out / "results.json", payload)
    atomic_write_text(out / "rl.md", section(payload, Path(figure).name))
    print(report.table(summary))
    print(report.goal_sentence(summary))
    print(f"wrote {out / 'results.json'}, {out / 'rl.md'}, {figure}")
    if options.publish:
        print(f"published {publish(out)}")
    return payload


def run_rllib(options: RLOptions, profile, arms, track: str, assets, out: Path, started: float) -> dict:
    """The rllib backend: every (seed, arm) run in turn on one Ray (each run samples with its env runners)."""
    runs = [
        RLlibRun(
            arm=arm,
            policies=options.policies,
            seed=seed,
            timesteps=profile.timesteps,
            track=track,
            n_cars=options.cars,
            ppo=profile.rllib,
            env_runners=options.env_runners,
        )
        for seed in range(profile.seeds)
        for arm in arms
    ]
    results = [rllib_train(run, assets, options.address) for run in runs]
    figure = rllib_curves(results, out / "rllib_learning_curves.png")
    payload = {
        "profile": profile.name,
        "backend": "rllib",
        "track": track,
        "commit": current_commit(),
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
        "duration_s": time.time() - started,
        "predictor": None if assets is None else {"name": assets.predictor, "chosen_by": assets.chosen_by},
        "runs": results,
        "figure": figure.name,
    }
    write_json(out / "rllib-results.json", payload)
    print("| arm | policies | seed | steps | final mean return per policy | env steps/s |")
    print("|---|---|---|---|---|---|")
    for result in results:
        run, last = result["run"], result["curve"][-1]
        returns = ", ".join(f"{k} {v:.1f}" for k, v in sorted(last["returns"].items())) or "no episode finished"
        print(
            f"| {run['arm']} | {run['policies']} | {run['seed']} | {last['timesteps']:,} | {returns} "
            f"| {result['steps_per_second']:.0f} |"
        )
    print(f"wrote {out / 'rllib-results.json'}, {figure}")
    return payload


def study_name(profile: str, line_changes: float | bool) -> str:
    """The name of a study's folder and published results: ``rl-<profile>``, with ``-line-changes`` when the
    opponents change lines (`line_changes`: their rate, or whether they do)."""
    return f"rl-{profile}" + ("-line-changes" if line_changes else "")


def section(payload: dict, figure: str) -> str:
    """The leaderboard's RL section of one run (`figure`: the learning curves' path as linked)."""
    return board_section([(payload, figure)])


def board_section(studies: list[tuple[dict, str]]) -> str:
    """The leaderboard's RL section: one part per study, each a (results payload, figure path as linked)."""
    lines = [RL_START, "## RL: does seeing predicted trajectories help PPO overtake?", ""]
    for payload, figure in studies:
        lines += study_text(payload, figure) + [""]
    return "\n".join(lines[:-1] + [RL_END])


def study_heading(payload: dict) -> str:
    """The heading of a study's part of the section: its profile and what its opponents do."""
    rate = payload["profile_config"]["overtake"].get("line_changes", 0.0)
    opponents = (
        f"opponents that change lines ({rate:g} times a second each, on average)"
        if rate
        else "opponents that hold their lines"
    )
    return f"### The {payload['profile']} profile, {opponents}"


def study_text(payload: dict, figure: str) -> list[str]:
    """The lines of one study's part of the section."""
    s = payload["summary"]
    predictor = payload["predictor"]
    chosen = "" if predictor is None else f" The learned arms use `{predictor['name']}` ({predictor['chosen_by']})."
    config = payload["profile_config"]
    return [
        study_heading(payload),
        "",
        f"`{payload['command']}` at commit `{payload['commit']}`, {run_time(payload)} on "
        f"{payload['machine']['cpus']} CPUs with --jobs {payload['jobs']}. Stable-Baselines3 PPO on "
        f"`F1RaceOvertake-v0` ({task_text(payload)}), {ACTION_TEXT[config.get('actions', 'steer')]}, "
        f"{forecast_text(config)}"
        f"{config['timesteps']:,} "
        f"environment steps per run{ppo_text(config)}, {config['seeds']} "
        f"seeds per arm, {config['eval_episodes']} evaluation episodes per run on fixed held-out start "
        f"seeds.{chosen} Cells: mean ± sd over seeds [95% t-interval]; rates are shares of evaluation "
        "episodes with at least one car contact, or with a corner off the track; lap time is the track "
        "length over the episode's mean speed; prediction error is the mean distance (m) between predicted "
        "and actual opponent positions at 0.05 s steps over 0.6 s, over all predictions and over those of an "
        "opponent within 5 m.",
        "",
        report.table(s),
        "",
        report.goal_sentence(s) + information_text(payload.get("present_state_information")),
        "",
        f"![PPO learning curves]({figure})",
    ]


def information_text(information: dict | None) -> str:
    """What the section says of how much a forecast can add to the present state (`present_state_information`;
    None for a run recorded before it was measured)."""
    if information is None:
        return ""
    return (
        f" What a forecast can add here: with the scripted `fast` policy driving the same evaluation starts, the "
        f"opponents' actual next 0.6 s lies {information['ade_all']:.3f} m on average "
        f"({information['ade_near']:.3f} m within 5 m of the ego car) from a constant-velocity extrapolation of "
        "their exact present state, which every arm observes (`python -m benchmarks.rl.scripted`)."
    )


def forecast_text(config: dict) -> str:
    """What the section says of how the forecast arms observe a forecast: the points per opponent slot."""
    every = config.get("forecast_every", FORECAST_EVERY)
    steps = range(every, HORIZON + 1, every)  # the steps `PredictionLayout` observes
    points = "one point" if len(steps) == 1 else f"{len(steps)} points"
    times = ", ".join(f"{0.01 * step:g}" for step in steps)
    return f"forecasts observed as {points} per opponent slot (at {times} s), "


def ppo_text(config: dict) -> str:
    """What the section says of the PPO settings: the entropy bonus when there is one (a run recorded before
    the settings were part of its results had none)."""
    ent_coef = config.get("ppo", {}).get("ent_coef", 0.0)
    return f" (entropy bonus {ent_coef:g})" if ent_coef else ""


def task_text(payload: dict) -> str:
    """The overtaking task of a run and its reward as the leaderboard describes them (a run recorded before
    the reward was part of its profile used F1RaceOvertake-v0's own weights)."""
    config = payload["profile_config"]
    reward = config.get("reward", asdict(RewardConfig()))
    task = config.get("overtake", asdict(OvertakeTask()))
    (fewest, most), (slow, fast) = task["opponents"], task["speed_factors"]
    costs = (
        f"a pass earns {task['reward']:g}, a contact costs {reward['collision']:g} and a corner off the track "
        f"{reward['off_track']:g} per 0.01 s, neither ends the episode"
    )
    if task.get("chase"):
        costs += (
            f"; a shaping term pays {task['chase']:g} per metre of lead gained on each opponent within "
            f"{task['chase_reach']:g} m (potential-based)"
        )
    if task.get("line_changes"):
        costs += (
            f"; each opponent heads for another race line {task['line_changes']:g} times a second on average, "
            "at random moments"
        )
    return (
        f"{payload['track']}, {fewest} to {most} opponents at {slow:g} to {fast:g} of their line's speed, "
        f"15 s episodes, decisions at 20 Hz; {costs}"
    )


def command_of(options: RLOptions) -> str:
    """The command line of `options`' study (the options that change its results)."""
    given = [("--arms", ",".join(options.arms) if options.arms else None)]
    names = (
        "seeds",
        "timesteps",
        "actions",
        "contact_cost",
        "pass_reward",
        "chase",
        "ent_coef",
        "line_changes",
        "forecast_every",
        "predictor",
    )
    given += [(f"--{name.replace('_', '-')}", getattr(options, name)) for name in names]
    return " ".join(
        ["python -m benchmarks.rl", f"--profile {options.profile}"]
        + [f"{flag} {value}" for flag, value in given if value is not None]
    )


def run_time(payload: dict) -> str:
    """How long the run took; a run that read its PPO runs back from the cache says so."""
    trained = sum(run.get("train_seconds", 0.0) for run in payload["runs"])
    return duration_text(payload["duration_s"], trained, payload["jobs"], "PPO runs", digits=0)


#: How the leaderboard names each kind of action (`benchmarks.rl.profiles.ACTIONS`).
ACTION_TEXT = {
    "tactical": "tactical actions (the agent picks an offset across the track and a pace; a Stanley controller "
    "steers, `f1race_env.tactical`)",
    "steer": "the env's own actions (steering angle and speed)",
}


def publish(out: Path, root: Path = ROOT) -> Path:
    """Copy the run in `out` to `benchmarks/results/` and rewrite the RL section of `leaderboard.md` from every
    published study (`published_studies`)."""
    payload = read_json(Path(out) / "results.json")
    if payload is None:
        raise ValueError(f"{out} holds no results.json to publish")
    name = study_name(payload["profile"], payload["profile_config"]["overtake"].get("line_changes", 0.0))
    results_dir = root / "benchmarks" / "results"
    figure = study_figure(results_dir, name, payload)
    figure.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(Path(out) / payload["figure"], figure)
    target = results_dir / f"{name}.json"
    write_json(target, payload)
    board = root / "leaderboard.md"
    text = board.read_text() if board.exists() else ""
    block = board_section(published_studies(root))
    atomic_write_text(board, set_section(text, RL_START, RL_END, block))
    return target


def published_studies(root: Path = ROOT) -> list[tuple[dict, str]]:
    """Every published study in `root`'s `benchmarks/results/` (``rl-<profile>[-line-changes].json``) with its
    figure's path: by profile (`PROFILES`' order), opponents that hold their lines first."""
    results_dir = root / "benchmarks" / "results"
    found = []
    for profile in PROFILES:
        for changing in (False, True):
            name = study_name(profile, changing)
            payload = read_json(results_dir / f"{name}.json")
            if payload is not None:
                found.append((payload, study_figure(results_dir, name, payload).relative_to(root).as_posix()))
    return found


def study_figure(results_dir: Path, name: str, payload: dict) -> Path:
    """Where the published study `name` keeps its learning curves."""
    return results_dir / "figures" / name / payload["figure"]


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m benchmarks.rl", description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--profile",
        choices=sorted(PROFILES),
        default="quick",
        help="; ".join(f"{k}: {v.description}" for k, v in PROFILES.items()) + " (default: quick)",
    )
    p.add_argument(
        "--arms",
        default=None,
        help=f"comma-separated arms (default: {','.join(DEFAULT_ARMS)} with sb3, {','.join(RLLIB_ARMS)} with "
        f"rllib; sb3 also has {','.join(a for a in ARMS if a not in DEFAULT_ARMS)})",
    )
    p.add_argument("--seeds", type=int, help="seeds per arm (default: the profile's)")
    p.add_argument("--timesteps", type=int, help="environment steps per run (default: the profile's)")
    p.add_argument(
        "--actions",
        choices=ACTIONS,
        help="tactical: the agent picks an offset across the track and a pace, a controller steers; steer: "
        "the env's steering angle and speed (default: the profile's, tactical)",
    )
    p.add_argument(
        "--contact-cost",
        type=float,
        help="penalty per 0.01 s of contact with another car (default: the profile's, 0.5)",
    )
    p.add_argument("--pass-reward", type=float, help="reward per counted pass (default: the profile's, 20)")
    p.add_argument(
        "--chase",
        type=float,
        help="shaping reward per metre of lead gained on each opponent within 10 m (default: the profile's, 1; 0 for "
        "none)",
    )
    p.add_argument("--ent-coef", type=float, help="PPO's entropy bonus (default: the profile's, 0)")
    p.add_argument(
        "--line-changes",
        type=float,
        help="line changes per second of each opponent, at random moments (default: the profile's, 0: the "
        "opponents hold their lines); the run goes to runs/rl-<profile>-line-changes",
    )
    p.add_argument(
        "--forecast-every",
        type=int,
        help="every how many predicted steps (0.01 s) the forecast arms observe a position: 10 gives six points "
        "over 0.6 s per opponent, 60 only the last (default: the profile's, 10)",
    )
    p.add_argument("--predictor", help="the learned arms' predictor (default: the harness's best learned one)")
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="runs at once (default: CPU count)")
    p.add_argument("--out", help="output folder (default: runs/rl-<profile>, or runs/rl-<profile>-line-changes)")
    p.add_argument(
        "--harness-out", help="harness run folder holding the predictor's cache (default: runs/<profile>-speedway)"
    )
    p.add_argument("--tensorboard", help="write TensorBoard logs to this folder (default: none)")
    p.add_argument("--progress-bar", action="store_true", help="SB3's progress bar per training (with --jobs 1)")
    p.add_argument("--publish", action="store_true", help="make this run the repository's RL results")
    p.add_argument(
        "--backend",
        choices=("sb3", "rllib"),
        default="sb3",
        help="sb3: single-agent SB3 PPO on F1RaceOvertake-v0; rllib: multi-agent RLlib PPO on the ParallelEnv, "
        "every car learning (needs the [ray] extra) (default: sb3)",
    )
    p.add_argument(
        "--policies",
        choices=POLICY_MODES,
        default="shared",
        help="with rllib: one policy shared by all cars, or one per car (default: shared)",
    )
    p.add_argument("--cars", type=int, default=3, help="with rllib: cars in the race (default: 3)")
    p.add_argument(
        "--env-runners", type=int, default=0, help="with rllib: parallel env-runner actors (default: 0, in-process)"
    )
    p.add_argument("--address", help="with rllib: the Ray cluster to join, e.g. auto (default: a local Ray)")
    return p


def main(argv: list[str] | None = None) -> dict:
    args = parser().parse_args(argv)
    if args.jobs < 1:
        parser().error(f"--jobs must be >= 1, got {args.jobs}")
    for flag, value in (
        ("--contact-cost", args.contact_cost),
        ("--pass-reward", args.pass_reward),
        ("--chase", args.chase),
        ("--ent-coef", args.ent_coef),
        ("--line-changes", args.line_changes),
    ):
        if value is not None and not (math.isfinite(value) and value >= 0):
            parser().error(f"{flag} must be a finite number >= 0, got {value}")
    if args.backend != "rllib":
        for flag, value, default in (
            ("--policies", args.policies, "shared"),
            ("--cars", args.cars, 3),
            ("--env-runners", args.env_runners, 0),
            ("--address", args.address, None),
        ):
            if value != default:
                parser().error(f"{flag} needs --backend rllib")
    if args.forecast_every is not None and not 1 <= args.forecast_every <= HORIZON:
        parser().error(f"--forecast-every must be a number of steps from 1 to {HORIZON}, got {args.forecast_every}")
    if args.backend == "rllib" and args.forecast_every is not None:
        parser().error("--forecast-every is for the sb3 benchmark (the rllib runs observe the default six points)")
    if args.backend == "rllib" and args.publish:
        parser().error("--publish is for the sb3 benchmark (the leaderboard's RL section)")
    options = RLOptions(
        profile=args.profile,
        arms=None if args.arms is None else tuple(a for a in args.arms.split(",") if a),
        seeds=args.seeds,
        timesteps=args.timesteps,
        actions=args.actions,
        contact_cost=args.contact_cost,
        pass_reward=args.pass_reward,
        chase=args.chase,
        ent_coef=args.ent_coef,
        line_changes=args.line_changes,
        forecast_every=args.forecast_every,
        predictor=args.predictor,
        jobs=args.jobs,
        out=args.out,
        harness_out=args.harness_out,
        tensorboard=args.tensorboard,
        progress_bar=args.progress_bar,
        publish=args.publish,
        backend=args.backend,
        policies=args.policies,
        cars=args.cars,
        env_runners=args.env_runners,
        address=args.address,
    )
    return run_rl(options)
