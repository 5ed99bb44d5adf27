"""The prediction observation wrappers: exact features from the predictor, noise, slots, checkers, the oracle."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test

import f1race_env
import predictors
from f1race_env.layout import HORIZON
from f1race_env.predictions import ParallelPredictionObservation, PredictionObservation, TrueFuture, nearest_cars

ACTION = np.array([0.0, 0.7], np.float32)


class ConstantRegions:
    """A duck-typed calibration: the same rectangle half-widths, growing with the step, for every prediction."""

    def region(self, prediction, last_pose):
        grow = 0.01 * np.arange(1, HORIZON + 1)[None, :, None]
        upper = np.broadcast_to(grow * np.array([2.0, 1.0]), (len(prediction), HORIZON, 2))
        return type("Region", (), {"lower": -upper, "upper": upper})()


def _wrapped(predictor=None, **kw):
    env = gym.make("F1RaceOvertake-v0")
    return PredictionObservation(env, predictor or predictors.make("ctrv"), **kw)


def test_the_features_are_the_predictor_on_the_noisy_history_bit_for_bit():
    ctrv = predictors.make("ctrv")
    env = _wrapped(ctrv, regions=ConstantRegions())
    obs, info = env.reset(seed=3)
    base_size = env.env.observation_space.shape[0]
    for _ in range(15):
        obs, *_, info = env.step(ACTION)
        found = info["predictions"]
        again = ctrv.predict(found["history"], found["context"])
        np.testing.assert_array_equal(again, found["trajectories"])
        half = ConstantRegions().region(again, None).upper
        me = env.unwrapped.sim.state[0, [0, 1, 4]]
        want = env.layout.features(me, again, half, len(found["cars"]))
        np.testing.assert_array_equal(obs[base_size:], want)
        assert env.observation_space.contains(obs)


def test_the_inputs_are_the_recorded_poses_plus_the_datasets_sensor_noise():
    env = _wrapped(sigma=0.01)
    env.reset(seed=0)
    residuals = []
    for _ in range(60):
        *_, info = env.step(ACTION)
        found = info["predictions"]
        clean, context = env.unwrapped.core.history.inputs()
        np.testing.assert_array_equal(found["context"], context[found["cars"]])
        diff = found["history"].astype(np.float64) - clean[found["cars"]]
        np.testing.assert_array_equal(diff[..., 4], 0.0)  # no noise on the offset d
        residuals.append(diff[..., :4].reshape(-1))
    noise = np.concatenate(residuals)
    n = noise.size
    # float32 rounding of poses ~1e3 m away adds < 1e-4 m; the sample std of n normals has relative SE 1/sqrt(2n)
    assert abs(noise.std() / 0.01 - 1.0) < 5.0 / np.sqrt(2 * n) + 0.02
    assert abs(noise.mean()) < 5.0 * 0.01 / np.sqrt(n)


def test_the_slots_are_the_base_observations_nearest_cars_and_empty_ones_are_padded():
    env = _wrapped()
    obs, _ = env.reset(seed=5)
    base = env.unwrapped
    names = base.feature_names
    for _ in range(10):
        obs, *_, info = env.step(ACTION)
    cars = info["predictions"]["cars"]
    np.testing.assert_array_equal(cars, nearest_cars(base.sim.state, base.sim.active, 0, 3, 20.0))
    features = obs[len(names) :].reshape(3, -1, 2)
    for slot in range(3):
        present = obs[names.index(f"opp{slot}_present")]
        if slot < len(cars):
            assert present == 1.0
            dx, dy = obs[names.index(f"opp{slot}_dx")], obs[names.index(f"opp{slot}_dy")]
            assert np.hypot(features[slot, 0, 0] - dx, features[slot, 0, 1] - dy) < 1.0  # 0.1 s ahead
        else:
            assert present == 0.0
            np.testing.assert_array_equal(features[slot], np.tile([20.0, 0.0], (6, 1)))


def test_the_wrapped_env_passes_the_checkers_and_is_deterministic():
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    check_env(_wrapped(regions=ConstantRegions()), skip_render_check=True)
    sb3_check_env(_wrapped())
    runs = []
    for _ in range(2):
        env = _wrapped()
        obs, _ = env.reset(seed=11)
        trace = [obs]
        for _ in range(30):
            trace.append(env.step(ACTION)[0])
        runs.append(np.stack(trace))
    np.testing.assert_array_equal(runs[0], runs[1])


def test_the_base_observation_is_unchanged():
    wrapped = _wrapped()
    plain = gym.make("F1RaceOvertake-v0")
    obs_w, _ = wrapped.reset(seed=2)
    obs_p, _ = plain.reset(seed=2)
    for _ in range(20):
        n = len(obs_p)
        np.testing.assert_array_equal(obs_w[:n], obs_p)
        obs_w, r_w, *_ = wrapped.step(ACTION)
        obs_p, r_p, *_ = plain.step(ACTION)
        assert r_w == r_p


def test_the_cost_is_counted_and_reported_when_asked():
    env = _wrapped(timing=True)
    env.reset(seed=0)
    *_, info = env.step(ACTION)
    assert info["prediction_seconds"] > 0 and env.calls == 2 and env.seconds >= info["prediction_seconds"]


def test_the_oracle_is_the_true_future_while_the_ego_car_holds_its_command():
    env = _wrapped(TrueFuture(), sigma=0.0)
    env.reset(seed=1)
    *_, info = env.step(ACTION)
    cars, predicted = info["predictions"]["cars"], info["predictions"]["trajectories"]
    assert len(cars) >= 1
    sim = env.unwrapped.sim
    actual = []
    for _ in range(HORIZON // 5):
        env.step(ACTION)
        actual.append(sim.poses[cars])
    np.testing.assert_array_equal(np.stack(actual, axis=1), predicted[:, 4::5])


def test_bad_arguments_are_named():
    with pytest.raises(TypeError, match="predict"):
        _wrapped(object())
    with pytest.raises(ValueError, match="every"):
        _wrapped(every=0)
    with pytest.raises(ValueError, match="sigma"):
        _wrapped(sigma=-1.0)
    with pytest.raises(ValueError, match="flat Box"):
        PredictionObservation(gym.make("F1Race-v0", observation="dict"), predictors.make("cv"))


def test_the_parallel_wrapper_passes_the_api_test_and_predicts_once_per_decision():
    def make():
        par = f1race_env.parallel_env(n_cars=3, start="random", max_cycles=40, action_repeat=5)
        return ParallelPredictionObservation(par, predictors.make("cv"), regions=ConstantRegions())

    parallel_api_test(make(), num_cycles=30)
    env = make()
    observations, _ = env.reset(seed=0)
    for _ in range(5):
        observations, *_ = env.step({a: ACTION for a in env.agents})
    assert env.calls == 6
    base = env.unwrapped
    names = base.feature_names
    seen = 0
    for agent in env.agents:
        obs = observations[agent]
        assert env.observation_space(agent).contains(obs)
        k = base.possible_agents.index(agent)
        cars = nearest_cars(base.sim.state, base.sim.active, k, 3, 20.0)
        features = obs[len(names) :].reshape(3, 6, 4)  # (slot, step, dx dy + 2 half-widths)
        for slot in range(len(cars)):
            dx, dy = obs[names.index(f"opp{slot}_dx")], obs[names.index(f"opp{slot}_dy")]
            assert np.hypot(features[slot, 0, 0] - dx, features[slot, 0, 1] - dy) < 1.0  # in the agent's frame
            np.testing.assert_allclose(features[slot, :, 2:], 0.01 * np.arange(10, 61, 10)[:, None] * [2.0, 1.0])
            seen += 1
        for slot in range(len(cars), 3):
            np.testing.assert_array_equal(features[slot], np.tile([20.0, 0.0, 0.0, 0.0], (6, 1)))
    assert seen >= 1
