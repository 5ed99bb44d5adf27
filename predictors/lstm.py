"""The LSTM baseline: the paper's network, predicting the future poses directly.

Network (the paper's and its code's, about 5.5k parameters with 10 input features): a 2-layer LSTM with
hidden size 16 reads the l history steps; the final hidden states of both layers are concatenated and go
through an MLP 8-8-8 (Linear, BatchNorm, ELU at each width) to a linear output layer. The inputs (frame,
standardisation, context) are those of every learned predictor (`predictors.neural`).

Output: n steps of (x, y, theta) offsets from the last observed pose, in the chosen frame (rotated back to
the world frame for ``"last_pose"``); with ``standardize`` the raw outputs are scaled by the per-step,
per-dimension standard deviation of the training offsets and shifted by their mean, so an untrained network
predicts the mean manoeuvre. The speed is ``velocity="diff"`` (default): the distance between consecutive
predicted positions over dt (the first from the last observed position), since the paper's targets and loss
hold no speed; or ``"output"``: a fourth output per step, an offset from the last observed speed (trained
only when the loss weight on v is > 0).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch
from numba import njit
from torch import Tensor, nn

from predictors.base import DT, HORIZON, POSE_DIM
from predictors.inference import network_outputs, pack_encoder, pack_mlp
from predictors.neural import (
    PAPER_INPUTS,
    PAPER_TRAINING,
    STD_FLOOR,
    HistoryEncoder,
    NeuralConfig,
    NeuralPredictor,
    from_pose_frame,
    make_mlp,
    run_mlp,
    to_pose_frame,
)

VELOCITY_MODES = ("diff", "output")


class LSTMNet(nn.Module):
    """LSTM baseline network: forward(history, context) -> world-frame poses (B, n, 4)."""

    def __init__(
        self,
        n_features: int,
        context_dim: int,
        horizon: int = HORIZON,
        dt: float = DT,
        hidden: int = 16,
        layers: int = 2,
        mlp: tuple[int, ...] = (8, 8, 8),
        context_mode: str = "input",
        frame: str = "last_pose",
        standardize: bool = True,
        velocity: str = "diff",
    ):
        super().__init__()
        self.encoder = HistoryEncoder(n_features, context_dim, hidden, layers, context_mode, frame, standardize)
        self.horizon, self.dt, self.velocity = int(horizon), float(dt), velocity
        self.n_out = 4 if velocity == "output" else 3
        self.head = make_mlp(self.encoder.out_dim, tuple(mlp), self.horizon * self.n_out)
        self.register_buffer("target_mean", torch.zeros(self.horizon, self.n_out))
        self.register_buffer("target_std", torch.ones(self.horizon, self.n_out))

    def _offsets(self, history: Tensor, future: Tensor) -> Tensor:
        last = history[:, -1, :POSE_DIM]
        if self.encoder.frame == "last_pose":
            rel = to_pose_frame(future[..., :3], last)
        else:
            rel = future[..., :3] - last[:, None, :3]
        if self.n_out == 4:
            rel = torch.cat([rel, (future[..., 3] - last[:, None, 3]).unsqueeze(-1)], dim=-1)
        return rel

    @torch.no_grad()
    def fit_normalizer(self, history: Tensor, context: Tensor, future: Tensor) -> None:
        self.encoder.fit_normalizer(history, context)
        if self.encoder.standardize:
            rel = self._offsets(history, future).double()
            self.target_mean.copy_(rel.mean(0))
            self.target_std.copy_(rel.std(0).nan_to_num(1.0).clamp_min(STD_FLOOR))

    def forward(self, history: Tensor, context: Tensor) -> Tensor:
        raw = run_mlp(self.head, self.encoder(history, context)).view(-1, self.horizon, self.n_out)
        rel = raw * self.target_std + self.target_mean if self.encoder.standardize else raw
        last = history[:, -1, :POSE_DIM]
        if self.encoder.frame == "last_pose":
            xyt = from_pose_frame(rel[..., :3], last)
        else:
            xyt = last[:, None, :3] + rel[..., :3]
        if self.n_out == 4:
            v = last[:, None, 3] + rel[..., 3]
        else:  # speed from the predicted offsets (rotation-invariant; no float32 world-coordinate roundoff)
            xy = torch.cat([torch.zeros_like(rel[:, :1, :2]), rel[..., :2]], dim=1)
            v = torch.linalg.vector_norm(xy[:, 1:] - xy[:, :-1], dim=-1) / self.dt
        return torch.cat([xyt, v.unsqueeze(-1)], dim=-1)

    def kernel_arrays(self) -> tuple:
        """The weights as the numba kernels of `forward_numpy` take them (`predictors.inference`)."""
        target = np.stack([self.target_mean.detach().numpy(), self.target_std.detach().numpy()]).astype(np.float32)
        return pack_encoder(self.encoder), pack_mlp(self.head), target

    def forward_numpy(self, arrays: tuple, history: np.ndarray, context: np.ndarray) -> tuple[np.ndarray]:
        """`forward` in eval mode on float32 numpy arrays, by the numba kernels, with the weights of
        `kernel_arrays()`: (poses (B, n, 4),)."""
        encoder, head, target = arrays
        raw = network_outputs(history, context, encoder, head)
        out = np.empty((len(history), self.horizon, 4), dtype=np.float32)
        local = self.encoder.frame == "last_pose"
        _poses_from_offsets(raw, history[:, -1, :4], target, self.encoder.standardize, local, np.float32(self.dt), out)
        return (out,)


@njit(cache=True, error_model="numpy")
def _poses_from_offsets(raw, last, target, standardize, local, dt, out):
    """`LSTMNet.forward` after the head, per sample and step: raw (B, n * n_out) offsets from the last poses
    (B, 4) -> world poses out (B, n, 4); target (2, n, n_out) holds the offsets' mean and std."""
    steps, n_out = target.shape[1], target.shape[2]
    rel = np.empty(n_out, np.float32)
    for b in range(raw.shape[0]):
        x0, y0, theta0, v0 = last[b, 0], last[b, 1], last[b, 2], last[b, 3]
        c, s = np.cos(theta0), np.sin(theta0)
        prev_x = prev_y = np.float32(0.0)
        for t in range(steps):
            for k in range(n_out):
                r = raw[b, t * n_out + k]
                rel[k] = r * target[1, t, k] + target[0, t, k] if standardize else r
            if local:  # `from_pose_frame`
                out[b, t, 0] = x0 + c * rel[0] - s * rel[1]
                out[b, t, 1] = y0 + s * rel[0] + c * rel[1]
            else:
                out[b, t, 0] = x0 + rel[0]
                out[b, t, 1] = y0 + rel[1]
            out[b, t, 2] = theta0 + rel[2]
            if n_out == 4:
                out[b, t, 3] = v0 + rel[3]
            else:  # the distance between consecutive predicted offsets over dt
                dx, dy = rel[0] - prev_x, rel[1] - prev_y
                out[b, t, 3] = np.sqrt(dx * dx + dy * dy) / dt
                prev_x, prev_y = rel[0], rel[1]


@dataclass
class LSTMConfig(NeuralConfig):
    velocity: str = "diff"

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.velocity not in VELOCITY_MODES:
            raise ValueError(f"velocity must be one of {VELOCITY_MODES}, got {self.velocity!r}")


class LSTMPredictor(NeuralPredictor):
    """The LSTM baseline: predicts the future poses directly (module docstring)."""

    kind = "lstm"
    config_cls = LSTMConfig
    default_train: ClassVar[dict[str, Any]] = {"optimizer": "adam", "lr": 1e-3, "weight_decay": 1e-5}
    presets: ClassVar[dict[str, dict[str, Any]]] = {
        "paper": {**PAPER_INPUTS, "train": {**PAPER_TRAINING, "optimizer": "adam"}},
    }

    def build_module(self) -> nn.Module:
        c = self.cfg
        return LSTMNet(
            c.n_features,
            c.context_dim,
            c.horizon,
            c.dt,
            c.hidden,
            c.layers,
            c.mlp,
            c.context_mode,
            c.frame,
            c.standardize,
            c.velocity,
        )
