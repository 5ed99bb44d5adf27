"""Built-in tracks (F1TENTH centerline CSVs shipped with the package) and a seeded track generator.

    from f1race_env.tracks import generate_track, get_track, list_tracks

    list_tracks()                                         # ['chicane', 'hairpin', 'speedway', 'sweeper']
    track = get_track("hairpin")                          # a built-in (cached)
    track = get_track("generated-7")                      # generate_track(7) (cached)
    track = get_track("generated-tight-7")                # generate_track(7, **REAL_LIKE): real-like chicanes
    track = get_track("Spielberg/Spielberg_centerline.csv")  # any F1TENTH centerline file
    track = generate_track(seed=7)                        # a random valid track (built anew)

`get_track` is the one resolver of track specs: the envs, the dataset and the command-line tools all call it.
The built-ins are designed by `f1race_env/tracks/design.py`, which regenerates the CSV files exactly.
"""

from __future__ import annotations

import functools
import os
import re
from importlib import resources

from f1race_env.io import TrackFileError, read_centerline_csv
from f1race_env.track import Track, TrackError
from f1race_env.tracks.generator import REAL_LIKE, generate_track
from f1race_env.tracks.validate import TrackWarning, check_loaded, check_track, load_errors, track_problems

__all__ = [
    "GENERATED_PREFIX",
    "REAL_LIKE",
    "TrackWarning",
    "UnknownTrackError",
    "check_loaded",
    "check_track",
    "generate_track",
    "generated_seed",
    "get_track",
    "list_tracks",
    "load_errors",
    "load_generated",
    "load_track",
    "track_problems",
]

#: Track specs ``"generated-<seed>"`` name `generate_track(seed)`, and ``"generated-tight-<seed>"``
#: `generate_track(seed, **REAL_LIKE)` (each track is named as its spec).
GENERATED_PREFIX = "generated-"
TIGHT = "tight-"
_GENERATED = re.compile(rf"^{GENERATED_PREFIX}({TIGHT})?(\d+)$")


class UnknownTrackError(ValueError):
    """A track name that is neither a built-in track, nor ``"generated-<seed>"``, nor a CSV file."""


def list_tracks() -> list[str]:
    """Names of the built-in tracks, sorted."""
    files = resources.files(__name__).iterdir()
    return sorted(f.name[: -len(".csv")] for f in files if f.name.endswith(".csv"))


@functools.cache
def load_track(name: str) -> Track:
    """The built-in track `name` (cached: the same object is returned on every call; do not modify it)."""
    names = list_tracks()
    if name not in names:
        raise UnknownTrackError(f"unknown track {name!r}; the built-in tracks are: {', '.join(names)}")
    with resources.as_file(resources.files(__name__) / f"{name}.csv") as path:
        return read_centerline_csv(path, name=name)


@functools.lru_cache(maxsize=64)
def load_generated(seed: int, tight: bool = False) -> Track:
    """`generate_track(seed)` with the default options, or with `REAL_LIKE` if `tight` (cached: the same
    object on every call; do not modify it). Its name is ``"generated-<seed>"`` or ``"generated-tight-<seed>"``."""
    if tight:
        return generate_track(seed, name=f"{GENERATED_PREFIX}{TIGHT}{seed}", **REAL_LIKE)
    return generate_track(seed)


def _generated(spec) -> tuple[int, bool] | None:
    """(seed, tight) of a generated-track spec as `get_track` reads it, else None."""
    if not isinstance(spec, str):
        return None
    match = _GENERATED.match(spec)
    if match is None or spec in list_tracks() or os.path.exists(spec):
        return None
    return int(match.group(2)), match.group(1) is not None


def generated_seed(spec) -> int | None:
    """The seed of a ``"generated-<seed>"`` or ``"generated-tight-<seed>"`` spec as `get_track` reads it,
    else None.

    A built-in name or an existing file of the same name takes precedence (`get_track` loads those instead).
    """
    parsed = _generated(spec)
    return None if parsed is None else parsed[0]


def get_track(spec: str | os.PathLike | Track) -> Track:
    """A Track from a spec, tried in this order: a Track (returned as is), a built-in name (`load_track`), the
    path of an existing file, ``"generated-<seed>"`` or ``"generated-tight-<seed>"`` (`load_generated`), a
    path ending in ``.csv``.

    Raises UnknownTrackError (a ValueError) for any other string, naming the forms it accepts. A file is
    checked when loaded (`check_loaded`): `TrackFileError` for a track it cannot use (a degenerate centerline,
    overlapping surfaces), a `TrackWarning` for the other `track_problems` (such as a radius below 0.4 m).
    """
    if isinstance(spec, Track):
        return spec
    if not isinstance(spec, str | os.PathLike):
        raise TypeError(f"expected a track name, a path or a Track, got {type(spec).__name__}")
    if isinstance(spec, str) and spec in list_tracks():
        return load_track(spec)
    generated = _generated(spec)
    if generated is not None:
        return load_generated(*generated)
    if isinstance(spec, os.PathLike) or os.path.exists(spec) or str(spec).lower().endswith(".csv"):
        track = read_centerline_csv(spec)
        try:
            return check_loaded(track)
        except TrackError as err:
            raise TrackFileError(spec, None, str(err)) from None
    raise UnknownTrackError(
        f"unknown track {spec!r}: not a built-in track ({', '.join(list_tracks())}), not "
        f"'{GENERATED_PREFIX}<seed>' or '{GENERATED_PREFIX}{TIGHT}<seed>' (a generated track, e.g. "
        f"'{GENERATED_PREFIX}7') and not a .csv file"
    )
