"""The prediction sample layout: the one home of the history and future lengths, the time step and the context.

The dataset (`benchmarks.dataset`), the predictors (`predictors.base`) and the live inputs
(`f1race_env.history`) all read their defaults from `SAMPLE_LAYOUT`, so a sample cut from a recorded trace
and a sample built from a running race have the same shape and meaning.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = [
    "DT",
    "FUTURE_FEATURES",
    "HISTORY_FEATURES",
    "HISTORY_LEN",
    "HORIZON",
    "NOISY_FEATURES",
    "PREDICTION_CURVATURE_DISTANCES",
    "SAMPLE_LAYOUT",
    "STRIDE",
    "SampleLayout",
]


@dataclass(frozen=True)
class SampleLayout:
    """What one prediction sample holds: `history (l, F)`, `context (K + 1,)` and `future (n, 4)`."""

    history: int = 10
    """l: observed steps per sample, oldest first."""
    horizon: int = 60
    """n: predicted steps after the last observed one."""
    stride: int = 10
    """Steps between the starts of consecutive windows of a recorded trace (10: non-overlapping inputs)."""
    dt: float = 0.01
    """Seconds between steps (100 Hz)."""
    curvature_distances: tuple[float, ...] = (0.5, 1.0, 2.0, 3.0, 5.0)
    """Metres ahead of the last observed point at which the context samples the centerline curvature (5 m
    covers the 0.6 s horizon at the 8 m/s speed cap); the context ends with that point's Frenet s."""
    history_features: tuple[str, ...] = ("x", "y", "theta", "v", "d")
    """F: the pose (theta continuous) and the lateral offset d from the centerline."""
    future_features: tuple[str, ...] = ("x", "y", "theta", "v")
    """The predicted pose."""
    noisy_features: int = 4
    """The sensor noise goes on the first this many history features (x, y, theta, v; not the offset d)."""


SAMPLE_LAYOUT = SampleLayout()
HISTORY_LEN = SAMPLE_LAYOUT.history
HORIZON = SAMPLE_LAYOUT.horizon
STRIDE = SAMPLE_LAYOUT.stride
DT = SAMPLE_LAYOUT.dt
PREDICTION_CURVATURE_DISTANCES = SAMPLE_LAYOUT.curvature_distances
HISTORY_FEATURES = SAMPLE_LAYOUT.history_features
FUTURE_FEATURES = SAMPLE_LAYOUT.future_features
NOISY_FEATURES = SAMPLE_LAYOUT.noisy_features
