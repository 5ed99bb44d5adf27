"""Scripted tactical policies on the RL benchmark's overtaking task: what simple rules win, as a reference for
the PPO arms.

    python -m benchmarks.rl.scripted [--episodes 20] [--line-changes 0.5]

Each policy picks a tactical [offset, pace] action (`f1race_env.tactical`) from the true state, on the
benchmark's held-out evaluation starts (`EVAL_SEED0` + 0, 1, ...) and with its reward (`RL_REWARD`,
`RL_OVERTAKE`):

- ``follow``: the centerline at pace factor 0.8, behind whoever is there;
- ``fast``: the centerline at the profile's full speed (factor 1.0);
- ``dodge``: the profile's full speed, moving to the side of the track away from the nearest car ahead
  (within 20 m) and back to the centerline when no one is near.

It also measures what a forecast could add to what every arm already observes (`present_state_information`):
how far the opponents' actual next 0.6 s lies from a constant-velocity extrapolation of their exact present
pose and speed, which the base observation holds (relative position, heading and speed, without noise).
`--line-changes R` does all of it with opponents that change lines R times a second (`OvertakeTask.line_changes`).
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import replace

import numpy as np

import predictors
from benchmarks.rl.arms import make_env
from benchmarks.rl.profiles import EVAL_SEED0, RL_OVERTAKE
from benchmarks.rl.train import play_episode, prediction_errors, summarize_errors
from benchmarks.run.cli import DEFAULT_TRACK
from f1race_env.overtake import OvertakeTask
from f1race_env.predictions import PredictionObservation, TrueFuture
from f1race_env.tactical import TacticalActions, pace_for_factor

#: How near (m of centerline progress) a car ahead must be for `dodge` to move aside.
DODGE_RANGE = 20.0


#: A policy: the tactical [offset, pace] action for the env's current state.
Policy = Callable[[TacticalActions], np.ndarray]


def follow(env: TacticalActions) -> np.ndarray:
    """The centerline at pace factor 0.8."""
    return np.array([0.0, pace_for_factor(env.config, 0.8)])


def fast(env: TacticalActions) -> np.ndarray:
    """The centerline at the profile's full speed."""
    return np.array([0.0, pace_for_factor(env.config, 1.0)])


def dodge(env: TacticalActions) -> np.ndarray:
    """Full speed, to the side of the track away from the nearest car ahead within `DODGE_RANGE`."""
    race = env.unwrapped
    lead = race.lead_over_opponents()  # negative: the opponent is ahead
    near = (lead < 0) & (-lead < DODGE_RANGE) & race.sim.active[1:]
    if not near.any():
        return fast(env)
    nearest = int(np.argmax(np.where(near, lead, -np.inf)))
    side = -0.8 if race.sim.d[1 + nearest] >= 0 else 0.8
    return np.array([side, pace_for_factor(env.config, 1.0)])


POLICIES: dict[str, Policy] = {"follow": follow, "fast": fast, "dodge": dodge}


def evaluate(policy: Policy, episodes: int, overtake: OvertakeTask = RL_OVERTAKE) -> list[dict]:
    """`policy`'s scores (`episode_scores`) on the first `episodes` evaluation starts of the `overtake` task."""
    env = make_env("none", None, DEFAULT_TRACK, overtake=overtake)  # the arm "none": a TacticalActions
    return [play_episode(env, EVAL_SEED0 + k, lambda _: policy(env))[0] for k in range(episodes)]


def distance_to_future(
    forecaster, episodes: int, policy: Policy = fast, sigma: float = 0.0, overtake: OvertakeTask = RL_OVERTAKE
) -> dict:
    """How far the opponents' actual positions over the next 0.6 s lie from `forecaster`'s forecasts
    (`PredictionObservation`'s predictor protocol, histories with sensor noise `sigma`) while `policy` drives
    the first `episodes` evaluation starts of the `overtake` task: `summarize_errors` of those distances (m;
    mean over the horizon, over all forecasts and over those of an opponent within 5 m)."""
    base = make_env("none", None, DEFAULT_TRACK, overtake=overtake)
    env = PredictionObservation(base, forecaster, sigma=sigma)
    errors = []
    for k in range(episodes):
        _, trace = play_episode(env, EVAL_SEED0 + k, lambda _: policy(base))
        errors.extend(prediction_errors(trace))
    return summarize_errors(errors)


def present_state_information(episodes: int, policy: Policy = fast, overtake: OvertakeTask = RL_OVERTAKE) -> dict:
    """`distance_to_future` of constant-velocity extrapolations of the opponents' exact present state (CV on
    noise-free histories): what a forecast of that horizon can add to the base observation, which holds that
    state."""
    return distance_to_future(predictors.make("cv"), episodes, policy, overtake=overtake)


def table(episodes: int, overtake: OvertakeTask = RL_OVERTAKE) -> str:
    """A markdown table of every policy's mean scores on the `overtake` task."""
    lines = [
        "| policy | overtakes / episode | collision rate | off-track rate | mean return |",
        "|---|---|---|---|---|",
    ]
    for name, policy in POLICIES.items():
        scores = evaluate(policy, episodes, overtake)
        mean = {
            key: float(np.mean([s[key] for s in scores])) for key in ("overtakes", "collision", "off_track", "return")
        }
        lines.append(
            f"| {name} | {mean['overtakes']:.2f} | {mean['collision']:.2f} | {mean['off_track']:.2f} | "
            f"{mean['return']:.1f} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m benchmarks.rl.scripted", description=__doc__.split("\n\n")[0])
    p.add_argument("--episodes", type=int, default=20, help="evaluation episodes per policy (default: 20)")
    p.add_argument(
        "--line-changes",
        type=float,
        default=RL_OVERTAKE.line_changes,
        help="line changes per second of each opponent (`OvertakeTask.line_changes`; default: the study's, 0)",
    )
    args = p.parse_args(argv)
    if args.episodes < 1:
        p.error(f"--episodes must be >= 1, got {args.episodes}")
    if not (np.isfinite(args.line_changes) and args.line_changes >= 0):
        p.error(f"--line-changes must be a finite number >= 0, got {args.line_changes}")
    overtake = replace(RL_OVERTAKE, line_changes=args.line_changes)
    print(table(args.episodes, overtake))
    info = present_state_information(args.episodes, overtake=overtake)
    oracle = distance_to_future(TrueFuture(), args.episodes, overtake=overtake)
    print(
        f"\nUnder `fast`, the opponents' actual next 0.6 s lies {info['ade_all']:.3f} m on average from a "
        f"constant-velocity extrapolation of their exact present state ({info['ade_near']:.3f} m within 5 m of "
        f"the ego car; {info['n_all']} extrapolations, {info['n_near']} near): what a 0.6 s forecast can add to "
        f"the base observation. The oracle's futures lie {oracle['ade_all']:.5f} m from it."
    )


if __name__ == "__main__":
    main()
