"""Read and write the F1TENTH racetracks collection's CSV formats.

- Centerline: comma-separated `# x_m, y_m, w_tr_right_m, w_tr_left_m`, one point a row, an open polyline
  that closes implicitly (a repeated closing point is tolerated).
- Race line: semicolon-separated `# s_m; x_m; y_m; psi_rad; kappa_radpm; vx_mps; ax_mps2` after two more
  comment lines; the last point repeats the first; psi is the heading from the x axis in [0, 2 pi).

Every problem in a file raises `TrackFileError`, whose message names the file, the 1-based line and the
problem. Writes are atomic (a temporary file in the same folder, then `os.replace`).
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Literal

import numpy as np

from f1race_env.path import polyline_self_intersection, repeats_first_point
from f1race_env.storage import atomic_write_text
from f1race_env.track import Track, TrackError

CENTERLINE_COLUMNS = ("x_m", "y_m", "w_tr_right_m", "w_tr_left_m")
RACELINE_COLUMNS = ("s_m", "x_m", "y_m", "psi_rad", "kappa_radpm", "vx_mps", "ax_mps2")
RACELINE_KEYS = ("s", "x", "y", "psi", "kappa", "vx", "ax")
MIN_POINTS = 4
_TWO_PI = 2.0 * math.pi


class TrackFileError(TrackError):
    """A malformed track or race-line file. `path`, `line` (1-based, or None) and `problem` are kept."""

    def __init__(self, path: str | os.PathLike, line: int | None, problem: str):
        self.path = os.fspath(path)
        self.line = line
        self.problem = problem
        where = f"{self.path}, line {line}" if line is not None else self.path
        super().__init__(f"{where}: {problem}")


# --- parsing ---------------------------------------------------------------------------------------


def _read_table(path: str | os.PathLike, sep: str, columns: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Numeric rows of a `sep`-separated file: (values (N, C), 1-based file line of each row (N,)).

    Skips blank lines and `#` comments, and accepts one un-commented header line naming `columns`.
    """
    rows: list[list[float]] = []
    lines: list[int] = []
    n_lines = 0
    with open(path, "rb") as fh:
        data = fh.read()
    try:
        text_lines = data.decode("utf-8-sig").splitlines()
    except UnicodeDecodeError as err:
        line = data[: err.start].count(b"\n") + 1
        raise TrackFileError(
            path,
            line,
            f"not UTF-8 text (byte {data[err.start]:#04x} at offset {err.start}); expected a UTF-8 or ASCII CSV file",
        ) from None
    for n_lines, raw in enumerate(text_lines, start=1):
        text = raw.strip()
        if not text or text.startswith("#"):
            continue
        fields = [f.strip() for f in text.split(sep)]
        if not rows and [f.lower() for f in fields] == list(columns):
            continue  # a header without the leading '#'
        if len(fields) != len(columns):
            hint = ""
            other = ";" if sep == "," else ","
            if len(fields) == 1 and other in text:
                hint = f" (found '{other}'; expected '{sep}' as the separator)"
            raise TrackFileError(
                path,
                n_lines,
                f"expected {len(columns)} '{sep}'-separated columns ({', '.join(columns)}), got {len(fields)}{hint}",
            )
        rows.append([_parse_field(path, n_lines, name, field) for name, field in zip(columns, fields, strict=True)])
        lines.append(n_lines)
    if not rows:
        what = "the file is empty" if n_lines == 0 else f"no data rows in {n_lines} line(s)"
        raise TrackFileError(path, n_lines + 1, f"{what}; expected rows of {', '.join(columns)}")
    return np.array(rows, dtype=np.float64), np.array(lines, dtype=np.int64)


def _parse_field(path: str | os.PathLike, line: int, column: str, field: str) -> float:
    try:
        value = float(field)
    except ValueError:
        raise TrackFileError(path, line, f"column {column}: {field!r} is not a number") from None
    if not math.isfinite(value):
        raise TrackFileError(path, line, f"column {column}: {field!r} is not a finite number")
    return value


def _drop_closing_row(xy: np.ndarray, *arrays: np.ndarray) -> tuple[np.ndarray, ...]:
    """Drop the last row of `xy` and of each array when it repeats the first point."""
    if repeats_first_point(xy):
        return tuple(a[:-1] for a in (xy, *arrays))
    return (xy, *arrays)


def _check_polyline(path: str | os.PathLike, xy: np.ndarray, lines: np.ndarray) -> None:
    """Enough points, no repeated neighbours, no self-crossing of the closed polyline `xy` (open list)."""
    if len(xy) < MIN_POINTS:
        raise TrackFileError(
            path,
            int(lines[-1]),
            f"only {len(xy)} distinct point(s); a closed track needs at least {MIN_POINTS}",
        )
    step = np.linalg.norm(np.diff(xy, axis=0, append=xy[:1]), axis=1)
    repeated = np.flatnonzero(step <= 1e-9)
    if len(repeated):
        i = int(repeated[0])
        j = (i + 1) % len(xy)
        raise TrackFileError(path, int(lines[j]), f"repeats the point of line {lines[i]} (zero-length segment)")
    crossing = polyline_self_intersection(xy)
    if crossing is not None:
        i, j = crossing
        n = len(xy)
        first = f"the segment from line {lines[i]} to line {lines[(i + 1) % n]}"
        second = f"the segment from line {lines[j]} to line {lines[(j + 1) % n]}"
        raise TrackFileError(path, int(lines[i]), f"the centerline intersects itself: {first} crosses {second}")


# --- centerline ------------------------------------------------------------------------------------


def read_centerline_csv(path: str | os.PathLike, name: str | None = None, resolution: float = 0.05) -> Track:
    """Load a Track from an F1TENTH centerline CSV (`x_m, y_m, w_tr_right_m, w_tr_left_m`).

    Args:
        path: the file, e.g. `Spielberg/Spielberg_centerline.csv` in a checkout of the collection.
        name: the track's name; defaults to the file stem.
        resolution: spacing of the Track's dense sampling (metres).
    """
    values, lines = _read_table(path, ",", CENTERLINE_COLUMNS)
    xy, widths, lines = _drop_closing_row(values[:, :2], values[:, 2:], lines)
    for col in range(2):
        bad = np.flatnonzero(widths[:, col] <= 0)
        if len(bad):
            k = int(bad[0])
            raise TrackFileError(
                path,
                int(lines[k]),
                f"column {CENTERLINE_COLUMNS[2 + col]} must be > 0, got {float(widths[k, col])!r}",
            )
    _check_polyline(path, xy, lines)
    try:
        return Track(
            xy,
            widths[:, 0],
            widths[:, 1],
            name=Path(path).stem if name is None else name,
            resolution=resolution,
        )
    except TrackError as err:
        raise TrackFileError(path, None, str(err)) from err


def write_centerline_csv(path: str | os.PathLike, track: Track) -> None:
    """Write `track`'s points and widths as an F1TENTH centerline CSV (open polyline, exact floats)."""
    rows = np.column_stack([track.points, track.point_width_right, track.point_width_left])
    _write_atomic(path, ["# " + ", ".join(CENTERLINE_COLUMNS)], rows, ", ")


# --- race line -------------------------------------------------------------------------------------


def read_raceline_csv(path: str | os.PathLike, psi_zero: Literal["auto", "x", "y"] = "auto") -> dict[str, np.ndarray]:
    """Load a race line CSV: arrays `s, x, y, psi, kappa, vx, ax`, one entry per row of the file.

    The rows are returned as stored, so the closing point (repeating the first) is the last entry.
    `psi` is returned as the heading from the x axis in [0, 2 pi). Files of the older TUM convention
    (psi from the y axis, heading = psi + pi/2, e.g. the collection's files without `_newconv`) are
    converted: `psi_zero="y"` says so, `"x"` takes psi as it is, and `"auto"` decides from the direction
    of travel of the points (an error if psi follows neither).
    """
    values, lines = _read_table(path, ";", RACELINE_COLUMNS)
    data = dict(zip(RACELINE_KEYS, values.T.copy(), strict=True))
    if len(values) < MIN_POINTS:
        raise TrackFileError(path, int(lines[-1]), f"only {len(values)} point(s); a race line needs {MIN_POINTS}")
    not_increasing = np.flatnonzero(np.diff(data["s"]) <= 0)
    if len(not_increasing):
        k = int(not_increasing[0]) + 1
        now, before = float(data["s"][k]), float(data["s"][k - 1])
        raise TrackFileError(path, int(lines[k]), f"s_m must increase along the file: {now!r} after {before!r}")
    if psi_zero == "auto":
        psi_zero = _psi_convention(path, data)
    elif psi_zero not in ("x", "y"):
        raise ValueError(f"psi_zero must be 'auto', 'x' or 'y', got {psi_zero!r}")
    offset = 0.5 * math.pi if psi_zero == "y" else 0.0
    data["psi"] = _wrap_2pi(data["psi"] + offset)
    return data


def _psi_convention(path: str | os.PathLike, data: dict[str, np.ndarray]) -> Literal["x", "y"]:
    """Whether psi is measured from the x axis or (TUM convention) the y axis, from the point steps."""
    dx, dy = np.diff(data["x"]), np.diff(data["y"])
    moving = np.hypot(dx, dy) > 1e-9
    chord = np.arctan2(dy, dx)[moving]
    mid_psi = np.angle(np.exp(1j * data["psi"][:-1]) + np.exp(1j * data["psi"][1:]))[moving]
    offset = float(np.angle(np.mean(np.exp(1j * (mid_psi - chord)))))
    tolerance = 0.35
    if abs(offset) < tolerance:
        return "x"
    if abs(offset + 0.5 * math.pi) < tolerance:
        return "y"
    raise TrackFileError(
        path,
        None,
        f"column psi_rad does not follow the direction of travel (mean offset {offset:.3f} rad; "
        "expected 0 for psi from the x axis or -pi/2 for psi from the y axis)",
    )


def write_raceline_csv(
    path: str | os.PathLike,
    s: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    psi: np.ndarray,
    kappa: np.ndarray,
    vx: np.ndarray,
    ax: np.ndarray,
    lap_length: float | None = None,
) -> None:
    """Write a race line CSV with the collection's 3 comment lines; psi is wrapped to [0, 2 pi).

    The arrays (N,) may already end with the closing point (x, y equal to the first); otherwise a closing
    row repeating the first point is appended at s = `lap_length` (default: s[-1] plus the chord back to
    the first point).
    """
    cols = [np.asarray(a, dtype=np.float64).reshape(-1) for a in (s, x, y, psi, kappa, vx, ax)]
    n = len(cols[0])
    for key, col in zip(RACELINE_KEYS, cols, strict=True):
        if len(col) != n:
            raise ValueError(f"{key} has {len(col)} entries, s has {n}")
        if not np.all(np.isfinite(col)):
            raise ValueError(f"{key} contains NaN or infinite values")
    if n < MIN_POINTS:
        raise ValueError(f"a race line needs at least {MIN_POINTS} points, got {n}")
    if np.any(np.diff(cols[0]) <= 0):
        raise ValueError("s must be strictly increasing")
    rows = np.column_stack(cols)
    rows[:, 3] = _wrap_2pi(rows[:, 3])
    if not repeats_first_point(rows[:, 1:3]):
        closing = rows[0].copy()
        chord = float(np.hypot(*(rows[0, 1:3] - rows[-1, 1:3])))
        closing[0] = rows[-1, 0] + chord if lap_length is None else float(lap_length)
        if not closing[0] > rows[-1, 0]:
            raise ValueError(f"lap_length {lap_length} must exceed the last s {rows[-1, 0]}")
        rows = np.vstack([rows, closing])
    header = [
        "# f1race race line",
        "# psi_rad: heading from the x axis in [0, 2 pi); the last point repeats the first",
        "# " + "; ".join(RACELINE_COLUMNS),
    ]
    _write_atomic(path, header, rows, "; ")


# --- helpers ---------------------------------------------------------------------------------------


def _wrap_2pi(angle: np.ndarray) -> np.ndarray:
    """Angles mapped onto [0, 2 pi) (np.mod alone can return 2 pi for tiny negative inputs)."""
    wrapped = np.mod(angle, _TWO_PI)
    return np.where(wrapped >= _TWO_PI, 0.0, wrapped)


def _write_atomic(path: str | os.PathLike, header: Iterable[str], rows: np.ndarray, sep: str) -> None:
    """Write comment lines and rows (shortest exact float repr) atomically onto `path`."""
    text = "\n".join([*header, *(sep.join(repr(float(v)) for v in row) for row in rows)]) + "\n"
    atomic_write_text(path, text)
