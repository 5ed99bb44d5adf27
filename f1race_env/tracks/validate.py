"""Checks that a track can be raced: bounded curvature, simple boundaries, parts clear of each other.

One function, `track_problems`, serves the built-in designs, the procedural generator and the tests.
`load_errors` is the part of it that makes a track unusable, checked when a track file is loaded
(`check_loaded`): a centerline that encloses no area or touches itself (refused by `Track` already), and
track surfaces that overlap. The rest (a radius below 0.4 m, parts closer than the margin) only warns at
load time (`TrackWarning`).

The track surface is the set of points within the track's width of its centerline (what the simulator's
off-track test measures, with the nearest centerline point). So a bend tighter than the track's half-width
is allowed, as on real F1TENTH circuits (2.2 m wide, centerline radii down to 0.42 m): there the inner edge
is a sharp corner, not a curve parallel to the centerline. What is not allowed is a surface that reaches
another part of the track (`closest_approach`, `overlapping_surfaces`).
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy.spatial import cKDTree

from f1race_env.path import polyline_degeneracy
from f1race_env.track import Track, TrackError

#: Default smallest centerline radius (m) of `track_problems`: just below the tightest real F1TENTH circuit's
#: (0.42 m); the built-in tracks keep >= 2 m, the generator 3 m by default and 0.4 m with `REAL_LIKE`.
MIN_RADIUS = 0.4
#: Default gap (m) `track_problems` requires between the surfaces of non-neighbouring parts of the track.
CLEARANCE = 0.5


class TrackWarning(UserWarning):
    """A loaded track has problems (`track_problems`) that do not make it unusable, such as a tight radius."""


def track_problems(track: Track | np.ndarray, min_radius: float = MIN_RADIUS, margin: float = CLEARANCE) -> list[str]:
    """Everything that makes `track` unraceable, as sentences (empty when the track is fine).

    Args:
        track: the track to check, or centerline points (M, 2): then only the centerline's own shape is
            checked (at least 4 points, some area enclosed, not touching itself), since it has no widths.
        min_radius: smallest centerline radius of curvature allowed (metres).
        margin: required gap (metres) between the surfaces of non-neighbouring parts of the track.
    """
    if not isinstance(track, Track):
        points = np.asarray(track, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 2 or len(points) < 4:
            return [f"a centerline needs at least 4 points (M, 2), got shape {points.shape}"]
        problem = polyline_degeneracy(points)
        return [] if problem is None else [f"the centerline {problem}"]
    problems = []
    degenerate = polyline_degeneracy(track.points)
    if degenerate is not None:
        problems.append(f"the centerline {degenerate}")
    s, kappa = track.s_grid, track.curvature_grid
    worst = int(np.argmax(np.abs(kappa)))
    if abs(kappa[worst]) * min_radius > 1.0:
        problems.append(
            f"radius {1 / abs(kappa[worst]):.2f} m at s={s[worst]:.1f} m is below the minimum {min_radius} m"
        )
    approach = closest_approach(track, margin)
    if approach is not None:
        gap, s_a, s_b, need = approach
        problems.append(
            f"the parts at s={s_a:.1f} m and s={s_b:.1f} m are {gap:.2f} m apart; they need {need:.2f} m "
            "(surfaces too close or overlapping)"
        )
    return problems


def load_errors(track: Track) -> list[str]:
    """The problems that make `track` unusable, as sentences: a degenerate centerline, or two parts of the
    track whose surfaces overlap (each part's width on the side facing the other, no margin)."""
    degenerate = polyline_degeneracy(track.points)
    if degenerate is not None:
        return [f"the centerline {degenerate}"]
    overlap = overlapping_surfaces(track)
    if overlap is None:
        return []
    gap, s_a, s_b, need = overlap
    return [
        f"the track surfaces overlap: the parts at s={s_a:.1f} m and s={s_b:.1f} m are {gap:.2f} m apart, "
        f"less than their widths towards each other ({need:.2f} m)"
    ]


def check_loaded(track: Track, min_radius: float = MIN_RADIUS, margin: float = CLEARANCE) -> Track:
    """`track` if it is usable: raise TrackError for `load_errors`, warn `TrackWarning` for other problems."""
    errors = load_errors(track)
    if errors:
        raise TrackError(f"track {track.name!r} cannot be used: " + "; ".join(errors))
    problems = track_problems(track, min_radius=min_radius, margin=margin)
    if problems:
        warnings.warn(f"track {track.name!r}: " + "; ".join(problems), TrackWarning, stacklevel=3)
    return track


def check_track(track: Track, min_radius: float = 2.0, margin: float = CLEARANCE) -> Track:
    """Return `track` if `track_problems` finds nothing, else raise TrackError listing the problems."""
    problems = track_problems(track, min_radius=min_radius, margin=margin)
    if problems:
        raise TrackError(f"track {track.name!r}: " + "; ".join(problems))
    return track


def closest_approach(
    track: Track, margin: float = CLEARANCE, spacing: float = 0.1
) -> tuple[float, float, float, float] | None:
    """The worst near approach of two non-neighbouring parts of the centerline, or None if all are clear.

    Two centerline points further apart along the loop than twice the search radius must be more than
    (their widths + `margin`) apart in the plane. Returns (distance, s_a, s_b, required distance) of the
    pair with the smallest distance / required ratio.
    """
    idx, a, b = _distant_pairs(track, spacing, margin)
    xy, s = track.xy_grid[idx], track.s_grid[idx]
    half = np.maximum(track.width_left_grid, track.width_right_grid)[idx]
    dist = np.linalg.norm(xy[a] - xy[b], axis=1)
    return _worst(dist, half[a] + half[b] + margin, s[a], s[b], strict=False)


def _distant_pairs(track: Track, spacing: float, margin: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(grid rows sampled every `spacing` m, pairs a, b of those samples) that lie within twice the widest
    half-width plus `margin` of each other in the plane but more than twice that apart along the loop."""
    idx = np.arange(0, len(track.s_grid), max(1, int(spacing / track.ds)))
    xy, s = track.xy_grid[idx], track.s_grid[idx]
    radius = 2.0 * float(np.maximum(track.width_left_grid, track.width_right_grid)[idx].max()) + margin
    pairs = cKDTree(xy).query_pairs(radius, output_type="ndarray").reshape(-1, 2)
    a, b = pairs[:, 0], pairs[:, 1]
    along = np.abs(s[a] - s[b])
    far = np.minimum(along, track.length - along) > 2.0 * radius
    return idx, a[far], b[far]


def _worst(dist, need, s_a, s_b, strict: bool) -> tuple[float, float, float, float] | None:
    """(distance, s_a, s_b, need) of the pair with the smallest distance / need among those too close."""
    bad = np.flatnonzero(dist < need if strict else dist <= need)
    if len(bad) == 0:
        return None
    k = bad[np.argmin(dist[bad] / need[bad])]
    return float(dist[k]), float(s_a[k]), float(s_b[k]), float(need[k])


def overlapping_surfaces(track: Track, spacing: float = 0.1) -> tuple[float, float, float, float] | None:
    """The worst overlap of the surfaces of two non-neighbouring parts of the track, or None.

    Like `closest_approach` with no margin, but each part counts only its width on the side facing the
    other. Returns (distance, s_a, s_b, sum of the facing widths).
    """
    idx, a, b = _distant_pairs(track, spacing, 0.0)
    xy, s = track.xy_grid[idx], track.s_grid[idx]
    left, right = track.width_left_grid[idx], track.width_right_grid[idx]
    normal = track.normal(s)
    between = xy[b] - xy[a]
    dist = np.linalg.norm(between, axis=1)
    facing_a = np.where(np.einsum("ij,ij->i", between, normal[a]) > 0, left[a], right[a])
    facing_b = np.where(np.einsum("ij,ij->i", -between, normal[b]) > 0, left[b], right[b])
    return _worst(dist, facing_a + facing_b, s[a], s[b], strict=True)
