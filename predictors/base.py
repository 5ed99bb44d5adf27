"""The predictor interface: the sample container, the training log, the `Predictor` protocol and a base class.

Conventions (DESIGN.md): a pose is `p = [x, y, theta, v]` (m, m, rad with theta continuous, m/s) in the world
frame; a history is (B, l, F) whose first four features are the pose and whose further features are
extras (the dataset adds the lateral offset from the centerline); a context is (B, C) (the dataset gives K
curvatures ahead and the Frenet s); a future is (B, n, 4), the n steps after the last history step. l, n and
the time step default to `f1race_env.layout.SAMPLE_LAYOUT`. Predictors take and return world-frame numpy
arrays; they may normalise inside.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np

from f1race_env.layout import DT, HISTORY_LEN, HORIZON  # noqa: F401 (HISTORY_LEN re-exported)
from f1race_env.storage import atomic_write_text, fsync_dir, locked

POSE_DIM = 4
POSE_NAMES = ("x", "y", "theta", "v")
CONFIG_FILE = "config.json"
WEIGHTS_FILE = "weights.pt"
FORMAT_VERSION = 1
#: Inside a saved predictor's folder while `save` runs: the new files, and the previous ones kept until the
#: new ones are in place (`BasePredictor.save`). Both are gone after a completed save.
STAGING_DIR, PREVIOUS_DIR, SWAP_FILE = ".saving", ".previous", ".swap.json"


class CheckpointMismatchError(ValueError):
    """A saved predictor whose kind or configuration differs from the predictor asked to load it."""


class CheckpointFileError(ValueError):
    """A saved predictor or training checkpoint file that cannot be used: empty, truncated, not valid JSON,
    not a torch weights file, or not the file its `config.json` was saved with."""


class CheckpointExistsError(FileExistsError):
    """`save` into a folder that holds another predictor (another kind or configuration) without
    `overwrite=True`."""


@dataclass
class Samples:
    """A batch of prediction samples as float32 numpy arrays (converted and checked on construction).

    Attributes:
        history: (B, l, F) observed steps, features [x, y, theta, v, extras...].
        context: (B, C) per-sample context (C may be 0; `None` gives an empty (B, 0) context).
        future: (B, n, 4) true future poses, or None when unknown (live prediction).
    """

    history: np.ndarray
    context: np.ndarray | None = None
    future: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.history = _float32(self.history, "history")
        if self.history.ndim != 3 or self.history.shape[2] < POSE_DIM:
            raise ValueError(f"history must have shape (B, l, F) with F >= {POSE_DIM}, got {self.history.shape}")
        n = self.history.shape[0]
        if self.context is None:
            self.context = np.zeros((n, 0), dtype=np.float32)
        self.context = _float32(self.context, "context")
        if self.context.ndim != 2 or self.context.shape[0] != n:
            raise ValueError(f"context must have shape ({n}, C), got {self.context.shape}")
        if self.future is not None:
            self.future = _float32(self.future, "future")
            if self.future.ndim != 3 or self.future.shape[0] != n or self.future.shape[2] != POSE_DIM:
                raise ValueError(f"future must have shape ({n}, n, {POSE_DIM}), got {self.future.shape}")

    @classmethod
    def coerce(cls, data) -> Samples:
        """`data` itself if it is a `Samples`, else a `Samples` from its `history`, `context` and `future`
        attributes (e.g. a subset of the benchmark's dataset)."""
        if isinstance(data, cls):
            return data
        if not hasattr(data, "history"):
            raise TypeError(
                f"expected Samples or an object with history / context / future arrays, got {type(data).__name__}"
            )
        return cls(data.history, getattr(data, "context", None), getattr(data, "future", None))

    def __len__(self) -> int:
        return self.history.shape[0]

    @property
    def history_len(self) -> int:
        return self.history.shape[1]

    @property
    def n_features(self) -> int:
        return self.history.shape[2]

    @property
    def context_dim(self) -> int:
        return self.context.shape[1]

    @property
    def horizon(self) -> int | None:
        return None if self.future is None else self.future.shape[1]

    def subset(self, index) -> Samples:
        """The samples at `index` (an index array, a boolean mask or a slice)."""
        return Samples(self.history[index], self.context[index], None if self.future is None else self.future[index])

    @property
    def last_pose(self) -> np.ndarray:
        """(B, 4) last observed pose."""
        return self.history[:, -1, :POSE_DIM]


def _float32(a, name: str) -> np.ndarray:
    arr = np.ascontiguousarray(a, dtype=np.float32)
    if not np.isfinite(arr).all():
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise ValueError(f"{name} must be finite; entry {tuple(int(i) for i in bad)} is {arr[tuple(bad)]!r}")
    return arr


@dataclass
class TrainLog:
    """Per-epoch record of a training run (empty for predictors that do not learn).

    `train_loss` is the mean weighted L1 over the epoch's batches at that epoch's loss `horizon` (the
    curriculum horizon, or the full horizon); `val_loss` is the weighted L1 on the validation set at the
    full horizon; `seconds` is the wall time of the epoch (training and validation).
    """

    epoch: list[int] = field(default_factory=list)
    train_loss: list[float] = field(default_factory=list)
    val_loss: list[float] = field(default_factory=list)
    horizon: list[int] = field(default_factory=list)
    lr: list[float] = field(default_factory=list)
    seconds: list[float] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.epoch)

    def append(self, epoch: int, train_loss: float, val_loss: float, horizon: int, lr: float, seconds: float) -> None:
        self.epoch.append(int(epoch))
        self.train_loss.append(float(train_loss))
        self.val_loss.append(float(val_loss))
        self.horizon.append(int(horizon))
        self.lr.append(float(lr))
        self.seconds.append(float(seconds))

    @property
    def best_epoch(self) -> int | None:
        """Epoch with the lowest validation loss (the first one on ties), None for an empty log."""
        losses = np.asarray(self.val_loss, dtype=np.float64)
        if not np.isfinite(losses).any():
            return None
        return self.epoch[int(np.nanargmin(np.where(np.isfinite(losses), losses, np.nan)))]

    @property
    def best_val_loss(self) -> float | None:
        best = self.best_epoch
        return None if best is None else self.val_loss[self.epoch.index(best)]

    def to_dict(self) -> dict[str, list]:
        return {f.name: list(getattr(self, f.name)) for f in fields(self)}

    @classmethod
    def from_dict(cls, d: dict[str, list]) -> TrainLog:
        return cls(**{f.name: list(d.get(f.name, [])) for f in fields(cls)})


@runtime_checkable
class Predictor(Protocol):
    """What the harness needs from a motion predictor.

    - `fit(train, val, **kw) -> TrainLog`: learn from samples (non-learned predictors return an empty log).
    - `predict(history, context) -> (B, n, 4)`: world-frame poses of the next n steps; numpy in and out,
      batched; a single sample (l, F) with context (C,) gives (n, 4).
    - `save(path, overwrite=False)` / `load(path)`: a directory with `config.json` (+ `weights.pt` for
      learned predictors).
    - `config`: the JSON-able configuration that rebuilds the predictor with `predictors.make`.
    """

    name: str

    @property
    def config(self) -> dict[str, Any]: ...

    def fit(self, train: Samples, val: Samples, **kw) -> TrainLog: ...

    def predict(self, history: np.ndarray, context: np.ndarray | None = None) -> np.ndarray: ...

    def save(self, path: str | os.PathLike, *, overwrite: bool = False) -> None: ...

    def load(self, path: str | os.PathLike) -> Predictor: ...


def as_json(value: Any) -> Any:
    """A JSON round trip (tuples become lists): the canonical form in which configs are compared."""
    return json.loads(json.dumps(value))


def config_from_kwargs(cls: type, kind: str, kwargs: dict[str, Any]):
    """`cls(**kwargs)` for a config dataclass, with a clear error naming unknown keys and the valid ones."""
    names = {f.name for f in fields(cls)}
    unknown = sorted(set(kwargs) - names)
    if unknown:
        raise ValueError(f"unknown {kind} option(s) {unknown}; valid options: {sorted(names)}")
    return cls(**kwargs)


class BasePredictor:
    """Shared plumbing: input checks, single-sample handling and the JSON config of `save` / `load`.

    Subclasses set `kind` (the class identity written to checkpoints) and `config_cls` (a dataclass),
    hold an instance of it in `self.cfg`, implement
    `_predict(history (B, l, F) float32, context (B, C) float32) -> (B, n, 4)` and, when they learn,
    override `fit`, `_save_weights` and `_load_weights`. `name` is the registry name the
    predictor was made under (set by `predictors.make`).
    """

    kind: ClassVar[str] = "base"
    config_cls: ClassVar[type]
    #: Config keys that do not change what the saved weights mean (e.g. training settings): not compared
    #: when loading, and taken from the checkpoint.
    runtime_keys: ClassVar[tuple[str, ...]] = ()

    def __init__(self, cfg) -> None:
        self.cfg = cfg
        self.name = self.kind

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r}, {self.config})"

    # --- configuration ----------------------------------------------------------------------------
    @property
    def config(self) -> dict[str, Any]:
        """The configuration as plain JSON values (`predictors.make(name, **config)` rebuilds it)."""
        return as_json(asdict(self.cfg))

    @property
    def horizon(self) -> int:
        return int(getattr(self.cfg, "horizon", HORIZON))

    @property
    def dt(self) -> float:
        return float(getattr(self.cfg, "dt", DT))

    # --- prediction -------------------------------------------------------------------------------
    def check_inputs(self, history, context) -> tuple[np.ndarray, np.ndarray, bool]:
        """(history (B, l, F), context (B, C)) as float32 and whether the input was a single sample."""
        h = np.asarray(history, dtype=np.float32)
        single = h.ndim == 2
        if single:
            h = h[None]
        if h.ndim != 3 or h.shape[2] < POSE_DIM or h.shape[1] < 2:
            raise ValueError(
                f"history must have shape (B, l, F) or (l, F) with l >= 2 and F >= {POSE_DIM}, got {np.shape(history)}"
            )
        if context is None:
            c = np.zeros((h.shape[0], 0), dtype=np.float32)
        else:
            c = np.asarray(context, dtype=np.float32)
            if single and c.ndim == 1:
                c = c[None]
            if c.ndim != 2 or c.shape[0] != h.shape[0]:
                raise ValueError(
                    f"context must have shape ({h.shape[0]}, C) for a history of shape "
                    f"{np.shape(history)}, got {np.shape(context)}"
                )
        return np.ascontiguousarray(h), np.ascontiguousarray(c), single

    def predict(self, history: np.ndarray, context: np.ndarray | None = None) -> np.ndarray:
        """World-frame future poses (B, n, 4) for histories (B, l, F) and contexts (B, C); (n, 4) for one sample."""
        h, c, single = self.check_inputs(history, context)
        out = self._predict(h, c)
        return out[0] if single else out

    def __call__(self, history: np.ndarray, context: np.ndarray | None = None) -> np.ndarray:
        return self.predict(history, context)

    def _predict(self, history: np.ndarray, context: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    # --- learning ---------------------------------------------------------------------------------
    def fit(self, train: Samples, val: Samples | None = None, **kw) -> TrainLog:
        """Nothing to learn: returns an empty log (keyword arguments are accepted and ignored)."""
        return TrainLog()

    # --- persistence ------------------------------------------------------------------------------
    def save(self, path: str | os.PathLike, *, overwrite: bool = False) -> None:
        """Write `path/config.json` (kind, registry name, config, sha256 of the weights) and, for learned
        predictors, `path/weights.pt`.

        A folder that holds another predictor (another kind or configuration, or a `config.json` that cannot
        be read) is refused with `CheckpointExistsError` unless `overwrite=True`; the same predictor (same
        kind and configuration, e.g. after more training) is replaced. Never half a save: the new files are
        written in full to `path/.saving/`, the old ones kept in `path/.previous/`, then the new ones are
        renamed into place, `config.json` last. An interrupted save leaves the previous predictor (or, after
        that last rename, the new one), restored or completed by the next `save` or `load` of the folder.
        Saves and loads of one folder take a lock on it (`f1race_env.storage.locked`).
        """
        folder = Path(path)
        folder.mkdir(parents=True, exist_ok=True)
        with locked(folder):
            _recover(folder)
            if not overwrite:
                self._check_save_target(folder)
            staging = folder / STAGING_DIR
            try:
                staging.mkdir()
                self._save_weights(staging / WEIGHTS_FILE)
                payload = {"format": FORMAT_VERSION, "kind": self.kind, "name": self.name, "config": self.config}
                if (staging / WEIGHTS_FILE).is_file():
                    payload["weights_sha256"] = _file_sha256(staging / WEIGHTS_FILE)
                atomic_write_text(staging / CONFIG_FILE, json.dumps(payload, indent=2, sort_keys=True) + "\n")
                _swap_in(folder)
            except BaseException:
                _recover(folder)
                raise

    def _check_save_target(self, folder: Path) -> None:
        """Raise `CheckpointExistsError` if `folder` holds another predictor than this one."""
        if not (folder / CONFIG_FILE).exists():
            return
        try:
            saved = _read_config(folder)
        except (OSError, ValueError) as err:
            raise CheckpointExistsError(
                f"{folder} holds a {CONFIG_FILE} that cannot be read ({err}); pass "
                "overwrite=True to replace it, or save elsewhere"
            ) from None
        if saved["kind"] != self.kind:
            what = f"a {saved['kind']!r} predictor (saved as {saved.get('name', saved['kind'])!r})"
        elif saved["config"] != self.config:
            what = f"a {self.kind!r} predictor of another configuration ({_config_diffs(saved['config'], self.config)})"
        else:
            return
        raise CheckpointExistsError(
            f"{folder} already holds {what}; pass overwrite=True to replace it, or save elsewhere"
        )

    def load(self, path: str | os.PathLike) -> BasePredictor:
        """Load a saved predictor of the same kind and configuration into this one (returns self).

        Config entries left as None here (e.g. feature counts inferred at fit time) and `runtime_keys` take
        the saved values; every other difference raises `CheckpointMismatchError` naming the keys. A damaged
        `config.json` or `weights.pt` raises `CheckpointFileError` naming the file.
        """
        folder = Path(path)
        _require_folder(folder)
        with locked(folder):
            _recover(folder)
            payload = _read_config(folder)
            if payload["kind"] != self.kind:
                raise CheckpointMismatchError(
                    f"{folder} holds a {payload['kind']!r} predictor, not a {self.kind!r} predictor"
                )
            saved = payload["config"]
            mine = self.config
            adopt = {k for k in saved if k in self.runtime_keys or (k in mine and mine[k] is None)}
            diffs = _config_diffs(saved, mine, skip=adopt)
            if diffs:
                raise CheckpointMismatchError(
                    f"checkpoint {folder} does not match this {self.kind!r} predictor's "
                    f"config; mismatching keys: " + diffs
                )
            weights = folder / WEIGHTS_FILE
            expected = payload.get("weights_sha256")
            if expected is not None and weights.is_file() and _file_sha256(weights) != expected:
                raise CheckpointFileError(
                    f"{weights} is not the file saved with {folder / CONFIG_FILE}: its sha256 "
                    "differs (truncated, altered or from another save); save the predictor "
                    "again"
                )
            if adopt and hasattr(self, "config_cls"):
                merged = {**mine, **{k: saved[k] for k in adopt}}
                self.cfg = config_from_kwargs(self.config_cls, self.kind, merged)
            self._load_weights(weights)
        return self

    def _save_weights(self, path: Path) -> None:
        """Learned predictors write their weights here; nothing to write by default."""

    def _load_weights(self, path: Path) -> None:
        """Learned predictors read their weights here; nothing to read by default."""


def read_config(folder: str | os.PathLike) -> dict[str, Any]:
    """The payload of `folder/config.json` of a saved predictor, checked for its required keys.

    Raises FileNotFoundError without a saved predictor, `CheckpointFileError` naming the file if it is not
    valid JSON (truncated, empty, not UTF-8) or not an object.
    """
    folder = Path(folder)
    _require_folder(folder)
    with locked(folder):
        _recover(folder)
        return _read_config(folder)


def _require_folder(folder: Path) -> None:
    if not folder.is_dir():
        raise FileNotFoundError(f"no saved predictor at {folder}: {folder / CONFIG_FILE} does not exist")


def _read_config(folder: Path) -> dict[str, Any]:
    file = folder / CONFIG_FILE
    if not file.is_file():
        raise FileNotFoundError(f"no saved predictor at {folder}: {file} does not exist")
    try:
        payload = json.loads(file.read_bytes().decode("utf-8"))
    except ValueError as err:  # JSONDecodeError, UnicodeDecodeError
        raise CheckpointFileError(
            f"{file} is not valid JSON ({err.__class__.__name__}: {err}): the saved "
            "predictor's config is damaged (truncated or overwritten); save it again"
        ) from None
    if not isinstance(payload, dict):
        raise CheckpointFileError(
            f"{file} holds a JSON {type(payload).__name__}, expected the object written by predictor.save"
        )
    missing = [k for k in ("kind", "config") if k not in payload]
    if missing:
        raise CheckpointMismatchError(f"{file} is not a predictor config (missing {missing})")
    return payload


def _config_diffs(saved: dict, mine: dict, skip=()) -> str:
    """'key: saved a != predictor b; ...' over the keys that differ (empty if none)."""
    return "; ".join(
        f"{key}: saved {saved.get(key, '<missing>')!r} != predictor {mine.get(key, '<missing>')!r}"
        for key in sorted(set(saved) | set(mine))
        if key not in skip and saved.get(key, "<missing>") != mine.get(key, "<missing>")
    )


def _file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


# --- the swap of `save` -----------------------------------------------------------------------------------
# 1. the new files are complete in .saving/ (config.json written last);
# 2. .previous/ gets a link (or copy) of every old file the save replaces, then .previous/.swap.json lists
#    them (written atomically: the marker that the backup is complete);
# 3. the new files are renamed into the folder, config.json last (the commit point), and the old files that
#    the new save lacks (weights.pt of a predictor that has none now) removed;
# 4. .previous/ and .saving/ are removed.
# `_recover` (at the start of every save and load) rolls an interrupted swap back before step 3's commit
# point and completes it after.


def _swap_in(folder: Path) -> None:
    staging, previous = folder / STAGING_DIR, folder / PREVIOUS_DIR
    new = sorted((p.name for p in staging.iterdir()), key=lambda name: name == CONFIG_FILE)  # config.json last
    managed = sorted({CONFIG_FILE, WEIGHTS_FILE, *new})
    previous.mkdir()
    for name in managed:
        if (folder / name).is_file():
            try:
                os.link(folder / name, previous / name)
            except OSError:  # no hard links on this file system
                shutil.copy2(folder / name, previous / name)
    fsync_dir(previous)
    atomic_write_text(previous / SWAP_FILE, json.dumps({"new": new, "managed": managed}))
    for name in new:
        os.replace(staging / name, folder / name)
    fsync_dir(folder)
    _finish_swap(folder, new, managed)


def _finish_swap(folder: Path, new: list[str], managed: list[str]) -> None:
    for name in set(managed) - set(new):
        with contextlib.suppress(FileNotFoundError):
            os.unlink(folder / name)
    shutil.rmtree(folder / PREVIOUS_DIR, ignore_errors=True)
    shutil.rmtree(folder / STAGING_DIR, ignore_errors=True)
    fsync_dir(folder)


def _recover(folder: Path) -> None:
    """Roll back (before its commit point) or complete (after it) a `save` of `folder` that was interrupted."""
    staging, previous = folder / STAGING_DIR, folder / PREVIOUS_DIR
    if not staging.exists() and not previous.exists():
        return
    try:
        swap = json.loads((previous / SWAP_FILE).read_text())
    except (OSError, ValueError):  # no complete backup: the folder still holds the previous files untouched
        swap = None
    if swap is not None and not (staging / CONFIG_FILE).exists():  # config.json is in place: complete the save
        _finish_swap(folder, swap["new"], swap["managed"])
        return
    if swap is not None:  # roll back: the previous files return, the new ones already moved in leave
        for name in swap["managed"]:
            if (previous / name).exists():
                os.replace(previous / name, folder / name)
            else:
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(folder / name)
    shutil.rmtree(previous, ignore_errors=True)
    shutil.rmtree(staging, ignore_errors=True)
    fsync_dir(folder)
