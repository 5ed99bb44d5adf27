"""Live prediction inputs equal the dataset's samples, and a predictor runs on a live simulation."""

import numpy as np
import pytest

import predictors
from benchmarks.dataset import DatasetConfig, load_dataset
from f1race_env.controllers import DriverBatch, DriverSpec
from f1race_env.history import PoseHistory
from f1race_env.racelines import make_raceline
from f1race_env.sim import RaceSim, states_on_path
from f1race_env.track import Track

CIRCLE = Track.circle(15.0, width=2.2, name="circle15")


def test_live_inputs_equal_the_dataset_samples(tmp_path):
    cfg = DatasetConfig(track=CIRCLE, laps=0.5, lines=("center", "race"), drivers=("stanley",), speeds=(0.85,))
    ds = load_dataset(cfg, cache_dir=tmp_path, dtype=np.float64)
    checked = 0
    for i in range(0, len(ds), 7):
        trace = ds.trace(int(ds.meta["trace"][i]))
        start = int(ds.meta["start"][i])
        live = PoseHistory(CIRCLE, n_cars=1, length=cfg.history, curvature_distances=cfg.curvature_distances)
        for row in trace[start : start + cfg.history]:
            live.push(row[None, :4], row[None, 4], row[None, 5])
        history, context = live.inputs()
        np.testing.assert_allclose(history[0], ds.history[i], rtol=0, atol=1e-6)
        np.testing.assert_allclose(context[0], ds.context[i], rtol=1e-6, atol=1e-6)
        checked += 1
    assert checked > 10


def test_a_predictor_runs_on_live_cars():
    """CTRV fed from a running RaceSim predicts the next 0.6 s of two scripted cars within a few cm."""
    line = make_raceline(CIRCLE, "center")
    drivers = DriverBatch([DriverSpec(line, "pure_pursuit", 0.6), DriverSpec(line, "stanley", 0.6)])
    sim = RaceSim(CIRCLE, 2)
    sim.reset(states_on_path(CIRCLE, np.array([0.0, 30.0]), 0.0, 3.0))
    drivers.reset(sim.state)
    live = PoseHistory(CIRCLE, n_cars=2)
    predictor = predictors.make("ctrv")
    errors = []
    for _ in range(5):
        for _ in range(300):  # settle, then record the last 10 steps
            sim.step(drivers.act(sim.state))
            live.push_sim(sim)
        history, context = live.inputs()
        future = predictor.predict(history, context)
        assert future.shape == (2, 60, 4) and future.dtype == np.float32
        truth = []
        for _ in range(60):
            sim.step(drivers.act(sim.state))
            live.push_sim(sim)
            truth.append(sim.poses[:, :2])
        errors.append(np.linalg.norm(future[:, :, :2] - np.stack(truth, axis=1), axis=-1).mean())
    assert not sim.crashed.any()
    assert np.mean(errors) < 0.1, errors


def test_inputs_before_the_buffer_is_full_are_refused():
    live = PoseHistory(CIRCLE, n_cars=1)
    live.push(np.zeros((1, 4)), np.zeros(1), np.zeros(1))
    with pytest.raises(RuntimeError, match="10 steps"):
        live.inputs()
