"""Frames of a race: `rgb_array` images (Pillow) and a `human` window (pygame, imported only when used).

    renderer = Renderer(track, lines=standard_lines(track).values())
    frame = renderer.render(sim.state, sim.active, overlays=[TrajectoryOverlay(predicted_xy, "#ffd166")])
    window = HumanWindow(); window.show(frame, fps=50); window.close()

A `Renderer` draws the static layers (track surface, both boundaries, start line, race lines, legend) once
into a cached background; `render` copies it and draws only the cars, the overlays and the labels, so a
frame costs a few milliseconds. The whole track is fitted into the frame with `margin_m` metres around it,
north up (world y up). Cars are oriented filled boxes with a light nose that marks the heading, one colour
per car index (`car_color`), grey when inactive. At whole-track scale a 0.58 m car would be a few pixels,
so boxes are scaled up uniformly to at least `min_car_px` pixels long (0 draws them at true size).

Overlays are the hook for predictions: anything with a `draw(canvas)` method, drawing in world metres on a
`Canvas`. `TrajectoryOverlay` (predicted paths) and `PolygonOverlay` (filled, semi-transparent regions, e.g.
conformal uncertainty sets) are ready-made.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Protocol, runtime_checkable

import numpy as np
from PIL import Image, ImageColor, ImageDraw, ImageFont

from f1race_env.track import Track
from f1race_env.validation import check_int
from f1race_env.vehicle import PSI, STATE_DIM, VehicleParams, X, Y

Color = str | tuple[int, int, int] | tuple[int, int, int, int]

BACKGROUND = (27, 31, 38)
TRACK_SURFACE = (64, 69, 78)
BOUNDARY = (222, 226, 232)
TEXT = (236, 239, 244)
INACTIVE = (128, 132, 140)
# one colour per car index (cycled): bright, mutually distinct, readable on the dark asphalt
CAR_COLORS = (
    (239, 71, 111),
    (6, 214, 160),
    (255, 209, 102),
    (17, 138, 248),
    (255, 127, 39),
    (181, 101, 230),
    (0, 200, 230),
    (160, 220, 60),
    (255, 120, 200),
    (240, 240, 240),
)
# race lines by name; other names take LINE_COLORS in order
LINE_COLORS = {
    "center": (150, 158, 170),
    "left": (92, 160, 220),
    "right": (220, 150, 92),
    "race": (210, 90, 210),
}
_EXTRA_LINE_COLORS = ((120, 200, 160), (200, 200, 110), (160, 140, 230))
_SUPERSAMPLE = 2  # the background is drawn at this scale and reduced (box filter) for smooth edges


def _rgb(color: Color) -> tuple[int, ...]:
    """A colour as an RGB or RGBA tuple (Pillow colour names and '#rrggbb[aa]' strings accepted)."""
    if isinstance(color, str):
        return ImageColor.getrgb(color)
    values = tuple(int(c) for c in color)
    if len(values) not in (3, 4) or not all(0 <= c <= 255 for c in values):
        raise ValueError(f"a colour is an RGB or RGBA tuple of ints in [0, 255], got {color!r}")
    return values


def _font(size: int) -> ImageFont.ImageFont | ImageFont.FreeTypeFont:
    try:
        return ImageFont.load_default(size=size)
    except OSError:  # a Pillow built without FreeType: the fixed bitmap font
        return ImageFont.load_default()


def car_color(index: int) -> tuple[int, int, int]:
    """The colour of car `index` (cycled through CAR_COLORS)."""
    return CAR_COLORS[index % len(CAR_COLORS)]


class Canvas:
    """What an overlay draws on: a frame under construction, addressed in world coordinates (metres).

    Colours are Pillow colours: RGB or RGBA tuples or strings; RGBA colours blend with what is below.
    """

    def __init__(self, image: Image.Image, renderer: Renderer):
        self.image = image
        self.renderer = renderer
        self._draw = ImageDraw.Draw(image, "RGBA")

    def _px(self, xy) -> list[tuple[float, float]]:
        """Pixel points of world points (K, 2); points that are not finite are left out."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        pts = self.renderer.world_to_pixel(xy[np.isfinite(xy).all(axis=1)])
        return [tuple(p) for p in pts.tolist()]

    def polyline(self, xy, color: Color, width_px: int = 2, closed: bool = False) -> None:
        """A line through points (K, 2), `width_px` pixels wide; `closed` joins the end to the start."""
        pts = self._px(xy)
        if closed and len(pts) > 2:
            pts.append(pts[0])
        if len(pts) >= 2:
            self._draw.line(pts, fill=_rgb(color), width=int(width_px), joint="curve")

    def polygon(self, xy, color: Color, outline: Color | None = None) -> None:
        """A filled polygon with vertices (K, 2); `outline` draws its edge too. Skipped if not finite."""
        if not np.all(np.isfinite(xy)):
            return
        pts = self._px(xy)
        if len(pts) >= 3:
            self._draw.polygon(pts, fill=_rgb(color), outline=None if outline is None else _rgb(outline))

    def region(self, polygons, color: Color, alpha: float = 0.35, outline: Color | None = None) -> None:
        """The union of polygons (K, M, 2) (or a list of (M, 2)) filled with `color` at opacity `alpha`.

        Overlaps are not darker than single cover: the union is blended once. Polygons with a vertex that
        is not finite (an unbounded region) are skipped.
        """
        polys = [self._px(p) for p in polygons if np.all(np.isfinite(p))]
        polys = [p for p in polys if len(p) >= 3]
        if not polys:
            return
        allpts = np.array([q for p in polys for q in p])
        w, h = self.image.size
        x0, y0 = np.floor(allpts.min(axis=0)).astype(int) - 1
        x1, y1 = np.ceil(allpts.max(axis=0)).astype(int) + 2
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
        if x1 <= x0 or y1 <= y0:
            return
        # every polygon paints the same opacity into one mask, so the union is blended exactly once
        level = int(round(255 * min(max(float(alpha), 0.0), 1.0)))
        mask = Image.new("L", (x1 - x0, y1 - y0), 0)
        mdraw = ImageDraw.Draw(mask)
        for p in polys:
            mdraw.polygon([(u - x0, v - y0) for u, v in p], fill=level)
        self.image.paste(_rgb(color)[:3], (x0, y0, x1, y1), mask)
        if outline is not None:
            for p in polys:
                self._draw.line([*p, p[0]], fill=_rgb(outline), width=1)

    def circle(self, xy, radius_m: float, color: Color) -> None:
        """A filled disc of radius `radius_m` metres (at least one pixel) centred at xy (2,)."""
        if not np.all(np.isfinite(xy)):
            return
        ((cx, cy),) = self._px(xy)
        r = max(radius_m * self.renderer.scale, 1.0)
        self._draw.ellipse([cx - r, cy - r, cx + r, cy + r], fill=_rgb(color))

    def text(self, xy, s: str, color: Color = TEXT) -> None:
        """Text whose top-left corner is at the world point xy (2,), with a dark outline for contrast."""
        if not np.all(np.isfinite(xy)):
            return
        ((cx, cy),) = self._px(xy)
        self._draw.text(
            (cx, cy), str(s), fill=_rgb(color), font=self.renderer.font, stroke_width=2, stroke_fill=BACKGROUND
        )


@runtime_checkable
class Overlay(Protocol):
    """Anything that draws itself on a `Canvas` (in world coordinates): predictions, regions, markers."""

    def draw(self, canvas: Canvas) -> None: ...


class TrajectoryOverlay:
    """Trajectories xy (N, T, 2) or (T, 2) as polylines with a dot at the end of each.

    Args:
        xy: the points in metres.
        color: one colour for all, or a sequence of N colours.
        width_px: line width in pixels.
    """

    def __init__(self, xy: np.ndarray, color: Color | Sequence[Color] = (255, 209, 102), width_px: int = 2):
        xy = np.asarray(xy, dtype=np.float64)
        if xy.ndim == 2:
            xy = xy[None]
        if xy.ndim != 3 or xy.shape[-1] != 2:
            raise ValueError(f"trajectories must have shape (N, T, 2) or (T, 2), got {np.shape(xy)}")
        self.xy = xy
        single = isinstance(color, str) or (len(color) in (3, 4) and all(np.isscalar(c) for c in color))
        self.colors = [color] * len(xy) if single else list(color)
        if len(self.colors) != len(xy):
            raise ValueError(f"got {len(self.colors)} colours for {len(xy)} trajectories")
        self.width_px = int(width_px)

    def draw(self, canvas: Canvas) -> None:
        dot = 1.2 * self.width_px / canvas.renderer.scale
        for traj, color in zip(self.xy, self.colors, strict=True):
            finite = traj[np.isfinite(traj).all(axis=1)]
            if len(finite) == 0:
                continue
            canvas.polyline(finite, color, self.width_px)
            canvas.circle(finite[-1], dot, color)


class PolygonOverlay:
    """Filled semi-transparent regions, polygons (K, M, 2) or a list of (M, 2), drawn as one union.

    Args:
        polygons: vertices in metres (e.g. one uncertainty box per predicted step).
        color: fill colour.
        alpha: opacity in [0, 1].
        outline: optional colour of the polygons' edges.
    """

    def __init__(self, polygons, color: Color = (17, 138, 248), alpha: float = 0.35, outline: Color | None = None):
        self.polygons = [np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in polygons]
        if not 0.0 <= alpha <= 1.0:
            raise ValueError(f"alpha must be in [0, 1], got {alpha!r}")
        self.color, self.alpha, self.outline = color, float(alpha), outline

    def draw(self, canvas: Canvas) -> None:
        canvas.region(self.polygons, self.color, self.alpha, self.outline)


class Renderer:
    """Draws frames (height, width, 3) uint8 of cars on `track`.

    Args:
        track: the track.
        lines: race lines drawn as thin coloured lines (with a legend): a sequence of `RaceLine`s, or a
            mapping name -> RaceLine such as `standard_lines(track)`.
        width, height: frame size in pixels.
        vehicle: `VehicleParams` giving the car box size.
        margin_m: world margin around the track in metres.
        min_car_px: cars are drawn at least this many pixels long (scaled up uniformly); 0 for true size.
        title: text in the top-left corner (default: the track name; "" for none).
        view_m: None (default) fits the whole track into the frame. A number makes a camera view of
            `view_m` metres across the shorter frame side that `render` centres on the cars (or on
            `center`); its static layers are drawn once for the whole track at that scale.

    `world_to_pixel` maps to the frame last rendered (with a camera view, the camera moves per frame).
    """

    def __init__(
        self,
        track: Track,
        lines: Sequence | None = None,
        width: int = 800,
        height: int = 800,
        vehicle: VehicleParams | None = None,
        margin_m: float = 3.0,
        min_car_px: float = 14.0,
        title: str | None = None,
        view_m: float | None = None,
    ):
        check_int("width", width, 16)
        check_int("height", height, 16)
        if not margin_m >= 0.0:
            raise ValueError(f"margin_m must be >= 0, got {margin_m!r}")
        if view_m is not None and not (np.isfinite(view_m) and view_m > 0.0):
            raise ValueError(f"view_m must be None or a positive number of metres, got {view_m!r}")
        self.track = track
        self.lines = list(lines.values() if isinstance(lines, Mapping) else lines or ())
        self.width, self.height = int(width), int(height)
        self.vehicle = vehicle or VehicleParams()
        self.margin_m = float(margin_m)
        self.title = track.name if title is None else title
        self.view_m = None if view_m is None else float(view_m)
        left, right = np.asarray(track.left_boundary), np.asarray(track.right_boundary)
        pts = np.vstack([left, right])
        lo, hi = pts.min(axis=0) - self.margin_m, pts.max(axis=0) + self.margin_m
        self._world_center = 0.5 * (lo + hi)
        if self.view_m is None:
            self.scale = float(min((self.width - 1) / (hi[0] - lo[0]), (self.height - 1) / (hi[1] - lo[1])))
            size = (self.width, self.height)
        else:
            self.scale = min(self.width, self.height) / self.view_m
            size = tuple(int(np.ceil(v)) + 2 for v in (hi - lo) * self.scale)
        # pixels per metre (set above)
        length_px = self.vehicle.length * self.scale
        self.car_scale = max(1.0, float(min_car_px) / length_px) if length_px > 0 else 1.0
        """Factor by which car boxes are enlarged on screen."""
        self.font_px = max(11, min(18, self.height // 50))
        self.font = _font(self.font_px)
        self._camera = self._world_center.copy()
        self._background = self._draw_background(left, right, size)

    # --- coordinates --------------------------------------------------------------------------------
    def world_to_pixel(self, xy: np.ndarray) -> np.ndarray:
        """Pixel coordinates (..., 2) as (column, row) floats of world points xy (..., 2) in metres."""
        return self._to_pixel(xy, self._camera, (self.width, self.height))

    def _to_pixel(self, xy, camera: np.ndarray, size: tuple[int, int]) -> np.ndarray:
        xy = np.asarray(xy, dtype=np.float64)
        col = 0.5 * size[0] + (xy[..., 0] - camera[0]) * self.scale
        row = 0.5 * size[1] - (xy[..., 1] - camera[1]) * self.scale
        return np.stack([col, row], axis=-1)

    # --- static layers ------------------------------------------------------------------------------
    def _draw_background(self, left: np.ndarray, right: np.ndarray, size: tuple[int, int]) -> Image.Image:
        """Track surface, start line, race lines and boundaries, centred on the world centre."""
        k = _SUPERSAMPLE if size[0] * size[1] * _SUPERSAMPLE**2 <= 40_000_000 else 1
        img = Image.new("RGB", (size[0] * k, size[1] * k), BACKGROUND)
        draw = ImageDraw.Draw(img, "RGBA")

        def px(xy: np.ndarray) -> np.ndarray:
            return self._to_pixel(xy, self._world_center, size) * k

        # the surface as quads between the boundaries, about two (supersampled) pixels long each
        step = max(1, int(2.0 / (self.track.ds * self.scale * k)))
        idx = np.append(np.arange(0, len(left), step), 0)
        lp, rp = px(left[idx]), px(right[idx])
        for i in range(len(idx) - 1):
            quad = [tuple(lp[i]), tuple(lp[i + 1]), tuple(rp[i + 1]), tuple(rp[i])]
            draw.polygon(quad, fill=TRACK_SURFACE, outline=TRACK_SURFACE)
        self._start_line(draw, px)
        line_px = max(1, int(round(k * min(2.0, max(1.0, 0.05 * self.scale)))))  # thin: 1-2 px
        for n, line in enumerate(self.lines):
            pts = px(np.asarray(line.path.xy_grid)[:: max(1, step)])
            draw.line(
                [tuple(p) for p in np.vstack([pts, pts[:1]])],
                fill=self.line_color(line, n),
                width=line_px,
                joint="curve",
            )
        edge_px = max(2 * k, int(round(k * 0.06 * self.scale)))  # a painted line about 6 cm wide
        for boundary in (left, right):
            pts = px(boundary[idx])
            draw.line([tuple(p) for p in pts], fill=BOUNDARY, width=edge_px, joint="curve")
        if k > 1:
            img = img.reduce(k)
        if self.view_m is None:
            self._legend(ImageDraw.Draw(img, "RGBA"))
        return img

    def _frame_background(self, center: np.ndarray) -> Image.Image:
        """A copy of the static layers as seen by the camera at `center` (moves `_camera` there)."""
        if self.view_m is None:
            return self._background.copy()
        bw, bh = self._background.size
        # integer crop offset of the frame in the background, and the camera that it really shows
        ox = int(round(0.5 * bw - 0.5 * self.width + (center[0] - self._world_center[0]) * self.scale))
        oy = int(round(0.5 * bh - 0.5 * self.height - (center[1] - self._world_center[1]) * self.scale))
        shift = np.array([ox - 0.5 * bw + 0.5 * self.width, -(oy - 0.5 * bh + 0.5 * self.height)])
        self._camera = self._world_center + shift / self.scale
        x0, y0 = max(ox, 0), max(oy, 0)
        x1, y1 = min(ox + self.width, bw), min(oy + self.height, bh)
        if x0 == ox and y0 == oy and x1 - x0 == self.width and y1 - y0 == self.height:
            img = self._background.crop((x0, y0, x1, y1))
        else:
            img = Image.new("RGB", (self.width, self.height), BACKGROUND)
            if x1 > x0 and y1 > y0:
                img.paste(self._background.crop((x0, y0, x1, y1)), (x0 - ox, y0 - oy))
        self._legend(ImageDraw.Draw(img, "RGBA"))
        return img

    def line_color(self, line, index: int) -> tuple[int, int, int]:
        """Colour of a race line: by its name for the standard lines, else from a small palette."""
        name = getattr(line, "name", "")
        return LINE_COLORS.get(name, _EXTRA_LINE_COLORS[index % len(_EXTRA_LINE_COLORS)])

    def _start_line(self, draw: ImageDraw.ImageDraw, px) -> None:
        """A chequered strip across the track at s = 0."""
        c = self.track
        s0 = 0.0
        t = c.tangent(s0)
        a = c.to_cartesian(s0, float(self.track.width_left(s0)))
        b = c.to_cartesian(s0, -float(self.track.width_right(s0)))
        n_sq = 8
        side = np.linalg.norm(a - b) / n_sq
        for row in range(2):
            for j in range(n_sq):
                p0 = a + (b - a) * j / n_sq + t * side * (row - 1)
                quad = [p0, p0 + (b - a) / n_sq, p0 + (b - a) / n_sq + t * side, p0 + t * side]
                color = (245, 245, 245) if (j + row) % 2 == 0 else (20, 20, 20)
                draw.polygon([tuple(p) for p in px(np.array(quad))], fill=color)

    def _legend(self, draw: ImageDraw.ImageDraw) -> None:
        """Title and line legend in the top-left corner, on a translucent panel."""
        names = [str(getattr(line, "name", f"line {n}")) for n, line in enumerate(self.lines)]
        if not self.title and not names:
            return
        title_h = int(self.font_px * 1.5) if self.title else 0
        row_h = int(self.font_px * 1.3)
        widths = [draw.textlength(self.title, font=self.font)] if self.title else []
        widths += [30 + draw.textlength(name, font=self.font) for name in names]
        panel = (4, 4, 16 + int(max(widths)), 12 + title_h + row_h * len(names))
        draw.rectangle(panel, fill=(*BACKGROUND, 200))
        y = 8
        if self.title:
            draw.text((10, y), self.title, fill=TEXT, font=self.font)
            y += title_h
        for n, (line, name) in enumerate(zip(self.lines, names, strict=True)):
            draw.line(
                [(10, y + self.font_px // 2 + 1), (34, y + self.font_px // 2 + 1)],
                fill=self.line_color(line, n),
                width=3,
            )
            draw.text((40, y), name, fill=TEXT, font=self.font)
            y += row_h

    # --- frames -------------------------------------------------------------------------------------
    def car_color(self, index: int) -> tuple[int, int, int]:
        """The colour of car `index`."""
        return car_color(index)

    def car_polygon(self, state: np.ndarray) -> np.ndarray:
        """Corners (4, 2) in metres of the box drawn for a car at `state` (enlarged by `car_scale`)."""
        hl = 0.5 * self.vehicle.length * self.car_scale
        hw = 0.5 * self.vehicle.width * self.car_scale
        c, s = np.cos(state[PSI]), np.sin(state[PSI])
        local = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]])
        return local @ np.array([[c, s], [-s, c]]) + [state[X], state[Y]]

    def render(
        self,
        states: np.ndarray,
        active: np.ndarray | None = None,
        overlays: Sequence[Overlay] = (),
        labels: Sequence[str] | None = None,
        center: np.ndarray | None = None,
    ) -> np.ndarray:
        """A frame (height, width, 3) uint8 of cars at `states` (N, 7).

        Args:
            states: car states; x, y and psi are used (a NaN or infinite one raises ValueError).
            active: (N,) flags; inactive cars are drawn grey. Default: all active.
            overlays: drawn over the track and under the cars, in order.
            labels: one text per car, drawn beside it (None: no labels).
            center: with a camera view (`view_m`), the world point (2,) at the frame centre; default: the
                mean position of the active cars (of all cars if none is active). Ignored otherwise.
        """
        states = np.asarray(states, dtype=np.float64)
        if states.ndim == 1:
            states = states[None]
        if states.ndim != 2 or states.shape[1] != STATE_DIM:
            raise ValueError(f"states must have shape (N, {STATE_DIM}), got {states.shape}")
        pose_ok = np.isfinite(states[:, [X, Y, PSI]]).all(axis=1)
        if not pose_ok.all():
            car = int(np.flatnonzero(~pose_ok)[0])
            raise ValueError(f"states: car {car} has a NaN or infinite x, y or psi: {states[car, [X, Y, PSI]]}")
        n = len(states)
        act = np.ones(n, dtype=bool) if active is None else np.asarray(active, dtype=bool).reshape(-1)
        if act.shape != (n,):
            raise ValueError(f"active must have shape ({n},), got {act.shape}")
        if labels is not None and len(labels) != n:
            raise ValueError(f"got {len(labels)} labels for {n} cars")
        if center is None:
            pick = act if np.any(act) else np.ones(n, dtype=bool)
            center = states[pick][:, [X, Y]].mean(axis=0) if n else self._world_center
        img = self._frame_background(np.asarray(center, dtype=np.float64).reshape(2))
        canvas = Canvas(img, self)
        for overlay in overlays:
            overlay.draw(canvas)
        draw = canvas._draw
        order = np.argsort(act, kind="stable")  # inactive cars first, so active ones are on top
        for i in order:
            corners = self.world_to_pixel(self.car_polygon(states[i]))
            fill = car_color(i) if act[i] else INACTIVE
            edge = tuple(int(0.45 * v) for v in fill)
            draw.polygon([tuple(p) for p in corners], fill=fill, outline=edge)
            # heading mark: a light triangle pointing forward on the front 40% of the box
            front_l, rear_l, rear_r, front_r = corners
            nose = 0.5 * (front_l + front_r)
            base_l = front_l + 0.4 * (rear_l - front_l)
            base_r = front_r + 0.4 * (rear_r - front_r)
            mark = (250, 250, 250) if act[i] else (200, 202, 206)
            draw.polygon(
                [tuple(nose), tuple(base_l + 0.2 * (base_r - base_l)), tuple(base_r + 0.2 * (base_l - base_r))],
                fill=mark,
            )
        if labels is not None:
            reach = 0.6 * self.vehicle.length * self.car_scale * self.scale
            for i in range(n):
                if labels[i] and np.all(np.isfinite(states[i, [X, Y]])):
                    col, row = self.world_to_pixel(states[i, [X, Y]])
                    color = car_color(i) if act[i] else INACTIVE
                    draw.text(
                        (col + reach, row - reach - self.font_px),
                        str(labels[i]),
                        fill=color,
                        font=self.font,
                        stroke_width=2,
                        stroke_fill=BACKGROUND,
                    )
        return np.array(img)


def _import_pygame():
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    try:
        import pygame
    except ImportError as err:
        raise ImportError("render_mode='human' needs pygame, which is not installed: pip install pygame") from err
    return pygame


class HumanWindow:
    """A window that shows frames (`human` render mode). pygame is imported on the first `show`.

    Closing the window by its close button sets `user_closed` and closes it; the next `show` reopens it.
    """

    def __init__(self, title: str = "f1race"):
        self.title = title
        self.user_closed = False
        self._pygame = None
        self._screen = None
        self._clock = None

    def show(self, frame: np.ndarray, fps: float) -> None:
        """Show a frame (H, W, 3) uint8 and wait so that frames come at most `fps` per second."""
        frame = np.asarray(frame)
        if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
            raise ValueError(f"a frame is an (H, W, 3) uint8 array, got {frame.shape} {frame.dtype}")
        pg = self._pygame or _import_pygame()
        self._pygame = pg
        h, w = frame.shape[:2]
        if self._screen is None or self._screen.get_size() != (w, h):
            pg.display.init()
            self._screen = pg.display.set_mode((w, h))
            pg.display.set_caption(self.title)
            self._clock = pg.time.Clock()
        surface = pg.image.frombuffer(np.ascontiguousarray(frame).tobytes(), (w, h), "RGB")
        self._screen.blit(surface, (0, 0))
        for event in pg.event.get():
            if event.type == pg.QUIT:
                self.user_closed = True
                self.close()
                return
        pg.display.flip()
        if fps and fps > 0:
            self._clock.tick(int(fps))

    def close(self) -> None:
        """Close the window (safe to call more than once, or before any `show`)."""
        if self._screen is not None and self._pygame is not None:
            self._pygame.display.quit()
        self._screen = None
        self._clock = None
