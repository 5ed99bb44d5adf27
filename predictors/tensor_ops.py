"""Small tensor helpers that keep the predictors fast on a CPU, with the same numbers as the plain torch calls.

The networks are small (a few thousand parameters) and the tensors modest (a batch of 512 x 60 steps), so
torch's CPU kernels, not arithmetic, set the speed (the measurements: docs/performance.md):

- `stack_last` writes the components into an empty (..., 4) tensor instead of `torch.stack(..., dim=-1)`.
- `tiled` repeats a short vector (e.g. the (4,) loss weights) to a contiguous block, so that an elementwise
  op does not run an unvectorised inner loop over the broadcast last dimension.
- `torch_threads` runs a block on a given number of torch threads (the harness trains on one: parallel
  regions cost more than they gain at these sizes and stall when another process holds a core).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Sequence

import torch
from torch import Tensor

#: Below this many elements per operand, the plain torch calls win (fewer ops: per-op overhead dominates).
SMALL = 4096


def stack_last(tensors: Sequence[Tensor]) -> Tensor:
    """`torch.stack(tensors, dim=-1)` (tensors of one shape), written one component at a time when they are large."""
    first = tensors[0]
    if first.numel() < SMALL:
        return torch.stack(tensors, dim=-1)
    out = first.new_empty(first.shape + (len(tensors),))
    for k, t in enumerate(tensors):
        out[..., k] = t
    return out


def tiled(v: Tensor, like: Tensor) -> Tensor:
    """`v` broadcast to the shape of one sample of `like` (its dims after the first) as a contiguous tensor, to
    combine with `like` elementwise; `v` itself when `like` is small."""
    if like.numel() < SMALL:
        return v
    return v.expand(like.shape[1:]).contiguous()


@contextlib.contextmanager
def torch_threads(n: int | None) -> Iterator[None]:
    """Run the block with `n` torch threads (None: leave the setting alone) and restore the setting after."""
    previous = torch.get_num_threads()
    if n is None or n == previous:
        yield
        return
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(previous)
