"""The overtaking task: the pass counter on scripted situations, the start, and the env's counts and reward."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import f1race_env  # noqa: F401 (registers the envs)
from f1race_env.controllers import DriverSpec, ScriptedCars
from f1race_env.core import race_line
from f1race_env.overtake import OvertakeTask, PassCounter, chase_potential

DT = 0.05  # one check per 20 Hz decision
RACING = np.array([True])


def _run(counter, leads, racing=RACING):
    """Feed a sequence of leads (one per decision); returns the (gained, lost) of every check."""
    return [counter.update(np.array([lead]), racing, (k + 1) * DT) for k, lead in enumerate(leads)]


def test_a_pass_counts_once_after_staying_ahead_for_the_hold_time():
    counter = PassCounter(1, hold=1.0)
    events = _run(counter, [-2.0, -1.0] + [0.5] * 60)
    gained = [g for g, _ in events]
    assert sum(gained) == 1 and counter.overtakes == 1 and counter.places_lost == 0
    first_ahead = 2  # the third check is the first one ahead; the pass counts 1 s (20 checks) later
    assert gained.index(1) == first_ahead + 20


def test_a_pass_and_fall_back_within_the_hold_time_counts_nothing():
    counter = PassCounter(1, hold=1.0)
    _run(counter, [-1.0] + [0.3] * 19 + [-0.2] * 10 + [0.3] * 19 + [-0.1] * 5)
    assert counter.overtakes == 0 and counter.places_lost == 0


def test_a_lost_place_costs_the_pass_and_a_new_pass_counts_again():
    counter = PassCounter(1, hold=1.0)
    _run(counter, [0.5] * 25 + [-0.5] * 3 + [0.5] * 25)
    assert counter.overtakes == 2 and counter.places_lost == 1


def test_crashed_opponents_are_not_places():
    counter = PassCounter(2, hold=0.5)
    for k in range(30):
        counter.update(np.array([1.0, 1.0]), np.array([True, False]), (k + 1) * DT)
    assert counter.overtakes == 1


def test_the_task_is_validated():
    with pytest.raises(ValueError, match="opponents"):
        OvertakeTask(opponents=(0, 3))
    with pytest.raises(ValueError, match="speed_factors"):
        OvertakeTask(speed_factors=(0.9, 0.7))
    with pytest.raises(ValueError, match="task must be one of"):
        gym.make("F1Race-v0", task="drift")


def test_the_start_puts_1_to_3_slower_opponents_ahead():
    env = gym.make("F1RaceOvertake-v0").unwrapped
    counts = set()
    for seed in range(20):
        _, info = env.reset(seed=seed)
        present = info["opponent_active"]
        counts.add(int(present.sum()))
        assert info["opponents_ahead"] == present.sum()
        assert info["contacts"] == 0 and info["off_track_decisions"] == 0
        lead = env.lead_over_opponents()[present]
        assert np.all((lead <= -5.0 + 1e-6) & (lead >= -30.0 - 1e-6))
        factors = np.array([spec.speed_factor for spec in env.opponent_specs])
        assert np.all((factors >= 0.7) & (factors <= 0.9))
        ego_speed, ahead_speeds = env.sim.state[0, 3], env.sim.state[1:, 3]
        assert ego_speed > 0 and ego_speed == pytest.approx(ahead_speeds[np.argmax(lead)], rel=1e-9)
    assert counts == {1, 2, 3}


def test_check_env_passes_on_the_task():
    check_env(gym.make("F1RaceOvertake-v0").unwrapped, skip_render_check=True)


def test_a_faster_car_on_another_line_overtakes_and_is_rewarded_for_it():
    """The ego car driven by pure pursuit on the centerline at full speed, the opponents on the right line."""
    env = gym.make("F1RaceOvertake-v0", opponent_lines=("right",), opponent_drivers=("pure_pursuit",))
    core = env.unwrapped.core
    line = race_line(core.track, "center", core.vehicle)
    ego = ScriptedCars([DriverSpec(line, "pure_pursuit", 1.0)], [0], 4, core.vehicle)
    total_overtakes, overtake_reward = 0, 0.0
    for seed in range(4):
        _, info = env.reset(seed=seed)
        ego.reset(core.sim.state)
        done = False
        while not done:
            action = core.normalize(ego.act(core.sim))[0].astype(np.float32)
            _, _, terminated, truncated, info = env.step(action)
            overtake_reward += info["reward_terms"]["overtake"]
            done = terminated or truncated
        assert not info["crashed"] and info["contacts"] == 0 and info["off_track_decisions"] == 0
        total_overtakes += info["overtakes"]
        assert overtake_reward == pytest.approx(10.0 * (total_overtakes - 0))
        assert info["places_lost"] == 0
    assert total_overtakes >= 4  # every episode has at least one slower car ahead, 5 to 10 m away


def test_contacts_and_off_track_decisions_are_counted():
    env = gym.make("F1Race-v0", n_opponents=0, track="hairpin", crash_mode="ignore").unwrapped
    env.reset(seed=0)
    for _ in range(200):
        *_, info = env.step(np.array([1.0, 1.0], np.float32))  # full lock at full speed: off the track
    assert info["off_track_decisions"] > 0 and info["contacts"] == 0


def test_the_chase_term_telescopes_to_the_change_of_its_potential():
    """Potential-based shaping: over an episode the chase terms sum to chase x (final - initial potential) of
    the clipped leads (no opponent crashes: the same cars race throughout); the car drives the centerline
    by pure pursuit past slower opponents, so the potential rises; without `chase` there is no such term."""
    task = OvertakeTask(chase=0.5, chase_reach=10.0)
    env = gym.make("F1RaceOvertake-v0", overtake=task, opponent_lines=("right",), opponent_drivers=("pure_pursuit",))
    game = env.unwrapped
    core = game.core
    line = race_line(core.track, "center", core.vehicle)
    ego = ScriptedCars([DriverSpec(line, "pure_pursuit", 1.0)], [0], 4, core.vehicle)
    for seed in range(2):
        env.reset(seed=seed)
        ego.reset(core.sim.state)
        racing = core.sim.active[1:] & ~core.sim.crashed[1:]
        start = chase_potential(game.lead_over_opponents(), racing, task.chase_reach)
        total, done = 0.0, False
        while not done:
            _, _, terminated, truncated, info = env.step(core.normalize(ego.act(core.sim))[0].astype(np.float32))
            total += info["reward_terms"]["chase"]
            done = terminated or truncated
        assert not core.sim.crashed[1:].any()
        end = chase_potential(game.lead_over_opponents(), racing, task.chase_reach)
        assert total == pytest.approx(task.chase * (end - start), abs=1e-9)
        assert end > start
    plain = gym.make("F1RaceOvertake-v0")
    plain.reset(seed=0)
    assert "chase" not in plain.step(plain.action_space.sample())[4]["reward_terms"]


def test_the_chase_potential_clips_each_lead_and_skips_cars_not_racing():
    lead = np.array([-25.0, -3.0, 4.0, 30.0])
    assert chase_potential(lead, np.array([True, True, True, True]), 10.0) == pytest.approx(-10 - 3 + 4 + 10)
    assert chase_potential(lead, np.array([False, True, False, True]), 10.0) == pytest.approx(-3 + 10)
    with pytest.raises(ValueError, match="chase"):
        OvertakeTask(chase=-1.0)
