"""RaceSim: N cars on one track in one batched state.

One `step` advances every car by one control period `dt` (RK4 or Euler, `substeps` integration steps,
input held), then updates each car's Frenet position on the track centerline (warm-started projection),
its lap count and lap times, whether a corner of its body left the track, and car-to-car collisions of the
true body boxes (separating axis test). All of this runs in numba kernels; no Python loop per car.

Crash handling (`crash_mode`):
- ``"stop"``: a car that hits a wall or another car stops where it is and stays as an obstacle;
- ``"remove"``: it is taken out of the race (no physics, no collisions);
- ``"ignore"``: contacts are reported in `collided` / `off_track` and nothing else happens.

Laps: car i completes lap k when its progress since its own start position reaches k track lengths, so
every car covers the same distance whatever its grid slot. Lap times are interpolated within the step.
"""

from __future__ import annotations

import copy

import numpy as np
from numba import njit
from scipy.ndimage import minimum_filter1d

from f1race_env.path import (
    WARM_START_WALK_M,
    ClosedPath,
    interp_periodic,
    project_point_local,
    project_point_window,
)
from f1race_env.track import Track
from f1race_env.tracks.validate import CLEARANCE
from f1race_env.validation import check_int
from f1race_env.vehicle import (
    BETA,
    DELTA,
    PSI,
    PSI_DOT,
    STATE_DIM,
    V,
    VehicleParams,
    step_single_track,
    step_single_track_highlevel,
    wrap_angle,
)

#: Slack (m) of the shortcut of the off-track test (`_inner_widths`) against round-off in the projections.
INNER_MARGIN = 0.05
CRASH_MODES = ("stop", "remove", "ignore")
ACTION_TYPES = ("highlevel", "raw")
INTEGRATORS = ("rk4", "euler")
#: The state columns of a prediction pose [x, y, theta, v].
POSE_COLUMNS = [0, 1, PSI, V]
#: The arrays of a `RaceSim` that depend only on its track and vehicle (shared by `RaceSim.copy`).
_SHARED_ARRAYS = ("_grid", "_wl", "_wr", "_inner")


def states_on_path(path: ClosedPath, s: np.ndarray, d: np.ndarray | float = 0.0, v: np.ndarray | float = 0.0):
    """Full states (N, 7) of cars placed at arc lengths s (and lateral offsets d) of `path`, facing along it."""
    s = np.atleast_1d(np.asarray(s, dtype=np.float64))
    d = np.broadcast_to(np.asarray(d, dtype=np.float64), s.shape)
    states = np.zeros((len(s), STATE_DIM))
    states[:, :2] = path.to_cartesian(s, d)
    states[:, PSI] = path.heading(s)
    states[:, V] = np.broadcast_to(np.asarray(v, dtype=np.float64), s.shape)
    return states


#: Share of the vehicle's speed and steering ranges by which a state given to `RaceSim.reset` may exceed them.
STATE_MARGIN = 0.1
#: How far (m) beyond the track edges a car given to `RaceSim.reset` may be.
OFF_TRACK_LIMIT = 5.0


def check_dt(dt, vehicle: VehicleParams) -> float:
    """`dt` as a float if it is a control period the simulator can follow, else ValueError.

    A car must move at most `WARM_START_WALK_M` per step at `vehicle.v_max` (the warm-started Frenet update
    walks that far), so dt <= WARM_START_WALK_M / v_max (0.1 s for the F1TENTH car).
    """
    number = not isinstance(dt, bool) and isinstance(dt, int | float | np.integer | np.floating)
    if not (number and np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a finite number > 0, got {dt!r}")
    limit = WARM_START_WALK_M / vehicle.v_max
    if dt > limit:
        raise ValueError(
            f"dt must be at most {limit:g} s (a car at v_max = {vehicle.v_max:g} m/s moves at most "
            f"{WARM_START_WALK_M:g} m a step), got {dt!r}"
        )
    return float(dt)


def check_states(track: Track, vehicle: VehicleParams, n_cars: int, states, label: str = "states"):
    """Full states (n_cars, 7) checked against the vehicle's ranges and the track: (states, s, d).

    See `RaceSim.check_states`; nothing is changed.
    """
    states = np.array(states, dtype=np.float64)  # a copy: the caller's array is never kept
    if states.shape != (n_cars, STATE_DIM):
        raise ValueError(f"{label} must have shape ({n_cars}, {STATE_DIM}), got {states.shape}")
    bad = ~np.isfinite(states)
    if bad.any():
        car, k = (int(i) for i in np.argwhere(bad)[0])
        raise ValueError(f"{label}: car {car} has a NaN or infinite value {float(states[car, k])!r} in column {k}")
    for column, what, low, high in (
        (V, "speed", vehicle.v_min, vehicle.v_max),
        (DELTA, "steering angle", vehicle.s_min, vehicle.s_max),
    ):
        slack = STATE_MARGIN * (high - low)
        values = states[:, column]
        outside = np.flatnonzero((values < low - slack) | (values > high + slack))
        if len(outside):
            car = int(outside[0])
            raise ValueError(
                f"{label}: car {car} has {what} {float(values[car])!r}, outside the vehicle's range "
                f"[{low:g}, {high:g}] (with a margin of {slack:g})"
            )
    lo, hi = track.xy_grid.min(axis=0), track.xy_grid.max(axis=0)
    reach = OFF_TRACK_LIMIT + max(float(track.width_left_grid.max()), float(track.width_right_grid.max()))
    xy = states[:, :2]
    far = np.flatnonzero(np.any((xy < lo - reach) | (xy > hi + reach), axis=1))
    if not len(far):
        s, d = (np.atleast_1d(np.asarray(a, dtype=np.float64)).copy() for a in track.to_frenet(xy))
        edge = np.where(d > 0, track.width_left(s), track.width_right(s))
        far = np.flatnonzero(np.abs(d) > edge + OFF_TRACK_LIMIT)
    if len(far):
        car = int(far[0])
        raise ValueError(
            f"{label}: car {car} at position ({float(xy[car, 0])!r}, {float(xy[car, 1])!r}) is more than "
            f"{OFF_TRACK_LIMIT:g} m off the track {track.name!r}"
        )
    return states, s, d


def _neighbourhood_steps(track: Track) -> int:
    """Grid steps either side of a car within which a centerline point can be nearer to its body than the
    track's width: `track_problems` requires parts of the track farther apart along the loop than
    2 (2 w_max + CLEARANCE) to be more than their widths + CLEARANCE apart in the plane (`closest_approach`)."""
    widest = max(float(track.width_left_grid.max()), float(track.width_right_grid.max()))
    return int(np.ceil(2.0 * (2.0 * widest + CLEARANCE) / track.ds))


def _inner_widths(track: Track, vehicle: VehicleParams) -> np.ndarray:
    """Per centerline grid point, a distance within which a car's CoG keeps its whole body on the track.

    A car with |d| + half diagonal + INNER_MARGIN below the value at its nearest grid point has every body
    corner nearer the centerline than the nearer edge anywhere its corners can project to: the corners lie
    within the half diagonal r of the CoG, so their |d| is at most |d| + r, and their arc lengths within
    r / (1 - kappa_max w_max) of the CoG's (the projection onto a curve of curvature <= kappa_max is that
    Lipschitz at distances <= w_max). The off-track test then skips their projections. Where the bound does
    not hold (kappa_max w_max >= 0.9) the values are -1 (never skip).
    """
    widest = max(float(track.width_left_grid.max()), float(track.width_right_grid.max()))
    bend = float(np.abs(track.curvature_grid).max()) * widest
    if bend >= 0.9:
        return np.full(len(track.s_grid), -1.0)
    r = np.hypot(0.5 * vehicle.length, 0.5 * vehicle.width) + INNER_MARGIN
    half = int(np.ceil(r / (1.0 - bend) / track.ds)) + 2
    narrow = np.minimum(track.width_left_grid, track.width_right_grid)
    return np.ascontiguousarray(minimum_filter1d(narrow, size=2 * half + 1, mode="wrap"))


class RaceSim:
    """N cars racing on `track` with F1TENTH single-track dynamics.

    Args:
        track: the `Track`.
        n_cars: number of cars.
        vehicle: `VehicleParams` shared by all cars (size, limits, dynamics).
        dt: control period in seconds.
        substeps: integration steps per control period.
        integrator: ``"rk4"`` or ``"euler"``.
        steer_delay: the steering channel of the actions (the steering angle command, or the steering rate
            for raw actions) acts this many control periods late (F1TENTH gym: 2); until then the car
            holds its steering.
        collisions: check car-to-car collisions (switch off to run independent scenarios in one batch).
        crash_mode: ``"stop"``, ``"remove"`` or ``"ignore"`` (see module docstring).

    Readable after `reset` / `step`: `state` (N, 7), `s`, `d` (Frenet on the centerline of the CoG),
    `progress` (m since the car's start), `progress_gain` (m on the last step), `laps`, `lap_times` (list
    per car), `collided`, `off_track` (this step), `crashed` (sticky), `active`, `time`, `step_count`, and
    the counts of the last step `n_collided`, `n_off_track`, `n_laps_completed`, `n_crashed_now`.
    """

    def __init__(
        self,
        track: Track,
        n_cars: int = 1,
        vehicle: VehicleParams | None = None,
        dt: float = 0.01,
        substeps: int = 1,
        integrator: str = "rk4",
        steer_delay: int = 2,
        collisions: bool = True,
        crash_mode: str = "stop",
    ):
        if vehicle is not None and not isinstance(vehicle, VehicleParams):
            raise TypeError(f"vehicle must be a VehicleParams or None, got {vehicle!r}")
        vehicle = vehicle or VehicleParams()
        check_dt(dt, vehicle)
        if integrator not in INTEGRATORS:
            raise ValueError(f"integrator must be one of {INTEGRATORS}, got {integrator!r}")
        if crash_mode not in CRASH_MODES:
            raise ValueError(f"crash_mode must be one of {CRASH_MODES}, got {crash_mode!r}")
        self.track = track
        self.n_cars = check_int("n_cars", n_cars, 1)
        self.vehicle = vehicle
        self.dt = float(dt)
        self.substeps = check_int("substeps", substeps, 1)
        self.integrator = integrator
        self.steer_delay = check_int("steer_delay", steer_delay, 0)
        self.collisions = bool(collisions)
        self.crash_mode = crash_mode
        self._grid = np.ascontiguousarray(track.xy_grid)
        self._wl = np.ascontiguousarray(track.width_left_grid)
        self._wr = np.ascontiguousarray(track.width_right_grid)
        self._max_walk = int(np.ceil(WARM_START_WALK_M / track.ds))
        self._neighbourhood = _neighbourhood_steps(track)
        self._inner = _inner_widths(track, self.vehicle)
        self.reset(states_on_path(track, -np.arange(self.n_cars) * 2.0 * self.vehicle.length))

    # --- state ----------------------------------------------------------------------------------
    def check_states(self, states: np.ndarray, label: str = "states") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Validate full states (N, 7) for `reset` without changing anything: returns (states, s, d).

        Raises ValueError naming the car, the value and the allowed range for a state of the wrong shape,
        a NaN or infinite entry, a speed or steering angle outside the vehicle's range (beyond a margin of
        `STATE_MARGIN` of the range), or a position more than `OFF_TRACK_LIMIT` metres beyond the edges.
        """
        return check_states(self.track, self.vehicle, self.n_cars, states, label)

    def reset(self, states: np.ndarray, label: str = "states") -> None:
        """Place the cars at full states (N, 7) and clear laps, contacts and time.

        The states are checked first (`check_states`, whose errors name them `label`); a reset that raises
        leaves the simulator as it was.
        """
        states, s, d = self.check_states(states, label)
        n = self.n_cars
        self.state = states
        self.s, self.d = s, d
        self.progress = np.zeros(n)
        self.progress_gain = np.zeros(n)
        self.laps = np.zeros(n, dtype=np.int64)
        self.lap_times: list[list[float]] = [[] for _ in range(n)]
        self._lap_start = np.zeros(n)
        self.collided = np.zeros(n, dtype=np.bool_)
        self.off_track = np.zeros(n, dtype=np.bool_)
        self.crashed = np.zeros(n, dtype=np.bool_)
        self.active = np.ones(n, dtype=np.bool_)  # takes part in contacts and laps
        self.moving = np.ones(n, dtype=np.bool_)  # integrated by the physics
        self.time = 0.0
        self.step_count = 0
        self._steer_queue = np.zeros((self.steer_delay + 1, n))
        self._queue_head = 0
        self._queue_kind = None  # what the queue holds: filled on the first step (see `_delayed_steer`)
        self._lap_events = np.zeros(n, dtype=np.bool_)
        self._lap_fraction = np.zeros(n)
        self._prev = np.empty_like(self.state)
        self._update_status(first=True)

    def copy(self) -> RaceSim:
        """An independent copy of the race (states, laps, contacts, steering queue, clock) that steps on its
        own; the track, the vehicle and the track's fixed grids are shared."""
        clone = copy.copy(self)
        for name, value in vars(self).items():
            if isinstance(value, np.ndarray) and name not in _SHARED_ARRAYS:
                setattr(clone, name, value.copy())
        clone.lap_times = [list(times) for times in self.lap_times]
        return clone

    def remove(self, cars: np.ndarray | list[int]) -> None:
        """Take cars out of the race (no physics, contacts or laps from now on)."""
        self.active[cars] = False
        self.moving[cars] = False

    @property
    def poses(self) -> np.ndarray:
        """(N, 4) prediction poses [x, y, theta, v] with continuous (unwrapped) theta."""
        return self.state.take(POSE_COLUMNS, axis=1)

    @property
    def yaw(self) -> np.ndarray:
        """Yaw wrapped to (-pi, pi]."""
        return wrap_angle(self.state[:, PSI])

    # --- stepping -------------------------------------------------------------------------------
    def step(self, actions: np.ndarray, action_type: str = "highlevel") -> None:
        """Advance all cars by one control period.

        Args:
            actions: (N, 2): ``"highlevel"`` [steering angle (rad), speed (m/s)] converted to raw inputs by
                the F1TENTH bang-bang / P controllers; ``"raw"`` [steering rate (rad/s), accel (m/s^2)].
        """
        actions = np.asarray(actions, dtype=np.float64)
        if actions.shape != (self.n_cars, 2):
            raise ValueError(f"actions must have shape ({self.n_cars}, 2), got {actions.shape}")
        if not np.isfinite(actions).all():
            raise ValueError(f"actions must be finite, got {actions[~np.isfinite(actions).all(axis=1)]}")
        if action_type not in ACTION_TYPES:
            raise ValueError(f"action_type must be one of {ACTION_TYPES}, got {action_type!r}")
        self.advance(actions, action_type)

    def advance(self, actions: np.ndarray, action_type: str) -> None:
        """`step` without checking its arguments: `actions` (N, 2) float64, finite, of a known action type."""
        steer = self._delayed_steer(actions[:, 0], action_type)
        self._prev[:] = self.state
        if action_type == "highlevel":
            new = step_single_track_highlevel(
                self.state, steer, actions[:, 1].copy(), self.dt, self.vehicle, self.substeps, self.integrator
            )
        else:
            raw = np.stack([steer, actions[:, 1]], axis=1)
            new = step_single_track(self.state, raw, self.dt, self.vehicle, self.substeps, self.integrator)
        self.state = new
        self.time += self.dt
        self.step_count += 1
        self._update_status(first=False)

    def _delayed_steer(self, steer: np.ndarray, action_type: str) -> np.ndarray:
        """The steering channel of the actions `steer_delay` steps ago.

        Before any command arrived the car holds its steering: the queue starts as the current steering
        angles for high-level actions and as zero steering rates for raw ones (refilled if the action type
        changes).
        """
        if self.steer_delay == 0:
            return steer
        q = self._steer_queue
        if action_type != self._queue_kind:
            q[:] = self.state[:, DELTA] if action_type == "highlevel" else 0.0
            self._queue_kind = action_type
        q[self._queue_head] = steer
        self._queue_head = (self._queue_head + 1) % len(q)
        return q[self._queue_head].copy()  # the oldest entry: written steer_delay steps ago

    def _update_status(self, first: bool) -> None:
        v = self.vehicle
        n_laps, n_off = _track_status(
            self.state,
            self._prev,
            self.moving,
            self.active,
            self.s,
            self.d,
            self.progress,
            self.progress_gain,
            self.laps,
            self._lap_events,
            self._lap_fraction,
            self.off_track,
            self._grid,
            self.track.ds,
            self._wl,
            self._wr,
            self._inner,
            0.5 * v.length,
            0.5 * v.width,
            self._max_walk,
            self._neighbourhood,
            first,
        )
        if self.collisions:
            n_collided = _car_collisions(self.state, self.active, 0.5 * v.length, 0.5 * v.width, self.collided)
        else:
            self.collided[:] = False
            n_collided = 0
        self.n_collided, self.n_off_track, self.n_laps_completed, self.n_crashed_now = n_collided, n_off, n_laps, 0
        if n_laps:
            for i in np.flatnonzero(self._lap_events):
                crossing_time = self.time - (1.0 - self._lap_fraction[i]) * self.dt
                self.lap_times[i].append(float(crossing_time - self._lap_start[i]))
                self._lap_start[i] = crossing_time
        if (n_collided or n_off) and self.crash_mode != "ignore" and not first:
            hit = self.moving & (self.collided | self.off_track)  # newly crashed this step
            self.n_crashed_now = int(np.count_nonzero(hit))
            if self.n_crashed_now:
                self.crashed |= hit
                self.moving[hit] = False
                self.state[np.ix_(hit, [V, PSI_DOT, BETA])] = 0.0
                if self.crash_mode == "remove":
                    self.active[hit] = False


@njit(cache=True)
def _track_status(
    state,
    prev,
    moving,
    active,
    s,
    d,
    progress,
    gain,
    laps,
    lap_events,
    lap_fraction,
    off_track,
    grid,
    ds,
    width_left,
    width_right,
    inner,
    half_length,
    half_width,
    max_walk,
    neighbourhood,
    first,
):
    """Frenet update, progress (and its gain) and laps, off-track test of the body corners.

    A corner is off the track when it is farther than the track's width from the nearest centerline point.
    The warm-started walk finds that point except inside a bend tighter than the corner's distance, where it
    can stop at a farther local minimum; so a corner that the walk puts off the track is checked again against
    every centerline vertex within `neighbourhood` grid steps (`project_point_window`).

    Returns the number of laps completed and the number of cars off the track.
    """
    n_grid = grid.shape[0]
    length = n_grid * ds
    reach = np.sqrt(half_length * half_length + half_width * half_width) + INNER_MARGIN
    count = 0
    n_off = 0
    for i in range(state.shape[0]):
        lap_events[i] = False
        gain[i] = 0.0
        if not moving[i]:
            for k in range(state.shape[1]):
                state[i, k] = prev[i, k]
        if not active[i]:
            off_track[i] = False
            continue
        x, y, psi = state[i, 0], state[i, 1], state[i, 4]
        s_new, d_new = project_point_local(grid, ds, x, y, s[i], max_walk)
        if not first:
            delta = (s_new - s[i] + 0.5 * length) % length - 0.5 * length
            before = progress[i]
            progress[i] = before + delta
            gain[i] = progress[i] - before
            lap = int(np.floor(progress[i] / length))
            if lap > laps[i] and delta > 0.0:
                laps[i] = lap
                lap_events[i] = True
                lap_fraction[i] = (lap * length - before) / delta
                count += 1
        s[i] = s_new
        d[i] = d_new
        outside = False
        if abs(d_new) + reach <= inner[int(s_new / ds + 0.5) % n_grid]:
            off_track[i] = False  # every body corner is nearer the centerline than either edge is
            continue
        c, sn = np.cos(psi), np.sin(psi)
        for corner in range(4):
            a = half_length if corner < 2 else -half_length
            b = half_width if corner % 2 == 0 else -half_width
            cx = x + a * c - b * sn
            cy = y + a * sn + b * c
            sc, dc = project_point_local(grid, ds, cx, cy, s_new, max_walk)
            if dc > interp_periodic(width_left, ds, sc) or -dc > interp_periodic(width_right, ds, sc):
                sc, dc = project_point_window(grid, ds, cx, cy, s_new, neighbourhood)
                if dc > interp_periodic(width_left, ds, sc) or -dc > interp_periodic(width_right, ds, sc):
                    outside = True
        off_track[i] = outside
        if outside:
            n_off += 1
    return count, n_off


@njit(cache=True)
def boxes_overlap(ax, ay, apsi, bx, by, bpsi, half_length, half_width):
    """Separating axis test for two equal oriented rectangles centred at (ax, ay) and (bx, by)."""
    dx, dy = bx - ax, by - ay
    ca, sa, cb, sb = np.cos(apsi), np.sin(apsi), np.cos(bpsi), np.sin(bpsi)
    axes = ((ca, sa), (-sa, ca), (cb, sb), (-sb, cb))
    for ux, uy in axes:
        ra = half_length * abs(ca * ux + sa * uy) + half_width * abs(-sa * ux + ca * uy)
        rb = half_length * abs(cb * ux + sb * uy) + half_width * abs(-sb * ux + cb * uy)
        if abs(dx * ux + dy * uy) > ra + rb:
            return False
    return True


@njit(cache=True)
def _car_collisions(state, active, half_length, half_width, collided):
    """Mark the cars whose bodies overlap another active car's; returns how many."""
    n = state.shape[0]
    reach = 4.0 * (half_length * half_length + half_width * half_width)  # (2 * half diagonal)^2
    for i in range(n):
        collided[i] = False
    for i in range(n):
        if not active[i]:
            continue
        for j in range(i + 1, n):
            if not active[j]:
                continue
            dx, dy = state[j, 0] - state[i, 0], state[j, 1] - state[i, 1]
            if dx * dx + dy * dy > reach:
                continue
            if boxes_overlap(
                state[i, 0], state[i, 1], state[i, 4], state[j, 0], state[j, 1], state[j, 4], half_length, half_width
            ):
                collided[i] = True
                collided[j] = True
    count = 0
    for i in range(n):
        if collided[i]:
            count += 1
    return count
