"""Opponents that change lines (`OvertakeTask.line_changes`): the start is kept, the changes come at the drawn
rate, a car settles on the line it heads for, and the oracle sees every change coming."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import f1race_env  # noqa: F401 (registers the envs)
from f1race_env.controllers import line_offsets
from f1race_env.core import race_line
from f1race_env.line_changes import CHANGE_SECONDS, CHANGE_STEPS, LineChangingCars, blend_line, change_weight
from f1race_env.overtake import OvertakeTask
from f1race_env.predictions import TrueFuture

STOP = np.array([0.0, 0.0], np.float32)  # the ego car brakes to a stop and holds: the opponents drive away


def _env(rate: float):
    return gym.make("F1RaceOvertake-v0", overtake=OvertakeTask(line_changes=rate)).unwrapped


def test_the_start_is_the_same_with_and_without_line_changes():
    plain, changing = _env(0.0), _env(0.5)
    for seed in range(5):
        obs, info = plain.reset(seed=seed)
        obs_lc, info_lc = changing.reset(seed=seed)
        assert np.array_equal(obs, obs_lc) and np.array_equal(info["opponent_states"], info_lc["opponent_states"])
        assert type(plain.opponents).__name__ == "ScriptedCars"
        assert isinstance(changing.opponents, LineChangingCars)


def test_changes_come_at_the_drawn_rate_per_second_of_holding_a_line():
    """Over 4 episodes of 15 s with 3 scripted cars at 1 change per second of the time a car holds its line,
    the count of changes is Poisson with mean 1 x that time (about 75 s): within 4 standard deviations."""
    rate, env, total, held = 1.0, _env(1.0), 0, 0.0
    for seed in range(4):
        env.reset(seed=seed)
        for _ in range(300):  # the registered episode (the unwrapped env has no time limit)
            held += 0.05 * sum(target is None for target in env.opponents.target)
            env.step(STOP)
        total += env.opponents.changes
    expected = rate * held
    assert abs(total - expected) < 4 * np.sqrt(expected)


def test_a_car_moves_across_to_another_line_and_settles_on_it():
    """A change heads for another of the lines; the line the controller follows moves across step by step
    (`CHANGE_STEPS` blends, `CHANGE_SECONDS` in all); 1 s after arriving the car drives within 0.15 m of the
    new line's offset from the centerline, as close as cars that never change lines hold theirs (within
    0.13 m over these starts; pure pursuit cuts the corners)."""
    env = _env(0.3)
    checked = 0
    for seed in range(6):
        env.reset(seed=seed)
        lc = env.opponents
        heading = {}  # car index -> (the line it changes to, when the change began)
        arrived = {}  # car index -> (its new line, when it arrived)
        while env.sim.time < 14.0:
            env.step(STOP)
            for k in range(len(lc.specs)):
                target = lc.target[k]
                if target is not None and (k not in heading or heading[k][0] is not target):
                    assert target is not lc.origin[k] and target in lc.lines
                    heading[k] = (target, env.sim.time if k not in heading else np.nan)  # nan: back to back
                elif target is None and k in heading:
                    line, began = heading.pop(k)
                    assert lc.origin[k] is line and lc.specs[k].line is line
                    if np.isfinite(began):
                        took = env.sim.time - began
                        assert took == pytest.approx(CHANGE_SECONDS * (1 - 1 / CHANGE_STEPS), abs=0.06)
                    arrived[k] = (line, env.sim.time)
            for k, (line, since) in list(arrived.items()):
                row = lc.rows[k]
                if lc.target[k] is not None:
                    del arrived[k]  # changing again before the check
                elif env.sim.time - since >= 1.0 and env.sim.active[row]:
                    wanted = np.interp(env.sim.s[row], env.track.s_grid, line_offsets(line), period=env.track.length)
                    assert env.sim.d[row] == pytest.approx(wanted, abs=0.15)
                    checked += 1
                    del arrived[k]
    assert checked >= 5


def test_the_blended_lines_lie_between_the_two_lines():
    env = _env(0.3)
    env.reset(seed=0)
    left, right = (race_line(env.track, kind, env.core.vehicle) for kind in ("left", "right"))
    weights = [change_weight(step) for step in range(CHANGE_STEPS + 1)]
    assert weights[0] == 0.0 and weights[-1] == 1.0 and np.all(np.diff(weights) > 0)
    middle = blend_line(left, right, CHANGE_STEPS // 2, env.core.vehicle)
    assert blend_line(left, right, CHANGE_STEPS // 2, env.core.vehicle) is middle  # cached
    assert blend_line(right, left, CHANGE_STEPS - 3, env.core.vehicle) is blend_line(left, right, 3, env.core.vehicle)
    expected = 0.5 * (line_offsets(left) + line_offsets(right))
    np.testing.assert_allclose(line_offsets(middle), expected, atol=0.01)


def test_the_oracle_sees_line_changes_coming_and_draws_nothing_from_the_race():
    """TrueFuture simulates a copy: its 60 steps equal what then happens, bit for bit, changes included, and
    simulating it ahead leaves the race's own changes as they were drawn."""
    env, oracle = _env(1.0), TrueFuture()
    env.reset(seed=2)
    cars = np.arange(1, env.core.n_cars)
    changes_seen = 0
    for _ in range(10):
        before = env.opponents.changes
        future = oracle.future_of(env, cars)
        actual = []
        for _ in range(12):  # 12 decisions of 5 simulator steps: the oracle's 60
            env.step(STOP)
            actual.append(env.sim.poses[cars])
        np.testing.assert_array_equal(future[:, 4::5], np.stack(actual, axis=1))
        changes_seen += env.opponents.changes - before
    assert changes_seen > 0


def test_line_changes_are_validated():
    with pytest.raises(ValueError, match="line_changes must be >= 0"):
        OvertakeTask(line_changes=-0.1)
    with pytest.raises(ValueError, match="line_changes"):
        OvertakeTask(line_changes=float("nan"))
    with pytest.raises(ValueError, match="at least two opponent_lines"):
        gym.make("F1RaceOvertake-v0", overtake=OvertakeTask(line_changes=0.5), opponent_lines=["left", "left"])
    env = _env(0.5)
    env.reset(seed=0)
    only = [race_line(env.track, "center", env.core.vehicle)]
    with pytest.raises(ValueError, match="at least two race lines"):
        LineChangingCars(env.opponents.cars, env.core.n_cars, only, 0.5, np.random.default_rng(0))
    with pytest.raises(ValueError, match="rate must be"):
        LineChangingCars(env.opponents.cars, env.core.n_cars, env.opponents.lines, 0.0, np.random.default_rng(0))


def test_check_env_passes_with_line_changes():
    check_env(_env(0.5), skip_render_check=True)
