"""Scripted drivers, batched over cars: pure pursuit and Stanley, following any race line.

Each car has its own `DriverSpec` (race line, controller kind, speed factor); all cars are driven by one
numba kernel. Drivers produce high-level commands (steering angle, speed); `DriverBatch.act_raw` converts
them to raw inputs (steering rate, acceleration) with the F1TENTH conversion.

- Pure pursuit (reference point: rear axle): steer towards the line point `lookahead` metres of arc length
  ahead of the nearest point, delta = atan(2 L sin(alpha) / l_d), with an optional speed-dependent lookahead
  `lookahead + lookahead_gain * v`.
- Stanley (reference point: front axle): delta = heading error - atan(k e / (softening + v)), with the
  cross-track error e positive when the axle is left of the line.

The speed command is `speed_factor` times the line's profile speed at the nearest point.
`follow_speed_limits` adds a simple adaptive cruise: scripted cars slow down behind a car straight ahead
instead of running into it; `merge_speed_limits` makes them yield to a car about to merge into their line.
`ScriptedCars` puts it together for some of the cars of a `RaceSim` (the opponents of `F1Race-v0`, every
car of ``python -m f1race_env``).
"""

from __future__ import annotations

import copy
import weakref
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit

from f1race_env.path import WARM_START_WALK_M, interp_periodic, project_point_local, tangent_at
from f1race_env.racelines import RaceLine
from f1race_env.sim import states_on_path
from f1race_env.vehicle import VehicleParams, highlevel_to_raw

DRIVER_KINDS = ("pure_pursuit", "stanley")
#: The speed factors of the PCMP paper's scripted drivers (fractions of a line's speed profile).
SPEED_FACTORS = (0.75, 0.85, 1.0)


@dataclass(frozen=True)
class PurePursuitGains:
    """Pure pursuit: lookahead distance `lookahead + lookahead_gain * v` (m), never below `min_lookahead`.

    The default 1.0 m keeps the tracking error on the built-in tracks near 0.15-0.25 m at 8 m/s; the paper's
    1.3 m (`PurePursuitGains(lookahead=1.3)`) cuts corners more; below about 0.7 m the loop goes unstable at
    8 m/s with the F1TENTH bang-bang steering and 2-step delay.
    """

    lookahead: float = 1.0
    lookahead_gain: float = 0.0
    min_lookahead: float = 0.5


@dataclass(frozen=True)
class StanleyGains:
    """Stanley: cross-track gain `k` (1/s) and softening speed (m/s) in atan(k e / (softening + v)).

    Tuned on the built-in tracks (tracking error about 0.12-0.16 m at 8 m/s); k = 2.5 leaves 0.4 m.
    """

    k: float = 10.0
    softening: float = 3.0


@dataclass(frozen=True)
class DriverSpec:
    """What one scripted car does: which line it follows, with which controller, how fast."""

    line: RaceLine
    kind: str = "pure_pursuit"
    speed_factor: float = 1.0

    def __post_init__(self):
        if self.kind not in DRIVER_KINDS:
            raise ValueError(f"driver kind must be one of {DRIVER_KINDS}, got {self.kind!r}")
        if not 0.0 < self.speed_factor <= 2.0:
            raise ValueError(f"speed_factor must be in (0, 2], got {self.speed_factor!r}")


class DriverBatch:
    """Scripted drivers for N cars, one `DriverSpec` each.

    Holds each car's warm-start arc length on its line; call `reset(states)` after teleporting cars.
    """

    def __init__(
        self,
        specs: Sequence[DriverSpec],
        vehicle: VehicleParams | None = None,
        pure_pursuit: PurePursuitGains | None = None,
        stanley: StanleyGains | None = None,
    ):
        if len(specs) == 0:
            raise ValueError("DriverBatch needs at least one DriverSpec")
        self.specs = list(specs)
        self.vehicle = vehicle or VehicleParams()
        self.pure_pursuit = pure_pursuit or PurePursuitGains()
        self.stanley = stanley or StanleyGains()
        lines: list = []
        line_index = []
        for spec in self.specs:
            for k, line in enumerate(lines):
                if line is spec.line:
                    line_index.append(k)
                    break
            else:
                lines.append(spec.line)
                line_index.append(len(lines) - 1)
        self.lines = lines
        counts = np.array([len(line.path.s_grid) for line in lines], dtype=np.int64)
        self._starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
        self._counts = counts
        self._ds = np.array([line.path.ds for line in lines])
        self._xy = np.ascontiguousarray(np.concatenate([line.path.xy_grid for line in lines]))
        self._speed = np.ascontiguousarray(np.concatenate([line.speed_grid for line in lines]), dtype=np.float64)
        self._line_id = np.array(line_index, dtype=np.int64)
        self._kind = np.array([DRIVER_KINDS.index(s.kind) for s in self.specs], dtype=np.int64)
        self._factor = np.array([s.speed_factor for s in self.specs], dtype=np.float64)
        self._s = np.zeros(len(self.specs))
        v = self.vehicle
        self._gains = np.array(
            [
                self.pure_pursuit.lookahead,
                self.pure_pursuit.lookahead_gain,
                self.pure_pursuit.min_lookahead,
                self.stanley.k,
                self.stanley.softening,
                v.lf,
                v.lr,
                v.s_min,
                v.s_max,
            ]
        )

    @property
    def n_cars(self) -> int:
        return len(self.specs)

    def reset(self, states: np.ndarray) -> None:
        """Locate every car on its line exactly (call after placing cars anywhere)."""
        states = np.asarray(states, dtype=np.float64)
        for i, spec in enumerate(self.specs):
            x, y, psi = states[i, 0], states[i, 1], states[i, 4]
            offset = -self.vehicle.lr if spec.kind == "pure_pursuit" else self.vehicle.lf
            point = np.array([x + offset * np.cos(psi), y + offset * np.sin(psi)])
            s, _ = spec.line.path.to_frenet(point)
            self._s[i] = float(s)

    @property
    def line_progress(self) -> np.ndarray:
        """Each car's current arc length on its own line (reference axle), from the last `act`."""
        return self._s.copy()

    def copy(self) -> DriverBatch:
        """An independent copy: its own warm starts, the same specs, lines and gains."""
        clone = copy.copy(self)
        clone._s = self._s.copy()
        return clone

    def act(self, states: np.ndarray) -> np.ndarray:
        """High-level commands (N, 2): [steering angle (rad), speed (m/s)] for states (N, 7)."""
        commands = np.empty((len(self.specs), 2))
        _drive(
            np.ascontiguousarray(states, dtype=np.float64),
            self._line_id,
            self._kind,
            self._factor,
            self._s,
            self._starts,
            self._counts,
            self._ds,
            self._xy,
            self._speed,
            self._gains,
            commands,
        )
        return commands

    def act_raw(self, states: np.ndarray) -> np.ndarray:
        """Raw inputs (N, 2): [steering rate, acceleration] through the F1TENTH conversion."""
        cmd = self.act(states)
        return highlevel_to_raw(states, cmd[:, 0], cmd[:, 1], self.vehicle)


#: Following ("adaptive cruise"): a car counts as ahead when it lies within this many metres
#: straight ahead and within FOLLOW_BAND metres to either side (car frame).
FOLLOW_RANGE = 12.0
FOLLOW_BAND = 0.45
#: Bumper-to-bumper gap (m) the follower settles at, and the gain (1/s) of the gap term.
FOLLOW_GAP = 0.6
FOLLOW_GAIN = 2.0


def follow_speed_limits(states: np.ndarray, active: np.ndarray, rows: np.ndarray, car_length: float) -> np.ndarray:
    """Speed caps (len(rows),) for the cars `rows` so that they do not run into a car ahead.

    For each follower the cap is min over cars ahead of v_lead + FOLLOW_GAIN * (gap - FOLLOW_GAP), where
    v_lead is the leader's speed along the follower's heading and gap the bumper-to-bumper distance;
    inf when nothing is ahead; never below 0.
    """
    rows = np.ascontiguousarray(rows, dtype=np.int64)
    out = np.empty(len(rows))
    _follow_caps(
        np.ascontiguousarray(states, dtype=np.float64),
        np.ascontiguousarray(active, dtype=np.bool_),
        rows,
        _follow_params(car_length),
        out,
    )
    return out


def _follow_params(car_length: float) -> np.ndarray:
    return np.array([car_length, FOLLOW_RANGE, FOLLOW_BAND, FOLLOW_GAIN, FOLLOW_GAP])


#: Spacing (m) of the samples along the track at which `merge_speed_limits` compares two lines.
MERGE_SAMPLE_M = 0.25


_OFFSETS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def line_offsets(line: RaceLine) -> np.ndarray:
    """Lateral offsets (n,) of a race line from its track's centerline, on the centerline grid `s_grid`.

    Computed once per line (cached); do not modify the result.
    """
    if line in _OFFSETS:
        return _OFFSETS[line]
    s, d = line.track.to_frenet(line.path.xy_grid)
    offsets = np.interp(line.track.s_grid, s, d, period=line.track.length)
    _OFFSETS[line] = offsets
    return offsets


def merge_speed_limits(
    sim, rows: np.ndarray, line_of: np.ndarray, offsets: np.ndarray, car_length: float
) -> np.ndarray:
    """Speed caps (len(rows),) for the scripted cars `rows` so that they do not merge into a car beside them.

    `follow_speed_limits` looks straight ahead and sees a car on another line only once it has cut in, too
    late where two lines cross (the minimum-curvature line crosses the others). Here a follower i on line
    a treats another car j up to FOLLOW_RANGE metres ahead along the centerline as its leader when j is
    within FOLLOW_BAND of line a now, or when j's line b comes within FOLLOW_BAND of line a anywhere in
    the next FOLLOW_RANGE metres past j; the cap is then the adaptive-cruise one, v_lead + FOLLOW_GAIN *
    (gap - car_length - FOLLOW_GAP), with the gap between the two centres measured along the centerline.
    Of two cars level with each other the one behind yields. Cars without a line (the ego car: `line_of`
    -1) and crashed cars count with their current offset only.

    Args:
        sim: the `RaceSim` (Frenet positions, speeds, yaws, active and crashed flags are read).
        rows: the followers' car indices (M,).
        line_of: line index of every car (N,) into `offsets`, or -1.
        offsets: (L, n) lateral offsets of the lines on the centerline grid (`line_offsets`).
        car_length: bumper-to-bumper correction (m).
    """
    out = np.empty(len(rows))
    params = _merge_params(sim.track.ds, car_length)
    _merge_caps(sim.s, sim.d, sim.state, sim.active, sim.crashed, rows, line_of, offsets, params, out)
    return out


def _merge_params(ds: float, car_length: float) -> np.ndarray:
    return np.array([ds, car_length, FOLLOW_RANGE, FOLLOW_BAND, FOLLOW_GAIN, FOLLOW_GAP, MERGE_SAMPLE_M])


class ScriptedCars:
    """Scripted drivers of the cars `rows` of a race of `n_cars`, one `DriverSpec` each.

    With `follow`, each caps its speed behind a car straight ahead (`follow_speed_limits`) and behind a car
    about to merge into its line (`merge_speed_limits`), so that scripted cars do not run into other cars.
    """

    def __init__(
        self,
        specs: Sequence[DriverSpec],
        rows: Sequence[int],
        n_cars: int,
        vehicle: VehicleParams | None = None,
        follow: bool = True,
    ):
        self.specs = list(specs)
        self.rows = np.asarray(rows, dtype=np.int64)
        if self.rows.shape != (len(self.specs),):
            raise ValueError(f"one row per DriverSpec: {len(self.specs)} specs, rows {list(rows)}")
        self.follow = bool(follow)
        self.drivers = DriverBatch(self.specs, vehicle=vehicle)
        self._offsets = np.stack([line_offsets(line) for line in self.drivers.lines])
        self._line_of = np.full(int(n_cars), -1, dtype=np.int64)  # cars without a line: -1
        self._line_of[self.rows] = self.drivers._line_id
        # the cars' states as a view when the rows are consecutive (the env's opponents 1..M), else a copy
        first, last = int(self.rows[0]), int(self.rows[0]) + len(self.rows)
        self._select = slice(first, last) if np.array_equal(self.rows, np.arange(first, last)) else self.rows
        self._follow_params = _follow_params(self.drivers.vehicle.length)
        self._merge_params = _merge_params(self.drivers.lines[0].track.ds, self.drivers.vehicle.length)

    def copy(self) -> ScriptedCars:
        """An independent copy (its drivers' warm starts copied; specs, lines and tables shared)."""
        clone = copy.copy(self)
        clone.drivers = self.drivers.copy()
        return clone

    def on_their_lines(self, states: np.ndarray) -> np.ndarray:
        """A copy of the states (N, 7) with each scripted car moved onto its line, level with where it is.

        The car then lies on its line (offset 0), faces along it and keeps its speed.
        """
        placed = np.array(states, dtype=np.float64)
        for row, spec in zip(self.rows, self.specs, strict=True):
            s_line, _ = spec.line.path.to_frenet(placed[row, :2])
            placed[row] = states_on_path(spec.line.path, s_line, 0.0, placed[row, 3])[0]
        return placed

    def reset(self, states: np.ndarray) -> None:
        """Locate every scripted car on its line (call after placing the cars)."""
        self.drivers.reset(np.asarray(states)[self.rows])

    def act(self, sim) -> np.ndarray:
        """High-level commands (M, 2) [steering angle, speed] of the scripted cars of `sim` (a `RaceSim`)."""
        cmd = self.drivers.act(sim.state[self._select])
        if self.follow:
            _cap_speeds(
                cmd,
                sim.s,
                sim.d,
                sim.state,
                sim.active,
                sim.crashed,
                self.rows,
                self._line_of,
                self._offsets,
                self._follow_params,
                self._merge_params,
            )
        return cmd

    def inputs(self, sim, action_type: str) -> np.ndarray:
        """The scripted cars' inputs (M, 2) in `action_type`: `act`'s commands, or for ``"raw"`` the steering
        rates and accelerations the F1TENTH controllers turn them into."""
        cmd = self.act(sim)
        if action_type == "raw":
            return highlevel_to_raw(sim.state[self.rows], cmd[:, 0], cmd[:, 1], self.drivers.vehicle)
        return cmd


@njit(cache=True)
def _cap_speeds(cmd, s, d, state, active, crashed, rows, line_of, offsets, follow_params, merge_params):
    """Lower the speed commands cmd[:, 1] of the cars `rows` to their `follow_speed_limits` and
    `merge_speed_limits` caps, in one call."""
    follow, merge = np.empty(rows.shape[0]), np.empty(rows.shape[0])
    _follow_caps(state, active, rows, follow_params, follow)
    _merge_caps(s, d, state, active, crashed, rows, line_of, offsets, merge_params, merge)
    for k in range(rows.shape[0]):
        cmd[k, 1] = min(cmd[k, 1], min(follow[k], merge[k]))


@njit(cache=True)
def _follow_caps(state, active, rows, params, out):
    """`follow_speed_limits` into `out`: per pair of cars the operations of its former numpy version, in the
    same order, so that the caps are the same to the bit."""
    car_length, reach, band, gain, gap0 = params[0], params[1], params[2], params[3], params[4]
    for k in range(rows.shape[0]):
        i = rows[k]
        c, s = np.cos(state[i, 4]), np.sin(state[i, 4])
        cap = np.inf
        for j in range(state.shape[0]):
            if j == i or not active[j]:
                continue
            dx, dy = state[j, 0] - state[i, 0], state[j, 1] - state[i, 1]
            along = c * dx + s * dy
            lateral = -s * dx + c * dy
            if along > 0.0 and along < reach and abs(lateral) < band:
                lead = state[j, 3] * np.cos(state[j, 4] - state[i, 4])
                cap = min(cap, lead + gain * (along - car_length - gap0))
        out[k] = max(cap, 0.0)


@njit(cache=True)
def _merge_caps(s, d, state, active, crashed, rows, line_of, offsets, params, out):
    # the follow constants come in `params`, not as globals, so that numba's cache never holds stale ones
    ds, car_length, reach, band = params[0], params[1], params[2], params[3]
    gain, gap0, step = params[4], params[5], params[6]
    n = s.shape[0]
    length = offsets.shape[1] * ds
    samples = int(reach / step) + 1
    for k in range(rows.shape[0]):
        i = rows[k]
        a = line_of[i]
        cap = np.inf
        for j in range(n):
            if a < 0 or j == i or not active[j]:
                continue
            gap = s[j] - s[i]
            gap -= length * np.floor((gap + 0.5 * length) / length)
            if gap <= 0.0 or gap >= reach:
                continue
            conflict = abs(interp_periodic(offsets[a], ds, s[j]) - d[j]) < band
            b = -1 if crashed[j] else line_of[j]
            if not conflict and b >= 0:
                for m in range(samples):
                    at = s[j] + m * step
                    if abs(interp_periodic(offsets[a], ds, at) - interp_periodic(offsets[b], ds, at)) < band:
                        conflict = True
                        break
            if conflict:
                lead = state[j, 3] * np.cos(state[j, 4] - state[i, 4])
                cap = min(cap, lead + gain * (gap - car_length - gap0))
        out[k] = max(cap, 0.0)


@njit(cache=True)
def _drive(states, line_id, kind, factor, s_warm, starts, counts, ds, xy, speed, gains, out):
    lookahead, lookahead_gain, min_lookahead = gains[0], gains[1], gains[2]
    k_stanley, softening, lf, lr, s_min, s_max = gains[3], gains[4], gains[5], gains[6], gains[7], gains[8]
    wheelbase = lf + lr
    for i in range(states.shape[0]):
        line = line_id[i]
        grid = xy[starts[line] : starts[line] + counts[line]]
        line_speed = speed[starts[line] : starts[line] + counts[line]]
        step = ds[line]
        max_walk = int(np.ceil(WARM_START_WALK_M / step))
        x, y, v, psi = states[i, 0], states[i, 1], states[i, 3], states[i, 4]
        c, s = np.cos(psi), np.sin(psi)
        if kind[i] == 0:  # pure pursuit from the rear axle
            rx, ry = x - lr * c, y - lr * s
            s_near, _ = project_point_local(grid, step, rx, ry, s_warm[i], max_walk)
            l_d = max(lookahead + lookahead_gain * max(v, 0.0), min_lookahead)
            tx = interp_periodic(grid[:, 0], step, s_near + l_d)
            ty = interp_periodic(grid[:, 1], step, s_near + l_d)
            dx, dy = tx - rx, ty - ry
            lateral = -s * dx + c * dy
            delta = np.arctan(2.0 * wheelbase * lateral / max(dx * dx + dy * dy, 1e-9))
        else:  # Stanley from the front axle
            fx, fy = x + lf * c, y + lf * s
            s_near, e = project_point_local(grid, step, fx, fy, s_warm[i], max_walk)
            hx, hy = tangent_at(grid, step, s_near)
            heading_error = np.arctan2(c * hy - s * hx, c * hx + s * hy)
            delta = heading_error - np.arctan(k_stanley * e / (softening + max(v, 0.0)))
        s_warm[i] = s_near
        out[i, 0] = min(max(delta, s_min), s_max)
        out[i, 1] = factor[i] * interp_periodic(line_speed, step, s_near)
