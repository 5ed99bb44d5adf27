"""The PettingZoo ParallelEnv: PettingZoo's own API tests, multi-step determinism (with LiDAR noise),
agent termination / truncation semantics, observation layout, bad input, registry, overlays, generated tracks
by name, the race-line cache and the observation kernels' angle wrapping."""

import numpy as np
import pettingzoo
import pytest
from pettingzoo.test import api_test, parallel_api_test, render_test
from pettingzoo.utils.conversions import parallel_to_aec

import f1race_env
from f1race_env.controllers import DriverBatch, DriverSpec
from f1race_env.parallel import RaceParallelEnv
from f1race_env.racelines import make_raceline
from f1race_env.sim import states_on_path
from f1race_env.track import Track
from f1race_env.tracks import get_track
from f1race_env.vehicle import PSI, VehicleParams

STEPS = 500


def scripted_actions(env, drivers, jitter=None):
    """Normalised action dict for every live agent from scripted drivers (plus optional jitter)."""
    core = env.core
    cmd = core.normalize(drivers.act(env.sim.state))
    if jitter is not None:
        cmd = cmd + jitter.normal(0.0, 0.05, cmd.shape)
    cmd = cmd.astype(np.float32)
    return {a: cmd[k] for k, a in enumerate(env.possible_agents) if a in env.agents}


def lane_drivers(env, factor=0.8):
    lines = {kind: make_raceline(env.track, kind) for kind in ("left", "right")}
    specs = [
        DriverSpec(lines["left" if k % 2 == 0 else "right"], "pure_pursuit", factor) for k in range(env.core.n_cars)
    ]
    return DriverBatch(specs)


def run_recorded(env, seed, steps=STEPS):
    """Reset with `seed`, drive `steps` steps with jittered scripted actions; return actions and obs."""
    drivers = lane_drivers(env)
    obs, _ = env.reset(seed=seed)
    drivers.reset(env.sim.state)
    jitter = np.random.default_rng(123)
    actions, observations = [], [obs]
    for _ in range(steps):
        a = scripted_actions(env, drivers, jitter)
        actions.append(a)
        obs, *_ = env.step(a)
        observations.append(obs)
    return actions, observations


def replay(env, seed, actions):
    obs, _ = env.reset(seed=seed)
    observations = [obs]
    for a in actions:
        obs, *_ = env.step(a)
        observations.append(obs)
    return observations


def assert_same_observations(first, second):
    assert len(first) == len(second)
    for k, (a, b) in enumerate(zip(first, second, strict=True)):
        assert a.keys() == b.keys(), k
        for agent in a:
            assert a[agent].dtype == b[agent].dtype
            np.testing.assert_array_equal(a[agent], b[agent], err_msg=f"step {k}, {agent}")


# --- PettingZoo's tests -----------------------------------------------------------------------------


def test_parallel_api_test_with_agents_leaving():
    parallel_api_test(f1race_env.parallel_env(n_cars=3, start="random"), num_cycles=1000)


def test_parallel_api_test_with_truncation_and_lidar():
    env = f1race_env.parallel_env(n_cars=2, max_steps=40, observation="dict", lidar={"n_beams": 60})
    parallel_api_test(env, num_cycles=100)


def test_aec_api_test():
    api_test(f1race_env.env(n_cars=3, start="random"), num_cycles=1000)
    api_test(
        parallel_to_aec(RaceParallelEnv(n_cars=2, max_steps=30, observation="state+lidar", lidar={"n_beams": 30})),
        num_cycles=100,
    )


def test_render_test_rgb_array_and_human(monkeypatch):
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    render_test(lambda render_mode=None: f1race_env.env(n_cars=2, render_mode=render_mode, render_size=(160, 120)))


def test_metadata():
    env = f1race_env.parallel_env()
    assert env.metadata["name"] == "f1race_v0"
    assert set(env.metadata["render_modes"]) == {"human", "rgb_array"}
    assert env.metadata["render_fps"] == 100 and env.metadata["is_parallelizable"] is True  # one frame per 0.01 s
    assert f1race_env.parallel_env(action_repeat=4).metadata["render_fps"] == 25
    assert type(env).metadata["render_fps"] == 100  # the class's metadata is not changed by an instance
    assert env.possible_agents == ["car_0", "car_1"]


# --- determinism --------------------------------------------------------------------------------------


@pytest.mark.parametrize("observation", ["state", "state+lidar"])
def test_same_seed_and_actions_give_identical_observations_for_500_steps(observation):
    env = RaceParallelEnv(n_cars=3, observation=observation, max_steps=None)
    actions, first = run_recorded(env, seed=7)
    assert len(env.agents) == 3, "every car should still be racing: the test would compare empty dicts"
    assert env.sim.progress.min() > 10.0
    second = replay(RaceParallelEnv(n_cars=3, observation=observation, max_steps=None), 7, actions)
    assert_same_observations(first, second)
    third = replay(env, 7, actions)  # the same env object, reset again with the seed
    assert_same_observations(first, third)


def test_lidar_noise_comes_from_the_seed_and_differs_between_seeds_and_episodes():
    env = RaceParallelEnv(n_cars=2, observation="dict")  # grid start: the same places for every seed
    a, _ = env.reset(seed=0)
    b, _ = env.reset(seed=0)
    c, _ = env.reset(seed=1)
    d, _ = env.reset()  # no seed: the generator goes on, a new episode
    np.testing.assert_array_equal(a["car_0"]["lidar"], b["car_0"]["lidar"])
    np.testing.assert_array_equal(a["car_0"]["state"], c["car_0"]["state"])
    assert not np.array_equal(a["car_0"]["lidar"], c["car_0"]["lidar"])
    assert not np.array_equal(c["car_0"]["lidar"], d["car_0"]["lidar"])
    noise = a["car_0"]["lidar"] - env.core.observer.lidar.distances(env.sim.state)[0]
    assert 0.005 < np.std(noise) < 0.02


def test_random_starts_differ_between_seeds_and_repeat_for_a_seed():
    env = RaceParallelEnv(n_cars=4, start="random")
    env.reset(seed=3)
    first = env.sim.state.copy()
    env.reset(seed=3)
    np.testing.assert_array_equal(first, env.sim.state)
    env.reset(seed=4)
    assert not np.allclose(first[:, :2], env.sim.state[:, :2])
    s = np.sort(env.sim.s)
    gaps = np.diff(np.append(s, s[0] + env.track.length))
    assert gaps.min() >= 1.5 - 1e-6


def test_shuffled_grid_uses_the_seed():
    orders = set()
    for seed in range(6):
        env = RaceParallelEnv(n_cars=3, start="shuffled_grid")
        env.reset(seed=seed)
        orders.add(tuple(np.argsort(-env.sim.s % env.track.length)))
    assert len(orders) > 1


# --- termination and truncation semantics ---------------------------------------------------------


def _wall_scenario(crash_mode):
    env = RaceParallelEnv(n_cars=2, crash_mode=crash_mode, max_steps=None)
    states = states_on_path(env.track, np.array([5.0, 12.0]), np.array([0.0, 0.7]))
    states[1, PSI] += 0.5  # car_1 points at the left wall
    env.reset(seed=0, options={"states": states})
    return env


@pytest.mark.parametrize("crash_mode", ["stop", "remove"])
def test_a_crashed_agent_is_reported_once_then_leaves(crash_mode):
    env = _wall_scenario(crash_mode)
    action = {"car_0": np.array([0.0, -0.5], np.float32), "car_1": np.array([0.0, 0.0], np.float32)}
    for _ in range(300):
        obs, rewards, terms, truncs, infos = env.step({a: action[a] for a in env.agents})
        assert set(obs) == set(rewards) == set(terms) == set(truncs) == set(infos) == {"car_0", "car_1"}
        if terms["car_1"]:
            break
    else:
        pytest.fail("car_1 never hit the wall")
    assert env.sim.step_count > 3
    assert terms == {"car_0": False, "car_1": True} and not any(truncs.values())
    assert rewards["car_1"] < -5.0  # the off-track penalty
    assert infos["car_1"]["off_track"]
    assert env.agents == ["car_0"]
    for _ in range(3):
        obs, rewards, terms, truncs, infos = env.step({"car_0": action["car_0"]})
        for d in (obs, rewards, terms, truncs, infos):
            assert set(d) == {"car_0"}
    present = obs["car_0"][list(env.feature_names).index("opp0_present")]
    assert present == (1.0 if crash_mode == "stop" else 0.0)  # a stopped car stays as an obstacle
    assert env.sim.active[1] == (crash_mode == "stop")


def test_ignore_mode_penalises_without_ending():
    env = _wall_scenario("ignore")
    penalised = False
    for _ in range(120):
        _, rewards, terms, _, _ = env.step({a: np.zeros(2, np.float32) for a in env.agents})
        assert not any(terms.values())
        penalised |= rewards["car_1"] < -5.0
    assert penalised and env.agents == ["car_0", "car_1"]


def test_truncation_at_max_steps_ends_everyone():
    env = RaceParallelEnv(n_cars=3, max_steps=5)
    env.reset(seed=0)
    for k in range(5):
        _, _, terms, truncs, _ = env.step({a: np.zeros(2, np.float32) for a in env.agents})
        assert all(v == (k == 4) for v in truncs.values()) and not any(terms.values())
        assert set(truncs) == {"car_0", "car_1", "car_2"}
    assert env.agents == []
    assert env.step({}) == ({}, {}, {}, {}, {})


def test_finishing_the_laps_terminates_and_takes_the_car_off_the_track():
    track = Track.circle(8.0, width=2.2)
    env = RaceParallelEnv(track, n_cars=2, laps=1, max_steps=None)
    env.reset(seed=0)
    line = make_raceline(track, "center")
    drivers = DriverBatch([DriverSpec(line, "pure_pursuit", 0.8)] * 2)
    drivers.reset(env.sim.state)
    finished = []
    for _ in range(3000):
        _, rewards, terms, truncs, infos = env.step(scripted_actions(env, drivers))
        for agent, done in terms.items():
            if done:
                finished.append(agent)
                assert infos[agent]["lap"] == 1 and infos[agent]["progress"] >= track.length
        if not env.agents:
            break
    assert finished == ["car_0", "car_1"]  # pole finishes first; each is reported exactly once
    assert not env.sim.active.any()


# --- observations -------------------------------------------------------------------------------------


def test_observation_layout_on_the_grid():
    env = RaceParallelEnv(n_cars=2, observed_opponents=2)
    obs, _ = env.reset(seed=0)
    names = list(env.feature_names)
    assert len(names) == env.observation_space("car_0").shape[0] == 8 + 5 + 10
    o0, o1 = obs["car_0"], obs["car_1"]
    assert o0.dtype == np.float32
    assert o0[names.index("offset")] == pytest.approx(0.4, abs=1e-4)
    assert o1[names.index("offset")] == pytest.approx(-0.4, abs=1e-4)
    assert o0[names.index("room_left")] == pytest.approx(0.7, abs=1e-4)
    # car_1 is 1.5 m behind and 0.8 m to the right of car_0
    assert o0[names.index("opp0_present")] == 1.0
    assert o0[names.index("opp0_dx")] == pytest.approx(-1.5, abs=0.01)
    assert o0[names.index("opp0_dy")] == pytest.approx(-0.8, abs=0.01)
    assert o1[names.index("opp0_dx")] == pytest.approx(1.5, abs=0.01)
    # the second slot is empty: padding [0, R, 0, 0, 0]
    pad = o0[names.index("opp1_present") : names.index("opp1_dspeed") + 1]
    np.testing.assert_array_equal(pad, [0.0, 20.0, 0.0, 0.0, 0.0])


def test_observations_stay_inside_their_space_while_racing():
    env = RaceParallelEnv(
        n_cars=3, observation="state+lidar", lidar={"n_beams": 90}, crash_mode="ignore", max_steps=None
    )
    space = env.observation_space("car_0")
    env.reset(seed=2)
    rng = np.random.default_rng(0)
    for _ in range(400):
        actions = {a: rng.uniform(-1.5, 1.5, 2).astype(np.float32) for a in env.agents}
        obs, *_ = env.step(actions)
        for o in obs.values():
            assert space.contains(o)


def test_observations_are_fresh_arrays_every_step():
    env = RaceParallelEnv(n_cars=2)
    first, _ = env.reset(seed=0)
    second, *_ = env.step({a: np.zeros(2, np.float32) for a in env.agents})
    assert not np.shares_memory(first["car_0"], second["car_0"])


# --- bad input ------------------------------------------------------------------------------------


def test_out_of_range_actions_are_clipped():
    def final_state(action):
        env = RaceParallelEnv(n_cars=1)
        env.reset(seed=0)
        for _ in range(50):
            env.step({"car_0": np.asarray(action, np.float32)})
        return env.sim.state.copy()

    np.testing.assert_array_equal(final_state([7.0, 3.0]), final_state([1.0, 1.0]))
    np.testing.assert_array_equal(final_state([-4.0, -9.0]), final_state([-1.0, -1.0]))
    assert not np.array_equal(final_state([1.0, 1.0]), final_state([0.5, 1.0]))


def test_nan_action_raises_naming_the_agent_and_value():
    env = RaceParallelEnv(n_cars=2)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"car_1.*nan"):
        env.step({"car_0": np.zeros(2, np.float32), "car_1": np.array([0.0, np.nan], np.float32)})
    with pytest.raises(ValueError, match=r"missing \['car_1'\]"):
        env.step({"car_0": np.zeros(2, np.float32)})
    with pytest.raises(ValueError, match=r"car_0.*shape"):
        env.step({"car_0": np.zeros(3, np.float32), "car_1": np.zeros(2, np.float32)})


def test_unknown_track_lists_the_available_ones():
    with pytest.raises(ValueError, match=r"sweeper") as info:
        f1race_env.parallel_env(track="monza")
    assert "hairpin" in str(info.value) and "monza" in str(info.value)


def test_bad_configuration_is_refused():
    with pytest.raises(ValueError, match="crash_mode"):
        RaceParallelEnv(crash_mode="bounce")
    with pytest.raises(ValueError, match="observation"):
        RaceParallelEnv(observation="pixels")
    with pytest.raises(ValueError, match="LiDAR"):
        RaceParallelEnv(lidar={"n_beams": 10})  # state observation has no LiDAR
    with pytest.raises(ValueError, match="max_speed"):
        RaceParallelEnv(max_speed=50.0)
    with pytest.raises(ValueError, match="start"):
        RaceParallelEnv(start="rolling")


# --- actions, registry, overlays --------------------------------------------------------------------


def test_raw_and_physical_action_spaces():
    env = RaceParallelEnv(n_cars=1, action_type="raw", normalize_actions=False)
    space = env.action_space("car_0")
    np.testing.assert_allclose(space.high, [3.2, 9.51], rtol=1e-6)
    env.reset(seed=0)
    for _ in range(20):
        env.step({"car_0": np.array([0.0, 5.0], np.float32)})
    assert env.sim.state[0, 3] == pytest.approx(20 * 0.01 * 5.0, rel=1e-3)
    normalised = RaceParallelEnv(n_cars=1, allow_reverse=True)
    np.testing.assert_array_equal(normalised.action_space("car_0").low, [-1.0, -1.0])
    np.testing.assert_allclose(normalised.core.action_low, [-0.4189, -5.0])


def test_pettingzoo_registry():
    par = pettingzoo.make("parallel", "f1race/F1Race-v0", max_cycles=7, n_cars=3)
    assert isinstance(par, RaceParallelEnv) and par.max_steps == 7 and len(par.possible_agents) == 3
    aec = pettingzoo.make("aec", "f1race/F1Race-v0")
    assert isinstance(aec.unwrapped, RaceParallelEnv)


def test_overlays_are_drawn_on_rgb_frames():

    class Probe:
        calls = 0

        def draw(self, canvas):
            Probe.calls += 1

    env = RaceParallelEnv(n_cars=2, render_mode="rgb_array", render_size=(120, 100))
    env.reset(seed=0)
    env.add_overlay(Probe())
    frame = env.render()
    assert frame.shape == (100, 120, 3) and frame.dtype == np.uint8
    assert Probe.calls == 1
    env.set_overlays([])
    env.render()
    assert Probe.calls == 1
    env.close()
    env.close()


def test_human_mode_shows_every_second_step_at_50_fps(monkeypatch):
    import f1race_env.render as render

    shown = []
    monkeypatch.setattr(render.HumanWindow, "show", lambda self, frame, fps: shown.append((frame.shape, fps)))
    env = RaceParallelEnv(n_cars=2, render_mode="human", render_size=(64, 48))
    env.reset(seed=0)
    for _ in range(10):
        env.step({a: np.zeros(2, np.float32) for a in env.agents})
    assert shown == [((48, 64, 3), 50)] * 6  # the reset frame, then steps 2, 4, ..., 10
    assert env.render() is None and len(shown) == 7
    env.close()


def test_random_start_on_a_named_race_line():
    env = RaceParallelEnv(n_cars=3, start="random", start_line="left")
    env.reset(seed=0)
    assert np.all(np.abs(env.sim.d - 0.5) < 0.05), env.sim.d  # away from pinches the left line is at +0.5


def test_step_before_reset_raises():
    with pytest.raises(RuntimeError, match="reset"):
        RaceParallelEnv().step({})


def test_lidar_sees_the_other_car_and_not_a_retired_one():
    env = RaceParallelEnv(n_cars=2, observation="lidar", lidar={"noise_std": 0.0})
    obs, _ = env.reset(seed=0)
    lidar = env.core.observer.lidar
    # car_0 sits 1.5 m ahead and 0.8 m to the left of car_1: the beam towards it stops at its body
    beam = int(np.argmin(np.abs(lidar.beam_angles - np.arctan2(0.8, 1.5))))
    assert obs["car_1"][beam] < 1.5
    env.core.retire([0])
    assert env.core.observe(None)[1, beam] > 1.7  # now the beam reaches the left wall


def test_generated_track_by_name():
    env = f1race_env.parallel_env(track="generated-7", n_cars=2)
    obs, _ = env.reset(seed=0)
    assert env.track.name == "generated-7" and env.track is get_track("generated-7")
    obs, rewards, *_ = env.step({a: np.array([0.0, 0.5], np.float32) for a in env.agents})
    assert set(obs) == {"car_0", "car_1"} and all(np.isfinite(r) for r in rewards.values())
    with pytest.raises(ValueError, match="generated-<seed>"):
        f1race_env.parallel_env(track="generated-seven")


def test_render_lines_are_built_only_with_a_render_mode(monkeypatch):
    import f1race_env.core as core

    built = []
    original = core.make_raceline
    monkeypatch.setattr(core, "make_raceline", lambda *a, **kw: built.append(a[1]) or original(*a, **kw))
    track = Track.circle(15.0, 2.2)  # a track of its own, so that nothing is cached yet
    env = RaceParallelEnv(track, render_mode=None)
    env.reset(seed=0)
    env.step({a: np.zeros(2, np.float32) for a in env.agents})
    assert built == []
    env = RaceParallelEnv(track, render_mode="rgb_array", render_size=(64, 64))
    env.reset(seed=0)
    assert built == []  # not before the first frame
    env.render()
    assert built == ["center", "left", "right", "race"]
    RaceParallelEnv(track, render_mode="rgb_array", render_size=(64, 64)).render()
    assert len(built) == 4  # cached per track


def test_cached_race_lines_are_the_standard_lines():
    from f1race_env.core import race_line
    from f1race_env.racelines import standard_lines

    track, vehicle = get_track("hairpin"), VehicleParams()
    for kind, line in standard_lines(track).items():
        cached = race_line(track, kind, vehicle)
        assert cached is race_line(track, kind, vehicle) and cached.name == kind
        np.testing.assert_array_equal(cached.path.xy_grid, line.path.xy_grid)
        np.testing.assert_array_equal(cached.speed_grid, line.speed_grid)


def test_observation_kernels_wrap_angles_as_vehicle_wrap_angle():
    from numba import njit

    import f1race_env.observations  # noqa: F401 (registers the nopython wrap_angle)
    from f1race_env.vehicle import wrap_angle

    @njit
    def wrap_each(a):
        out = np.empty_like(a)
        for i in range(a.size):
            out[i] = wrap_angle(a[i])
        return out

    k = np.arange(-30, 31) * np.pi
    angles = np.concatenate(
        [
            np.random.default_rng(0).normal(0.0, 20.0, 10_000),
            k,
            np.nextafter(k, np.inf),
            np.nextafter(k, -np.inf),
            [0.0, 1e-300, -1e-300],
        ]
    )
    wrapped = wrap_each(angles)
    np.testing.assert_array_equal(wrapped, wrap_angle(angles))
    assert np.all((wrapped > -np.pi) & (wrapped <= np.pi))


def test_the_global_state_lies_in_its_space_and_tracks_the_cars():
    par = f1race_env.parallel_env(n_cars=3, start="random", max_cycles=50)
    with pytest.raises(RuntimeError, match="reset"):
        par.state()
    par.reset(seed=4)
    from f1race_env.observations import GLOBAL_FEATURES

    width = len(GLOBAL_FEATURES)
    assert par.state_space.shape == (3 * width,)
    for _ in range(20):
        par.step({a: np.array([0.0, 0.5], np.float32) for a in par.agents})
        state = par.state()
        assert par.state_space.contains(state)
        rows = state.reshape(3, width)
        np.testing.assert_allclose(rows[:, :2], par.sim.state[:, :2], rtol=1e-6)
        np.testing.assert_allclose(np.arctan2(rows[:, 3], rows[:, 2]), par.sim.yaw, atol=1e-5)
        np.testing.assert_array_equal(rows[:, -1], par.unwrapped.core.live.astype(np.float32))


def test_max_cycles_is_max_steps_as_pettingzoo_users_expect():
    assert f1race_env.parallel_env(max_cycles=9).max_steps == 9
    assert f1race_env.env(max_cycles=9).unwrapped.max_steps == 9
    with pytest.raises(TypeError, match="max_cycles or max_steps"):
        f1race_env.parallel_env(max_cycles=9, max_steps=9)
    par = f1race_env.parallel_env(max_cycles=4, action_repeat=2)
    par.reset(seed=0)
    for _ in range(4):
        *_, truncations, _ = par.step({a: np.zeros(2, np.float32) for a in par.agents})
    assert all(truncations.values()) and par.agents == [] and par.sim.step_count == 8
