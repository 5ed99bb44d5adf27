"""Rendering glue of the envs: from a `RaceCore` to ``"rgb_array"`` frames and a ``"human"`` window.

The drawing itself is `f1race_env.render` (Pillow; pygame only for the window); the race is `f1race_env.core`.
Nothing here runs unless an env is given a render mode: the `Renderer` and the race lines it draws are built on
the first frame.
"""

from __future__ import annotations

import importlib.util
import math
import warnings
from collections.abc import Sequence

import numpy as np
from gymnasium.error import DependencyNotInstalled

from f1race_env.config import RaceConfig
from f1race_env.core import RaceCore, race_line
from f1race_env.render import HumanWindow, Renderer

#: Whether pygame, which the ``"human"`` window needs (the ``[human]`` extra), is installed.
HAS_PYGAME = importlib.util.find_spec("pygame") is not None
#: The render modes of the envs: ``"human"`` only where pygame is installed.
RENDER_MODES = ["human", "rgb_array"] if HAS_PYGAME else ["rgb_array"]
#: The human window draws at most this many frames a second.
MAX_WINDOW_FPS = 50


def decision_rate(config: RaceConfig) -> float:
    """Env steps per simulated second, ``1 / (action_repeat * dt)``: an int when it is a whole number."""
    rate = 1.0 / (config.action_repeat * config.dt)
    return int(round(rate)) if abs(rate - round(rate)) < 1e-9 else rate


def with_render_fps(metadata: dict, config: RaceConfig) -> dict:
    """A copy of an env class's `metadata` whose ``render_fps`` is the env's `decision_rate`."""
    return {**metadata, "render_fps": decision_rate(config)}


class Display:
    """Rendering for an env: ``"rgb_array"`` frames, a ``"human"`` window, and overlays.

    One env step lasts ``action_repeat * dt`` seconds, so one frame per env step plays at real speed at
    `decision_rate` (the env's ``metadata["render_fps"]``, from `decision_rate`). The human window shows
    at most `MAX_WINDOW_FPS` frames a second: every `frame_skip`-th env step, at ``fps / frame_skip``.
    `render()` in rgb_array mode returns the current frame whenever it is called.

    Args:
        core: the race to draw.
        render_mode: ``None`` or one of `render_modes`.
        render_modes: the env's ``metadata["render_modes"]``.
        fps: the env's ``metadata["render_fps"]``.
        labels: one text per car drawn beside it (None: no labels).
        lines: race lines drawn on the track: `RaceLine` objects, or kinds of `RACELINE_KINDS` (built with
            the core's vehicle and cached per track by `f1race_env.core.race_line` on the first frame).
        size: frame (width, height) in pixels.
    """

    def __init__(
        self,
        core: RaceCore,
        render_mode: str | None,
        render_modes: Sequence[str],
        labels: Sequence[str] | None = None,
        lines: Sequence = (),
        size: tuple[int, int] = (800, 800),
    ):
        if render_mode == "human" and not HAS_PYGAME:
            raise DependencyNotInstalled(
                "render_mode='human' needs pygame, which is not installed: "
                "pip install pygame (or the f1race[human] extra)"
            )
        if render_mode is not None and render_mode not in render_modes:
            raise ValueError(f"render_mode must be one of {list(render_modes)} or None, got {render_mode!r}")
        self.core = core
        self.render_mode = render_mode
        self.fps = decision_rate(core.config)
        self.frame_skip = max(1, math.ceil(self.fps / MAX_WINDOW_FPS - 1e-9))
        self._steps = 0
        self.labels = list(labels) if labels is not None else None
        self.lines = tuple(lines)
        self.size = (int(size[0]), int(size[1]))
        self.overlays: list = []
        self._renderer = None
        self._window = None

    @property
    def renderer(self):
        """The `Renderer` of the frames (built, with its race lines, on first use)."""
        if self._renderer is None:
            core = self.core
            lines = [
                race_line(core.track, line, core.vehicle) if isinstance(line, str) else line for line in self.lines
            ]
            self._renderer = Renderer(
                core.track, lines=lines, width=self.size[0], height=self.size[1], vehicle=core.vehicle
            )
        return self._renderer

    def frame(self) -> np.ndarray:
        """An RGB frame (H, W, 3) uint8 of the race now."""
        sim = self.core.sim
        return self.renderer.render(sim.state, sim.active, overlays=tuple(self.overlays), labels=self.labels)

    def show(self) -> None:
        if self._window is None:
            self._window = HumanWindow()
        self._window.show(self.frame(), self.fps / self.frame_skip)

    def render(self):
        """The frame (rgb_array), or None after showing it (human) / warning (no render mode)."""
        if self.render_mode == "rgb_array":
            return self.frame()
        if self.render_mode == "human":
            self.show()
            return None
        warnings.warn(
            "render() called without a render_mode; pass render_mode='rgb_array' or 'human' to the env constructor",
            stacklevel=3,
        )
        return None

    def after_reset(self) -> None:
        """Human mode: draw the start (call after each reset)."""
        self._steps = 0
        if self.render_mode == "human":
            self.show()

    def after_step(self) -> None:
        """Human mode: draw every `frame_skip`-th env step (call after each step)."""
        self._steps += 1
        if self.render_mode == "human" and self._steps % self.frame_skip == 0:
            self.show()

    def close(self) -> None:
        if self._window is not None:
            self._window.close()
            self._window = None


class DisplayMixin:
    """What both envs expose of their `_display` (a `Display`): ``render``, ``close``, the renderer and the overlays."""

    _display: Display

    def render(self):
        return self._display.render()

    def close(self):
        self._display.close()

    # --- overlays -------------------------------------------------------------------------------
    def set_overlays(self, overlays) -> None:
        """Replace the overlays drawn on every frame (objects with a ``draw(canvas)`` method)."""
        self._display.overlays = list(overlays)

    def add_overlay(self, overlay) -> None:
        """Draw `overlay` (an object with ``draw(canvas)``) on every frame from now on."""
        self._display.overlays.append(overlay)

    def clear_overlays(self) -> None:
        self._display.overlays = []

    @property
    def overlays(self) -> list:
        return self._display.overlays

    @property
    def renderer(self):
        """The `Renderer` of the frames (built, with its race lines, on first use)."""
        return self._display.renderer
