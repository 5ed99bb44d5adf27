"""Where a physics layer's rollout starts: the pose [x, y, theta, v] at the last observed step.

Every sample of a history carries the sensor noise (sigma 0.01 on x, y, theta and v in the harness), and a
rollout from the last sample carries all of it into the first predicted step. Two things make the start
better, shared by PCMP (`predictors.pcmp`) and PCMP-ST (`predictors.pcmp_st`):

- ``start="fit"``: the end values of least-squares lines through the history's x, y, theta and v
  (`fitted_last_pose`), whose error is sqrt(4 l - 2) / sqrt(l (l + 1)) sigma (0.59 sigma for l = 10) instead
  of sigma, for a bias of the pose's curvature over the window; ``"last"``: the last sample.
- Corrections the network predicts (`move_pose`): along and across the start heading, the heading and the
  speed, each bounded by `POSE_CORRECTION`.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import torch
from torch import Tensor

from predictors.base import DT

#: What the start-pose functions take and return: tensors in training, numpy arrays in numpy inference.
Array = Tensor | np.ndarray

STARTS = ("last", "fit")
#: Bounds of the network's corrections to the start pose: along and across its heading (m), the heading (rad)
#: and the speed (m/s); 5 times the fitted pose's error (`fitted_last_pose`) at the harness's noise.
POSE_CORRECTION = (0.03, 0.03, 0.03, 0.03)


def check_start(start: str) -> str:
    if start not in STARTS:
        raise ValueError(f"start must be one of {STARTS}, got {start!r}")
    return start


@lru_cache(maxsize=64)
def fit_filters(length: int, dt: float, degree: int = 1, at: float = 0.0) -> np.ndarray:
    """(2, length) weights: rows give the value and the first derivative at time `at` (s, relative to the last
    sample) of the least-squares polynomial of `degree` through `length` samples dt apart (linear filters).
    Computed once per argument tuple (every prediction asks for the same few) and returned read-only."""
    times = (np.arange(length) - (length - 1)) * dt - at
    weights = np.linalg.pinv(np.vander(times, degree + 1, increasing=True))[:2].copy()
    weights.flags.writeable = False
    return weights


def fitted_last_pose(history: np.ndarray, dt: float = DT) -> np.ndarray:
    """(B, 4) float64 [x, y, theta, v] at the last step of least-squares lines through each history's samples
    (B, l, >= 4) (module docstring). Headings are taken relative to the last one, wrapped to (-pi, pi], so a
    window across the +-pi seam fits as well."""
    if history.ndim != 3 or history.shape[2] < 4 or history.shape[1] < 2:
        raise ValueError(f"history must be (B, l >= 2, >= 4), got {history.shape}")
    last = history[:, -1:, :4].astype(np.float64)
    offsets = history[..., :4].astype(np.float64) - last
    offsets[..., 2] = np.angle(np.exp(1j * offsets[..., 2]))
    weights = fit_filters(history.shape[1], dt, 1)[0]
    return last[:, 0] + np.einsum("k,bkd->bd", weights, offsets)


def start_pose(history: Array, start: str, dt: float) -> Array:
    """(B, 4) [x, y, theta, v] the rollout starts from, an array of the kind and dtype of `history` (B, l, >= 4),
    a tensor or a numpy array: the last sample (``start="last"``) or `fitted_last_pose` (``"fit"``; no gradient
    flows through the fit, none is needed)."""
    if start == "last":
        return history[:, -1, :4]
    if isinstance(history, np.ndarray):
        return fitted_last_pose(history, dt).astype(history.dtype, copy=False)
    fitted = fitted_last_pose(history.detach().numpy(), dt)
    return torch.from_numpy(fitted).to(history.dtype)


def move_pose(pose: Array, correction: Array) -> Array:
    """`pose` (B, 4) [x, y, theta, v] moved by `correction` (B, 4) [along, across, turn, faster]: along and
    across its heading, turned, and its speed changed. Tensors (the training's path) or numpy arrays (the
    numpy inference's: small torch ops cost more than the arithmetic)."""
    xp = array_module(pose)
    x, y, theta, v = (pose[..., k] for k in range(4))
    along, across, turn, faster = (correction[..., k] for k in range(4))
    cos, sin = xp.cos(theta), xp.sin(theta)
    return xp.stack([x + cos * along - sin * across, y + sin * along + cos * across, theta + turn, v + faster], -1)


def array_module(array: Array):
    """`torch` for a tensor, `numpy` for a numpy array: the functions here work on either."""
    return np if isinstance(array, np.ndarray) else torch
