"""Signed prediction errors per future step, in the frame of each region shape.

Three kinds (the PCMP paper's two and the usual baseline), each giving errors of shape (N, T, D):

- ``"rectangle"`` (D = 2, dims x, y): truth minus prediction rotated into the frame of the last observed pose
  (x along its heading, y to its left). A box in that frame is a rectangle rotated with the car.
- ``"frenet"`` (D = 2, dims s, d): truth minus prediction in the track's Frenet frame: progress s in metres,
  wrap-aware on the closed track (the shortest signed arc length, so a lap line crossing is no jump of a lap),
  and lateral offset d (positive left). A box in that frame is a curved band following the track.
- ``"circle"`` (D = 1, dim r): the Euclidean distance between truth and prediction (one-sided, >= 0).

numpy only (the track is used through `to_frenet`, `to_cartesian`, `curvature`, `length` and
`center.distance_ahead`, the wrap-aware arc length of `f1race_env.path.ClosedPath`).
"""

from __future__ import annotations

import hashlib

import numpy as np

KINDS = ("rectangle", "frenet", "circle")
DIMS = {"rectangle": ("x", "y"), "frenet": ("s", "d"), "circle": ("r",)}
#: Dimensions whose region is one-sided ([0, upper]): the circle's radius.
ONE_SIDED = {"rectangle": (False, False), "frenet": (False, False), "circle": (True,)}


def check_kind(kind: str) -> str:
    """`kind` if it is a region kind, else a ValueError naming the valid ones."""
    if kind not in KINDS:
        raise ValueError(f"region kind must be one of {KINDS}, got {kind!r}")
    return kind


def as_xy(a, name: str) -> np.ndarray:
    """Positions (..., T, 2) float64 from an array of poses (..., T, >= 2) (extra columns dropped)."""
    a = np.asarray(a, dtype=np.float64)
    if a.ndim < 2 or a.shape[-1] < 2:
        raise ValueError(f"{name} must have shape (N, T, >= 2) or (T, >= 2), got {a.shape}")
    return a[..., :2]


def as_pose(a, name: str = "last_pose") -> np.ndarray:
    """Poses (..., 3) float64 [x, y, theta] from (..., >= 3)."""
    a = np.asarray(a, dtype=np.float64)
    if a.ndim < 1 or a.shape[-1] < 3:
        raise ValueError(f"{name} must have shape (N, >= 3) or (>= 3,) holding x, y, theta, got {a.shape}")
    return a[..., :3]


def rotate_into(vec: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """World vectors (B, T, 2) expressed in frames rotated by theta (B,): R(-theta) v."""
    c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
    x, y = vec[..., 0], vec[..., 1]
    return np.stack([c * x + s * y, -s * x + c * y], axis=-1)


def rotate_out(vec: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Frame vectors (B, T, ..., 2) back to the world: R(theta) v, theta (B,)."""
    shape = (-1,) + (1,) * (vec.ndim - 2)
    c, s = np.cos(theta).reshape(shape), np.sin(theta).reshape(shape)
    x, y = vec[..., 0], vec[..., 1]
    return np.stack([c * x - s * y, s * x + c * y], axis=-1)


def frenet_of(track, xy: np.ndarray) -> np.ndarray:
    """(s, d) (..., 2) of points (..., 2) on `track` (exact projection)."""
    s, d = track.to_frenet(xy)
    return np.stack([np.asarray(s, dtype=np.float64), np.asarray(d, dtype=np.float64)], axis=-1)


def signed_errors(
    kind: str,
    prediction: np.ndarray,
    truth: np.ndarray,
    last_pose: np.ndarray | None = None,
    track=None,
    prediction_frenet: np.ndarray | None = None,
) -> np.ndarray:
    """Errors (B, T, D) of `truth` (B, T, >= 2) against `prediction` (B, T, >= 2) for the region `kind`.

    Args:
        last_pose: (B, >= 3) x, y, theta of the last observed pose (needed by "rectangle").
        track: the track (needed by "frenet").
        prediction_frenet: (B, T, 2) Frenet (s, d) of the prediction, if already known.
    """
    check_kind(kind)
    pred, true = as_xy(prediction, "prediction"), as_xy(truth, "truth")
    if pred.shape != true.shape or pred.ndim != 3:
        raise ValueError(
            f"prediction and truth must both have shape (B, T, >= 2), got {np.shape(prediction)} and {np.shape(truth)}"
        )
    if kind == "circle":
        return np.linalg.norm(true - pred, axis=-1)[..., None]
    if kind == "rectangle":
        if last_pose is None:
            raise ValueError("rectangle regions need the last observed pose (x, y, theta) of every prediction")
        pose = as_pose(last_pose)
        if pose.shape != (pred.shape[0], 3):
            raise ValueError(f"last_pose must have shape ({pred.shape[0]}, >= 3), got {np.shape(last_pose)}")
        return rotate_into(true - pred, pose[:, 2])
    if track is None:
        raise ValueError("Frenet regions need the track (track=...)")
    pf = frenet_of(track, pred) if prediction_frenet is None else prediction_frenet
    tf = frenet_of(track, true)
    # the shortest signed arc length on the closed centerline: the track's own definition (ClosedPath)
    ds = track.distance_ahead(pf[..., 0], tf[..., 0])
    return np.stack([np.asarray(ds, dtype=np.float64), tf[..., 1] - pf[..., 1]], axis=-1)


def track_fingerprint(track) -> dict:
    """JSON identity of a track: name, length and a sha256 of its centerline points and widths."""
    h = hashlib.sha256()
    for name in ("points", "point_width_right", "point_width_left"):
        arr = getattr(track, name, None)
        if arr is not None:
            h.update(np.ascontiguousarray(arr, dtype=np.float64).tobytes())
    return {"name": str(getattr(track, "name", "custom")), "length": float(track.length), "sha256": h.hexdigest()}
