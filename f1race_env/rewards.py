"""Rewards as named terms: each term is one function of the step's `Transition` and its `RewardConfig` weight.

The reward of car i on a step is the sum of its terms, each a weighted per-car quantity:

    progress   weight x metres of Frenet progress along the centerline this step (negative going backwards)
    collision  -weight if the car touches another car this step
    off_track  -weight if a corner of its body is off the track this step
    step       -weight on every step (a time cost)
    finish     +weight on the step the car completes its last lap

Penalty weights are positive numbers (the terms carry the sign); a term of weight 0 is not computed. A car
whose race ended on an earlier step gets 0 from every term. Adding a term is one function here,
``term(t: Transition, weight: float) -> (N,) array``, registered in `REWARD_TERMS`, and one weight field of
the same name in `RewardConfig`.

A custom reward (`RaceConfig.reward_fn`) is a function ``reward_fn(t: Transition) -> dict[str, (N,) array]``
of named, weighted terms; the reward is their sum. ``weighted_terms(t, RewardConfig(...))`` returns the
built-in ones, to extend or replace.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, fields

import numpy as np

from f1race_env.sim import RaceSim
from f1race_env.validation import coerce_finite_fields


@dataclass(frozen=True)
class Transition:
    """What the reward terms see of one step; arrays (N,) over all cars, valid until the next step."""

    sim: RaceSim
    """The simulator after the step (state, laps, collided, off_track, crashed, ...)."""
    progress_gain: np.ndarray
    """Metres of centerline progress made on this step."""
    finished: np.ndarray
    """Completed the race (its last lap) on this step."""
    crashed: np.ndarray
    """Race ended by a crash on this step."""
    live: np.ndarray
    """Still racing before this step (the terms of the other cars are set to 0)."""
    zero: np.ndarray
    """Zeros (read only): what a term may return when it is 0 for every car (the sum then skips it)."""


def progress(t: Transition, weight: float) -> np.ndarray:
    """`weight` per metre of centerline progress this step."""
    return weight * t.progress_gain


def collision(t: Transition, weight: float) -> np.ndarray:
    """-`weight` where the car touches another car."""
    return np.where(t.sim.collided, -weight, 0.0) if t.sim.n_collided else t.zero


def off_track(t: Transition, weight: float) -> np.ndarray:
    """-`weight` where a body corner is off the track."""
    return np.where(t.sim.off_track, -weight, 0.0) if t.sim.n_off_track else t.zero


def step(t: Transition, weight: float) -> np.ndarray:
    """-`weight` for every car (a time cost)."""
    return np.full(t.live.shape, -weight)


def finish(t: Transition, weight: float) -> np.ndarray:
    """+`weight` on the step a car completes the race."""
    return np.where(t.finished, weight, 0.0)


#: The built-in terms, by name; each has a weight field of the same name in `RewardConfig`.
REWARD_TERMS: dict[str, Callable[[Transition, float], np.ndarray]] = {
    "progress": progress,
    "collision": collision,
    "off_track": off_track,
    "step": step,
    "finish": finish,
}


@dataclass(frozen=True)
class RewardConfig:
    """Weights of the reward terms (see the module docstring); a term with weight 0 is not computed."""

    progress: float = 1.0
    """Per metre of centerline progress."""
    collision: float = 10.0
    """Penalty per step in contact with another car."""
    off_track: float = 10.0
    """Penalty per step with a body corner off the track."""
    step: float = 0.0
    """Cost of every step."""
    finish: float = 0.0
    """Bonus for completing the race."""

    def __post_init__(self) -> None:
        coerce_finite_fields(self)


if {f.name for f in fields(RewardConfig)} != set(REWARD_TERMS):  # pragma: no cover - a developer's slip
    raise RuntimeError("every reward term needs a RewardConfig weight of the same name, and vice versa")


def reward_config(value: RewardConfig | dict | None) -> RewardConfig:
    """A RewardConfig from itself, a dict of its fields, or None (the defaults)."""
    if value is None:
        return RewardConfig()
    if isinstance(value, RewardConfig):
        return value
    if isinstance(value, dict):
        known = set(REWARD_TERMS)
        unknown = set(value) - known
        if unknown:
            raise ValueError(f"unknown reward terms {sorted(unknown)}; expected some of {sorted(known)}")
        return RewardConfig(**value)
    raise TypeError(f"reward must be a RewardConfig, a dict or None, got {type(value).__name__}")


def weighted_terms(t: Transition, weights: RewardConfig) -> dict[str, np.ndarray]:
    """The built-in terms of the step with their `weights` (terms of weight 0 are left out)."""
    return {name: term(t, w) for name, term in REWARD_TERMS.items() if (w := getattr(weights, name))}
