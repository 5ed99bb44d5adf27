"""Write an animated GIF of a short scripted race, with a stand-in "prediction" drawn for every car.

    python examples/race_gif.py race.gif
    python examples/race_gif.py out.gif --track hairpin --cars 6 --seconds 12 --size 400 --regions

Each frame is two views side by side: the whole track (left, the camera's field marked by a white frame)
and a camera that follows the leading car (right, `--view` metres across). What it shows:
- a built-in track with its four standard race lines (center, left, right, race) as thin coloured lines;
- `--cars` cars driven by scripted pure pursuit / Stanley drivers, each on one of the lines at its own speed
  factor, simulated by `RaceSim` at 100 Hz;
- for every car, its next 60 steps (0.6 s) along its own line at its speed profile: a stand-in for a motion
  predictor's output, drawn with `TrajectoryOverlay`; with `--regions`, a made-up uncertainty tube that
  grows along it, drawn with `PolygonOverlay`, to show the hook for conformal regions.

Frames come from `Renderer.render` (rgb_array) every `--every` simulation steps; Pillow writes the GIF with
one shared palette so that colours do not flicker.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from PIL import Image

from f1race_env.controllers import DRIVER_KINDS, DriverBatch, DriverSpec
from f1race_env.layout import HORIZON  # prediction steps, as in the benchmark
from f1race_env.racelines import RACELINE_KINDS, standard_lines
from f1race_env.render import PolygonOverlay, Renderer, TrajectoryOverlay
from f1race_env.sim import RaceSim, states_on_path
from f1race_env.tracks import list_tracks, load_track

SPEED_FACTORS = (1.0, 0.9, 0.8, 0.7, 0.95, 0.85)


def line_futures(drivers: DriverBatch, states: np.ndarray, dt: float, horizon: int = HORIZON) -> np.ndarray:
    """(N, horizon, 2): each car's next `horizon` positions along its own line at its profile speed."""
    out = np.empty((len(states), horizon, 2))
    for i, spec in enumerate(drivers.specs):
        path = spec.line.path
        s, _ = path.project_local(states[i : i + 1, :2], drivers.line_progress[i : i + 1])
        s = float(s[0])
        for k in range(horizon):
            s += float(spec.line.speed(s)) * spec.speed_factor * dt
            out[i, k] = path.position(s)
    return out


def uncertainty_tube(future: np.ndarray, every: int = 6, growth: float = 0.6) -> list[np.ndarray]:
    """Boxes along one trajectory (T, 2) whose half-size grows linearly with the horizon (illustration)."""
    boxes = []
    for k in range(every - 1, len(future), every):
        h = 0.1 + growth * (k + 1) / len(future)
        direction = future[k] - future[max(k - 1, 0)]
        theta = np.arctan2(direction[1], direction[0])
        c, s = np.cos(theta), np.sin(theta)
        local = np.array([[h, h], [-h, h], [-h, -h], [h, -h]])
        boxes.append(local @ np.array([[c, s], [-s, c]]) + future[k])
    return boxes


class ViewFrame:
    """Overlay: the outline of a camera's field of view (a `width_m` x `height_m` box around `center`)."""

    def __init__(self, center: np.ndarray, width_m: float, height_m: float):
        self.center, self.half = np.asarray(center), np.array([width_m, height_m]) / 2

    def draw(self, canvas) -> None:
        corners = self.center + self.half * np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]])
        canvas.polyline(corners, (255, 255, 255), width_px=1, closed=True)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add = parser.add_argument
    add("path", nargs="?", default="race.gif", help="where to write the GIF (default race.gif)")
    add("--track", default=None, help=f"built-in track, one of {list_tracks()} (default: the first)")
    add("--cars", type=int, default=4, help="number of cars (default 4)")
    add("--seconds", type=float, default=8.0, help="simulated time (default 8 s)")
    add("--every", type=int, default=4, help="simulation steps per frame (default 4: 25 fps)")
    add("--size", type=int, default=480, help="height and width of each view in pixels (default 480)")
    add("--view", type=float, default=18.0, help="width of the follow camera's view in metres (default 18)")
    add("--regions", action="store_true", help="also draw a stand-in uncertainty tube")
    add("--png", default=None, help="also save the last frame as this PNG")
    args = parser.parse_args(argv)
    if args.cars < 1 or args.every < 1 or args.seconds <= 0 or args.size < 64 or args.view <= 0:
        parser.error("need --cars >= 1, --every >= 1, --seconds > 0, --size >= 64 and --view > 0")

    track = load_track(args.track or list_tracks()[0])
    lines = standard_lines(track)
    n = args.cars
    specs = [
        DriverSpec(
            lines[RACELINE_KINDS[i % len(RACELINE_KINDS)]],
            DRIVER_KINDS[i % len(DRIVER_KINDS)],
            SPEED_FACTORS[i % len(SPEED_FACTORS)],
        )
        for i in range(n)
    ]
    sim = RaceSim(track, n)
    # a grid behind the start line, 4 m apart, every car on its own line
    grid = track.position(-4.0 * np.arange(n))
    sim.reset(
        np.concatenate(
            [states_on_path(spec.line.path, spec.line.path.to_frenet(grid[i])[0]) for i, spec in enumerate(specs)]
        )
    )
    drivers = DriverBatch(specs)
    drivers.reset(sim.state)
    overview = Renderer(track, lines=lines.values(), width=args.size, height=args.size)
    camera = Renderer(
        track,
        lines=lines.values(),
        width=args.size,
        height=args.size,
        view_m=args.view,
        title=f"following the leader, {args.view:g} m",
    )
    labels = [f"{i + 1} {spec.line.name}" for i, spec in enumerate(specs)]
    colors = [overview.car_color(i) for i in range(n)]

    frames: list[Image.Image] = []
    render_s = 0.0
    steps = int(round(args.seconds / sim.dt))
    for step in range(steps + 1):
        actions = drivers.act(sim.state)
        if step % args.every == 0:
            futures = line_futures(drivers, sim.state, sim.dt)
            overlays: list = []
            if args.regions:
                for future, color in zip(futures, colors, strict=True):
                    overlays.append(PolygonOverlay(uncertainty_tube(future), color=color, alpha=0.25))
            overlays.append(TrajectoryOverlay(futures, colors, width_px=2))
            leader = int(np.argmax(np.where(sim.active, sim.progress, -np.inf)))
            focus = sim.state[leader, :2]
            racing = sim.active & ~sim.crashed  # crashed cars are drawn grey
            t0 = time.perf_counter()
            close = camera.render(sim.state, racing, overlays, labels, center=focus)
            whole = overview.render(sim.state, racing, [ViewFrame(focus, args.view, args.view), *overlays])
            render_s += time.perf_counter() - t0
            frames.append(Image.fromarray(np.concatenate([whole, close], axis=1)))
        if step < steps:
            sim.step(actions)

    palette = frames[0].quantize(colors=256, method=Image.Quantize.MEDIANCUT)
    gif = [f.quantize(palette=palette, dither=Image.Dither.NONE) for f in frames]
    fps = 1.0 / (sim.dt * args.every)
    gif[0].save(args.path, save_all=True, append_images=gif[1:], duration=int(round(1000 / fps)), loop=0)
    if args.png:
        frames[-1].save(args.png)
    print(
        f"wrote {args.path}: {len(frames)} frames at {fps:.0f} fps, {track.name}, {n} cars; "
        f"render {1e3 * render_s / len(frames):.2f} ms per frame (both views)"
    )


if __name__ == "__main__":
    main()
