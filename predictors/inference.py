"""`predict` of the learned predictors as numba kernels: the trained torch modules' numbers, one sample at a time.

Why: a prediction is some 200 small torch ops (the LSTM alone is 20 cell updates), and at the batch sizes of
live prediction (1-8 samples, once per decision of an RL agent) torch's per-op dispatch is nearly all of the
time: 0.4-0.9 ms for 3 samples against some 40 us here (figures: `benchmarks.perf_predictors`). The torch
modules stay the models that are trained; these kernels only evaluate them.

What runs: the encoder (`neural.HistoryEncoder`: frame, standardisation, context, LSTM) and the MLP head in
eval mode (`neural.make_mlp`) here (`network_outputs`), then each network's output stage in its own module
(`lstm.LSTMNet.forward_numpy`; `pcmp.PCMPNet.forward_numpy` with `bicycle.rollout_numpy`), written op for op
after the torch code, in float32 like it. `KernelArrays` holds a module's tensors copied into the kernels'
layout (weights transposed so that the inner loops run over contiguous outputs, which the compiler
vectorises) and copies them again when a tensor changes in place (training, `load_state_dict`) or the module
is replaced.

Numbers: the torch code's operations in its order, with its float32 constants, and cumulative sums
accumulated in float64 and rounded at every step, as `torch.cumsum` does on CPU. What differs: matrix
products sum over their inputs in order (torch's BLAS blocks them otherwise), batch norm in eval mode is one
scale and shift per channel, exp and tanh are Cephes' float32 approximations (below; sigmoid and exp flush
to 0 where torch's would give numbers under 1e-26) and sin, cos and tan come from the C library, where torch
has its own vectorised versions. So predictions equal the modules' to float32 rounding (a few 1e-7
relative, a few 1e-6 m on world coordinates of tens of metres; tests/test_predict_fast.py), not bit for bit.
In exchange every sample goes through the same operations whatever the batch it is in and whatever the
thread settings: its prediction is the same bit for bit, which torch's path did not give at batch 1.

Speed (one core, `benchmarks.perf --only predict_latency`): about 5.5 us a sample for the network (the
LSTM's 20 cell updates: its matrix products, then its gates) and 3.5 us for PCMP's 60-step rollout (tan,
sin and cos are C library calls, one value at a time), plus some 10 us a call: 15-40 us for 1-3 samples,
where torch took 0.3-0.9 ms. Torch's batched kernels catch up at a few hundred samples: at 4096, `predict`
takes 1.3-2x the time torch took (27-40 ms against 16-25 ms), a fraction of a second per model in the
harness's evaluations.
"""

from __future__ import annotations

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic
from torch import Tensor, nn

# float32 constants: numba types a bare float literal as float64, which would promote the float32 arithmetic
_ZERO, _HALF, _ONE, _TWO = np.float32(0.0), np.float32(0.5), np.float32(1.0), np.float32(2.0)
#: How the context enters the encoder (`HistoryEncoder.context_mode`): at every LSTM step, after it, or not at all.
CONTEXT_INPUT, CONTEXT_HEAD, CONTEXT_NONE = 0, 1, 2


# ---------------------------------------------------------------------------------------------------------
# Module tensors in kernel layout
# ---------------------------------------------------------------------------------------------------------


def _f32(t: Tensor) -> np.ndarray:
    return np.ascontiguousarray(t.detach().cpu().numpy(), dtype=np.float32)


def pack_encoder(encoder: nn.Module) -> tuple:
    """(flags (5,) int64, norm_history (2, F), norm_context (2, C), lstm (rows, 4H)) of a `HistoryEncoder`.

    flags = [last-pose frame 0 / 1, standardise 0 / 1, context code, hidden size, layers]; the norm arrays
    hold the buffers' means and standard deviations. The LSTM's layers are stacked row-wise, each as
    [W_ih^T; W_hh^T; b_ih; b_hh] (`_lstm_layer` reads them).
    """
    lstm = encoder.lstm
    if not lstm.bias or lstm.bidirectional or lstm.proj_size:
        raise ValueError("the inference kernels run unidirectional LSTMs with biases and without projections")
    if not encoder._use_context:
        mode = CONTEXT_NONE
    else:
        mode = CONTEXT_INPUT if encoder.context_mode == "input" else CONTEXT_HEAD
    flags = np.array(
        [encoder.frame == "last_pose", encoder.standardize, mode, lstm.hidden_size, lstm.num_layers], dtype=np.int64
    )
    norm_h = np.stack([_f32(encoder.feature_mean), _f32(encoder.feature_std)])
    norm_c = np.stack([_f32(encoder.context_mean), _f32(encoder.context_std)])
    blocks = []
    for w_ih, w_hh, b_ih, b_hh in lstm.all_weights:
        blocks += [_f32(w_ih).T, _f32(w_hh).T, _f32(b_ih)[None], _f32(b_hh)[None]]
    return flags, norm_h, norm_c, np.ascontiguousarray(np.concatenate(blocks))


def pack_mlp(head: nn.Sequential) -> tuple[np.ndarray, ...]:
    """One (in + 3, out) array per linear layer of a `make_mlp` stack: [W^T; b; scale; shift], where scale and
    shift are the following batch norm in eval mode (scale = weight / sqrt(running var + eps), shift = bias -
    running mean * scale; the output layer, which has none, gets 1 and 0)."""
    layers = list(head)
    packed = []
    for k, layer in enumerate(layers):
        if not isinstance(layer, nn.Linear):
            continue
        w, b = _f32(layer.weight), _f32(layer.bias)
        bn = layers[k + 1] if k + 1 < len(layers) and isinstance(layers[k + 1], nn.BatchNorm1d) else None
        if bn is None:
            scale, shift = np.ones_like(b), np.zeros_like(b)
        else:
            invstd = _ONE / np.sqrt(_f32(bn.running_var) + np.float32(bn.eps))
            scale = invstd * _f32(bn.weight)
            shift = _f32(bn.bias) - _f32(bn.running_mean) * scale
        packed.append(np.ascontiguousarray(np.concatenate([w.T, b[None], scale[None], shift[None]])))
    return tuple(packed)


class KernelArrays:
    """`module.kernel_arrays()` (the module's tensors as the kernels' numpy arrays), made again when the module
    is another one or one of its parameters or buffers was changed in place (training, `load_state_dict`:
    torch's per-tensor version counter). Tensors *replaced* by new objects (assigning a new `nn.Parameter`) are
    not seen; make the predictor's module again instead."""

    def __init__(self) -> None:
        self._module: nn.Module | None = None
        self._tensors: list[Tensor] = []
        self._versions: list[int] = []
        self._arrays: tuple = ()

    def get(self, module: nn.Module) -> tuple:
        if module is not self._module or [t._version for t in self._tensors] != self._versions:
            self._tensors = [*module.parameters(), *module.buffers()]
            self._versions = [t._version for t in self._tensors]
            self._arrays = module.kernel_arrays()
            self._module = module
        return self._arrays


# ---------------------------------------------------------------------------------------------------------
# Per-sample kernels (float32)
# ---------------------------------------------------------------------------------------------------------


# exp, sigmoid and tanh in plain float32 arithmetic (Cephes' expf and tanhf): no call into the C library, so
# that the compiler vectorises the loops over an LSTM's gates (the C library's expf and tanhf, one value at a
# time, were three quarters of the kernels' time). Accuracy: within 1 ulp (exp, tanh) and 2.5 ulp (sigmoid) of
# the exact values (tests/test_predict_fast.py), close to torch's own vectorised versions.
_LOG2E, _LN2_HI, _LN2_LO = np.float32(1.44269504088896341), np.float32(0.693359375), np.float32(-2.12194440e-4)
_EXP_POLY = tuple(
    np.float32(c) for c in (1.9875691500e-4, 1.3981999507e-3, 8.3334519073e-3, 4.1665795894e-2, 1.6666665459e-1, 0.5)
)
_TANH_POLY = tuple(np.float32(c) for c in (-5.70498872745e-3, 2.06390887954e-2, -5.37397155531e-2, 1.33314422036e-1))
_TANH_C1 = np.float32(-3.33332819422e-1)
# x is clamped to [-88, 89] before the reduction, so that n <= 128 (n = 128 gives the bits of inf)
_EXP_MIN, _EXP_MAX, _EXP_FLUSH = np.float32(-88.0), np.float32(89.0), np.float32(-126.0)
_TANH_SMALL, _EXP_BIAS, _MANTISSA = np.float32(0.625), np.float32(127.0), np.float32(2**23)
_SIGMOID_FLUSH, _INF, _TANH_TINY = np.float32(-60.0), np.float32(np.inf), np.float32(2.0**-12)


@intrinsic
def _float32_from_bits(typingctx, bits):
    """The float32 whose IEEE 754 bits are the int32 `bits` (a bit cast)."""
    if bits != types.int32:
        return None

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.FloatType())

    return types.float32(types.int32), codegen


@njit(cache=True, error_model="numpy")
def exp(x):
    """exp(x) for float32 x: 2^n p(r) with x = n ln 2 + r, |r| <= ln(2) / 2. At the ends of the float32 range
    the result is inf from x > 88.38 (the exact value overflows at 88.72) and 0 below x = -86.99 (where the
    exact value nears the smallest normal float32, 1.2e-38): never a denormal number, which would cost some
    hundred cycles for every operation on it on x86."""
    v = x if x > _EXP_MIN else _EXP_MIN
    v = v if v < _EXP_MAX else _EXP_MAX
    n = np.floor(v * _LOG2E + _HALF)
    r = (v - n * _LN2_HI) - n * _LN2_LO
    c0, c1, c2, c3, c4, c5 = _EXP_POLY
    p = (((((c0 * r + c1) * r + c2) * r + c3) * r + c4) * r + c5) * (r * r) + r + _ONE
    biased = n + _EXP_BIAS if n > _EXP_FLUSH else _ZERO  # 2^n from its exponent bits (0 for n <= -126)
    y = p * _float32_from_bits(np.int32(biased * _MANTISSA))
    return y if x == x else x  # NaN stays NaN


@njit(cache=True, error_model="numpy")
def sigmoid(x):
    """1 / (1 + exp(-x)) (torch's `sigmoid`), exactly 0 below x = -60 (where it is under 1e-26): the tiny
    values near -87 would make denormal numbers in the division and in the products with the gate (an LSTM
    with saturated gates ran 1.6x slower)."""
    e = _INF if x < _SIGMOID_FLUSH else exp(-x)
    return _ONE / (_ONE + e)


@njit(cache=True, error_model="numpy")
def tanh(x):
    """tanh(x) for float32 x: an odd polynomial for |x| < 0.625, 1 - 2 / (exp(2 |x|) + 1) beyond, and x itself
    for |x| < 2^-12 (where x^3 / 3 is under half an ulp of x). Both formulas run on max(|x|, 2^-12), whose
    products stay normal numbers: the vectorised loop evaluates them for every lane."""
    a = abs(x)
    t = a if a > _TANH_TINY else _TANH_TINY
    z = t * t
    c0, c1, c2, c3 = _TANH_POLY
    small = ((((c0 * z + c1) * z + c2) * z + c3) * z + _TANH_C1) * z * t + t
    big = _ONE - _TWO / (exp(t + t) + _ONE)
    y = small if t < _TANH_SMALL else big
    return np.copysign(y if a > _TANH_TINY else a, x)


@njit(cache=True, error_model="numpy")
def _encoder_inputs(history, context, flags, norm_h, norm_c, seq, ctx):
    """One sample's LSTM inputs seq (l, F [+ C]) and standardised context ctx (C,) (`HistoryEncoder.inputs`)."""
    steps, n_feat = history.shape
    local, standardize, mode = flags[0] == 1, flags[1] == 1, flags[2]
    x0, y0, theta0 = history[steps - 1, 0], history[steps - 1, 1], history[steps - 1, 2]
    c, s = np.cos(theta0), np.sin(theta0)
    for t in range(steps):
        for f in range(n_feat):
            seq[t, f] = history[t, f]
        if local:  # `to_pose_frame`
            dx, dy = history[t, 0] - x0, history[t, 1] - y0
            seq[t, 0] = c * dx + s * dy
            seq[t, 1] = c * dy - s * dx
            seq[t, 2] = history[t, 2] - theta0
        if standardize:
            for f in range(n_feat):
                seq[t, f] = (seq[t, f] - norm_h[0, f]) / norm_h[1, f]
    for k in range(context.shape[0]):
        ctx[k] = (context[k] - norm_c[0, k]) / norm_c[1, k] if standardize else context[k]
    if mode == CONTEXT_INPUT:
        for t in range(steps):
            for k in range(ctx.shape[0]):
                seq[t, n_feat + k] = ctx[k]


@njit(cache=True, error_model="numpy")
def _lstm_layer(seq, n_in, weights, row, hidden, gates_x, gates_h, h, c):
    """Run one LSTM layer over seq[:, :n_in] in place (its outputs replace seq[:, :hidden]); the layer's weights
    start at `weights[row]`. Returns the row of the next layer. Gates i, f, g, o as torch's `LSTMCell`:
    (h W_hh^T + b_hh) + (x W_ih^T + b_ih)."""
    n_gates = 4 * hidden
    r_hh, r_b = row + n_in, row + n_in + hidden
    h[:] = _ZERO
    c[:] = _ZERO
    for t in range(seq.shape[0]):
        gates_x[:] = _ZERO
        gates_h[:] = _ZERO
        for k in range(n_in):
            xk = seq[t, k]
            for j in range(n_gates):
                gates_x[j] += xk * weights[row + k, j]
        for k in range(hidden):
            hk = h[k]
            for j in range(n_gates):
                gates_h[j] += hk * weights[r_hh + k, j]
        for j in range(n_gates):
            gates_x[j] = (gates_h[j] + weights[r_b + 1, j]) + (gates_x[j] + weights[r_b, j])
        for j in range(hidden):
            i_gate = sigmoid(gates_x[j])
            f_gate = sigmoid(gates_x[hidden + j])
            g_gate = tanh(gates_x[2 * hidden + j])
            o_gate = sigmoid(gates_x[3 * hidden + j])
            c[j] = f_gate * c[j] + i_gate * g_gate
            h[j] = o_gate * tanh(c[j])
            seq[t, j] = h[j]
    return r_b + 2


@njit(cache=True, error_model="numpy")
def _mlp(x, layers, a, b):
    """The MLP head on x (in,) in eval mode (`neural.run_mlp`), with a and b as scratch; returns the output."""
    n = x.shape[0]
    a[:n] = x
    for i in range(len(layers)):
        w = layers[i]
        n_in, n_out = w.shape[0] - 3, w.shape[1]
        b[:n_out] = _ZERO
        for k in range(n_in):
            ak = a[k]
            for j in range(n_out):
                b[j] += ak * w[k, j]
        last = i == len(layers) - 1
        for j in range(n_out):
            y = b[j] + w[n_in, j]
            if not last:
                y = y * w[n_in + 1, j] + w[n_in + 2, j]  # batch norm
                y = y if y > _ZERO else np.expm1(y)  # ELU
            a[j] = y
    return a[: layers[len(layers) - 1].shape[1]]


@njit(cache=True, error_model="numpy")
def _network_outputs(history, context, flags, norm_h, norm_c, lstm, layers, bounds, out):
    """Encoder + MLP head for every sample into out (B, head outputs); with bounds (m,), m > 0, the outputs
    become (2 sigmoid(z) - 1) bounds[k % m] (`PCMPNet.controls`)."""
    batch, steps, n_feat = history.shape
    n_ctx = context.shape[1]
    mode, hidden, n_layers = flags[2], flags[3], flags[4]
    seq = np.empty((steps, max(n_feat + n_ctx, hidden)), np.float32)
    ctx = np.empty(n_ctx, np.float32)
    gates_x, gates_h = np.empty(4 * hidden, np.float32), np.empty(4 * hidden, np.float32)
    h, c = np.empty(hidden, np.float32), np.empty(hidden, np.float32)
    features = np.empty(n_layers * hidden + (n_ctx if mode == CONTEXT_HEAD else 0), np.float32)
    widest = features.shape[0]
    for i in range(len(layers)):
        widest = max(widest, layers[i].shape[1])
    a, b = np.empty(widest, np.float32), np.empty(widest, np.float32)
    n_bounds = bounds.shape[0]
    for s in range(batch):
        _encoder_inputs(history[s], context[s], flags, norm_h, norm_c, seq, ctx)
        n_in = n_feat + (n_ctx if mode == CONTEXT_INPUT else 0)
        row = 0
        for layer in range(n_layers):
            row = _lstm_layer(seq, n_in, lstm, row, hidden, gates_x, gates_h, h, c)
            features[layer * hidden : (layer + 1) * hidden] = h
            n_in = hidden
        if mode == CONTEXT_HEAD:
            features[n_layers * hidden :] = ctx
        z = _mlp(features, layers, a, b)
        if n_bounds:
            for j in range(z.shape[0]):
                out[s, j] = (_TWO * sigmoid(z[j]) - _ONE) * bounds[j % n_bounds]
        else:
            out[s] = z


_NO_BOUNDS = np.zeros(0, dtype=np.float32)


def network_outputs(
    history: np.ndarray, context: np.ndarray, encoder: tuple, head: tuple, bounds: np.ndarray | None = None
) -> np.ndarray:
    """`run_mlp(head, encoder(history, context))` as (B, head outputs) float32, from the packed encoder
    (`pack_encoder`) and head (`pack_mlp`); history (B, l, F) and context (B, C) float32, C-contiguous. With
    `bounds` (m,) float32, the outputs are squashed to (2 sigmoid(z) - 1) bounds[k % m] (PCMP's controls)."""
    flags, norm_h, norm_c, lstm = encoder
    out = np.empty((history.shape[0], head[-1].shape[1]), dtype=np.float32)
    _network_outputs(history, context, flags, norm_h, norm_c, lstm, head, _NO_BOUNDS if bounds is None else bounds, out)
    return out
