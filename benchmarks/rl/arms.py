"""The arms of the RL benchmark: the same overtaking task, seen with different knowledge of the opponents' futures.

=================  ==================================================================================
arm                what the agent observes besides F1Race-v0's state features
=================  ==================================================================================
none               nothing (the opponents' current relative poses only, as every arm)
oracle             the true next 0.6 s of every opponent in its slots (`TrueFuture`: an upper bound)
ctrv               constant turn rate and velocity extrapolations (a physics baseline, no learning)
learned            the harness's best learned predictor (`benchmarks.rl.assets`)
learned+regions    the same, plus its conformal rectangles' half-widths per observed step
placebo            constant-velocity extrapolations of the opponents' exact present state: the inputs of a
                   forecast that tells nothing the base observation does not (a control for input size)
=================  ==================================================================================

Every arm predicts from the same noisy 10-step histories (`f1race_env.predictions.PredictionObservation`),
appends six points over the 0.6 s horizon per opponent slot (by default: `RLProfile.forecast_every`), and
trains with the same budget and the same actions (by default tactical ones: where across the track to drive
and how fast, `f1race_env.tactical`).
"""

from __future__ import annotations

import gymnasium as gym

import f1race_env  # noqa: F401 (registers F1RaceOvertake-v0)
import predictors
from benchmarks.rl.assets import Assets
from benchmarks.rl.profiles import ACTIONS, ARMS, FORECAST_EVERY, RL_OVERTAKE, RL_REWARD
from f1race_env.overtake import OvertakeTask
from f1race_env.predictions import PredictionObservation, TrueFuture
from f1race_env.rewards import RewardConfig
from f1race_env.tactical import TacticalActions

ENV_ID = "F1RaceOvertake-v0"


def make_env(
    arm: str,
    assets: Assets | None,
    track: str,
    actions: str = "tactical",
    timing: bool = False,
    reward: RewardConfig = RL_REWARD,
    overtake: OvertakeTask = RL_OVERTAKE,
    every: int = FORECAST_EVERY,
) -> gym.Env:
    """A new overtaking env on `track` with the observations of `arm`, the agent's `actions` (`ACTIONS`), the
    race's `reward` weights and the `overtake` task (the study's by default, `benchmarks.rl.profiles`); an arm
    with forecasts observes every `every`-th predicted step."""
    if arm not in ARMS:
        raise ValueError(f"unknown arm {arm!r}; expected one of {ARMS}")
    if actions not in ACTIONS:
        raise ValueError(f"unknown actions {actions!r}; expected one of {ACTIONS}")
    env = gym.make(ENV_ID, track=track, reward=reward, overtake=overtake)
    if actions == "tactical":
        env = TacticalActions(env)
    if arm == "oracle":
        return PredictionObservation(env, TrueFuture(), every=every, timing=timing)
    if arm == "placebo":  # noise-free histories: the extrapolation holds no more than the present state
        return PredictionObservation(env, predictors.make("cv"), every=every, sigma=0.0, timing=timing)
    chosen = predictor_of(arm, assets)
    if chosen is None:
        return env
    predictor, regions = chosen
    return PredictionObservation(env, predictor, regions=regions, every=every, timing=timing)


def predictor_of(arm: str, assets: Assets | None) -> tuple[object, object | None] | None:
    """(predictor, conformal regions or None) that `arm` observes through, or None for the arm "none".
    The oracle (it reads the env's future) and the placebo (noise-free histories): `make_env` builds them."""
    if arm == "none":
        return None
    if arm == "ctrv":
        return predictors.make("ctrv"), None
    if arm not in ("learned", "learned+regions"):
        raise ValueError(f"arm {arm!r} has no predictor; expected none, ctrv, learned or learned+regions")
    if assets is None:
        raise ValueError(f"arm {arm!r} needs the learned predictor's assets")
    regions = assets.load_regions() if arm == "learned+regions" else None
    return assets.load_predictor(), regions
