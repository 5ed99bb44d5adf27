"""The harness's stage cache: results of each stage stored under a key that hashes the stage's inputs.

Layout under `<out>/cache/`: `train/<key>/` (the saved predictor, its training checkpoints and `done.json`),
`eval/<key>.npz` + `.json` (per-sample metrics), `conformal/<key>.json` (+ `.npz`). Every file is written
atomically (temp file + rename), arrays are read with `allow_pickle=False` and checked against the content
hash in their sidecar; an entry that is missing, damaged or from other inputs is recomputed, never used.
"""

from __future__ import annotations

import io
import json
import os
import zipfile
from pathlib import Path

import numpy as np

from f1race_env.storage import atomic_write, atomic_write_text, content_hash


def write_json(path: str | os.PathLike, payload: dict) -> None:
    atomic_write_text(path, json.dumps(payload, indent=2, sort_keys=True, default=_plain) + "\n")


def read_json(path: str | os.PathLike) -> dict | None:
    """The JSON object in `path`, or None if it is missing or not a valid JSON object."""
    try:
        payload = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None
    return payload if isinstance(payload, dict) else None


def write_arrays(path: str | os.PathLike, arrays: dict[str, np.ndarray], meta: dict) -> None:
    """`path` (.npz, uncompressed) and its sidecar `path.json` holding `meta` and the arrays' content hash.
    The archive is written first, so a sidecar always describes a complete archive."""
    path = Path(path)
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    atomic_write(path, lambda fh: fh.write(buffer.getvalue()))
    write_json(path.with_suffix(".json"), {**meta, "content_hash": content_hash(arrays)})


def read_arrays(path: str | os.PathLike, meta: dict) -> dict[str, np.ndarray] | None:
    """The arrays of `path` if its sidecar matches `meta` and their content hash; else None."""
    path = Path(path)
    sidecar = read_json(path.with_suffix(".json"))
    if sidecar is None or any(sidecar.get(k) != json.loads(json.dumps(v, default=_plain)) for k, v in meta.items()):
        return None
    try:
        with np.load(path, allow_pickle=False) as archive:
            arrays = {k: archive[k] for k in archive.files}
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile):
        return None
    return arrays if content_hash(arrays) == sidecar.get("content_hash") else None


def _plain(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON-serialisable: {type(value).__name__}")
