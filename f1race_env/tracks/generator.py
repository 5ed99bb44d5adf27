"""Seeded procedural generator of closed, raceable tracks."""

from __future__ import annotations

import numpy as np

from f1race_env.path import ClosedPath
from f1race_env.track import Track, TrackError
from f1race_env.tracks.validate import track_problems

SPACING = 0.4  # metres between the generated centerline points, as in the F1TENTH collection


def generate_track(
    seed: int,
    length_range: tuple[float, float] = (250.0, 550.0),
    width: float = 2.2,
    min_radius: float = 3.0,
    name: str | None = None,
    max_tries: int = 500,
) -> Track:
    """A random closed track, the same for the same arguments (only `numpy.random.default_rng(seed)`).

    Recipe: 8 to 18 control points at sorted, jittered angles and random radii around a centre, a periodic
    spline through them, scaled to a length drawn from `length_range`, sampled every 0.4 m. Candidates are
    redrawn from the same generator until `track_problems` finds nothing: centerline radius >= `min_radius`,
    no self-intersection, parts of the track clear of each other. Half of the tracks run clockwise.

    Args:
        seed: seed of the random generator.
        length_range: (min, max) centerline length in metres.
        width: track width in metres (centred on the centerline).
        min_radius: smallest centerline radius of curvature in metres.
        name: the track's name; defaults to `generated-<seed>`.
        max_tries: candidates drawn before giving up with a TrackError.
    """
    lo, hi = (float(v) for v in length_range)
    if not 0 < lo <= hi:
        raise ValueError(f"length_range must satisfy 0 < min <= max, got {length_range}")
    if not width > 0:
        raise ValueError(f"width must be > 0, got {width}")
    if not min_radius > 0:
        raise ValueError(f"min_radius must be > 0, got {min_radius}")
    rng = np.random.default_rng(seed)
    name = f"generated-{seed}" if name is None else name
    for _ in range(max_tries):
        points = _candidate(rng, rng.uniform(lo, hi), min_radius)
        if points is None:
            continue
        try:
            track = Track(points, width / 2, width / 2, name=name)
        except TrackError:
            continue
        if lo <= track.length <= hi and not track_problems(track, min_radius=min_radius):
            return track
    raise TrackError(
        f"no valid track found in {max_tries} tries for seed {seed}, length_range {length_range}, "
        f"width {width}, min_radius {min_radius}"
    )


def _candidate(rng: np.random.Generator, length: float, min_radius: float) -> np.ndarray | None:
    """Points (N, 2) of one random loop about `length` metres long, or None if it bends too tightly."""
    n = int(rng.integers(8, 19))
    angles = (np.arange(n) + rng.uniform(-0.35, 0.35, n)) * (2 * np.pi / n)
    radii = rng.uniform(0.3, 1.0, n)
    shape = ClosedPath(radii[:, None] * np.column_stack([np.cos(angles), np.sin(angles)]), resolution=0.005)
    scale = length / shape.length
    # 5 % headroom: the final spline through the 0.4 m samples bends slightly more than this one
    if np.abs(shape.curvature_grid).max() / scale > 0.95 / min_radius:
        return None
    count = max(16, round(length / SPACING))
    s = np.arange(count) * (shape.length / count)
    if rng.random() < 0.5:
        s = s[::-1]  # clockwise
    return np.round(scale * shape.position(s), 6)
