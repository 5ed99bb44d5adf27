"""The pieces every learned predictor shares: frames, input encoder, MLP head, the `NeuralConfig` options and
the `NeuralPredictor` wrapper (fit / predict / save / load around a torch module).

Inputs, internally (world frame at the interface either way):
- ``frame="last_pose"`` (default): the history's x, y, theta are expressed in the frame of the last
  observed pose (translate to its position, rotate by minus its heading), so that the network sees the
  same numbers for the same manoeuvre anywhere on any track; v and the extra features are unchanged.
  ``frame="world"``: world coordinates as they come (the paper).
- ``standardize=True`` (default): every input feature and context entry is shifted and scaled by its mean
  and standard deviation over the training set (stored as buffers, saved with the weights); ``False`` feeds
  the raw values (the paper).
- ``context_mode``: the context is concatenated to every LSTM input step (``"input"``, as in the paper's
  Figure 1) or to the final hidden states (``"head"``), or not used (``"none"``).
- ``drop_inputs``: inputs the network does not see (`DROPPABLE_INPUTS`: a history feature by name, the
  context's ``"curvature"`` look-aheads, its Frenet ``"s"``; default `DEFAULT_DROPPED_INPUTS`, the offset d;
  ``()`` for all). A dropped input is standardised with an infinite scale, so it reaches the network as 0
  whatever its value, in training and in `predict` alike (the network's shape does not change); it needs
  ``standardize``. The harness's feature ablations use it; the "paper" presets see every input.

`predict` does not run the torch module: numba kernels evaluate it (`predictors.inference`; each network's
`forward_numpy`), 10-20 times faster than torch at the small batches of live prediction. They give the
module's numbers to float32 rounding, and every sample's prediction bit for bit whatever the batch it is in
and the thread settings. The module's forward pass calls the LSTM op directly (`HistoryEncoder.final_hidden`)
and, in eval mode, the MLP's functional ops (`run_mlp`): the same numbers as the modules, without their
Python overhead. Training: `predictors.train`.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch
from torch import Tensor, nn
from torch.nn import functional as F

from f1race_env.layout import HISTORY_FEATURES, PREDICTION_CURVATURE_DISTANCES
from f1race_env.validation import check_int
from predictors.base import (
    DT,
    HISTORY_LEN,
    HORIZON,
    POSE_DIM,
    BasePredictor,
    CheckpointFileError,
    Samples,
    TrainLog,
    config_from_kwargs,
)
from predictors.inference import KernelArrays
from predictors.tensor_ops import tiled

FRAMES = ("last_pose", "world")
CONTEXT_MODES = ("input", "head", "none")
#: What `drop_inputs` can remove: the history features, the context's curvature look-aheads, its Frenet s.
DROPPABLE_INPUTS = (*HISTORY_FEATURES, "curvature", "s")
STD_FLOOR = 1e-3  # smallest scale used when standardising (a constant feature must not divide by zero)

#: The paper's inputs (world frame, raw values, context at every LSTM step), shared by the "paper" presets.
PAPER_INPUTS: dict[str, Any] = {"frame": "world", "standardize": False, "context_mode": "input", "drop_inputs": ()}
#: Inputs the project's learned defaults do not see: the offset d from the centerline. It lets a network tell
#: the recorded lines apart (constant per center / left / right line), and hiding it made PCMP and the LSTM
#: better on the held-out race line at no cost in distribution (the harness's feature ablations, quick
#: profile at commit b2f2d43: PCMP 0.0555 -> 0.0521 m race-line ADE, 0.0362 -> 0.0358 in distribution).
DEFAULT_DROPPED_INPUTS: tuple[str, ...] = ("d",)
#: The paper's training schedule, shared by the "paper" presets (each adds its optimizer).
PAPER_TRAINING: dict[str, Any] = {
    "lr": 1e-3,
    "weight_decay": 1e-5,
    "epochs": 350,
    "keep": "last",
    "loss_weights": (0.5, 0.5, 4.0, 0.0),
    "val_noise": True,
}


# ---------------------------------------------------------------------------------------------------------
# Frames
# ---------------------------------------------------------------------------------------------------------


def to_pose_frame(history: Tensor, origin: Tensor) -> Tensor:
    """History (B, l, F) with x, y, theta relative to `origin` poses (B, >= 3); other features unchanged."""
    x0, y0, theta0 = origin[:, :3].unsqueeze(2).unbind(1)  # (B, 1) each
    c, s = torch.cos(theta0), torch.sin(theta0)
    x, y, theta = history[..., :3].unbind(-1)
    dx, dy = x - x0, y - y0
    local = history.clone()  # written in place: faster than stacking the columns
    local[..., 0] = c * dx + s * dy
    local[..., 1] = c * dy - s * dx
    local[..., 2] = theta - theta0
    return local


def from_pose_frame(xy_theta: Tensor, origin: Tensor) -> Tensor:
    """(B, n, 3) x, y, theta in the frame of `origin` (B, >= 3) -> world frame."""
    c, s = torch.cos(origin[:, 2:3]), torch.sin(origin[:, 2:3])
    x, y = xy_theta[..., 0], xy_theta[..., 1]
    return torch.stack(
        [origin[:, 0:1] + c * x - s * y, origin[:, 1:2] + s * x + c * y, origin[:, 2:3] + xy_theta[..., 2]], dim=-1
    )


# ---------------------------------------------------------------------------------------------------------
# Modules
# ---------------------------------------------------------------------------------------------------------


def make_mlp(in_dim: int, widths: tuple[int, ...], out_dim: int) -> nn.Sequential:
    """Linear -> BatchNorm -> ELU for each width, then a linear output layer (apply it with `run_mlp`)."""
    layers: list[nn.Module] = []
    for width in widths:
        layers += [nn.Linear(in_dim, width), nn.BatchNorm1d(width), nn.ELU()]
        in_dim = width
    layers.append(nn.Linear(in_dim, out_dim))
    return nn.Sequential(*layers)


def run_mlp(head: nn.Sequential, x: Tensor) -> Tensor:
    """`head(x)` for a `make_mlp` stack. In eval mode the layers' functional ops are called directly: the same
    numbers, without the per-module Python overhead that is most of the MLP's time at small batches."""
    if head.training:
        return head(x)
    for layer in head:
        if isinstance(layer, nn.Linear):
            x = F.linear(x, layer.weight, layer.bias)
        elif isinstance(layer, nn.BatchNorm1d):  # normalised with the running statistics
            x = F.batch_norm(x, layer.running_mean, layer.running_var, layer.weight, layer.bias, False, 0.0, layer.eps)
        else:
            x = layer(x)
    return x


class HistoryEncoder(nn.Module):
    """History (B, l, F) and context (B, C), world frame -> features (B, layers * hidden [+ C for "head"])."""

    def __init__(
        self,
        n_features: int,
        context_dim: int,
        hidden: int = 16,
        layers: int = 2,
        context_mode: str = "input",
        frame: str = "last_pose",
        standardize: bool = True,
    ):
        super().__init__()
        self.n_features, self.context_dim = int(n_features), int(context_dim)
        self.context_mode, self.frame, self.standardize = context_mode, frame, bool(standardize)
        use_context = context_mode != "none" and self.context_dim > 0
        in_dim = self.n_features + (self.context_dim if use_context and context_mode == "input" else 0)
        self.lstm = nn.LSTM(in_dim, hidden, layers, batch_first=True)
        self.out_dim = layers * hidden + (self.context_dim if use_context and context_mode == "head" else 0)
        self._use_context = use_context
        self._lstm_weights: list[Tensor] | None = None
        self.register_buffer("feature_mean", torch.zeros(self.n_features))
        self.register_buffer("feature_std", torch.ones(self.n_features))
        self.register_buffer("context_mean", torch.zeros(self.context_dim))
        self.register_buffer("context_std", torch.ones(self.context_dim))

    def inputs(self, history: Tensor, context: Tensor) -> tuple[Tensor, Tensor]:
        """The normalised history and context the network sees."""
        h = to_pose_frame(history, history[:, -1]) if self.frame == "last_pose" else history
        if self.standardize:  # statistics tiled over the steps: a broadcast (F,) vector is slow on CPU
            h = (h - tiled(self.feature_mean, h)) / tiled(self.feature_std, h)
            context = (context - self.context_mean) / self.context_std
        return h, context

    @torch.no_grad()
    def fit_normalizer(self, history: Tensor, context: Tensor) -> None:
        """Set the standardisation buffers from training inputs (no-op without `standardize`)."""
        if not self.standardize:
            return
        h = to_pose_frame(history, history[:, -1]) if self.frame == "last_pose" else history
        flat = h.reshape(-1, h.shape[-1]).double()
        self.feature_mean.copy_(flat.mean(0))
        self.feature_std.copy_(flat.std(0).clamp_min(STD_FLOOR))
        if self.context_dim:
            self.context_mean.copy_(context.double().mean(0))
            self.context_std.copy_(context.double().std(0).nan_to_num(1.0).clamp_min(STD_FLOOR))

    @torch.no_grad()
    def drop_inputs(self, features: list[int], context: list[int]) -> None:
        """Hide the history features and context entries at these positions from the network: an infinite
        scale standardises them to 0 (after `fit_normalizer`, which would overwrite it)."""
        if not self.standardize:
            raise ValueError("dropping inputs needs standardize=True (a dropped input gets an infinite scale)")
        self.feature_mean[features], self.feature_std[features] = 0.0, math.inf
        self.context_mean[context], self.context_std[context] = 0.0, math.inf

    def forward(self, history: Tensor, context: Tensor) -> Tensor:
        h, c = self.inputs(history, context)
        if self._use_context and self.context_mode == "input":
            h = torch.cat([h, c.unsqueeze(1).expand(-1, h.shape[1], -1)], dim=-1)
        features = self.final_hidden(h)
        if self._use_context and self.context_mode == "head":
            features = torch.cat([features, c], dim=-1)
        return features

    def lstm_weights(self) -> list[Tensor]:
        """The LSTM's parameters in the order `torch.lstm` takes them (`nn.LSTM.all_weights`, flattened)."""
        return [w for layer in self.lstm.all_weights for w in layer]

    def final_hidden(self, x: Tensor) -> Tensor:
        """(B, layers * hidden): the final hidden state of every LSTM layer for inputs x (B, l, in).

        The call `nn.LSTM.forward` makes (zero initial state, the module's weights), without its Python-side
        argument checks, which take a fifth of the LSTM's time at batch 1.
        """
        lstm = self.lstm
        # The list is kept between calls: it holds the parameter objects themselves, which training,
        # `load_state_dict` and dtype conversion update in place; it is rebuilt if they were replaced.
        weights = self._lstm_weights
        if weights is None or weights[0] is not lstm.weight_ih_l0:
            weights = self._lstm_weights = self.lstm_weights()
        h0, c0 = (x.new_zeros(lstm.num_layers, x.shape[0], lstm.hidden_size) for _ in range(2))
        _, h_n, _ = torch.lstm(
            x,
            (h0, c0),
            weights,
            lstm.bias,
            lstm.num_layers,
            lstm.dropout,
            lstm.training,
            lstm.bidirectional,
            lstm.batch_first,
        )
        return h_n.transpose(0, 1).reshape(x.shape[0], -1)


# ---------------------------------------------------------------------------------------------------------
# Predictor wrappers
# ---------------------------------------------------------------------------------------------------------


@dataclass
class NeuralConfig:
    """Configuration shared by the learned predictors (`predictors.neural` docstring).

    `n_features` and `context_dim` are inferred from the training data when None. `train` holds overrides
    of `predictors.train.TrainConfig` (recorded with the weights; not part of the checkpoint match).
    """

    history_len: int = HISTORY_LEN
    horizon: int = HORIZON
    dt: float = DT
    n_features: int | None = None
    context_dim: int | None = None
    hidden: int = 16
    layers: int = 2
    mlp: tuple[int, ...] = (8, 8, 8)
    context_mode: str = "input"
    frame: str = "last_pose"
    standardize: bool = True
    drop_inputs: tuple[str, ...] = DEFAULT_DROPPED_INPUTS
    train: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.mlp = tuple(int(w) for w in self.mlp)
        for name in ("history_len", "horizon", "hidden", "layers"):
            setattr(self, name, check_int(name, getattr(self, name), 1))
        if not self.dt > 0:
            raise ValueError(f"dt must be > 0, got {self.dt!r}")
        if self.n_features is not None and self.n_features < POSE_DIM:
            raise ValueError(f"n_features must be >= {POSE_DIM} (x, y, theta, v first), got {self.n_features!r}")
        if self.context_dim is not None and self.context_dim < 0:
            raise ValueError(f"context_dim must be >= 0, got {self.context_dim!r}")
        if any(w < 1 for w in self.mlp):
            raise ValueError(f"mlp widths must be >= 1, got {self.mlp!r}")
        if self.context_mode not in CONTEXT_MODES:
            raise ValueError(f"context_mode must be one of {CONTEXT_MODES}, got {self.context_mode!r}")
        if self.frame not in FRAMES:
            raise ValueError(f"frame must be one of {FRAMES}, got {self.frame!r}")
        if isinstance(self.drop_inputs, str):
            raise ValueError(f"drop_inputs must be a list of input names, got the string {self.drop_inputs!r}")
        self.drop_inputs = tuple(self.drop_inputs)
        unknown = [name for name in self.drop_inputs if name not in DROPPABLE_INPUTS]
        if unknown:
            raise ValueError(f"drop_inputs: unknown inputs {unknown}; expected names from {DROPPABLE_INPUTS}")
        if self.drop_inputs and not self.standardize:
            raise ValueError(
                f"drop_inputs {list(self.drop_inputs)} needs standardize=True (a dropped input gets an infinite "
                "scale); pass drop_inputs=() to feed every input unstandardised"
            )
        from predictors.train import TrainConfig  # validate the overrides now, not at fit time

        self.train = dict(self.train)
        config_from_kwargs(TrainConfig, "training", self.train)


class NeuralPredictor(BasePredictor):
    """A torch module behind the `Predictor` interface. Subclasses define `build_module()`,
    `default_train` (TrainConfig defaults of the kind) and `presets` (named config overrides). The module
    trains with its `forward`; `predict` runs its `forward_numpy(kernel_arrays(), history, context)` (numba
    kernels, `predictors.inference`)."""

    default_train: ClassVar[dict[str, Any]] = {}
    presets: ClassVar[dict[str, dict[str, Any]]] = {}
    #: Config keys that do not change the weights' meaning: ignored when matching a checkpoint.
    runtime_keys: ClassVar[tuple[str, ...]] = ("train",)

    def __init__(self, preset: str | None = None, **config) -> None:
        if preset is not None:
            if preset not in self.presets:
                raise ValueError(f"unknown {self.kind} preset {preset!r}; available: {sorted(self.presets)}")
            base = copy.deepcopy(self.presets[preset])
            config = {**base, **config, "train": {**base.get("train", {}), **config.get("train", {})}}
        super().__init__(config_from_kwargs(self.config_cls, self.kind, config))
        self.module: nn.Module | None = None
        self.log = TrainLog()
        self._kernel_arrays = KernelArrays()
        if self.cfg.n_features is not None and self.cfg.context_dim is not None:
            self.module = self._build()

    # --- module -----------------------------------------------------------------------------------
    def build_module(self) -> nn.Module:
        raise NotImplementedError

    def _build(self, seed: int | None = None) -> nn.Module:
        with torch.random.fork_rng(devices=[]):
            if seed is not None:
                torch.manual_seed(seed)
            module = self.build_module()
        return module.float().eval()

    @property
    def n_parameters(self) -> int:
        """Number of trainable parameters (0 before the feature counts are known)."""
        return 0 if self.module is None else sum(p.numel() for p in self.module.parameters())

    def train_config(self, **overrides):
        """The `TrainConfig` this predictor trains with: kind defaults < config["train"] < overrides."""
        from predictors.train import TrainConfig

        return config_from_kwargs(TrainConfig, "training", {**self.default_train, **self.cfg.train, **overrides})

    # --- learning ---------------------------------------------------------------------------------
    def fit(
        self,
        train: Samples,
        val: Samples | None = None,
        *,
        checkpoint_dir=None,
        resume: bool = True,
        progress: bool = True,
        callback=None,
        **train_overrides,
    ) -> TrainLog:
        """Train from scratch (or resume from `checkpoint_dir`) with `predictors.train.fit_module`.

        `train` and `val` are `Samples` (or objects with history / context / future arrays) with clean
        histories: the training loop adds the sensor noise itself, afresh for every batch. Keyword
        arguments override `TrainConfig` fields (epochs, lr, seed, curriculum, ...). With a
        `checkpoint_dir`, the last and best checkpoints are written there every epoch and an interrupted
        run with the same configuration and data resumes where it stopped; `resume=False` starts over and
        moves an earlier run's files to `checkpoint_dir/previous-<n>/` (with an `EarlierRunMovedWarning`).
        The predictor ends with the best (by validation loss) or last weights, as `keep` says.
        """
        from predictors.train import fit_module

        train = Samples.coerce(train)
        self._check_samples(train, "train", need_future=True)
        if val is not None:
            val = Samples.coerce(val)
            self._check_samples(val, "val", need_future=True)
        if self.cfg.n_features is None:
            self.cfg.n_features = train.n_features
        if self.cfg.context_dim is None:
            self.cfg.context_dim = train.context_dim
        cfg = self.train_config(**train_overrides)
        module = self._build(seed=cfg.seed)
        t = torch.from_numpy
        module.fit_normalizer(t(train.history), t(train.context), t(train.future[:, : self.cfg.horizon]))
        if self.cfg.drop_inputs:
            module.encoder.drop_inputs(*self.dropped_positions())
        self.module = module
        self.log = fit_module(
            module,
            train,
            val,
            cfg,
            model_config=self._match_config(),
            name=self.name,
            checkpoint_dir=checkpoint_dir,
            resume=resume,
            progress=progress,
            callback=callback,
        )
        self.module.eval()
        return self.log

    def dropped_positions(self) -> tuple[list[int], list[int]]:
        """(history feature positions, context positions) of `drop_inputs`, in the sample layout
        (`f1race_env.layout`: features x, y, theta, v, d; context = curvature look-aheads, then s)."""
        cfg, k = self.cfg, len(PREDICTION_CURVATURE_DISTANCES)
        names = set(cfg.drop_inputs)
        features = [i for i, name in enumerate(HISTORY_FEATURES) if name in names]
        context = ([*range(k)] if "curvature" in names else []) + ([k] if "s" in names else [])
        if features and cfg.n_features != len(HISTORY_FEATURES):
            raise ValueError(
                f"drop_inputs {sorted(names)} names the layout's history features {HISTORY_FEATURES}, but the "
                f"samples have {cfg.n_features} features"
            )
        if context and cfg.context_dim != k + 1:
            raise ValueError(
                f"drop_inputs {sorted(names)} names the layout's context ({k} curvatures, then s), but the "
                f"samples have a context of {cfg.context_dim}"
            )
        return features, context

    def _check_samples(self, samples: Samples, label: str, need_future: bool) -> None:
        cfg = self.cfg
        problems = []
        if samples.history_len != cfg.history_len:
            problems.append(f"history length {samples.history_len} != history_len {cfg.history_len}")
        if cfg.n_features is not None and samples.n_features != cfg.n_features:
            problems.append(f"{samples.n_features} history features != n_features {cfg.n_features}")
        if cfg.context_dim is not None and samples.context_dim != cfg.context_dim:
            problems.append(f"context size {samples.context_dim} != context_dim {cfg.context_dim}")
        if need_future and (samples.future is None or samples.future.shape[1] < cfg.horizon):
            got = None if samples.future is None else samples.future.shape[1]
            problems.append(f"future must hold >= horizon={cfg.horizon} steps, got {got}")
        if problems:
            raise ValueError(f"{label} samples do not fit this {self.kind} predictor: " + "; ".join(problems))

    def _match_config(self) -> dict[str, Any]:
        return {k: v for k, v in self.config.items() if k not in self.runtime_keys}

    # --- prediction -------------------------------------------------------------------------------
    def _require_module(self) -> nn.Module:
        if self.module is None:
            raise RuntimeError(f"this {self.kind} predictor has no weights yet: call fit() or load() first")
        return self.module

    def _eval_module(self) -> nn.Module:
        module = self._require_module()
        if module.training:
            module.eval()
        return module

    def _check_shapes(self, history: np.ndarray, context: np.ndarray) -> None:
        cfg = self.cfg
        if (
            history.shape[1] != cfg.history_len
            or history.shape[2] != cfg.n_features
            or context.shape[1] != cfg.context_dim
        ):
            raise ValueError(
                f"this {self.kind} predictor expects history (B, {cfg.history_len}, "
                f"{cfg.n_features}) and context (B, {cfg.context_dim}), got {history.shape} "
                f"and {context.shape}"
            )

    def _predict(self, history: np.ndarray, context: np.ndarray) -> np.ndarray:
        return self._outputs(history, context)[0]

    def _outputs(self, history: np.ndarray, context: np.ndarray) -> tuple[np.ndarray, ...]:
        """The module's outputs in eval mode (`forward_numpy`: numba kernels, no torch ops; module docstring)."""
        module = self._eval_module()
        self._check_shapes(history, context)
        return module.forward_numpy(self._kernel_arrays.get(module), history, context)

    # --- persistence ------------------------------------------------------------------------------
    def _save_weights(self, path: Path) -> None:
        from predictors.train import atomic_torch_save

        module = self._require_module()
        atomic_torch_save({"state_dict": module.state_dict(), "log": self.log.to_dict()}, path)

    def _load_weights(self, path: Path) -> None:
        if not path.is_file():
            raise FileNotFoundError(f"{path} is missing: the saved {self.kind} predictor has no weights")
        from predictors.train import load_torch_file

        payload = load_torch_file(path, "saved predictor weights")
        if not isinstance(payload.get("state_dict"), dict):
            raise CheckpointFileError(f"{path} holds no 'state_dict': not the weights file of a saved predictor")
        module = self._build()
        missing, unexpected = module.load_state_dict(payload["state_dict"], strict=False)
        if missing or unexpected:
            raise ValueError(
                f"weights in {path} do not fit the {self.kind} network: missing {missing}, unexpected {unexpected}"
            )
        self.module = module.eval()
        self.log = TrainLog.from_dict(payload.get("log", {}))
