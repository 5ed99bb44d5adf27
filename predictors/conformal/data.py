"""`Trajectories`: predictions with their true futures and last observed poses, the input of calibration.

Build them from a predictor and a dataset (`Trajectories.from_data(predictor, ds)`, any object with
`history`, `future` and optionally `context` and `meta`, e.g. a `RacingDataset` or `predictors.Samples`) or
directly from arrays.

`split` divides them into a fitting and a calibration part. When the recorded steps of every sample are known
(`trace` and `steps`, taken from a dataset's `meta["trace"]` and `meta["start"]`), the two parts share no
recorded step of any trace, neither input nor target: each trace is cut into contiguous runs of samples dealt
alternately to the two parts (`blocks` runs of each per trace, at a seeded random phase), and the fitting
samples whose steps overlap a calibration sample's are dropped (the "blocks" rule of `benchmarks.splits`,
stated on step intervals instead of window numbers; with the dataset's windows of 10 input + 60 target steps
at stride 10 that is up to 6 windows at every boundary). Without step information the samples are taken to
be independent and are dealt one by one at random.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from f1race_env.validation import check_int
from predictors.conformal.scores import as_pose, as_xy

#: Runs of fitting (and of calibration) samples per trace in `Trajectories.split`: few boundaries (each drops
#: up to span / stride - 1 fitting windows of densely windowed data), yet both parts spread over every trace.
FIT_BLOCKS = 2


def shares_steps(trace_a, steps_a, trace_b, steps_b) -> np.ndarray:
    """(N_a,) bool: sample i of `a` shares a recorded step with some sample of `b` of the same trace.

    `steps_*` are (N, 2) half-open intervals [first, stop) of recorded steps (input and target) per sample,
    `trace_*` (N,) the trace each belongs to.
    """
    trace_a, trace_b = np.asarray(trace_a, np.int64), np.asarray(trace_b, np.int64)
    steps_a, steps_b = np.asarray(steps_a, np.int64).reshape(-1, 2), np.asarray(steps_b, np.int64).reshape(-1, 2)
    out = np.zeros(len(trace_a), dtype=bool)
    for tr in np.intersect1d(trace_a, trace_b):
        ia = np.flatnonzero(trace_a == tr)
        b = steps_b[trace_b == tr]
        b = b[np.argsort(b[:, 0], kind="stable")]
        stop_max = np.maximum.accumulate(b[:, 1])
        # the b intervals starting before a's stop are b[:k]; one of them overlaps a iff the latest stop > a's first
        k = np.searchsorted(b[:, 0], steps_a[ia, 1], side="left")
        out[ia] = (k > 0) & (stop_max[np.maximum(k - 1, 0)] > steps_a[ia, 0])
    return out


def split_labels(n: int, fraction: float, seed: int, trace=None, steps=None, blocks: int = FIT_BLOCKS) -> np.ndarray:
    """(n,) labels 0 (first part), 1 (second part) or -1 (dropped) of `Trajectories.split`."""
    if not 0.0 < fraction < 1.0:
        raise ValueError(f"fraction must lie in (0, 1), got {fraction!r}")
    blocks = check_int("blocks", blocks, 1)
    if trace is None:
        n_first = int(np.clip(round(fraction * n), 1, max(n - 1, 1)))
        labels = np.ones(n, dtype=np.int64)
        labels[np.random.default_rng(seed).permutation(n)[:n_first]] = 0
        return labels
    trace, steps = np.asarray(trace, np.int64), np.asarray(steps, np.int64)
    labels = np.ones(n, dtype=np.int64)
    order = np.lexsort((steps[:, 0], trace))
    for group in np.split(order, np.flatnonzero(np.diff(trace[order])) + 1):
        if len(group) == 0:
            continue
        m = len(group)
        phase = np.random.default_rng([int(seed), int(trace[group[0]])]).random()
        position = ((np.arange(m) + 0.5) * blocks / m + phase) % 1.0
        labels[group[position < fraction]] = 0
    first = labels == 0
    labels[np.flatnonzero(first)[shares_steps(trace[first], steps[first], trace[~first], steps[~first])]] = -1
    return labels


@dataclass(eq=False)
class Trajectories:
    """N predicted and true trajectories.

    Attributes:
        prediction: (N, T, 2) predicted positions (world; extra pose columns are dropped).
        truth: (N, T, 2) true positions.
        last_pose: (N, 3) x, y, theta of the last observed pose (the rectangle frame), or None.
        ids: (N,) int64 sample ids (to check that fitting and calibration samples are disjoint), or None.
        trace: (N,) int64 trace (recording) of each sample, >= 0, or None.
        steps: (N, 2) int64 recorded steps [first, stop) each sample uses (input and target), or None; given
            with `trace`, `split` keeps its two parts free of shared steps.
    """

    prediction: np.ndarray
    truth: np.ndarray
    last_pose: np.ndarray | None = None
    ids: np.ndarray | None = None
    trace: np.ndarray | None = None
    steps: np.ndarray | None = None

    def __post_init__(self):
        self.prediction = np.ascontiguousarray(as_xy(self.prediction, "prediction"))
        self.truth = np.ascontiguousarray(as_xy(self.truth, "truth"))
        if self.prediction.ndim != 3 or self.prediction.shape != self.truth.shape:
            raise ValueError(
                f"prediction and truth must both have shape (N, T, >= 2), got "
                f"{self.prediction.shape} and {self.truth.shape}"
            )
        n = len(self.prediction)
        if self.last_pose is not None:
            self.last_pose = np.ascontiguousarray(as_pose(self.last_pose))
            if self.last_pose.shape != (n, 3):
                raise ValueError(f"last_pose must have shape ({n}, >= 3), got {self.last_pose.shape}")
        for name, shape in (("ids", (n,)), ("trace", (n,)), ("steps", (n, 2))):
            value = getattr(self, name)
            if value is not None:
                value = np.asarray(value, dtype=np.int64)
                if value.shape != shape:
                    raise ValueError(f"{name} must have shape {shape}, got {value.shape}")
                setattr(self, name, value)
        if (self.trace is None) != (self.steps is None):
            raise ValueError("trace and steps go together: give both (the recorded steps of every sample) or neither")
        if self.trace is not None:
            if np.any(self.trace < 0):
                raise ValueError(f"trace numbers must be >= 0, got {int(self.trace.min())}")
            if np.any(self.steps[:, 1] <= self.steps[:, 0]):
                i = int(np.flatnonzero(self.steps[:, 1] <= self.steps[:, 0])[0])
                raise ValueError(
                    f"steps must be intervals [first, stop) with stop > first, got {self.steps[i]} for sample {i}"
                )

    def __len__(self) -> int:
        return len(self.prediction)

    @property
    def horizon(self) -> int:
        return self.prediction.shape[1]

    @classmethod
    def from_data(cls, predictor, data, batch_size: int = 4096) -> Trajectories:
        """Run `predictor.predict(history, context)` (or a plain callable) over `data` in batches.

        `data` needs `history` (N, l, F) and `future` (N, T, >= 2); `context` and `meta` are used if present
        (`meta["sample_id"]` -> ids; `meta["trace"]` with `meta["start"]`, the first input step, or else
        `meta["window"]` times the config's stride -> trace and steps [start, start + l + T)). The last pose is
        the last history row, so a noisy dataset view gives the noisy pose the predictor saw.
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
            raise ValueError(
                f"the predictor returned shape {prediction.shape[:2]} for {n} samples of horizon {future.shape[1]}"
            )
        meta = getattr(data, "meta", None) or {}
        trace = steps = None
        if "trace" in meta and ("start" in meta or "window" in meta):
            if "start" in meta:
                start = np.asarray(meta["start"], np.int64)
            else:
                stride = int(getattr(getattr(data, "config", None), "stride", 1) or 1)
                start = np.asarray(meta["window"], np.int64) * stride
            trace = np.asarray(meta["trace"], np.int64)
            steps = np.stack([start, start + history.shape[1] + future.shape[1]], axis=1)
        return cls(prediction, future[..., :2], history[:, -1, :3], ids=meta.get("sample_id"), trace=trace, steps=steps)

    def subset(self, index) -> Trajectories:
        idx = np.asarray(index)

        def take(a):
            return None if a is None else a[idx]

        return Trajectories(
            self.prediction[idx],
            self.truth[idx],
            take(self.last_pose),
            take(self.ids),
            take(self.trace),
            take(self.steps),
        )

    def split_labels(self, fraction: float = 0.5, seed: int = 0, blocks: int = FIT_BLOCKS) -> np.ndarray:
        """(N,) labels of `split`: 0 first (fitting) part, 1 second (calibration) part, -1 dropped."""
        labels = split_labels(len(self), fraction, seed, self.trace, self.steps, blocks)
        if not (labels == 0).any() or not (labels == 1).any():
            raise ValueError(
                f"cannot split {len(self)} samples into two non-empty parts at fraction {fraction:g}"
                + ("" if self.trace is None else " without shared steps")
            )
        return labels

    def split(
        self, fraction: float = 0.5, seed: int = 0, blocks: int = FIT_BLOCKS
    ) -> tuple[Trajectories, Trajectories]:
        """(first, second): about `fraction` of the samples in `first` (the fitting part), seeded.

        With `trace` and `steps`, the parts share no recorded step (module docstring): `blocks` runs of each
        part per trace, and the first part loses its samples that overlap the second (so it holds a little
        less than `fraction`; the second part keeps all its samples). Otherwise samples are dealt at random.
        """
        labels = self.split_labels(fraction, seed, blocks)
        return self.subset(np.flatnonzero(labels == 0)), self.subset(np.flatnonzero(labels == 1))

    def shares_steps_with(self, other: Trajectories) -> np.ndarray:
        """(N,) bool: which samples share a recorded step with a sample of `other` (needs trace and steps
        on both; raises otherwise)."""
        if self.trace is None or other.trace is None:
            raise ValueError("shared steps need trace and steps on both sets of trajectories")
        return shares_steps(self.trace, self.steps, other.trace, other.steps)


def as_trajectories(predictor, data, batch_size: int = 4096) -> Trajectories:
    """`data` as Trajectories: itself, a (prediction, truth, last_pose) tuple, or a dataset run through `predictor`."""
    if isinstance(data, Trajectories):
        return data
    if isinstance(data, tuple) and len(data) in (2, 3):
        return Trajectories(*data)
    return Trajectories.from_data(predictor, data, batch_size=batch_size)
