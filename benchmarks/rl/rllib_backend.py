"""`python -m benchmarks.rl --backend rllib`: multi-agent PPO on the ParallelEnv through RLlib.

Every car of `f1race_env.parallel_env` is a learning agent: RLlib's `ParallelPettingZooEnv` wraps the env, and
its PPO (new API stack) trains one policy shared by all cars (``policies="shared"``, parameter sharing) or one
policy per car (``"per_car"``). An arm other than ``none`` wraps the env in `ParallelPredictionObservation`
first, so each car also sees its nearest opponents' predicted trajectories (``ctrv``, or the harness's learned
predictor with ``learned`` and ``learned+regions``; the oracle arm needs a future that does not depend on the
agents, so it is for the single-agent benchmark only).

The report is each run's learning curve (mean episode return per policy against environment steps) and its
throughput; results go to `<out>/rllib-results.json` and a PNG of the curves. Ray and RLlib are the optional
`[ray]` extra (ray[rllib] pins gymnasium==1.2.2; see the README); this module imports them only when it runs.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path

import f1race_env
from benchmarks.rl.arms import predictor_of
from benchmarks.rl.assets import Assets
from benchmarks.rl.profiles import RLlibPPO
from benchmarks.run.ray_backend import import_ray
from f1race_env.predictions import ParallelPredictionObservation
from f1race_env.validation import check_int

#: Arms the multi-agent path supports (`benchmarks.rl.arms`, without the oracle).
RLLIB_ARMS = ("none", "ctrv", "learned", "learned+regions")
POLICY_MODES = ("shared", "per_car")
ENV_NAME = "f1race-parallel"


@dataclass(frozen=True)
class RLlibRun:
    """One multi-agent PPO training on RLlib."""

    arm: str = "none"
    """What each car sees of the others' futures (`RLLIB_ARMS`)."""
    policies: str = "shared"
    """"shared": one policy for every car (parameter sharing); "per_car": one policy each."""
    seed: int = 0
    """Seed of RLlib (networks, exploration) and of the env's resets."""
    timesteps: int = 20_000
    """Environment steps to train for (RLlib's count: one per env step, whatever the number of cars)."""
    track: str = "speedway"
    """Track of the race."""
    n_cars: int = 3
    """Cars in the race, every one of them learning."""
    max_cycles: int = 300
    """Decisions per episode (15 s at 20 Hz) before every car is truncated."""
    action_repeat: int = 5
    """Simulator steps (0.01 s) per decision: 20 Hz, as F1Race-v0."""
    ppo: RLlibPPO = RLlibPPO()
    """PPO settings (batch, minibatch, epochs)."""
    env_runners: int = 0
    """RLlib env-runner actors sampling in parallel (0: sample in the learner's process)."""

    def __post_init__(self) -> None:
        if self.arm not in RLLIB_ARMS:
            raise ValueError(f"arm must be one of {RLLIB_ARMS} for the rllib backend, got {self.arm!r}")
        if self.policies not in POLICY_MODES:
            raise ValueError(f"policies must be one of {POLICY_MODES}, got {self.policies!r}")
        for name, low in (("timesteps", 1), ("n_cars", 1), ("max_cycles", 1), ("action_repeat", 1)):
            object.__setattr__(self, name, check_int(name, getattr(self, name), low))
        for name in ("env_runners", "seed"):
            object.__setattr__(self, name, check_int(name, getattr(self, name), 0))

    @property
    def label(self) -> str:
        return f"rllib {self.arm} {self.policies} seed {self.seed}"


def make_parallel_env(run: RLlibRun, assets: Assets | None):
    """The run's ParallelEnv, wrapped with the predictions of its arm."""
    env = f1race_env.parallel_env(
        track=run.track, n_cars=run.n_cars, max_cycles=run.max_cycles, action_repeat=run.action_repeat
    )
    chosen = predictor_of(run.arm, assets)
    if chosen is None:
        return env
    predictor, regions = chosen
    return ParallelPredictionObservation(env, predictor, regions=regions)


def policy_of(run: RLlibRun, agent: str) -> str:
    """The policy that drives `agent` ("car_<i>")."""
    return "shared" if run.policies == "shared" else f"policy_{agent}"


def build_algorithm(run: RLlibRun, assets: Assets | None):
    """An RLlib PPO algorithm for `run` (Ray must be initialised)."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv
    from ray.tune.registry import register_env

    register_env(ENV_NAME, lambda _config: ParallelPettingZooEnv(make_parallel_env(run, assets)))
    agents = [f"car_{i}" for i in range(run.n_cars)]
    policies = sorted({policy_of(run, agent) for agent in agents})
    config = (
        PPOConfig()
        .environment(ENV_NAME)
        .multi_agent(policies=set(policies), policy_mapping_fn=lambda agent, *args, **kwargs: policy_of(run, agent))
        .rl_module(rl_module_spec=MultiRLModuleSpec(rl_module_specs={p: RLModuleSpec() for p in policies}))
        .env_runners(num_env_runners=run.env_runners)
        .training(
            train_batch_size_per_learner=run.ppo.train_batch,
            minibatch_size=run.ppo.minibatch,
            num_epochs=run.ppo.epochs,
        )
        .debugging(seed=run.seed)
    )
    return config.build_algo()


def train(run: RLlibRun, assets: Assets | None = None, address: str | None = None, log=print) -> dict:
    """Train `run` to its step budget; returns its learning curve and throughput.

    Starts a local Ray (or joins `address`) unless Ray is initialised already. The curve has one point per PPO
    update: environment steps so far and the mean episode return of each policy's agents (None before the
    first finished episode).
    """
    ray = import_ray()
    if not ray.is_initialized():
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
    started = time.time()
    algo = build_algorithm(run, assets)
    curve = []
    steps = 0
    try:
        while steps < run.timesteps:
            result = algo.train()
            runners = result.get("env_runners", {})
            steps = int(runners.get("num_env_steps_sampled_lifetime", steps + run.ppo.train_batch))
            returns = runners.get("module_episode_returns_mean", {})
            curve.append({"timesteps": steps, "returns": {str(k): float(v) for k, v in returns.items()}})
            log(f"{run.label}: {steps:,} steps, returns " + ", ".join(f"{k} {v:.1f}" for k, v in returns.items()))
    finally:
        algo.stop()
    seconds = time.time() - started
    return {
        "run": asdict(run),
        "curve": curve,
        "seconds": seconds,
        "steps_per_second": steps / seconds,
    }


def curves_figure(results: list[dict], path: Path) -> Path:
    """Mean episode return per policy against environment steps, one line per run and policy."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for result in results:
        run = result["run"]
        policies = sorted({p for point in result["curve"] for p in point["returns"]})
        for policy in policies:
            points = [(p["timesteps"], p["returns"][policy]) for p in result["curve"] if policy in p["returns"]]
            if points:
                x, y = zip(*points, strict=True)
                ax.plot(x, y, marker=".", label=f"{run['arm']} / {policy} / seed {run['seed']}")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("mean episode return of the policy's cars")
    ax.set_title("RLlib PPO on the ParallelEnv")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
