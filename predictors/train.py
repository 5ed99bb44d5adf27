"""One training loop for every learned predictor (`fit_module`), with its configuration (`TrainConfig`).

Loss: weighted L1, the mean over samples and loss steps of sum_d lambda_d |p_hat_d - p_d| over
d = (x, y, theta, v) with lambda = (1, 1, 4, 0) by default: the paper's lambda read as per-dimension
weights. The authors' code computes mean L1 over (x, y) jointly + 4 x mean L1 over theta, which is
lambda = (0.5, 0.5, 4, 0) here (an effective 1 : 1 : 8 of x : y : theta); the "paper" presets use that.
theta is continuous (never wrapped) in the data and in the predictions, so its error is a plain difference.

Curriculum (increasing horizon, the paper's Equation 5): at epoch e (0-based) the loss covers the first
h = clip(floor(e n / R), 1, n) steps of n = 60, with R = round(`CURRICULUM_SHARE` x epochs) (at most
epochs - 1, and all n steps if R is 0): the paper's
schedule, one step every 2 epochs and the full horizon from epoch 120 of its 350, stretched or squeezed to
the run's epoch count, so that every run trains on the full horizon for its last two thirds (at 350 epochs
it is exactly h = clip(e // 2, 1, n)). `curriculum_every` = k fixes the literal one step every k epochs
instead, which never reaches the full horizon in fewer than k n epochs. Validation always uses the full
horizon, so validation losses compare across epochs.

Noise (paper): Gaussian sigma = `noise_std` (0.01) on x, y, theta, v of every history step of every
training batch, drawn afresh from the run's seeded `torch.Generator`. The model starts its prediction from
the noisy last pose, as at test time. Validation is clean unless `val_noise` (then one fixed draw per run,
the same at every epoch). `offset_shift` (m, default 0) augments the data: each training window's offset
from the centerline (the history feature "d") moves by one normal draw of that std, the same at every step
of the window, as if the car drove the same manoeuvre that far to the side (in the last-pose frame, its
x, y and theta do not change); it keeps a network from telling the recorded lines apart by their offsets.

Reproducibility: `seed` seeds the weight initialisation (the predictors draw it from the global RNG under
`torch.random.fork_rng`, leaving the caller's RNG untouched) and the run's `torch.Generator`, which draws
the batch order and the noise. `num_threads` is set for the run and restored after it; the default 1 is the
robust choice for these small models (measurements: docs/performance.md), and results depend on the thread
count (the reductions split differently), so a load-dependent choice would break reproducibility. The same
seed, data, config and `num_threads` give bit-identical weights on the same machine.

Denormals: training flushes subnormal floats to zero (`torch.set_flush_denormal(True)`, set for the run and
reset to torch's default afterwards). Saturated LSTM gates on raw world-frame inputs (the "paper" presets)
make subnormal gradients, which the CPU computes 10-100x slower: flushing makes those presets train 2.5x
faster (docs/performance.md); it changes no number above 1.2e-38.

One iteration is `noisy_history` (a gather with `index_select`) and `train_step` (forward, `weighted_l1`
with a hand-written backward, backward, optimiser step); `benchmarks.perf_predictors` times exactly these.

Checkpoints (with `checkpoint_dir`): `last.pt` after every epoch (weights, optimiser state, generator state,
epoch, log, best loss and a fingerprint of the model config, training config and data) and `best.pt`
(weights of the best epoch), both written atomically (temp file + os.replace) and read with
`torch.load(weights_only=True)`; `train_config.json` records the run. A run interrupted at any point
resumes from the last completed epoch and ends bit-identical to an uninterrupted one. `epochs` is not part
of the fingerprint, so a finished run can be extended (with "cosine" the schedule then stretches).
`resume=False` starts over without destroying an earlier run: its files (`last.pt`, `best.pt`,
`train_config.json`) are moved to `<checkpoint_dir>/previous-<n>/` (the first free n) with an
`EarlierRunMovedWarning` naming that folder. A damaged checkpoint raises `CheckpointFileError` naming it.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import os
import time
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn
from tqdm.auto import tqdm

from f1race_env.layout import HISTORY_FEATURES
from f1race_env.storage import atomic_write, atomic_write_text
from f1race_env.validation import check_int
from predictors.base import POSE_DIM, CheckpointFileError, Samples, TrainLog
from predictors.tensor_ops import tiled

#: Position of the offset from the centerline d among the history features (`offset_shift` moves it).
OFFSET_FEATURE = HISTORY_FEATURES.index("d")
OPTIMIZERS = ("adam", "sgd")
SCHEDULES = ("constant", "cosine")
KEEP = ("best", "last")
#: Share of the epochs over which the curriculum grows the loss horizon to its full length: the paper's 120 of 350.
CURRICULUM_SHARE = 120 / 350
LAST_FILE, BEST_FILE, RUN_FILE = "last.pt", "best.pt", "train_config.json"
_EVAL_BATCH = 8192
_CHECKPOINT_KEYS = ("model", "optimizer", "generator", "epoch", "log", "best_loss", "fingerprint")


@dataclass
class TrainConfig:
    """Training settings (module docstring). The paper: SGD lr 1e-3 momentum 0.8 wd 1e-5 (PCMP), Adam lr 1e-3
    wd 1e-5 (LSTM), batch 512, 350 epochs, last checkpoint kept."""

    epochs: int = 100
    batch_size: int = 512
    optimizer: str = "adam"
    lr: float = 1e-3
    momentum: float = 0.8
    weight_decay: float = 1e-5
    lr_schedule: str = "constant"
    loss_weights: tuple[float, float, float, float] = (1.0, 1.0, 4.0, 0.0)
    noise_std: float = 0.01
    offset_shift: float = 0.0
    val_noise: bool = False
    curriculum: bool = False
    curriculum_every: int | None = None
    grad_clip: float | None = None
    keep: str = "best"
    seed: int = 0
    num_threads: int | None = 1

    def __post_init__(self) -> None:
        self.loss_weights = tuple(float(w) for w in self.loss_weights)
        for name in ("epochs", "batch_size"):
            setattr(self, name, check_int(name, getattr(self, name), 0 if name == "epochs" else 1))
        self.curriculum_every = check_int("curriculum_every", self.curriculum_every, 1, allow_none=True)
        if self.batch_size < 2:
            raise ValueError(f"batch_size must be >= 2 (BatchNorm), got {self.batch_size!r}")
        if self.optimizer not in OPTIMIZERS:
            raise ValueError(f"optimizer must be one of {OPTIMIZERS}, got {self.optimizer!r}")
        if self.lr_schedule not in SCHEDULES:
            raise ValueError(f"lr_schedule must be one of {SCHEDULES}, got {self.lr_schedule!r}")
        if self.keep not in KEEP:
            raise ValueError(f"keep must be one of {KEEP}, got {self.keep!r}")
        if (
            len(self.loss_weights) != POSE_DIM
            or any(w < 0 or not math.isfinite(w) for w in self.loss_weights)
            or not any(self.loss_weights)
        ):
            raise ValueError(
                f"loss_weights must be {POSE_DIM} finite weights >= 0, not all 0, got {self.loss_weights!r}"
            )
        for name in ("lr", "noise_std", "offset_shift", "weight_decay", "momentum"):
            value = getattr(self, name)
            if not (value >= 0 and math.isfinite(value)) or (name == "lr" and value == 0):
                raise ValueError(f"{name} must be finite and {'> 0' if name == 'lr' else '>= 0'}, got {value!r}")
        if self.grad_clip is not None and not self.grad_clip > 0:
            raise ValueError(f"grad_clip must be > 0 or None, got {self.grad_clip!r}")
        self.num_threads = check_int("num_threads", self.num_threads, 1, allow_none=True)

    def horizon_at(self, epoch: int, horizon: int) -> int:
        """Loss horizon of a (0-based) epoch."""
        if not self.curriculum:
            return horizon
        if self.curriculum_every is not None:
            return int(min(max(epoch // self.curriculum_every, 1), horizon))
        ramp = min(round(CURRICULUM_SHARE * self.epochs), self.epochs - 1)  # a 1-epoch run trains on it all
        if ramp <= 0:
            return horizon
        return int(min(max(epoch * horizon // ramp, 1), horizon))

    def lr_at(self, epoch: int) -> float:
        if self.lr_schedule == "cosine":
            return self.lr * 0.5 * (1.0 + math.cos(math.pi * epoch / max(self.epochs, 1)))
        return self.lr


class EarlierRunMovedWarning(UserWarning):
    """`fit(..., resume=False)` found an earlier run in `checkpoint_dir` and moved it to `previous-<n>/`."""


def load_torch_file(path: str | Path, what: str) -> dict:
    """`torch.load(path, weights_only=True)` of a dict, with `CheckpointFileError` naming the file (and `what`
    it should be) for an empty, truncated or foreign file (including a pickle that is not plain weights)."""
    try:
        payload = torch.load(path, weights_only=True, map_location="cpu")
    except FileNotFoundError:
        raise
    except Exception as err:  # noqa: BLE001 - RuntimeError, EOFError, OSError, UnpicklingError, ...
        first = str(err).strip().splitlines()[0] if str(err).strip() else ""
        reason = f"{err.__class__.__name__}: {first}" if first else err.__class__.__name__
        raise CheckpointFileError(
            f"cannot read {what} {path} ({reason}): an empty, truncated or foreign file "
            "(it is read with torch.load(weights_only=True))"
        ) from err
    if not isinstance(payload, dict):
        raise CheckpointFileError(f"{path} holds a {type(payload).__name__}, expected the dict of {what}")
    return payload


def move_run_aside(folder: Path) -> Path | None:
    """Move the run files of `folder` (last.pt, best.pt, train_config.json) into `folder/previous-<n>/`, the
    first free n; returns that folder, or None if there was no run."""
    files = [folder / name for name in (LAST_FILE, BEST_FILE, RUN_FILE) if (folder / name).exists()]
    if not files:
        return None
    n = 1
    while (folder / f"previous-{n}").exists():
        n += 1
    target = folder / f"previous-{n}"
    target.mkdir()
    for file in files:
        os.replace(file, target / file.name)
    return target


def atomic_torch_save(obj, path: str | Path) -> None:
    """torch.save written atomically (temp file + rename: never half a checkpoint)."""
    atomic_write(path, lambda fh: torch.save(obj, fh))


def weighted_l1(pred: Tensor, target: Tensor, weights: Tensor) -> Tensor:
    """Mean over samples and steps of sum_d w_d |pred_d - target_d|; pred, target (B, h, 4)."""
    return _WeightedL1.apply(pred, target, weights)


class _WeightedL1(torch.autograd.Function):
    """`weighted_l1` with a hand-written backward, sign(pred - target) * w * grad / (B h): one pass instead
    of autograd's chain through sum, mul, abs and sub (the same numbers, bit for bit)."""

    @staticmethod
    def forward(ctx, pred, target, weights):
        diff = pred - target
        weights = tiled(weights, diff)  # (h, 4): a broadcast (4,) vector is slow on CPU
        ctx.save_for_backward(diff, weights)
        return diff.abs().mul_(weights).sum() / (pred.shape[0] * pred.shape[1])

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad):
        diff, weights = ctx.saved_tensors
        g_pred = diff.sgn().mul_(weights * (grad / (diff.shape[0] * diff.shape[1])))
        return g_pred, (-g_pred if ctx.needs_input_grad[1] else None), None


def data_fingerprint(*samples: Samples | None) -> str:
    """sha256 over the arrays (and shapes) of the given sample sets."""
    digest = hashlib.sha256()
    for s in samples:
        if s is None:
            digest.update(b"none")
            continue
        for arr in (s.history, s.context, s.future):
            digest.update(str(arr.shape).encode())
            digest.update(np.ascontiguousarray(arr).tobytes())
    return digest.hexdigest()


def make_optimizer(params, cfg: TrainConfig) -> torch.optim.Optimizer:
    """The configured optimiser; the fused CPU kernels (one call for all parameters) where torch has them."""
    if cfg.optimizer == "sgd":
        return torch.optim.SGD(params, lr=cfg.lr, momentum=cfg.momentum, weight_decay=cfg.weight_decay, fused=True)
    return torch.optim.Adam(params, lr=cfg.lr, weight_decay=cfg.weight_decay, fused=True)


def noisy_history(
    history: Tensor, index: Tensor, noise_std: float, generator: torch.Generator, offset_shift: float = 0.0
) -> Tensor:
    """The training batch `history[index]` (a copy) with Gaussian noise of `noise_std` on x, y, theta, v of every
    step, and with `offset_shift` a per-window shift of the offset d (module docstring), drawn from `generator`."""
    batch = history.index_select(0, index)  # faster than advanced indexing on CPU (docs/performance.md)
    if noise_std > 0:
        noise = torch.randn(batch.shape[:2] + (POSE_DIM,), generator=generator)
        batch[..., :POSE_DIM] += noise.mul_(noise_std)
    if offset_shift > 0:
        if batch.shape[-1] <= OFFSET_FEATURE:
            raise ValueError(
                f"offset_shift needs the offset d as history feature {OFFSET_FEATURE} of {HISTORY_FEATURES}"
            )
        batch[..., OFFSET_FEATURE] += offset_shift * torch.randn(batch.shape[:1] + (1,), generator=generator)
    return batch


def train_step(
    module: nn.Module,
    optimizer: torch.optim.Optimizer,
    history: Tensor,
    context: Tensor,
    future: Tensor,
    weights: Tensor,
    grad_clip: float | None = None,
) -> Tensor:
    """One optimiser step on a batch: forward, weighted L1 over the first `future.shape[1]` steps, backward,
    optional gradient clipping, step. Returns the (detached) loss."""
    pred = module(history, context)
    if pred.shape[1] != future.shape[1]:  # curriculum: a shorter loss horizon (no slice at the full one)
        pred = pred[:, : future.shape[1]]
    loss = weighted_l1(pred, future, weights)
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    if grad_clip is not None:
        torch.nn.utils.clip_grad_norm_(module.parameters(), grad_clip, foreach=True)
    optimizer.step()
    return loss.detach()


@torch.no_grad()
def evaluate(module: nn.Module, samples: Samples, weights: Tensor, horizon: int, noise: Tensor | None = None) -> float:
    """Weighted L1 of `module` (eval mode) on `samples` at `horizon` steps; optional history noise (N, l, 4)."""
    module.eval()
    total = 0.0
    n = len(samples)
    for start in range(0, n, _EVAL_BATCH):
        sl = slice(start, start + _EVAL_BATCH)
        history = torch.from_numpy(samples.history[sl])
        if noise is not None:
            history = history.clone()
            history[..., :POSE_DIM] += noise[sl]
        pred = module(history, torch.from_numpy(samples.context[sl]))
        target = torch.from_numpy(samples.future[sl, :horizon])
        total += float(weighted_l1(pred[:, :horizon], target, weights)) * history.shape[0]
    return total / n


def fit_module(
    module: nn.Module,
    train: Samples,
    val: Samples | None,
    cfg: TrainConfig,
    *,
    model_config: dict[str, Any] | None = None,
    name: str = "model",
    checkpoint_dir: str | Path | None = None,
    resume: bool = True,
    progress: bool = True,
    callback: Callable[[int, TrainLog], None] | None = None,
) -> TrainLog:
    """Train `module` in place and return its log (module docstring for loss, noise, curriculum, resume).

    `module(history (B, l, F), context (B, C)) -> poses (B, >= h, 4)` in the world frame, already
    initialised (and its normalisation fitted). `model_config` goes into the checkpoint fingerprint.
    `callback(epoch, log)` runs after each epoch's checkpoint is written (raise to stop, e.g. in tests).
    At the end the module holds the best-validation weights (`keep="best"`, needs `val`) or the last ones.
    """
    if train.future is None or len(train) < 2:
        raise ValueError("training needs at least 2 samples with a future")
    horizon = int(getattr(module, "horizon", train.future.shape[1]))
    if train.future.shape[1] < horizon or (val is not None and val.future.shape[1] < horizon):
        raise ValueError(f"samples must hold at least the model's horizon of {horizon} future steps")
    if val is not None and len(val) == 0:
        val = None
    with training_cpu(cfg.num_threads):
        return _run(
            module, train, val, cfg, horizon, model_config or {}, name, checkpoint_dir, resume, progress, callback
        )


@contextmanager
def training_cpu(num_threads: int | None) -> Iterator[None]:
    """The CPU settings of a training run (module docstring): `num_threads` torch threads (None: unchanged)
    and subnormals flushed to zero; on exit the thread count is restored and flushing reset to torch's default
    (torch has no getter for it)."""
    previous_threads = torch.get_num_threads()
    if num_threads is not None:
        torch.set_num_threads(num_threads)
    torch.set_flush_denormal(True)
    try:
        yield
    finally:
        torch.set_flush_denormal(False)
        torch.set_num_threads(previous_threads)


def _run(module, train, val, cfg, horizon, model_config, name, checkpoint_dir, resume, progress, callback):
    weights = torch.tensor(cfg.loss_weights, dtype=torch.float32)
    run_cfg = {k: v for k, v in asdict(cfg).items() if k != "epochs"}
    fingerprint = hashlib.sha256(
        json.dumps(
            {"model": model_config, "train": run_cfg, "horizon": horizon, "data": data_fingerprint(train, val)},
            sort_keys=True,
            default=str,
        ).encode()
    ).hexdigest()
    generator = torch.Generator().manual_seed(cfg.seed)
    optimizer = make_optimizer(module.parameters(), cfg)
    log = TrainLog()
    best_loss, best_state, start = math.inf, None, 0
    folder = Path(checkpoint_dir) if checkpoint_dir is not None else None
    if folder is not None:
        folder.mkdir(parents=True, exist_ok=True)
        last_file = folder / LAST_FILE
        if not resume:
            moved = move_run_aside(folder)
            if moved is not None:
                warnings.warn(
                    f"resume=False: the earlier run in {folder} was moved to {moved} (delete it if it is not needed)",
                    EarlierRunMovedWarning,
                    stacklevel=4,
                )
        elif last_file.is_file():
            state = load_torch_file(last_file, "training checkpoint")
            missing = sorted(set(_CHECKPOINT_KEYS) - set(state))
            if missing:
                raise CheckpointFileError(
                    f"{last_file} is not a training checkpoint of predictors.train (missing "
                    f"{missing}); pass resume=False to start over (it is moved aside)"
                )
            if state.get("fingerprint") != fingerprint:
                raise ValueError(
                    f"{last_file} was written by a run with another model config, training config "
                    f"or data; pass resume=False to start over (the earlier run is moved to "
                    f"{folder / 'previous-<n>'}) or use another checkpoint_dir"
                )
            module.load_state_dict(state["model"])
            optimizer.load_state_dict(state["optimizer"])
            generator.set_state(state["generator"])
            log = TrainLog.from_dict(state["log"])
            best_loss, start = float(state["best_loss"]), int(state["epoch"]) + 1
            if (folder / BEST_FILE).is_file():
                best = load_torch_file(folder / BEST_FILE, "best-epoch checkpoint")
                if not isinstance(best.get("model"), dict):
                    raise CheckpointFileError(
                        f"{folder / BEST_FILE} holds no 'model' weights; pass resume=False "
                        "to start over (the run is moved aside)"
                    )
                best_state = best["model"]
        atomic_write_text(
            folder / RUN_FILE,
            json.dumps(
                {"name": name, "model": model_config, "train": asdict(cfg), "fingerprint": fingerprint},
                indent=2,
                default=str,
            ),
        )
    val_noise = None
    if val is not None and cfg.val_noise and cfg.noise_std > 0:
        g = torch.Generator().manual_seed(cfg.seed + 1)
        val_noise = cfg.noise_std * torch.randn(val.history.shape[:2] + (POSE_DIM,), generator=g)

    history, context = torch.from_numpy(train.history), torch.from_numpy(train.context)
    future = torch.from_numpy(np.ascontiguousarray(train.future[:, :horizon]))
    n, bs = len(train), cfg.batch_size
    bar = tqdm(
        range(start, cfg.epochs),
        desc=f"train {name}",
        unit="epoch",
        disable=not progress,
        initial=start,
        total=cfg.epochs,
        leave=False,
    )
    for epoch in bar:
        t0 = time.perf_counter()
        h = cfg.horizon_at(epoch, horizon)
        lr = cfg.lr_at(epoch)
        for group in optimizer.param_groups:
            group["lr"] = lr
        module.train()
        order = torch.randperm(n, generator=generator)
        total, count = 0.0, 0
        for begin in range(0, n, bs):
            idx = order[begin : begin + bs]
            if len(idx) < 2:  # BatchNorm cannot train on a single sample
                continue
            hist = noisy_history(history, idx, cfg.noise_std, generator, cfg.offset_shift)
            target = future.index_select(0, idx)[:, :h]
            loss = train_step(module, optimizer, hist, context.index_select(0, idx), target, weights, cfg.grad_clip)
            total += loss.item() * len(idx)
            count += len(idx)
        train_loss = total / max(count, 1)
        val_loss = evaluate(module, val, weights, horizon, val_noise) if val is not None else math.nan
        log.append(epoch, train_loss, val_loss, h, lr, time.perf_counter() - t0)
        if not math.isfinite(train_loss):
            raise FloatingPointError(
                f"training loss became {train_loss} at epoch {epoch} (lr {lr}); lower the "
                f"learning rate or set grad_clip"
            )
        improved = val is not None and val_loss < best_loss
        if improved:
            best_loss = val_loss
            best_state = copy.deepcopy(module.state_dict())
        if folder is not None:
            if improved:
                atomic_torch_save({"model": best_state, "epoch": epoch, "val_loss": val_loss}, folder / BEST_FILE)
            atomic_torch_save(
                {
                    "model": module.state_dict(),
                    "optimizer": optimizer.state_dict(),
                    "generator": generator.get_state(),
                    "epoch": epoch,
                    "log": log.to_dict(),
                    "best_loss": best_loss,
                    "fingerprint": fingerprint,
                },
                folder / LAST_FILE,
            )
        bar.set_postfix(h=h, train=f"{train_loss:.4f}", val=f"{val_loss:.4f}")
        if callback is not None:
            callback(epoch, log)
    bar.close()
    if cfg.keep == "best" and best_state is not None:
        module.load_state_dict(best_state)
    module.eval()
    return log
