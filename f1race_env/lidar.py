"""A planar 2-D LiDAR: range beams against the track walls and the other cars' bodies.

Each car carries one sensor at its CoG plus `mount_offset` metres along its heading. A scan fans out
`n_beams` beams evenly over `fov` radians, centred on the heading (the first and last beams lie at
-fov/2 and +fov/2, as in the F1TENTH gym). A beam returns the distance to the first thing it meets:
either track boundary (both are closed polylines) or the body box (`vehicle.length` x `vehicle.width`,
centred at the CoG) of another active car; beams that meet nothing within `max_range` return
`max_range`. Optional Gaussian noise is added and the result clipped to [0, max_range].

How it is fast: the boundaries are simplified once into segments (vertices of the boundary kept where the
chord stays within `WALL_TOLERANCE` of the curve, at most `MAX_SEGMENT` long) and filed in a uniform
spatial hash grid by their midpoints. Per car, a numba kernel visits the grid cells within range from near
to far and, for every segment found there, works out which beams the segment spans as seen from the sensor
(an angular z-buffer) and computes the exact ray-segment distance for those beams only, keeping the
minimum per beam. A far cell whose angular extent is already covered by nearer hits is skipped whole, and
so are cells outside the field of view. The cost grows with the visible segments plus beams x depth, not
beams x segments; other cars cost four segments each.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from f1race_env.track import Track
from f1race_env.validation import check_int
from f1race_env.vehicle import PSI, STATE_DIM, VehicleParams, X, Y

WALL_TOLERANCE = 5e-4
"""Largest distance (m) between a boundary curve and the wall segment that stands for it."""
MAX_SEGMENT = 0.5
"""Longest wall segment (m)."""
CELL_SIZE = 3.0
"""Edge (m) of a spatial hash grid cell."""
PARALLEL_MIN_CARS = 32
"""From this many cars on, `scan` runs the cars on parallel threads; serial below (why: docs/performance.md)."""

_TWO_PI = 2.0 * math.pi
# `_angle` approximates atan2 to within 2e-6 rad; the beam intervals are widened by more than that, and the
# exact ray-segment test decides, so the approximation never changes a range (it only saves time).
_ANGLE_SLACK = 1e-5


def simplify_closed(points: np.ndarray, tolerance: float = WALL_TOLERANCE, max_length: float = MAX_SEGMENT):
    """Fewer vertices for a dense closed polyline (K, 2): a subset of its vertices (so they stay exactly on
    the curve it samples) such that every dropped vertex lies within `tolerance` of the chord that replaces
    it and no chord is longer than `max_length`. Straights get long segments, tight corners short ones."""
    pts = np.ascontiguousarray(points, dtype=np.float64)
    keep = _simplify_kernel(pts, float(tolerance), float(max_length))
    return np.ascontiguousarray(pts[keep])


@njit(cache=True)
def _simplify_kernel(pts, tol, max_len):
    n = pts.shape[0]
    keep = np.zeros(n, dtype=np.bool_)
    i = 0
    while i < n:
        keep[i] = True
        j = i + 1
        # extend the chord i -> j + 1 while it stays short and close to the points it skips
        while j < n:
            nxt = j + 1
            bx = pts[nxt % n, 0]
            by = pts[nxt % n, 1]
            ex = bx - pts[i, 0]
            ey = by - pts[i, 1]
            length = math.sqrt(ex * ex + ey * ey)
            if length > max_len or length == 0.0:
                break
            ok = True
            for m in range(i + 1, nxt):
                dev = abs(ex * (pts[m, 1] - pts[i, 1]) - ey * (pts[m, 0] - pts[i, 0])) / length
                if dev > tol:
                    ok = False
                    break
            if not ok:
                break
            j = nxt
        i = j
    return keep


class Lidar:
    """Batched range sensor for the cars of a race on `track`.

    Args:
        track: the track whose two boundaries are the walls.
        n_beams: beams per scan (>= 1).
        fov: angular field of view in radians, in (0, 2 pi]; beams span [-fov/2, fov/2] about the heading.
        max_range: longest distance reported (m); beams that hit nothing return it.
        noise_std: standard deviation (m) of the Gaussian noise added to every beam when `scan` gets an rng.
        vehicle: `VehicleParams` giving the size of the other cars' body boxes.
        mount_offset: sensor position along the heading, in metres ahead of the CoG.

    Attributes:
        beam_angles: (n_beams,) beam directions relative to the car heading, centred on 0.
        walls: the two boundary polylines (left, right) as (K, 2) arrays of vertices (closed implicitly),
            exactly the segments the beams are tested against.
    """

    def __init__(
        self,
        track: Track,
        n_beams: int = 1080,
        fov: float = 4.7,
        max_range: float = 30.0,
        noise_std: float = 0.01,
        vehicle: VehicleParams | None = None,
        mount_offset: float = 0.0,
    ):
        if not (math.isfinite(fov) and 0.0 < fov <= _TWO_PI + 1e-12):
            raise ValueError(f"fov must be in (0, 2 pi] radians, got {fov!r}")
        if not (math.isfinite(max_range) and max_range > 0.0):
            raise ValueError(f"max_range must be finite and > 0, got {max_range!r}")
        if not (math.isfinite(noise_std) and noise_std >= 0.0):
            raise ValueError(f"noise_std must be finite and >= 0, got {noise_std!r}")
        if not math.isfinite(mount_offset):
            raise ValueError(f"mount_offset must be finite, got {mount_offset!r}")
        self.track = track
        self.n_beams = check_int("n_beams", n_beams, 1)
        self.fov = float(min(fov, _TWO_PI))
        self.max_range = float(max_range)
        self.noise_std = float(noise_std)
        self.vehicle = vehicle or VehicleParams()
        self.mount_offset = float(mount_offset)

        if self.n_beams == 1:
            self.beam_angles = np.zeros(1)
            self._start, self._step = 0.0, 1.0
        else:
            self.beam_angles = np.linspace(-0.5 * self.fov, 0.5 * self.fov, self.n_beams)
            self._start, self._step = -0.5 * self.fov, self.fov / (self.n_beams - 1)
        self.beam_angles.flags.writeable = False
        self._cos = np.ascontiguousarray(np.cos(self.beam_angles))
        self._sin = np.ascontiguousarray(np.sin(self.beam_angles))

        self.walls = (
            simplify_closed(track.left_boundary),
            simplify_closed(track.right_boundary),
        )
        self._build_grid()
        self._all_active: dict[int, np.ndarray] = {}

    # --- the spatial hash ---------------------------------------------------------------------------
    def _build_grid(self) -> None:
        """File the wall segments in a uniform grid by their midpoints, sorted by cell."""
        segments = np.concatenate([np.hstack([w, np.roll(w, -1, axis=0)]) for w in self.walls])  # (S, 4)
        wall = np.concatenate([np.full(len(w), k) for k, w in enumerate(self.walls)])
        index = np.arange(len(segments))
        mid = 0.5 * (segments[:, :2] + segments[:, 2:])
        half = 0.5 * np.linalg.norm(segments[:, 2:] - segments[:, :2], axis=1)
        origin = mid.min(axis=0) - CELL_SIZE
        shape = np.floor((mid.max(axis=0) - origin) / CELL_SIZE).astype(np.int64) + 2
        cell_xy = np.floor((mid - origin) / CELL_SIZE).astype(np.int64)
        cell_id = cell_xy[:, 1] * shape[0] + cell_xy[:, 0]
        order = np.argsort(cell_id, kind="stable")  # within a cell, segments keep their order along a wall
        counts = np.bincount(cell_id, minlength=int(shape[0] * shape[1]))
        self._segments = np.ascontiguousarray(segments[order])
        self._cell_start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        # chained[j]: sorted segment j starts where sorted segment j - 1 ends (same wall, same cell, next
        # index), so that the kernel reuses that vertex's transform and angle
        cid, idx, wid = cell_id[order], index[order], wall[order]
        chained = np.zeros(len(order), dtype=np.bool_)
        chained[1:] = (cid[1:] == cid[:-1]) & (idx[1:] == idx[:-1] + 1) & (wid[1:] == wid[:-1])
        self._chained = chained
        self._grid_shape = shape.astype(np.int64)
        self._half_segment = float(half.max())
        # offsets of the cells that can hold a segment within reach of a sensor in cell (0, 0), nearest first
        reach = self.max_range + self._half_segment
        m = int(np.ceil(reach / CELL_SIZE)) + 1
        ox, oy = np.meshgrid(np.arange(-m, m + 1), np.arange(-m, m + 1))
        offsets = np.stack([ox.ravel(), oy.ravel()], axis=1)
        gap = np.maximum(np.abs(offsets) - 1, 0) * CELL_SIZE  # from the nearest point of cell (0, 0)
        offsets = offsets[np.hypot(gap[:, 0], gap[:, 1]) <= reach]
        nearest_first = np.argsort(np.hypot(offsets[:, 0], offsets[:, 1]), kind="stable")
        self._cell_order = np.ascontiguousarray(offsets[nearest_first])
        # the kernels' scalars in one array (one argument is much cheaper for numba's dispatcher than ten)
        self._params = np.array(
            [
                self.mount_offset,
                0.5 * self.vehicle.length,
                0.5 * self.vehicle.width,
                origin[0],
                origin[1],
                CELL_SIZE,
                self._half_segment,
                self.max_range,
                self._start,
                1.0 / self._step,
            ]
        )

    # --- scanning -----------------------------------------------------------------------------------
    def distances(self, states: np.ndarray, active: np.ndarray | None = None) -> np.ndarray:
        """Noise-free ranges (N, n_beams) in float64 for cars at `states` (N, 7).

        Every car gets a scan (an inactive car still sees the walls and the active cars); only active cars
        are obstacles for the others.
        """
        states = np.ascontiguousarray(states, dtype=np.float64)
        if states.ndim != 2 or states.shape[1] != STATE_DIM:
            raise ValueError(f"states must have shape (N, {STATE_DIM}), got {states.shape}")
        n = len(states)
        if active is None:
            act = self._all_active.get(n)
            if act is None:
                act = self._all_active[n] = np.ones(n, dtype=np.bool_)
        else:
            act = np.ascontiguousarray(active, dtype=np.bool_)
            if act.shape != (n,):
                raise ValueError(f"active must have shape ({n},), got {act.shape}")
        out = np.empty((n, self.n_beams))
        kernel = _scan_parallel if n >= PARALLEL_MIN_CARS else _scan_serial
        if not kernel(
            states,
            act,
            self._segments,
            self._chained,
            self._cell_start,
            self._cell_order,
            self._grid_shape,
            self._cos,
            self._sin,
            self._params,
            out,
        ):
            bad = np.flatnonzero(~np.isfinite(states[:, [X, Y, PSI]]).all(axis=1))
            raise ValueError(f"states of cars {bad.tolist()} have NaN or infinite x, y or psi")
        return out

    def scan(
        self, states: np.ndarray, active: np.ndarray | None = None, rng: np.random.Generator | None = None
    ) -> np.ndarray:
        """Ranges (N, n_beams) float32 seen by each car at `states` (N, 7).

        Args:
            states: full car states; only x, y and psi are used.
            active: (N,) which cars are obstacles (default: all). Inactive cars are not seen by others.
            rng: source of the Gaussian range noise (std `noise_std`); None means no noise.
        """
        ranges = self.distances(states, active)
        if rng is None or self.noise_std == 0.0:
            return ranges.astype(np.float32)
        out = np.empty(ranges.shape, dtype=np.float32)
        _add_noise(ranges, rng.standard_normal(ranges.shape), self.noise_std, self.max_range, out)
        return out


# --- kernels ------------------------------------------------------------------------------------------


@njit(cache=True)
def _angle(y, x):
    """atan2(y, x) to within 2e-6 rad: an odd polynomial in min/max of |x|, |y| plus octant folding."""
    ax = abs(x)
    ay = abs(y)
    hi = max(ax, ay)
    if hi == 0.0:
        return 0.0
    a = min(ax, ay) / hi
    q = a * a
    r = a * (0.99997983 + q * (-0.33265542 + q * (0.19366989 + q * (-0.11664998 + q * (0.05282219 - q * 0.01176997)))))
    if ay > ax:
        r = 0.5 * math.pi - r
    if x < 0.0:
        r = math.pi - r
    if y < 0.0:
        r = -r
    return r


@njit(cache=True)
def _fill(ax, ay, bx, by, k0, k1, cos_b, sin_b, row):
    """Exact ray-segment distances for beams k0..k1 (inclusive) against segment a-b in the sensor frame."""
    ex = bx - ax
    ey = by - ay
    a_cross_e = ax * ey - ay * ex
    for k in range(k0, k1 + 1):
        dx = cos_b[k]
        dy = sin_b[k]
        denom = dx * ey - dy * ex
        if denom == 0.0:
            continue
        r = a_cross_e / denom
        if r < 0.0 or r >= row[k]:
            continue
        t = (ax * dy - ay * dx) / denom
        if 0.0 <= t <= 1.0:
            row[k] = r


@njit(cache=True)
def _arc_start(phi, start):
    """Angle from the first beam (at `start`) counter-clockwise to `phi`, in [0, 2 pi), less the slack."""
    u = phi - start - _ANGLE_SLACK
    while u < 0.0:
        u += _TWO_PI
    while u >= _TWO_PI:
        u -= _TWO_PI
    return u


@njit(cache=True)
def _window(u, width, turn, inv_step, n):
    """Beams k whose angle past the first beam, k * step, lies in [u + 2 pi turn, u + 2 pi turn + width]:
    returns the inclusive index range (k0, k1), empty when k0 > k1."""
    lo = u + turn * _TWO_PI
    hi = lo + width
    if hi < 0.0 or lo * inv_step > n - 1:
        return 1, 0
    k0 = max(int(math.ceil(lo * inv_step)), 0)
    k1 = min(int(math.floor(hi * inv_step)), n - 1)
    return k0, k1


@njit(cache=True)
def _splat(ax, ay, phi_a, bx, by, phi_b, start, inv_step, cos_b, sin_b, row):
    """Angular z-buffer update: the beams that segment a-b (sensor frame, polar angles phi_a, phi_b of its
    ends) spans get their exact distance."""
    n = row.shape[0]
    span = phi_b - phi_a
    if span > math.pi:
        span -= _TWO_PI
    elif span < -math.pi:
        span += _TWO_PI
    low = phi_a
    if span < 0.0:
        low = phi_b
        span = -span
    if span > math.pi - 1e-6:  # the sensor lies (nearly) on the segment's line: test every beam
        _fill(ax, ay, bx, by, 0, n - 1, cos_b, sin_b, row)
        return
    # The segment covers the angles [u, u + span] past the first beam, modulo 2 pi: turns -1, 0 and 1
    # catch the wrap-around (beams span at most 2 pi); the slack absorbs the error of `_angle`.
    u = _arc_start(low, start)
    width = span + 2.0 * _ANGLE_SLACK
    for turn in range(-1, 2):
        k0, k1 = _window(u, width, turn, inv_step, n)
        if k0 <= k1:
            _fill(ax, ay, bx, by, k0, k1, cos_b, sin_b, row)


@njit(cache=True)
def _occluded(phi, half_angle, near, start, inv_step, row):
    """Whether every beam within `half_angle` of direction `phi` already reports a range <= `near`."""
    n = row.shape[0]
    u = _arc_start(phi - half_angle, start)
    width = 2.0 * (half_angle + _ANGLE_SLACK)
    for turn in range(-1, 2):
        k0, k1 = _window(u, width, turn, inv_step, n)
        for k in range(k0, k1 + 1):
            if row[k] > near:
                return False
    return True


@njit(cache=True)
def _scan_car(i, states, active, segments, chained, cell_start, cell_order, grid_shape, cos_b, sin_b, params, row):
    """One car's scan into `row` (n_beams,)."""
    mount, half_length, half_width, gx0, gy0, cell, half_seg, max_range, start, inv_step = params[:10]
    nx = grid_shape[0]
    ny = grid_shape[1]
    n = row.shape[0]
    for k in range(n):
        row[k] = max_range
    c = math.cos(states[i, PSI])
    s = math.sin(states[i, PSI])
    px = states[i, X] + mount * c
    py = states[i, Y] + mount * s

    # Walls. Cells are visited from near to far (`cell_order` holds offsets sorted by distance), so that
    # near walls fill the z-buffer first and a far cell whose whole angular extent is already closer is
    # skipped without looking at its segments. A segment is filed by its midpoint: it lies within
    # `half_seg` of its cell.
    reach = max_range + half_seg
    reach2 = reach * reach
    cell_radius = 0.5 * math.sqrt(2.0) * cell + half_seg  # a cell's segments lie within this of its centre
    cx = int(math.floor((px - gx0) / cell))
    cy = int(math.floor((py - gy0) / cell))
    for q in range(cell_order.shape[0]):
        ix = cx + cell_order[q, 0]
        iy = cy + cell_order[q, 1]
        if ix < 0 or iy < 0 or ix >= nx or iy >= ny:
            continue
        cid = iy * nx + ix
        j0 = cell_start[cid]
        j1 = cell_start[cid + 1]
        if j0 == j1:
            continue
        x_lo = gx0 + ix * cell
        y_lo = gy0 + iy * cell
        qx = max(x_lo - px, px - x_lo - cell, 0.0)
        qy = max(y_lo - py, py - y_lo - cell, 0.0)
        gap2 = qx * qx + qy * qy
        if gap2 > reach2:
            continue
        ox = x_lo + 0.5 * cell - px
        oy = y_lo + 0.5 * cell - py
        dist_c = math.sqrt(ox * ox + oy * oy)
        if dist_c > cell_radius:
            near = max(math.sqrt(gap2) - half_seg, dist_c - cell_radius)
            phi_c = _angle(c * oy - s * ox, c * ox + s * oy)
            if _occluded(phi_c, math.asin(cell_radius / dist_c), near, start, inv_step, row):
                continue
        have_prev = False  # the previous segment's end in the sensor frame, with its angle
        bx = by = phi_b = 0.0
        for j in range(j0, j1):
            wx = segments[j, 0] - px
            wy = segments[j, 1] - py
            vx = segments[j, 2] - px
            vy = segments[j, 3] - py
            mx = 0.5 * (wx + vx)
            my = 0.5 * (wy + vy)
            if mx * mx + my * my > reach2:
                have_prev = False
                continue
            # into the sensor frame (x along the heading); a chained segment starts where the last ended
            if have_prev and chained[j]:
                ax, ay, phi_a = bx, by, phi_b
            else:
                ax = c * wx + s * wy
                ay = c * wy - s * wx
                phi_a = _angle(ay, ax)
            bx = c * vx + s * vy
            by = c * vy - s * vx
            phi_b = _angle(by, bx)
            have_prev = True
            _splat(ax, ay, phi_a, bx, by, phi_b, start, inv_step, cos_b, sin_b, row)

    # other active cars: the four edges of their body boxes
    car_reach = max_range + math.sqrt(half_length * half_length + half_width * half_width)
    for m in range(states.shape[0]):
        if m == i or not active[m]:
            continue
        ox = states[m, X] - px
        oy = states[m, Y] - py
        if ox * ox + oy * oy > car_reach * car_reach:
            continue
        cm = math.cos(states[m, PSI])
        sm = math.sin(states[m, PSI])
        # corners relative to the sensor in the world frame, then rotated into the sensor frame
        fx = half_length * cm
        fy = half_length * sm
        lx = -half_width * sm
        ly = half_width * cm
        xs = (ox + fx + lx, ox - fx + lx, ox - fx - lx, ox + fx - lx)
        ys = (oy + fy + ly, oy - fy + ly, oy - fy - ly, oy + fy - ly)
        ax = c * xs[3] + s * ys[3]
        ay = c * ys[3] - s * xs[3]
        phi_a = _angle(ay, ax)
        for e in range(4):
            bx = c * xs[e] + s * ys[e]
            by = c * ys[e] - s * xs[e]
            phi_b = _angle(by, bx)
            _splat(ax, ay, phi_a, bx, by, phi_b, start, inv_step, cos_b, sin_b, row)
            ax, ay, phi_a = bx, by, phi_b


@njit(cache=True)
def _add_noise(ranges, normals, std, max_range, out):
    """out = clip(ranges + std * normals, 0, max_range) as float32."""
    for i in range(ranges.shape[0]):
        for k in range(ranges.shape[1]):
            out[i, k] = min(max(ranges[i, k] + std * normals[i, k], 0.0), max_range)


@njit(cache=True)
def _poses_finite(states):
    for i in range(states.shape[0]):
        for col in (X, Y, PSI):
            if not math.isfinite(states[i, col]):
                return False
    return True


@njit(cache=True)
def _scan_serial(states, active, segments, chained, cell_start, cell_order, grid_shape, cos_b, sin_b, params, out):
    """All cars' scans into `out` (N, n_beams); False (and nothing written) if a pose is not finite."""
    if not _poses_finite(states):
        return False
    for i in range(states.shape[0]):
        _scan_car(
            i,
            states,
            active,
            segments,
            chained,
            cell_start,
            cell_order,
            grid_shape,
            cos_b,
            sin_b,
            params,
            out[i],
        )
    return True


@njit(cache=True, parallel=True)
def _scan_parallel(states, active, segments, chained, cell_start, cell_order, grid_shape, cos_b, sin_b, params, out):
    """`_scan_serial` with the cars on parallel threads."""
    if not _poses_finite(states):
        return False
    for i in prange(states.shape[0]):
        _scan_car(
            i,
            states,
            active,
            segments,
            chained,
            cell_start,
            cell_order,
            grid_shape,
            cos_b,
            sin_b,
            params,
            out[i],
        )
    return True
