"""Factories and registrations of the f1race environments.

- `parallel_env(config, **overrides)`: the PettingZoo `RaceParallelEnv`; `env(config, **overrides)`: its AEC
  form through `pettingzoo.utils.conversions.parallel_to_aec` (which adds PettingZoo's order-enforcing wrapper).
- `register_envs()`: registers ``F1Race-v0`` with Gymnasium (entry point `f1race_env.single:F1RaceEnv`,
  ``max_episode_steps=1200`` decisions = 60 s), ``F1RaceOvertake-v0`` (the same env with `OVERTAKE_KWARGS`:
  ``task="overtake"`` on speedway, 15 s episodes) and ``f1race/F1Race-v0`` in PettingZoo's parallel and AEC registries
  (``pettingzoo.make("parallel", "f1race/F1Race-v0")``). PettingZoo's ``max_cycles`` is accepted everywhere
  as our ``max_steps``. Calling it again does nothing. Importing this module calls it.
"""

from __future__ import annotations

import gymnasium
import pettingzoo
from pettingzoo.utils.conversions import parallel_to_aec

from f1race_env.config import RaceConfig
from f1race_env.parallel import RaceParallelEnv

GYM_ID = "F1Race-v0"
OVERTAKE_ID = "F1RaceOvertake-v0"
#: The overtaking task's episode: 15 s of 20 Hz decisions.
OVERTAKE_EPISODE_STEPS = 300
#: Its defaults: the harness's default track (where the benchmark's predictors are trained), up to 3
#: opponents, no finish line, and contacts and leaving the track penalised but not ending the episode
#: (``crash_mode="ignore"``): with episodes that end at the first contact, PPO learns to hang back and never
#: discovers a pass (benchmarks.rl, docs/rl.md).
OVERTAKE_KWARGS = {"task": "overtake", "track": "speedway", "n_opponents": 3, "laps": 0, "crash_mode": "ignore"}
PETTINGZOO_ID = "f1race/F1Race-v0"
MAX_EPISODE_STEPS = 1200  # decisions at 20 Hz: 60 s


def parallel_env(config: RaceConfig | None = None, *, max_cycles: int | None = None, **overrides) -> RaceParallelEnv:
    """A `RaceParallelEnv` (PettingZoo ParallelEnv) of `config` with keyword overrides (see its docstring).

    ``max_cycles`` is PettingZoo's name for ``max_steps`` (env steps after which every agent is truncated).
    """
    if max_cycles is not None:
        if "max_steps" in overrides:
            raise TypeError("give max_cycles or max_steps (the same limit), not both")
        overrides["max_steps"] = max_cycles
    return RaceParallelEnv(config, **overrides)


def env(config: RaceConfig | None = None, **overrides):
    """The ParallelEnv as a PettingZoo AEC env (`parallel_to_aec`); arguments as `parallel_env`."""
    return parallel_to_aec(parallel_env(config, **overrides))


def pettingzoo_parallel_entry(**kwargs):
    """PettingZoo registry entry point: `parallel_env` (``max_cycles`` accepted as ``max_steps``)."""
    return parallel_env(**kwargs)


def pettingzoo_aec_entry(**kwargs):
    """PettingZoo registry entry point: `env` (``max_cycles`` accepted as ``max_steps``)."""
    return env(**kwargs)


def register_envs() -> None:
    """Register F1Race-v0 with Gymnasium and f1race/F1Race-v0 with PettingZoo (idempotent)."""
    if GYM_ID not in gymnasium.registry:
        gymnasium.register(GYM_ID, entry_point="f1race_env.single:F1RaceEnv", max_episode_steps=MAX_EPISODE_STEPS)
    if OVERTAKE_ID not in gymnasium.registry:
        gymnasium.register(
            OVERTAKE_ID,
            entry_point="f1race_env.single:F1RaceEnv",
            max_episode_steps=OVERTAKE_EPISODE_STEPS,
            kwargs=OVERTAKE_KWARGS,
        )
    if PETTINGZOO_ID not in pettingzoo.parallel_registry:
        pettingzoo.register("parallel", PETTINGZOO_ID, entry_point=f"{__name__}:pettingzoo_parallel_entry")
    if PETTINGZOO_ID not in pettingzoo.aec_registry:
        pettingzoo.register("aec", PETTINGZOO_ID, entry_point=f"{__name__}:pettingzoo_aec_entry")


register_envs()
