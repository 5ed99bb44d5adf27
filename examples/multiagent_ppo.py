"""Every car an agent with one shared PPO policy, each seeing the other cars' predicted trajectories.

    python examples/multiagent_ppo.py
    python examples/multiagent_ppo.py --cars 4 --timesteps 200000 --predictor ctrv

The PettingZoo ParallelEnv (decisions at 20 Hz) is wrapped by `ParallelPredictionObservation`: each agent's
observation gains the predicted next 0.6 s of its 3 nearest cars, in its own frame. SuperSuit's
`black_death_v3` keeps crashed agents in the vector with zero observations, `pettingzoo_env_to_vec_env_v1`
turns the cars into one vector env, and Stable-Baselines3 PPO trains one policy shared by all cars.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass

import supersuit as ss
import torch
from stable_baselines3 import PPO

import f1race_env
import predictors
from f1race_env.predictions import ParallelPredictionObservation


@dataclass(frozen=True)
class Args:
    track: str = "speedway"
    """Track of the race."""
    cars: int = 3
    """Cars, every one an agent of the shared policy."""
    predictor: str = "ctrv"
    """Registered predictor whose predictions the agents see (an untrained learned one would need fit first)."""
    timesteps: int = 20_000
    """PPO environment steps, counted over all cars."""
    episode_decisions: int = 300
    """Decisions (0.05 s each) after which every car is truncated."""
    seed: int = 0
    """Seed of the env's first reset."""


def train(args: Args) -> PPO:
    torch.set_num_threads(1)
    par = f1race_env.parallel_env(
        track=args.track, n_cars=args.cars, start="random", action_repeat=5, max_cycles=args.episode_decisions
    )
    par.reset(seed=args.seed)  # seeds the env's generator; SuperSuit's vector env cannot be seeded by PPO
    par = ParallelPredictionObservation(par, predictors.make(args.predictor))
    par = ss.black_death_v3(par)  # a crashed car stays in the vector with a zero observation
    vec = ss.concat_vec_envs_v1(ss.pettingzoo_env_to_vec_env_v1(par), 1, num_cpus=0, base_class="stable_baselines3")
    model = PPO("MlpPolicy", vec, n_steps=256, batch_size=256, n_epochs=4, device="cpu", verbose=0)
    model.learn(args.timesteps)
    vec.close()
    return model


def main(argv: list[str] | None = None) -> PPO:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for name, default in vars(Args()).items():
        parser.add_argument(f"--{name.replace('_', '-')}", type=type(default), default=default)
    args = Args(**vars(parser.parse_args(argv)))
    model = train(args)
    print(f"trained one policy shared by {args.cars} cars for {model.num_timesteps} steps")
    return model


if __name__ == "__main__":
    main()
