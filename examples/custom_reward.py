"""A race from a `RaceConfig`, with a custom reward term, and the per-term rewards reported in `info`.

    python examples/custom_reward.py
    python examples/custom_reward.py --track hairpin --cars 3 --steps 300

Every car gets the built-in terms (progress, collision, off track) plus a made-up "speed" bonus of 0.01 per
m/s; the script holds every car's steering straight at a speed command of 6 m/s (contacts are only
penalised: ``crash_mode="ignore"``) and prints each agent's reward terms of the last step, which sum to its
reward, and its episode total.
"""

from __future__ import annotations

import argparse

import numpy as np

import f1race_env
from f1race_env import RaceConfig
from f1race_env.rewards import RewardConfig, Transition, weighted_terms

WEIGHTS = RewardConfig(progress=1.0, collision=10.0, off_track=10.0)


def reward_with_speed_bonus(t: Transition) -> dict[str, np.ndarray]:
    """The built-in terms with `WEIGHTS`, plus 0.01 per m/s of speed."""
    terms = weighted_terms(t, WEIGHTS)
    terms["speed"] = 0.01 * t.sim.state[:, 3]
    return terms


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--track", default="sweeper")
    parser.add_argument("--cars", type=int, default=2)
    parser.add_argument("--steps", type=int, default=200)
    args = parser.parse_args(argv)
    config = RaceConfig(track=args.track, n_cars=args.cars, crash_mode="ignore", reward_fn=reward_with_speed_bonus)
    env = f1race_env.parallel_env(config, max_steps=args.steps)
    env.reset(seed=0)
    totals = dict.fromkeys(env.possible_agents, 0.0)
    while env.agents:
        _, rewards, _, _, infos = env.step({a: np.array([0.0, 0.5], np.float32) for a in env.agents})
        for agent, reward in rewards.items():
            totals[agent] += reward
    for agent, info in infos.items():
        terms = ", ".join(f"{name} {value:+.3f}" for name, value in info["reward_terms"].items())
        print(f"{agent}: last step {terms}; episode total {totals[agent]:.2f}")


if __name__ == "__main__":
    main()
