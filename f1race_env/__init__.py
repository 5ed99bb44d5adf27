"""f1race_env: F1TENTH single-track racing simulator with PettingZoo and Gymnasium APIs."""

from f1race_env.config import RaceConfig
from f1race_env.registration import env, parallel_env, register_envs  # importing registers the envs

__all__ = ["RaceConfig", "env", "parallel_env", "register_envs"]
