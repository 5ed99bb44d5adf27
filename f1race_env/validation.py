"""Checks shared by the frozen parameter dataclasses."""

from __future__ import annotations

import math
from dataclasses import fields

import numpy as np


def coerce_finite_fields(instance, names: tuple[str, ...] | None = None) -> None:
    """In a frozen dataclass's `__post_init__`: every field (or those `names`) must be a finite real number;
    store it as float.

    Raises TypeError (not a number, or a bool) or ValueError (NaN, inf) naming the class, field and value.
    """
    cls = type(instance).__name__
    for f in fields(instance):
        if names is not None and f.name not in names:
            continue
        value = getattr(instance, f.name)
        if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
            raise TypeError(f"{cls}.{f.name} must be a real number, got {value!r}")
        if not math.isfinite(value):
            raise ValueError(f"{cls}.{f.name} must be finite, got {value!r}")
        object.__setattr__(instance, f.name, float(value))


def check_int(name: str, value, minimum: int, *, allow_none: bool = False) -> int | None:
    """`value` as an int, if it is a whole number (int, numpy integer or integral float, not a bool) >= `minimum`.

    Raises ValueError naming `name`, the value and what was expected; None passes through with `allow_none`.
    """
    if value is None and allow_none:
        return None
    whole = (
        not isinstance(value, bool)
        and isinstance(value, int | float | np.integer | np.floating)
        and (math.isfinite(value) and int(value) == value)
    )
    if not whole or value < minimum:
        expected = f"an integer >= {minimum}" + (" or None" if allow_none else "")
        raise ValueError(f"{name} must be {expected}, got {value!r}")
    return int(value)
