"""Trajectory metrics for motion predictions: position, heading and box-overlap errors (numpy + numba).

A prediction and its ground truth are pose arrays `(N, T, C)` over N samples and a horizon of T steps, the
columns starting `[x, y, theta, ...]` (world frame, metres and radians). Per sample:

- ADE: the mean Euclidean position error over the horizon; FDE: the position error at the last step.
- IoU: the intersection over union of the car's oriented body box (`VehicleParams.length` x `width`,
  centred at x, y, heading theta) at the predicted and at the true pose, averaged over the horizon as in the
  PCMP paper. The overlap is exact: polygon clipping in a numba kernel, not sampling.
- Heading error: the mean of |theta_pred - theta_true| wrapped to [0, pi].
- Miss: FDE > `miss_threshold` (metres); the miss rate is the fraction of samples that miss.

`TrajectoryMetrics` also holds the per-step means over the samples (`error_step`, `iou_step`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from f1race_env.vehicle import DEFAULT_PARAMS, VehicleParams, wrap_angle

__all__ = [
    "TrajectoryMetrics",
    "box_corners",
    "box_iou",
    "convex_intersection_area",
    "displacement_errors",
    "heading_errors",
    "trajectory_metrics",
]

# Polygons whose consecutive edges turn by less than this (the sine of the angle) the wrong way still count
# as convex: collinear vertices and rounding in the caller's coordinates are accepted.
_CONVEX_TOLERANCE = 1e-9


# ---------------------------------------------------------------------------------------------------------
# Input checks
# ---------------------------------------------------------------------------------------------------------


def _poses(a, name: str, columns: int, finite: bool) -> np.ndarray:
    """`a` as a C-contiguous float64 (N, T, C) array with C >= columns (checked finite there if `finite`)."""
    arr = np.asarray(a)
    if arr.dtype.kind not in "fiu" or arr.dtype == np.bool_:
        raise TypeError(f"{name} must be a real-valued array, got dtype {arr.dtype}")
    if arr.ndim != 3 or arr.shape[2] < columns:
        raise ValueError(
            f"{name} must have shape (N, T, C) with C >= {columns} columns "
            f"[x, y{', theta' if columns >= 3 else ''}, ...], got {arr.shape}"
        )
    arr = np.ascontiguousarray(arr, dtype=np.float64)
    if finite:
        _check_finite(arr, name, columns)
    return arr


def _check_finite(arr: np.ndarray, name: str, columns: int) -> None:
    if not np.isfinite(arr[..., :columns]).all():
        bad = np.argwhere(~np.isfinite(arr[..., :columns]))[0]
        raise ValueError(
            f"{name} must be finite in its first {columns} columns, got {arr[tuple(bad)]!r} at "
            f"index {tuple(int(i) for i in bad)}"
        )


def _pair(pred, truth, columns: int, finite: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Both pose arrays checked (see `_poses`), with the same (N, T)."""
    p = _poses(pred, "pred", columns, finite)
    t = _poses(truth, "truth", columns, finite)
    if p.shape[:2] != t.shape[:2]:
        raise ValueError(
            f"pred and truth shapes differ: pred {p.shape}, truth {t.shape}; expected the same "
            f"(N, T) = {t.shape[:2]} (the column counts may differ)"
        )
    return p, t


def _positive(value, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise TypeError(f"{name} must be a real number, got {value!r}")
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return float(value)


def _polygons(a, name: str) -> np.ndarray:
    """`a` as a C-contiguous float64 (N, k, 2) array of finite, convex polygons (k >= 3, either orientation)."""
    arr = np.asarray(a)
    if arr.dtype.kind not in "fiu" or arr.dtype == np.bool_:
        raise TypeError(f"{name} must be a real-valued array, got dtype {arr.dtype}")
    if arr.ndim != 3 or arr.shape[1] < 3 or arr.shape[2] != 2:
        raise ValueError(f"{name} must have shape (N, k, 2) with k >= 3 vertices, got {arr.shape}")
    arr = np.ascontiguousarray(arr, dtype=np.float64)
    if not np.isfinite(arr).all():
        raise ValueError(
            f"{name} must be finite, got a non-finite vertex in polygon {int(np.argwhere(~np.isfinite(arr))[0, 0])}"
        )
    edges = np.roll(arr, -1, axis=1) - arr
    nxt = np.roll(edges, -1, axis=1)
    cross = edges[..., 0] * nxt[..., 1] - edges[..., 1] * nxt[..., 0]
    scale = np.hypot(edges[..., 0], edges[..., 1]) * np.hypot(nxt[..., 0], nxt[..., 1])
    turn = np.divide(cross, scale, out=np.zeros_like(cross), where=scale > 0.0)  # sine of each turn
    convex = (turn >= -_CONVEX_TOLERANCE).all(axis=1) | (turn <= _CONVEX_TOLERANCE).all(axis=1)
    if not convex.all():
        i = int(np.argmin(convex))
        raise ValueError(
            f"{name} must hold convex polygons with their vertices in order (CCW or CW); polygon "
            f"{i} turns both ways: {arr[i].tolist()}"
        )
    return arr


# ---------------------------------------------------------------------------------------------------------
# Position and heading errors
# ---------------------------------------------------------------------------------------------------------


def displacement_errors(pred, truth) -> np.ndarray:
    """Euclidean position error `(N, T)` between pred and truth poses `(N, T, >=2)` ([x, y, ...])."""
    return _displacement(*_pair(pred, truth, 2))


def _displacement(p: np.ndarray, t: np.ndarray) -> np.ndarray:
    return np.hypot(p[..., 0] - t[..., 0], p[..., 1] - t[..., 1])


def heading_errors(pred, truth) -> np.ndarray:
    """Absolute heading error `(N, T)`, |theta_pred - theta_true| wrapped to [0, pi]; poses `(N, T, >=3)`."""
    return _heading(*_pair(pred, truth, 3))


def _heading(p: np.ndarray, t: np.ndarray) -> np.ndarray:
    return np.abs(wrap_angle(p[..., 2] - t[..., 2]))


# ---------------------------------------------------------------------------------------------------------
# Oriented boxes and exact polygon intersection
# ---------------------------------------------------------------------------------------------------------


def box_corners(poses, length: float, width: float) -> np.ndarray:
    """Corners `(..., 4, 2)`, counter-clockwise from the rear right, of `length` x `width` boxes centred at
    x, y with heading theta; poses `(..., >=3)` ([x, y, theta, ...])."""
    arr = np.asarray(poses, dtype=np.float64)
    if arr.ndim < 1 or arr.shape[-1] < 3:
        raise ValueError(f"poses must have shape (..., C) with C >= 3 columns [x, y, theta, ...], got {arr.shape}")
    _check_finite(arr, "poses", 3)
    hl, hw = 0.5 * _positive(length, "length"), 0.5 * _positive(width, "width")
    body = np.array([[-hl, -hw], [hl, -hw], [hl, hw], [-hl, hw]])
    c, s = np.cos(arr[..., 2])[..., None], np.sin(arr[..., 2])[..., None]
    x = arr[..., 0, None] + c * body[:, 0] - s * body[:, 1]
    y = arr[..., 1, None] + s * body[:, 0] + c * body[:, 1]
    return np.stack([x, y], axis=-1)


@njit(cache=True)
def _shoelace(xs, ys, n):
    """Signed area of the polygon (xs[:n], ys[:n]), positive when counter-clockwise."""
    if n < 3:
        return 0.0
    twice = 0.0
    px, py = xs[n - 1], ys[n - 1]
    for i in range(n):
        twice += px * ys[i] - py * xs[i]
        px, py = xs[i], ys[i]
    return 0.5 * twice


@njit(cache=True)
def _clip_line(ux, uy, n, ax, ay, ex, ey, vx, vy):
    """Sutherland-Hodgman step: the part of polygon (ux[:n], uy[:n]) left of (or on) the directed line through
    (ax, ay) along (ex, ey), into (vx, vy); returns its vertex count."""
    m = 0
    px, py = ux[n - 1], uy[n - 1]
    ps = ex * (py - ay) - ey * (px - ax)
    for i in range(n):
        cx, cy = ux[i], uy[i]
        cs = ex * (cy - ay) - ey * (cx - ax)
        if (cs >= 0.0) != (ps >= 0.0):  # the edge crosses the line: ps - cs is nonzero and has the sign of ps
            t = ps / (ps - cs)
            vx[m] = px + t * (cx - px)
            vy[m] = py + t * (cy - py)
            m += 1
        if cs >= 0.0:
            vx[m] = cx
            vy[m] = cy
            m += 1
        px, py, ps = cx, cy, cs
    return m


@njit(cache=True)
def _convex_area_kernel(p, q, out):
    """Exact intersection area of convex polygons p[i] (k, 2) and q[i] (m, 2), either orientation, into out."""
    k, m = p.shape[1], q.shape[1]
    size = k + m + 1  # clipping a convex polygon by a half-plane adds at most one vertex
    ux, uy = np.empty(size), np.empty(size)
    vx, vy = np.empty(size), np.empty(size)
    qx, qy = np.empty(m), np.empty(m)
    for i in range(p.shape[0]):
        # Work relative to q's first vertex (precision far from the origin), with q counter-clockwise.
        ox, oy = q[i, 0, 0], q[i, 0, 1]
        for j in range(m):
            qx[j] = q[i, j, 0] - ox
            qy[j] = q[i, j, 1] - oy
        for j in range(k):
            ux[j] = p[i, j, 0] - ox
            uy[j] = p[i, j, 1] - oy
        area_q = _shoelace(qx, qy, m)
        if area_q == 0.0 or _shoelace(ux, uy, k) == 0.0:
            out[i] = 0.0
            continue
        if area_q < 0.0:  # clockwise: reverse in place
            for j in range(m // 2):
                qx[j], qx[m - 1 - j] = qx[m - 1 - j], qx[j]
                qy[j], qy[m - 1 - j] = qy[m - 1 - j], qy[j]
        n = k
        for j in range(m):
            j1 = j + 1 if j + 1 < m else 0
            n = _clip_line(ux, uy, n, qx[j], qy[j], qx[j1] - qx[j], qy[j1] - qy[j], vx, vy)
            if n == 0:
                break
            ux, vx = vx, ux
            uy, vy = vy, uy
        out[i] = abs(_shoelace(ux, uy, n)) if n >= 3 else 0.0


def convex_intersection_area(p, q) -> np.ndarray:
    """Exact area `(N,)` of the intersection of convex polygons p `(N, k, 2)` and q `(N, m, 2)`.

    Vertices in order, counter-clockwise or clockwise (each polygon may have either); collinear vertices are
    allowed. Sutherland-Hodgman clipping of p by each edge of q, in a numba kernel.
    """
    pa, qa = _polygons(p, "p"), _polygons(q, "q")
    if pa.shape[0] != qa.shape[0]:
        raise ValueError(f"p and q must hold the same number N of polygons, got p {pa.shape} and q {qa.shape}")
    out = np.empty(pa.shape[0])
    _convex_area_kernel(pa, qa, out)
    return out


@njit(cache=True, inline="always")
def _clip_axis(us, vs, src, n, s, h):
    """Clip the polygon in row `src` of the scratch buffers to its part with s * u <= h (s = +-1, h >= 0),
    writing row 1 - src; returns the vertex count. `us` holds the clipped coordinate and `vs` the other, so a
    bound on x is `_clip_axis(xs, ys, ...)` and a bound on y is `_clip_axis(ys, xs, ...)`."""
    dst = 1 - src
    m = 0
    bound = s * h
    pu, pv = us[src, n - 1], vs[src, n - 1]
    p_in = s * pu <= h
    for i in range(n):
        cu, cv = us[src, i], vs[src, i]
        c_in = s * cu <= h
        if c_in != p_in:  # one end strictly outside: cu != pu
            us[dst, m] = bound
            vs[dst, m] = pv + (bound - pu) / (cu - pu) * (cv - pv)
            m += 1
        if c_in:
            us[dst, m] = cu
            vs[dst, m] = cv
            m += 1
        pu, pv, p_in = cu, cv, c_in
    return m


@njit(cache=True)
def _box_iou_kernel(pred, truth, hl, hw, out):
    """IoU of the 2hl x 2hw boxes at pred[i, t] and truth[i, t] (x, y, theta) into out (N, T).

    The predicted box is moved into the frame of the true one, where the true box is [-hl, hl] x [-hw, hw],
    and clipped by the sides it crosses. Returns False (out incomplete) at the first pose that is not finite.
    """
    n_samples, horizon = out.shape
    reach2 = 4.0 * (hl * hl + hw * hw)  # centres farther apart than a diagonal: no overlap
    box_area = 4.0 * hl * hw
    # Two rows of scratch (source and destination of a clip); a quadrilateral clipped by four half-planes
    # has at most 8 vertices.
    xs, ys = np.empty((2, 8)), np.empty((2, 8))
    for i in range(n_samples):
        for t in range(horizon):
            xa, ya, ta = truth[i, t, 0], truth[i, t, 1], truth[i, t, 2]
            xb, yb, tb = pred[i, t, 0], pred[i, t, 1], pred[i, t, 2]
            if not (
                math.isfinite(xa)
                and math.isfinite(ya)
                and math.isfinite(ta)
                and math.isfinite(xb)
                and math.isfinite(yb)
                and math.isfinite(tb)
            ):
                return False
            dx, dy = xb - xa, yb - ya
            if dx * dx + dy * dy >= reach2:
                out[i, t] = 0.0
                continue
            ca, sa = math.cos(ta), math.sin(ta)
            phi = tb - ta
            c, s = math.cos(phi), math.sin(phi)
            # Centre of the predicted box in the true box's frame, its half-axes there and the half-extents of
            # its bounding box.
            cx, cy = ca * dx + sa * dy, ca * dy - sa * dx
            lx, ly = c * hl, s * hl
            wx, wy = -s * hw, c * hw
            ex, ey = abs(lx) + abs(wx), abs(ly) + abs(wy)
            if cx - ex >= hl or cx + ex <= -hl or cy - ey >= hw or cy + ey <= -hw:
                out[i, t] = 0.0  # separated along a side of the true box
                continue
            xs[0, 0], ys[0, 0] = cx - lx - wx, cy - ly - wy
            xs[0, 1], ys[0, 1] = cx + lx - wx, cy + ly - wy
            xs[0, 2], ys[0, 2] = cx + lx + wx, cy + ly + wy
            xs[0, 3], ys[0, 3] = cx - lx + wx, cy - ly + wy
            # Clip by the sides that the predicted box crosses.
            n, row = 4, 0
            if cx + ex > hl:
                n = _clip_axis(xs, ys, row, n, 1.0, hl)
                row = 1 - row
            if n > 0 and cx - ex < -hl:
                n = _clip_axis(xs, ys, row, n, -1.0, hl)
                row = 1 - row
            if n > 0 and cy + ey > hw:
                n = _clip_axis(ys, xs, row, n, 1.0, hw)
                row = 1 - row
            if n > 0 and cy - ey < -hw:
                n = _clip_axis(ys, xs, row, n, -1.0, hw)
                row = 1 - row
            if n < 3:
                out[i, t] = 0.0
                continue
            twice = 0.0
            px, py = xs[row, n - 1], ys[row, n - 1]
            for j in range(n):
                twice += px * ys[row, j] - py * xs[row, j]
                px, py = xs[row, j], ys[row, j]
            inter = 0.5 * abs(twice)
            out[i, t] = inter / (2.0 * box_area - inter)
    return True


def box_iou(pred, truth, length: float = DEFAULT_PARAMS.length, width: float = DEFAULT_PARAMS.width) -> np.ndarray:
    """IoU `(N, T)` of the `length` x `width` body boxes at the predicted and the true poses `(N, T, >=3)`
    ([x, y, theta, ...]); exact, 1 for identical poses and 0 for disjoint or merely touching boxes."""
    p, t = _pair(pred, truth, 3, finite=False)  # the kernel checks finiteness on the way
    return _iou(p, t, _positive(length, "length"), _positive(width, "width"))


def _iou(p: np.ndarray, t: np.ndarray, length: float, width: float) -> np.ndarray:
    out = np.empty(p.shape[:2])
    if not _box_iou_kernel(p, t, 0.5 * length, 0.5 * width, out):
        _check_finite(p, "pred", 3)
        _check_finite(t, "truth", 3)
    return out


# ---------------------------------------------------------------------------------------------------------
# All metrics of a batch of predictions
# ---------------------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class TrajectoryMetrics:
    """Metrics of N predictions over a horizon of T steps: per-sample arrays and per-step means.

    `ade`, `fde` in metres, `iou` in [0, 1] (averaged over the horizon), `heading` in radians (mean absolute
    error), `miss` where fde > `miss_threshold`; `error_step` and `iou_step` are the means over the samples
    at each horizon step. The arrays are read-only.
    """

    ade: np.ndarray
    fde: np.ndarray
    iou: np.ndarray
    heading: np.ndarray
    miss: np.ndarray
    error_step: np.ndarray
    iou_step: np.ndarray
    miss_threshold: float

    def summary(self) -> dict[str, float]:
        """Means over the samples: ADE, FDE, IoU, heading error and the miss rate."""
        return {
            "ade": float(self.ade.mean()),
            "fde": float(self.fde.mean()),
            "iou": float(self.iou.mean()),
            "heading": float(self.heading.mean()),
            "miss_rate": float(self.miss.mean()),
        }


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.flags.writeable = False
    return a


def trajectory_metrics(
    pred, truth, vehicle: VehicleParams = DEFAULT_PARAMS, miss_threshold: float = 1.0
) -> TrajectoryMetrics:
    """All metrics of predictions `pred` against `truth`, both `(N, T, >=3)` poses [x, y, theta, ...] with
    N >= 1 and T >= 1; the boxes have the size of `vehicle`, a miss is fde > `miss_threshold` (m)."""
    if not isinstance(vehicle, VehicleParams):
        raise TypeError(f"vehicle must be a VehicleParams, got {type(vehicle).__name__}")
    threshold = _positive(miss_threshold, "miss_threshold")
    p, t = _pair(pred, truth, 3, finite=False)
    if p.shape[0] < 1 or p.shape[1] < 1:
        raise ValueError(f"pred and truth must hold at least one sample and one step, got shape (N, T) = {p.shape[:2]}")
    iou = _iou(p, t, vehicle.length, vehicle.width)  # first, as it checks that the poses are finite
    errors = _displacement(p, t)
    heading = _heading(p, t)
    fde = errors[:, -1]
    return TrajectoryMetrics(
        ade=_frozen(errors.mean(axis=1)),
        fde=_frozen(fde),
        iou=_frozen(iou.mean(axis=1)),
        heading=_frozen(heading.mean(axis=1)),
        miss=_frozen(fde > threshold),
        error_step=_frozen(errors.mean(axis=0)),
        iou_step=_frozen(iou.mean(axis=0)),
        miss_threshold=threshold,
    )
