"""Built-in tracks (F1TENTH centerline CSVs shipped with the package) and a seeded track generator.

    from f1race_env.tracks import generate_track, get_track, list_tracks

    list_tracks()                                         # ['chicane', 'hairpin', 'speedway', 'sweeper']
    track = get_track("hairpin")                          # a built-in (cached)
    track = get_track("Spielberg/Spielberg_centerline.csv")  # any F1TENTH centerline file
    track = generate_track(seed=7)                        # a random valid track

The built-ins are designed by `f1race_env/tracks/design.py`, which regenerates the CSV files exactly.
"""

from __future__ import annotations

import functools
import os
from importlib import resources

from f1race_env.io import read_centerline_csv
from f1race_env.track import Track
from f1race_env.tracks.generator import generate_track
from f1race_env.tracks.validate import check_track, track_problems

__all__ = [
    "UnknownTrackError",
    "check_track",
    "generate_track",
    "get_track",
    "list_tracks",
    "load_track",
    "track_problems",
]


class UnknownTrackError(ValueError):
    """A track name that is neither a built-in track nor a CSV file."""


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


def get_track(spec: str | os.PathLike | Track) -> Track:
    """A Track from a Track (returned as is), a built-in name, or the path of a centerline CSV."""
    if isinstance(spec, Track):
        return spec
    if not isinstance(spec, str | os.PathLike):
        raise TypeError(f"expected a track name, a path or a Track, got {type(spec).__name__}")
    if isinstance(spec, str) and spec in list_tracks():
        return load_track(spec)
    if isinstance(spec, os.PathLike) or os.path.exists(spec) or str(spec).lower().endswith(".csv"):
        return read_centerline_csv(spec)
    raise UnknownTrackError(
        f"unknown track {spec!r}: not a built-in track ({', '.join(list_tracks())}) and not a .csv file"
    )
