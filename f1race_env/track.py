"""Closed race tracks: a centerline path with left and right widths.

A `Track` is its centerline: a `ClosedPath` (arc length `s`, Frenet coordinates, dense grids) that also knows
how wide the track is on either side. `d` is positive to the left of the direction of travel; the track
surface is `-width_right(s) <= d <= width_left(s)`.
"""

from __future__ import annotations

import numpy as np

from f1race_env.path import ClosedPath, polyline_degeneracy, polyline_self_intersection, repeats_first_point


class TrackError(ValueError):
    """A track definition that cannot be used (bad widths, self-intersection, too few points)."""


class Track(ClosedPath):
    """A closed track: the centerline through points (M, 2), with per-point widths (M,), in metres.

    Every `ClosedPath` method and grid is the centerline's (`track.position(s)`, `track.to_frenet(xy)`,
    `track.ds`, `track.s_grid`, ...).

    Args:
        centerline: (M, 2) points in driving order (a repeated closing point is dropped).
        width_right, width_left: (M,) distances from the centerline to the right and left boundary.
        name: shown in reprs, renders and dataset metadata.
        resolution: spacing of the dense sampling used by the simulator (metres).
    """

    def __init__(
        self,
        centerline: np.ndarray,
        width_right: np.ndarray | float,
        width_left: np.ndarray | float,
        name: str = "custom",
        resolution: float = 0.05,
    ):
        pts = np.asarray(centerline, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2:
            raise TrackError(f"centerline must have shape (M, 2), got {pts.shape}")
        m = len(pts)
        wr = np.broadcast_to(np.asarray(width_right, dtype=np.float64), (m,)).copy()
        wl = np.broadcast_to(np.asarray(width_left, dtype=np.float64), (m,)).copy()
        if repeats_first_point(pts):
            pts, wr, wl = pts[:-1], wr[:-1], wl[:-1]
        for label, w in (("width_right", wr), ("width_left", wl)):
            bad = np.flatnonzero(~(np.isfinite(w) & (w > 0)))
            if len(bad):
                raise TrackError(f"{label} must be finite and > 0; point {bad[0]} has {w[bad[0]]!r}")
        crossing = polyline_self_intersection(pts) if len(pts) >= 4 else None
        if crossing is not None:
            raise TrackError(f"centerline intersects itself: segment {crossing[0]} crosses segment {crossing[1]}")
        degenerate = polyline_degeneracy(pts) if len(pts) >= 4 else None
        if degenerate is not None:
            raise TrackError(f"the centerline {degenerate}")
        try:
            super().__init__(pts, resolution=resolution)
        except ValueError as err:
            raise TrackError(str(err)) from err

        self.name = name
        self.points = pts
        self.point_width_right = wr
        self.point_width_left = wl
        knots = np.concatenate([self.vertex_s, [self.length]])
        self.width_right_grid = np.interp(self.s_grid, knots, np.append(wr, wr[0]))
        self.width_left_grid = np.interp(self.s_grid, knots, np.append(wl, wl[0]))
        self._knots = knots

    def __repr__(self) -> str:
        return f"Track({self.name!r}, length={self.length:.1f} m, {len(self.points)} points)"

    # --- widths along s -------------------------------------------------------------------------
    def width_left(self, s: np.ndarray | float) -> np.ndarray:
        """Distance from the centerline to the left boundary at s (linear between points)."""
        return np.interp(self.wrap_s(s), self._knots, np.append(self.point_width_left, self.point_width_left[0]))

    def width_right(self, s: np.ndarray | float) -> np.ndarray:
        """Distance from the centerline to the right boundary at s (linear between points)."""
        return np.interp(self.wrap_s(s), self._knots, np.append(self.point_width_right, self.point_width_right[0]))

    def curvature_ahead(self, s: np.ndarray | float, distances: np.ndarray) -> np.ndarray:
        """Centerline curvature at s + each of `distances`: shape (..., len(distances))."""
        s = np.asarray(s, dtype=np.float64)
        return self.curvature(s[..., None] + np.asarray(distances, dtype=np.float64))

    # --- boundaries -----------------------------------------------------------------------------
    @property
    def left_boundary(self) -> np.ndarray:
        """(K, 2) left boundary on the dense grid."""
        return self.to_cartesian(self.s_grid, self.width_left_grid)

    @property
    def right_boundary(self) -> np.ndarray:
        """(K, 2) right boundary on the dense grid."""
        return self.to_cartesian(self.s_grid, -self.width_right_grid)

    @classmethod
    def circle(cls, radius: float = 20.0, width: float = 2.2, n_points: int = 400, name: str = "circle") -> Track:
        """A counter-clockwise circular track centred at the origin (handy for tests and demos)."""
        a = np.linspace(0.0, 2 * np.pi, n_points, endpoint=False)
        pts = radius * np.stack([np.cos(a), np.sin(a)], axis=1)
        return cls(pts, width / 2, width / 2, name=name)
