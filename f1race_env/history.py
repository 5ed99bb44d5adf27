"""Live prediction inputs: the last l observed poses of every car, laid out exactly as the dataset's samples.

A predictor trained on `benchmarks.dataset` samples takes `history (B, l, F)` and `context (B, K + 1)` as
`f1race_env.layout.SAMPLE_LAYOUT` defines them (`prediction_context` computes the context).
`PoseHistory` builds the same arrays from a running simulation, so the same predictor runs on dataset
samples and on live cars.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from f1race_env.layout import HISTORY_FEATURES, HISTORY_LEN, PREDICTION_CURVATURE_DISTANCES
from f1race_env.track import Track
from f1race_env.validation import check_int


def prediction_context(
    track: Track, s_last: np.ndarray, curvature_distances: Sequence[float] = PREDICTION_CURVATURE_DISTANCES
) -> np.ndarray:
    """Context (B, K + 1): curvature at each distance ahead of `s_last`, then `s_last` itself."""
    s_last = np.asarray(s_last, dtype=np.float64)
    context = np.empty(s_last.shape + (len(curvature_distances) + 1,))
    if len(curvature_distances):
        context[..., :-1] = track.curvature_ahead(s_last, np.asarray(curvature_distances, dtype=np.float64))
    context[..., -1] = s_last
    return context


class PoseHistory:
    """Ring buffer of the last `length` observed [x, y, theta, v, d] of N cars, plus their Frenet s.

    Call `push(poses, d, s)` (or `push_sim(sim)`) once per control step; once `ready`, `inputs()` returns
    the predictor's `(history, context)`.
    """

    def __init__(
        self,
        track: Track,
        n_cars: int,
        length: int = HISTORY_LEN,
        curvature_distances: Sequence[float] = PREDICTION_CURVATURE_DISTANCES,
    ):
        self.track = track
        self.length = check_int("length", length, 2)
        self.curvature_distances = tuple(float(c) for c in curvature_distances)
        self._rows = np.zeros((self.length, int(n_cars), len(HISTORY_FEATURES)))
        self._s = np.zeros(int(n_cars))
        self.count = 0

    @property
    def ready(self) -> bool:
        """True once `length` steps have been pushed since the last `clear`."""
        return self.count >= self.length

    def clear(self) -> None:
        self.count = 0

    def push(self, poses: np.ndarray, d: np.ndarray, s: np.ndarray) -> None:
        """Record one step: poses (N, 4) [x, y, theta (continuous), v], offsets d (N,), arc lengths s (N,)."""
        self._rows[self.count % self.length, :, :4] = poses
        self._rows[self.count % self.length, :, 4] = d
        self._s[:] = s
        self.count += 1

    def fill_past(self, sim) -> None:
        """Restart with `length` steps of made-up past: each car of `sim` (a `RaceSim`) as if it had driven
        straight at its current speed and heading for ``(length - 1) * sim.dt`` seconds (a car at rest stood
        still). Used at a reset, where a real history does not exist yet."""
        poses = sim.poses
        ago = sim.dt * np.arange(self.length - 1, -1, -1.0)  # oldest first, the last row is now
        past = np.repeat(poses[None], self.length, axis=0)
        driven = ago[:, None] * poses[None, :, 3]  # (length, N) metres driven since that row
        past[:, :, 0] -= driven * np.cos(poses[:, 2])
        past[:, :, 1] -= driven * np.sin(poses[:, 2])
        d = self.track.to_frenet(past[:, :, :2].reshape(-1, 2))[1].reshape(self.length, -1)
        self._rows[:, :, :4] = past
        self._rows[:, :, 4] = d
        self._s[:] = sim.s
        self.count = self.length

    def push_sim(self, sim) -> None:
        """Record the current step of a `RaceSim`."""
        self.push(sim.poses, sim.d, sim.s)

    def inputs(self) -> tuple[np.ndarray, np.ndarray]:
        """(history (N, length, 5), context (N, K + 1)) as float32, oldest step first."""
        if not self.ready:
            raise RuntimeError(f"PoseHistory needs {self.length} steps before inputs(), has {self.count}")
        oldest = self.count % self.length  # the ring buffer's row of the oldest step
        in_order = np.concatenate((self._rows[oldest:], self._rows[:oldest]))
        history = in_order.transpose(1, 0, 2).astype(np.float32, order="C")
        context = prediction_context(self.track, self._s, self.curvature_distances).astype(np.float32)
        return history, context
