"""Where the physics layers' rollouts start (`predictors.start_pose`): the fitted pose against closed forms
(exact on uniform motion, the least-squares end point's error under noise), the network's corrections in the
frame of the start heading, and PCMP's rollout from that start against the bicycle run from it directly."""

import numpy as np
import pytest
import torch

import predictors
from f1race_env import vehicle as vh
from predictors import bicycle as bk
from predictors.pcmp_st import initial_states
from predictors.start_pose import POSE_CORRECTION, fit_filters, fitted_last_pose, move_pose


def test_the_fit_filters_differentiate_polynomials_exactly():
    t = (np.arange(10) - 9) * 0.01
    level, slope = fit_filters(10, 0.01, 2)
    values = 0.3 + 2.0 * t - 40.0 * t**2
    assert level @ values == pytest.approx(0.3, abs=1e-12)
    assert slope @ values == pytest.approx(2.0, abs=1e-9)


def test_the_fitted_start_is_exact_on_uniform_motion_across_the_heading_seam():
    """x, y, theta and v linear in time: the line fits give the last sample, headings across +-pi included."""
    t = np.arange(10) * 0.01
    history = np.stack([2.0 + 6.0 * t, -1.0 + 3.0 * t, np.pi - 0.05 + 2.0 * t, 5.0 + 4.0 * t], axis=-1)[None]
    history[..., 2] = np.angle(np.exp(1j * history[..., 2]))  # wrapped: the last headings are near -pi
    fitted = fitted_last_pose(history)[0]
    np.testing.assert_allclose(fitted[[0, 1, 3]], history[0, -1, [0, 1, 3]], atol=1e-12)
    assert np.angle(np.exp(1j * (fitted[2] - history[0, -1, 2]))) == pytest.approx(0.0, abs=1e-12)


def test_the_fitted_start_has_the_error_of_a_least_squares_end_point():
    """Noise sigma on every sample of uniform motion: the fitted pose's error has standard deviation
    sqrt((4 l - 2) / (l (l + 1))) sigma per component (0.588 sigma for l = 10). With 20,000 histories the
    sample standard deviation's relative standard error is 1 / sqrt(2 n) = 0.5%: 4 of them are allowed."""
    rng = np.random.default_rng(1)
    n, length, sigma = 20_000, 10, 0.01
    t = np.arange(length) * 0.01
    clean = np.broadcast_to(np.stack([6.0 * t, 2.0 * t, 0.3 + t, 6.0 + t], axis=-1), (n, length, 4))
    error = fitted_last_pose(clean + sigma * rng.standard_normal((n, length, 4))) - clean[:, -1]
    expected = np.sqrt((4 * length - 2) / (length * (length + 1))) * sigma
    np.testing.assert_allclose(error.std(axis=0), expected, rtol=4 / np.sqrt(2 * n))
    np.testing.assert_allclose(error.mean(axis=0), 0.0, atol=4 * expected / np.sqrt(n))


def test_the_pose_corrections_move_the_start_along_and_across_its_heading():
    """initial_state="network_pose": corrections [along, across, heading, speed] move the start pose, in the frame
    of its heading (here pi / 2: along is +y, across is -x); [delta, psi_dot, beta] add to the estimate."""
    pose = torch.tensor([[1.0, 2.0, np.pi / 2, 5.0]], dtype=torch.float64)
    moved = move_pose(pose, torch.tensor([[0.02, 0.01, -0.03, 0.04]], dtype=torch.float64))
    np.testing.assert_allclose(moved[0].numpy(), [1.0 - 0.01, 2.0 + 0.02, np.pi / 2 - 0.03, 5.04], atol=1e-12)
    estimate = torch.tensor([[0.01, 0.2, 0.003]], dtype=torch.float64)
    state = initial_states(moved, estimate, torch.tensor([[0.001, 0.1, -0.002]], dtype=torch.float64))[0].numpy()
    np.testing.assert_allclose(state[[0, 1, vh.PSI, vh.V]], moved[0].numpy(), atol=0)
    np.testing.assert_allclose(state[[vh.DELTA, vh.PSI_DOT, vh.BETA]], [0.011, 0.3, 0.001], atol=1e-12)


def test_the_start_functions_give_numpy_inference_what_they_give_training():
    """`physics_numpy` moves the start and builds the single-track state on numpy arrays (small torch ops cost
    more than the arithmetic there): the same values as on tensors, to float64 rounding (cos and sin from two
    libraries)."""
    rng = np.random.default_rng(7)
    pose, correction = rng.normal(0, 2, (8, 4)), rng.uniform(-0.03, 0.03, (8, 4))
    estimate, state_correction = rng.normal(0, 0.5, (8, 3)), rng.normal(0, 0.1, (8, 3))
    moved = move_pose(pose, correction)
    assert isinstance(moved, np.ndarray)
    on_tensors = move_pose(torch.from_numpy(pose), torch.from_numpy(correction)).numpy()
    np.testing.assert_allclose(moved, on_tensors, atol=1e-15)
    state = initial_states(moved, estimate, state_correction)
    tensors = [torch.from_numpy(a) for a in (moved, estimate, state_correction)]
    np.testing.assert_allclose(state, initial_states(*tensors).numpy(), atol=0)
    assert np.abs(state[:, vh.DELTA]).max() <= vh.DEFAULT_PARAMS.s_max  # clipped to the steering limits


def test_the_fit_filters_are_computed_once_and_cannot_be_changed_by_a_caller():
    assert fit_filters(10, 0.01, 1) is fit_filters(10, 0.01, 1)
    with pytest.raises(ValueError, match="read-only"):
        fit_filters(10, 0.01, 1)[0, 0] = 1.0


@pytest.mark.parametrize(("start", "correct"), [("last", False), ("fit", False), ("last", True), ("fit", True)])
def test_pcmp_rolls_the_bicycle_out_from_its_start_pose(start, correct):
    """PCMP's physics layer is the bicycle's rollout from the last sample or the fitted pose, moved by the bounded
    corrections; the numba path of `predict` gives the same poses."""
    rng = np.random.default_rng(4)
    n = 6
    t = np.arange(10) * 0.01
    history = np.zeros((n, 10, 5))
    history[..., 2] = rng.uniform(-3, 3, (n, 1)) + 0.5 * t
    history[..., 3] = rng.uniform(2, 7, (n, 1))
    history[..., 0] = rng.uniform(-30, 30, (n, 1)) + np.cumsum(0.01 * history[..., 3] * np.cos(history[..., 2]), 1)
    history[..., 1] = rng.uniform(-30, 30, (n, 1)) + np.cumsum(0.01 * history[..., 3] * np.sin(history[..., 2]), 1)
    history[..., :4] += 0.01 * rng.standard_normal((n, 10, 4))
    u = np.stack([rng.uniform(-0.3, 0.3, (n, 60)), rng.uniform(-5, 5, (n, 60))], axis=-1)
    net = predictors.make("pcmp", n_features=5, context_dim=6, start=start, start_correction=correct).module.double()
    assert net.head[-1].out_features == 120 + (len(POSE_CORRECTION) if correct else 0)
    logits = torch.from_numpy(rng.normal(0, 2, (n, 4))) if correct else None
    with torch.no_grad():
        poses = net.physics(torch.from_numpy(history), torch.from_numpy(u), logits).numpy()
    pose = fitted_last_pose(history) if start == "fit" else history[:, -1, :4].copy()
    if correct:
        np.testing.assert_allclose(net.correction_bounds.numpy(), POSE_CORRECTION, rtol=1e-7)
        bounded = (2.0 / (1.0 + np.exp(-logits.numpy())) - 1.0) * net.correction_bounds.numpy()  # float32's 0.03
        pose = move_pose(torch.from_numpy(pose), torch.from_numpy(bounded)).numpy()
    expected = bk.rollout_numpy(pose, u, 0.01, net.bicycle.wheelbase, net.bicycle.rear_axle)
    np.testing.assert_allclose(poses, expected, rtol=0, atol=1e-9)
    extra = None if logits is None else bounded.astype(np.float32)
    fast = net.float().physics_numpy(history.astype(np.float32), u.astype(np.float32), extra)
    np.testing.assert_allclose(fast, expected, rtol=0, atol=2e-4)
