"""Predictors: the interface and registry, CV / CTRV on their own motions, PCMP's feasibility by
construction, training on simulated traces (loss falls, PCMP beats CTRV), curriculum, reproducibility,
save / load, checkpoint mismatch and resume-equals-uninterrupted."""

import json
from dataclasses import dataclass

import numpy as np
import pytest
import torch

import predictors
from f1race_env.controllers import DriverBatch, DriverSpec
from f1race_env.integrate import euler_step, rk4_step
from f1race_env.integrate import rollout as np_rollout
from f1race_env.racelines import make_raceline
from f1race_env.sim import RaceSim, states_on_path
from f1race_env.track import Track
from f1race_env.vehicle import DEFAULT_PARAMS, VehicleParams, kinematic_bicycle_derivative
from predictors import CheckpointMismatchError, Predictor, Samples, TrainLog
from predictors.bicycle import rollout_loop
from predictors.ctrv import CTRV, line_fit_at_end
from predictors.pcmp import PAPER_BOUNDS
from predictors.train import CURRICULUM_SHARE, TrainConfig, evaluate, noisy_history

CURVATURE_AHEAD = (0.5, 1.0, 2.0, 3.0, 5.0)
FAST = {"progress": False}  # no progress bars in tests


# ---------------------------------------------------------------------------------------------------------
# Synthetic data: pure pursuit and Stanley drivers on a small wobbly track, windows 10 -> 60
# ---------------------------------------------------------------------------------------------------------


def wobbly_track() -> Track:
    a = np.linspace(0.0, 2.0 * np.pi, 240, endpoint=False)
    r = 9.0 * (1.0 + 0.18 * np.sin(3.0 * a))
    return Track(np.column_stack([r * np.cos(a), r * np.sin(a)]), 1.1, 1.1, name="wobbly")


def simulated_samples(steps: int = 2400, stride: int = 10, warmup: int = 200) -> Samples:
    """12 cars (3 lines x 2 drivers x 2 speeds), history [x, y, theta, v, d], context [kappa ahead x5, s]."""
    track = wobbly_track()
    lines = {k: make_raceline(track, k) for k in ("center", "left", "right")}
    specs = [
        DriverSpec(line, kind, speed)
        for line in lines.values()
        for kind in ("pure_pursuit", "stanley")
        for speed in (0.75, 1.0)
    ]
    sim = RaceSim(track, len(specs), collisions=False, crash_mode="ignore")
    s0 = track.length * np.arange(len(specs)) / len(specs)
    sim.reset(np.concatenate([states_on_path(sp.line.path, s0[i : i + 1], 0.0, 2.0) for i, sp in enumerate(specs)]))
    drivers = DriverBatch(specs)
    drivers.reset(sim.state)
    poses, s, d = np.empty((steps, len(specs), 4)), np.empty((steps, len(specs))), np.empty((steps, len(specs)))
    for k in range(steps):
        sim.step(drivers.act(sim.state))
        poses[k], s[k], d[k] = sim.poses, sim.s, sim.d
    assert not sim.off_track.any()
    history, context, future = [], [], []
    for car in range(len(specs)):
        for start in range(warmup, steps - 70 + 1, stride):
            history.append(np.column_stack([poses[start : start + 10, car], d[start : start + 10, car]]))
            future.append(poses[start + 10 : start + 70, car])
            s_last = s[start + 9, car]
            context.append(np.append(track.curvature_ahead(s_last, np.array(CURVATURE_AHEAD)), s_last))
    return Samples(np.array(history), np.array(context), np.array(future))


@pytest.fixture(scope="module")
def data() -> dict[str, Samples]:
    samples = simulated_samples()
    val = np.arange(len(samples)) % 5 == 0
    test_noise = np.random.default_rng(0).normal(0.0, 0.01, samples.history[val][..., :4].shape)
    noisy = samples.history[val].copy()
    noisy[..., :4] += test_noise
    return {
        "train": samples.subset(~val),
        "val": samples.subset(val),
        "test": Samples(noisy, samples.context[val], samples.future[val]),
    }


def ade(predictor: Predictor, samples: Samples) -> float:
    pred = predictor.predict(samples.history, samples.context)
    return float(np.linalg.norm(pred[..., :2] - samples.future[..., :2], axis=-1).mean())


def state_equal(a: torch.nn.Module, b: torch.nn.Module) -> bool:
    sa, sb = a.state_dict(), b.state_dict()
    return sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)


# ---------------------------------------------------------------------------------------------------------
# Interface and registry
# ---------------------------------------------------------------------------------------------------------


def test_samples_are_float32_and_checked():
    s = Samples(np.zeros((3, 10, 5)), None, np.zeros((3, 60, 4)))
    assert s.history.dtype == s.context.dtype == s.future.dtype == np.float32
    assert (len(s), s.history_len, s.n_features, s.context_dim, s.horizon) == (3, 10, 5, 0, 60)
    assert len(s.subset(np.array([True, False, True]))) == 2
    with pytest.raises(ValueError, match="history"):
        Samples(np.zeros((3, 10, 3)))
    with pytest.raises(ValueError, match="context"):
        Samples(np.zeros((3, 10, 4)), np.zeros((2, 6)))
    with pytest.raises(ValueError, match="future"):
        Samples(np.zeros((3, 10, 4)), None, np.zeros((3, 60, 2)))
    bad = np.zeros((3, 10, 4))
    bad[1, 2, 3] = np.nan
    with pytest.raises(ValueError, match=r"finite.*\(1, 2, 3\)"):
        Samples(bad)


BUILTIN = (
    "cv",
    "ctrv",
    "ctrv_paper",
    "lstm",
    "lstm_paper",
    "pcmp",
    "pcmp_curriculum",
    "pcmp_paper",
    "pcmp_curriculum_paper",
)


@pytest.mark.parametrize("name", BUILTIN)
def test_registry_makes_every_builtin_predictor(name):
    p = predictors.make(name)
    assert isinstance(p, Predictor)
    assert p.name == name
    json.dumps(p.config)  # JSON-able
    assert predictors.make(name, **p.config).config == p.config  # the config rebuilds it


def test_registry_presets_and_errors():
    assert set(BUILTIN) <= set(predictors.available())
    assert predictors.make("pcmp_curriculum").train_config().curriculum
    assert not predictors.make("pcmp").train_config().curriculum
    paper = predictors.make("pcmp_paper")
    assert (paper.cfg.frame, paper.cfg.dynamics, paper.cfg.integrator, paper.cfg.standardize) == (
        "world",
        "paper",
        "euler",
        False,
    )
    assert (paper.cfg.start, paper.cfg.start_correction) == ("last", False)  # the paper's start
    default = predictors.make("pcmp").cfg
    assert (default.start, default.start_correction) == ("fit", True)
    with pytest.raises(ValueError, match=r"start must be one of \('last', 'fit'\), got 'first'"):
        predictors.make("pcmp", start="first")
    with pytest.raises(ValueError, match="start_correction must be True or False, got 1"):
        predictors.make("pcmp", start_correction=1)
    tc = paper.train_config()
    assert (tc.optimizer, tc.lr, tc.momentum, tc.weight_decay, tc.epochs) == ("sgd", 1e-3, 0.8, 1e-5, 350)
    assert predictors.make("ctrv_paper").cfg.mode == "paper"
    with pytest.raises(KeyError, match=r"unknown predictor 'kalman'.*ctrv.*pcmp"):
        predictors.make("kalman")
    with pytest.raises(ValueError, match=r"unknown pcmp option\(s\) \['hiden'\].*hidden"):
        predictors.make("pcmp", hiden=32)
    with pytest.raises(ValueError, match="unknown training option"):
        predictors.make("pcmp", train={"epoch": 3})
    with pytest.raises(ValueError, match="bounds"):
        predictors.make("pcmp", bounds=(1.6, 20.0))  # tan's pole
    with pytest.raises(ValueError, match="already registered"):
        predictors.register("cv", CTRV)


def test_a_user_registered_predictor_works_through_make_and_load(tmp_path):
    @dataclass
    class StayConfig:
        horizon: int = 60

    class Stay(predictors.BasePredictor):
        """Predicts that the car stays where it is."""

        kind = "stay"
        config_cls = StayConfig

        def __init__(self, **config):
            super().__init__(StayConfig(**config))

        def _predict(self, history, context):
            return np.repeat(history[:, -1:, :4], self.cfg.horizon, axis=1)

    predictors.register("stay", Stay)
    try:
        assert "stay" in predictors.available()
        p = predictors.make("stay", horizon=5)
        out = p.predict(np.ones((2, 10, 5)), np.zeros((2, 6)))
        assert out.shape == (2, 5, 4)
        assert p.fit(Samples(np.ones((2, 10, 5)))) == TrainLog()
        p.save(tmp_path / "stay")
        assert predictors.load(tmp_path / "stay").config == {"horizon": 5}
    finally:
        predictors.unregister("stay")
    with pytest.raises(KeyError, match="stay"):
        predictors.make("stay")


# ---------------------------------------------------------------------------------------------------------
# CV and CTRV
# ---------------------------------------------------------------------------------------------------------


def _arc_history(omega, v=5.0, theta0=0.3, n=70, dt=0.01):
    """Exact CTRV motion (B samples of n steps): circles of yaw rate omega at speed v."""
    omega = np.atleast_1d(omega)[:, None]
    t = dt * np.arange(n)[None, :]
    theta = theta0 + omega * t
    safe = np.where(omega == 0, 1.0, omega)
    x = np.where(omega == 0, v * t * np.cos(theta0), v / safe * (np.sin(theta) - np.sin(theta0)))
    y = np.where(omega == 0, v * t * np.sin(theta0), -v / safe * (np.cos(theta) - np.cos(theta0)))
    poses = np.stack([x + 10.0, y - 4.0, theta, np.full_like(x, v)], -1)
    return poses[:, :10], poses[:, 10:]


def test_ctrv_and_cv_are_exact_on_their_own_motion():
    history, future = _arc_history(np.array([0.0, 0.8, -2.5, 1e-9]))
    for mode in ("lsq", "paper"):
        np.testing.assert_allclose(predictors.make("ctrv", mode=mode).predict(history), future, atol=2e-4)
    cv = predictors.make("cv").predict(history)
    np.testing.assert_allclose(cv[0], future[0], atol=2e-4)  # straight line
    assert np.abs(cv[1:3] - future[1:3]).max() > 0.1  # CV cannot turn
    single = predictors.make("ctrv").predict(history[1])
    np.testing.assert_allclose(single, predictors.make("ctrv").predict(history)[1])


def test_least_squares_ctrv_is_robust_to_sensor_noise_the_paper_mode_is_not():
    rng = np.random.default_rng(1)
    history, future = _arc_history(np.full(400, 1.0))
    noisy = history + rng.normal(0.0, 0.01, history.shape)
    omega_lsq = CTRV().estimate(noisy)["omega"]
    omega_paper = CTRV(mode="paper").estimate(noisy)["omega"]
    assert np.std(omega_paper - 1.0) == pytest.approx(0.01 * np.sqrt(2) / 0.01, rel=0.15)  # about 1.4 rad/s
    assert np.std(omega_lsq - 1.0) < 0.15 * np.std(omega_paper - 1.0)
    level, slope = line_fit_at_end(np.array([[1.0, 2.0, 3.0]]), 0.5)
    np.testing.assert_allclose([level[0], slope[0]], [3.0, 2.0])


# ---------------------------------------------------------------------------------------------------------
# PCMP: feasibility, bounds, equivariance
# ---------------------------------------------------------------------------------------------------------


def _random_pcmp(seed=0, **config):
    """An untrained PCMP with large random output weights, so that its controls span their bounds. It starts
    from the last sample, uncorrected, so a rollout of its controls from there resimulates its poses (the
    default's fitted, corrected start: tests/test_start_pose.py)."""
    config = {"start": "last", "start_correction": False, **config}
    p = predictors.make("pcmp", n_features=5, context_dim=6, **config)
    torch.manual_seed(seed)
    with torch.no_grad():
        p.module.head[-1].weight.normal_(0.0, 3.0)
        p.module.head[-1].bias.normal_(0.0, 3.0)
    return p


@pytest.mark.parametrize(("integrator", "step"), [("rk4", rk4_step), ("euler", euler_step)])
@pytest.mark.parametrize("bounds", ["paper", "vehicle"])
def test_pcmp_trajectory_is_the_resimulation_of_its_own_bounded_controls(data, integrator, step, bounds):
    p = _random_pcmp(integrator=integrator, bounds=bounds)
    test = data["test"]
    poses, controls = p.predict_with_controls(test.history, test.context)
    steer_max, accel_max = PAPER_BOUNDS if bounds == "paper" else (DEFAULT_PARAMS.s_max, DEFAULT_PARAMS.a_max)
    assert np.abs(controls[..., 0]).max() <= steer_max and np.abs(controls[..., 1]).max() <= accel_max
    assert np.abs(controls[..., 0]).max() > 0.8 * steer_max  # the check covers large controls
    deriv = lambda q, u: kinematic_bicycle_derivative(q, u, DEFAULT_PARAMS)  # noqa: E731
    resim = np_rollout(step, deriv, test.history[:, -1, :4].astype(np.float64), controls.astype(np.float64), 0.01)[
        :, 1:
    ]
    np.testing.assert_allclose(poses, resim, rtol=0, atol=2e-4)  # float32 network vs float64 simulation
    np.testing.assert_allclose(p.predict(test.history, test.context), poses)


def test_pcmp_dynamics_variants_and_wheelbase_are_used(data):
    test = data["test"]
    base = _random_pcmp()
    poses, controls = base.predict_with_controls(test.history[:50], test.context[:50])
    for dynamics in ("rear", "paper"):
        other = _random_pcmp(dynamics=dynamics, wheelbase=0.5)
        other.module.load_state_dict(base.module.state_dict())
        p2, c2 = other.predict_with_controls(test.history[:50], test.context[:50])
        np.testing.assert_array_equal(c2, controls)  # same intent network
        ref = rollout_loop(
            torch.tensor(test.history[:50, -1, :4], dtype=torch.float64),
            torch.tensor(c2, dtype=torch.float64),
            0.01,
            0.5,
            None,
            dynamics,
        ).numpy()
        np.testing.assert_allclose(p2, ref, atol=2e-4)
        assert np.abs(p2 - poses).max() > 0.05


def test_inputs_predicted_in_pieces_give_the_same_result_bit_for_bit(data):
    p = _random_pcmp()
    test = data["test"]
    poses, controls = p.predict_with_controls(test.history, test.context)
    starts = range(0, len(test), 37)
    pieces = [p.predict_with_controls(test.history[s : s + 37], test.context[s : s + 37]) for s in starts]
    np.testing.assert_array_equal(np.concatenate([a for a, _ in pieces]), poses)
    np.testing.assert_array_equal(np.concatenate([b for _, b in pieces]), controls)
    assert poses.shape == (len(test), 60, 4) and controls.shape == (len(test), 60, 2)


def test_fit_accepts_any_object_with_sample_arrays(data):
    class View:  # e.g. a subset of the benchmark's dataset
        def __init__(self, s):
            self.history, self.context, self.future = s.history, s.context, s.future

    p = predictors.make("pcmp")
    log = p.fit(View(data["train"].subset(slice(0, 300))), View(data["val"]), epochs=1, **FAST)
    assert len(log) == 1 and p.cfg.n_features == 5 and p.cfg.context_dim == 6
    with pytest.raises(TypeError, match="history"):
        Samples.coerce(object())


@pytest.mark.parametrize("name", ["pcmp", "lstm"])
def test_last_pose_frame_makes_predictions_equivariant_to_rigid_motions(name):
    rng = np.random.default_rng(2)
    history = np.zeros((6, 10, 5), dtype=np.float32)
    history[..., 0] = np.cumsum(rng.uniform(0.02, 0.06, (6, 10)), axis=1)
    history[..., 1] = rng.normal(0, 0.01, (6, 10))
    history[..., 2] = rng.normal(0, 0.05, (6, 10))
    history[..., 3] = 5.0
    context = rng.normal(size=(6, 6)).astype(np.float32)
    p = predictors.make(name, n_features=5, context_dim=6)
    angle, shift = 2.0, np.array([300.0, -120.0])
    rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    moved = history.copy()
    moved[..., :2] = history[..., :2] @ rot.T + shift
    moved[..., 2] += angle
    a, b = p.predict(history, context), p.predict(moved, context)
    np.testing.assert_allclose(b[..., :2], a[..., :2] @ rot.T + shift, atol=2e-4)
    np.testing.assert_allclose(b[..., 2:], a[..., 2:] + [angle, 0.0], atol=2e-5)
    world = predictors.make(name, n_features=5, context_dim=6, frame="world")
    assert (
        np.abs(
            world.predict(moved, context)[..., :2] - (world.predict(history, context)[..., :2] @ rot.T + shift)
        ).max()
        > 1e-2
    )


@pytest.mark.parametrize("name", ["pcmp", "lstm"])
def test_the_fast_prediction_path_gives_the_modules_numbers_on_any_thread_count(data, trained, name):
    """The modules' forward pass calls the LSTM op and the MLP's functional ops directly: bit for bit what the
    modules give; `predict` gives the same numbers on any thread count and leaves the caller's setting alone."""
    from predictors.neural import run_mlp

    p, _ = trained[name]  # trained: the BatchNorm running statistics are not the defaults
    test = data["test"]
    h, c = torch.from_numpy(test.history), torch.from_numpy(test.context)
    module, lstm = p.module, p.module.encoder.lstm
    x = torch.randn(len(h), 10, lstm.input_size)
    for train in (True, False):
        lstm.train(train)
        _, (h_n, _) = lstm(x)
        assert torch.equal(module.encoder.final_hidden(x), h_n.transpose(0, 1).reshape(len(h), -1))
    module.eval()
    with torch.no_grad():
        features = module.encoder(h, c)
        assert torch.equal(run_mlp(module.head, features), module.head(features))
    previous = torch.get_num_threads()
    try:
        outs = []
        for threads in (2, 1):
            torch.set_num_threads(threads)
            outs.append([p.predict(test.history[:n], test.context[:n]) for n in (1, 300)])
            assert torch.get_num_threads() == threads
    finally:
        torch.set_num_threads(previous)
    for a, b in zip(*outs, strict=True):
        np.testing.assert_array_equal(a, b)


def test_weighted_l1_has_autograds_gradient_bit_for_bit():
    from predictors.train import weighted_l1

    torch.manual_seed(0)
    weights = torch.tensor([1.0, 0.5, 4.0, 0.0])
    for shape in ((3, 5, 4), (512, 60, 4)):  # small and tiled weights
        pred, target = torch.randn(shape, requires_grad=True), torch.randn(shape)
        target[0, 0] = pred[0, 0].detach()  # |0| has gradient 0
        loss = weighted_l1(pred, target, weights)
        (grad,) = torch.autograd.grad(loss, pred)
        plain = pred.detach().requires_grad_()
        ref = (plain - target).abs().mul(weights).sum() / (shape[0] * shape[1])
        (ref_grad,) = torch.autograd.grad(ref, plain)
        assert torch.equal(loss, ref.detach()) and torch.equal(grad, ref_grad)


# ---------------------------------------------------------------------------------------------------------
# Training
# ---------------------------------------------------------------------------------------------------------


def test_training_lowers_the_loss_and_pcmp_beats_ctrv(data):
    """Across two seeds, a few epochs: PCMP's ADE is well below CTRV's (measured about 0.09 vs 0.20 m)."""
    ctrv = ade(predictors.make("ctrv"), data["test"])
    assert ade(predictors.make("cv"), data["test"]) > ctrv > 0.1  # the track keeps turning
    for seed in (0, 1):
        p = predictors.make("pcmp")
        log = p.fit(data["train"], data["val"], epochs=10, seed=seed, **FAST)
        assert len(log) == 10 and log.horizon == [60] * 10
        assert log.train_loss[-1] < 0.6 * log.train_loss[0]
        assert log.val_loss[log.best_epoch] < 0.6 * log.val_loss[0]
        assert ade(p, data["test"]) < 0.75 * ctrv, (seed, ade(p, data["test"]), ctrv)
        assert 5000 < p.n_parameters < 6000  # the paper's size (about 5.5k)


def test_lstm_baseline_trains(data):
    p = predictors.make("lstm")
    log = p.fit(data["train"], data["val"], epochs=8, lr=1e-2, **FAST)
    assert log.train_loss[-1] < 0.6 * log.train_loss[0]
    assert ade(p, data["test"]) < ade(predictors.make("cv"), data["test"])
    out = p.predict(data["test"].history[:3], data["test"].context[:3])
    np.testing.assert_allclose(out[:, 0, 3], data["test"].future[:3, 0, 3], atol=1.5)  # speed from positions


def test_curriculum_grows_the_loss_horizon():
    paper = TrainConfig(curriculum=True, epochs=350)  # the paper's schedule: one step every 2 epochs
    assert [paper.horizon_at(e, 60) for e in range(7)] == [1, 1, 1, 1, 2, 2, 3]
    assert (paper.horizon_at(118, 60), paper.horizon_at(119, 60), paper.horizon_at(120, 60)) == (59, 59, 60)
    assert all(paper.horizon_at(e, 60) == min(max(e // 2, 1), 60) for e in range(350))
    assert TrainConfig(curriculum=True, curriculum_every=3).horizon_at(9, 60) == 3
    assert TrainConfig().horizon_at(0, 60) == 60


@pytest.mark.parametrize("epochs", [1, 2, 7, 20, 100, 350, 1000])
def test_the_curriculum_reaches_the_full_horizon_whatever_the_epoch_count(epochs):
    """The horizon never shrinks, starts at 1 step and covers all 60 over the last two thirds of training."""
    cfg = TrainConfig(curriculum=True, epochs=epochs)
    schedule = [cfg.horizon_at(e, 60) for e in range(epochs)]
    ramp = round(CURRICULUM_SHARE * epochs)
    assert schedule[0] == (1 if epochs > 1 else 60)
    assert all(b >= a for a, b in zip(schedule, schedule[1:], strict=False))
    full = sum(h == 60 for h in schedule)
    assert schedule[-1] == 60 and full >= epochs - ramp, (epochs, schedule[:10], full)


def test_curriculum_training_uses_the_schedule(data):
    p = predictors.make("pcmp_curriculum")
    small = data["train"].subset(slice(0, 600))
    log = p.fit(small, data["val"], epochs=6, curriculum_every=1, **FAST)
    assert log.horizon == [1, 1, 2, 3, 4, 5]
    assert all(np.isfinite(log.val_loss))


def test_training_is_bit_reproducible_and_the_seed_matters(data):
    small = data["train"].subset(slice(0, 700))
    runs = []
    for seed in (3, 3, 4):
        p = predictors.make("pcmp")
        p.fit(small, data["val"], epochs=2, seed=seed, **FAST)
        runs.append(p)
    assert state_equal(runs[0].module, runs[1].module)
    assert not state_equal(runs[0].module, runs[2].module)
    np.testing.assert_array_equal(runs[0].log.train_loss, runs[1].log.train_loss)


def test_fit_rejects_samples_that_do_not_fit(data):
    p = predictors.make("pcmp", n_features=4, context_dim=6)
    with pytest.raises(ValueError, match="n_features 4"):
        p.fit(data["train"], data["val"], epochs=1, **FAST)
    with pytest.raises(ValueError, match="future"):
        predictors.make("lstm").fit(Samples(data["train"].history), None, **FAST)
    with pytest.raises(RuntimeError, match="fit"):
        predictors.make("pcmp").predict(data["test"].history, data["test"].context)
    with pytest.raises(ValueError, match="context"):
        _random_pcmp().predict(data["test"].history, data["test"].context[:, :3])


# ---------------------------------------------------------------------------------------------------------
# Persistence and resume
# ---------------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def trained(data, tmp_path_factory):
    folder = tmp_path_factory.mktemp("trained")
    out = {}
    for name in ("pcmp", "lstm"):
        p = predictors.make(name)
        p.fit(data["train"].subset(slice(0, 800)), data["val"], epochs=3, **FAST)
        p.save(folder / name)
        out[name] = (p, folder / name)
    return out


@pytest.mark.parametrize("name", ["pcmp", "lstm"])
def test_save_and_load_give_identical_predictions(data, trained, name):
    p, path = trained[name]
    test = data["test"]
    expected = p.predict(test.history, test.context)
    for q in (predictors.load(path), predictors.make(name).load(path)):
        np.testing.assert_array_equal(q.predict(test.history, test.context), expected)
        assert q.log.train_loss == p.log.train_loss
    single = predictors.load(path).predict(test.history[7], test.context[7])
    assert single.shape == (60, 4)
    np.testing.assert_allclose(single[:, :3], expected[7, :, :3], atol=1e-5)  # float32 batch vs single
    np.testing.assert_allclose(single[:, 3], expected[7, :, 3], atol=2e-4)  # LSTM speed: a difference / dt
    files = sorted(f.name for f in path.iterdir())
    assert files == ["config.json", "weights.pt"]


def test_non_learned_predictors_save_and_load(tmp_path, data):
    p = predictors.make("ctrv_paper", horizon=30)
    p.save(tmp_path / "c")
    q = predictors.load(tmp_path / "c")
    assert q.config == p.config and q.name == "ctrv_paper"
    np.testing.assert_array_equal(q.predict(data["test"].history), p.predict(data["test"].history))


def test_a_mismatched_checkpoint_fails_clearly(trained):
    _, path = trained["pcmp"]
    with pytest.raises(CheckpointMismatchError, match=r"mismatching keys: hidden: saved 16 != predictor 32"):
        predictors.make("pcmp", hidden=32).load(path)
    with pytest.raises(
        CheckpointMismatchError,
        match=r"dynamics: saved 'cog' != predictor 'paper'.*"
        r"integrator: saved 'rk4' != predictor 'euler'",
    ):
        predictors.make("pcmp", dynamics="paper", integrator="euler").load(path)
    with pytest.raises(CheckpointMismatchError, match="holds a 'pcmp' predictor, not a 'lstm'"):
        predictors.make("lstm").load(path)
    with pytest.raises(FileNotFoundError, match="no saved predictor"):
        predictors.make("pcmp").load(path / "nothing")
    # training settings are not part of the match: a curriculum run loads into a plain PCMP
    loaded = predictors.make("pcmp_curriculum").load(path)
    assert not loaded.train_config().curriculum


def test_resume_after_an_interruption_equals_an_uninterrupted_run(data, tmp_path):
    train, val = data["train"].subset(slice(0, 900)), data["val"]
    kw = {"epochs": 5, "seed": 7, **FAST}

    def stop_after_epoch_2(epoch, log):
        if epoch == 2:
            raise KeyboardInterrupt

    interrupted = predictors.make("pcmp_curriculum")
    with pytest.raises(KeyboardInterrupt):
        interrupted.fit(
            train, val, checkpoint_dir=tmp_path / "run", callback=stop_after_epoch_2, curriculum_every=1, **kw
        )
    resumed = predictors.make("pcmp_curriculum")
    seen = []
    log = resumed.fit(
        train, val, checkpoint_dir=tmp_path / "run", callback=lambda e, _: seen.append(e), curriculum_every=1, **kw
    )
    assert seen == [3, 4]  # epochs 0-2 came from the checkpoint
    straight = predictors.make("pcmp_curriculum")
    ref = straight.fit(train, val, checkpoint_dir=tmp_path / "straight", curriculum_every=1, **kw)
    assert state_equal(resumed.module, straight.module)
    assert (log.train_loss, log.val_loss, log.horizon) == (ref.train_loss, ref.val_loss, ref.horizon)
    last = torch.load(tmp_path / "run" / "last.pt", weights_only=True)
    best = torch.load(tmp_path / "run" / "best.pt", weights_only=True)
    assert last["epoch"] == 4 and best["epoch"] == ref.best_epoch
    # a finished run resumes to the same result without training
    again = predictors.make("pcmp_curriculum")
    again.fit(
        train, val, checkpoint_dir=tmp_path / "run", callback=lambda e, _: seen.append(e), curriculum_every=1, **kw
    )
    assert seen == [3, 4] and state_equal(again.module, straight.module)
    # another configuration must not silently continue this run
    with pytest.raises(ValueError, match="another model config, training config or data"):
        predictors.make("pcmp_curriculum").fit(train, val, checkpoint_dir=tmp_path / "run", lr=0.1, **kw)
    with pytest.warns(UserWarning, match="earlier run .* was moved to .*previous-1"):  # starting over keeps it
        predictors.make("pcmp_curriculum").fit(
            train, val, checkpoint_dir=tmp_path / "run", resume=False, lr=0.1, epochs=1, **FAST
        )
    assert (tmp_path / "run" / "previous-1" / "last.pt").is_file()


@pytest.mark.parametrize("name", ["pcmp", "lstm"])
def test_dropped_inputs_do_not_reach_the_network_and_the_others_do(data, tmp_path, name):
    p = predictors.make(name, drop_inputs=["d", "s"])
    p.fit(data["train"].subset(slice(0, 400)), None, epochs=2, **FAST)
    history, context = data["test"].history[:64].copy(), data["test"].context[:64].copy()
    before = p.predict(history, context)
    history[..., 4] += np.random.default_rng(0).normal(0.0, 1.0, history.shape[:2])  # another offset d
    context[:, -1] += 123.0  # another Frenet s
    assert np.array_equal(p.predict(history, context), before)
    module = p.module.eval()
    with torch.no_grad():
        ours = module(torch.from_numpy(history), torch.from_numpy(context)).numpy()
    np.testing.assert_allclose(ours, before, rtol=1e-5, atol=1e-5)  # the torch module hides them too (float32)
    context[:, 0] += 0.5  # a curvature look-ahead is still seen
    assert not np.allclose(p.predict(history, context), before)
    p.save(tmp_path / "p")
    loaded = predictors.make(name, drop_inputs=["d", "s"]).load(tmp_path / "p")
    assert np.array_equal(loaded.predict(history, context), p.predict(history, context))
    with pytest.raises(CheckpointMismatchError):  # dropping inputs changes what the weights mean
        predictors.make(name).load(tmp_path / "p")


def test_drop_inputs_rejects_unknown_names_and_unstandardised_inputs():
    with pytest.raises(ValueError, match=r"unknown inputs \['speed'\].*'curvature', 's'"):
        predictors.make("pcmp", drop_inputs=["speed"])
    with pytest.raises(ValueError, match="string 'd'"):
        predictors.make("pcmp", drop_inputs="d")
    with pytest.raises(ValueError, match="needs standardize=True"):
        predictors.make("lstm", drop_inputs=["s"], standardize=False)


def test_offset_shift_moves_each_windows_offset_by_one_draw_and_nothing_else():
    n, shift = 4000, 0.3
    history = torch.randn(n, 10, 5)
    batch = noisy_history(history, torch.arange(n), 0.0, torch.Generator().manual_seed(0), offset_shift=shift)
    moved = batch[..., 4] - history[..., 4]
    assert torch.equal(batch[..., :4], history[..., :4])
    torch.testing.assert_close(moved, moved[:, :1].expand(-1, 10))  # one shift per window, at every step
    # the sample std of n normal draws has a standard error of sigma / sqrt(2 n): 5 of them
    assert float(moved[:, 0].std()) == pytest.approx(shift, rel=5 / (2 * n) ** 0.5)
    assert abs(float(moved[:, 0].mean())) < 5 * shift / n**0.5
    with pytest.raises(ValueError, match="offset_shift must be finite and >= 0"):
        TrainConfig(offset_shift=-0.1)


def test_training_flushes_subnormals_and_leaves_the_callers_settings_as_they_were(data):
    subnormal = torch.tensor([1e-39])  # below float32's smallest normal, 1.2e-38
    flushed_in_training = []
    previous_threads = torch.get_num_threads()
    predictors.make("pcmp").fit(
        data["train"].subset(slice(0, 300)),
        None,
        epochs=2,
        num_threads=1,
        callback=lambda epoch, log: flushed_in_training.append(float(subnormal * 1.0) == 0.0),
        **FAST,
    )
    assert flushed_in_training == [True, True]
    assert float(subnormal * 1.0) > 0.0  # torch's default again: the caller's arithmetic is unchanged
    assert torch.get_num_threads() == previous_threads


@pytest.mark.parametrize("keep", ["best", "last"])
def test_the_predictor_ends_with_the_best_or_the_last_weights(data, keep):
    p = predictors.make("pcmp")

    def spoil_after_epoch_3(epoch, log):  # saturate every control: the last epoch cannot be the best
        if epoch == 3:
            with torch.no_grad():
                p.module.head[-1].bias += 8.0

    log = p.fit(
        data["train"].subset(slice(0, 600)), data["val"], epochs=5, keep=keep, callback=spoil_after_epoch_3, **FAST
    )
    assert log.best_epoch < 4 and log.val_loss[-1] > 2 * log.best_val_loss
    weights = torch.tensor(p.train_config().loss_weights)
    final = evaluate(p.module, data["val"], weights, 60)
    assert final == pytest.approx(log.best_val_loss if keep == "best" else log.val_loss[-1], rel=1e-5)


def test_vehicle_params_are_the_source_of_the_vehicle_bounds():
    p = predictors.make("pcmp", bounds="vehicle")
    assert p.bounds == (VehicleParams().s_max, VehicleParams().a_max)
    assert predictors.make("pcmp").bounds == PAPER_BOUNDS
