"""The control rate (`action_repeat`) and the pose history the envs record for predictors."""

import numpy as np
import pytest

import f1race_env
from f1race_env.single import F1RaceEnv

ACTIONS = [np.array([0.2, 0.6], np.float32), np.array([-0.1, 0.8], np.float32)]


def _parallel(repeat, **kw):
    return f1race_env.parallel_env(**{"n_cars": 2, "start": "grid", "action_repeat": repeat, **kw})


def test_a_held_step_is_the_same_as_repeating_the_action():
    k = 5
    held, fine = _parallel(k), _parallel(1)
    held.reset(seed=3)
    fine.reset(seed=3)
    for t in range(12):
        actions = {"car_0": ACTIONS[t % 2], "car_1": ACTIONS[(t + 1) % 2]}
        obs, rewards, *_, infos = held.step(actions)
        total = {a: 0.0 for a in actions}
        terms = {a: {} for a in actions}
        for _ in range(k):
            obs_f, rewards_f, *_, infos_f = fine.step(actions)
            for a in actions:
                total[a] += rewards_f[a]
                for name, value in infos_f[a]["reward_terms"].items():
                    terms[a][name] = terms[a].get(name, 0.0) + value
        np.testing.assert_array_equal(held.sim.state, fine.sim.state)
        for a in actions:
            np.testing.assert_array_equal(obs[a], obs_f[a])
            assert rewards[a] == total[a]
            assert infos[a]["reward_terms"] == pytest.approx(terms[a], abs=1e-12)
    assert held.sim.step_count == 12 * k


def test_max_steps_counts_decisions():
    env = _parallel(5, max_steps=3)
    env.reset(seed=0)
    for t in range(3):
        *_, truncations, _ = env.step({a: ACTIONS[0] for a in env.agents})
        assert all(truncations.values()) == (t == 2)
    assert env.sim.step_count == 15 and env.agents == []


def test_a_crash_ends_the_decision_on_the_step_it_happens():
    def run(repeat):
        env = F1RaceEnv(n_opponents=0, start="grid", action_repeat=repeat, track="hairpin")
        env.reset(seed=0)
        for decisions in range(1, 2000):
            *_, terminated, truncated, info = env.step(np.array([1.0, 1.0], np.float32))  # full lock, full speed
            if terminated:
                return decisions, env.sim.step_count, info
        raise AssertionError("the car never hit the wall")

    fine_decisions, fine_steps, fine_info = run(1)
    held_decisions, held_steps, held_info = run(7)
    assert fine_info["crashed"] and held_info["crashed"]
    assert held_steps == fine_steps  # no simulator step after the crash
    assert held_decisions == -(-fine_steps // 7)


def test_render_fps_is_the_decision_rate():
    assert F1RaceEnv().metadata["render_fps"] == 20
    assert F1RaceEnv(action_repeat=1).metadata["render_fps"] == 100
    assert F1RaceEnv(action_repeat=3).metadata["render_fps"] == pytest.approx(100 / 3)
    assert F1RaceEnv.metadata["render_fps"] == 50  # the class default stays as declared


def test_the_pose_history_holds_every_simulator_step_of_the_decisions():
    env = _parallel(4)
    history = env.unwrapped.core.record_history(10)
    env.reset(seed=1)
    fine = _parallel(1)
    fine.reset(seed=1)
    poses, ds, s = [], [], []
    for t in range(3):
        actions = {"car_0": ACTIONS[t % 2], "car_1": ACTIONS[0]}
        env.step(actions)
        for _ in range(4):
            fine.step(actions)
            poses.append(fine.sim.poses)
            ds.append(fine.sim.d.copy())
            s.append(fine.sim.s.copy())
    hist, context = history.inputs()
    want = np.concatenate([np.stack(poses[-10:], axis=1), np.stack(ds[-10:], axis=1)[..., None]], axis=2)
    np.testing.assert_array_equal(hist, want.astype(np.float32))
    np.testing.assert_allclose(context[:, -1], s[-1].astype(np.float32))


def test_the_history_starts_with_a_constant_velocity_past():
    env = _parallel(1, start="random")
    history = env.unwrapped.core.record_history(10)
    env.reset(seed=2, options={"start": "random"})
    sim = env.unwrapped.sim
    states = sim.state.copy()
    states[:, 3] = [4.0, 0.0]  # car 0 at 4 m/s, car 1 at rest
    env.reset(seed=2, options={"states": states})
    hist, _ = history.inputs()
    np.testing.assert_allclose(hist[:, -1, :4], sim.poses, atol=1e-5)
    step = np.diff(hist[0, :, :2], axis=0)  # metres per 0.01 s along the heading
    heading = np.array([np.cos(states[0, 4]), np.sin(states[0, 4])])
    np.testing.assert_allclose(step, np.tile(0.04 * heading, (9, 1)), atol=1e-5)
    np.testing.assert_array_equal(hist[1], np.repeat(hist[1, -1:], 10, axis=0))  # a car at rest stood still
    np.testing.assert_allclose(
        hist[:, :, 4], sim.track.to_frenet(hist[:, :, :2].reshape(-1, 2))[1].reshape(2, 10), atol=1e-5
    )


def test_action_repeat_is_validated():
    with pytest.raises(ValueError, match="action_repeat must be an integer >= 1, got 0"):
        F1RaceEnv(action_repeat=0)
