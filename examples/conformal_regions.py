"""Calibrate conformal regions for a predictor on generated data and draw them on the track to a PNG.

    python examples/conformal_regions.py regions.png
    python examples/conformal_regions.py out.png --track chicane --laps 1.5 --predictor cv --level single
    python examples/conformal_regions.py out.png --checkpoint runs/pcmp/model      # a trained predictor

What it does:
1. generates (or loads from the cache) a small dataset on a built-in track with sensor noise, and splits it
   with the paper's interleaved split (train / val / test = 80 / 10 / 10, windows dealt at random);
2. predicts the validation and test windows with the predictor (CTRV by default: no training needed);
3. calibrates 95% regions on the validation windows, split into a fitting and a calibration half that share
   no recorded step (contiguous runs per trace; fitting windows next to calibration windows are dropped):
   rotated rectangles, Frenet boxes and circles at `--level` (default "single"), and joint Frenet regions that
   hold the whole trajectory ("multi" needs 2,399 calibration windows: on a small dataset it is unbounded and
   reported so; `python -m benchmarks.conformal_study` runs every level on the paper-size data);
4. prints their coverage and areas on the test windows (markdown);
5. draws one test window in a corner, each region kind in its own panel (the union of the 60 step regions
   filled, every 10th step outlined; history grey, prediction yellow, truth white), and an overview of the
   whole track with the Frenet regions of windows all around it; `--save-calibration DIR` also saves the
   calibrations (`ConformalRegions.save`).
"""

from __future__ import annotations

import argparse
import warnings
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont

import predictors
from benchmarks.dataset import DatasetConfig, load_dataset
from f1race_env.render import PolygonOverlay, Renderer, TrajectoryOverlay
from f1race_env.tracks import get_track
from predictors.conformal import ConformalRegions, Trajectories, UnboundedRegionWarning, coverage_table

COLORS = {"rectangle": (17, 138, 248), "frenet": (6, 214, 160), "circle": (255, 127, 39), "joint": (181, 101, 230)}
TITLES = {
    "rectangle": "Rotated rectangle",
    "frenet": "Frenet",
    "circle": "Circle (baseline)",
    "joint": "Frenet, joint (whole trajectory)",
}
HISTORY, PREDICTION, TRUTH = (150, 158, 170), (255, 209, 102), (245, 245, 245)
PANEL = 480
HEADER = 30
FOOTER = 46


def font(size: int):
    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow without FreeType sizes
        return ImageFont.load_default()


def car_state(pose: np.ndarray) -> np.ndarray:
    """A simulator state (1, 7) placing a car at pose [x, y, theta, v] (for drawing)."""
    state = np.zeros((1, 7))
    state[0, 0], state[0, 1], state[0, 3], state[0, 4] = pose[0], pose[1], pose[3], pose[2]
    return state


def region_overlays(polygons: np.ndarray, color) -> list:
    """The union of all step regions, lightly filled, and every 10th step (and the last) outlined."""
    steps = sorted(set(range(9, len(polygons), 10)) | {len(polygons) - 1})
    return [
        PolygonOverlay(polygons, color, alpha=0.28),
        PolygonOverlay(polygons[steps], color, alpha=0.22, outline=color),
    ]


def panel(image: np.ndarray, title: str, lines: list[str]) -> Image.Image:
    """A rendered frame with a title bar above and caption lines below."""
    h, w = image.shape[:2]
    out = Image.new("RGB", (w, h + HEADER + FOOTER), (20, 23, 29))
    out.paste(Image.fromarray(image), (0, HEADER))
    draw = ImageDraw.Draw(out)
    draw.text((10, 6), title, fill=(236, 239, 244), font=font(17))
    for i, line in enumerate(lines):
        draw.text((10, HEADER + h + 5 + 19 * i), line, fill=(200, 205, 214), font=font(14))
    return out


def pick_corner(test, inside: np.ndarray) -> int:
    """A test window in a corner: the car turning fastest over its history (at a good speed) among the
    windows whose whole true trajectory lies in the joint region (`inside`, (N,) bool)."""
    theta = test.history[:, :, 2]
    turning = np.abs(theta[:, -1] - theta[:, 0])
    speed = test.history[:, -1, 3]
    score = np.where(inside & (speed > np.quantile(speed, 0.3)), turning, -1.0)
    return int(np.argmax(score))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", nargs="?", default="conformal_regions.png", help="PNG to write")
    parser.add_argument("--track", default="hairpin", help="built-in track or centerline CSV (default hairpin)")
    parser.add_argument("--laps", type=float, default=1.0, help="laps per trace of the dataset (default 1)")
    parser.add_argument("--predictor", default="ctrv", help="registered predictor name (default ctrv)")
    parser.add_argument("--checkpoint", help="a saved predictor directory (overrides --predictor)")
    parser.add_argument(
        "--level",
        default="single",
        choices=("single", "multi", "paper", "joint"),
        help="level of the rectangle, Frenet and circle regions (default single)",
    )
    parser.add_argument("--delta", type=float, default=0.05, help="miscoverage (default 0.05: 95%% regions)")
    parser.add_argument("--seed", type=int, default=0, help="noise, split and fit/calibration seed")
    parser.add_argument("--sample", type=int, help="test window to draw (default: one in a corner)")
    parser.add_argument("--cache-dir", help="dataset cache directory (default the project's)")
    parser.add_argument("--save-calibration", metavar="DIR", help="save the calibrations into DIR")
    args = parser.parse_args(argv)

    track = get_track(args.track)
    ds = load_dataset(DatasetConfig(track=args.track, laps=args.laps), cache_dir=args.cache_dir, progress=True).noisy(
        args.seed
    )
    parts = ds.split("id", seed=args.seed, mode="interleaved")
    val, test = ds.subset(parts["val"]), ds.subset(parts["test"])
    predictor = predictors.load(args.checkpoint) if args.checkpoint else predictors.make(args.predictor)
    name = Path(args.checkpoint).name if args.checkpoint else args.predictor
    cal_traj, test_traj = Trajectories.from_data(predictor, val), Trajectories.from_data(predictor, test)

    regions, reports = {}, {}
    for kind in ("rectangle", "frenet", "circle", "joint"):
        shape, level = ("frenet", "joint") if kind == "joint" else (kind, args.level)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UnboundedRegionWarning)  # reported in the table instead
            regions[kind] = ConformalRegions.calibrate(
                None, cal_traj, kind=shape, level=level, delta=args.delta, track=track, seed=args.seed
            )
        reports[f"{shape}/{level}"] = regions[kind].evaluate(None, test_traj)
        if args.save_calibration:
            regions[kind].save(Path(args.save_calibration) / f"{name}-{shape}-{level}")
    info = regions["frenet"].info
    print(
        f"{name} on {track.name}: {len(ds)} windows; calibration on {len(val)} validation windows "
        f"({regions['frenet'].n_fit} fit + {regions['frenet'].n_cal} calibration, {info['n_dropped']} fitting "
        f"windows dropped so that no recorded step is shared), test on {len(test)}\n"
    )
    print(coverage_table(reports))

    covered = regions["joint"].region(test_traj.prediction).contains(test_traj.truth).all(axis=(1, 2))
    i = pick_corner(test, covered) if args.sample is None else int(args.sample)
    pred, truth, pose = test_traj.prediction[i], test_traj.truth[i], test.history[i, -1, :4].astype(np.float64)
    history = test.history[i, :, :2].astype(np.float64)
    polys = {kind: regions[kind].region(pred, pose).polygons() for kind in regions}
    finite = np.concatenate(
        [p[np.isfinite(p).all(axis=(-1, -2))].reshape(-1, 2) for p in polys.values()] + [history, truth, pred]
    )
    lo, hi = finite.min(axis=0), finite.max(axis=0)
    view = float(np.max(hi - lo)) * 1.25 + 1.0
    center = 0.5 * (lo + hi)
    zoom = Renderer(track, width=PANEL, height=PANEL, view_m=view, title="")
    frames = []
    for kind, report in zip(regions, reports.values(), strict=True):
        overlays = region_overlays(polys[kind], COLORS[kind]) + [
            TrajectoryOverlay(history, HISTORY, 3),
            TrajectoryOverlay(truth, TRUTH, 2),
            TrajectoryOverlay(pred, PREDICTION, 2),
        ]
        image = zoom.render(car_state(pose), overlays=overlays, center=center)
        r = regions[kind]
        inside = r.region(pred, pose).contains(truth).all(axis=-1)
        area = r.region(pred, pose).area()
        level = "joint" if kind == "joint" else args.level
        cover = report.trajectory if level in ("multi", "paper", "joint") else report.single
        what = "trajectory" if level in ("multi", "paper", "joint") else "single-step"
        frames.append(
            panel(
                image,
                f"{TITLES[kind]} - {level} {100 * (1 - args.delta):g}%",
                [
                    f"test {what} coverage {100 * cover:.1f}%, mean area {report.area:.2f} m^2",
                    f"this window: {int(inside.sum())}/{len(inside)} steps inside, last-step area {area[-1]:.2f} m^2",
                ],
            )
        )

    # overview: the whole track with Frenet regions of windows spread around it
    full = Renderer(track, width=2 * PANEL, height=PANEL, title="", margin_m=1.5)
    order = np.argsort(test.context[:, -1])
    picks = order[np.linspace(0, len(order) - 1, 12, dtype=int)]
    overlays = []
    for j in picks:
        poly = regions["frenet"].region(test_traj.prediction[j]).polygons()
        overlays += [
            PolygonOverlay(poly, COLORS["frenet"], alpha=0.6),
            TrajectoryOverlay(test_traj.prediction[j], PREDICTION, 1),
        ]
    overlays.append(PolygonOverlay(polys["frenet"], COLORS["joint"], alpha=0.9))
    states = np.concatenate([car_state(test.history[j, -1, :4]) for j in picks] + [car_state(pose)])
    image = full.render(states, overlays=overlays)
    overview = panel(
        image,
        f"{track.name}: {name} predictions with Frenet regions ({args.level}, {100 * (1 - args.delta):g}%)",
        [
            "12 test windows around the track; purple: the window of the zoomed panels",
            f"{len(val)} validation windows calibrate ({regions['frenet'].n_cal} of them the conformal "
            f"quantile), {len(test)} test windows evaluate",
        ],
    )
    w, h = frames[0].size
    strip = 108
    sheet = Image.new("RGB", (3 * w, 2 * h + strip), (20, 23, 29))
    sheet.paste(overview, (0, 0))
    sheet.paste(frames[3], (2 * w, 0))  # the joint region next to the overview
    for n, frame in enumerate(frames[:3]):
        sheet.paste(frame, (n * w, h))
    draw = ImageDraw.Draw(sheet)
    keys = [
        (HISTORY, "observed history (10 steps, noisy)"),
        (PREDICTION, f"prediction ({name}, 60 steps)"),
        (TRUTH, "true future"),
    ] + [(COLORS[k], TITLES[k]) for k in regions]
    for n, (color, text) in enumerate(keys):
        x, y = 14 + (n % 4) * 3 * w // 4, 2 * h + 10 + 26 * (n // 4)
        draw.rectangle([x, y + 3, x + 24, y + 16], fill=color)
        draw.text((x + 32, y), text, fill=(220, 224, 230), font=font(15))
    notes = (
        f"Each region holds the true point with probability >= {100 * (1 - args.delta):g}%: single-step at every "
        "step (union bound over the dimensions), joint for all 60 steps at once (one max-normalised score).",
        f"Filled: the union of the 60 step regions; outlined: every 10th step and the last. Zoomed panels: "
        f"{view:.0f} m across, centred on the window.",
    )
    for n, text in enumerate(notes):
        draw.text((14, 2 * h + 64 + 18 * n), text, fill=(180, 186, 196), font=font(14))
    sheet.save(args.out)
    print(f"\nwrote {args.out} (test window {i})")


if __name__ == "__main__":
    main()
