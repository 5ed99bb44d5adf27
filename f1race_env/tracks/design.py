"""Design the built-in circuits from straights, arcs and clothoid ramps, and write them as F1TENTH CSVs.

Run `python -m f1race_env.tracks.design` to regenerate `f1race_env/tracks/*.csv` (byte for byte), or
`python -m f1race_env.tracks.design --check` to verify the committed files without writing.

A circuit is a list of pieces along which the curvature changes linearly (a clothoid) or stays constant
(a straight or an arc), so the curvature is continuous everywhere. `turn(angle, radius)` is an arc with a
clothoid ramp in and out. The total turning is exactly +-360 degrees, and two straights marked `adjust`
are lengthened or shortened so that the loop closes exactly (the end point is affine in their lengths).
The centerline is then sampled every ~0.4 m, rounded to micrometres and written with 1.1 m widths.
"""

from __future__ import annotations

import argparse
import filecmp
import math
import sys
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from f1race_env.io import write_centerline_csv
from f1race_env.track import Track
from f1race_env.tracks.validate import check_track

TRACK_DIR = Path(__file__).resolve().parent
HALF_WIDTH = 1.1  # 2.2 m wide, as the F1TENTH collection's tracks
SPACING = 0.4  # metres between stored points
_STEP = 0.01  # integration step (Simpson) in metres


@dataclass(frozen=True)
class Piece:
    """Curvature ramps linearly from the previous piece's end value to `kappa_end` over `length`."""

    length: float
    kappa_end: float
    adjust: bool = False


def straight(length: float, adjust: bool = False) -> list[Piece]:
    """A straight (the previous piece must end with zero curvature)."""
    return [Piece(length, 0.0, adjust)]


def turn(angle_deg: float, radius: float, ramp: float | None = None) -> list[Piece]:
    """A corner of `angle_deg` (positive = left) at `radius`, entered and left through clothoid ramps.

    `ramp` is the length of each ramp (default 30 % of the corner's nominal arc length, split in two).
    """
    angle = math.radians(abs(angle_deg))
    kappa = math.copysign(1.0 / radius, angle_deg)
    ramp = 0.15 * radius * angle if ramp is None else ramp
    arc = radius * angle - ramp  # the two ramps together turn as much as one arc of length `ramp`
    if arc < 0:
        raise ValueError(f"ramp {ramp} m too long for a {angle_deg} deg turn of radius {radius} m")
    return [Piece(ramp, kappa), Piece(arc, kappa), Piece(ramp, 0.0)]


def _layout(pieces: list[Piece]):
    """Piece starts, lengths and curvatures at piece starts / ends, and the heading at piece starts."""
    length = np.array([p.length for p in pieces])
    k1 = np.array([p.kappa_end for p in pieces])
    k0 = np.concatenate([[0.0], k1[:-1]])
    start = np.concatenate([[0.0], np.cumsum(length)[:-1]])
    heading0 = np.concatenate([[0.0], np.cumsum(0.5 * (k0 + k1) * length)[:-1]])
    return start, length, k0, k1, heading0


def _heading(pieces: list[Piece], s: np.ndarray) -> np.ndarray:
    """Exact heading (the integral of the piecewise-linear curvature) at arc lengths s."""
    start, length, k0, k1, heading0 = _layout(pieces)
    i = np.clip(np.searchsorted(start, s, side="right") - 1, 0, len(pieces) - 1)
    u = s - start[i]
    slope = np.divide(k1[i] - k0[i], length[i], out=np.zeros_like(u), where=length[i] > 0)
    return heading0[i] + k0[i] * u + 0.5 * slope * u * u


def _positions(pieces: list[Piece], s: np.ndarray) -> np.ndarray:
    """Points (len(s), 2) at increasing arc lengths s, starting from the origin heading along +x."""
    total = sum(p.length for p in pieces)
    bounds = np.concatenate([[0.0], np.cumsum([p.length for p in pieces])])
    fine = np.unique(np.concatenate([np.arange(0.0, total, _STEP), bounds, s]))
    mid = 0.5 * (fine[:-1] + fine[1:])
    direction = [np.exp(1j * _heading(pieces, x)) for x in (fine[:-1], mid, fine[1:])]
    step = np.diff(fine) * (direction[0] + 4.0 * direction[1] + direction[2]) / 6.0
    z = np.concatenate([[0.0], np.cumsum(step)])
    z = z[np.searchsorted(fine, s)]
    return np.column_stack([z.real, z.imag])


def close_loop(pieces: list[Piece]) -> list[Piece]:
    """Adjust the two straights marked `adjust` so that the loop ends where it starts."""
    start, length, k0, k1, _ = _layout(pieces)
    total_turn = float(np.sum(0.5 * (k0 + k1) * length))
    if abs(abs(total_turn) - 2.0 * math.pi) > 1e-9:
        raise ValueError(f"the turns add up to {math.degrees(total_turn):.6f} deg, not +-360")
    adjust = [i for i, p in enumerate(pieces) if p.adjust]
    if len(adjust) != 2:
        raise ValueError(f"mark exactly two straights with adjust=True, got {len(adjust)}")
    total = float(length.sum())
    gap = -_positions(pieces, np.array([total]))[0]
    dirs = np.column_stack([np.exp(1j * _heading(pieces, start[i : i + 1])).view(np.float64) for i in adjust])
    delta = np.linalg.solve(dirs, gap)
    closed = list(pieces)
    for i, d in zip(adjust, delta, strict=True):
        closed[i] = replace(pieces[i], length=pieces[i].length + float(d))
        if closed[i].length < 1.0:
            raise ValueError(f"closing the loop needs piece {i} to be {closed[i].length:.2f} m long")
    return closed


def build(name: str) -> Track:
    """The designed Track `name` (closed, sampled every ~0.4 m, rounded to micrometres, validated)."""
    pieces = close_loop(DESIGNS[name]())
    total = sum(p.length for p in pieces)
    n = round(total / SPACING)
    xy = np.round(_positions(pieces, np.arange(n) * (total / n)), 6) + 0.0  # + 0.0 turns -0.0 into 0.0
    return check_track(Track(xy, HALF_WIDTH, HALF_WIDTH, name=name))


# --- the circuits ----------------------------------------------------------------------------------


def sweeper() -> list[Piece]:
    """Fast sweeping bends of 12 to 30 m radius, some linked into esses, and few straights."""
    return [
        *straight(50, adjust=True),
        *turn(60, 20),
        *turn(-30, 25),
        *turn(80, 15),
        *straight(25),
        *turn(40, 30),
        *turn(-50, 18),
        *turn(90, 12),
        *straight(35),
        *turn(45, 22),
        *turn(-25, 30),
        *turn(70, 16),
        *straight(20, adjust=True),
        *turn(80, 14),
        *straight(10),
    ]


def hairpin() -> list[Piece]:
    """Long straights joined by three tight hairpins (radius 2.5 to 3.5 m) and two 6 m corners."""
    return [
        *straight(70, adjust=True),
        *turn(180, 3.0),
        *straight(50),
        *turn(-180, 2.5),
        *straight(50),
        *turn(180, 3.5),
        *straight(50),
        *turn(-30, 15),
        *turn(30, 15),
        *straight(30),
        *turn(90, 6),
        *straight(10, adjust=True),
        *turn(90, 6),
        *straight(10),
    ]


def chicane() -> list[Piece]:
    """Technical: two chicanes, S-bends and a run of esses (radius 4.5 to 7 m) between 90 degree corners."""
    return [
        *straight(40, adjust=True),
        *turn(45, 4.5),
        *turn(-90, 4.5),
        *turn(45, 4.5),
        *straight(40),
        *turn(90, 8),
        *straight(20),
        *turn(-60, 6),
        *turn(60, 6),
        *straight(20, adjust=True),
        *turn(90, 8),
        *straight(25),
        *turn(-40, 5),
        *turn(80, 5),
        *turn(-40, 5),
        *straight(25),
        *turn(50, 7),
        *turn(-50, 7),
        *turn(50, 7),
        *turn(-50, 7),
        *straight(25),
        *turn(90, 10),
        *straight(30),
        *turn(-35, 6),
        *turn(35, 6),
        *straight(10),
        *turn(90, 9),
        *straight(20),
    ]


def speedway() -> list[Piece]:
    """A 170 m straight into a heavy braking zone at a 3.5 m hairpin, then a flowing return."""
    return [
        *straight(170, adjust=True),
        *turn(180, 3.5),
        *straight(20),
        *turn(-60, 12),
        *turn(60, 12),
        *straight(30),
        *turn(-40, 20),
        *turn(40, 20),
        *straight(80),
        *turn(90, 9),
        *straight(10, adjust=True),
        *turn(90, 9),
        *straight(10),
    ]


DESIGNS = {"sweeper": sweeper, "hairpin": hairpin, "chicane": chicane, "speedway": speedway}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="compare with the committed files, write nothing")
    args = parser.parse_args(argv)
    stale = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in DESIGNS:
            track = build(name)
            out = Path(tmp) / f"{name}.csv"
            write_centerline_csv(out, track)
            target = TRACK_DIR / f"{name}.csv"
            same = target.exists() and filecmp.cmp(out, target, shallow=False)
            radius = 1.0 / np.abs(track.curvature_grid).max()
            status = "unchanged" if same else "CHANGED"
            print(f"{name:10s} {track.length:6.1f} m  min radius {radius:5.2f} m  {status}")
            if not same:
                stale.append(name)
                if not args.check:
                    write_centerline_csv(target, track)
    return 1 if args.check and stale else 0


if __name__ == "__main__":
    sys.exit(main())
