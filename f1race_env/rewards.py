"""Per-step rewards and episode-end flags of every car, in one numba pass.

Reward of car i on a step (`RewardConfig` weights, all configurable):

    progress * (metres of Frenet progress along the centerline this step; negative when going backwards)
    - collision * (1 if the car touches another car this step)
    - off_track * (1 if a corner of its body is off the track this step)
    - step                      (a constant cost per step, 0 by default)
    + finish * (1 on the step the car completes its last lap)

Episode end of car i: it *finishes* when it has completed `laps` laps (`laps = 0`: never), and it
*crashes* when the simulator marks it crashed (a wall or car contact) and the crash mode ends the race
for it (``"stop"`` and ``"remove"``; ``"ignore"`` never does).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
from numba import njit

from f1race_env.validation import coerce_finite_fields


@dataclass(frozen=True)
class RewardConfig:
    """Weights of the reward terms (see the module docstring); penalties are given as positive numbers."""

    progress: float = 1.0
    collision: float = 10.0
    off_track: float = 10.0
    step: float = 0.0
    finish: float = 0.0

    def __post_init__(self) -> None:
        coerce_finite_fields(self)

    def as_array(self) -> np.ndarray:
        """[progress, collision, off_track, step, finish] as float64 (the kernel's form)."""
        return np.array([self.progress, self.collision, self.off_track, self.step, self.finish])


def reward_config(value: RewardConfig | dict | None) -> RewardConfig:
    """A RewardConfig from itself, a dict of its fields, or None (the defaults)."""
    if value is None:
        return RewardConfig()
    if isinstance(value, RewardConfig):
        return value
    if isinstance(value, dict):
        known = {f.name for f in fields(RewardConfig)}
        unknown = set(value) - known
        if unknown:
            raise ValueError(f"unknown reward terms {sorted(unknown)}; expected some of {sorted(known)}")
        return RewardConfig(**value)
    raise TypeError(f"reward must be a RewardConfig, a dict or None, got {type(value).__name__}")


@njit(cache=True)
def step_outcomes(progress, last_progress, laps, collided, off_track, crashed, live, target_laps,
                  end_on_crash, weights, reward, finished, crashed_now):
    """Fill reward, finished and crashed_now (N,) for the live cars (0 / False for the others).

    `last_progress` is the progress at the previous step and is updated in place. Returns the number of
    live cars whose race ended on this step (finished or crashed).
    """
    n_done = 0
    for i in range(progress.shape[0]):
        gain = progress[i] - last_progress[i]
        last_progress[i] = progress[i]
        if not live[i]:
            reward[i] = 0.0
            finished[i] = False
            crashed_now[i] = False
            continue
        done = target_laps > 0 and laps[i] >= target_laps
        r = weights[0] * gain - weights[3]
        if collided[i]:
            r -= weights[1]
        if off_track[i]:
            r -= weights[2]
        if done:
            r += weights[4]
        reward[i] = r
        finished[i] = done
        crashed_now[i] = end_on_crash and crashed[i]
        if done or crashed_now[i]:
            n_done += 1
    return n_done
