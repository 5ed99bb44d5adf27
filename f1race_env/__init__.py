"""f1race_env: F1TENTH single-track racing simulator with PettingZoo and Gymnasium APIs."""
from f1race_env.registration import env, parallel_env, register_envs  # noqa: F401 (registers the envs)
