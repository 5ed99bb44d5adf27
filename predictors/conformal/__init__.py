"""Conformal prediction regions around any motion predictor (numpy only).

    from predictors.conformal import ConformalRegions, Trajectories

    val, test = ds.subset(parts["val"]), ds.subset(parts["test"])
    regions = ConformalRegions.calibrate(ctrv, val, kind="frenet", level="single", delta=0.05, track=track)
    region = regions.region(ctrv.predict(history, context), history[:, -1, :3])
    region.polygons()                      # (B, 60, M, 2) world polygons, e.g. for PolygonOverlay or RL
    print(regions.evaluate(ctrv, test).summary())
    aci = regions.adaptive(gamma=0.005)    # adaptive conformal inference for drifting data

Region shapes (`scores`): "rectangle" (signed x, y errors in the last pose's frame), "frenet" (signed s, d
errors on the track) and "circle" (Euclidean error). Calibration (`cqr`, `joint`, `calibration`): CQR with
constant per-step quantiles as in the PCMP paper, at the "single" (delta / D), "multi" (delta / (D T)) or the
paper's "paper" (delta / T) union-bound level, or a "joint" max-normalised region with exact trajectory
coverage. Online: ACI (`aci`). Quality: `metrics`. Quantile arithmetic: `quantile`. Predictions, truths and
the fitting / calibration split that shares no recorded step of any trace: `data`.

No conformal library is used: none fits (N, T, D) arrays of signed errors with constant per-step quantiles.
"""

from predictors.conformal.aci import ACIRun, AdaptiveConformal, AdaptiveRegions
from predictors.conformal.calibration import (
    LEVELS,
    CalibrationFileError,
    ConformalRegions,
    UnboundedRegionWarning,
    level_divisor,
)
from predictors.conformal.cqr import CQRFit, cqr_residuals, fit_cqr, fit_quantiles
from predictors.conformal.data import Trajectories
from predictors.conformal.joint import joint_fit, joint_scores
from predictors.conformal.metrics import CoverageReport, coverage_report, coverage_table
from predictors.conformal.quantile import (
    conformal_quantile,
    conformal_rank,
    coverage_distribution,
    guarded_ceil,
    min_calibration_size,
)
from predictors.conformal.regions import Region
from predictors.conformal.scores import DIMS, KINDS, signed_errors

__all__ = [
    "DIMS",
    "KINDS",
    "LEVELS",
    "ACIRun",
    "AdaptiveConformal",
    "AdaptiveRegions",
    "CQRFit",
    "CalibrationFileError",
    "ConformalRegions",
    "CoverageReport",
    "Region",
    "Trajectories",
    "UnboundedRegionWarning",
    "conformal_quantile",
    "conformal_rank",
    "coverage_distribution",
    "coverage_report",
    "coverage_table",
    "cqr_residuals",
    "fit_cqr",
    "fit_quantiles",
    "guarded_ceil",
    "joint_fit",
    "joint_scores",
    "level_divisor",
    "min_calibration_size",
    "signed_errors",
]
