"""Seeded procedural generator of closed, raceable tracks."""

from __future__ import annotations

import numpy as np

from f1race_env.path import ClosedPath
from f1race_env.track import Track, TrackError
from f1race_env.tracks.validate import track_problems

SPACING = 0.4  # metres between the generated centerline points, as in the F1TENTH collection
#: Tightest radius (m) of the loop that chicanes are cut into: its corners stay sweeping, the chicanes are tight.
CHICANE_BASE_RADIUS = 2.0
#: Options of `generate_track` for tracks like the F1TENTH racetracks collection's: 2.2 m wide, 250 to 550 m,
#: and tight chicanes whose centerline radius goes down to 0.4 m (real circuits: 0.42 to 1.82 m).
REAL_LIKE = {"min_radius": 0.4, "chicanes": 4}


def generate_track(
    seed: int,
    length_range: tuple[float, float] = (250.0, 550.0),
    width: float = 2.2,
    min_radius: float = 3.0,
    name: str | None = None,
    max_tries: int = 500,
    chicanes: int = 0,
) -> Track:
    """A random closed track, the same for the same arguments (only `numpy.random.default_rng(seed)`).

    Recipe: 8 to 18 control points at sorted, jittered angles and random radii around a centre, a periodic
    spline through them, scaled to a length drawn from `length_range`, sampled every 0.4 m. Candidates are
    redrawn from the same generator until `track_problems` finds nothing: centerline radius >= `min_radius`,
    no self-intersection, parts of the track clear of each other. Half of the tracks run clockwise.

    With `chicanes` > 0 the loop bends no tighter than max(`min_radius`, 2 m), and that many chicanes are cut
    into it where it runs nearly straight: the whole road jogs sideways by 0.6 to 1.5 m and back (a sin^2
    bump of the centerline along its normal), with apex radii drawn down to 1.25 `min_radius`; a chicane
    that comes out tighter than `min_radius` is redrawn. `generate_track(seed, **REAL_LIKE)` makes tracks as
    tight as real F1TENTH circuits (see `REAL_LIKE`).

    Args:
        seed: seed of the random generator.
        length_range: (min, max) centerline length in metres.
        width: track width in metres (centred on the centerline).
        min_radius: smallest centerline radius of curvature in metres.
        name: the track's name; defaults to `generated-<seed>`.
        max_tries: candidates drawn before giving up with a TrackError.
        chicanes: number of tight chicanes cut into the loop (0: none, the original recipe).
    """
    lo, hi = (float(v) for v in length_range)
    if not 0 < lo <= hi:
        raise ValueError(f"length_range must satisfy 0 < min <= max, got {length_range}")
    if not width > 0:
        raise ValueError(f"width must be > 0, got {width}")
    if not min_radius > 0:
        raise ValueError(f"min_radius must be > 0, got {min_radius}")
    if isinstance(chicanes, bool) or not isinstance(chicanes, int | np.integer) or chicanes < 0:
        raise ValueError(f"chicanes must be an integer >= 0, got {chicanes!r}")
    rng = np.random.default_rng(seed)
    name = f"generated-{seed}" if name is None else name
    loop_radius = max(min_radius, CHICANE_BASE_RADIUS) if chicanes else min_radius
    for _ in range(max_tries):
        points = _candidate(rng, rng.uniform(lo, hi), loop_radius)
        if points is None:
            continue
        if chicanes:
            points = _with_chicanes(rng, points, chicanes, min_radius)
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
        f"width {width}, min_radius {min_radius}, chicanes {chicanes}"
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


def _with_chicanes(rng: np.random.Generator, points: np.ndarray, count: int, min_radius: float) -> np.ndarray | None:
    """`points` of a loop with `count` chicanes cut into its straighter parts, or None if they do not fit.

    Each chicane shifts the centerline along its normal by d(s) = A sin^2(pi (s - s0) / L), whose largest
    second derivative 2 pi^2 A / L^2 sets the apex curvature; L is chosen for an apex radius drawn in
    [1.25, 2.5] x `min_radius`. Chicanes start where the loop's radius stays above 10 m over the chicane and
    are at least 30 m apart. The caller's `track_problems` check rejects any that comes out too tight.
    """
    path = ClosedPath(points, resolution=0.05)
    s = np.arange(len(points)) * (path.length / len(points))
    offset = np.zeros(len(points))
    starts: list[float] = []
    for _ in range(20 * count):
        if len(starts) == count:
            break
        amplitude = rng.uniform(0.6, 1.5) * rng.choice([-1.0, 1.0])
        radius = rng.uniform(1.25, 2.5) * min_radius
        span = np.pi * np.sqrt(2.0 * abs(amplitude) * radius)
        start = rng.uniform(0.0, path.length)
        if any(min(abs(start - t), path.length - abs(start - t)) < 30.0 for t in starts):
            continue
        if np.abs(path.curvature(start + np.linspace(0.0, span, 16))).max() > 0.1:
            continue  # only on a nearly straight stretch
        u = ((s - start) % path.length) / span
        inside = u < 1.0
        offset[inside] += amplitude * np.sin(np.pi * u[inside]) ** 2
        starts.append(start)
    if len(starts) < count:
        return None
    return np.round(points + offset[:, None] * path.normal(s), 6)
