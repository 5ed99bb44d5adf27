"""The dataset card: a markdown summary with one row per (track,) line, driver and speed and the sample
count of every split, in the layout of the PCMP paper's dataset table."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from f1race_env.controllers import DRIVER_KINDS
from f1race_env.racelines import RACELINE_KINDS

if TYPE_CHECKING:
    from benchmarks.dataset import RacingDataset

_NAMES = {
    "center": "Center",
    "left": "Left",
    "right": "Right",
    "race": "Race",
    "pure_pursuit": "Pure Pursuit",
    "stanley": "Stanley",
}


def table_order(trace_meta: dict) -> dict[tuple, tuple]:
    """Sort keys putting strata in the order of the paper's table (tracks as they appear)."""
    tracks = list(dict.fromkeys(trace_meta["track"].tolist()))
    order = {}
    for t, line, driver, speed in zip(
        *(trace_meta[k].tolist() for k in ("track", "line", "driver", "speed")), strict=True
    ):
        li = RACELINE_KINDS.index(line) if line in RACELINE_KINDS else len(RACELINE_KINDS)
        di = DRIVER_KINDS.index(driver) if driver in DRIVER_KINDS else len(DRIVER_KINDS)
        order[(t, line, driver, speed)] = (tracks.index(t), li, line, di, driver, speed)
    return order


def render_card(ds: RacingDataset, splits: dict[str, np.ndarray], title: str | None = None) -> str:
    """Markdown card: one row per (track,) line, driver, speed with the sample count of every split."""
    stratum, labels = ds.strata()
    names = list(splits)
    counts = np.zeros((len(labels), len(names)), dtype=np.int64)
    for j, name in enumerate(names):
        counts[:, j] = np.bincount(stratum[splits[name]], minlength=len(labels))
    used = np.zeros(len(ds), dtype=np.bool_)
    for idx in splits.values():
        used[idx] = True
    multi = len(ds.tracks) > 1
    heads = ["Track"] if multi else []
    heads += ["Race Line", "Controller", "Speed"] + [_split_title(n) for n in names]
    rows = []
    previous = (None, None, None)
    for (track, line, driver, speed), row in zip(labels, counts, strict=True):
        cells = [track] if multi else []
        cells += [
            _NAMES.get(line, line) if (track, line) != previous[:2] else "",
            _NAMES.get(driver, driver) if (track, line, driver) != previous else "",
            f"{speed:.2f}",
        ]
        if multi and track == previous[0]:
            cells[0] = ""
        previous = (track, line, driver)
        rows.append(cells + [str(v) for v in row])
    total = ["Total"] + [""] * (len(heads) - 1 - len(names)) + [str(v) for v in counts.sum(axis=0)]
    c = ds.config
    track_lengths = ", ".join(ds.tracks)
    lines_out = [
        title or f"Dataset card: {track_lengths}",
        "",
        f"- {len(ds)} samples from {ds.n_traces} traces of "
        f"{f'{c.laps:g} laps' if c.duration is None else f'{c.duration:g} s'} "
        f"({int(ds.trace_meta['length'].sum())} recorded steps at {1 / c.dt:g} Hz); key {ds.key}",
        f"- windows: {c.history} input steps, {c.horizon} target steps, stride {c.stride}; context: "
        f"curvature at {', '.join(f'{d:g}' for d in c.curvature_distances)} m ahead + s; "
        f"noise sigma {c.noise_sigma:g} at read time",
        f"- split: {', '.join(f'{n} {len(splits[n])}' for n in names)}; {int((~used).sum())} samples unused "
        "(gaps between splits)",
        "",
        _markdown_table(heads, rows + [total], numeric=len(names)),
    ]
    return "\n".join(lines_out)


def _split_title(name: str) -> str:
    return {"train": "Training", "val": "Validation", "test": "Test", "test_id": "Test (ID)"}.get(name, name)


def _markdown_table(heads: list[str], rows: list[list[str]], numeric: int) -> str:
    """A markdown table whose last `numeric` columns are right-aligned."""
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(heads)]
    right = [i >= len(heads) - numeric for i in range(len(heads))]

    def fmt(cells):
        out = [c.rjust(w) if r else c.ljust(w) for c, w, r in zip(cells, widths, right, strict=True)]
        return "| " + " | ".join(out) + " |"

    rule = "|".join("-" * (w + 1) + ":" if r else "-" * (w + 2) for w, r in zip(widths, right, strict=True))
    return "\n".join([fmt(heads), f"|{rule}|"] + [fmt(r) for r in rows])
