"""The race layer: RaceConfig, RaceCore.step -> StepResult, named reward terms, and what the envs make of them."""

import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest

import f1race_env
from f1race_env.config import FIELD_NAMES, RaceConfig
from f1race_env.core import RaceCore, StepResult
from f1race_env.path import ClosedPath
from f1race_env.racelines import make_raceline
from f1race_env.rewards import REWARD_TERMS, RewardConfig, Transition, weighted_terms
from f1race_env.sim import states_on_path
from f1race_env.single import F1RaceEnv
from f1race_env.track import Track
from f1race_env.validation import check_int


# --- the config -------------------------------------------------------------------------------------------
def test_config_is_frozen_validated_and_replaced_by_keyword():
    config = RaceConfig(n_cars=3, reward={"collision": 5}, lidar={"n_beams": 30}, observation="lidar")
    assert config.reward == RewardConfig(collision=5.0) and config.lidar.n_beams == 30
    with pytest.raises(AttributeError):
        config.n_cars = 4
    other = config.replace(laps=3)
    assert other.laps == 3 and other.n_cars == 3 and config.laps == 1
    with pytest.raises(TypeError, match="unknown race option 'lapz'"):
        config.replace(lapz=3)


@pytest.mark.parametrize(
    ("field", "value", "error"),
    [
        ("n_cars", 0, ValueError),
        ("n_cars", 2.5, ValueError),
        ("n_cars", True, ValueError),
        ("laps", -1, ValueError),
        ("max_steps", 0, ValueError),
        ("steer_delay", -1, ValueError),
        ("dt", 0.0, ValueError),
        ("dt", float("nan"), ValueError),
        ("max_speed", 50.0, ValueError),
        ("observation", "pixels", ValueError),
        ("crash_mode", "bounce", ValueError),
        ("start", "rolling", ValueError),
        ("integrator", "rk5", ValueError),
        ("action_type", "torque", ValueError),
        ("observed_opponents", -1, ValueError),
        ("opponent_range", 0.0, ValueError),
        ("curvature_distances", (1.0, -1.0), ValueError),
        ("start_line", "fast", ValueError),
        ("reward", {"speed": 1.0}, ValueError),
        ("reward_fn", 3, TypeError),
        ("vehicle", "f1tenth", TypeError),
        ("track", 3, TypeError),
    ],
)
def test_a_bad_field_raises_naming_it(field, value, error):
    with pytest.raises(error, match=field if field not in ("reward",) else "reward terms"):
        RaceConfig(**{field: value})


def test_lidar_settings_need_a_lidar_observation():
    with pytest.raises(ValueError, match="LiDAR"):
        RaceConfig(lidar={"n_beams": 10})


def test_every_field_has_a_docstring():
    import ast
    import inspect

    from f1race_env import config as module

    tree = ast.parse(inspect.getsource(module.RaceConfig))
    body = tree.body[0].body
    documented = {
        node.target.id
        for node, doc in zip(body, body[1:], strict=False)
        if isinstance(node, ast.AnnAssign) and isinstance(doc, ast.Expr)
    }
    assert documented == set(FIELD_NAMES)


def test_check_int_has_one_rule():
    assert check_int("k", 3, 1) == 3 and check_int("k", np.int64(2), 0) == 2 and check_int("k", 4.0, 0) == 4
    assert check_int("k", None, 1, allow_none=True) is None
    for bad in (0, 1.5, True, None, "2", float("inf")):
        with pytest.raises(ValueError, match="k must be an integer >= 1"):
            check_int("k", bad, 1)


def test_envs_take_a_config_and_keyword_overrides():
    config = RaceConfig(track="hairpin", n_cars=3, laps=2)
    env = f1race_env.parallel_env(config, max_steps=50)
    assert env.config == config.replace(max_steps=50) and env.track.name == "hairpin"
    assert len(env.possible_agents) == 3
    assert f1race_env.parallel_env().config == RaceConfig()
    single = gym.make("F1Race-v0", config=config, observation="state+lidar", lidar={"n_beams": 20}).unwrapped
    assert single.n_opponents == 2 and single.config.laps == 2 and single.config.lidar.n_beams == 20
    assert F1RaceEnv(n_opponents=1).config.n_cars == 2
    with pytest.raises(TypeError, match="not both"):
        F1RaceEnv(n_opponents=1, n_cars=3)
    with pytest.raises(TypeError, match="unknown race option 'colour'"):
        f1race_env.parallel_env(colour="red")
    with pytest.raises(TypeError, match="twice"):
        f1race_env.parallel_env("hairpin", track="sweeper")


# --- the step ---------------------------------------------------------------------------------------------
def test_core_step_returns_its_result_and_the_terms_sum_to_the_reward():
    core = RaceCore(RaceConfig(track=Track.circle(20.0), n_cars=2, reward={"step": 0.5, "finish": 3.0}))
    track = core.track
    inputs = core.reset(np.random.default_rng(0), states=states_on_path(track, np.array([5.0, 5.3]), 0.0, 2.0))
    inputs[:, 1] = 2.0
    result = core.step(inputs)
    assert isinstance(result, StepResult)
    assert set(result.reward_terms) == {"progress", "collision", "off_track", "step", "finish"}
    np.testing.assert_array_equal(result.reward_terms["finish"], [0.0, 0.0])  # no one finished
    np.testing.assert_allclose(result.reward, sum(result.reward_terms.values()))
    np.testing.assert_array_equal(result.reward_terms["collision"], [-10.0, -10.0])  # 0.3 m apart: touching
    np.testing.assert_array_equal(result.reward_terms["step"], [-0.5, -0.5])
    assert result.terminated.all() and result.crashed.all() and not result.finished.any()
    assert result.n_ended == 2 and not result.truncated and not core.live.any()
    after = core.step(inputs)  # nobody races any more: every term is 0
    assert all(np.all(v == 0.0) for v in after.reward_terms.values()) and np.all(after.reward == 0.0)
    assert after.n_ended == 0 and not after.terminated.any()


def test_truncation_ends_every_race():
    core = RaceCore(RaceConfig(n_cars=2, max_steps=3))
    inputs = core.reset(np.random.default_rng(0))
    results = [core.step(inputs) for _ in range(3)]
    assert [r.truncated for r in results] == [False, False, True] and not core.live.any()


def test_info_reports_the_reward_terms():
    par = f1race_env.parallel_env(n_cars=2, reward={"step": 0.1})
    par.reset(seed=0)
    _, rewards, _, _, infos = par.step({a: np.array([0.0, 0.5], np.float32) for a in par.agents})
    for agent, info in infos.items():
        assert set(info["reward_terms"]) == {"progress", "collision", "off_track", "step"}
        assert sum(info["reward_terms"].values()) == pytest.approx(rewards[agent])
        assert info["reward_terms"]["step"] == -0.1 and info["reward_terms"]["collision"] == 0.0
    env = gym.make("F1Race-v0", n_opponents=1)
    env.reset(seed=0)
    _, reward, _, _, info = env.step(np.array([0.0, 0.5], np.float32))
    assert sum(info["reward_terms"].values()) == pytest.approx(reward)


def test_a_custom_reward_function():
    seen = []

    def speed_bonus(t: Transition) -> dict:
        seen.append(t)
        terms = weighted_terms(t, RewardConfig(collision=0.0))
        terms["speed"] = 0.01 * t.sim.state[:, 3]
        return terms

    env = f1race_env.parallel_env(n_cars=2, reward_fn=speed_bonus)
    env.reset(seed=0)
    _, rewards, _, _, infos = env.step({a: np.array([0.0, 1.0], np.float32) for a in env.agents})
    assert set(infos["car_0"]["reward_terms"]) == {"progress", "off_track", "speed"}
    assert infos["car_0"]["reward_terms"]["speed"] == pytest.approx(0.01 * env.sim.state[0, 3])
    assert rewards["car_0"] == pytest.approx(sum(infos["car_0"]["reward_terms"].values()))
    assert len(seen) == 1 and seen[0].sim is env.sim


def test_every_reward_term_has_a_weight_and_weight_zero_leaves_it_out():
    assert set(REWARD_TERMS) == set(RewardConfig.__dataclass_fields__)
    core = RaceCore(RaceConfig(reward=RewardConfig(progress=0.0, collision=0.0, off_track=0.0)))
    result = core.step(core.reset(np.random.default_rng(0)))
    assert result.reward_terms == {} and np.all(result.reward == 0.0)


def test_normalize_inverts_the_action_mapping():
    core = RaceCore(RaceConfig(n_cars=3))
    actions = np.array([[0.5, -0.25], [-1.0, 1.0], [0.0, 0.0]])
    inputs = np.zeros((3, 2))
    assert core.map_actions(actions, np.arange(3), inputs) == -1
    np.testing.assert_allclose(core.normalize(inputs), actions, atol=1e-15)


# --- race lines, tracks, packaging ------------------------------------------------------------------------
def test_make_raceline_refuses_options_that_do_not_apply():
    track = Track.circle(20.0)
    with pytest.raises(TypeError, match="'margin' does not apply to a 'center' line"):
        make_raceline(track, "center", margin=0.3)
    with pytest.raises(TypeError, match="'offset' does not apply to a 'race' line"):
        make_raceline(track, "race", offset=0.3)
    with pytest.raises(TypeError, match="'iterations' does not apply to a 'left' line"):
        make_raceline(track, "left", iterations=2)
    assert make_raceline(track, "center", v_max=5.0).speed_grid.max() <= 5.0


def test_a_track_is_its_centerline():
    track = Track.circle(20.0)
    assert isinstance(track, ClosedPath) and not hasattr(track, "center")
    s, d = track.to_frenet(np.array([[20.5, 0.0]]))
    assert abs(float(d[0]) + 0.5) < 1e-6 and track.length == pytest.approx(2 * np.pi * 20.0, rel=1e-4)


def test_gymnasium_check_env_passes_without_pygame():
    code = (
        "import sys, warnings\n"
        "sys.modules['pygame'] = None\n"  # as on a base install: pygame cannot be imported
        "import gymnasium as gym, f1race_env\n"
        "from gymnasium.error import DependencyNotInstalled\n"
        "from gymnasium.utils.env_checker import check_env\n"
        "env = gym.make('F1Race-v0', n_opponents=1, render_size=(64, 64))\n"
        "assert env.unwrapped.metadata['render_modes'] == ['rgb_array'], env.unwrapped.metadata\n"
        "check_env(env.unwrapped)\n"
        "try:\n"
        "    f1race_env.parallel_env(render_mode='human')\n"
        "except DependencyNotInstalled as err:\n"
        "    assert 'pygame' in str(err)\n"
        "else:\n"
        "    raise AssertionError('human mode without pygame')\n"
        "print('ok')\n"
    )
    with warnings.catch_warnings():
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr


def test_the_command_line_race_runs():
    from f1race_env.__main__ import race

    sim, specs, _ = race("hairpin", 3, 1, seed=0)
    assert len(specs) == 3 and sim.step_count > 0
    assert all(sim.laps[i] >= 1 or sim.crashed[i] for i in range(3))
