"""Checks shared by the frozen parameter dataclasses."""

from __future__ import annotations

import math
from dataclasses import fields

import numpy as np


def coerce_finite_fields(instance) -> None:
    """In a frozen dataclass's `__post_init__`: every field must be a finite real number; store it as float.

    Raises TypeError (not a number, or a bool) or ValueError (NaN, inf) naming the class, field and value.
    """
    cls = type(instance).__name__
    for f in fields(instance):
        value = getattr(instance, f.name)
        if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
            raise TypeError(f"{cls}.{f.name} must be a real number, got {value!r}")
        if not math.isfinite(value):
            raise ValueError(f"{cls}.{f.name} must be finite, got {value!r}")
        object.__setattr__(instance, f.name, float(value))
