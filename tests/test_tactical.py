"""Tactical actions: the wrapper's API, the target offset's motion, and a car that follows the chosen offset
and pace on every built-in track."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env

import f1race_env  # noqa: F401 (registers the envs)
from f1race_env.core import race_line
from f1race_env.tactical import (
    TacticalActions,
    TacticalConfig,
    move_target,
    pace_factor,
    pace_for_factor,
    usable_room,
)

TRACKS = ("speedway", "sweeper", "hairpin", "chicane")


def tactical(track="speedway", n_opponents=0, **kwargs):
    return TacticalActions(gym.make("F1Race-v0", track=track, n_opponents=n_opponents, **kwargs))


def test_check_env_passes_with_tactical_actions():
    env = tactical(n_opponents=2)
    gym_check_env(env, skip_render_check=True)  # it warns that the env is wrapped: the wrapper is the point
    checker = pytest.importorskip("stable_baselines3.common.env_checker")
    checker.check_env(tactical(n_opponents=2), warn=True, skip_render_check=True)
    overtake = TacticalActions(gym.make("F1RaceOvertake-v0"))
    gym_check_env(overtake, skip_render_check=True)


def test_the_target_moves_smoothly_and_lands_on_the_wanted_offset_without_overshoot():
    cfg, dt = TacticalConfig(), 0.05
    target, rate, path = 0.0, 0.0, []
    for _ in range(200):
        target, rate = move_target(target, rate, 0.7, 8.0, dt, cfg)
        path.append(target)
    path = np.array(path)
    assert path[-1] == 0.7 and path.max() <= 0.7  # arrives, never beyond
    speeds = np.diff(np.concatenate([[0.0], path])) / dt
    assert speeds.max() <= cfg.lateral_speed + 1e-9
    assert np.abs(np.diff(speeds)).max() <= cfg.lateral_accel * dt + 1e-9  # no jumps in sideways speed
    # a slow car changes lane gently: sideways speed at most max_slope x forward speed
    target, rate = 0.0, 0.0
    for _ in range(20):
        target, rate = move_target(target, rate, 0.7, 1.0, dt, cfg)
        assert abs(rate) <= cfg.max_slope * 1.0 + 1e-9


@pytest.mark.parametrize("track", TRACKS)
def test_the_car_follows_the_chosen_offset_and_pace(track):
    """At a moderate pace the car settles on each offset within a few centimetres and drives at the pace's
    share of the centerline's speed profile, without leaving the track."""
    env = tactical(track)
    env.reset(seed=0)
    core = env.unwrapped.core
    profile = race_line(core.track, "center", core.vehicle)
    cfg = env.config
    for offset in (0.8, -0.8, 0.0):
        errors, ratios = [], []
        for t in range(160):  # 8 s
            _, _, terminated, truncated, info = env.step(np.array([offset, -0.5]))
            assert not (terminated or truncated or info["off_track"] or info["collided"]), (track, offset, t)
            if t >= 100:
                s, d = float(core.sim.s[0]), float(core.sim.d[0])
                errors.append(abs(d - offset * usable_room(core.track, s, offset, core.vehicle, cfg)))
                s_line, _ = profile.path.to_frenet(core.sim.state[0, :2])
                ratios.append(core.sim.state[0, 3] / float(profile.speed(s_line)))
        factor = cfg.pace_range[0] + 0.25 * (cfg.pace_range[1] - cfg.pace_range[0])  # pace -0.5
        assert np.mean(errors) < 0.05, (track, offset, np.mean(errors))
        assert np.median(ratios) == pytest.approx(factor, rel=0.05), (track, offset)


@pytest.mark.parametrize("track", TRACKS)
def test_the_car_stays_on_its_offset_at_the_profile_speed(track):
    """At pace factor 1.0 (the centerline profile's speed, 8 m/s on the straights) the held 20 Hz commands
    do not make the steering loop oscillate (`TacticalConfig.loop_gain`): the car keeps every offset to
    within 0.1 m on average, and never touches the edge."""
    env = tactical(track)
    env.reset(seed=0)
    core = env.unwrapped.core
    cfg = env.config
    pace = pace_for_factor(cfg, 1.0)
    assert pace_factor(cfg, pace) == pytest.approx(1.0)
    for offset in (0.8, -0.8, 0.0):
        errors = []
        for t in range(240):  # 12 s
            _, _, terminated, truncated, info = env.step(np.array([offset, pace]))
            assert not (terminated or truncated or info["off_track"]), (track, offset, t)
            if t >= 100:
                s, d = float(core.sim.s[0]), float(core.sim.d[0])
                errors.append(abs(d - offset * usable_room(core.track, s, offset, core.vehicle, cfg)))
        assert np.mean(errors) < 0.1, (track, offset, np.mean(errors))


def test_bad_settings_and_actions_are_rejected_with_the_value():
    with pytest.raises(ValueError, match="loop_gain"):
        TacticalConfig(loop_gain=0.0)
    with pytest.raises(ValueError, match="pace_range"):
        TacticalConfig(pace_range=(1.2, 0.5))
    with pytest.raises(ValueError, match="lateral_speed -1"):
        TacticalConfig(lateral_speed=-1)
    with pytest.raises(ValueError, match="action_type='raw'"):
        TacticalActions(gym.make("F1Race-v0", action_type="raw"))
    env = tactical()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"\[offset, pace\], got array\(\[nan"):
        env.step(np.array([np.nan, 0.0]))
    assert env.step(np.array([5.0, -5.0]))[4]["tactical_command"][1] >= 0  # clipped, not rejected
