"""`Region`: the conformal regions of a batch of predictions, as bounds, polygons, areas and membership.

Bounds are offsets from the predicted point in the score frame of the region's kind (see `scores`):

- rectangle: [lower_x, upper_x] x [lower_y, upper_y] in the frame of the last observed pose (x forward);
- frenet: progress s in [s_hat + lower_s, s_hat + upper_s] (metres) and offset d in [d_hat + lower_d,
  d_hat + upper_d], with (s_hat, d_hat) the Frenet coordinates of the predicted point;
- circle: distance to the predicted point <= upper_r (lower_r = 0).

A region with an infinite bound is unbounded (the calibration set was too small for the level, or ACI asked
for alpha <= 0): it is flagged in `unbounded`, its area is inf and its polygon has non-finite vertices (the
renderer skips it). A region whose lower bound exceeds its upper bound is empty (ACI at alpha >= 1).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from predictors.conformal.scores import DIMS, frenet_of, rotate_out, signed_errors


@dataclass(eq=False)
class Region:
    """Conformal regions of B predictions over T steps (see the module docstring).

    Attributes:
        kind: "rectangle", "frenet" or "circle".
        lower, upper: (B, T, D) bounds (offsets from the prediction in the score frame).
        prediction: (B, T, 2) predicted positions (world).
        last_pose: (B, 3) x, y, theta of the last observed poses (rectangle), else None.
        track: the track (frenet), else None.
        prediction_frenet: (B, T, 2) (s, d) of the predicted points (frenet), else None.
        level, delta, alpha: the calibration level ("single", "multi", "paper", "joint"), its delta and the
            miscoverage the bounds were computed at (ACI changes it online).
        single: the region was asked for one prediction; array results then drop the batch axis.
    """

    kind: str
    lower: np.ndarray
    upper: np.ndarray
    prediction: np.ndarray
    last_pose: np.ndarray | None = None
    track: object = field(default=None, repr=False)
    prediction_frenet: np.ndarray | None = field(default=None, repr=False)
    level: str = ""
    delta: float = float("nan")
    alpha: float = float("nan")
    single: bool = False

    def __post_init__(self):
        b, t = self.prediction.shape[:2]
        d = len(DIMS[self.kind])
        self.lower = np.broadcast_to(np.asarray(self.lower, dtype=np.float64), (b, t, d))
        self.upper = np.broadcast_to(np.asarray(self.upper, dtype=np.float64), (b, t, d))
        if self.kind == "frenet" and self.prediction_frenet is None:
            self.prediction_frenet = frenet_of(self.track, self.prediction)

    def __repr__(self) -> str:
        b, t = self.prediction.shape[:2]
        return (
            f"Region({self.kind!r}, level={self.level!r}, {b} x {t} steps, alpha={self.alpha:.4g}, "
            f"{int(self.unbounded.sum())} unbounded)"
        )

    def _out(self, a: np.ndarray) -> np.ndarray:
        return a[0] if self.single else a

    @property
    def dims(self) -> tuple[str, ...]:
        return DIMS[self.kind]

    @property
    def bounds(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """{dim: (lower, upper)} with (B, T) arrays ((T,) for a single prediction)."""
        return {
            name: (self._out(self.lower[..., j]), self._out(self.upper[..., j])) for j, name in enumerate(self.dims)
        }

    @property
    def unbounded(self) -> np.ndarray:
        """(B, T) regions with an infinite bound."""
        return self._out(np.isposinf(self.upper).any(-1) | np.isneginf(self.lower).any(-1))

    @property
    def empty(self) -> np.ndarray:
        """(B, T) empty regions (a lower bound above its upper bound)."""
        return self._out((self.lower > self.upper).any(-1))

    @property
    def n_unbounded(self) -> int:
        return int(np.sum(self.unbounded))

    @property
    def widths(self) -> np.ndarray:
        """(B, T, D) upper - lower (the circle's: its radius); 0 for empty regions."""
        return self._out(np.maximum(self.upper - self.lower, 0.0))

    # --- membership ------------------------------------------------------------------------------
    def errors(self, truth: np.ndarray) -> np.ndarray:
        """Signed errors (B, T, D) of true positions (B, T, >= 2) in this region's score frame."""
        truth = np.asarray(truth, dtype=np.float64)
        if self.single and truth.ndim == 2:
            truth = truth[None]
        e = signed_errors(self.kind, self.prediction, truth, self.last_pose, self.track, self.prediction_frenet)
        return self._out(e)

    def contains(self, truth: np.ndarray) -> np.ndarray:
        """(B, T, D) whether each dimension of the true positions (B, T, >= 2) lies within its bounds."""
        e = self.errors(truth)
        return (self._out(self.lower) <= e) & (e <= self._out(self.upper))

    # --- geometry --------------------------------------------------------------------------------
    def area(self) -> np.ndarray:
        """(B, T) area in m^2: inf if unbounded, 0 if empty.

        Frenet boxes: the integral of (1 - kappa d) dd ds over the box with kappa the track curvature at the
        predicted point, i.e. ds dd (1 - kappa d_mid), d_mid the box's mean absolute offset.
        """
        lo, hi = self.lower, self.upper
        w = np.maximum(hi - lo, 0.0)
        with np.errstate(invalid="ignore"):
            if self.kind == "rectangle":
                a = w[..., 0] * w[..., 1]
            elif self.kind == "circle":
                a = np.pi * np.maximum(hi[..., 0], 0.0) ** 2
            else:
                kappa = np.asarray(self.track.curvature(self.prediction_frenet[..., 0]), dtype=np.float64)
                d_mid = self.prediction_frenet[..., 1] + 0.5 * (lo[..., 1] + hi[..., 1])
                a = w[..., 0] * w[..., 1] * (1.0 - kappa * d_mid)
        empty = (lo > hi).any(-1)
        unbounded = np.isposinf(hi).any(-1) | np.isneginf(lo).any(-1)
        a = np.where(empty, 0.0, np.where(unbounded, np.inf, a))
        return self._out(a)

    def polygons(self, points_per_edge: int = 8, circle_points: int = 32) -> np.ndarray:
        """Regions as world polygons, counter-clockwise.

        Returns (B, T, M, 2) ((T, M, 2) for a single prediction): rectangles M = 4 (corners of the box in the
        last-pose frame, rotated back); Frenet boxes M = 4 `points_per_edge` (each edge sampled along the
        track, so the polygon follows its curvature); circles M = `circle_points`. Unbounded regions get
        +inf vertices, empty ones NaN: drawing code skips both (`PolygonOverlay` does).
        """
        lo, hi = self.lower, self.upper
        if self.kind == "rectangle":
            corners = np.stack(
                [
                    np.stack([lo[..., 0], lo[..., 1]], -1),
                    np.stack([hi[..., 0], lo[..., 1]], -1),
                    np.stack([hi[..., 0], hi[..., 1]], -1),
                    np.stack([lo[..., 0], hi[..., 1]], -1),
                ],
                axis=2,
            )  # (B, T, 4, 2) offsets in the last-pose frame
            with np.errstate(invalid="ignore"):
                poly = self.prediction[:, :, None, :] + rotate_out(corners, self.last_pose[:, 2])
        elif self.kind == "circle":
            if int(circle_points) < 3:
                raise ValueError(f"circle_points must be >= 3, got {circle_points!r}")
            phi = np.linspace(0.0, 2.0 * np.pi, int(circle_points), endpoint=False)
            ring = np.stack([np.cos(phi), np.sin(phi)], axis=-1)  # (M, 2)
            with np.errstate(invalid="ignore"):
                poly = self.prediction[:, :, None, :] + hi[..., 0][..., None, None] * ring
        else:
            poly = self._frenet_polygons(int(points_per_edge))
        bad_u = np.isposinf(hi).any(-1) | np.isneginf(lo).any(-1)
        bad_e = (lo > hi).any(-1)
        poly = np.where(bad_u[..., None, None], np.inf, poly)
        poly = np.where(bad_e[..., None, None], np.nan, poly)
        return self._out(poly)

    def frenet_corners(self) -> np.ndarray:
        """(B, T, 2, 2) absolute Frenet box [[s_lo, s_hi], [d_lo, d_hi]] (s unwrapped around s_hat)."""
        if self.kind != "frenet":
            raise ValueError(f"a {self.kind} region has no Frenet box")
        c = self.prediction_frenet
        return np.stack(
            [
                np.stack([c[..., 0] + self.lower[..., 0], c[..., 0] + self.upper[..., 0]], -1),
                np.stack([c[..., 1] + self.lower[..., 1], c[..., 1] + self.upper[..., 1]], -1),
            ],
            axis=-2,
        )

    def _frenet_polygons(self, m: int) -> np.ndarray:
        if m < 2:
            raise ValueError(f"points_per_edge must be >= 2, got {m!r}")
        box = self.frenet_corners()
        finite = np.isfinite(box).all(axis=(-1, -2)) & (box[..., 0] <= box[..., 1]).all(-1)
        box = np.where(finite[..., None, None], box, 0.0)  # placeholders; replaced by inf / NaN afterwards
        (s_lo, s_hi), (d_lo, d_hi) = np.moveaxis(box[..., 0, :], -1, 0), np.moveaxis(box[..., 1, :], -1, 0)
        u = np.linspace(0.0, 1.0, m, endpoint=False)  # each edge from its start corner, end corner excluded
        ss = s_lo[..., None] + (s_hi - s_lo)[..., None] * u
        dd = d_lo[..., None] + (d_hi - d_lo)[..., None] * u
        s = np.concatenate(
            [
                ss,
                np.broadcast_to(s_hi[..., None], ss.shape),
                s_hi[..., None] + s_lo[..., None] - ss,
                np.broadcast_to(s_lo[..., None], ss.shape),
            ],
            axis=-1,
        )
        d = np.concatenate(
            [
                np.broadcast_to(d_lo[..., None], dd.shape),
                dd,
                np.broadcast_to(d_hi[..., None], dd.shape),
                d_hi[..., None] + d_lo[..., None] - dd,
            ],
            axis=-1,
        )
        return np.asarray(self.track.to_cartesian(s, d), dtype=np.float64)
