"""`predict`'s fast path (numba kernels, `predictors.inference`): a sample's prediction does not depend on the
batch it is in (bit for bit), the kernels give the torch modules' numbers to float32 rounding for every
configuration, the float32 exp / sigmoid / tanh are accurate to an ulp or two, the numpy bicycle rollout is
the torch one, and the kernels see weights changed after a first prediction."""

import numpy as np
import pytest
import torch

import predictors
from predictors import Samples
from predictors import bicycle as bk

BATCHES = (1, 2, 3, 5, 8)


def random_samples(n: int, seed: int = 0) -> Samples:
    """Histories that drive (positions tens of metres from the origin, smooth headings), random contexts."""
    rng = np.random.default_rng(seed)
    history = np.empty((n, 10, 5))
    heading = rng.uniform(-4, 4, (n, 1)) + np.cumsum(rng.normal(0, 0.05, (n, 10)), axis=1)
    speed = rng.uniform(1, 8, (n, 1)) + np.cumsum(rng.normal(0, 0.1, (n, 10)), axis=1)
    history[..., 0] = rng.uniform(-60, 60, (n, 1)) + np.cumsum(0.01 * speed * np.cos(heading), axis=1)
    history[..., 1] = rng.uniform(-60, 60, (n, 1)) + np.cumsum(0.01 * speed * np.sin(heading), axis=1)
    history[..., 2], history[..., 3] = heading, speed
    history[..., 4] = rng.normal(0, 0.3, (n, 10))
    future = np.repeat(history[:, -1:, :4], 60, axis=1) + rng.normal(0, 0.5, (n, 60, 4))
    return Samples(history, rng.normal(0, 1, (n, 6)), future)


@pytest.fixture(scope="module")
def train() -> Samples:
    return random_samples(256)


@pytest.fixture(scope="module")
def test() -> Samples:
    return random_samples(70, seed=1)


def fitted(name: str, samples: Samples, **config):
    p = predictors.make(name, **config)
    p.fit(samples, samples, epochs=1, progress=False)  # trained: batch norm statistics are not the defaults
    return p


@pytest.mark.parametrize("name", predictors.available())
def test_small_batches_give_the_large_batch_results_row_by_row(name, train, test):
    p = fitted(name, train)
    whole = p.predict(test.history, test.context)
    for batch in BATCHES:
        for start in range(0, 24, batch):
            part = p.predict(test.history[start : start + batch], test.context[start : start + batch])
            np.testing.assert_array_equal(part, whole[start : start + batch], err_msg=f"{name}, batch {batch}")
    for i in range(3):  # one sample without the batch dimension
        np.testing.assert_array_equal(p.predict(test.history[i], test.context[i]), whole[i])
    if hasattr(p, "predict_with_controls"):
        poses, controls = p.predict_with_controls(test.history, test.context)
        np.testing.assert_array_equal(poses, whole)
        three = p.predict_with_controls(test.history[3:6], test.context[3:6])
        np.testing.assert_array_equal(three[1], controls[3:6])


CONFIGS = [
    ("pcmp", {}),
    ("pcmp", {"dynamics": "rear", "integrator": "euler", "bounds": "vehicle"}),
    ("pcmp", {"dynamics": "paper", "wheelbase": 0.5, "context_mode": "head", "frame": "world"}),
    ("pcmp", {"context_mode": "none", "layers": 1, "hidden": 5, "mlp": ()}),
    ("pcmp", {"start": "fit", "start_correction": False}),
    ("pcmp", {"start": "last", "start_correction": True}),
    ("pcmp_paper", {}),
    ("lstm", {}),
    ("lstm", {"velocity": "output", "context_mode": "head", "layers": 3, "hidden": 7, "mlp": (5, 9)}),
    ("lstm", {"frame": "world", "standardize": False, "context_mode": "none", "drop_inputs": ()}),
    ("lstm_paper", {}),
]


@pytest.mark.parametrize(("name", "config"), CONFIGS)
def test_the_kernels_give_the_modules_numbers_to_float32_rounding(name, config, train, test):
    p = fitted(name, train, **config)
    h, c = torch.from_numpy(test.history), torch.from_numpy(test.context)
    with torch.no_grad():
        ref = p.module.eval()(h, c).numpy()
        ref_controls = p.module.controls(h, c).numpy() if name.startswith("pcmp") else None
    pred = p.predict(test.history, test.context)
    assert pred.dtype == np.float32 and pred.shape == ref.shape
    scale = np.abs(ref).max(axis=(0, 1))  # per pose component: tens of metres, radians, m/s
    np.testing.assert_allclose(pred, ref, rtol=0, atol=1e-6 * scale.max())
    np.testing.assert_allclose(pred[..., 2:], ref[..., 2:], rtol=0, atol=2e-6 * scale[2:].max())
    if ref_controls is not None:
        controls = p.predict_with_controls(test.history, test.context)[1]  # w (2 sigmoid - 1): 2 w per ulp
        np.testing.assert_allclose(controls, ref_controls, rtol=0, atol=3e-7 * max(p.bounds))


def test_weights_changed_after_a_prediction_are_used(train, test):
    p = fitted("pcmp", train)
    before = p.predict(test.history, test.context)
    with torch.no_grad():
        p.module.head[-1].bias.add_(0.5)  # in place, as an optimiser step
    after = p.predict(test.history, test.context)
    assert np.abs(after - before).max() > 1e-3
    with torch.no_grad():
        ref = p.module(torch.from_numpy(test.history), torch.from_numpy(test.context)).numpy()
    np.testing.assert_allclose(after, ref, rtol=0, atol=1e-4)
    other = fitted("pcmp", train, train={"seed": 7})
    p.module.load_state_dict(other.module.state_dict())
    np.testing.assert_array_equal(p.predict(test.history, test.context), other.predict(test.history, test.context))
    p.fit(train, train, epochs=1, progress=False)  # a new module
    np.testing.assert_array_equal(p.predict(test.history, test.context), before)  # same seed, same weights


def _ulps(values: np.ndarray, exact: np.ndarray) -> np.ndarray:
    return np.abs(values - exact) / np.spacing(np.abs(exact).astype(np.float32)).astype(np.float64)


def test_float32_exp_sigmoid_and_tanh_are_within_a_few_ulps():
    from numba import njit

    from predictors.inference import exp, sigmoid, tanh

    @njit
    def apply(x, out):
        for i in range(x.size):
            out[0, i], out[1, i], out[2, i] = exp(x[i]), sigmoid(x[i]), tanh(x[i])

    x = np.concatenate([np.linspace(-87, 87, 400_001), np.geomspace(1e-38, 1, 20_001)])
    x = np.concatenate([x, -x]).astype(np.float32)
    out = np.empty((3, x.size), dtype=np.float32)
    apply(x, out)
    xd = x.astype(np.float64)
    exact = (np.exp(xd), 1.0 / (1.0 + np.exp(-xd)), np.tanh(xd))
    normal = [np.abs(e) > 1.2e-38 for e in exact]  # no denormal results
    normal[0] &= x > -86.9  # exp flushes to 0 below -86.99
    normal[1] &= x > -60.0  # sigmoid flushes to 0 below -60
    assert _ulps(out[0][normal[0]], exact[0][normal[0]]).max() <= 1.0
    assert _ulps(out[1][normal[1]], exact[1][normal[1]]).max() <= 3.0
    assert _ulps(out[2][normal[2]], exact[2][normal[2]]).max() <= 1.5
    special = np.array([0.0, -0.0, np.inf, -np.inf, np.nan, 100.0, -100.0], dtype=np.float32)
    s = np.empty((3, special.size), dtype=np.float32)
    apply(special, s)
    np.testing.assert_array_equal(s[0], [1, 1, np.inf, 0, np.nan, np.inf, 0])
    np.testing.assert_array_equal(s[1], [0.5, 0.5, 1, 0, np.nan, 1, 0])  # saturated: exactly 0, not a denormal
    np.testing.assert_array_equal(s[2], [0.0, -0.0, 1, -1, np.nan, 1, -1])
    assert np.signbit(s[2, 1])


@pytest.mark.parametrize("variant", bk.VARIANTS)
@pytest.mark.parametrize("integrator", bk.INTEGRATORS)
def test_the_numpy_rollout_is_the_torch_rollout(variant, integrator):
    rng = np.random.default_rng(3)
    p0 = np.column_stack([rng.uniform(-50, 50, (40, 2)), rng.uniform(-3, 3, 40), rng.uniform(0, 8, 40)])
    u = np.stack([rng.uniform(-1.2, 1.2, (40, 60)), rng.uniform(-9, 9, (40, 60))], axis=-1)
    geometry = (0.01, 0.5, 0.2, variant, integrator)
    ref = bk.rollout(torch.from_numpy(p0), torch.from_numpy(u), *geometry).numpy()
    np.testing.assert_allclose(bk.rollout_numpy(p0, u, *geometry), ref, rtol=0, atol=1e-12)
    p32, u32 = p0.astype(np.float32), u.astype(np.float32)
    ref32 = bk.rollout(torch.from_numpy(p32), torch.from_numpy(u32), *geometry).numpy()
    out32 = bk.rollout_numpy(p32, u32, *geometry)
    assert out32.dtype == np.float32
    np.testing.assert_allclose(out32, ref32, rtol=0, atol=1e-5)
    np.testing.assert_array_equal(bk.rollout_numpy(p32[5:8], u32[5:8], *geometry), out32[5:8])
    with pytest.raises(ValueError, match=r"\(B, T, 2\)"):
        bk.rollout_numpy(p0, u[:3])
