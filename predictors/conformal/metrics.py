"""Region quality: coverage per dimension and jointly, per step and over the whole trajectory; areas, widths.

Vocabulary (T steps, D dimensions):
- single-step coverage: the fraction of (trajectory, step) pairs whose true point lies in that step's region
  (per dimension, and jointly over the dimensions), also given per step;
- trajectory (multi-step) coverage: the fraction of trajectories whose every step lies in its region.
A "single" calibration promises joint single-step coverage >= 1 - delta at every step; "multi" and "joint"
promise trajectory coverage >= 1 - delta.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field

import numpy as np


@dataclass
class CoverageReport:
    """Coverage and size of the regions of one calibration on test trajectories (see the module docstring).

    Attributes:
        kind, level, delta, delta_bar, n_cal, k, dims: from the calibration.
        n: test trajectories.
        step_dim: (T, D) coverage of every step and dimension; step: (T,) joint over the dimensions.
        single_dim: (D,) single-step coverage per dimension (mean over steps); single: joint.
        trajectory_dim: (D,) trajectories inside in every step, per dimension; trajectory: in all dimensions.
        area_step: (T,) mean area (m^2) per step (inf if any region of the step is unbounded); area: overall.
        width_step: (T, D) mean widths (upper - lower; the circle's radius).
        unbounded_fraction: share of (trajectory, step) regions that are unbounded.
    """

    kind: str
    level: str
    delta: float
    delta_bar: float
    n_cal: int
    k: int
    dims: tuple[str, ...]
    n: int
    step_dim: np.ndarray = field(repr=False)
    step: np.ndarray = field(repr=False)
    single_dim: np.ndarray
    single: float
    trajectory_dim: np.ndarray
    trajectory: float
    area_step: np.ndarray = field(repr=False)
    area: float
    width_step: np.ndarray = field(repr=False)
    unbounded_fraction: float

    def to_dict(self) -> dict:
        """Plain JSON values (arrays as lists; inf as the string "inf")."""

        def plain(v):
            if isinstance(v, np.ndarray):
                return [plain(x) for x in v.tolist()]
            if isinstance(v, list | tuple):
                return [plain(x) for x in v]
            if isinstance(v, float) and not np.isfinite(v):
                return str(v)
            return v

        return {k: plain(v) for k, v in asdict(self).items()}

    def summary(self) -> str:
        dims = ", ".join(f"{d} {100 * c:.2f}%" for d, c in zip(self.dims, self.single_dim, strict=True))
        tdims = ", ".join(f"{d} {100 * c:.2f}%" for d, c in zip(self.dims, self.trajectory_dim, strict=True))
        return (
            f"{self.kind}/{self.level} (1 - delta = {1 - self.delta:g}, delta_bar = {self.delta_bar:.3g}, "
            f"n_cal = {self.n_cal}, k = {self.k}) on {self.n} trajectories: single-step {dims}, joint "
            f"{100 * self.single:.2f}%; trajectory {tdims}, joint {100 * self.trajectory:.2f}%; mean area "
            f"{self.area:.3g} m^2 (last step {self.area_step[-1]:.3g}); unbounded "
            f"{100 * self.unbounded_fraction:.1f}%"
        )


def coverage_report(
    region,
    truth: np.ndarray | None,
    *,
    n_cal: int = 0,
    k: int = 0,
    delta_bar: float = float("nan"),
    errors: np.ndarray | None = None,
) -> CoverageReport:
    """The `CoverageReport` of a batched `Region` (B, T) against true positions (B, T, >= 2).

    `errors`: the signed errors (B, T, D) of the truth in the region's score frame (`scores.signed_errors`),
    if already known; they replace `truth` (and skip its Frenet projection).
    """
    if region.single:
        raise ValueError("coverage needs a batch of regions, not a single one")
    if errors is None:
        inside = region.contains(truth)  # (N, T, D)
    else:
        errors = np.asarray(errors, dtype=np.float64)
        if errors.shape != region.lower.shape:
            raise ValueError(f"errors must have the regions' shape {region.lower.shape}, got {errors.shape}")
        inside = (region.lower <= errors) & (errors <= region.upper)
    step_in = inside.all(axis=-1)
    area = region.area()
    return CoverageReport(
        kind=region.kind,
        level=region.level,
        delta=float(region.delta),
        delta_bar=float(delta_bar),
        n_cal=int(n_cal),
        k=int(k),
        dims=tuple(region.dims),
        n=len(inside),
        step_dim=inside.mean(axis=0),
        step=step_in.mean(axis=0),
        single_dim=inside.mean(axis=(0, 1)),
        single=float(step_in.mean()),
        trajectory_dim=inside.all(axis=1).mean(axis=0),
        trajectory=float(step_in.all(axis=1).mean()),
        area_step=area.mean(axis=0),
        area=float(area.mean()),
        width_step=region.widths.mean(axis=0),
        unbounded_fraction=float(region.unbounded.mean()),
    )


def coverage_table(reports: Mapping[str, CoverageReport]) -> str:
    """A markdown table of several reports (one row each, keyed by a label)."""
    heads = [
        "region",
        "level",
        "delta_bar",
        "n_cal",
        "k",
        "single-step per dim",
        "single-step joint",
        "trajectory per dim",
        "trajectory joint",
        "mean area m^2",
        "area at T m^2",
        "unbounded",
    ]
    rows = []
    for label, r in reports.items():
        rows.append(
            [
                label,
                r.level,
                f"{r.delta_bar:.3g}",
                str(r.n_cal),
                str(r.k),
                " / ".join(f"{d} {100 * c:.2f}" for d, c in zip(r.dims, r.single_dim, strict=True)),
                f"{100 * r.single:.2f}",
                " / ".join(f"{d} {100 * c:.2f}" for d, c in zip(r.dims, r.trajectory_dim, strict=True)),
                f"{100 * r.trajectory:.2f}",
                f"{r.area:.3g}",
                f"{r.area_step[-1]:.3g}",
                f"{100 * r.unbounded_fraction:.0f}%",
            ]
        )
    widths = [max(len(h), *(len(row[i]) for row in rows)) for i, h in enumerate(heads)]

    def line(cells: list[str]) -> str:
        return "| " + " | ".join(c.ljust(w) for c, w in zip(cells, widths, strict=True)) + " |"

    return "\n".join([line(heads), "|" + "|".join("-" * (w + 2) for w in widths) + "|"] + [line(r) for r in rows])
