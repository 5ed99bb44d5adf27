"""Scripted opponents that change race lines at random moments: the overtaking task with
`OvertakeTask.line_changes` > 0.

A scripted car that holds its line gives its future away: its present pose and speed and the line it is on
fix the next 0.6 s. A car that may move to another line at any moment does not, so a forecast of it can tell
an agent something that its present state cannot. `LineChangingCars` drives the opponents as `ScriptedCars`
does and, at the moments of a Poisson process of `rate` per second of the time a car holds a line, moves one
car to another line, drawn uniformly from the others.

A change takes `CHANGE_SECONDS`. The car's pure-pursuit or Stanley controller follows a line that moves
across in `CHANGE_STEPS` steps, each a blend of the two lines' offsets from the centerline with a weight that
rises as a smoothstep in time (`blend_line`). Switching the controller to the new line at once would hand it a
step of up to a metre, which it answers with an overshoot of half a metre and several swerves.

The moments and the lines come from a generator of the object's own, which `copy` copies: a copy of the race
(`f1race_env.predictions.TrueFuture`) sees the same changes coming, and simulating it ahead draws nothing
from the original.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Sequence

import numpy as np

from f1race_env.controllers import ScriptedCars, line_offsets
from f1race_env.path import ClosedPath
from f1race_env.racelines import RaceLine, profile_limits, velocity_profile
from f1race_env.vehicle import VehicleParams

#: Seconds a line change takes.
CHANGE_SECONDS = 1.0
#: Steps of a change: the line the controller follows moves across in this many steps (about 0.1 m each).
CHANGE_STEPS = 10
#: Blended lines by (from, to, step), built once per process.
_BLENDS: dict[tuple[RaceLine, RaceLine, int], RaceLine] = {}


def change_weight(step: int) -> float:
    """How far across (0 to 1) the line of `step` (0 to `CHANGE_STEPS`) of a change lies: a smoothstep."""
    u = step / CHANGE_STEPS
    return u * u * (3.0 - 2.0 * u)


def blend_line(origin: RaceLine, target: RaceLine, step: int, vehicle: VehicleParams) -> RaceLine:
    """The line of `step` of a change from `origin` to `target` (two lines of one track): offsets from the
    centerline `change_weight(step)` of the way from `origin`'s to `target`'s (the smoothstep is symmetric,
    so the change back shares it), with its own speed profile for `vehicle`. Built once, then cached."""
    if target.name < origin.name:  # the same line as step CHANGE_STEPS - step of the change back: build it once
        origin, target, step = target, origin, CHANGE_STEPS - step
    key = (origin, target, step)
    if key not in _BLENDS:
        track = origin.track
        w = change_weight(step)
        offsets = (1.0 - w) * line_offsets(origin) + w * line_offsets(target)
        keep = np.arange(0, len(track.s_grid), max(1, int(round(0.25 / track.ds))))  # a point every 0.25 m
        path = ClosedPath(track.to_cartesian(track.s_grid[keep], offsets[keep]), resolution=track.ds)
        name = f"{origin.name}-to-{target.name}-{step}"
        _BLENDS[key] = RaceLine(name, track, path, velocity_profile(path, **profile_limits(vehicle)))
    return _BLENDS[key]


class LineChangingCars:
    """`cars` (a `ScriptedCars` of a race of `n_cars`) changing to another of `lines` `rate` times a second
    each, on average over the time a car holds a line, at moments drawn from `rng` (see the module
    docstring).

    It has the interface of `ScriptedCars` that the env and the oracle use: `inputs`, `reset`, `copy`,
    `specs` and `rows`.
    """

    def __init__(
        self,
        cars: ScriptedCars,
        n_cars: int,
        lines: Sequence[RaceLine],
        rate: float,
        rng: np.random.Generator,
    ):
        lines = list(dict.fromkeys(lines))  # each line once
        if len(lines) < 2:
            raise ValueError(f"line changes need at least two race lines to change between, got {lines}")
        if not (np.isfinite(rate) and rate > 0):
            raise ValueError(f"rate must be a finite number of line changes per second > 0, got {rate!r}")
        m = len(cars.specs)
        self.cars = cars
        self.n_cars = int(n_cars)
        self.lines = lines
        self.rate = float(rate)
        self.rng = rng
        #: the line each car holds, or is changing from
        self.origin = [spec.line for spec in cars.specs]
        #: the line each car is changing to (None: it holds `origin`)
        self.target: list[RaceLine | None] = [None] * m
        #: the step of each car's change (0 while it holds its line)
        self.step = np.zeros(m, dtype=np.int64)
        #: the simulated time (s) of each car's next event: the start of its next change, or its change's
        #: next step
        self.next_event = self.rng.exponential(1.0 / self.rate, size=m)
        #: line changes begun so far, over all cars
        self.changes = 0

    @property
    def specs(self) -> list:
        """Each car's current `DriverSpec` (its line is the one its controller follows now)."""
        return self.cars.specs

    @property
    def rows(self) -> np.ndarray:
        return self.cars.rows

    def copy(self) -> LineChangingCars:
        """An independent copy: the same changes to come, its own generator and drivers."""
        clone = copy.copy(self)
        clone.cars = self.cars.copy()
        clone.rng = copy.deepcopy(self.rng)
        clone.origin, clone.target = list(self.origin), list(self.target)
        clone.step, clone.next_event = self.step.copy(), self.next_event.copy()
        return clone

    def reset(self, states: np.ndarray) -> None:
        """Locate every car on its line (call after placing the cars)."""
        self.cars.reset(states)

    def inputs(self, sim, action_type: str) -> np.ndarray:
        """Move on the changes due by `sim.time`, then the scripted cars' inputs (`ScriptedCars.inputs`)."""
        due = np.flatnonzero(self.next_event <= sim.time)
        if len(due):
            self._advance(due)
        return self.cars.inputs(sim, action_type)

    def _advance(self, due: np.ndarray) -> None:
        """Start a change for the cars `due` (indices into `specs`) that hold their lines, step the others'
        changes on, and rebuild the drivers on the lines they follow now."""
        specs = list(self.cars.specs)
        vehicle = self.cars.drivers.vehicle
        for k in due:
            if self.target[k] is None:
                others = [line for line in self.lines if line is not self.origin[k]]
                self.target[k] = others[int(self.rng.integers(len(others)))]
                self.changes += 1
            self.step[k] += 1
            if self.step[k] < CHANGE_STEPS:
                line = blend_line(self.origin[k], self.target[k], int(self.step[k]), vehicle)
                self.next_event[k] += CHANGE_SECONDS / CHANGE_STEPS
            else:  # arrived: hold the new line until the next change
                line, self.origin[k], self.target[k], self.step[k] = self.target[k], self.target[k], None, 0
                self.next_event[k] += self.rng.exponential(1.0 / self.rate)
            specs[k] = dataclasses.replace(specs[k], line=line)
        old = self.cars
        self.cars = ScriptedCars(specs, old.rows, self.n_cars, vehicle, old.follow)
        carry_warm_starts(old, self.cars)


def carry_warm_starts(old: ScriptedCars, new: ScriptedCars) -> None:
    """Start `new`'s drivers (the same cars, some on other lines) from `old`'s: each car's arc length on its
    old line, scaled to the length of its new one. Neighbouring lines of a change lie 0.1 m apart, so this is
    within the drivers' local search (`WARM_START_WALK_M`) of the car, and saves a fresh projection (a k-d
    tree query and Newton steps per car, `ScriptedCars.reset`) at every step of a change."""
    scale = [b.line.length / a.line.length for a, b in zip(old.specs, new.specs, strict=True)]
    new.drivers._s[:] = old.drivers.line_progress * np.array(scale)
