"""`ConformalRegions`: calibrate regions around any predictor once, then get the region of every new prediction.

    from predictors.conformal import ConformalRegions

    regions = ConformalRegions.calibrate(predictor, val, kind="frenet", level="single", delta=0.05, track=track)
    region = regions.region(prediction, last_pose)      # (B, T, 4) or (T, 4) world poses, (B, 3+) poses
    region.polygons()                                   # (B, T, M, 2) world polygons; region.lower / .upper
    report = regions.evaluate(predictor, test)          # coverage, areas, widths, unbounded share
    regions.save("runs/ctrv_frenet"); ConformalRegions.load("runs/ctrv_frenet", track=track)

Levels (D dimensions of the kind, T steps, overall miscoverage delta):

- ``"single"``: every (t, j) interval at delta_bar = delta / D; each step's box holds the true point with
  probability >= 1 - delta (union bound over the dimensions), as the paper's single-step regions.
- ``"multi"``: delta_bar = delta / (D T): the whole trajectory lies in its boxes with probability
  >= 1 - delta (union bound over dimensions and steps). Needs n_cal >= D T / delta - 1 (2,399 for T = 60,
  D = 2, delta = 0.05); fewer give unbounded regions, reported as such.
- ``"paper"``: delta_bar = delta / T, the paper's multi-step variant: it bounds the steps but not the
  dimensions, so its guarantee is only 1 - D delta for the whole trajectory.
- ``"joint"``: one max-normalised score per trajectory (`joint`): exact whole-trajectory coverage
  (>= 1 - delta, < 1 - delta + 1 / (n_cal + 1)) with a smaller area than the union bound.

The fitting split (the CQR quantiles, the joint scales) and the calibration split must be independent, and
the calibration split must be exchangeable with the data the regions will be used on. By default `calibrate`
splits the data it is given (the validation / calibration set; never the predictor's training set) into a
fitting part (about `fit_fraction` of it) and a calibration part that share no recorded step: contiguous runs
of windows per trace, the fitting windows that overlap a calibration window dropped (`Trajectories.split`;
dataset windows carry their trace and steps in `meta`). `fit_data=` uses a separate fitting set instead, e.g.
the training set as the paper did; all of `data` then calibrates. That is valid when the two sets share no
recorded step, as the dataset's "blocks" splits guarantee. The paper's "interleaved" split only keeps inputs
apart (targets of a training window overlap inputs of the next 6 windows, some of them validation windows),
so the independence is approximate: `info["fit_overlap"]` counts the calibration windows that share a step
with a fitting window. A learned predictor's errors on its own training data are also optimistic, so such
regions lose efficiency.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from f1race_env.storage import atomic_write, content_hash
from predictors.conformal.cqr import cqr_residuals, fit_cqr, fit_quantiles
from predictors.conformal.data import Trajectories, as_trajectories
from predictors.conformal.joint import joint_fit, joint_scores
from predictors.conformal.metrics import CoverageReport, coverage_report
from predictors.conformal.quantile import conformal_quantile, conformal_rank, min_calibration_size
from predictors.conformal.regions import Region
from predictors.conformal.scores import DIMS, ONE_SIDED, as_pose, as_xy, check_kind, signed_errors, track_fingerprint

LEVELS = ("single", "multi", "paper", "joint")
#: 2: the sidecar's sha256 covers the description (kind, level, delta, divisor, track, ...) and the arrays.
FORMAT_VERSION = 2
_ARRAYS = ("q_low", "q_high", "scale", "residuals")


class UnboundedRegionWarning(UserWarning):
    """The calibration set is too small for the asked level: the regions are unbounded (inf bounds)."""


class CalibrationFileError(ValueError):
    """A saved calibration that cannot be used (missing, corrupt, altered, another format, another track)."""


def check_level(level: str) -> str:
    """`level` if it is a calibration level, else a ValueError naming the valid ones."""
    if level not in LEVELS:
        raise ValueError(f"level must be one of {LEVELS}, got {level!r}")
    return level


def level_divisor(level: str, n_dims: int, horizon: int) -> int:
    """delta_bar = delta / divisor: D (single), D T (multi), T (paper), 1 (joint: one quantile)."""
    return {"single": n_dims, "multi": n_dims * horizon, "paper": horizon, "joint": 1}[check_level(level)]


@dataclass(eq=False)
class ConformalRegions:
    """A calibration: fitting quantiles and sorted calibration residuals of one kind and level.

    Build it with `calibrate` (from a predictor and data) or `from_errors` (from signed errors); the
    constructor takes the stored arrays (as `load` does).

    Attributes:
        kind, level, delta: the region kind, the level and the overall miscoverage.
        q_low, q_high: (T, D) fitting quantiles at delta_bar / 2, 1 - delta_bar / 2 (level "joint": both hold
            the fitting medians c).
        scale: (2, T, D) joint scales [h_low, h_high] (level "joint"), else None.
        residuals: sorted calibration residuals: (n_cal, T, D) CQR scores R, or (n_cal,) joint scores S.
        n_fit: fitting samples.
        track: the track (kind "frenet").
        info: how the data was split, and any notes (saved with the calibration).
        lower, upper: (T, D) the calibrated bounds (offsets from the prediction; see `regions`).
    """

    kind: str
    level: str
    delta: float
    q_low: np.ndarray
    q_high: np.ndarray
    scale: np.ndarray | None
    residuals: np.ndarray
    n_fit: int
    track: object = field(default=None, repr=False)
    info: dict = field(default_factory=dict)

    def __post_init__(self):
        check_kind(self.kind)
        check_level(self.level)
        self.delta = float(self.delta)
        if not 0.0 < self.delta < 1.0:
            raise ValueError(f"delta must lie in (0, 1), got {self.delta!r}")
        self.track = as_track(self.track)
        if self.kind == "frenet" and self.track is None:
            raise ValueError("Frenet regions need the track (track=...)")
        self.q_low = np.asarray(self.q_low, dtype=np.float64)
        self.q_high = np.asarray(self.q_high, dtype=np.float64)
        self.residuals = np.asarray(self.residuals, dtype=np.float64)
        if self.q_low.ndim != 2 or self.q_low.shape[1] != len(DIMS[self.kind]) or self.q_high.shape != self.q_low.shape:
            raise ValueError(
                f"q_low and q_high must have shape (T, {len(DIMS[self.kind])}), got {self.q_low.shape} "
                f"and {self.q_high.shape}"
            )
        if self.level == "joint":
            if self.scale is None:
                raise ValueError("a joint calibration needs its scales")
            self.scale = np.asarray(self.scale, dtype=np.float64)
            if self.scale.shape != (2, *self.q_low.shape):
                raise ValueError(
                    f"joint scales must have shape (2, T, D) = (2, {self.q_low.shape}), got {self.scale.shape}"
                )
            expect = 1
        else:
            self.scale = None
            expect = 3
        if self.residuals.ndim != expect or (expect == 3 and self.residuals.shape[1:] != self.q_low.shape):
            raise ValueError(
                f"residuals of a {self.level!r} calibration must have {expect} axes matching (T, D) = "
                f"{self.q_low.shape}, got {self.residuals.shape}"
            )
        self.one_sided = np.asarray(ONE_SIDED[self.kind], dtype=bool)
        self.lower, self.upper = self.bounds_at(self.delta)

    def __repr__(self) -> str:
        state = "UNBOUNDED" if self.unbounded else "bounded"
        return (
            f"ConformalRegions({self.kind!r}, level={self.level!r}, delta={self.delta:g}, "
            f"delta_bar={self.delta_bar:.3g}, n_fit={self.n_fit}, n_cal={self.n_cal}, k={self.k}, {state})"
        )

    # --- derived facts ------------------------------------------------------------------------------
    @property
    def dims(self) -> tuple[str, ...]:
        return DIMS[self.kind]

    @property
    def horizon(self) -> int:
        return self.q_low.shape[0]

    @property
    def n_cal(self) -> int:
        return len(self.residuals)

    @property
    def divisor(self) -> int:
        return level_divisor(self.level, len(self.dims), self.horizon)

    @property
    def delta_bar(self) -> float:
        """The miscoverage of each calibrated quantile: delta / divisor."""
        return self.delta / self.divisor

    @property
    def k(self) -> int:
        """The rank of the conformal quantile among the n_cal residuals (> n_cal: unbounded)."""
        return conformal_rank(self.n_cal, self.delta_bar)

    @property
    def unbounded(self) -> bool:
        """The calibration set is too small for the level: every region is unbounded."""
        return self.k > self.n_cal

    @property
    def min_calibration_size(self) -> int:
        """Calibration samples needed for bounded regions at this level."""
        return min_calibration_size(self.delta_bar)

    # --- calibration --------------------------------------------------------------------------------
    @classmethod
    def calibrate(
        cls,
        predictor,
        data,
        *,
        fit_data=None,
        kind: str = "rectangle",
        delta: float = 0.05,
        level: str = "single",
        track=None,
        fit_fraction: float = 0.5,
        seed: int = 0,
        batch_size: int = 4096,
    ) -> ConformalRegions:
        """Calibrate regions of `kind` at `level` for `predictor` on `data`.

        Args:
            predictor: anything with `predict(history, context)` (or a callable); None if the data are
                `Trajectories` (precomputed predictions).
            data: the calibration set: a dataset (`history`, `future`, `context`, `meta`), `predictors.Samples`,
                `Trajectories` or a (prediction, truth, last_pose) tuple. Without `fit_data` it is split into a
                fitting part (about `fit_fraction` of it) and a calibration part sharing no recorded step.
            fit_data: a separate fitting set (disjoint from `data`), e.g. the training set to follow the paper.
            kind: "rectangle", "frenet" (needs `track`) or "circle".
            track: a `Track`, or a spec `f1race_env.tracks.get_track` reads (a built-in name such as
                "hairpin", "generated-<seed>", a centerline CSV path).
            delta: overall miscoverage (0.05 for 95% regions).
            level: "single", "multi", "paper" or "joint" (module docstring).
            fit_fraction: share of `data` that fits the quantiles when `fit_data` is None.
            seed: seed of the fit / calibration split.

        Calibration size: a level needs n_cal >= divisor / delta - 1 calibration windows for bounded regions
        (`min_calibration_size`). For "multi" that is D T / delta - 1 = 2,399 at T = 60, D = 2, delta = 0.05,
        and a paper-size validation split (about 4,330 windows) halved by the default `fit_fraction=0.5`
        leaves about 2,170: every "multi" region is then unbounded, reported as such (inf bounds, an
        `UnboundedRegionWarning`, `unbounded` True), never clipped. To get bounded "multi" regions pass
        `fit_data=train` (as the paper: all of `data` calibrates), or a calibration set large enough that its
        calibration part reaches the minimum, or a smaller `fit_fraction` (at most about 1 - 2,399 / n; the
        warning names the largest that works for the data given, 0.44 for 4,330 windows). "joint" gives
        whole-trajectory coverage from 19 calibration windows at delta = 0.05.
        """
        check_kind(kind)
        check_level(level)
        track = as_track(track)
        base = as_trajectories(predictor, data, batch_size)
        if fit_data is None:
            labels = base.split_labels(fit_fraction, seed)
            fit, cal = base.subset(np.flatnonzero(labels == 0)), base.subset(np.flatnonzero(labels == 1))
            info = {
                "fit": "split",
                "fit_fraction": float(fit_fraction),
                "seed": int(seed),
                "step_disjoint": base.trace is not None,
                "n_dropped": int(np.sum(labels < 0)),
            }
        else:
            fit, cal = as_trajectories(predictor, fit_data, batch_size), base
            if fit.ids is not None and cal.ids is not None:
                shared = np.intersect1d(fit.ids, cal.ids)
                if len(shared):
                    raise ValueError(
                        f"fit_data and data share {len(shared)} samples (e.g. sample id {shared[0]}): "
                        "the fitting and calibration splits must be disjoint"
                    )
            overlap = None if fit.trace is None or cal.trace is None else int(cal.shares_steps_with(fit).sum())
            info = {"fit": "given", "fit_overlap": overlap}
        if fit.horizon != cal.horizon:
            raise ValueError(f"fitting horizon {fit.horizon} != calibration horizon {cal.horizon}")
        fit_err = signed_errors(kind, fit.prediction, fit.truth, fit.last_pose, track)
        cal_err = signed_errors(kind, cal.prediction, cal.truth, cal.last_pose, track)
        out = cls.from_errors(fit_err, cal_err, kind=kind, level=level, delta=delta, track=track, info=info, warn=False)
        if out.unbounded:
            warnings.warn(
                out._unbounded_message() + " " + _advice(out, base, fit_data is None, fit_fraction, seed),
                UnboundedRegionWarning,
                stacklevel=2,
            )
        return out

    @classmethod
    def from_errors(
        cls,
        fit_errors: np.ndarray,
        cal_errors: np.ndarray,
        *,
        kind: str = "rectangle",
        level: str = "single",
        delta: float = 0.05,
        track=None,
        info: dict | None = None,
        warn: bool = True,
    ) -> ConformalRegions:
        """Calibrate from signed errors (N, T, D) of the kind's score (`scores.signed_errors`)."""
        check_kind(kind)
        check_level(level)
        track = as_track(track)
        fit_errors = np.asarray(fit_errors, dtype=np.float64)
        cal_errors = np.asarray(cal_errors, dtype=np.float64)
        d = len(DIMS[kind])
        for name, e in (("fitting", fit_errors), ("calibration", cal_errors)):
            if e.ndim != 3 or e.shape[2] != d:
                raise ValueError(f"{name} errors of {kind!r} regions must have shape (N, T, {d}), got {e.shape}")
        if fit_errors.shape[1] != cal_errors.shape[1]:
            raise ValueError(f"fitting horizon {fit_errors.shape[1]} != calibration horizon {cal_errors.shape[1]}")
        delta = float(delta)
        if not 0.0 < delta < 1.0:
            raise ValueError(f"delta must lie in (0, 1), got {delta!r}")
        one_sided = ONE_SIDED[kind]
        divisor = level_divisor(level, d, fit_errors.shape[1])
        scale = None
        if level == "joint":
            fit_quantiles(fit_errors, delta, one_sided)  # validates the fitting errors
            if not np.isfinite(cal_errors).all():
                raise ValueError(
                    "calibration errors contain non-finite values: a prediction or a target is NaN or infinite"
                )
            q_low, scale = joint_fit(fit_errors, delta, one_sided)
            q_high = q_low.copy()
            residuals = np.sort(joint_scores(cal_errors, q_low, scale, one_sided))
        else:
            cqr = fit_cqr(fit_errors, cal_errors, delta / divisor, one_sided)
            q_low, q_high, residuals = cqr.q_low, cqr.q_high, cqr.residuals
        out = cls(
            kind=kind,
            level=level,
            delta=delta,
            q_low=q_low,
            q_high=q_high,
            scale=scale,
            residuals=residuals,
            n_fit=len(fit_errors),
            track=track,
            info=dict(info or {}),
        )
        if warn and out.unbounded:
            warnings.warn(
                out._unbounded_message() + f" Pass at least {out.min_calibration_size} calibration "
                "errors, or use level 'joint' (whole-trajectory coverage from far fewer).",
                UnboundedRegionWarning,
                stacklevel=2,
            )
        return out

    def _unbounded_message(self) -> str:
        return (
            f"{self.kind}/{self.level} regions at delta = {self.delta:g} need at least {self.min_calibration_size} "
            f"calibration trajectories (delta_bar = {self.delta_bar:.3g}), got {self.n_cal}: every region is "
            "unbounded (inf bounds)."
        )

    # --- bounds at a level ---------------------------------------------------------------------------
    def bounds_at(self, alpha: float, residuals: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) (T, D) of the region at miscoverage `alpha` (`delta` gives the calibrated bounds).

        The level's split of alpha applies (delta_bar = alpha / divisor). alpha >= 1 gives the empty region,
        alpha small enough that k > n (alpha <= 0 in particular) the unbounded one. `residuals` replaces the
        stored calibration residuals (ACI's recent window), same layout, not necessarily sorted.
        """
        alpha = float(alpha)
        res, presorted = (self.residuals, True) if residuals is None else (np.asarray(residuals, np.float64), False)
        if alpha >= 1.0:
            thr_low = thr_high = np.full(self.q_low.shape, -np.inf)
        elif self.level == "joint":
            q = conformal_quantile(res, alpha, presorted=presorted)
            thr_low, thr_high = q * self.scale[0], q * self.scale[1]
        else:
            thr_low = thr_high = conformal_quantile(res, alpha / self.divisor, axis=0, presorted=presorted)
        with np.errstate(invalid="ignore"):
            lower = np.where(self.one_sided, 0.0, self.q_low - thr_low)
            upper = self.q_high + thr_high
        return lower, upper

    def residuals_of(self, errors: np.ndarray) -> np.ndarray:
        """Nonconformity scores of signed errors (N, T, D): (N, T, D) R, or (N,) joint S."""
        e = np.asarray(errors, dtype=np.float64)
        if self.level == "joint":
            return joint_scores(e, self.q_low, self.scale, self.one_sided)
        return cqr_residuals(e, self.q_low, self.q_high, self.one_sided)

    # --- live use -----------------------------------------------------------------------------------
    def region(
        self,
        prediction: np.ndarray,
        last_pose: np.ndarray | None = None,
        *,
        alpha: float | None = None,
        residuals: np.ndarray | None = None,
        prediction_frenet: np.ndarray | None = None,
    ) -> Region:
        """The region of predictions (B, T, >= 2) or (T, >= 2) (world positions, e.g. `predict` output).

        Args:
            last_pose: (B, >= 3) or (>= 3,) x, y, theta of the last observed pose (needed for rectangles).
            alpha, residuals: another miscoverage / residual set (`bounds_at`); default the calibrated one.
            prediction_frenet: (B, T, 2) Frenet (s, d) of the predicted points, if already known (Frenet kind).
        """
        pred = as_xy(prediction, "prediction")
        single = pred.ndim == 2
        if single:
            pred = pred[None]
        if pred.ndim != 3 or pred.shape[1] != self.horizon:
            raise ValueError(
                f"prediction must have shape (B, {self.horizon}, >= 2) or ({self.horizon}, >= 2), "
                f"got {np.shape(prediction)}"
            )
        pose = None
        if self.kind == "rectangle":
            if last_pose is None:
                raise ValueError("rectangle regions need the last observed pose (x, y, theta)")
            pose = as_pose(last_pose)
            pose = pose[None] if pose.ndim == 1 else pose
            if pose.shape != (len(pred), 3):
                raise ValueError(f"last_pose must have shape ({len(pred)}, >= 3), got {np.shape(last_pose)}")
        if alpha is None and residuals is None:
            lower, upper, alpha = self.lower, self.upper, self.delta
        else:
            alpha = self.delta if alpha is None else float(alpha)
            lower, upper = self.bounds_at(alpha, residuals)
        pf = None
        if self.kind == "frenet" and prediction_frenet is not None:
            pf = np.asarray(prediction_frenet, dtype=np.float64)
            pf = pf[None] if single and pf.ndim == 2 else pf
            if pf.shape != pred.shape:
                raise ValueError(f"prediction_frenet must have the prediction's shape {pred.shape}, got {pf.shape}")
        return Region(
            self.kind,
            lower[None],
            upper[None],
            pred,
            pose,
            self.track,
            pf,
            level=self.level,
            delta=self.delta,
            alpha=alpha,
            single=single,
        )

    def errors(self, trajectories: Trajectories) -> np.ndarray:
        """Signed errors (N, T, D) of trajectories in this calibration's score frame."""
        t = trajectories
        return signed_errors(self.kind, t.prediction, t.truth, t.last_pose, self.track)

    def evaluate(self, predictor, data, batch_size: int = 4096) -> CoverageReport:
        """Coverage, areas and widths of the regions on test `data` (as in `calibrate`; predictor may be None)."""
        t = as_trajectories(predictor, data, batch_size)
        return coverage_report(
            self.region(t.prediction, t.last_pose), t.truth, n_cal=self.n_cal, k=self.k, delta_bar=self.delta_bar
        )

    def adaptive(self, gamma: float = 0.005, alpha_init: float | None = None, window: int | None = None):
        """An `AdaptiveRegions` (ACI) on top of this calibration, targeting miscoverage `delta`."""
        from predictors.conformal.aci import AdaptiveRegions

        return AdaptiveRegions(self, gamma=gamma, alpha_init=alpha_init, window=window)

    # --- persistence --------------------------------------------------------------------------------
    def _arrays(self) -> dict[str, np.ndarray]:
        scale = np.zeros((0,)) if self.scale is None else self.scale
        return {"q_low": self.q_low, "q_high": self.q_high, "scale": scale, "residuals": self.residuals}

    def to_dict(self) -> dict:
        """The JSON description of the calibration (without the arrays)."""
        return {
            "format": FORMAT_VERSION,
            "kind": self.kind,
            "level": self.level,
            "delta": self.delta,
            "delta_bar": self.delta_bar,
            "divisor": self.divisor,
            "horizon": self.horizon,
            "dims": list(self.dims),
            "n_fit": int(self.n_fit),
            "n_cal": self.n_cal,
            "k": self.k,
            "unbounded": self.unbounded,
            "lower": _json_floats(self.lower),
            "upper": _json_floats(self.upper),
            "track": None if self.track is None else track_fingerprint(self.track),
            "info": self.info,
        }

    def save(self, path: str | os.PathLike) -> tuple[Path, Path]:
        """Write `<path>.npz` (arrays, no pickle) and `<path>.json` (description + sha256), atomically.

        The sha256 covers the whole description (kind, level, delta, divisor, horizon, track fingerprint,
        counts, bounds, info) and the arrays, so `load` refuses a file in which any of them was changed.
        """
        npz, sidecar = _files(path)
        arrays = self._arrays()
        description = self.to_dict()
        meta = description | {
            "sha256": _calibration_hash(description, arrays),
            "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
        }
        atomic_write(npz, lambda fh: np.savez(fh, **arrays))
        atomic_write(sidecar, lambda fh: fh.write((json.dumps(meta, indent=2) + "\n").encode()))
        return npz, sidecar

    @classmethod
    def load(cls, path: str | os.PathLike, track=None) -> ConformalRegions:
        """Read a calibration written by `save`. Frenet regions need their track: `track` (a `Track` or a
        spec such as "hairpin"), or the track of the saved name; its fingerprint must match the saved one.

        Raises `CalibrationFileError` naming the file for a missing, unreadable or altered file (any change
        to the description or the arrays), another format version or another track.
        """
        npz, sidecar = _files(path)
        try:
            meta = json.loads(sidecar.read_text(encoding="utf-8"))
        except (OSError, ValueError) as err:
            raise CalibrationFileError(f"cannot read calibration description {sidecar}: {err}") from err
        if not isinstance(meta, dict):
            raise CalibrationFileError(
                f"{sidecar} holds a JSON {type(meta).__name__}, expected the object written by ConformalRegions.save"
            )
        if meta.get("format") != FORMAT_VERSION:
            raise CalibrationFileError(
                f"{sidecar} has format {meta.get('format')!r}, expected {FORMAT_VERSION} (calibrate again and save)"
            )
        try:
            with open(npz, "rb") as fh, np.load(fh, allow_pickle=False) as z:  # fh: closed even if np.load fails
                arrays = {name: z[name] for name in z.files}
        except Exception as err:  # noqa: BLE001 - any failure to read is a corrupt archive
            raise CalibrationFileError(f"cannot read calibration arrays {npz}: {err}") from err
        description = {k: v for k, v in meta.items() if k not in ("sha256", "created")}
        if sorted(arrays) != sorted(_ARRAYS) or _calibration_hash(description, arrays) != meta.get("sha256"):
            raise CalibrationFileError(
                f"{sidecar} and {npz} do not match the sha256 recorded at save: the "
                "description (kind, level, delta, divisor, track, ...) or the arrays were "
                "altered or truncated, so the calibration cannot be trusted (calibrate "
                "again)"
            )
        saved_track = meta.get("track")
        track = as_track(track)
        if meta["kind"] == "frenet" or (track is not None and saved_track is not None):
            track = _resolve_track(track, saved_track, sidecar)
        scale = arrays["scale"] if meta["level"] == "joint" else None
        try:
            return cls(
                kind=meta["kind"],
                level=meta["level"],
                delta=meta["delta"],
                q_low=arrays["q_low"],
                q_high=arrays["q_high"],
                scale=scale,
                residuals=arrays["residuals"],
                n_fit=int(meta["n_fit"]),
                track=track,
                info=meta.get("info", {}),
            )
        except (KeyError, TypeError, ValueError) as err:
            raise CalibrationFileError(f"{sidecar} does not describe a usable calibration: {err}") from err


# --- helpers -----------------------------------------------------------------------------------------


def _json_floats(a: np.ndarray) -> list:
    return [[v if np.isfinite(v) else str(v) for v in row] for row in np.asarray(a, dtype=np.float64).tolist()]


def _files(path: str | os.PathLike) -> tuple[Path, Path]:
    p = Path(path)
    if p.suffix in (".npz", ".json"):
        p = p.with_suffix("")
    return p.with_name(p.name + ".npz"), p.with_name(p.name + ".json")


def _calibration_hash(description: dict, arrays: dict[str, np.ndarray]) -> str:
    """sha256 over the canonical JSON of a calibration's description and the content hash of its arrays."""
    text = json.dumps(description, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(f"{text}|{content_hash(arrays)}".encode()).hexdigest()


def as_track(track):
    """`track` itself if it is None or track-like (has `to_frenet`), else the `Track` of a spec that
    `f1race_env.tracks.get_track` reads (a built-in name, "generated-<seed>", a centerline file)."""
    if track is None or hasattr(track, "to_frenet"):
        return track
    if not isinstance(track, str | os.PathLike):
        raise TypeError(
            f"track must be a Track or a track spec (a built-in name such as 'hairpin', "
            f"'generated-<seed>' or a centerline CSV path), got {track!r}"
        )
    from f1race_env.tracks import get_track

    return get_track(track)


def _advice(regions: ConformalRegions, data: Trajectories, split: bool, fit_fraction: float, seed: int) -> str:
    """What to do about an unbounded calibration made by `calibrate` (for its warning)."""
    need, n = regions.min_calibration_size, len(data)
    if not split:
        return (
            f"All {n} windows of data calibrate already (the quantiles are fitted on fit_data): calibrate on "
            f"at least {need} windows, or use level 'joint' (whole-trajectory coverage from "
            f"{min_calibration_size(regions.delta)} windows)."
        )
    advice = (
        f"The {n} windows given were split into {regions.n_fit} fitting and {regions.n_cal} calibration "
        f"windows (fit_fraction={fit_fraction:g}). Pass fit_data=train to fit the quantiles on the training "
        f"split as the paper does (all {n} windows then calibrate{'' if n >= need else ', still too few'}); or "
        f"a calibration set of at least {math.ceil(need / (1.0 - fit_fraction))} windows at this fit_fraction"
    )
    fraction = math.floor(100.0 * (1.0 - need / n)) / 100.0 if n > need else 0.0
    while fraction > 0.0:
        try:
            labels = data.split_labels(fraction, seed)
        except ValueError:
            fraction = 0.0
            break
        if int(np.sum(labels == 1)) >= need:
            break
        fraction = round(fraction - 0.01, 2)
    if fraction > 0.0:
        n_cal = int(np.sum(data.split_labels(fraction, seed) == 1))
        return advice + (
            f"; or fit_fraction={fraction:g} (the largest multiple of 0.01 that leaves >= {need}: "
            f"{n_cal} calibration windows here)."
        )
    return advice + f"; no fit_fraction helps with {n} windows."


def _resolve_track(track, saved: dict | None, sidecar: Path):
    if saved is None:
        return track
    if track is None:
        from f1race_env.tracks import get_track

        try:
            track = get_track(saved["name"])
        except (OSError, ValueError) as err:
            raise CalibrationFileError(
                f"{sidecar} was calibrated on track {saved['name']!r}, which cannot be "
                f"loaded by name ({err}): pass track=..."
            ) from err
    if track_fingerprint(track)["sha256"] != saved["sha256"]:
        raise CalibrationFileError(
            f"{sidecar} was calibrated on another track ({saved['name']!r}, "
            f"{saved['length']:.1f} m) than {getattr(track, 'name', track)!r}"
        )
    return track
