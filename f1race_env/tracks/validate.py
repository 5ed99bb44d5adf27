"""Checks that a track can be raced: bounded curvature, simple boundaries, parts clear of each other.

One function, `track_problems`, serves the built-in designs, the procedural generator and the tests.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from f1race_env.track import Track, TrackError

#: Largest |kappa| * (inner width) allowed: keeps the inner boundary's own radius of curvature positive
#: with room to spare (the inner boundary has curvature kappa / (1 - kappa * w)).
MAX_INNER_RATIO = 0.6


def track_problems(track: Track, min_radius: float = 2.0, margin: float = 0.5) -> list[str]:
    """Everything that makes `track` unraceable, as sentences (empty when the track is fine).

    Args:
        track: the track to check.
        min_radius: smallest centerline radius of curvature allowed (metres).
        margin: required gap (metres) between the surfaces of non-neighbouring parts of the track.
    """
    problems = []
    s, kappa = track.s_grid, track.curvature_grid
    worst = int(np.argmax(np.abs(kappa)))
    if abs(kappa[worst]) * min_radius > 1.0:
        problems.append(
            f"radius {1 / abs(kappa[worst]):.2f} m at s={s[worst]:.1f} m is below the minimum {min_radius} m"
        )
    inner_width = np.where(kappa > 0, track.width_left_grid, track.width_right_grid)
    ratio = np.abs(kappa) * inner_width
    worst = int(np.argmax(ratio))
    if ratio[worst] >= MAX_INNER_RATIO:
        problems.append(
            f"inner boundary too tight at s={s[worst]:.1f} m: |kappa| * width = {ratio[worst]:.2f} "
            f"(must stay below {MAX_INNER_RATIO})"
        )
    approach = closest_approach(track, margin)
    if approach is not None:
        gap, s_a, s_b, need = approach
        problems.append(
            f"the parts at s={s_a:.1f} m and s={s_b:.1f} m are {gap:.2f} m apart; they need {need:.2f} m "
            "(surfaces too close or overlapping)"
        )
    return problems


def check_track(track: Track, min_radius: float = 2.0, margin: float = 0.5) -> Track:
    """Return `track` if `track_problems` finds nothing, else raise TrackError listing the problems."""
    problems = track_problems(track, min_radius=min_radius, margin=margin)
    if problems:
        raise TrackError(f"track {track.name!r}: " + "; ".join(problems))
    return track


def closest_approach(
    track: Track, margin: float = 0.5, spacing: float = 0.1
) -> tuple[float, float, float, float] | None:
    """The worst near approach of two non-neighbouring parts of the centerline, or None if all are clear.

    Two centerline points further apart along the loop than twice the search radius must be more than
    (their widths + `margin`) apart in the plane. Returns (distance, s_a, s_b, required distance) of the
    pair with the smallest distance / required ratio.
    """
    step = max(1, int(spacing / track.ds))
    idx = np.arange(0, len(track.s_grid), step)
    xy, s = track.xy_grid[idx], track.s_grid[idx]
    half = np.maximum(track.width_left_grid, track.width_right_grid)[idx]
    radius = 2.0 * float(half.max()) + margin
    pairs = cKDTree(xy).query_pairs(radius, output_type="ndarray")
    if len(pairs) == 0:
        return None
    a, b = pairs[:, 0], pairs[:, 1]
    along = np.abs(s[a] - s[b])
    along = np.minimum(along, track.length - along)
    far = along > 2.0 * radius
    a, b = a[far], b[far]
    dist = np.linalg.norm(xy[a] - xy[b], axis=1)
    need = half[a] + half[b] + margin
    bad = np.flatnonzero(dist <= need)
    if len(bad) == 0:
        return None
    k = bad[np.argmin(dist[bad] / need[bad])]
    return float(dist[k]), float(s[a[k]]), float(s[b[k]]), float(need[k])
