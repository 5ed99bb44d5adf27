"""The harness's figures (matplotlib, drawn off screen): each function writes one PNG and returns its caption.

- `predictions`: test windows in sharp bends with the prediction and its 95% regions on the track (the
  paper's Figure 1);
- `error_vs_horizon`: mean displacement error at every horizon step, per predictor, ID and OOD;
- `coverage_vs_horizon`: per-step coverage and mean area of the single-step regions;
- `wheelbase`: ADE, FDE and IoU against PCMP's wheelbase;
- `training`: training and validation loss per epoch of every learned predictor.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

KIND_COLORS = {"rectangle": "#118ab2", "frenet": "#06d6a0", "circle": "#ef476f"}


def _save(fig, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=110, bbox_inches="tight")
    plt.close(fig)
    tmp.replace(path)


def predictions(examples: dict[str, np.ndarray], track, label: str, path: Path) -> str:
    """One panel per example window: track edges, history, truth, prediction, and every 10th step's regions."""
    n = len(examples["prediction"])
    kinds = [k.removeprefix("region.") for k in examples if k.startswith("region.") and not k.endswith("circle")]
    fig, axes = plt.subplots(1, n, figsize=(4.2 * n, 4.4), squeeze=False)
    for i, ax in enumerate(axes[0]):
        hist, truth, pred = examples["history"][i], examples["truth"][i], examples["prediction"][i]
        for edge in (track.left_boundary, track.right_boundary):
            ax.plot(edge[:, 0], edge[:, 1], color="0.35", lw=1.2)
        for kind in kinds:
            polys = examples[f"region.{kind}"][i]
            for t in range(9, len(polys), 10):
                poly = polys[t]
                if np.isfinite(poly).all():
                    ax.fill(
                        poly[:, 0],
                        poly[:, 1],
                        color=KIND_COLORS[kind],
                        alpha=0.18,
                        lw=0.6,
                        label=f"{kind} region (95%)" if t == 9 else None,
                    )
        ax.plot(hist[:, 0], hist[:, 1], "k.-", ms=3, lw=1, label="observed history (noisy)")
        ax.plot(truth[:, 0], truth[:, 1], color="#2a9d8f", lw=2, label="true future")
        ax.plot(pred[:, 0], pred[:, 1], color="#e76f51", lw=2, ls="--", label=f"{label} prediction")
        pts = np.concatenate([hist[:, :2], truth[:, :2], pred[:, :2]])
        centre, half = pts.mean(axis=0), max(np.ptp(pts, axis=0).max() / 2 + 1.0, 2.5)
        ax.set_xlim(centre[0] - half, centre[0] + half)
        ax.set_ylim(centre[1] - half, centre[1] + half)
        ax.set_aspect("equal")
        ax.set_title(f"test window {i + 1}")
        ax.set_xlabel("x m")
    axes[0][0].set_ylabel("y m")
    axes[0][-1].legend(loc="lower right", fontsize=7)
    _save(fig, path)
    return (
        f"{label}: predicted (dashed) and true (solid) next 0.6 s of test windows in the sharpest bends, with "
        "the 95% single-step rectangle and Frenet regions of every 10th step, on the track edges"
    )


def line_style(i: int) -> dict:
    """Colour and dash of the i-th line of a plot: matplotlib's 10 colours, then dashed, then dotted, so that
    no two of up to 30 lines look alike."""
    return {"color": f"C{i % 10}", "ls": ("-", "--", ":")[(i // 10) % 3]}


def error_vs_horizon(curves: dict, tables: tuple[str, ...], path: Path) -> str:
    present = [t for t in tables if t in curves]
    fig, axes = plt.subplots(1, len(present), figsize=(6 * len(present), 4.2), squeeze=False)
    for ax, name in zip(axes[0], present, strict=True):
        for i, (label, c) in enumerate(sorted(curves[name].items())):
            e = np.asarray(c["error_step"])
            ax.plot(np.arange(1, len(e) + 1) * 0.01, e, label=label, **line_style(i))
        ax.set_yscale("log")
        ax.set_xlabel("horizon s")
        ax.set_ylabel("mean displacement error m")
        ax.set_title(TEST_TITLES.get(name, name))
        ax.grid(alpha=0.3)
    axes[0][-1].legend(fontsize=7)
    _save(fig, path)
    return "Mean displacement error at every horizon step (log scale), per predictor: " + ", ".join(present)


TEST_TITLES = {"id": "in distribution (paper's split)", "ood": "OOD: race line held out"}


def along_track(curves: dict, labels: list[str], path: Path) -> str:
    """ADE of `labels` by the Frenet s of the last observed step, one panel per test, over the centerline's
    curvature: where on the lap each predictor's errors occur."""
    tests = curves["tests"]
    edges = np.asarray(curves["edges"])
    centres = (edges[:-1] + edges[1:]) / 2
    fig, axes = plt.subplots(len(tests) + 1, 1, figsize=(9, 2.6 * (len(tests) + 1)), sharex=True)
    for ax, (name, t) in zip(axes, tests.items(), strict=False):
        for i, label in enumerate(label for label in labels if label in t["ade"]):
            ade = np.array([np.nan if v is None else v for v in t["ade"][label]])
            ax.plot(centres, ade, marker=".", label=label, **line_style(i))
        ax.set_ylabel("ADE m")
        ax.set_title(f"{TEST_TITLES.get(name, name)}: {sum(t['counts']):,} test windows", fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    bottom = axes[-1]
    bottom.plot(curves["curvature"]["s"], curves["curvature"]["kappa"], color="0.3")
    bottom.axhline(0.0, color="k", lw=0.6)
    bottom.set_ylabel("centerline curvature 1/m")
    bottom.set_xlabel(f"Frenet s of the last observed step m (lap {curves['length']:.1f} m)")
    bottom.grid(alpha=0.3)
    _save(fig, path)
    return (
        f"Where on the lap the errors occur: ADE of {', '.join(labels)} by the centerline position of the last "
        f"observed step ({len(edges) - 1} bins), {' and '.join(TEST_TITLES.get(n, n) for n in tests)}, above "
        "the centerline's curvature"
    )


def coverage_vs_horizon(coverage: dict, label: str, path: Path) -> str:
    kinds = coverage[label]
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(7, 6.5), sharex=True)
    for kind, levels in kinds.items():
        cells = levels.get("single", {})
        for test, style in (("id", "-"), ("ood", "--")):
            c = cells.get(test)
            if c is None:
                continue
            t = np.arange(1, len(c["step"]) + 1) * 0.01
            top.plot(t, 100 * np.asarray(c["step"]), style, color=KIND_COLORS.get(kind), label=f"{kind}, {test}")
            bottom.plot(t, np.asarray(c["area_step"], dtype=float), style, color=KIND_COLORS.get(kind))
    top.axhline(95, color="k", lw=0.8, ls=":")
    top.set_ylabel("single-step coverage %")
    top.legend(fontsize=7, ncol=2)
    top.grid(alpha=0.3)
    bottom.set_ylabel("mean region area m²")
    bottom.set_xlabel("horizon s")
    bottom.grid(alpha=0.3)
    top.set_title(
        f"{label}: 95% single-step regions, calibrated on center/left/right (solid: their test, dashed: race line)",
        fontsize=9,
    )
    _save(fig, path)
    return (
        f"{label}: coverage (top, target 95% dotted) and mean area (bottom) of the single-step regions at every "
        "horizon step, in distribution (solid) and on the held-out race line (dashed)"
    )


def wheelbase(table: dict, path: Path) -> str:
    pts = table["points"]
    w = [p["wheelbase"] for p in pts]
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    for ax, m in zip(axes, ("ade", "fde", "iou"), strict=True):
        ax.errorbar(w, [p[m]["mean"] for p in pts], yerr=[p[m]["std"] for p in pts], marker="o", capsize=3)
        ax.axvline(0.3302, color="k", lw=0.8, ls=":")
        ax.set_xlabel("PCMP wheelbase m (dotted: the car's 0.3302)")
        ax.set_ylabel(m.upper() if m != "iou" else "IoU")
        ax.set_title(f"R = {table['r'][m]:.2f}")
        ax.grid(alpha=0.3)
    _save(fig, path)
    return "PCMP trained with each wheelbase: ADE, FDE and IoU in distribution against the wheelbase, with Pearson R"


def training(logs: dict, path: Path) -> str:
    learned = {k: v for k, v in logs.items() if v.get("epoch")}
    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    for i, (label, log) in enumerate(sorted(learned.items())):
        color = f"C{i % 10}"
        ax.plot(np.asarray(log["epoch"]) + 1, log["train_loss"], color=color, lw=1, alpha=0.6)
        ax.plot(np.asarray(log["epoch"]) + 1, log["val_loss"], color=color, lw=2, label=label)
    ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_ylabel("weighted L1 loss")
    ax.set_title("training (thin) and validation (thick) loss, paper's split, seed 0", fontsize=9)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    _save(fig, path)
    return (
        "Training (thin) and validation (thick) loss per epoch of every learned predictor (paper's split, seed 0); "
        "a curriculum's training loss covers only its current horizon, and the *_paper presets weight the loss "
        "as the authors' code (0.5, 0.5, 4 on x, y, theta), so compare curves of one predictor"
    )
