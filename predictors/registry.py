"""Predictor registry: `make(name, **config)`, `register(name, factory)`, `available()`, `load(path)`.

A factory is any callable `factory(**config) -> Predictor`; a class with a keyword constructor will do.
The harness only ever calls `make`, so a user adds a predictor with one `register` call, without touching
the harness.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable
from typing import Any

from predictors.base import Predictor, read_config

_REGISTRY: dict[str, Callable[..., Predictor]] = {}


def register(name: str, factory: Callable[..., Predictor], overwrite: bool = False) -> None:
    """Make `factory(**config)` available as `make(name, **config)`."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"a predictor name must be a non-empty string, got {name!r}")
    if not callable(factory):
        raise TypeError(f"the factory for {name!r} must be callable, got {factory!r}")
    if name in _REGISTRY and not overwrite:
        raise ValueError(f"a predictor named {name!r} is already registered (pass overwrite=True to replace it)")
    _REGISTRY[name] = factory


def unregister(name: str) -> None:
    """Remove a registered name (KeyError naming the available ones if it is unknown)."""
    _lookup(name)
    del _REGISTRY[name]


def available() -> list[str]:
    """The registered names, sorted."""
    return sorted(_REGISTRY)


def _lookup(name: str) -> Callable[..., Predictor]:
    try:
        return _REGISTRY[name]
    except (KeyError, TypeError):
        raise KeyError(f"unknown predictor {name!r}; available: {', '.join(available())}") from None


def make(name: str, **config: Any) -> Predictor:
    """A new predictor registered as `name`, configured by keyword arguments."""
    predictor = _lookup(name)(**config)
    if not isinstance(predictor, Predictor):
        raise TypeError(
            f"the factory of {name!r} returned {type(predictor).__name__}, which lacks the Predictor "
            f"methods (fit, predict, save, load, config, name)"
        )
    try:
        predictor.name = name
    except AttributeError:
        pass
    return predictor


def load(path: str | os.PathLike) -> Predictor:
    """Rebuild a saved predictor from its `config.json` (registry name + config) and load its weights."""
    payload = read_config(path)
    name = payload.get("name", payload["kind"])
    predictor = make(name, **payload["config"])
    predictor.load(path)
    return predictor


def _with_defaults(factory: Callable[..., Predictor], **defaults: Any) -> Callable[..., Predictor]:
    """`factory` with default keyword arguments (nested `train` dicts merge, the caller's entries win)."""

    @functools.wraps(factory)
    def build(**config: Any) -> Predictor:
        merged = {**defaults, **config}
        if "train" in defaults or "train" in config:
            merged["train"] = {**defaults.get("train", {}), **config.get("train", {})}
        return factory(**merged)

    return build


def _register_builtins() -> None:
    from predictors.ctrv import CTRV, ConstantVelocity
    from predictors.lstm import LSTMPredictor
    from predictors.pcmp import PCMP
    from predictors.pcmp_st import PCMPST

    register("cv", ConstantVelocity)
    register("ctrv", CTRV)
    register("ctrv_paper", _with_defaults(CTRV, mode="paper"))
    register("lstm", LSTMPredictor)
    register("lstm_paper", _with_defaults(LSTMPredictor, preset="paper"))
    register("pcmp", PCMP)
    register("pcmp_curriculum", _with_defaults(PCMP, train={"curriculum": True}))
    register("pcmp_paper", _with_defaults(PCMP, preset="paper"))
    register("pcmp_curriculum_paper", _with_defaults(PCMP, preset="paper", train={"curriculum": True}))
    register("pcmp_st", PCMPST)
    register("pcmp_st_curriculum", _with_defaults(PCMPST, train={"curriculum": True}))


_register_builtins()
