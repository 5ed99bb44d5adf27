"""PCMP on the single-track model (`predictors.pcmp_st`): its physics layer is the single-track rollout for given
controls, the initial-state estimate recovers the hidden states of a clean simulated history, a short training
lowers the validation loss, predict equals the module, save / load round trip, and the registry names."""

import numpy as np
import pytest
import torch

import predictors
from benchmarks.dataset import DatasetConfig, load_dataset
from f1race_env import vehicle as vh
from f1race_env.vehicle import DEFAULT_PARAMS, VehicleParams
from predictors import single_track as st
from predictors.pcmp_st import (
    PCMPST,
    POSE_COLUMNS,
    estimate_initial_state,
    initial_states,
)
from predictors.start_pose import fitted_last_pose

FAST = {"progress": False}


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    ds = load_dataset(DatasetConfig(track="hairpin", laps=0.3), cache_dir=tmp_path_factory.mktemp("cache"))
    parts = ds.split("id", seed=0)
    train, val = ds.subset(parts["train"]), ds.subset(parts["val"])
    return train.subset(np.arange(min(len(train), 1024))), val.subset(np.arange(min(len(val), 256)))


@pytest.fixture(scope="module")
def trained(data, tmp_path_factory):
    train, val = data
    p = predictors.make("pcmp_st")
    p.fit(train, val, epochs=3, **FAST)
    folder = tmp_path_factory.mktemp("pcmp_st")
    p.save(folder)
    return p, folder


def simulate(state0: np.ndarray, inputs: np.ndarray, params: VehicleParams = DEFAULT_PARAMS) -> np.ndarray:
    """States (B, T, 7) after each raw input (B, T, 2) by the numba model `f1race_env.vehicle`."""
    out, state = [], state0
    for t in range(inputs.shape[1]):
        state = vh.step_single_track(state, inputs[:, t], 0.01, params)
        out.append(state)
    return np.stack(out, axis=1)


def test_the_physics_layer_is_the_single_track_rollout_of_the_controls():
    rng = np.random.default_rng(0)
    params = VehicleParams(mu=0.8, lf=0.2)  # not the default car: the parameters are passed through
    net = PCMPST(n_features=5, context_dim=6, vehicle=params).module.double()
    n = 8
    history = np.zeros((n, 10, 5))
    history[:, :, 3] = rng.uniform(1.0, 7.0, (n, 1))  # straight histories at constant speed: zero hidden states
    history[:, :, 0] = history[:, :, 3] * 0.01 * np.arange(10)
    history[:, :, :3] = history[:, :, :3] + rng.uniform(-20.0, 20.0, (n, 1, 3)) * [1, 1, 0]
    u = np.stack([rng.uniform(-3.2, 3.2, (n, 60)), rng.uniform(-9.0, 9.0, (n, 60))], axis=-1)
    h = torch.from_numpy(history)
    poses = net.physics(h, torch.from_numpy(u), None).numpy()
    est = estimate_initial_state(history, 0.01, params)
    np.testing.assert_allclose(est, 0.0, atol=1e-9)
    pose = fitted_last_pose(history)  # the default start
    np.testing.assert_allclose(pose, history[:, -1, :4], atol=1e-9)
    state0 = initial_states(torch.from_numpy(pose), torch.from_numpy(est), None, params)
    reference = st.rollout(state0, torch.from_numpy(u), params).numpy()[..., list(POSE_COLUMNS)]
    np.testing.assert_array_equal(poses, reference)
    numba = simulate(state0.numpy(), u, params)[..., list(POSE_COLUMNS)]
    np.testing.assert_allclose(poses, numba, atol=1e-6)  # the 1e-6 over 60 steps
    # the numpy path of `predict` (float64 numba steps) gives the same poses
    np.testing.assert_allclose(net.physics_numpy(history.astype(np.float32), u, None), numba, atol=1e-4)


def test_the_torch_and_numpy_physics_agree_on_noisy_histories_with_every_correction():
    """`physics` (torch, logits in) and `physics_numpy` (numba, bounded corrections in) from the fitted start
    with all 7 corrections nonzero, on noisy curved histories: the same poses to float32 rounding."""
    rng = np.random.default_rng(3)
    n = 16
    net = PCMPST(n_features=5, context_dim=6).module.double()
    t = np.arange(10) * 0.01
    speed = rng.uniform(3.0, 7.0, (n, 1))
    psi = rng.uniform(-3.0, 3.0, (n, 1)) + rng.uniform(-1.0, 1.0, (n, 1)) * t
    history = np.zeros((n, 10, 5))
    history[..., 0] = np.cumsum(speed * np.cos(psi) * 0.01, axis=1)
    history[..., 1] = np.cumsum(speed * np.sin(psi) * 0.01, axis=1)
    history[..., 2], history[..., 3] = psi, speed
    history[..., :4] += 0.01 * rng.standard_normal((n, 10, 4))
    u = np.stack([rng.uniform(-3.0, 3.0, (n, 60)), rng.uniform(-8.0, 8.0, (n, 60))], axis=-1)
    logits = rng.normal(0.0, 1.0, (n, 7))
    with torch.no_grad():
        poses = net.physics(torch.from_numpy(history), torch.from_numpy(u), torch.from_numpy(logits)).numpy()
        bounded = net.correction(torch.from_numpy(logits)).numpy()
    assert (np.abs(bounded) > 1e-4).all()
    numba = net.physics_numpy(history.astype(np.float32), u.astype(np.float32), bounded.astype(np.float32))
    np.testing.assert_allclose(numba, poses, atol=2e-4)
    start_last = PCMPST(n_features=5, context_dim=6, start="last").module.double()
    with torch.no_grad():
        other = start_last.physics(torch.from_numpy(history), torch.from_numpy(u), torch.from_numpy(logits)).numpy()
    assert np.abs(other - poses).max() > 1e-3  # the start matters


def _circle_history(delta: float, speed: float, v_delta: float = 0.0):
    """A clean history: 2 s of constant inputs from a straight start (the transient settles), then the last 10
    steps with the true state at the last one."""
    state = np.zeros((1, 7))
    state[0, vh.DELTA], state[0, vh.V] = delta, speed
    steps = simulate(state, np.zeros((1, 200, 2)))
    if v_delta:  # then steer at a constant rate for the history
        steps = np.concatenate([steps, simulate(steps[:, -1], np.tile([[[v_delta, 0.0]]], (1, 10, 1)))], axis=1)
    window = steps[0, -10:]
    history = np.column_stack([window[:, 0], window[:, 1], window[:, vh.PSI], window[:, vh.V]])[None]
    return history, window[-1, [vh.DELTA, vh.PSI_DOT, vh.BETA]]


@pytest.mark.parametrize(("delta", "speed"), [(0.1, 3.0), (-0.15, 6.0), (0.05, 7.0)])
def test_the_initial_state_estimate_recovers_the_hidden_states_of_a_clean_history(delta, speed):
    """Steady cornering. Yaw rate and slip to 1e-3 (rad/s, rad); the steering angle from the kinematic relation
    psi_dot = v cos(beta) tan(delta) / L within 35%: the dynamic model understeers (the kinematic angle is
    some 20% below the true one at 6 m/s, 29% at 7 m/s), which the network's steering-rate controls correct."""
    history, (true_delta, true_psi_dot, true_beta) = _circle_history(delta, speed)
    est_delta, est_psi_dot, est_beta = estimate_initial_state(history.astype(np.float32))[0]
    assert est_psi_dot == pytest.approx(true_psi_dot, abs=1e-3)
    assert est_beta == pytest.approx(true_beta, abs=1e-3)
    assert est_delta == pytest.approx(true_delta, rel=0.35)


def test_the_quadratic_fit_follows_a_steering_ramp():
    """Steering at 1 rad/s: the default line fit gives the yaw rate of the window's middle (a third low here);
    the quadratic (degree 2) gives it at the end to 5%, the slip to 5e-3 rad."""
    history, (_, true_psi_dot, true_beta) = _circle_history(0.05, 5.0, v_delta=1.0)
    line, quadratic = (estimate_initial_state(history.astype(np.float32), degree=d)[0] for d in (1, 2))
    assert quadratic[1] == pytest.approx(true_psi_dot, rel=0.05)
    assert abs(quadratic[1] - true_psi_dot) < 0.2 * abs(line[1] - true_psi_dot)
    assert quadratic[2] == pytest.approx(true_beta, abs=5e-3)


def test_training_lowers_the_validation_loss_and_predict_equals_the_module(data, trained):
    p, _ = trained
    _, val = data
    assert p.log.val_loss[-1] < p.log.val_loss[0]
    pred = p.predict(val.history, val.context)
    assert pred.shape == (len(val), 60, 4) and pred.dtype == np.float32 and np.isfinite(pred).all()
    with torch.no_grad():
        ref = p.module(torch.from_numpy(val.history), torch.from_numpy(val.context)).numpy()
    np.testing.assert_allclose(pred, ref, atol=5e-4)  # float64 steps against the float32 module
    poses, controls = p.predict_with_controls(val.history[0], val.context[0])
    assert poses.shape == (60, 4) and controls.shape == (60, 2)
    assert (np.abs(controls) <= np.array(p.bounds) + 1e-6).all()


def test_save_and_load_give_identical_predictions(data, trained):
    p, folder = trained
    _, val = data
    expected = p.predict(val.history, val.context)
    for q in (predictors.load(folder), predictors.make("pcmp_st").load(folder)):
        assert isinstance(q, PCMPST)
        np.testing.assert_array_equal(q.predict(val.history, val.context), expected)


@pytest.mark.parametrize("name", ["pcmp_st", "pcmp_st_curriculum"])
def test_the_registry_makes_both_names(name):
    p = predictors.make(name)
    assert isinstance(p, PCMPST) and p.name == name
    assert p.train_config().curriculum == (name == "pcmp_st_curriculum")
    assert predictors.make(name, **p.config).config == p.config
    friction = predictors.make(name, vehicle=VehicleParams(mu=0.7))  # one object for a sweep
    assert friction.config["vehicle"]["mu"] == 0.7
    assert friction.bounds == (DEFAULT_PARAMS.sv_max, DEFAULT_PARAMS.a_max)
    with pytest.raises(ValueError, match="controls"):
        predictors.make(name, controls="bang")


@pytest.mark.parametrize(
    "config",
    [{"controls": "highlevel"}, {"initial_state": "network"}, {"initial_state": "history"}, {"start": "last"}],
)
def test_the_other_choices_train_and_predict(data, config):
    train, val = data
    p = predictors.make("pcmp_st", **config)
    p.fit(train.subset(np.arange(256)), val.subset(np.arange(64)), epochs=1, batch_size=128, **FAST)
    pred = p.predict(val.history[:64], val.context[:64])
    with torch.no_grad():
        ref = p.module(torch.from_numpy(val.history[:64]), torch.from_numpy(val.context[:64])).numpy()
    np.testing.assert_allclose(pred, ref, atol=5e-4)
