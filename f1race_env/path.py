"""Closed planar curves parameterised by arc length, with Frenet coordinates both ways.

`ClosedPath` is the geometry shared by track centerlines and race lines: a periodic cubic spline through
points, re-parameterised by arc length, plus a dense uniform sampling used by the simulator's fast
local projection (`project_local`, a numba kernel).

Frenet convention: `s` is arc length along the path in metres, in [0, length); `d` is the signed lateral
offset, positive to the LEFT of the direction of travel.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from scipy.interpolate import CubicSpline
from scipy.spatial import cKDTree

_GAUSS_NODES, _GAUSS_WEIGHTS = np.polynomial.legendre.leggauss(8)
#: Longest walk (m) of a warm-started `project_point_local`: a car moves at most v_max * dt = 0.2 m a step.
WARM_START_WALK_M = 2.0


CLOSING_TOLERANCE = 1e-9  # metres: a last point this close to the first repeats it


def repeats_first_point(points: np.ndarray) -> bool:
    """Whether a polyline (M, 2) ends with a copy of its first point (the closed-file convention)."""
    return len(points) > 1 and bool(np.allclose(points[0], points[-1], atol=CLOSING_TOLERANCE, rtol=0.0))


def _drop_closing_point(points: np.ndarray) -> np.ndarray:
    return points[:-1] if repeats_first_point(points) else points


def _periodic_spline(t: np.ndarray, points: np.ndarray) -> CubicSpline:
    """Periodic cubic spline through `points` (open list) at parameters `t` (len = len(points) + 1)."""
    closed = np.vstack([points, points[:1]])
    return CubicSpline(t, closed, bc_type="periodic", axis=0)


def _segment_lengths(spline: CubicSpline, t: np.ndarray) -> np.ndarray:
    """Arc length of each spline segment [t_i, t_{i+1}] by 8-point Gauss-Legendre quadrature."""
    a, b = t[:-1, None], t[1:, None]
    tau = 0.5 * (b - a) * _GAUSS_NODES[None, :] + 0.5 * (a + b)
    speed = np.linalg.norm(spline(tau, 1), axis=-1)
    return 0.5 * (b - a)[:, 0] * (speed @ _GAUSS_WEIGHTS)


class ClosedPath:
    """A closed C2 curve through `points` (M, 2), parameterised by arc length.

    Args:
        points: (M, 2) vertices in order of travel; a repeated closing point is dropped. M >= 4.
        resolution: spacing in metres of the dense uniform sampling (`s_grid`, `xy_grid`, ...).
    """

    def __init__(self, points: np.ndarray, resolution: float = 0.05):
        pts = _drop_closing_point(np.asarray(points, dtype=np.float64))
        if pts.ndim != 2 or pts.shape[1] != 2:
            raise ValueError(f"points must have shape (M, 2), got {pts.shape}")
        if len(pts) < 4:
            raise ValueError(f"a closed path needs at least 4 distinct points, got {len(pts)}")
        if not np.all(np.isfinite(pts)):
            raise ValueError("points contain NaN or infinite values")
        chords = np.linalg.norm(np.diff(np.vstack([pts, pts[:1]]), axis=0), axis=1)
        if np.any(chords <= 1e-9):
            i = int(np.argmax(chords <= 1e-9))
            raise ValueError(f"points {i} and {(i + 1) % len(pts)} coincide")
        if not resolution > 0:
            raise ValueError(f"resolution must be > 0, got {resolution}")

        # 1. chord-length spline; 2. its true arc length at dense samples; 3. refit by arc length.
        t = np.concatenate([[0.0], np.cumsum(chords)])
        chord_spline = _periodic_spline(t, pts)
        n_dense = max(8 * len(pts), int(np.ceil(t[-1] / 0.02)))
        t_dense = np.linspace(0.0, t[-1], n_dense + 1)
        s_dense = np.concatenate([[0.0], np.cumsum(_segment_lengths(chord_spline, t_dense))])
        self.length = float(s_dense[-1])
        self._spline = _periodic_spline(s_dense, chord_spline(t_dense[:-1]))
        self._breaks, self._coeffs = self._spline.x, np.ascontiguousarray(self._spline.c)  # for numba kernels
        # arc-length position of every input vertex (used to place per-vertex data such as widths)
        self.vertex_s = np.interp(t[:-1], t_dense, s_dense)

        n_grid = max(16, int(np.ceil(self.length / resolution)))
        self.ds = self.length / n_grid
        self.s_grid = np.arange(n_grid) * self.ds
        self.xy_grid = self.position(self.s_grid)
        self.heading_grid = self.heading(self.s_grid)
        self.curvature_grid = self.curvature(self.s_grid)
        self._kdtree = cKDTree(self.xy_grid)

    # --- evaluation along s -------------------------------------------------------------------------
    def wrap_s(self, s: np.ndarray | float) -> np.ndarray:
        """Map any arc length onto [0, length)."""
        return np.mod(s, self.length)

    def position(self, s: np.ndarray | float) -> np.ndarray:
        """Point (..., 2) at arc length s."""
        return self._spline(self.wrap_s(np.asarray(s, dtype=np.float64)))

    def tangent(self, s: np.ndarray | float) -> np.ndarray:
        """Unit tangent (..., 2) at s."""
        d1 = self._spline(self.wrap_s(np.asarray(s, dtype=np.float64)), 1)
        return d1 / np.linalg.norm(d1, axis=-1, keepdims=True)

    def normal(self, s: np.ndarray | float) -> np.ndarray:
        """Unit normal (..., 2) pointing to the left of travel."""
        t = self.tangent(s)
        return np.stack([-t[..., 1], t[..., 0]], axis=-1)

    def heading(self, s: np.ndarray | float) -> np.ndarray:
        """Heading angle of the tangent in (-pi, pi]."""
        t = self.tangent(s)
        return np.arctan2(t[..., 1], t[..., 0])

    def curvature(self, s: np.ndarray | float) -> np.ndarray:
        """Signed curvature in 1/m, positive when the path turns left."""
        s = self.wrap_s(np.asarray(s, dtype=np.float64))
        # as (d1 x d2) / |d1|**3 of d1, d2 = self._spline(s, 1), self._spline(s, 2), bit for bit: scipy's
        # periodic mapping of s, then one numba pass (`_curvature_terms`); the cube is numpy's
        breaks = self._breaks
        start, end = breaks[0], breaks[-1]
        flat = start + (np.ascontiguousarray(s.ravel()) - start) % (end - start)
        cross, speed = np.empty(len(flat)), np.empty(len(flat))
        _curvature_terms(self._coeffs, breaks, flat, cross, speed)
        return (cross / speed**3).reshape(s.shape)

    # --- Frenet coordinates -------------------------------------------------------------------------
    def to_cartesian(self, s: np.ndarray | float, d: np.ndarray | float) -> np.ndarray:
        """Point (..., 2) at arc length s and lateral offset d (left positive)."""
        d = np.asarray(d, dtype=np.float64)
        return self.position(s) + d[..., None] * self.normal(s)

    def to_frenet(self, xy: np.ndarray, iterations: int = 4) -> tuple[np.ndarray, np.ndarray]:
        """Exact projection of points (..., 2) onto the path: returns (s, d).

        Nearest dense sample first (k-d tree), then Newton's method on (r(s) - p) . r'(s) = 0.
        Points are assumed close enough to the path that the nearest sample is on the right branch
        (true for any point on a valid track).
        """
        xy = np.asarray(xy, dtype=np.float64)
        shape = xy.shape[:-1]
        p = xy.reshape(-1, 2)
        _, idx = self._kdtree.query(p)
        s = self.s_grid[idx]
        for _ in range(iterations):
            r, d1, d2 = self._spline(s), self._spline(s, 1), self._spline(s, 2)
            diff = r - p
            f = np.einsum("ij,ij->i", diff, d1)
            fp = np.einsum("ij,ij->i", d1, d1) + np.einsum("ij,ij->i", diff, d2)
            step = f / fp
            s = self.wrap_s(s - np.clip(step, -5 * self.ds, 5 * self.ds))
        d = np.einsum("ij,ij->i", p - self.position(s), self.normal(s))
        return s.reshape(shape), d.reshape(shape)

    def project_local(self, xy: np.ndarray, s_guess: np.ndarray, window: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
        """Fast projection of points (N, 2) near known arc lengths `s_guess` (N,): returns (s, d).

        Walks the dense polyline from the guess, at most `window` metres (the simulator's warm start).
        Accurate to the polyline's sagitta, about curvature * resolution**2 / 8.
        """
        xy = np.ascontiguousarray(xy, dtype=np.float64).reshape(-1, 2)
        s_guess = np.ascontiguousarray(s_guess, dtype=np.float64).reshape(-1)
        out_s = np.empty(len(xy))
        out_d = np.empty(len(xy))
        project_polyline_local(self.xy_grid, self.ds, xy, s_guess, int(np.ceil(window / self.ds)), out_s, out_d)
        return out_s, out_d

    def distance_ahead(self, s_from: np.ndarray | float, s_to: np.ndarray | float) -> np.ndarray:
        """Signed shortest arc-length difference s_to - s_from on the loop, in [-length/2, length/2)."""
        half = 0.5 * self.length
        return np.mod(np.asarray(s_to) - np.asarray(s_from) + half, self.length) - half


@njit(cache=True)
def _curvature_terms(c, breaks, s, cross, speed):
    """The cross product d1 x d2 and the speed |d1| at s (N,) of the first and second derivatives d1, d2 of a
    planar piecewise cubic with scipy `PPoly` coefficients c (4, m, 2) (highest power first) on `breaks`
    (m + 1,). Bit for bit as numpy on ``PPoly(s, 1)`` and ``PPoly(s, 2)``: scipy's interval rule (closed on
    the right at the end, NaN outside) and its `evaluate_poly1` sum term by term (``res + c[3 - kp] *
    h**(kp - nu) * prefactor``), then ``d1[0] * d2[1] - d1[1] * d2[0]`` and ``sqrt(d1[0]**2 + d1[1]**2)``."""
    m = breaks.shape[0] - 1
    for p in range(s.shape[0]):
        x = s[p]
        if not (breaks[0] <= x <= breaks[m]):
            cross[p] = np.nan
            speed[p] = np.nan
            continue
        i = min(np.searchsorted(breaks, x, side="right") - 1, m - 1)  # breaks[i] <= x < breaks[i + 1]
        h = x - breaks[i]
        d1x = 0.0 + c[2, i, 0] + c[1, i, 0] * h * 2.0 + c[0, i, 0] * (h * h) * 3.0
        d1y = 0.0 + c[2, i, 1] + c[1, i, 1] * h * 2.0 + c[0, i, 1] * (h * h) * 3.0
        d2x = 0.0 + c[1, i, 0] * 2.0 + c[0, i, 0] * h * 6.0
        d2y = 0.0 + c[1, i, 1] * 2.0 + c[0, i, 1] * h * 6.0
        cross[p] = d1x * d2y - d1y * d2x
        speed[p] = np.sqrt(d1x * d1x + d1y * d1y)


@njit(cache=True)
def _dist2_to_vertex(grid_xy, i, px, py):
    dx = grid_xy[i, 0] - px
    dy = grid_xy[i, 1] - py
    return dx * dx + dy * dy


@njit(cache=True)
def project_point_local(grid_xy, ds, px, py, s_guess, max_steps):
    """Nearest point of a closed uniform polyline to (px, py), found by walking from index s_guess / ds.

    Walks vertex by vertex towards the point (at most `max_steps` vertices), then projects onto the four
    segments around the nearest vertex found. Correct while the point is closer to the polyline than its
    radius of curvature and the guess is within `max_steps` vertices: true for cars on a track (inside a bend
    tighter than that, the walk can stop at a local minimum: see `project_point_window`).
    Returns (s, d) with d positive to the left of the polyline's direction.
    """
    n = grid_xy.shape[0]
    i = int(np.floor(s_guess / ds)) % n
    best = _dist2_to_vertex(grid_xy, i, px, py)
    for _ in range(max_steps):
        forward = _dist2_to_vertex(grid_xy, (i + 1) % n, px, py)
        if forward < best:
            i, best = (i + 1) % n, forward
            continue
        backward = _dist2_to_vertex(grid_xy, (i - 1) % n, px, py)
        if backward < best:
            i, best = (i - 1) % n, backward
            continue
        break
    return _project_near_vertex(grid_xy, ds, px, py, i)


@njit(cache=True)
def project_point_window(grid_xy, ds, px, py, s_center, half_steps):
    """Like `project_point_local`, but the nearest vertex is searched exhaustively among the 2 `half_steps` + 1
    vertices around s_center / ds: the global answer within that window even where the distance along the
    polyline has several local minima (a point on the inside of a bend tighter than its distance)."""
    n = grid_xy.shape[0]
    centre = int(np.floor(s_center / ds))
    i = centre % n
    best = _dist2_to_vertex(grid_xy, i, px, py)
    for k in range(-half_steps, half_steps + 1):
        j = (centre + k) % n
        dist2 = _dist2_to_vertex(grid_xy, j, px, py)
        if dist2 < best:
            i, best = j, dist2
    return _project_near_vertex(grid_xy, ds, px, py, i)


@njit(cache=True)
def _project_near_vertex(grid_xy, ds, px, py, i):
    """(s, d) of the nearest point to (px, py) on the four polyline segments around vertex i."""
    n = grid_xy.shape[0]
    best = 1e300
    best_s = 0.0
    best_d = 0.0
    for k in range(-2, 2):
        a = (i + k) % n
        b = (a + 1) % n
        ax = grid_xy[a, 0]
        ay = grid_xy[a, 1]
        ex = grid_xy[b, 0] - ax
        ey = grid_xy[b, 1] - ay
        t = ((px - ax) * ex + (py - ay) * ey) / (ex * ex + ey * ey)
        if t < 0.0:
            t = 0.0
        elif t > 1.0:
            t = 1.0
        qx = ax + t * ex - px
        qy = ay + t * ey - py
        dist2 = qx * qx + qy * qy
        if dist2 < best:
            best = dist2
            best_s = (a + t) * ds
            cross = ex * (py - ay) - ey * (px - ax)
            best_d = np.sqrt(dist2) if cross >= 0.0 else -np.sqrt(dist2)
    return best_s % (n * ds), best_d


@njit(cache=True)
def project_polyline_local(grid_xy, ds, points, s_guess, max_steps, out_s, out_d):
    """Batched `project_point_local` over points (N, 2), writing into out_s, out_d."""
    for k in range(points.shape[0]):
        s, d = project_point_local(grid_xy, ds, points[k, 0], points[k, 1], s_guess[k], max_steps)
        out_s[k] = s
        out_d[k] = d


@njit(cache=True)
def interp_periodic(values, ds, s):
    """Linear interpolation of uniformly sampled periodic `values` (spacing ds) at arc length s."""
    n = values.shape[0]
    u = (s / ds) % n
    i = int(np.floor(u))
    f = u - i
    return (1.0 - f) * values[i % n] + f * values[(i + 1) % n]


@njit(cache=True)
def tangent_at(grid_xy, ds, s):
    """Unit tangent (tx, ty) of the dense polyline `grid_xy` (spacing ds) on the segment holding arc length s."""
    n = grid_xy.shape[0]
    i = int(np.floor((s / ds) % n)) % n
    j = (i + 1) % n
    ex, ey = grid_xy[j, 0] - grid_xy[i, 0], grid_xy[j, 1] - grid_xy[i, 1]
    norm = np.sqrt(ex * ex + ey * ey)
    return ex / norm, ey / norm


def polyline_self_intersection(points: np.ndarray) -> tuple[int, int] | None:
    """First pair of non-adjacent crossing segments (i, j) of the closed polyline, or None."""
    pts = np.ascontiguousarray(_drop_closing_point(np.asarray(points, dtype=np.float64)))
    i, j = _first_crossing(pts)
    return None if i < 0 else (int(i), int(j))


#: Distance (m) below which a vertex of a polyline counts as lying on one of its segments.
CONTACT_TOLERANCE = 1e-6


def polyline_degeneracy(points: np.ndarray) -> str | None:
    """Why the closed polyline (M, 2) cannot be a centerline although no two segments cross, or None.

    Finds a loop that encloses no area (all points on one line, or running back over itself) and a loop
    that touches itself: a vertex on a segment that is not its own (within `CONTACT_TOLERANCE`), such as a
    polyline passing through one of its points again or folding back along itself. Proper crossings are
    `polyline_self_intersection`'s.
    """
    pts = _drop_closing_point(np.asarray(points, dtype=np.float64))
    n = len(pts)
    if n < 3 or not np.all(np.isfinite(pts)):
        return None  # too few or non-finite points: the other checks' cases
    nxt = np.roll(pts, -1, axis=0)
    area = 0.5 * float(np.sum(pts[:, 0] * nxt[:, 1] - nxt[:, 0] * pts[:, 1]))
    seg = nxt - pts
    seg_len = np.linalg.norm(seg, axis=1)
    perimeter = float(seg_len.sum())
    if seg_len.min() <= CLOSING_TOLERANCE:
        return None  # repeated neighbours: the other checks' case
    if abs(area) <= 1e-9 * perimeter * perimeter:
        return (
            f"encloses no area ({abs(area):.3g} m^2 inside {perimeter:.3g} m): its points lie on one line "
            "or it runs back over itself"
        )
    mid = 0.5 * (pts + nxt)
    reach = 0.5 * float(seg_len.max()) + CONTACT_TOLERANCE
    pairs = cKDTree(mid).sparse_distance_matrix(cKDTree(pts), reach, output_type="ndarray")
    j, i = pairs["i"].astype(np.int64), pairs["j"].astype(np.int64)  # segment j, vertex i
    own = (j == i) | (j == (i - 1) % n)
    j, i = j[~own], i[~own]
    if len(j) == 0:
        return None
    u = np.clip(np.einsum("ij,ij->i", pts[i] - pts[j], seg[j]) / seg_len[j] ** 2, 0.0, 1.0)
    gap = np.linalg.norm(pts[j] + u[:, None] * seg[j] - pts[i], axis=1)
    touching = np.flatnonzero(gap <= CONTACT_TOLERANCE)
    if len(touching) == 0:
        return None
    k = touching[np.argmin(np.minimum(i[touching], j[touching]))]
    x, y = pts[i[k]]
    return (
        f"touches itself: point {i[k]} ({x:.6g}, {y:.6g}) lies on the segment from point {j[k]} to point "
        f"{(j[k] + 1) % n}"
    )


@njit(cache=True)
def _first_crossing(pts):
    n = pts.shape[0]
    for i in range(n):
        ax, ay = pts[i, 0], pts[i, 1]
        bx, by = pts[(i + 1) % n, 0], pts[(i + 1) % n, 1]
        for j in range(i + 2, n):
            if i == 0 and j == n - 1:
                continue  # neighbours through the closing segment
            cx, cy = pts[j, 0], pts[j, 1]
            dx, dy = pts[(j + 1) % n, 0], pts[(j + 1) % n, 1]
            if max(ax, bx) < min(cx, dx) or max(cx, dx) < min(ax, bx):
                continue
            if max(ay, by) < min(cy, dy) or max(cy, dy) < min(ay, by):
                continue
            d1 = (dx - cx) * (ay - cy) - (dy - cy) * (ax - cx)
            d2 = (dx - cx) * (by - cy) - (dy - cy) * (bx - cx)
            d3 = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
            d4 = (bx - ax) * (dy - ay) - (by - ay) * (dx - ax)
            if d1 * d2 < 0.0 and d3 * d4 < 0.0:
                return i, j
    return -1, -1
