"""`Trajectories`: predictions with their true futures and last observed poses, the input of calibration.

Build them from a predictor and a dataset (`Trajectories.from_data(predictor, ds)`, any object with
`history`, `future` and optionally `context` and `meta`, e.g. a `RacingDataset` or `predictors.Samples`) or
directly from arrays. `split` divides them into a fitting and a calibration part, keeping groups of
overlapping windows together.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from predictors.conformal.scores import as_pose, as_xy

#: Group ids are trace * GROUP_STRIDE + chunk number.
GROUP_STRIDE = 1 << 32


@dataclass(eq=False)
class Trajectories:
    """N predicted and true trajectories.

    Attributes:
        prediction: (N, T, 2) predicted positions (world; extra pose columns are dropped).
        truth: (N, T, 2) true positions.
        last_pose: (N, 3) x, y, theta of the last observed pose (the rectangle frame), or None.
        ids: (N,) int64 sample ids (to check that fitting and calibration samples are disjoint), or None.
        groups: (N,) int64 group ids: `split` never separates a group (e.g. windows whose spans overlap).
    """

    prediction: np.ndarray
    truth: np.ndarray
    last_pose: np.ndarray | None = None
    ids: np.ndarray | None = None
    groups: np.ndarray | None = None

    def __post_init__(self):
        self.prediction = np.ascontiguousarray(as_xy(self.prediction, "prediction"))
        self.truth = np.ascontiguousarray(as_xy(self.truth, "truth"))
        if self.prediction.ndim != 3 or self.prediction.shape != self.truth.shape:
            raise ValueError(f"prediction and truth must both have shape (N, T, >= 2), got "
                             f"{self.prediction.shape} and {self.truth.shape}")
        n = len(self.prediction)
        if self.last_pose is not None:
            self.last_pose = np.ascontiguousarray(as_pose(self.last_pose))
            if self.last_pose.shape != (n, 3):
                raise ValueError(f"last_pose must have shape ({n}, >= 3), got {self.last_pose.shape}")
        for name in ("ids", "groups"):
            value = getattr(self, name)
            if value is not None:
                value = np.asarray(value, dtype=np.int64).reshape(-1)
                if value.shape != (n,):
                    raise ValueError(f"{name} must have shape ({n},), got {value.shape}")
                setattr(self, name, value)

    def __len__(self) -> int:
        return len(self.prediction)

    @property
    def horizon(self) -> int:
        return self.prediction.shape[1]

    @classmethod
    def from_data(cls, predictor, data, batch_size: int = 4096) -> Trajectories:
        """Run `predictor.predict(history, context)` (or a plain callable) over `data` in batches.

        `data` needs `history` (N, l, F) and `future` (N, T, >= 2); `context` and `meta` are used if present
        (`meta["sample_id"]` -> ids; `meta["trace"]`, `meta["window"]` -> groups of windows whose spans of
        l + T steps can overlap, from the dataset's stride). The last pose is the last history row, so a
        noisy dataset view gives the noisy pose the predictor saw.
        """
        if predictor is None:
            raise ValueError("a predictor is needed to turn a dataset into predictions (or pass Trajectories)")
        history = np.asarray(data.history)
        future = getattr(data, "future", None)
        if future is None:
            raise ValueError("calibration data needs true futures (data.future is None)")
        future = np.asarray(future)
        context = getattr(data, "context", None)
        predict = getattr(predictor, "predict", predictor)
        n = len(history)
        if n == 0:
            raise ValueError("the data holds no samples")
        size = max(1, int(batch_size))
        parts = []
        for i in range(0, n, size):
            c = None if context is None else np.asarray(context)[i : i + size]
            parts.append(np.asarray(predict(history[i : i + size], c), dtype=np.float64)[..., :2])
        prediction = np.concatenate(parts)
        if prediction.shape != (n, future.shape[1], 2):
            raise ValueError(f"the predictor returned shape {prediction.shape[:2]} for {n} samples of horizon "
                             f"{future.shape[1]}")
        meta = getattr(data, "meta", None) or {}
        ids = meta.get("sample_id")
        groups = None
        if "trace" in meta and "window" in meta:
            config = getattr(data, "config", None)
            stride = int(getattr(config, "stride", 1) or 1)
            span = history.shape[1] + future.shape[1]
            chunk = max(1, math.ceil(span / stride))
            groups = np.asarray(meta["trace"], np.int64) * GROUP_STRIDE + np.asarray(meta["window"], np.int64) // chunk
        return cls(prediction, future[..., :2], history[:, -1, :3], ids=ids, groups=groups)

    def subset(self, index) -> Trajectories:
        idx = np.asarray(index)
        return Trajectories(
            self.prediction[idx], self.truth[idx], None if self.last_pose is None else self.last_pose[idx],
            None if self.ids is None else self.ids[idx], None if self.groups is None else self.groups[idx])

    def split(self, fraction: float = 0.5, seed: int = 0) -> tuple[Trajectories, Trajectories]:
        """(first, second): about `fraction` of the samples in `first`, whole groups drawn at random (seeded)."""
        if not 0.0 < fraction < 1.0:
            raise ValueError(f"fraction must lie in (0, 1), got {fraction!r}")
        n = len(self)
        groups = np.arange(n) if self.groups is None else self.groups
        uniq, inverse, counts = np.unique(groups, return_inverse=True, return_counts=True)
        if len(uniq) < 2:
            raise ValueError(f"cannot split {n} samples in {len(uniq)} group(s) into two non-empty parts")
        order = np.random.default_rng(seed).permutation(len(uniq))
        taken = np.cumsum(counts[order])
        n_first = int(np.clip(np.searchsorted(taken, fraction * n) + 1, 1, len(uniq) - 1))
        first_groups = np.zeros(len(uniq), dtype=bool)
        first_groups[order[:n_first]] = True
        mask = first_groups[inverse]
        return self.subset(np.flatnonzero(mask)), self.subset(np.flatnonzero(~mask))


def as_trajectories(predictor, data, batch_size: int = 4096) -> Trajectories:
    """`data` as Trajectories: itself, a (prediction, truth, last_pose) tuple, or a dataset run through `predictor`."""
    if isinstance(data, Trajectories):
        return data
    if isinstance(data, tuple) and len(data) in (2, 3):
        return Trajectories(*data)
    return Trajectories.from_data(predictor, data, batch_size=batch_size)
