"""Stable-Baselines3 PPO trains (briefly) on F1Race-v0 and on the ParallelEnv through SuperSuit."""

import gymnasium as gym
import numpy as np
import pytest

import f1race_env

sb3 = pytest.importorskip("stable_baselines3")
ss = pytest.importorskip("supersuit")

TIMESTEPS = 256


def _small_ppo(env, seed=0):
    return sb3.PPO(
        "MlpPolicy",
        env,
        n_steps=64,
        batch_size=64,
        n_epochs=2,
        seed=seed,
        device="cpu",
        policy_kwargs={"net_arch": [32, 32]},
    )


def test_ppo_on_f1race_v0():
    env = gym.make("F1Race-v0", n_opponents=2, max_episode_steps=200)
    model = _small_ppo(env).learn(TIMESTEPS)
    assert model.num_timesteps >= TIMESTEPS
    obs, _ = env.reset(seed=1)
    action, _ = model.predict(obs, deterministic=True)
    assert env.action_space.contains(action.astype(np.float32))
    env.close()


def test_ppo_on_the_parallel_env_through_supersuit():
    par = f1race_env.parallel_env(n_cars=3, start="random", max_steps=40)
    par = ss.black_death_v3(par)  # crashed cars leave `agents`; black death keeps the vector width fixed
    vec = ss.pettingzoo_env_to_vec_env_v1(par)
    vec = ss.concat_vec_envs_v1(vec, 1, num_cpus=0, base_class="stable_baselines3")
    assert vec.num_envs == 3
    model = _small_ppo(vec, seed=None).learn(TIMESTEPS)  # SuperSuit's ConcatVecEnv has no seed()
    assert model.num_timesteps >= TIMESTEPS
    inner = vec.venv.vec_envs[0].par_env.unwrapped  # concat_vec_envs works on a (pickled) copy
    assert model.num_timesteps // 3 > 40 >= inner.sim.step_count  # episodes ended and were reset
    obs = vec.reset()
    assert obs.shape == (3, par.observation_space("car_0").shape[0])
    actions, _ = model.predict(obs, deterministic=True)
    assert actions.shape == (3, 2)
    vec.close()


def test_the_multi_agent_example_trains_a_shared_policy_on_predictions():
    import importlib.util
    import sys
    from pathlib import Path

    path = Path(__file__).parents[1] / "examples" / "multiagent_ppo.py"
    spec = importlib.util.spec_from_file_location("multiagent_ppo", path)
    example = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = example  # dataclasses look their module up there
    spec.loader.exec_module(example)
    model = example.main(["--timesteps", "512", "--cars", "3", "--episode-decisions", "40"])
    assert model.num_timesteps >= 512
    assert model.observation_space.shape == (28 + 3 * 6 * 2,)  # the state features plus 3 slots x 6 points


def test_sb3s_progress_bar_works_with_the_rl_extra():
    env = gym.make("F1Race-v0", n_opponents=1, max_episode_steps=50)
    model = _small_ppo(env).learn(64, progress_bar=True)  # needs rich and tqdm, which the [rl] extra installs
    assert model.num_timesteps >= 64
