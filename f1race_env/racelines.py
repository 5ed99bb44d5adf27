"""Race lines: closed lines to drive along a track, each with a speed profile.

Four standard kinds, as in the PCMP paper's data: the track centerline, lines offset 0.5 m to the left and
right of it, and a minimum-curvature race line. Every line is a `ClosedPath` (arc-length spline with a dense
grid) plus a speed profile on that grid; drivers scale the profile by a speed factor (0.75, 0.85, 1.0).

Lateral offsets `d` follow the track convention: positive to the LEFT of the direction of travel. A line's
corridor is `-(width_right - w_car/2 - margin) <= d <= width_left - w_car/2 - margin`, further narrowed on
the inside of tight bends so that offset curves stay regular (`|kappa_center * d| <= 0.8`).

Speed profile: `v = sqrt(a_lat / |kappa|)` capped at `v_max`, then a forward pass (acceleration) and a
backward pass (braking), each limited by a friction ellipse that shares the tyre budget with the lateral
acceleration in use, run cyclically so that the loop closes.

Defaults, chosen so that the scripted drivers (pure pursuit, Stanley) hold every standard line at speed
factors up to 1.0 on the built-in and generated tracks: lateral 0.6 mu g (6.2 m/s^2), acceleration and
braking 0.5 mu g (5.1 m/s^2; below a_max and below the a_max v_switch / v limit at 8 m/s), cap 8 m/s, and
a 0.2 m clearance between the car body and the edge. Measured on 4 built-in and 8 generated tracks, the
drivers' tracking errors reach about 0.16 m on the race line and 0.27 m on the offset lines at factor 1.0;
with a 0.1 m clearance the body came within 2 cm of the edge, with 0.2 m it keeps at least 0.11 m.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numba import njit
from scipy import sparse
from scipy.ndimage import maximum_filter1d, minimum_filter1d, uniform_filter1d
from scipy.sparse.linalg import splu

from f1race_env.io import read_raceline_csv, write_raceline_csv
from f1race_env.path import ClosedPath, polyline_self_intersection, repeats_first_point
from f1race_env.track import Track
from f1race_env.validation import check_int
from f1race_env.vehicle import GRAVITY, VehicleParams

RACELINE_KINDS = ("center", "left", "right", "race")

#: Speed cap of the profiles (m/s): the F1TENTH race-line collection caps its profiles at 8 m/s.
PROFILE_V_MAX = 8.0
#: Fractions of the friction limit mu * g (10.3 m/s^2 for the F1TENTH car) used by the default profile:
#: a reserve for the drivers' tracking errors, speed-tracking lag and the tyres' slip at high lateral load.
PROFILE_LATERAL_FACTOR = 0.6
PROFILE_BRAKE_FACTOR = 0.5
PROFILE_ACCEL_FACTOR = 0.5
#: Lateral distance of the "left" and "right" standard lines from the centerline (m), as in the paper's data.
DEFAULT_OFFSET = 0.5
#: Clearance (m) kept between the car body and the track edge on the planned line (room for tracking error).
DEFAULT_MARGIN = 0.2
#: Largest |kappa_center * d| allowed on the inside of a bend (1 would fold the offset curve).
MAX_CURVATURE_OFFSET = 0.8
#: Half-length (m) of the transition over which an offset line eases into a narrowed corridor.
OFFSET_TRANSITION = 2.0
#: Spacing (m) of the centerline samples the minimum-curvature optimisation shifts.
MIN_CURVATURE_STEP = 0.5


def _vehicle(vehicle: VehicleParams | None) -> VehicleParams:
    return VehicleParams() if vehicle is None else vehicle


def profile_limits(vehicle: VehicleParams | None = None) -> dict[str, float]:
    """Default `velocity_profile` limits for a vehicle: fractions of mu * g, capped by a_max and v_max."""
    veh = _vehicle(vehicle)
    grip = veh.mu * GRAVITY
    return {
        "a_lat_max": PROFILE_LATERAL_FACTOR * grip,
        "a_accel_max": min(veh.a_max, PROFILE_ACCEL_FACTOR * grip),
        "a_brake_max": min(veh.a_max, PROFILE_BRAKE_FACTOR * grip),
        "v_max": min(veh.v_max, PROFILE_V_MAX),
    }


# --- speed profile ------------------------------------------------------------------------------------


@njit(cache=True)
def _accel_limited(v, kappa_abs, ds, a_lat, a_long, start, direction):
    """In place: cap v so that v^2 grows by at most 2 a ds per step along `direction` (+1 / -1).

    The longitudinal budget at a sample is a_long * sqrt(1 - (v^2 |kappa| / a_lat)^2) (friction ellipse).
    Runs two laps from `start` so the wrap-around is consistent.
    """
    n = v.shape[0]
    for k in range(2 * n):
        i = (start + direction * k) % n
        j = (i + direction) % n
        use = v[i] * v[i] * kappa_abs[i] / a_lat
        budget = a_long * np.sqrt(max(0.0, 1.0 - use * use))
        reach = np.sqrt(v[i] * v[i] + 2.0 * budget * ds)
        if reach < v[j]:
            v[j] = reach


def velocity_profile(
    path: ClosedPath,
    a_lat_max: float,
    a_accel_max: float,
    a_brake_max: float,
    v_max: float = PROFILE_V_MAX,
) -> np.ndarray:
    """Speed (m/s) at `path.s_grid` within lateral, acceleration and braking limits (all m/s^2, > 0).

    The curvature cap sqrt(a_lat_max / |kappa|) is limited by forward (acceleration) and backward (braking)
    passes under a friction ellipse. The passes start at the slowest point of the cap, where the profile
    equals the cap, so the loop closes exactly.
    """
    for label, value in (
        ("a_lat_max", a_lat_max),
        ("a_accel_max", a_accel_max),
        ("a_brake_max", a_brake_max),
        ("v_max", v_max),
    ):
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"{label} must be finite and > 0, got {value!r}")
    kappa_abs = np.abs(np.asarray(path.curvature_grid, dtype=np.float64))
    v = np.sqrt(a_lat_max / np.maximum(kappa_abs, a_lat_max / v_max**2))  # = min(v_max, sqrt(a / |kappa|))
    start = int(np.argmin(v))
    _accel_limited(v, kappa_abs, path.ds, a_lat_max, a_accel_max, start, 1)
    _accel_limited(v, kappa_abs, path.ds, a_lat_max, a_brake_max, start, -1)
    return v


# --- the line object ----------------------------------------------------------------------------------


@dataclass(eq=False)
class RaceLine:
    """A closed line to drive along a track, with a speed profile (speed factor 1).

    Attributes:
        name: "center", "left", "right", "race", or a custom name.
        track: the track the line lies on.
        path: the line itself (arc length `s` of the line, dense grid `path.s_grid`).
        speed_grid: (K,) profile speed in m/s at `path.s_grid`.
        offset_grid: (K,) lateral offset d of the line from the track centerline at `path.s_grid`
            (computed from the geometry when not given).
    """

    name: str
    track: Track
    path: ClosedPath
    speed_grid: np.ndarray
    offset_grid: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        self.speed_grid = np.asarray(self.speed_grid, dtype=np.float64)
        if self.speed_grid.shape != self.path.s_grid.shape:
            raise ValueError(
                f"speed_grid must have the path grid's shape {self.path.s_grid.shape}, got {self.speed_grid.shape}"
            )
        if not np.all(np.isfinite(self.speed_grid) & (self.speed_grid > 0)):
            raise ValueError("speed_grid must be finite and > 0")
        if self.offset_grid is None:
            self.offset_grid = self.track.to_frenet(self.path.xy_grid)[1]
        self.offset_grid = np.asarray(self.offset_grid, dtype=np.float64)

    def __repr__(self) -> str:
        return (
            f"RaceLine({self.name!r}, track={self.track.name!r}, length={self.length:.1f} m, "
            f"lap {self.lap_time():.2f} s)"
        )

    @property
    def length(self) -> float:
        """Length of the line in metres."""
        return self.path.length

    def speed(self, s: np.ndarray | float) -> np.ndarray:
        """Profile speed (m/s) at arc length s of the line (linear between grid samples, periodic)."""
        knots = np.append(self.path.s_grid, self.path.length)
        return np.interp(
            self.path.wrap_s(np.asarray(s, dtype=np.float64)),
            knots,
            np.append(self.speed_grid, self.speed_grid[0]),
        )

    def lap_time(self, speed_factor: float = 1.0) -> float:
        """Time (s) of one lap at `speed_factor` times the profile: sum of ds / mean speed per grid step.

        Exact for the profile's piecewise constant accelerations (v^2 linear in s on each step).
        """
        if not speed_factor > 0:
            raise ValueError(f"speed_factor must be > 0, got {speed_factor!r}")
        v = self.speed_grid
        return float(np.sum(2.0 * self.path.ds / (v + np.roll(v, -1))) / speed_factor)

    def acceleration_grid(self) -> np.ndarray:
        """(K,) longitudinal acceleration v dv/ds of the profile on each grid step (m/s^2)."""
        v2 = self.speed_grid**2
        return (np.roll(v2, -1) - v2) / (2.0 * self.path.ds)

    def to_csv(self, path: str | Path) -> None:
        """Write the line in the F1TENTH race-line format (s; x; y; psi; kappa; vx; ax) at the dense grid."""
        p = self.path
        write_raceline_csv(
            path,
            p.s_grid,
            p.xy_grid[:, 0],
            p.xy_grid[:, 1],
            p.heading_grid,
            p.curvature_grid,
            self.speed_grid,
            self.acceleration_grid(),
            lap_length=p.length,
        )


# --- corridor and line construction -------------------------------------------------------------------


def lateral_bounds(
    track: Track, s: np.ndarray, vehicle: VehicleParams | None = None, margin: float = DEFAULT_MARGIN
) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) bounds on the lateral offset d at centerline arc lengths s for the car's centre.

    The car body (half width `vehicle.width / 2`) keeps `margin` from both edges, and on the inside of a
    bend |kappa_center * d| <= MAX_CURVATURE_OFFSET. Where the track is narrower than the car plus margins
    the corridor collapses onto the centerline (lower = upper = 0).
    """
    veh = _vehicle(vehicle)
    if not margin >= 0:
        raise ValueError(f"margin must be >= 0, got {margin!r}")
    s = np.asarray(s, dtype=np.float64)
    clearance = 0.5 * veh.width + margin
    upper = np.maximum(track.width_left(s) - clearance, 0.0)
    lower = np.minimum(clearance - track.width_right(s), 0.0)
    kappa = track.curvature(s)
    inside = MAX_CURVATURE_OFFSET / np.maximum(np.abs(kappa), 1e-9)
    upper = np.where(kappa > 0, np.minimum(upper, inside), upper)
    lower = np.where(kappa < 0, np.maximum(lower, -inside), lower)
    return lower, upper


def _eroded_bounds(
    track: Track, s: np.ndarray, vehicle: VehicleParams | None, margin: float, reach: float
) -> tuple[np.ndarray, np.ndarray]:
    """`lateral_bounds` at s, each the tightest within +-`reach` metres (on the centerline's dense grid).

    A line through samples spaced `reach` apart then also respects the corridor between them where the
    track narrows abruptly.
    """
    lower, upper = lateral_bounds(track, track.s_grid, vehicle, margin)
    size = 2 * int(np.ceil(reach / track.ds)) + 1
    lower = maximum_filter1d(lower, size=size, mode="wrap")
    upper = minimum_filter1d(upper, size=size, mode="wrap")
    knots = np.append(track.s_grid, track.length)
    s = track.wrap_s(s)
    return np.interp(s, knots, np.append(lower, lower[0])), np.interp(s, knots, np.append(upper, upper[0]))


def _line_from_points(
    name: str, track: Track, points: np.ndarray, vehicle: VehicleParams | None, profile_kw: dict
) -> RaceLine:
    crossing = polyline_self_intersection(points)
    if crossing is not None:
        raise ValueError(
            f"race line {name!r} on track {track.name!r} intersects itself (segments {crossing[0]} and "
            f"{crossing[1]}); use a smaller offset or a larger margin"
        )
    path = ClosedPath(points, resolution=track.ds)
    limits = {**profile_limits(vehicle), **profile_kw}
    return RaceLine(name, track, path, velocity_profile(path, **limits))


def _resample_step(track: Track, step: float) -> np.ndarray:
    """Centerline arc lengths spaced about `step` metres apart, starting at s = 0."""
    if not step > 0:
        raise ValueError(f"step must be > 0, got {step!r}")
    n = max(16, int(round(track.length / step)))
    return np.arange(n) * (track.length / n)


def centerline(track: Track, vehicle: VehicleParams | None = None, **profile_kw: float) -> RaceLine:
    """The track centerline as a race line; `profile_kw` overrides `velocity_profile` limits."""
    limits = {**profile_limits(vehicle), **profile_kw}
    return RaceLine("center", track, track, velocity_profile(track, **limits), np.zeros_like(track.s_grid))


def offset_line(
    track: Track,
    offset: float,
    name: str | None = None,
    vehicle: VehicleParams | None = None,
    margin: float = DEFAULT_MARGIN,
    **profile_kw: float,
) -> RaceLine:
    """A line at constant lateral `offset` (m, > 0 left) from the centerline, eased into the corridor.

    Where the offset does not fit (`lateral_bounds`), the line is pulled in: the excess beyond the bound is
    widened by a running maximum over +-OFFSET_TRANSITION and then smoothed by a kernel of the same reach,
    which keeps it above the excess (so the line stays inside) while making the transitions smooth. Far
    (> 2 OFFSET_TRANSITION) from any pinch the line lies exactly at `offset`.
    """
    if not np.isfinite(offset):
        raise ValueError(f"offset must be finite, got {offset!r}")
    s = track.s_grid
    lower, upper = lateral_bounds(track, s, vehicle, margin)
    half = max(1, int(round(0.5 * OFFSET_TRANSITION / track.ds)))

    def eased(excess: np.ndarray) -> np.ndarray:
        if not np.any(excess > 0):
            return excess
        wide = maximum_filter1d(excess, size=4 * half + 1, mode="wrap")
        once = uniform_filter1d(wide, size=2 * half + 1, mode="wrap")
        return uniform_filter1d(once, size=2 * half + 1, mode="wrap")

    d = offset - eased(np.maximum(offset - upper, 0.0)) + eased(np.maximum(lower - offset, 0.0))
    d = np.clip(d, lower, upper)  # guards round-off only: the easing already respects the bounds
    stride = max(1, int(round(0.25 / track.ds)))
    keep = np.arange(0, len(s), stride)
    points = track.to_cartesian(s[keep], d[keep])
    if name is None:
        name = f"offset{offset:+.2f}"
    return _line_from_points(name, track, points, vehicle, profile_kw)


def _periodic_difference_operators(n: int) -> tuple[sparse.csr_matrix, sparse.csr_matrix]:
    """Central first and second difference matrices (n, n) on a closed loop, unit sample spacing."""
    eye = sparse.identity(n, format="csr")
    ahead = sparse.csr_matrix((np.ones(n), (np.arange(n), (np.arange(n) + 1) % n)), shape=(n, n))
    behind = ahead.T.tocsr()
    return 0.5 * (ahead - behind), ahead - 2.0 * eye + behind


def _longest_step(v: np.ndarray, dv: np.ndarray) -> float:
    """Largest step in (0, 1] keeping v + step * dv >= 0."""
    shrinking = dv < 0
    return min(1.0, float(np.min(-v[shrinking] / dv[shrinking]))) if np.any(shrinking) else 1.0


def box_least_squares(
    a: sparse.csr_matrix, b: np.ndarray, lower: np.ndarray, upper: np.ndarray, max_iter: int = 80
) -> np.ndarray:
    """argmin ||a x - b||^2 subject to lower <= x <= upper, for sparse `a` (a bounded least-squares QP).

    Mehrotra predictor-corrector interior-point method on 1/2 x'Hx - c'x with H = a'a, c = a'b and
    slacks s_lo = x - lower, s_hi = upper - x with multipliers z_lo, z_hi. The curvature problem is badly
    conditioned (smooth offset changes barely change the curvature), which stalls
    `scipy.optimize.lsq_linear` (docs/performance.md); here every iteration is one sparse banded solve and
    12-20 iterations reach 1e-10.
    Variables with lower == upper are held there.
    """
    x = np.array(lower, dtype=np.float64)
    free = upper > lower
    if not np.any(free):
        return x
    hess = (a.T @ a).tocsr()
    lin = (a.T @ b - hess[:, ~free] @ x[~free])[free]
    hess, lo, hi = hess[free][:, free], lower[free], upper[free]
    n = len(lin)
    xf = 0.5 * (lo + hi)
    scale = max(1.0, float(np.abs(hess @ xf - lin).max()))
    z_lo, z_hi = np.full(n, scale), np.full(n, scale)
    s_lo, s_hi = xf - lo, hi - xf  # kept as variables: recomputing them from x loses them to round-off
    mu = np.inf
    for _ in range(max_iter):
        residual = hess @ xf - lin - z_lo + z_hi
        mu = (s_lo @ z_lo + s_hi @ z_hi) / (2 * n)
        if mu < 1e-10 and np.abs(residual).max() < 1e-10 * scale:
            break
        lu = splu((hess + sparse.diags(z_lo / s_lo + z_hi / s_hi)).tocsc())
        rhs_base = -residual - z_lo + z_hi  # Newton rhs for complementarity targets of zero
        # predictor: affine-scaling step towards s z = 0
        dx = lu.solve(rhs_base)
        dz_lo, dz_hi = -z_lo - z_lo * dx / s_lo, -z_hi + z_hi * dx / s_hi
        step_p = min(_longest_step(s_lo, dx), _longest_step(s_hi, -dx))
        step_d = min(_longest_step(z_lo, dz_lo), _longest_step(z_hi, dz_hi))
        mu_affine = (
            (s_lo + step_p * dx) @ (z_lo + step_d * dz_lo) + (s_hi - step_p * dx) @ (z_hi + step_d * dz_hi)
        ) / (2 * n)
        # corrector: centring target sigma mu with sigma = (mu_affine / mu)^3, plus second-order terms
        c_lo = (mu_affine / mu) ** 3 * mu - s_lo * z_lo - dx * dz_lo
        c_hi = (mu_affine / mu) ** 3 * mu - s_hi * z_hi + dx * dz_hi
        dx = lu.solve(-residual + c_lo / s_lo - c_hi / s_hi)
        dz_lo, dz_hi = (c_lo - z_lo * dx) / s_lo, (c_hi + z_hi * dx) / s_hi
        step_p = 0.99 * min(_longest_step(s_lo, dx), _longest_step(s_hi, -dx))
        step_d = 0.99 * min(_longest_step(z_lo, dz_lo), _longest_step(z_hi, dz_hi))
        xf = xf + step_p * dx
        s_lo, s_hi = s_lo + step_p * dx, s_hi - step_p * dx
        z_lo, z_hi = z_lo + step_d * dz_lo, z_hi + step_d * dz_hi
    else:
        warnings.warn(f"race-line QP stopped after {max_iter} iterations (mu = {mu:.1e})", stacklevel=3)
    x[free] = np.clip(xf, lo, hi)
    return x


def min_curvature_offsets(
    track: Track,
    vehicle: VehicleParams | None = None,
    margin: float = DEFAULT_MARGIN,
    iterations: int = 3,
    step: float = MIN_CURVATURE_STEP,
) -> tuple[np.ndarray, np.ndarray]:
    """Centerline sample positions s (N,) and lateral offsets alpha (N,) of the minimum-curvature line.

    Points r_i = p_i + alpha_i n_i (n_i: unit left normal of the centerline). With the first derivatives
    r' frozen at the current line, the curvature kappa = (x' y'' - y' x'') / |r'|^3 is affine in alpha,
    kappa = kappa_0 + E (alpha - alpha_0), where r'' comes from a periodic second-difference operator.
    Each iteration solves the bounded least-squares problem min ||kappa||^2 over the corridor
    (`lateral_bounds`, tightest within one sample spacing) as a sparse QP (`box_least_squares`), then
    re-linearises at the solution.
    """
    check_int("iterations", iterations, 1)
    s = _resample_step(track, step)
    lower, upper = _eroded_bounds(track, s, vehicle, margin, reach=step)
    p = track.position(s)
    nrm = track.normal(s)
    d1_op, d2_op = _periodic_difference_operators(len(s))
    d2_nx = d2_op @ sparse.diags(nrm[:, 0])
    d2_ny = d2_op @ sparse.diags(nrm[:, 1])
    alpha = np.zeros(len(s))
    for _ in range(iterations):
        r = p + alpha[:, None] * nrm
        r1, r2 = d1_op @ r, d2_op @ r
        speed3 = np.linalg.norm(r1, axis=1) ** 3
        kappa0 = (r1[:, 0] * r2[:, 1] - r1[:, 1] * r2[:, 0]) / speed3
        jac = (sparse.diags(r1[:, 0] / speed3) @ d2_ny - sparse.diags(r1[:, 1] / speed3) @ d2_nx).tocsr()
        target = jac @ alpha - kappa0
        alpha = np.clip(box_least_squares(jac, target, lower, upper), lower, upper)
    return s, alpha


def min_curvature_line(
    track: Track,
    vehicle: VehicleParams | None = None,
    margin: float = DEFAULT_MARGIN,
    iterations: int = 3,
    name: str = "race",
    step: float = MIN_CURVATURE_STEP,
    **profile_kw: float,
) -> RaceLine:
    """The minimum-curvature race line inside the body-safe corridor (see `min_curvature_offsets`)."""
    s, alpha = min_curvature_offsets(track, vehicle, margin, iterations, step)
    points = track.to_cartesian(s, alpha)
    return _line_from_points(name, track, points, vehicle, profile_kw)


#: `velocity_profile` limits, accepted by every kind of `make_raceline`.
PROFILE_OPTIONS = ("a_lat_max", "a_accel_max", "a_brake_max", "v_max")
#: The further options of each kind of `make_raceline`.
KIND_OPTIONS = {
    "center": (),
    "left": ("offset", "margin"),
    "right": ("offset", "margin"),
    "race": ("margin", "iterations", "step"),
}


def make_raceline(track: Track, kind: str, *, vehicle: VehicleParams | None = None, **options: float) -> RaceLine:
    """One of the standard lines by kind: "center", "left", "right" or "race".

    Options of every kind: the profile limits `PROFILE_OPTIONS` (see `velocity_profile`). "left" and
    "right" also take `offset` (the distance from the centerline, >= 0, default 0.5 m; the kind gives the
    side) and `margin` (see `offset_line`); "race" takes `margin`, `iterations` and `step` (see
    `min_curvature_line`). An option the kind does not take raises TypeError.
    """
    if kind not in KIND_OPTIONS:
        raise ValueError(f"unknown race line kind {kind!r}; expected one of {RACELINE_KINDS}")
    allowed = PROFILE_OPTIONS + KIND_OPTIONS[kind]
    for name in options:
        if name not in allowed:
            raise TypeError(
                f"make_raceline() option {name!r} does not apply to a {kind!r} line; its options are {list(allowed)}"
            )
    own = {name: options.pop(name) for name in KIND_OPTIONS[kind] if name in options}
    if kind == "center":
        return centerline(track, vehicle, **options)
    if kind == "race":
        return min_curvature_line(track, vehicle, **own, **options)
    distance = own.pop("offset", DEFAULT_OFFSET)
    if not distance >= 0:
        raise ValueError(f"offset for a {kind!r} line is a distance and must be >= 0, got {distance!r}")
    return offset_line(track, distance if kind == "left" else -distance, kind, vehicle, **own, **options)


def standard_lines(
    track: Track,
    vehicle: VehicleParams | None = None,
    margin: float = DEFAULT_MARGIN,
    offset: float = DEFAULT_OFFSET,
    **profile_kw: float,
) -> dict[str, RaceLine]:
    """The four standard lines of a track, keyed by kind in the order of RACELINE_KINDS."""
    return {
        "center": make_raceline(track, "center", vehicle=vehicle, **profile_kw),
        "left": make_raceline(track, "left", vehicle=vehicle, offset=offset, margin=margin, **profile_kw),
        "right": make_raceline(track, "right", vehicle=vehicle, offset=offset, margin=margin, **profile_kw),
        "race": make_raceline(track, "race", vehicle=vehicle, margin=margin, **profile_kw),
    }


def load_raceline(path: str | Path, track: Track, name: str | None = None) -> RaceLine:
    """A race line from an F1TENTH race-line CSV (s; x; y; psi; kappa; vx; ax); speeds come from the file.

    The geometry is re-splined through the file's points; `vx` is interpolated onto the new grid.
    `name` defaults to the file name without its extension.
    """
    data = read_raceline_csv(path)
    xy = np.stack([np.asarray(data["x"], dtype=np.float64), np.asarray(data["y"], dtype=np.float64)], axis=1)
    vx = np.asarray(data["vx"], dtype=np.float64)
    if repeats_first_point(xy):
        xy, vx = xy[:-1], vx[:-1]
    try:
        line_path = ClosedPath(xy, resolution=track.ds)
    except ValueError as err:
        raise ValueError(f"race line file {str(path)!r}: {err}") from err
    if not np.all(np.isfinite(vx) & (vx > 0)):
        raise ValueError(f"race line file {str(path)!r}: vx must be finite and > 0")
    knots = np.append(line_path.vertex_s, line_path.length)
    speed = np.interp(line_path.s_grid, knots, np.append(vx, vx[0]))
    return RaceLine(name or Path(path).stem, track, line_path, speed)
