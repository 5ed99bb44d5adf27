"""Gymnasium F1Race-v0: registration, Gymnasium's and SB3's env checkers, opponents drawn from the seed (on all
four standard lines), following and merging without crashes, info for predictors, episode end, bad input,
generated tracks by name, shared code with the ParallelEnv."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env

import f1race_env
from f1race_env.controllers import line_offsets, merge_speed_limits
from f1race_env.core import race_line
from f1race_env.parallel import RaceParallelEnv
from f1race_env.racelines import RACELINE_KINDS
from f1race_env.sim import RaceSim, states_on_path
from f1race_env.single import DEFAULT_OPPONENT_LINES, F1RaceEnv
from f1race_env.tracks import get_track
from f1race_env.vehicle import PSI, VehicleParams


def _checker_warnings(caught):
    return [str(w.message) for w in caught if "racelines" not in str(w.filename)]


def test_both_ids_make_the_env_with_a_time_limit():
    for env_id in ("F1Race-v0", "f1race_env:F1Race-v0"):
        env = gym.make(env_id)
        assert isinstance(env.unwrapped, F1RaceEnv)
        assert env.spec.max_episode_steps == 1200  # decisions at 20 Hz: 60 s
        assert env.unwrapped.config.action_repeat == 5 and env.metadata["render_fps"] == 20
        env.close()


def test_gymnasium_check_env(monkeypatch):
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")  # the checker also makes a render_mode="human" env
    env = gym.make("F1Race-v0", n_opponents=2, render_size=(96, 96))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        gym_check_env(env.unwrapped)
    assert not [m for m in _checker_warnings(caught) if "precision" not in m], _checker_warnings(caught)


def test_gymnasium_check_env_with_lidar_dict_observation():
    env = gym.make("F1Race-v0", n_opponents=1, observation="dict", lidar={"n_beams": 45})
    gym_check_env(env.unwrapped, skip_render_check=True)


def test_stable_baselines3_check_env():
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    for env in (gym.make("F1Race-v0", n_opponents=2), gym.make("F1Race-v0", observation="state+lidar")):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            sb3_check_env(env, warn=True)  # the gym.make'd env, wrappers included, as SB3 trains on it
        assert not _checker_warnings(caught), _checker_warnings(caught)


def test_time_limit_truncates():
    env = gym.make("F1Race-v0", max_episode_steps=5, n_opponents=1)
    env.reset(seed=0)
    for k in range(5):
        _, reward, terminated, truncated, _ = env.step(np.array([0.0, 0.0], np.float32))
        assert isinstance(reward, float) and terminated is False
        assert truncated == (k == 4)


def test_opponents_are_drawn_from_the_seed():
    env = F1RaceEnv(n_opponents=3)

    def draw(seed):
        env.reset(seed=seed)
        return [(s.kind, s.line.name, s.speed_factor) for s in env.opponent_specs], env.sim.state.copy()

    specs_a, states_a = draw(11)
    specs_b, states_b = draw(11)
    assert specs_a == specs_b
    np.testing.assert_array_equal(states_a, states_b)
    draws = {tuple(draw(seed)[0]) for seed in range(8)}
    assert len(draws) > 1
    kinds = {k for d in draws for (k, _, _) in d}
    assert kinds == {"pure_pursuit", "stanley"}


def test_info_carries_fresh_opponent_states_for_a_predictor():
    env = F1RaceEnv(n_opponents=2)
    _, info0 = env.reset(seed=0)
    keys = {
        "lap",
        "progress",
        "lap_times",
        "collided",
        "off_track",
        "crashed",
        "time",
        "ego_state",
        "opponent_states",
        "opponent_poses",
        "opponent_active",
        "opponent_progress",
    }
    assert keys <= set(info0)
    _, _, _, _, info1 = env.step(np.array([0.0, 0.5], np.float32))
    _, _, _, _, info2 = env.step(np.array([0.0, 0.5], np.float32))
    assert info2["opponent_states"].shape == (2, 7) and info2["opponent_poses"].shape == (2, 4)
    np.testing.assert_array_equal(info2["opponent_states"], env.sim.state[1:])
    np.testing.assert_array_equal(info2["opponent_poses"][:, 3], env.sim.state[1:, 3])
    for key in ("ego_state", "opponent_states", "opponent_poses", "opponent_active", "opponent_progress"):
        assert not np.shares_memory(info1[key], info2[key])
        assert not np.shares_memory(info2[key], env.sim.state)
    assert info2["opponent_progress"].min() > 0.0  # the scripted opponents drive off
    assert info2["time"] == pytest.approx(2 * 5 * 0.01)  # two decisions of 5 simulator steps


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_scripted_opponents_race_without_crashing_into_each_other_or_a_parked_ego(seed):
    env = F1RaceEnv(n_opponents=4, start="random", max_steps=None)
    env.reset(seed=seed)
    for _ in range(1500):  # the ego car parks where it starts; the opponents pass it or queue behind it
        _, _, terminated, _, info = env.step(np.array([0.0, -1.0], np.float32))
        assert not terminated
    assert not env.sim.crashed.any()
    assert info["opponent_active"].all()
    moving = [k for k, s in enumerate(env.opponent_specs) if s.line.name != "center"]
    assert info["opponent_progress"][moving].min() > 30.0


@pytest.mark.parametrize(("track", "seed"), [("sweeper", 17), ("chicane", 10), ("chicane", 21), ("chicane", 22)])
def test_opponents_on_crossing_lines_do_not_collide_side_by_side(track, seed):
    """Grid starts in which a car on the race line and one on another line, level with each other, met where
    the lines cross (they collided with straight-ahead following alone)."""
    env = F1RaceEnv(track, n_opponents=4, max_steps=None)
    env.reset(seed=seed)
    assert "race" in [spec.line.name for spec in env.opponent_specs]
    for _ in range(1000):
        env.step(np.array([0.0, -1.0], np.float32))
    assert not env.sim.crashed.any()


def test_merge_speed_limits_make_the_car_behind_yield():
    track, vehicle = get_track("sweeper"), VehicleParams()
    lines = {k: race_line(track, k, vehicle) for k in ("race", "left", "right")}
    offsets = np.stack([line_offsets(lines[k]) for k in ("race", "left", "right")])
    # the race line runs 1 m right of the left line at s = 45 m and crosses it at s = 52.7 m
    assert abs(np.interp(45.0, track.s_grid, offsets[0] - offsets[1])) > 0.9
    sim = RaceSim(track, 3, vehicle=vehicle)
    rows = np.array([1, 2])

    def caps(placed, line_of):
        """Cars (centerline s, line name or None for a line-less car at d = 0, speed); caps of cars 1, 2."""
        states = []
        for s_center, name, v in placed:
            path = track if name is None else lines[name].path
            s_on = path.to_frenet(track.position(s_center))[0]
            states.append(states_on_path(path, np.array([s_on]), 0.0, v)[0])
        sim.reset(np.array(states))
        return merge_speed_limits(sim, rows, np.array(line_of), offsets, vehicle.length)

    ego_far = (200.0, None, 0.0)
    behind, ahead = caps([ego_far, (45.0, "race", 6.0), (44.8, "left", 6.0)], [-1, 0, 1])
    assert np.isinf(behind) and ahead < 5.0  # car 2, 0.2 m behind, yields; car 1 goes on
    first, second = caps([ego_far, (44.8, "race", 6.0), (45.0, "left", 6.0)], [-1, 0, 1])
    assert first < 5.0 and np.isinf(second)
    # lines that never come close (left and right, 1 m apart): side by side is fine
    assert np.isinf(caps([ego_far, (45.0, "right", 6.0), (44.8, "left", 6.0)], [-1, 2, 1])).all()
    # a line-less car (the ego) parked on the follower's line 3 m ahead: stop behind it, FOLLOW_GAP clear
    cap = caps([(103.0, "race", 0.0), (100.0, "race", 6.0), (30.0, "left", 6.0)], [-1, 0, 1])
    assert cap[0] == pytest.approx(2.0 * (sim.s[0] - sim.s[1] - vehicle.length - 0.6)) and np.isinf(cap[1])


def test_default_opponent_lines_are_all_four_standard_lines():
    assert DEFAULT_OPPONENT_LINES == RACELINE_KINDS
    env = F1RaceEnv(n_opponents=3)
    assert env.opponent_lines == RACELINE_KINDS
    used = set()
    for seed in range(6):
        env.reset(seed=seed)
        used |= {spec.line.name for spec in env.opponent_specs}
    assert used == set(RACELINE_KINDS)


def test_generated_track_by_name():
    env = gym.make("F1Race-v0", track="generated-3", n_opponents=2)
    obs, info = env.reset(seed=0)
    assert env.unwrapped.track.name == "generated-3" and env.observation_space.contains(obs)
    obs, reward, *_ = env.step(np.array([0.0, 0.5], np.float32))
    assert np.isfinite(reward) and info["opponent_states"].shape == (2, 7)
    env.close()


def test_without_following_scripted_opponents_do_crash():
    crashes = 0
    for seed in range(4):
        env = F1RaceEnv(n_opponents=4, start="random", max_steps=None, opponent_follow=False)
        env.reset(seed=seed)
        for _ in range(1500):
            env.step(np.array([0.0, -1.0], np.float32))
        crashes += int(env.sim.crashed.any())
    assert crashes > 0


def test_ego_crash_terminates_with_penalty():
    env = F1RaceEnv(n_opponents=1)
    states = states_on_path(env.track, np.array([12.0, 2.0]), np.array([0.7, 0.0]))
    states[0, PSI] += 0.5
    env.reset(seed=0, options={"states": states})
    for _ in range(300):
        _, reward, terminated, truncated, info = env.step(np.array([0.0, 0.0], np.float32))
        if terminated:
            break
    assert terminated and not truncated and info["crashed"] and info["off_track"]
    assert reward < -5.0


def test_observation_matches_the_parallel_env_core():
    single = F1RaceEnv(n_opponents=1, start="grid", action_repeat=1)
    par = RaceParallelEnv(n_cars=2, start="grid")
    obs_single, _ = single.reset(seed=0)
    obs_par, _ = par.reset(seed=0, options={"states": single.sim.state})
    for _ in range(50):
        action = np.array([0.1, 0.3], np.float32)
        obs_single, reward_single, *_ = single.step(action)
        opponent = single.core.normalize(single.inputs[1])
        obs_par, reward_par, *_ = par.step({"car_0": action, "car_1": opponent})
    assert reward_single == reward_par["car_0"]
    np.testing.assert_array_equal(obs_single, obs_par["car_0"])
    assert single.observation_space == par.observation_space("car_0")
    assert single.action_space == par.action_space("car_0")


def test_bad_input():
    env = F1RaceEnv(n_opponents=1)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="ego car.*nan"):
        env.step(np.array([np.nan, 0.0], np.float32))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3, np.float32))
    with pytest.raises(ValueError, match="opponent_lines"):
        F1RaceEnv(opponent_lines=("fast",))
    with pytest.raises(ValueError, match="sweeper"):
        F1RaceEnv(track="nowhere")


def test_out_of_range_action_is_clipped():
    def run(action):
        env = F1RaceEnv(n_opponents=0)
        env.reset(seed=0)
        for _ in range(30):
            obs, *_ = env.step(np.asarray(action, np.float32))
        return obs

    np.testing.assert_array_equal(run([3.0, 2.0]), run([1.0, 1.0]))
    assert not np.array_equal(run([0.0, 1.0]), run([1.0, 1.0]))


def test_rgb_array_render_and_overlay():

    class Probe:
        calls = 0

        def draw(self, canvas):
            Probe.calls += 1

    env = gym.make("F1Race-v0", n_opponents=1, render_mode="rgb_array", render_size=(100, 80))
    env.reset(seed=0)
    env.unwrapped.set_overlays([Probe()])
    frame = env.render()
    assert frame.shape == (80, 100, 3) and frame.dtype == np.uint8 and Probe.calls == 1
    env.close()


def test_package_exports():
    assert callable(f1race_env.parallel_env) and callable(f1race_env.env)
