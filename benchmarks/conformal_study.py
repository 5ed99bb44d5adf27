"""Conformal regions of CTRV on the default dataset: the figures the README quotes, reproduced by one command.

    python -m benchmarks.conformal_study [--seeds 12] [--json PATH]

Data: `load_dataset()` (the paper-size speedway grid, cached after its first build), sensor noise seed 0, CTRV
("lsq" mode), 95% regions (delta = 0.05), the paper's interleaved split. By default `calibrate` fits the
quantiles on about half of the validation windows and calibrates on the rest, the two halves sharing no
recorded step (`Trajectories.split`); "fit: train" rows fit them on the training split instead, as the paper.

(a) Coverage table for split seed 0: per region kind (rectangle, Frenet, circle), the "single" level
    (single-step coverage per dimension and joint over the dimensions), the "joint" level (whole-trajectory
    coverage of the max-normalised region), "multi" with the default fitting half (unbounded: too few
    calibration windows, reported as such) and "multi" and "paper" with fit_data=train; mean areas, and the
    area of the joint region relative to the union-bound ("multi") box.
(b) The same calibrations over `--seeds` split seeds (split seed = fit / calibration seed; same noise):
    mean, standard deviation, min and max of the coverages over the seeds.
(c) ACI under a distribution shift: calibrate on the 0.75-speed windows (fitting half / calibration half),
    then stream the 1.0-speed windows in trace order (trace by trace, windows in time order) with feedback
    delayed by 6 windows (60 steps = the horizon at stride 10): static regions against ACI with gamma 0.005
    and 0.02, coverage, share of unbounded regions, and the deterministic ACI bound
    |mean err - alpha| <= (max(alpha_1, 1 - alpha_1) + (d + 1) gamma) / (gamma T), checked; then ACI on a
    sliding calibration set of the 2000 latest resolved residuals (joint level).
(d) The order statistic against its law (as `tests/test_conformal.py`): 2000 CQR calibrations of n = 100,
    coverage given the calibration set vs Beta(k, n + 1 - k) by a KS test, for the exact k-th order statistic
    and the off-by-one "higher" quantile of tutorials.

The signed errors of every window are computed once per kind and subset per split (the Frenet projection of
43k windows is the costly part); (a) is cross-checked against the public `calibrate` / `evaluate` path.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import warnings

import numpy as np
from scipy import stats

import predictors
from benchmarks.dataset import load_dataset
from f1race_env.layout import SAMPLE_LAYOUT
from f1race_env.storage import atomic_write_text
from f1race_env.tracks import get_track
from predictors.conformal import (
    ConformalRegions,
    Trajectories,
    UnboundedRegionWarning,
    conformal_rank,
    coverage_report,
    coverage_table,
    fit_cqr,
    signed_errors,
)
from predictors.conformal.scores import KINDS, frenet_of

DELTA = 0.05
NOISE_SEED = 0
FIT_FRACTION = 0.5
ACI_DELAY = SAMPLE_LAYOUT.horizon // SAMPLE_LAYOUT.stride  # windows: a horizon of steps (60 at stride 10: 6)
ACI_GAMMAS = (0.005, 0.02)
ACI_WINDOW = 2000  # residuals of the sliding calibration set
#: (label, level, fit): "val half" = the default split of the validation windows, "train" = fit_data=train.
CONFIGS = (
    ("single", "single", "val half"),
    ("joint", "joint", "val half"),
    ("multi", "multi", "val half"),
    ("multi/train", "multi", "train"),
    ("paper/train", "paper", "train"),
)


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


class Study:
    """Every window of the dataset predicted once, its signed errors per kind, and calibrations on subsets."""

    def __init__(self):
        t0 = time.perf_counter()
        ds = load_dataset(progress=True)
        self.ds = ds.noisy(NOISE_SEED)
        self.track = get_track(ds.config.track)
        self.ctrv = predictors.make("ctrv")
        self.all = Trajectories.from_data(self.ctrv, self.ds)
        if not np.array_equal(self.all.ids, np.arange(len(self.ds))):
            raise RuntimeError("expected sample ids 0..N-1 on the full dataset")
        self.pf = frenet_of(self.track, self.all.prediction)
        self.errors = {
            kind: signed_errors(
                kind, self.all.prediction, self.all.truth, self.all.last_pose, self.track, prediction_frenet=self.pf
            )
            for kind in KINDS
        }
        log(f"dataset {len(self.ds)} windows, CTRV predictions and errors in {time.perf_counter() - t0:.1f} s")

    def halves(self, idx: np.ndarray, seed: int) -> tuple[np.ndarray, np.ndarray, int]:
        """(fit, cal, dropped) of `calibrate`'s default split of the windows `idx`."""
        labels = self.all.subset(idx).split_labels(FIT_FRACTION, seed)
        return idx[labels == 0], idx[labels == 1], int(np.sum(labels < 0))

    def calibrate(self, kind: str, level: str, fit: np.ndarray, cal: np.ndarray) -> ConformalRegions:
        e = self.errors[kind]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UnboundedRegionWarning)  # reported in the tables instead
            return ConformalRegions.from_errors(e[fit], e[cal], kind=kind, level=level, delta=DELTA, track=self.track)

    def evaluate(self, regions: ConformalRegions, idx: np.ndarray):
        a = self.all
        region = regions.region(a.prediction[idx], a.last_pose[idx], prediction_frenet=self.pf[idx])
        return coverage_report(
            region,
            None,
            errors=self.errors[regions.kind][idx],
            n_cal=regions.n_cal,
            k=regions.k,
            delta_bar=regions.delta_bar,
        )

    def one_split(self, seed: int) -> dict:
        """Reports of every (kind, config) for split seed `seed`, and the split's sizes."""
        parts = self.ds.split("id", seed=seed, mode="interleaved")
        fit, cal, dropped = self.halves(parts["val"], seed)
        out = {
            "sizes": {
                "train": len(parts["train"]),
                "val": len(parts["val"]),
                "test": len(parts["test"]),
                "fit": len(fit),
                "cal": len(cal),
                "dropped": dropped,
            },
            "reports": {},
        }
        for kind in KINDS:
            for label, level, source in CONFIGS:
                f, c = (fit, cal) if source == "val half" else (parts["train"], parts["val"])
                regions = self.calibrate(kind, level, f, c)
                out["reports"][(kind, label)] = (self.evaluate(regions, parts["test"]), regions)
        return out


def cross_check(study: Study) -> None:
    """The precomputed path equals the public `calibrate` + `evaluate` on split seed 0 (single level)."""
    parts = study.ds.split("id", seed=0, mode="interleaved")
    val, test = study.ds.subset(parts["val"]), study.ds.subset(parts["test"])
    fit, cal, _ = study.halves(parts["val"], 0)
    for kind in KINDS:
        public = ConformalRegions.calibrate(
            study.ctrv,
            val,
            kind=kind,
            level="single",
            delta=DELTA,
            track=study.track,
            fit_fraction=FIT_FRACTION,
            seed=0,
        )
        mine = study.calibrate(kind, "single", fit, cal)
        a, b = public.evaluate(study.ctrv, test), study.evaluate(mine, parts["test"])
        if not (
            np.array_equal(public.upper, mine.upper)
            and np.allclose(a.single_dim, b.single_dim)
            and math.isclose(a.area, b.area, rel_tol=1e-9)
        ):
            raise RuntimeError(f"{kind}: the precomputed errors disagree with calibrate/evaluate")


# --- (a) ----------------------------------------------------------------------------------------------------


def section_a(study: Study, split: dict) -> dict:
    s = split["sizes"]
    print("## (a) CTRV coverage at 95%, default dataset, interleaved split seed 0\n")
    print(
        f"train {s['train']}, val {s['val']} (default fit/calibration split: {s['fit']} fit + {s['cal']} "
        f"calibration, {s['dropped']} fitting windows dropped next to calibration windows), test {s['test']}\n"
    )
    reports = {
        f"{kind} {label} (fit: {source})": split["reports"][(kind, label)][0]
        for kind in KINDS
        for label, _, source in CONFIGS
    }
    print(coverage_table(reports))
    ratio = {}
    for kind in KINDS:
        joint, multi = split["reports"][(kind, "joint")][0], split["reports"][(kind, "multi/train")][0]
        ratio[kind] = joint.area / multi.area
    parts = study.ds.split("id", seed=0, mode="interleaved")
    overlap = int(study.all.subset(parts["val"]).shares_steps_with(study.all.subset(parts["train"])).sum())
    print(
        "\nmean area of the joint region / the multi (fit: train) union box: "
        + ", ".join(f"{k} {100 * r:.0f}%" for k, r in ratio.items())
    )
    print(
        f"fit: train shares recorded steps with {overlap} of the {s['val']} validation windows (the interleaved "
        "split keeps only inputs apart)\n"
    )
    return {
        "sizes": s,
        "reports": {k: r.to_dict() for k, r in reports.items()},
        "joint_over_multi_area": ratio,
        "train_val_overlap": overlap,
    }


# --- (b) ----------------------------------------------------------------------------------------------------

#: (kind, config label, CoverageReport attribute) summarised over the seeds.
SEED_ROWS = (
    [(kind, "single", "single") for kind in KINDS]
    + [(kind, "joint", "trajectory") for kind in KINDS]
    + [(kind, "multi/train", "trajectory") for kind in KINDS]
    + [(kind, "paper/train", "trajectory") for kind in KINDS]
)


def section_b(study: Study, splits: list[dict]) -> dict:
    n = len(splits)
    print(
        f"## (b) Coverage over {n} split seeds (interleaved split seeds 0..{n - 1}, fit/calibration seed = "
        "split seed, noise seed 0)\n"
    )
    heads = ["region", "level (fit)", "coverage", "mean %", "s.e. of mean", "std", "min", "max", "mean area m^2"]
    rows, out = [], {}
    for kind, label, attr in SEED_ROWS:
        cov = np.array([getattr(sp["reports"][(kind, label)][0], attr) for sp in splits]) * 100
        area = np.array([sp["reports"][(kind, label)][0].area for sp in splits])
        source = dict((lbl, src) for lbl, _, src in CONFIGS)[label]
        what = "single-step joint" if attr == "single" else "trajectory"
        std = float(cov.std(ddof=1)) if n > 1 else float("nan")
        rows.append(
            [
                kind,
                f"{label.split('/')[0]} ({source})",
                what,
                f"{cov.mean():.2f}",
                f"{std / math.sqrt(n):.2f}",
                f"{std:.2f}",
                f"{cov.min():.2f}",
                f"{cov.max():.2f}",
                f"{area.mean():.3g}",
            ]
        )
        out[f"{kind} {label}"] = {
            "coverage": attr,
            "values": cov.tolist(),
            "mean": float(cov.mean()),
            "std": std,
            "min": float(cov.min()),
            "max": float(cov.max()),
            "mean_area": float(area.mean()),
        }
    print(markdown(heads, rows) + "\n")
    return out


# --- (c) ----------------------------------------------------------------------------------------------------


def section_c(study: Study) -> dict:
    meta = study.ds.meta
    slow = np.flatnonzero(meta["speed"] == 0.75)
    fast = np.flatnonzero(meta["speed"] == 1.0)
    fast = fast[np.lexsort((meta["window"][fast], meta["trace"][fast]))]
    fit, cal, dropped = study.halves(slow, 0)
    stream = study.all.subset(fast)
    print(
        f"## (c) ACI under a shift: calibrated on the 0.75-speed windows ({len(fit)} fit + {len(cal)} calibration, "
        f"{dropped} dropped), streamed over the {len(fast)} 1.0-speed windows in trace order, feedback delay "
        f"{ACI_DELAY} windows (60 steps)\n"
    )
    heads = ["region", "level", "error counted", "static coverage"] + [
        f"ACI g={g:g}: coverage, unbounded, abs(err-a) <= bound" for g in ACI_GAMMAS
    ]
    rows, out, all_ok = [], {}, True
    for level in ("joint", "single"):
        for kind in KINDS:
            base = study.calibrate(kind, level, fit, cal)
            cells, runs = [], {}
            static = None
            for gamma in ACI_GAMMAS:
                run = base.adaptive(gamma=gamma).run(stream, delay=ACI_DELAY)
                dev = abs(run.mean_error - run.alpha)
                ok = bool(dev <= run.bound)
                all_ok &= ok
                static = run.static_coverage
                cells.append(
                    f"{100 * run.coverage:.2f}%, {100 * run.unbounded.mean():.1f}%, "
                    f"{dev:.4f} <= {run.bound:.4f} {'ok' if ok else 'FAIL'}"
                )
                runs[str(gamma)] = {
                    "coverage": run.coverage,
                    "unbounded_fraction": float(run.unbounded.mean()),
                    "empty_fraction": float(run.empty.mean()),
                    "mean_error": run.mean_error,
                    "deviation": dev,
                    "bound": run.bound,
                    "bound_holds": ok,
                    "alpha_min": float(run.alphas.min()),
                    "alpha_max": float(run.alphas.max()),
                }
            what = "trajectory miss" if level == "joint" else "share of steps missed"
            rows.append([kind, level, what, f"{100 * static:.2f}%"] + cells)
            out[f"{kind} {level}"] = {"n_cal": base.n_cal, "static_coverage": static, "aci": runs}
    print(markdown(heads, rows))
    # ACI on the fixed calibration residuals must issue unbounded regions whenever the shifted errors exceed
    # them all; a sliding window of the latest resolved residuals re-scales the regions instead
    g = ACI_GAMMAS[0]
    print(
        f"\nwith a sliding calibration set (the {ACI_WINDOW} latest resolved residuals, `adaptive(window=...)`), "
        f"joint level, gamma {g:g}:\n"
    )
    rows, windowed = [], {}
    for kind in KINDS:
        base = study.calibrate(kind, "joint", fit, cal)
        run = base.adaptive(gamma=g, window=ACI_WINDOW).run(stream, delay=ACI_DELAY)
        dev = abs(run.mean_error - run.alpha)
        ok = bool(dev <= run.bound)
        all_ok &= ok
        rows.append(
            [
                kind,
                f"{100 * run.coverage:.2f}%",
                f"{100 * run.unbounded.mean():.1f}%",
                f"{np.median(run.area):.3g}",
                f"{dev:.4f} <= {run.bound:.4f} {'ok' if ok else 'FAIL'}",
            ]
        )
        windowed[kind] = {
            "coverage": run.coverage,
            "unbounded_fraction": float(run.unbounded.mean()),
            "median_area": float(np.median(run.area)),
            "deviation": dev,
            "bound": run.bound,
            "bound_holds": ok,
        }
    print(markdown(["region", "coverage", "unbounded", "median mean area m^2", "abs(err-a) <= bound"], rows))
    print(f"\ndeterministic ACI bound: {'holds in every run' if all_ok else 'VIOLATED'}\n")
    return {
        "fit": len(fit),
        "cal": len(cal),
        "stream": len(fast),
        "delay": ACI_DELAY,
        "runs": out,
        "windowed": {"window": ACI_WINDOW, "gamma": g, "runs": windowed},
        "bound_holds": all_ok,
    }


# --- (d) ----------------------------------------------------------------------------------------------------


def section_d() -> dict:
    """KS test of CQR coverage given the calibration set against Beta(k, n + 1 - k) (the unit test's draws)."""
    rng = np.random.default_rng(3)
    reps, n, delta_bar = 2000, 100, 0.1
    fit = 0.5 + 2.0 * rng.standard_normal((200, reps, 1))
    cal = 0.5 + 2.0 * rng.standard_normal((n, reps, 1))
    k = conformal_rank(n, delta_bar)
    law = stats.beta(k, n + 1 - k)
    cqr = fit_cqr(fit, cal, delta_bar)
    out = {}
    for name, threshold in (("exact k-th", cqr.threshold), ("higher (k+1)-th", cqr.residuals[k])):
        lower, upper = cqr.q_low - threshold, cqr.q_high + threshold
        coverage = stats.norm.cdf(upper[:, 0], 0.5, 2.0) - stats.norm.cdf(lower[:, 0], 0.5, 2.0)
        pvalue = float(stats.kstest(coverage, law.cdf).pvalue)
        out[name] = {"mean_coverage": float(coverage.mean()), "ks_pvalue": pvalue}
    print(
        f"## (d) Order statistic vs its law: {reps} CQR calibrations, n = {n}, delta_bar = {delta_bar}, "
        f"k = {k}, Beta({k}, {n + 1 - k})\n"
    )
    print(
        markdown(
            ["quantile", "mean coverage", "KS p-value"],
            [[name, f"{v['mean_coverage']:.4f}", f"{v['ks_pvalue']:.3g}"] for name, v in out.items()],
        )
        + "\n"
    )
    return out


# --- output -------------------------------------------------------------------------------------------------


def markdown(heads: list[str], rows: list[list[str]]) -> str:
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(heads)]

    def line(cells):
        return "| " + " | ".join(c.ljust(w) for c, w in zip(cells, widths, strict=True)) + " |"

    return "\n".join([line(heads), "|" + "|".join("-" * (w + 2) for w in widths) + "|"] + [line(r) for r in rows])


def plain(v):
    """JSON-safe values: non-finite floats as strings, numpy scalars as Python numbers."""
    if isinstance(v, dict):
        return {str(k): plain(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [plain(x) for x in v]
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    return v


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=12, help="split seeds for the spread (default 12)")
    parser.add_argument("--json", metavar="PATH", help="also write the results as JSON (atomically)")
    args = parser.parse_args(argv)
    if args.seeds < 1:
        parser.error(f"--seeds must be >= 1, got {args.seeds}")
    t0 = time.perf_counter()
    study = Study()
    cross_check(study)
    splits = []
    for seed in range(args.seeds):
        splits.append(study.one_split(seed))
        log(f"split seed {seed + 1}/{args.seeds} done ({time.perf_counter() - t0:.0f} s)")
    print(
        "# Conformal regions of CTRV: `python -m benchmarks.conformal_study"
        + (f" --seeds {args.seeds}" if args.seeds != 12 else "")
        + "`\n"
    )
    results = {
        "dataset": {"windows": len(study.ds), "track": study.track.name, "noise_seed": NOISE_SEED},
        "predictor": "ctrv",
        "delta": DELTA,
        "fit_fraction": FIT_FRACTION,
        "seeds": args.seeds,
    }
    results["a"] = section_a(study, splits[0])
    results["b"] = section_b(study, splits)
    results["c"] = section_c(study)
    results["d"] = section_d()
    results["seconds"] = time.perf_counter() - t0
    print(f"({results['seconds']:.0f} s)")
    if args.json:
        atomic_write_text(args.json, json.dumps(plain(results), indent=2) + "\n")
        print(f"wrote {args.json}")
    return results


if __name__ == "__main__":
    main()
