"""Where the cars start a race: a staggered grid, the grid in a random order, or random places on a line.

All three return full simulator states (N, 7) at rest (or at speed `v0`), facing along the track or line.
Randomness comes only from the generator passed in, so a seeded env reproduces its starts.

- ``"grid"``: car k in grid slot k. Slot k lies `row_spacing * k` metres behind the pole position
  (arc length `front_s` on the centerline), alternately `column_offset` metres left (even k) and right
  (odd k) of the centerline, pulled in where the track is too narrow for the car plus a margin.
- ``"shuffled_grid"``: the same slots, handed out in an order drawn from the generator.
- ``"random"``: cars spread around a closed line (the centerline unless another `ClosedPath` is given)
  at arc lengths drawn from the generator, any two at least `min_gap` metres apart along the line, in a
  random order. The cars sit on the line itself (lateral offset 0) and face along it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from f1race_env.path import ClosedPath
from f1race_env.sim import states_on_path
from f1race_env.track import Track
from f1race_env.vehicle import VehicleParams

START_KINDS = ("grid", "shuffled_grid", "random")

#: Clearance (m) kept between a grid car's body and the track edge when the column offset is pulled in.
GRID_MARGIN = 0.1


@dataclass(frozen=True)
class GridLayout:
    """Geometry of the starting grid (metres).

    Attributes:
        row_spacing: distance along the centerline between consecutive slots.
        column_offset: lateral distance of the slots from the centerline (even slots left, odd right).
        front_s: arc length of the pole position on the centerline.
        min_gap: smallest arc-length distance between two cars in a ``"random"`` start.
        v0: initial speed (m/s) of every car.
    """

    row_spacing: float = 1.5
    column_offset: float = 0.4
    front_s: float = 0.0
    min_gap: float = 1.5
    v0: float = 0.0

    def __post_init__(self) -> None:
        for name in ("row_spacing", "min_gap"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"GridLayout.{name} must be finite and > 0, got {value!r}")
        for name in ("column_offset", "v0"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"GridLayout.{name} must be finite and >= 0, got {value!r}")
        if not np.isfinite(self.front_s):
            raise ValueError(f"GridLayout.front_s must be finite, got {self.front_s!r}")


def max_grid_cars(length: float, layout: GridLayout) -> int:
    """How many grid slots fit on a loop of `length` metres: the last slot must stay `row_spacing` behind
    the pole position's slot, going round the loop."""
    return max(int(np.floor(length / layout.row_spacing + 1e-9)), 1)


def check_start_fits(
    kind: str, track: Track, n_cars: int, layout: GridLayout | None = None, line: ClosedPath | None = None
) -> None:
    """Raise ValueError, naming the length and the largest number of cars that fits, if `n_cars` cars do
    not fit in a start of `kind` (grid slots `row_spacing` apart, random places `min_gap` apart)."""
    layout = layout or GridLayout()
    if kind in ("grid", "shuffled_grid"):
        most = max_grid_cars(track.length, layout)
        if n_cars > most:
            raise ValueError(
                f"{n_cars} cars do not fit on a grid with slots {layout.row_spacing} m apart on track "
                f"{track.name!r} of {track.length:.1f} m: at most {most} fit; use fewer cars or a smaller "
                "GridLayout.row_spacing"
            )
    elif kind == "random":
        length = (track if line is None else line).length
        _check_random_fits(length, n_cars, layout.min_gap)


def _check_random_fits(length: float, n_cars: int, min_gap: float) -> None:
    if length - n_cars * min_gap <= 0:
        most = max(int(np.ceil(length / min_gap)) - 1, 0)
        raise ValueError(
            f"{n_cars} cars at least {min_gap} m apart do not fit on a loop of {length:.1f} m: at most {most} "
            "fit; use fewer cars or a smaller GridLayout.min_gap"
        )


def grid_slots(track: Track, n_cars: int, layout: GridLayout, vehicle: VehicleParams) -> tuple[np.ndarray, np.ndarray]:
    """Centerline (s, d) of the first `n_cars` grid slots."""
    k = np.arange(n_cars)
    s = track.wrap_s(layout.front_s - layout.row_spacing * k)
    clearance = 0.5 * vehicle.width + GRID_MARGIN
    left = np.minimum(layout.column_offset, np.maximum(track.width_left(s) - clearance, 0.0))
    right = np.minimum(layout.column_offset, np.maximum(track.width_right(s) - clearance, 0.0))
    d = np.where(k % 2 == 0, left, -right)
    return s, d


def random_arc_lengths(length: float, n_cars: int, min_gap: float, rng: np.random.Generator) -> np.ndarray:
    """`n_cars` arc lengths on a loop of `length` metres, pairwise at least `min_gap` apart, in random order.

    The gaps between consecutive cars are `min_gap` plus a uniformly random share (flat Dirichlet) of the
    free length, and the first car sits at a uniform position.
    """
    _check_random_fits(length, n_cars, min_gap)
    free = length - n_cars * min_gap
    gaps = min_gap + free * rng.dirichlet(np.ones(n_cars))
    s = np.mod(rng.uniform(0.0, length) + np.concatenate([[0.0], np.cumsum(gaps[:-1])]), length)
    return s[rng.permutation(n_cars)]


def start_states(
    kind: str,
    track: Track,
    n_cars: int,
    rng: np.random.Generator,
    vehicle: VehicleParams | None = None,
    layout: GridLayout | None = None,
    line: ClosedPath | None = None,
) -> np.ndarray:
    """Initial states (n_cars, 7) for a start of `kind` (see the module docstring)."""
    vehicle = vehicle or VehicleParams()
    layout = layout or GridLayout()
    if kind in ("grid", "shuffled_grid"):
        check_start_fits(kind, track, n_cars, layout)
        s, d = grid_slots(track, n_cars, layout, vehicle)
        if kind == "shuffled_grid":
            order = rng.permutation(n_cars)
            s, d = s[order], d[order]
        return states_on_path(track, s, d, layout.v0)
    if kind == "random":
        path = track if line is None else line
        s = random_arc_lengths(path.length, n_cars, layout.min_gap, rng)
        return states_on_path(path, s, 0.0, layout.v0)
    raise ValueError(f"unknown start kind {kind!r}; expected one of {START_KINDS}")
