"""Train / val / test splits of the dataset's samples, stratified by trace (see "Splits" in
`benchmarks.dataset` for the kinds, the modes and the no-shared-step guarantee).

`split_dataset` is `RacingDataset.split`; it reads only the samples' metadata ("trace", "window", "line",
"track") and the windowing of the config.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from f1race_env.validation import check_int

if TYPE_CHECKING:
    from benchmarks.dataset import RacingDataset

SPLIT_KINDS = ("id", "ood", "tracks")
SPLIT_MODES = ("blocks", "interleaved")


def split_dataset(
    ds: RacingDataset,
    kind: str = "id",
    seed: int = 0,
    *,
    mode: str = "blocks",
    fractions: Sequence[float] = (0.8, 0.1, 0.1),
    blocks_per_trace: int = 20,
    test_tracks: Sequence[str] | None = None,
    test_line: str = "race",
) -> dict[str, np.ndarray]:
    """Index arrays (sorted int64 positions) of the splits; see the module docstring of `benchmarks.dataset`.

    Args:
        kind: "id" -> train / val / test; "ood" -> train / val / test_id on the lines other than
            `test_line` and test = all `test_line` samples; "tracks" -> train / val / test_id on the
            tracks not in `test_tracks` and test = all samples of `test_tracks`.
        seed: seed of the assignment (the same seed gives the same split).
        mode: "blocks" (contiguous blocks, gaps between splits) or "interleaved" (the paper's).
        fractions: shares of train, val and test (or test_id) within every trace.
        blocks_per_trace: blocks each trace is cut into in "blocks" mode (20: 16 / 2 / 2).
    """
    if kind not in SPLIT_KINDS:
        raise ValueError(f"split kind must be one of {SPLIT_KINDS}, got {kind!r}")
    if mode not in SPLIT_MODES:
        raise ValueError(f"split mode must be one of {SPLIT_MODES}, got {mode!r}")
    fractions = np.asarray(fractions, dtype=np.float64)
    if fractions.shape != (3,) or np.any(fractions < 0) or not np.isclose(fractions.sum(), 1.0):
        raise ValueError(f"fractions must be three shares >= 0 adding up to 1, got {fractions.tolist()}")
    blocks_per_trace = check_int("blocks_per_trace", blocks_per_trace, 1)
    meta, config = ds.meta, ds.config
    if kind == "id":
        held_out = np.zeros(len(ds), dtype=np.bool_)
        names = ("train", "val", "test")
    elif kind == "ood":
        present = set(meta["line"].tolist())
        if test_line not in present or not present - {test_line}:
            raise ValueError(
                f"an 'ood' split needs samples of the test line {test_line!r} and of other lines; "
                f"this dataset has lines {sorted(present)}"
            )
        held_out = meta["line"] == test_line
        names = ("train", "val", "test_id")
    else:
        if not test_tracks:
            raise ValueError("a 'tracks' split needs test_tracks (names of the held-out tracks)")
        test_tracks = [test_tracks] if isinstance(test_tracks, str) else list(test_tracks)
        present = set(meta["track"].tolist())
        missing = [t for t in test_tracks if t not in present]
        if missing or not present - set(test_tracks):
            raise ValueError(
                f"test_tracks {test_tracks} must name some, not all, of the dataset's tracks {sorted(present)}"
            )
        held_out = np.isin(meta["track"], test_tracks)
        names = ("train", "val", "test_id")
    rest = np.flatnonzero(~held_out)
    gap = gap_windows(config.history, config.horizon, config.stride, mode)
    labels = _assign(meta["trace"][rest], meta["window"][rest], fractions, mode, seed, blocks_per_trace, gap)
    out = {name: rest[labels == k] for k, name in enumerate(names)}
    if kind != "id":
        out["test"] = np.flatnonzero(held_out)
    return out


def gap_windows(history: int, horizon: int, stride: int, mode: str) -> int:
    """Windows to leave between samples of different splits: enough that no recorded step is shared by
    inputs or targets ("blocks") or by inputs ("interleaved")."""
    span = history + horizon if mode == "blocks" else history
    return max(0, -(-span // stride) - 1)


def _shares(fractions: np.ndarray, total: int) -> np.ndarray:
    """Integer counts adding up to `total` in the given proportions (largest remainder), each > 0 share
    getting at least one when `total` allows."""
    raw = fractions * total
    counts = np.floor(raw).astype(np.int64)
    for i in np.argsort(-(raw - counts), kind="stable")[: total - counts.sum()]:
        counts[i] += 1
    for i in np.flatnonzero((fractions > 0) & (counts == 0)):
        donor = int(np.argmax(counts))
        if counts[donor] > 1:
            counts[donor] -= 1
            counts[i] += 1
    return counts


def _assign(traces, windows, fractions, mode, seed, blocks_per_trace, gap) -> np.ndarray:
    """Split label (0, 1, 2, or -1 for a dropped gap window) of each sample, trace by trace."""
    labels = np.full(len(traces), -1, dtype=np.int64)
    order = np.lexsort((windows, traces))
    bounds = np.flatnonzero(np.diff(traces[order])) + 1
    for group in np.split(order, bounds):
        if len(group) == 0:
            continue
        rng = np.random.default_rng([int(seed), int(traces[group[0]])])
        m = len(group)
        if mode == "interleaved":
            lab = rng.permutation(np.repeat(np.arange(3), _shares(fractions, m)))
        else:
            n_blocks = min(blocks_per_trace, m)
            edges = np.round(np.linspace(0, m, n_blocks + 1)).astype(np.int64)
            counts = _shares(fractions, n_blocks)
            held = int(counts[1] + counts[2])
            if counts[0] >= held - 1:  # room to put a train block between any two val / test blocks
                slots = np.sort(rng.choice(n_blocks - held + 1, size=held, replace=False)) + np.arange(held)
                block_labels = np.zeros(n_blocks, dtype=np.int64)
                block_labels[slots] = rng.permutation(np.repeat([1, 2], counts[1:]))
            else:
                block_labels = rng.permutation(np.repeat(np.arange(3), counts))
            lab = np.repeat(block_labels, np.diff(edges))
        labels[group] = _enforce_gap(windows[group], lab, gap)
    return labels


def _enforce_gap(windows: np.ndarray, lab: np.ndarray, gap: int) -> np.ndarray:
    """Drop windows (label -1) so that windows of different splits are more than `gap` windows apart.

    Windows of split 0 (train) yield: val / test windows are kept unless they come within `gap` of an
    earlier kept window of the other non-train split; then train windows within `gap` of any kept non-train
    window are dropped. `windows` is sorted.
    """
    if gap <= 0 or len(lab) == 0:
        return lab
    lab = lab.copy()
    other = np.flatnonzero(lab > 0)
    last = {1: -(10**18), 2: -(10**18)}
    for i in other:
        mine = lab[i]
        theirs = 3 - mine
        if windows[i] - last[theirs] <= gap:
            lab[i] = -1
        else:
            last[mine] = windows[i]
    kept = windows[lab > 0]
    train = np.flatnonzero(lab == 0)
    if len(kept) and len(train):
        w = windows[train]
        lo = np.searchsorted(kept, w - gap, side="left")
        hi = np.searchsorted(kept, w + gap, side="right")
        lab[train[hi > lo]] = -1
    return lab
