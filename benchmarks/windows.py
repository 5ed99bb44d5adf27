"""Cutting recorded traces into samples: window positions, the stored arrays, and the sample arrays.

A trace of T states gives windows starting at 0, stride, 2 stride, ... while start + history + horizon <= T
(see `benchmarks.dataset` for the layout). `stored_arrays` turns traces into the arrays the cache keeps
(`STORED_ARRAYS`: traces plus window positions and context, no duplicated steps); `sample_arrays` rebuilds
history, future, context and metadata from them.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from benchmarks.scenarios import D, S, Traces
from f1race_env.history import prediction_context  # noqa: F401 (re-exported)
from f1race_env.layout import FUTURE_FEATURES, HISTORY_FEATURES  # noqa: F401 (re-exported)

if TYPE_CHECKING:
    from benchmarks.dataset import DatasetConfig

#: Names of the arrays `stored_arrays` returns (and the cache holds).
STORED_ARRAYS = (
    "traces",
    "trace_offsets",
    "trace_line",
    "trace_driver",
    "trace_speed",
    "lap_times",
    "sample_trace",
    "sample_start",
    "context",
)


def window_starts(lengths: np.ndarray, history: int, horizon: int, stride: int) -> tuple[np.ndarray, np.ndarray]:
    """(trace, start) of every window: starts 0, stride, 2 stride, ... while start + history + horizon <= T.

    `lengths` are the traces' numbers of recorded states T.
    """
    lengths = np.asarray(lengths, dtype=np.int64)
    counts = np.maximum((lengths - history - horizon) // stride + 1, 0)
    trace = np.repeat(np.arange(len(lengths), dtype=np.int64), counts)
    first = np.concatenate([[0], np.cumsum(counts)[:-1]])
    start = (np.arange(counts.sum(), dtype=np.int64) - np.repeat(first, counts)) * stride
    return trace, start


def stored_arrays(traces: Traces, config: DatasetConfig) -> dict[str, np.ndarray]:
    """The arrays stored in the cache (names `STORED_ARRAYS`) for recorded traces."""
    sample_trace, sample_start = window_starts(traces.lengths, config.history, config.horizon, config.stride)
    last = traces.offsets[sample_trace] + sample_start + config.history - 1
    context = prediction_context(traces.track, traces.data[last, S], config.curvature_distances)
    return {
        "traces": traces.data,
        "trace_offsets": traces.offsets,
        "trace_line": np.array([sc.line for sc in traces.scenarios], dtype=np.str_),
        "trace_driver": np.array([sc.driver for sc in traces.scenarios], dtype=np.str_),
        "trace_speed": np.array([sc.speed for sc in traces.scenarios], dtype=np.float64),
        "lap_times": traces.lap_times,
        "sample_trace": sample_trace,
        "sample_start": sample_start,
        "context": context,
    }


def sample_arrays(arrays: dict, config: DatasetConfig, track_name: str, dtype) -> dict:
    """The `RacingDataset` fields (history, future, context, meta, traces, trace_offsets, trace_meta,
    lap_times) materialised from the stored arrays."""
    data = arrays["traces"]
    offsets = arrays["trace_offsets"].astype(np.int64)
    sample_trace = arrays["sample_trace"].astype(np.int64)
    start = arrays["sample_start"].astype(np.int64)
    l, n = config.history, config.horizon
    rows0 = offsets[sample_trace] + start
    hist_rows = rows0[:, None] + np.arange(l)
    fut_rows = rows0[:, None] + np.arange(l, l + n)
    hist_src = np.ascontiguousarray(data[:, : D + 1], dtype=dtype)
    fut_src = np.ascontiguousarray(data[:, : len(FUTURE_FEATURES)], dtype=dtype)
    history = np.take(hist_src, hist_rows, axis=0)
    future = np.take(fut_src, fut_rows, axis=0)
    n_traces = len(offsets) - 1
    trace_meta = {
        "track": np.array([track_name] * n_traces, dtype=np.str_),
        "line": arrays["trace_line"],
        "driver": arrays["trace_driver"],
        "speed": arrays["trace_speed"].astype(np.float64),
        "length": np.diff(offsets),
    }
    meta = {
        "track": trace_meta["track"][sample_trace],
        "line": trace_meta["line"][sample_trace],
        "driver": trace_meta["driver"][sample_trace],
        "speed": trace_meta["speed"][sample_trace],
        "trace": sample_trace,
        "start": start,
        "window": start // config.stride,
        "sample_id": np.arange(len(start), dtype=np.int64),
    }
    return {
        "history": history,
        "future": future,
        "context": np.ascontiguousarray(arrays["context"], dtype=dtype),
        "meta": meta,
        "traces": data,
        "trace_offsets": offsets,
        "trace_meta": trace_meta,
        "lap_times": arrays["lap_times"],
    }
