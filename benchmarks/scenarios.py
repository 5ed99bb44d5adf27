"""The scenario grid of the motion-prediction dataset and its simulation into recorded traces.

A grid is race lines x drivers x speed factors on one track (the PCMP paper: 4 lines x 2 controllers x
3 speed factors = 24 traces). All traces of a grid run in ONE batched `RaceSim` (collisions off, crash mode
"ignore", so the cars are independent scenarios); every step's state is written into a preallocated array,
each trace ends once its car has covered `laps` centerline lengths, and a car that leaves the track fails
the whole generation (`OffTrackError`).

Recorded per step (`TRACE_COLUMNS`): x, y (CoG, m), theta (yaw, rad, continuous: never wrapped), v (m/s),
d (lateral offset from the centerline, m, + left), s (centerline arc length, m, in [0, track length)).
Step 0 is the start state; a trace of T states covers (T - 1) control periods.

Track specs are read by `f1race_env.tracks.get_track`, the one resolver the envs use too: a built-in name
(`f1race_env.tracks.list_tracks()`), the path of an F1TENTH centerline CSV, ``"generated-<seed>"`` for
`generate_track(seed)`, or a `Track` object.
"""

from __future__ import annotations

import hashlib
import itertools
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from f1race_env import vehicle
from f1race_env.controllers import DRIVER_KINDS, SPEED_FACTORS, DriverBatch, DriverSpec
from f1race_env.racelines import DEFAULT_OFFSET, RACELINE_KINDS, RaceLine, standard_lines
from f1race_env.sim import RaceSim, states_on_path
from f1race_env.track import Track
from f1race_env.tracks import generated_seed, get_track, list_tracks

TRACE_COLUMNS = ("x", "y", "theta", "v", "d", "s")
X, Y, THETA, V, D, S = range(len(TRACE_COLUMNS))
_CHECK_EVERY = 50  # steps between checks whether every trace has finished
#: Simulator modules whose source is fingerprinted into dataset cache keys (a change rebuilds the data).
SIMULATOR_MODULES = (
    "vehicle",
    "validation",
    "path",
    "track",
    "racelines",
    "controllers",
    "sim",
    "io",
    "history",
    "layout",
)
#: The dataset's modules (also fingerprinted, as when they were one file; keep in step with its imports).
DATASET_MODULES = (
    "benchmarks.scenarios",
    "benchmarks.dataset",
    "benchmarks.windows",
    "benchmarks.noise",
    "benchmarks.splits",
    "benchmarks.cache",
    "benchmarks.card",
)


class OffTrackError(RuntimeError):
    """A car of the scenario grid left the track (or did not finish its laps) while generating data."""


@dataclass(frozen=True)
class Scenario:
    """One trace of the grid: which line, which controller, which speed factor."""

    line: str
    driver: str
    speed: float

    @property
    def label(self) -> str:
        return f"{self.line}/{self.driver}/{self.speed:g}"


def scenario_grid(
    lines: Sequence[str] = RACELINE_KINDS,
    drivers: Sequence[str] = DRIVER_KINDS,
    speeds: Sequence[float] = SPEED_FACTORS,
) -> list[Scenario]:
    """All combinations, line-major then driver then speed (the order of the paper's sample table)."""
    for line in lines:
        if line not in RACELINE_KINDS:
            raise ValueError(f"unknown race line {line!r}; expected one of {RACELINE_KINDS}")
    for driver in drivers:
        if driver not in DRIVER_KINDS:
            raise ValueError(f"unknown driver {driver!r}; expected one of {DRIVER_KINDS}")
    for speed in speeds:
        if not 0.0 < float(speed) <= 2.0:
            raise ValueError(f"speed factors must lie in (0, 2], got {speed!r}")
    combos = itertools.product(lines, drivers, speeds)
    grid = [Scenario(line, driver, float(speed)) for line, driver, speed in combos]
    if not grid:
        raise ValueError("the scenario grid is empty: give at least one line, driver and speed factor")
    if len(set(grid)) != len(grid):
        raise ValueError("the scenario grid repeats a (line, driver, speed) combination")
    return grid


# --- tracks -----------------------------------------------------------------------------------------


def resolve_track(spec: str | os.PathLike | Track) -> Track:
    """The Track for a spec: `f1race_env.tracks.get_track` (built-in, CSV path, ``"generated-<seed>"``, Track)."""
    return get_track(spec)


def track_identity(spec: str | os.PathLike | Track, track: Track) -> dict:
    """What identifies the track in a cache key: its spec, its name and a hash of its centerline data.

    The hash covers the centerline points, both widths and the simulator's grid resolution, so an edited
    file (or a redesigned built-in) gets a new key while the same file under another path does not.
    """
    digest = hashlib.sha256()
    for arr in (track.points, track.point_width_right, track.point_width_left, np.array([track.ds])):
        data = np.ascontiguousarray(arr, dtype=np.float64)
        digest.update(str(data.shape).encode())
        digest.update(data.tobytes())
    if isinstance(spec, Track):
        kind, label = "object", spec.name
    elif isinstance(spec, str) and spec in list_tracks():
        kind, label = "builtin", spec
    elif generated_seed(spec) is not None:
        kind, label = "generated", spec
    else:
        kind, label = "file", Path(spec).name
    return {"kind": kind, "spec": label, "name": track.name, "centerline_sha256": digest.hexdigest()}


def code_fingerprint() -> str:
    """sha256 of the simulator sources and of the dataset modules: part of every dataset cache key."""
    from importlib.util import find_spec

    digest = hashlib.sha256()
    for name in [f"f1race_env.{m}" for m in SIMULATOR_MODULES] + list(DATASET_MODULES):
        spec = find_spec(name)
        if spec is None or spec.origin is None:
            raise ImportError(f"cannot locate the source of {name} to fingerprint it")
        digest.update(name.encode())
        digest.update(Path(spec.origin).read_bytes())
    return digest.hexdigest()


# --- simulation -------------------------------------------------------------------------------------


@dataclass
class Traces:
    """Recorded traces of a grid, concatenated: `data[offsets[i]:offsets[i + 1]]` is trace i.

    Attributes:
        data: (T_total, 6) float64, columns `TRACE_COLUMNS`.
        offsets: (n_traces + 1,) int64 row offsets.
        scenarios: the grid, one Scenario per trace.
        track: the Track.
        lap_times: (n_traces, ceil(laps)) s per completed lap (NaN where not completed), from the simulator.
    """

    data: np.ndarray
    offsets: np.ndarray
    scenarios: list[Scenario]
    track: Track
    lap_times: np.ndarray

    def __len__(self) -> int:
        return len(self.scenarios)

    def trace(self, i: int) -> np.ndarray:
        """(T_i, 6) recorded states of trace i."""
        return self.data[self.offsets[i] : self.offsets[i + 1]]

    @property
    def lengths(self) -> np.ndarray:
        """(n_traces,) number of recorded states per trace."""
        return np.diff(self.offsets)


def simulate_grid(
    track: Track,
    scenarios: Sequence[Scenario],
    laps: float = 2.0,
    dt: float = 0.01,
    integrator: str = "rk4",
    offset: float = DEFAULT_OFFSET,
    progress: bool | Callable[[int, int], None] = False,
    timings: dict | None = None,
    duration: float | None = None,
    race_line: RaceLine | None = None,
) -> Traces:
    """Drive every scenario for `laps` centerline lengths (or for `duration` seconds) in one batched
    simulation and record it.

    Each car starts on its line at s = 0, facing along it, at its scaled profile speed. A trace ends at the
    first step where the car's progress reaches `laps` track lengths (that state included); the batch runs
    until the last car is done. With `duration`, every trace instead holds round(duration / dt) + 1 states,
    however far its car got, so the dataset's size does not depend on the track's length. Raises
    `OffTrackError` if any car touches the track edge before its trace ends, or does not finish its laps
    within twice the profile's lap time.

    Args:
        duration: seconds recorded per trace; replaces `laps` when given.
        race_line: the "race" line to drive (e.g. a race-line file of the F1TENTH collection) instead of the
            minimum-curvature line.
        progress: True for a progress bar (tqdm if installed, else prints), or a callable(step, total).
        timings: if given, filled with wall-clock seconds of "lines" and "simulation".
    """
    if not (np.isfinite(laps) and laps > 0):
        raise ValueError(f"laps must be > 0, got {laps!r}")
    if duration is not None and not (np.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be a number of seconds > 0 or None, got {duration!r}")
    scenarios = list(scenarios)
    t0 = time.perf_counter()
    wanted = {sc.line for sc in scenarios}
    lines = standard_lines(track, offset=offset)
    if race_line is not None:
        lines["race"] = race_line
    lines = {k: v for k, v in lines.items() if k in wanted}
    t1 = time.perf_counter()
    specs = [DriverSpec(lines[sc.line], sc.driver, sc.speed) for sc in scenarios]
    n = len(specs)
    drivers = DriverBatch(specs)
    sim = RaceSim(track, n, dt=dt, integrator=integrator, collisions=False, crash_mode="ignore")
    start = np.concatenate(
        [states_on_path(sp.line.path, np.zeros(1), 0.0, sp.speed_factor * sp.line.speed_grid[0]) for sp in specs]
    )
    sim.reset(start)
    drivers.reset(sim.state)

    goal = laps * track.length if duration is None else np.inf
    expected = max(laps * sp.line.lap_time(sp.speed_factor) for sp in specs) if duration is None else duration
    max_steps = int(np.ceil(2.0 * expected / dt)) + 1000 if duration is None else int(round(duration / dt))
    # Per step only copies into preallocated arrays; ends and off-track events are found afterwards.
    # Every _CHECK_EVERY steps the cars past their goal leave the simulation.
    rows = max_steps + _CHECK_EVERY + 1
    states = np.empty((rows, n, sim.state.shape[1]))
    frenet = np.empty((rows, 2, n))  # d, s
    progress_m = np.empty((rows, n))
    off_track = np.empty((rows, n), dtype=np.bool_)
    states[0], frenet[0, 0], frenet[0, 1] = sim.state, sim.d, sim.s
    progress_m[0], off_track[0] = sim.progress, sim.off_track
    report = _progress(progress, int(np.ceil(expected / dt)))
    t = 0
    while True:
        for _ in range(_CHECK_EVERY):
            sim.step(drivers.act(sim.state))
            t += 1
            states[t] = sim.state
            frenet[t, 0] = sim.d
            frenet[t, 1] = sim.s
            progress_m[t] = sim.progress
            off_track[t] = sim.off_track
        if report is not None and t % 500 == 0:
            report(t)
        if duration is not None:
            if t >= max_steps:
                break
            continue
        finished = sim.active & (sim.progress >= goal)
        if finished.any():
            if finished.sum() == sim.active.sum():
                break
            sim.remove(np.flatnonzero(finished))  # a finished car costs no more projections
        if t >= max_steps:
            late = [sc.label for sc, p in zip(scenarios, sim.progress, strict=True) if p < goal]
            raise OffTrackError(
                f"on track {track.name!r}, {len(late)} trace(s) did not finish {laps:g} lap(s) in {t} steps "
                f"(twice the profile's time): {', '.join(late)}"
            )
    if report is not None:
        report(t, final=True)
    if duration is None:
        end = np.argmax(progress_m[: t + 1] >= goal, axis=0)  # the first state at the goal, per trace
    else:
        end = np.full(n, max_steps)
    length = end + 1
    ran = np.arange(t + 1)[:, None] <= end[None, :]
    left = off_track[: t + 1] & ran
    off = np.flatnonzero(left.any(axis=0))
    if len(off):
        first_off = np.argmax(left, axis=0)
        where = ", ".join(
            f"{scenarios[i].label} at step {first_off[i]} (s = {frenet[first_off[i], 1, i]:.1f} m, "
            f"d = {frenet[first_off[i], 0, i]:+.2f} m)"
            for i in off
        )
        raise OffTrackError(f"on track {track.name!r}, {len(off)} car(s) left the track: {where}")

    offsets = np.concatenate([[0], np.cumsum(length)]).astype(np.int64)
    data = np.empty((offsets[-1], len(TRACE_COLUMNS)))
    for i in range(n):
        rows = slice(offsets[i], offsets[i + 1])
        k = length[i]
        data[rows, X] = states[:k, i, vehicle.X]
        data[rows, Y] = states[:k, i, vehicle.Y]
        data[rows, THETA] = states[:k, i, vehicle.PSI]  # the simulator never wraps the yaw
        data[rows, V] = states[:k, i, vehicle.V]
        data[rows, D] = frenet[:k, 0, i]
        data[rows, S] = frenet[:k, 1, i]
    n_laps = int(np.ceil(laps)) if duration is None else max(1, max(len(times) for times in sim.lap_times))
    lap_times = np.full((n, n_laps), np.nan)
    for i, times in enumerate(sim.lap_times):
        m = min(n_laps, len(times))
        lap_times[i, :m] = times[:m]
    if timings is not None:
        timings["lines"] = t1 - t0
        timings["simulation"] = time.perf_counter() - t1
    return Traces(data, offsets, scenarios, track, lap_times)


class _Report:
    def __init__(self, fn, total):
        self.fn, self.total, self.bar, self.last = fn, total, None, 0
        if fn is True:
            try:
                from tqdm.auto import tqdm
            except ImportError:  # pragma: no cover - tqdm is in the dev environment
                tqdm = None
            if tqdm is not None:
                self.bar = tqdm(total=total, desc="simulating", unit="step", unit_scale=True, leave=False)
        self.next_print = total // 10

    def __call__(self, step: int, final: bool = False) -> None:
        if self.bar is not None:
            self.bar.total = max(self.bar.total, step)
            self.bar.update(step - self.last)
            self.last = step
            if final:
                self.bar.close()
        elif callable(self.fn):
            self.fn(step, self.total)
        elif final or step >= self.next_print:
            print(f"simulating: step {step} of about {self.total}", flush=True)
            self.next_print += max(1, self.total // 10)


def _progress(progress, total):
    if progress is False or progress is None:
        return None
    return _Report(progress, total)
