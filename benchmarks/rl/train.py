"""One run of the RL benchmark: PPO on the overtaking task in one arm with one seed, then a held-out evaluation.

Read top to bottom: `run` builds the vectorised env (each copy `Monitor`-ed, observations and rewards
normalised by `VecNormalize`), trains Stable-Baselines3 PPO for the profile's budget while `Curve` records
every finished episode, then `evaluate` drives the deterministic policy on the fixed evaluation seeds and
scores each episode (`episode_scores`). A finished run is stored as JSON under its key and read back on the
next run instead of training again; a run interrupted mid-training starts that training over.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from benchmarks.rl.arms import make_env
from benchmarks.rl.assets import Assets
from benchmarks.rl.profiles import CURVE_FIELDS, EVAL_SEED0, FORECAST_EVERY, RLProfile
from benchmarks.run.plan import digest
from benchmarks.run.store import read_json, write_json
from f1race_env.layout import HORIZON

#: Every how many decisions the diagnostic compares predictions with what happened (action_repeat 5: the
#: predicted steps 5, 10, ..., 60).
DECISION_STEPS = 5
#: An opponent this close (m) to the ego car counts as "in an overtake" for the prediction-error diagnostic.
NEAR_M = 5.0


@dataclass(frozen=True)
class RLTask:
    """One (arm, seed) run of a profile."""

    arm: str
    seed: int
    profile: RLProfile
    track: str
    assets: Assets | None
    tensorboard: str | None = None
    progress_bar: bool = False

    @property
    def label(self) -> str:
        return f"{self.arm} seed {self.seed}"

    def key(self) -> str:
        """What the run's result depends on (not the logging options, nor the folders the assets are in)."""
        learned = self.assets.train_key if self.assets and self.arm.startswith("learned") else None
        return digest(
            {
                "arm": self.arm,
                "seed": self.seed,
                "profile": profile_identity(self.profile),
                "track": self.track,
                "predictor": learned,
            }
        )


def profile_identity(profile: RLProfile) -> dict:
    """The profile as a run's key records it: without the overtaking task's chase shaping when it is off,
    without its line changes when there are none, and without the forecasts' spacing when it is the default,
    so that runs from before those options keep their keys."""
    fields = asdict(profile)
    if profile.forecast_every == FORECAST_EVERY:
        fields.pop("forecast_every")
    if not profile.overtake.chase:
        for name in ("chase", "chase_reach"):
            fields["overtake"].pop(name)
    if not profile.overtake.line_changes:
        fields["overtake"].pop("line_changes")
    return fields


def task_env(task: RLTask) -> gym.Env:
    """The env `task` trains and is evaluated in."""
    p = task.profile
    return make_env(
        task.arm, task.assets, task.track, p.actions, reward=p.reward, overtake=p.overtake, every=p.forecast_every
    )


class Curve(BaseCallback):
    """Records (environment steps, return, overtakes, places lost, crashed) of every finished training episode."""

    def __init__(self):
        super().__init__()
        self.rows: list[tuple[float, ...]] = []

    def _on_step(self) -> bool:
        for info in self.locals["infos"]:
            episode = info.get("episode")
            if episode is not None:
                self.rows.append((self.num_timesteps, episode["r"], *(float(episode[f]) for f in CURVE_FIELDS)))
        return True


def run(task: RLTask, cache: Path, position: int | None = None) -> dict:
    """Train and evaluate `task` (or read its stored result); returns the result dict."""
    path = Path(cache) / "rl" / f"{task.key()}.json"
    stored = read_json(path)
    if stored is not None and stored.get("key") == task.key():
        return stored
    torch.set_num_threads(1)
    ppo = task.profile.ppo

    def make():
        return Monitor(task_env(task), info_keywords=CURVE_FIELDS)

    vec = VecNormalize(DummyVecEnv([make] * ppo.n_envs), gamma=ppo.gamma)
    model = PPO(
        "MlpPolicy",
        vec,
        n_steps=ppo.n_steps,
        batch_size=ppo.batch_size,
        n_epochs=ppo.n_epochs,
        learning_rate=ppo.learning_rate,
        gamma=ppo.gamma,
        ent_coef=ppo.ent_coef,
        policy_kwargs={"net_arch": list(ppo.net_arch)},
        seed=task.seed,
        device="cpu",
        tensorboard_log=task.tensorboard,
        verbose=0,
    )
    curve = Curve()
    start = time.perf_counter()
    model.learn(task.profile.timesteps, callback=curve, progress_bar=task.progress_bar, tb_log_name=task.label)
    train_seconds = time.perf_counter() - start
    vec.training = False
    episodes, diagnostic, cost = evaluate(model, vec, task)
    result = {
        "key": task.key(),
        "arm": task.arm,
        "seed": task.seed,
        "timesteps": int(model.num_timesteps),
        "train_seconds": train_seconds,
        "steps_per_second": model.num_timesteps / train_seconds,
        "curve": curve.rows,
        "episodes": episodes,
        "prediction_error": diagnostic,
        "predictor_seconds_per_decision": cost,
    }
    write_json(path, result)
    return read_json(path)  # the stored form (JSON values), the same as a later run reads back


def evaluate(model: PPO, vec: VecNormalize, task: RLTask) -> tuple[list[dict], dict | None, float | None]:
    """The deterministic policy on the evaluation seeds: per-episode scores, the prediction-error diagnostic
    (arms with predictions) and the predictor's seconds per decision."""
    env = task_env(task)
    episodes, errors = [], []
    for k in range(task.profile.eval_episodes):
        scores, trace = play_episode(env, EVAL_SEED0 + k, lambda obs: policy_action(model, vec, obs))
        episodes.append(scores)
        errors.extend(prediction_errors(trace))
    cost = env.seconds / env.calls if hasattr(env, "calls") and env.calls else None
    return episodes, summarize_errors(errors), cost


def policy_action(model: PPO, vec: VecNormalize, obs: np.ndarray) -> np.ndarray:
    """The deterministic policy's action for a raw observation (normalised as in training)."""
    action, _ = model.predict(vec.normalize_obs(obs), deterministic=True)
    return action


def play_episode(env: gym.Env, seed: int, act: Callable[[np.ndarray], np.ndarray]) -> tuple[dict, list]:
    """One episode of `env` from start `seed` with actions `act(observation)`: its scores (`episode_scores`)
    and its trace, (info["predictions"], car positions) after every decision."""
    obs, info = env.reset(seed=seed)
    total, done, trace = 0.0, False, []
    while not done:
        obs, reward, terminated, truncated, info = env.step(act(obs))
        total += float(reward)
        done = terminated or truncated
        trace.append((info.get("predictions"), env.unwrapped.sim.poses[:, :2]))
    return episode_scores(info, total, env.unwrapped.track.length), trace


def episode_scores(info: dict, total: float, track_length: float) -> dict:
    """The scores of one evaluation episode from its last info: a collision (off track) is an episode with at
    least one decision that ended touching another car (with a body corner off the track)."""
    speed = info["progress"] / info["time"] if info["time"] > 0 else 0.0
    return {
        "return": total,
        "overtakes": info["overtakes"],
        "places_lost": info["places_lost"],
        "collision": info["contacts"] > 0,
        "off_track": info["off_track_decisions"] > 0,
        "progress_m": float(info["progress"]),
        "time_s": float(info["time"]),
        "lap_time_s": track_length / speed if speed > 0 else float("inf"),
    }


def prediction_errors(trace: list) -> list[tuple[float, bool]]:
    """(mean error over the horizon's decision steps, opponent near the ego car) of every prediction of an
    episode whose future the episode saw; `trace` holds (info["predictions"], car positions) per decision."""
    ahead = HORIZON // DECISION_STEPS
    out = []
    for t, (found, _) in enumerate(trace):
        if found is None or t + ahead >= len(trace) or not len(found["cars"]):
            continue
        cars = found["cars"]
        truth = np.stack([trace[t + j][1][cars] for j in range(1, ahead + 1)], axis=1)  # (B, 12, 2)
        predicted = found["trajectories"][:, DECISION_STEPS - 1 :: DECISION_STEPS, :2]
        error = np.linalg.norm(predicted - truth, axis=-1).mean(axis=1)
        gap = np.linalg.norm(trace[t][1][cars] - trace[t][1][0], axis=1)
        out.extend(zip(error.tolist(), (gap < NEAR_M).tolist(), strict=True))
    return out


def summarize_errors(errors: list[tuple[float, bool]]) -> dict | None:
    """Mean prediction error (m) over all evaluated predictions and over those of near opponents."""
    if not errors:
        return None
    error = np.array([e for e, _ in errors])
    near = np.array([n for _, n in errors])
    return {
        "ade_all": float(error.mean()),
        "ade_near": float(error[near].mean()) if near.any() else None,
        "n_all": int(len(error)),
        "n_near": int(near.sum()),
    }
