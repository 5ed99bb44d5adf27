"""What each car observes: a flat float32 feature vector, optional LiDAR ranges, or both.

One numba pass fills the features of every car at once (no Python loop per car). Layout of the feature
vector (`Observer.feature_names`), all in SI units, in the car's own frame where relative:

=====  ==================  ===========================================================  =====================
index  name                meaning                                                      bounds (clipped)
=====  ==================  ===========================================================  =====================
0      speed               longitudinal speed v (m/s)                                   [v_min, v_max]
1      yaw_rate            psi_dot (rad/s)                                              [-10, 10]
2      slip                slip angle beta at the CoG (rad)                             [-pi/2, pi/2]
3      steering            steering angle delta (rad)                                   [s_min, s_max]
4      offset              Frenet offset d from the centerline, + left (m)              [-D, D]
5      heading_error       yaw minus centerline heading, wrapped (rad)                  [-pi, pi]
6      room_left           distance from the CoG to the left edge, width_left - d (m)   [-D, 2 D]
7      room_right          distance to the right edge, width_right + d (m)              [-D, 2 D]
8..    curvature_<x>m      centerline curvature x metres ahead of the car (1/m)         [-2, 2]
then   per opponent slot   present (1/0), dx, dy (m, car frame: x ahead, y left),       [0, 1], [-R, R],
       k = 0..K-1          dheading = their yaw - own yaw (rad), dspeed = v_j - v (m/s) [-pi, pi], [-dv, dv]
=====  ==================  ===========================================================  =====================

D = widest track half-width + 1 m (a stopped car can lie partly off the track), R = `opponent_range`,
dv = v_max - v_min. The opponent slots hold the K nearest other cars that are still in the race (crashed
cars that stay on track as obstacles count), nearest first, up to `opponent_range` metres away. An empty
slot holds the padding value [0, R, 0, 0, 0]: "absent", as if a car at standstill relative to us sat R
metres straight ahead. Values outside the bounds are clipped into them.

LiDAR (`f1race_env.lidar.Lidar`): `n_beams` ranges in [0, max_range] over `fov` radians centred on the
heading, seeing both walls and the other cars; the Gaussian noise is drawn from the generator passed to
`Observer.observe` (the env's seeded `np_random`), so it repeats for a seed and differs between episodes.

Observation kinds (`OBSERVATION_TYPES`): ``"state"`` the feature vector, ``"lidar"`` the ranges only,
``"state+lidar"`` both concatenated into one flat Box (features first), ``"dict"`` a Dict space with keys
``"state"`` and ``"lidar"``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np
from gymnasium import spaces
from numba import njit

from f1race_env.lidar import Lidar
from f1race_env.path import interp_periodic
from f1race_env.track import Track
from f1race_env.vehicle import VehicleParams, wrap_angle

OBSERVATION_TYPES = ("state", "lidar", "state+lidar", "dict")
SELF_FEATURES = (
    "speed",
    "yaw_rate",
    "slip",
    "steering",
    "offset",
    "heading_error",
    "room_left",
    "room_right",
)
OPPONENT_FEATURES = ("present", "dx", "dy", "dheading", "dspeed")
#: One car's row of the global state (`Observer.global_state`): world position (m), yaw as cos and sin,
#: speed, yaw rate, slip, steering, Frenet s as a fraction of the lap, offset d (m), still racing (1/0).
GLOBAL_FEATURES = (
    "x",
    "y",
    "cos_yaw",
    "sin_yaw",
    "speed",
    "yaw_rate",
    "slip",
    "steering",
    "lap_fraction",
    "offset",
    "racing",
)
DEFAULT_CURVATURE_DISTANCES = (0.0, 1.0, 2.0, 4.0, 8.0)
YAW_RATE_MAX = 10.0
SLIP_MAX = 0.5 * math.pi
CURVATURE_MAX = 2.0
OFF_TRACK_ALLOWANCE = 1.0


@dataclass(frozen=True)
class LidarConfig:
    """LiDAR settings: beams, field of view (rad), range (m) and range noise std (m)."""

    n_beams: int = 1080
    fov: float = 4.7
    max_range: float = 30.0
    noise_std: float = 0.01


def lidar_config(value: LidarConfig | dict | bool | None) -> LidarConfig | None:
    """Normalise a `lidar=` argument: a LidarConfig, a dict of its fields, True (defaults) or None/False."""
    if value is None or value is False:
        return None
    if value is True:
        return LidarConfig()
    if isinstance(value, LidarConfig):
        return value
    if isinstance(value, dict):
        known = set(asdict(LidarConfig()))
        unknown = set(value) - known
        if unknown:
            raise ValueError(f"unknown LiDAR settings {sorted(unknown)}; expected some of {sorted(known)}")
        return LidarConfig(**value)
    raise TypeError(f"lidar must be a LidarConfig, a dict, a bool or None, got {type(value).__name__}")


class Observer:
    """Builds the observation space of one car and the observations of all cars.

    The settings come validated from a `RaceConfig` (its fields of the same names).

    Args:
        track: the track (centerline geometry and widths).
        vehicle: `VehicleParams` (speed and steering bounds, car size for the LiDAR).
        kind: one of `OBSERVATION_TYPES`.
        lidar: LiDAR settings of the LiDAR kinds (None: `LidarConfig()`); None for ``"state"``.
        curvature_distances: distances ahead (m, >= 0) at which the centerline curvature is observed.
        observed_opponents: K, the number of opponent slots (>= 0).
        opponent_range: R, how far (m) an opponent can be and still fill a slot.
    """

    def __init__(
        self,
        track: Track,
        vehicle: VehicleParams,
        kind: str = "state",
        lidar: LidarConfig | None = None,
        curvature_distances: Sequence[float] = DEFAULT_CURVATURE_DISTANCES,
        observed_opponents: int = 3,
        opponent_range: float = 20.0,
    ):
        config = None if kind == "state" else lidar or LidarConfig()
        dists = np.asarray(curvature_distances, dtype=np.float64).reshape(-1)
        k = int(observed_opponents)
        self.kind = kind
        self.track = track
        self.vehicle = vehicle
        self.lidar_config = config
        self.curvature_distances = dists
        self.observed_opponents = k
        self.opponent_range = float(opponent_range)
        names = list(SELF_FEATURES) + [f"curvature_{x:g}m" for x in dists]
        names += [f"opp{j}_{f}" for j in range(k) for f in OPPONENT_FEATURES]
        self.feature_names = tuple(names)
        self.n_features = len(names)
        self._bounds = self._feature_bounds()
        grids = (track.heading_grid, track.curvature_grid, track.width_left_grid, track.width_right_grid)
        self._grids = np.ascontiguousarray(np.stack(grids))
        self._params = np.array([track.ds, self.opponent_range])
        # scratch of `_features`: the nearest opponents' indices and squared distances
        self._near = (np.empty(max(k, 1), dtype=np.int64), np.empty(max(k, 1)))
        self.lidar = None
        if config is not None:
            self.lidar = Lidar(track, config.n_beams, config.fov, config.max_range, config.noise_std, vehicle)

    # --- spaces ---------------------------------------------------------------------------------
    def _feature_bounds(self) -> np.ndarray:
        v = self.vehicle
        widest = max(self.track.width_left_grid.max(), self.track.width_right_grid.max())
        half = float(widest) + OFF_TRACK_ALLOWANCE
        low = [v.v_min, -YAW_RATE_MAX, -SLIP_MAX, v.s_min, -half, -math.pi, -half, -half]
        high = [v.v_max, YAW_RATE_MAX, SLIP_MAX, v.s_max, half, math.pi, 2 * half, 2 * half]
        low += [-CURVATURE_MAX] * len(self.curvature_distances)
        high += [CURVATURE_MAX] * len(self.curvature_distances)
        r, dv = self.opponent_range, v.v_max - v.v_min
        low += [0.0, -r, -r, -math.pi, -dv] * self.observed_opponents
        high += [1.0, r, r, math.pi, dv] * self.observed_opponents
        # float32 bounds, kept as float64 copies of the float32 values so that clipping lands inside them
        return np.ascontiguousarray(np.array([low, high], dtype=np.float32).astype(np.float64))

    def _state_box(self) -> spaces.Box:
        low, high = self._bounds.astype(np.float32)
        return spaces.Box(low, high, dtype=np.float32)

    def _lidar_box(self) -> spaces.Box:
        c = self.lidar_config
        return spaces.Box(0.0, np.float32(c.max_range), shape=(c.n_beams,), dtype=np.float32)

    def make_space(self) -> spaces.Space:
        """A new observation space object for one car."""
        if self.kind == "state":
            return self._state_box()
        if self.kind == "lidar":
            return self._lidar_box()
        if self.kind == "dict":
            return spaces.Dict({"state": self._state_box(), "lidar": self._lidar_box()})
        state, lidar = self._state_box(), self._lidar_box()
        return spaces.Box(
            np.concatenate([state.low, lidar.low]), np.concatenate([state.high, lidar.high]), dtype=np.float32
        )

    # --- observing ------------------------------------------------------------------------------
    def features(self, sim, out: np.ndarray | None = None) -> np.ndarray:
        """Feature vectors (N, n_features) float32 of all cars of `sim` (into `out`'s first columns)."""
        if out is None:
            out = np.empty((sim.n_cars, self.n_features), dtype=np.float32)
        _features(
            sim.state,
            sim.s,
            sim.d,
            sim.active,
            self._grids,
            self._params,
            self.curvature_distances,
            self.observed_opponents,
            self._bounds,
            *self._near,
            out,
        )
        return out

    def observe(self, sim, rng: np.random.Generator | None):
        """Fresh observations of all cars: an (N, ...) float32 array, or a dict of them for ``"dict"``."""
        kind = self.kind
        if kind == "state":
            return self.features(sim)
        scan = self.lidar.scan(sim.state, sim.active, rng)
        if kind == "lidar":
            return scan
        if kind == "dict":
            return {"state": self.features(sim), "lidar": scan}
        out = np.empty((sim.n_cars, self.n_features + scan.shape[1]), dtype=np.float32)
        self.features(sim, out)
        out[:, self.n_features :] = scan
        return out

    # --- the global state (centralized critics) -----------------------------------------------
    def _global_bounds(self) -> np.ndarray:
        """(2, len(GLOBAL_FEATURES)) bounds of one car's global-state row, float32 values as float64."""
        v, track = self.vehicle, self.track
        half = float(max(track.width_left_grid.max(), track.width_right_grid.max())) + OFF_TRACK_ALLOWANCE
        (x0, y0), (x1, y1) = track.points.min(axis=0) - half, track.points.max(axis=0) + half
        low = [x0, y0, -1.0, -1.0, v.v_min, -YAW_RATE_MAX, -SLIP_MAX, v.s_min, 0.0, -half, 0.0]
        high = [x1, y1, 1.0, 1.0, v.v_max, YAW_RATE_MAX, SLIP_MAX, v.s_max, 1.0, half, 1.0]
        return np.array([low, high], dtype=np.float32).astype(np.float64)

    def make_state_space(self, n_cars: int) -> spaces.Box:
        """A new space of the global state of `n_cars` cars (`global_state`)."""
        low, high = np.tile(self._global_bounds(), (1, n_cars)).astype(np.float32)
        return spaces.Box(low, high, dtype=np.float32)

    def global_state(self, sim, racing: np.ndarray) -> np.ndarray:
        """The global state of all cars of `sim`, flat float32 (N * len(GLOBAL_FEATURES),), clipped into
        `make_state_space`: per car, in car order, the `GLOBAL_FEATURES`."""
        st = sim.state
        rows = np.stack(
            [
                st[:, 0],
                st[:, 1],
                np.cos(st[:, 4]),
                np.sin(st[:, 4]),
                st[:, 3],
                st[:, 5],
                st[:, 6],
                st[:, 2],
                np.mod(sim.s, self.track.length) / self.track.length,
                sim.d,
                racing.astype(np.float64),
            ],
            axis=1,
        )
        bounds = self._global_bounds()
        return np.clip(rows, bounds[0], bounds[1]).astype(np.float32).reshape(-1)

    def row(self, batch, i: int):
        """Car i's observation out of an `observe` result (a view: no copy)."""
        if self.kind == "dict":
            return {"state": batch["state"][i], "lidar": batch["lidar"][i]}
        return batch[i]


@njit(cache=True)
def _clip(value, lo, hi):
    """value clipped to [lo, hi] (NaN passes through)."""
    if value < lo:
        return lo
    if value > hi:
        return hi
    return value


@njit(cache=True)
def _features(state, s, d, visible, grids, params, dists, k_opp, bounds, near_j, near_d2, out):
    """Fill out[:, :n_features] (see the module docstring for the layout); near_j, near_d2 (>= k_opp,) are
    scratch."""
    n = state.shape[0]
    n_grid = grids.shape[1]
    ds = params[0]
    reach = params[1]
    heading = grids[0]
    curvature = grids[1]
    n_curv = dists.shape[0]
    base = 8 + n_curv
    lo = bounds[0]
    hi = bounds[1]
    for i in range(n):
        x, y, delta, v, psi, psi_dot, beta = (
            state[i, 0],
            state[i, 1],
            state[i, 2],
            state[i, 3],
            state[i, 4],
            state[i, 5],
            state[i, 6],
        )
        si = s[i]
        di = d[i]
        u = (si / ds) % n_grid
        g = int(math.floor(u))
        f = u - g
        h0 = heading[g % n_grid]
        h1 = heading[(g + 1) % n_grid]
        track_heading = h0 + f * wrap_angle(h1 - h0)
        out[i, 0] = _clip(v, lo[0], hi[0])
        out[i, 1] = _clip(psi_dot, lo[1], hi[1])
        out[i, 2] = _clip(beta, lo[2], hi[2])
        out[i, 3] = _clip(delta, lo[3], hi[3])
        out[i, 4] = _clip(di, lo[4], hi[4])
        out[i, 5] = _clip(wrap_angle(psi - track_heading), lo[5], hi[5])
        out[i, 6] = _clip(interp_periodic(grids[2], ds, si) - di, lo[6], hi[6])
        out[i, 7] = _clip(interp_periodic(grids[3], ds, si) + di, lo[7], hi[7])
        for m in range(n_curv):
            out[i, 8 + m] = _clip(interp_periodic(curvature, ds, si + dists[m]), lo[8 + m], hi[8 + m])
        if k_opp == 0:
            continue
        # the k nearest visible cars within reach, by insertion into a short sorted list
        count = 0
        for j in range(n):
            if j == i or not visible[j]:
                continue
            dx = state[j, 0] - x
            dy = state[j, 1] - y
            d2 = dx * dx + dy * dy
            if d2 > reach * reach:
                continue
            if count == k_opp and d2 >= near_d2[count - 1]:
                continue
            pos = count if count < k_opp else k_opp - 1
            while pos > 0 and near_d2[pos - 1] > d2:
                near_d2[pos] = near_d2[pos - 1]
                near_j[pos] = near_j[pos - 1]
                pos -= 1
            near_d2[pos] = d2
            near_j[pos] = j
            if count < k_opp:
                count += 1
        c = math.cos(psi)
        sn = math.sin(psi)
        for slot in range(k_opp):
            col = base + 5 * slot
            if slot < count:
                j = near_j[slot]
                dx = state[j, 0] - x
                dy = state[j, 1] - y
                out[i, col] = _clip(1.0, lo[col], hi[col])
                out[i, col + 1] = _clip(c * dx + sn * dy, lo[col + 1], hi[col + 1])
                out[i, col + 2] = _clip(-sn * dx + c * dy, lo[col + 2], hi[col + 2])
                out[i, col + 3] = _clip(wrap_angle(state[j, 4] - psi), lo[col + 3], hi[col + 3])
                out[i, col + 4] = _clip(state[j, 3] - v, lo[col + 4], hi[col + 4])
            else:
                out[i, col] = 0.0
                out[i, col + 1] = reach
                out[i, col + 2] = 0.0
                out[i, col + 3] = 0.0
                out[i, col + 4] = 0.0
