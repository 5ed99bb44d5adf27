"""The RL benchmark's profiles: how many environment steps, seeds and evaluation episodes a run spends.

`smoke` checks the whole pipeline in CI; `quick` is the default; `paper` is the full study. Pick one with
`python -m benchmarks.rl --profile NAME`; `--seeds`, `--timesteps` and `--arms` override parts of it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from f1race_env.layout import HORIZON
from f1race_env.overtake import OvertakeTask
from f1race_env.rewards import RewardConfig
from f1race_env.validation import check_int

#: The arms of the study: what the agent sees of the opponents' futures (see `benchmarks.rl.arms`).
ARMS = ("none", "oracle", "ctrv", "learned", "learned+regions", "placebo")
#: The arms a run trains unless `--arms` says otherwise (the placebo control is asked for by name).
DEFAULT_ARMS = ARMS[:5]
#: What the agent's actions are: "tactical" [offset, pace] with a built-in controller steering
#: (`f1race_env.tactical.TacticalActions`), or "steer", the env's own [steering angle, speed].
ACTIONS = ("tactical", "steer")
#: The overtaking task's reward in the study: a contact costs 0.5 per 0.01 s of touching (a typical contact lasts
#: about 0.4 s, so about one pass's worth), a corner off the track 10 per 0.01 s, a counted pass earns 20. With
#: F1RaceOvertake-v0's own weights (10 per 0.01 s of contact against 10 per pass) a single brush outweighs dozens
#: of passes, and PPO learned to stay behind: 0 to 0.02 overtakes per episode over the arms (commit 86d66e8).
#: The chase shaping (1 per metre of lead gained, `OvertakeTask.chase`) is on: without it PPO's passes levelled
#: off near 0.15 per episode in three of the five arms (the quick run at c78c888); with it every arm passes.
RL_REWARD = RewardConfig(collision=0.5)
RL_OVERTAKE = OvertakeTask(reward=20.0, chase=1.0)
#: Every how many predicted steps (0.01 s each) an arm observes a forecast's position by default: six points over
#: the 0.6 s horizon per opponent slot, 36 inputs for 3 slots.
FORECAST_EVERY = 10
#: Episode fields Monitor copies into each training episode's row of the learning curve (after the step count
#: and the return).
CURVE_FIELDS = ("overtakes", "places_lost", "crashed")


@dataclass(frozen=True)
class PPOConfig:
    """Stable-Baselines3 PPO settings, the same for every arm."""

    n_envs: int = 4
    """Environments stepped together (a `DummyVecEnv` in the training process)."""
    n_steps: int = 512
    """Steps per environment between updates."""
    batch_size: int = 256
    """Minibatch size."""
    n_epochs: int = 5
    """Passes over each rollout."""
    learning_rate: float = 3e-4
    """Adam step size."""
    gamma: float = 0.99
    """Discount per decision (0.05 s): a horizon of about 5 s."""
    ent_coef: float = 0.0
    """Entropy bonus."""
    net_arch: tuple[int, ...] = (64, 64)
    """Hidden layers of the policy and value networks."""


@dataclass(frozen=True)
class RLlibPPO:
    """RLlib PPO settings of the multi-agent path (`--backend rllib`)."""

    train_batch: int = 2_000
    """Environment steps per PPO update."""
    minibatch: int = 250
    """SGD minibatch size."""
    epochs: int = 5
    """Passes over each batch."""

    def __post_init__(self) -> None:
        for name in ("train_batch", "minibatch", "epochs"):
            object.__setattr__(self, name, check_int(name, getattr(self, name), 1))


@dataclass(frozen=True)
class RLProfile:
    """What one run of the RL benchmark measures, and at what scale."""

    name: str
    """Profile name (`--profile`)."""
    description: str
    """One line for `--help` and the leaderboard."""
    timesteps: int
    """Environment steps (decisions) of PPO training per run: the same budget for every arm."""
    seeds: int
    """Training seeds per arm."""
    eval_episodes: int
    """Evaluation episodes per run, on the fixed held-out start seeds `EVAL_SEED0` + 0, 1, ..."""
    harness_profile: str
    """The `benchmarks.run` profile whose trained predictor (and its cache) the learned arms use."""
    ppo: PPOConfig = PPOConfig()
    """PPO settings."""
    rllib: RLlibPPO = RLlibPPO()
    """RLlib PPO settings (`--backend rllib`)."""
    curve_points: int = 40
    """Points of each learning curve (episodes binned by environment steps)."""
    reward: RewardConfig = RL_REWARD
    """Weights of the race's reward terms (`f1race_env.rewards`)."""
    overtake: OvertakeTask = RL_OVERTAKE
    """The overtaking task: opponents, their speeds and gaps, and the reward per pass."""
    actions: str = "tactical"
    """The agent's actions (`ACTIONS`): "tactical" lets it choose where across the track to drive and how fast
    while a controller steers, so that the budget goes to racing rather than to keeping the car on the
    track; "steer" gives it the steering angle and speed themselves."""

    forecast_every: int = FORECAST_EVERY
    """Every how many predicted steps an arm with forecasts observes a position (`PredictionObservation`'s
    `every`): 10 gives six points over the 0.6 s horizon per opponent slot (36 inputs), 60 only the last one
    (6 inputs), the same for every arm with forecasts. The prediction error is measured on all 60 steps."""

    def __post_init__(self) -> None:
        for name in ("timesteps", "seeds", "eval_episodes", "curve_points", "forecast_every"):
            object.__setattr__(self, name, check_int(name, getattr(self, name), 1))
        if self.forecast_every > HORIZON:
            raise ValueError(f"forecast_every must be at most the horizon, {HORIZON} steps, got {self.forecast_every}")
        if not isinstance(self.reward, RewardConfig) or not isinstance(self.overtake, OvertakeTask):
            raise TypeError(
                f"reward must be a RewardConfig and overtake an OvertakeTask, got {self.reward!r}, {self.overtake!r}"
            )
        if self.actions not in ACTIONS:
            raise ValueError(f"actions must be one of {ACTIONS}, got {self.actions!r}")

    def replace(self, **changes) -> RLProfile:
        return dataclasses.replace(self, **changes)


#: Evaluation episodes start from these seeds on: never used in training (SB3 seeds training envs from the run
#: seed, 0 .. 99 here).
EVAL_SEED0 = 1_000_000

PROFILES = {
    "smoke": RLProfile(
        name="smoke",
        description="the whole pipeline on a tiny budget (CI)",
        timesteps=512,
        seeds=1,
        eval_episodes=2,
        harness_profile="smoke",
        ppo=PPOConfig(n_envs=2, n_steps=128, batch_size=128, n_epochs=2),
        rllib=RLlibPPO(train_batch=256, minibatch=128, epochs=2),
        curve_points=8,
    ),
    "quick": RLProfile(
        name="quick",
        description="every arm, 3 seeds, 250k steps each",
        timesteps=250_000,
        seeds=3,
        eval_episodes=20,
        harness_profile="quick",
    ),
    "paper": RLProfile(
        name="paper",
        description="every arm, 5 seeds, a long training",
        timesteps=500_000,
        seeds=5,
        eval_episodes=50,
        harness_profile="paper",
    ),
}
