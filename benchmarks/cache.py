"""The dataset cache: config keys, entry paths, atomic writes and the checks that reject a bad entry.

An entry is `<cache dir>/<track>-<key>.npz` (uncompressed, loaded without pickle) with a JSON sidecar
(config, key, content hash, counts, versions); both are written atomically (temp file + os.replace), the
archive first. `entry_lock` (an fcntl lock on `<stem>.lock` next to the entry) lets one process build an
entry while the others wait for it and then read it. `read_cache` returns an entry only if the sidecar
is a JSON object matching the requested config and key, the archive reads, holds exactly `STORED_ARRAYS`
and hashes to the sidecar's `content_sha256`; otherwise it says why, and the caller rebuilds (see "Cache"
in `benchmarks.dataset`).
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from benchmarks.windows import STORED_ARRAYS
from f1race_env.storage import atomic_write, content_hash, lock_held, locked

FORMAT_VERSION = 1
CACHE_ENV = "F1RACE_CACHE_DIR"


class DatasetCacheWarning(UserWarning):
    """A cached dataset was unusable (corrupt, truncated, mismatched) and is being rebuilt."""


def config_key(generation: dict) -> str:
    """16 hex digits of the sha256 of the canonical JSON of a `generation_dict`."""
    text = json.dumps(generation, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def default_cache_dir() -> Path:
    """`$F1RACE_CACHE_DIR/datasets` if the variable is set, else `~/.cache/f1race/datasets`."""
    root = os.environ.get(CACHE_ENV)
    base = Path(root).expanduser() if root else Path.home() / ".cache" / "f1race"
    return base / "datasets"


def cache_files(key: str, track_name: str, cache_dir: str | os.PathLike | None = None) -> tuple[Path, Path]:
    """(archive, sidecar) paths of a cache entry."""
    folder = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    stem = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in track_name) + f"-{key}"
    return folder / f"{stem}.npz", folder / f"{stem}.json"


def entry_lock(npz: Path):
    """Exclusive lock of one cache entry (`<stem>.lock` next to its archive), held while it is read, built
    and written, so that two processes never build the same entry: the second waits, then reads the
    first's. Where the lock file cannot be created (a read-only cache) the entry is used unlocked."""
    return locked(npz.with_suffix(".lock"), required=False)


def entry_locked(npz: Path) -> bool:
    """Whether this thread holds `entry_lock(npz)`."""
    return lock_held(npz.with_suffix(".lock"))


def _versions() -> dict:
    import numba

    try:
        from importlib.metadata import version

        f1race = version("f1race")
    except Exception:  # noqa: BLE001 - not installed as a distribution
        f1race = "unknown"
    return {"python": platform.python_version(), "numpy": np.__version__, "numba": numba.__version__, "f1race": f1race}


def write_cache(arrays: dict, generation: dict, key: str, npz: Path, sidecar: Path, seconds: float) -> None:
    """Write the archive and then its sidecar, each atomically."""
    atomic_write(npz, lambda fh: np.savez(fh, **arrays))
    lengths = np.diff(arrays["trace_offsets"])
    info = {
        "format_version": FORMAT_VERSION,
        "key": key,
        "config": generation,
        "content_sha256": content_hash(arrays),
        "counts": {
            "samples": int(len(arrays["sample_start"])),
            "traces": int(len(lengths)),
            "steps": int(lengths.sum()),
            "trace_steps": lengths.tolist(),
        },
        "versions": _versions(),
        "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
        "generation_seconds": round(seconds, 3),
    }
    atomic_write(sidecar, lambda fh: fh.write(json.dumps(info, indent=2).encode()))


def read_cache(npz: Path, sidecar: Path, generation: dict, key: str) -> tuple[dict | None, str | None]:
    """(arrays, None) for a valid entry, else (None, reason); the reason is None when there is no entry."""
    if not npz.exists() and not sidecar.exists():
        return None, None
    try:
        info = json.loads(sidecar.read_text())
    except (OSError, ValueError) as err:
        return None, f"sidecar {sidecar} unreadable ({err.__class__.__name__}: {err})"
    if not isinstance(info, dict):
        return None, f"sidecar {sidecar} holds a JSON {type(info).__name__}, expected an object"
    if info.get("key") != key or info.get("config") != generation:
        return None, f"sidecar {sidecar} does not match the requested config (key {info.get('key')} != {key})"
    try:
        with open(npz, "rb") as fh, np.load(fh, allow_pickle=False) as z:  # fh: closed even if np.load fails
            arrays = {name: z[name] for name in z.files}
    except Exception as err:  # noqa: BLE001 - any failure to read means a corrupt archive
        return None, f"archive {npz} unreadable ({err.__class__.__name__}: {err})"
    if sorted(arrays) != sorted(STORED_ARRAYS):
        return None, f"archive {npz} holds arrays {sorted(arrays)}, expected {sorted(STORED_ARRAYS)}"
    if content_hash(arrays) != info.get("content_sha256"):
        return None, f"archive {npz} content hash does not match its sidecar (altered or truncated)"
    return arrays, None
