"""Reliability of the env side (tracker issue 12): bad input to the tracks, the simulator and the envs.

`BAD_INPUT` is one table: every row is a call that must raise a given error type whose message holds a given
phrase. docs/reliability.md reports how many rows it holds (`test_the_reliability_page_counts_the_env_cases`
keeps that number true). The tests after it cover what a table cannot: a failed reset leaves the env exactly
as it was, the largest grid fits, and real-like tight tracks load and pass `track_problems`.
"""

from __future__ import annotations

import math
import re
import warnings
from pathlib import Path

import gymnasium
import numpy as np
import pytest

import f1race_env
from f1race_env.config import RaceConfig
from f1race_env.io import TrackFileError, write_centerline_csv
from f1race_env.path import ClosedPath
from f1race_env.racelines import make_raceline
from f1race_env.render import Renderer
from f1race_env.sim import RaceSim, states_on_path
from f1race_env.single import F1RaceEnv
from f1race_env.starts import GridLayout, max_grid_cars
from f1race_env.track import Track, TrackError
from f1race_env.tracks import REAL_LIKE, TrackWarning, generate_track, get_track, load_track, track_problems
from f1race_env.vehicle import DELTA, PSI, V, VehicleParams

HAIRPIN = load_track("hairpin")
COLLINEAR = [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [3.0, 0.0]]
BACK_AND_FORTH = [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [3.0, 0.0], [2.5, 0.0], [1.5, 0.0]]
THROUGH_ITS_POINT = [[0.0, 0.0], [4.0, 0.0], [4.0, 4.0], [2.0, 0.0], [0.0, 4.0]]  # (2, 0) lies on the first side
_A = np.linspace(0.0, 2 * math.pi, 400, endpoint=False)
PINCHED = np.column_stack([60 * np.cos(_A), 1.2 + 20 * np.sin(_A) ** 3])  # two sides 2.4 m apart


def _csv(tmp_path: Path, name: str, points, width: float = 1.0) -> str:
    path = tmp_path / f"{name}.csv"
    rows = "\n".join(f"{x}, {y}, {width}, {width}" for x, y in points)
    path.write_text("# x_m, y_m, w_tr_right_m, w_tr_left_m\n" + rows + "\n")
    return str(path)


def _non_utf8(tmp_path: Path) -> str:
    path = tmp_path / "latin1.csv"
    path.write_bytes("# x_m, y_m, w_tr_right_m, w_tr_left_m  (Größe)\n0, 0, 1, 1\n".encode("latin-1"))
    return str(path)


def _parallel(**kw):
    env = f1race_env.parallel_env(track="hairpin", n_cars=2, **kw)
    env.reset(seed=0)
    return env


def _unreset_parallel():
    """A ParallelEnv never reset whose `np_random` was read (which creates its generator)."""
    env = f1race_env.parallel_env(track="hairpin", n_cars=2)
    assert env.np_random is not None
    return env


def _single(reset: bool = True):
    env = F1RaceEnv(track="hairpin", n_opponents=1)
    if reset:
        env.reset(seed=0)
    return env


def _states(**column_values):
    """Grid states of 2 cars on the hairpin with car 1's entries replaced: column index -> value."""
    states = states_on_path(HAIRPIN, np.array([0.0, -3.0]))
    for column, value in column_values.items():
        states[1, int(column[1:])] = value
    return states


def _reset_parallel(states):
    return _parallel().reset(options={"states": states})


def _reset_single(states):
    return _single().reset(options={"states": states})


def _off_line(track: Track) -> ClosedPath:
    return ClosedPath(track.xy_grid[::10] + [0.0, 30.0])


REAL = {"car_0": np.zeros(2, np.float32), "car_1": np.zeros(2, np.float32)}

BAD_INPUT = [
    # case, call, error type, phrase of the message
    ("csv not UTF-8", lambda tmp: get_track(_non_utf8(tmp)), TrackFileError, "not UTF-8"),
    ("csv not UTF-8, line named", lambda tmp: get_track(_non_utf8(tmp)), TrackFileError, "line 1"),
    ("parallel step(None)", lambda tmp: _parallel().step(None), TypeError, "dict mapping each live agent"),
    ("parallel step([...])", lambda tmp: _parallel().step([[0, 0], [0, 0]]), TypeError, "dict mapping"),
    (
        "parallel complex action",
        lambda tmp: _parallel().step({**REAL, "car_1": np.array([0.1 + 1j, 0.0])}),
        ValueError,
        "'car_1' must be a real-valued",
    ),
    ("parallel string action", lambda tmp: _parallel().step({**REAL, "car_0": "fast"}), ValueError, "'car_0'"),
    ("single step(None)", lambda tmp: _single().step(None), ValueError, "real-valued numeric array"),
    ("single step([...]) of 3", lambda tmp: _single().step([0.0, 0.0, 0.0]), ValueError, "shape (2,)"),
    ("single complex action", lambda tmp: _single().step(np.array([0.1 + 1j, 0.5])), ValueError, "real-valued"),
    ("single step before reset", lambda tmp: _single(reset=False).step(np.zeros(2)), RuntimeError, "reset()"),
    ("RaceSim vehicle='x'", lambda tmp: RaceSim(HAIRPIN, vehicle="x"), TypeError, "VehicleParams"),
    ("parallel_env vehicle='x'", lambda tmp: f1race_env.parallel_env(vehicle="x"), TypeError, "VehicleParams"),
    ("F1RaceEnv vehicle='x'", lambda tmp: F1RaceEnv(vehicle="x"), TypeError, "VehicleParams"),
    ("RaceConfig dt=inf", lambda tmp: RaceConfig(dt=math.inf), ValueError, "dt must be a finite number"),
    ("RaceConfig dt=1e6", lambda tmp: RaceConfig(dt=1e6), ValueError, "dt must be at most 0.1 s"),
    ("RaceConfig dt=0.5", lambda tmp: RaceConfig(dt=0.5), ValueError, "dt must be at most"),
    ("RaceConfig dt='0.01'", lambda tmp: RaceConfig(dt="0.01"), ValueError, "dt must be a finite number"),
    ("RaceSim dt=inf", lambda tmp: RaceSim(HAIRPIN, dt=math.inf), ValueError, "dt must be a finite number"),
    ("RaceSim dt=1e6", lambda tmp: RaceSim(HAIRPIN, dt=1e6), ValueError, "at most 0.1 s"),
    ("RaceConfig steer_delay=1.5", lambda tmp: RaceConfig(steer_delay=1.5), ValueError, "steer_delay"),
    ("RaceSim steer_delay=1.5", lambda tmp: RaceSim(HAIRPIN, steer_delay=1.5), ValueError, "steer_delay"),
    ("Renderer NaN state", lambda tmp: Renderer(HAIRPIN).render(_states(c0=math.nan)), ValueError, "car 1"),
    ("Renderer inf yaw", lambda tmp: Renderer(HAIRPIN).render(_states(c4=math.inf)), ValueError, "NaN or infinite"),
    (
        "race line of another track",
        lambda tmp: f1race_env.parallel_env(track="sweeper", start="random", start_line=make_raceline(HAIRPIN, "race")),
        ValueError,
        "made for track",
    ),
    (
        "start line off the track",
        lambda tmp: f1race_env.parallel_env(track="hairpin", start="random", start_line=_off_line(HAIRPIN)),
        ValueError,
        "leaves the track",
    ),
    (
        "grid of 1000 cars",
        lambda tmp: f1race_env.parallel_env(n_cars=1000),
        ValueError,
        f"at most {max_grid_cars(load_track('sweeper').length, GridLayout())} fit",
    ),
    (
        "grid of 1000 cars, the length",
        lambda tmp: f1race_env.parallel_env(track="hairpin", n_cars=1000),
        ValueError,
        f"{HAIRPIN.length:.1f} m",
    ),
    ("F1Race-v0 with 999 opponents", lambda tmp: F1RaceEnv(n_opponents=999), ValueError, "at most"),
    (
        "random start of 1000 cars",
        lambda tmp: f1race_env.parallel_env(n_cars=1000, start="random"),
        ValueError,
        "at most",
    ),
    (
        "reset(start='random') of too many",
        lambda tmp: f1race_env.parallel_env(
            track="hairpin", n_cars=200, grid=GridLayout(row_spacing=1.0, min_gap=2.0)
        ).reset(options={"start": "random"}),
        ValueError,
        "at most",
    ),
    ("collinear centerline", lambda tmp: Track(COLLINEAR, 1.0, 1.0), TrackError, "encloses no area"),
    ("back-and-forth centerline", lambda tmp: Track(BACK_AND_FORTH, 1.0, 1.0), TrackError, "no area"),
    ("centerline through its own point", lambda tmp: Track(THROUGH_ITS_POINT, 0.2, 0.2), TrackError, "touches itself"),
    ("collinear csv", lambda tmp: get_track(_csv(tmp, "line", COLLINEAR)), TrackFileError, "no area"),
    ("back-and-forth csv", lambda tmp: get_track(_csv(tmp, "fold", BACK_AND_FORTH)), TrackFileError, "no area"),
    (
        "csv through its own point",
        lambda tmp: get_track(_csv(tmp, "touch", THROUGH_ITS_POINT, 0.2)),
        TrackFileError,
        "touches itself",
    ),
    (
        "csv with overlapping surfaces",
        lambda tmp: get_track(_csv(tmp, "pinched", PINCHED, 1.5)),
        TrackFileError,
        "surfaces overlap",
    ),
    ("reset speed 1e200", lambda tmp: _reset_parallel(_states(c3=1e200)), ValueError, "car 1 has speed 1e+200"),
    ("reset speed -50", lambda tmp: _reset_parallel(_states(c3=-50.0)), ValueError, "range [-5, 20]"),
    ("reset steering 1 rad", lambda tmp: _reset_parallel(_states(c2=1.0)), ValueError, "steering angle 1.0"),
    ("reset x 1e300", lambda tmp: _reset_parallel(_states(c0=1e300)), ValueError, "car 1 at position"),
    (
        "reset 50 m off the track",
        lambda tmp: _reset_parallel(_states(c1=HAIRPIN.xy_grid[:, 1].max() + 50.0)),
        ValueError,
        "off the track 'hairpin'",
    ),
    ("reset NaN yaw rate", lambda tmp: _reset_parallel(_states(c5=math.nan)), ValueError, "car 1 has a NaN"),
    ("reset wrong shape", lambda tmp: _reset_parallel(np.zeros((3, 7))), ValueError, "shape (2, 7)"),
    ("F1Race-v0 reset speed 1e200", lambda tmp: _reset_single(_states(c3=1e200)), ValueError, "options['states']"),
    ("F1Race-v0 reset x 1e300", lambda tmp: _reset_single(_states(c0=1e300)), ValueError, "car 1 at position"),
    (
        "RaceSim.reset speed 1e200",
        lambda tmp: RaceSim(HAIRPIN, 2).reset(_states(c3=1e200)),
        ValueError,
        "outside the vehicle's range",
    ),
    ("parallel reset bad seed", lambda tmp: _parallel().reset(seed=-1), gymnasium.error.Error, "Seed must be"),
    ("parallel step before reset, np_random read", lambda tmp: _unreset_parallel().step(REAL), RuntimeError, "reset()"),
    ("parallel state() before reset, np_random read", lambda tmp: _unreset_parallel().state(), RuntimeError, "reset()"),
]


@pytest.mark.parametrize(("case", "call", "error", "phrase"), BAD_INPUT, ids=[row[0] for row in BAD_INPUT])
def test_bad_input_raises_a_clear_error(case, call, error, phrase, tmp_path):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no ComplexWarning, no RuntimeWarning on the way to the error
        with pytest.raises(error) as raised:
            call(tmp_path)
    assert phrase in str(raised.value), (case, str(raised.value))


def test_the_reliability_page_counts_the_env_cases():
    page = (Path(__file__).resolve().parent.parent / "docs" / "reliability.md").read_text()
    match = re.search(r"`tests/test_env_reliability.py` tries (\d+) bad-input cases", page)
    assert match is not None and int(match.group(1)) == len(BAD_INPUT)
    other = int(re.search(r"`tests/test_reliability.py` tries (\d+) bad-input cases", page).group(1))
    total = re.search(r"With\s+the (\d+) above, the suites try (\d+)\.", page)
    assert total is not None and (int(total.group(1)), int(total.group(2))) == (other, other + len(BAD_INPUT))


# --- a failed reset leaves the env as it was ---------------------------------------------------------


def _snapshot(env, sim):
    rng = env.np_random
    return (
        sim.state.copy(),
        sim.s.copy(),
        sim.d.copy(),
        sim.laps.copy(),
        sim.progress.copy(),
        sim.time,
        sim.step_count,
        str(rng.bit_generator.state),
    )


def _assert_same(a, b):
    for x, y in zip(a, b, strict=True):
        if isinstance(x, np.ndarray):
            np.testing.assert_array_equal(x, y)
        else:
            assert x == y


BAD_RESETS = [
    {"options": {"states": "absurd"}},
    {"seed": 5, "options": {"states": "absurd"}},
    {"seed": 5, "options": {"states": "far"}},
    {"seed": 5, "options": {"start": "nowhere"}},
]


def _bad_options(kwargs, n_cars):
    kwargs = {**kwargs, "options": dict(kwargs["options"])}
    kind = kwargs["options"].get("states")
    if kind is not None:
        states = states_on_path(HAIRPIN, -3.0 * np.arange(n_cars))
        if kind == "absurd":
            states[-1, V] = 1e200
        else:
            states[-1, 0] = 1e300
        kwargs["options"]["states"] = states
    return kwargs


@pytest.mark.parametrize("bad", BAD_RESETS)
def test_a_failed_parallel_reset_changes_nothing(bad):
    env, twin = (f1race_env.parallel_env(track="hairpin", n_cars=3, observation="lidar") for _ in range(2))
    for e in (env, twin):
        e.reset(seed=0)
        for _ in range(30):
            e.step({a: np.array([0.1, 0.6], np.float32) for a in e.agents})
    before = _snapshot(env, env.sim)
    with pytest.raises(ValueError):
        env.reset(**_bad_options(bad, 3))
    _assert_same(before, _snapshot(env, env.sim))
    assert env.agents == twin.agents
    for _ in range(20):  # the next steps are those of an env that never saw the bad reset
        out, twin_out = (e.step({a: np.array([0.1, 0.6], np.float32) for a in e.agents}) for e in (env, twin))
        for a in twin.agents:
            np.testing.assert_array_equal(out[0][a], twin_out[0][a])  # LiDAR noise: the generator's draws
            assert out[1][a] == twin_out[1][a]
    e_obs, _ = env.reset()
    t_obs, _ = twin.reset()
    for a in twin.agents:
        np.testing.assert_array_equal(e_obs[a], t_obs[a])


@pytest.mark.parametrize("bad", BAD_RESETS)
def test_a_failed_single_reset_changes_nothing(bad):
    env, twin = (F1RaceEnv(track="hairpin", n_opponents=2) for _ in range(2))
    for e in (env, twin):
        e.reset(seed=0)
        for _ in range(30):
            e.step(np.array([0.0, 0.5]))
    specs = list(env.opponent_specs)
    opponents = env.opponents
    before = _snapshot(env, env.core.sim)
    with pytest.raises(ValueError):
        env.reset(**_bad_options(bad, 3))
    _assert_same(before, _snapshot(env, env.core.sim))
    assert env.opponent_specs == specs and env.opponents is opponents
    for _ in range(20):
        out, twin_out = (e.step(np.array([0.0, 0.5])) for e in (env, twin))
        np.testing.assert_array_equal(out[0], twin_out[0])
        assert out[1] == twin_out[1]
    np.testing.assert_array_equal(env.reset()[0], twin.reset()[0])
    assert [s.kind for s in env.opponent_specs] == [s.kind for s in twin.opponent_specs]


def test_seeded_resets_still_repeat_bit_for_bit():
    env = F1RaceEnv(track="hairpin", n_opponents=3)
    a = env.reset(seed=3)[1]["opponent_states"]
    env.step(np.zeros(2))
    np.testing.assert_array_equal(a, env.reset(seed=3)[1]["opponent_states"])


# --- grid size, state ranges ------------------------------------------------------------------------


def test_the_largest_grid_fits_and_starts_clean():
    most = max_grid_cars(HAIRPIN.length, GridLayout())
    assert most == int(HAIRPIN.length // 1.5)
    env = f1race_env.parallel_env(track="hairpin", n_cars=most, observed_opponents=0)
    env.reset(seed=0)
    env.step({a: np.array([0.0, 0.0], np.float32) for a in env.agents})
    assert not env.sim.collided.any() and not env.sim.off_track.any()
    with pytest.raises(ValueError, match=f"at most {most} fit"):
        f1race_env.parallel_env(track="hairpin", n_cars=most + 1)


def test_states_inside_the_margins_are_accepted():
    v = VehicleParams()
    states = _states()
    states[0, V], states[1, V] = v.v_max + 2.0, v.v_min - 2.0  # 10 % of the speed range is 2.5 m/s
    states[0, DELTA] = v.s_max + 0.05
    sim = RaceSim(HAIRPIN, 2)
    sim.reset(states)
    np.testing.assert_array_equal(sim.state, states)


# --- degenerate and real-like tracks ----------------------------------------------------------------


def test_track_problems_reports_degenerate_centerlines():
    assert any("no area" in p for p in track_problems(np.array(COLLINEAR)))
    assert any("touches itself" in p for p in track_problems(np.array(THROUGH_ITS_POINT)))
    assert track_problems(HAIRPIN.points) == []


def _tight_track(radius: float, half_width: float) -> Track:
    """A 20 m square whose four corners are quarter circles of `radius` (m), points every 0.2 m or so."""
    corners = [(10.0, 10.0), (-10.0, 10.0), (-10.0, -10.0), (10.0, -10.0)]
    points = []
    for k, (cx, cy) in enumerate(corners):
        start = k * 0.5 * math.pi
        centre = np.array([cx, cy]) - radius * np.array(
            [math.cos(start + 0.25 * math.pi), math.sin(start + 0.25 * math.pi)]
        ) * math.sqrt(2)
        arc = start + np.linspace(0.0, 0.5 * math.pi, 6, endpoint=False)
        points.append(centre + radius * np.column_stack([np.cos(arc), np.sin(arc)]))
        end = centre + radius * np.array([math.cos(start + 0.5 * math.pi), math.sin(start + 0.5 * math.pi)])
        nxt = np.array(corners[(k + 1) % 4]) - radius * np.array(
            [math.cos(start + 0.75 * math.pi), math.sin(start + 0.75 * math.pi)]
        ) * math.sqrt(2)
        nxt = nxt + radius * np.array([math.cos(start + 0.5 * math.pi), math.sin(start + 0.5 * math.pi)])
        points.append(np.linspace(end, nxt, 100, endpoint=False))
    return Track(np.vstack(points), half_width, half_width, name=f"square-{radius}")


def test_real_like_tight_tracks_load_and_pass(tmp_path):
    tight = _tight_track(0.5, 0.2)  # corners as tight as real F1TENTH circuits' (0.42 to 1.82 m)
    assert 0.4 < 1 / np.abs(tight.curvature_grid).max() < 0.5
    assert track_problems(tight) == []
    write_centerline_csv(tmp_path / "tight.csv", tight)
    with warnings.catch_warnings():
        warnings.simplefilter("error", TrackWarning)
        assert get_track(str(tmp_path / "tight.csv")).name == "tight"
    too_tight = _tight_track(0.3, 0.1)  # radius below 0.4 m: loads, with a warning
    write_centerline_csv(tmp_path / "too_tight.csv", too_tight)
    with pytest.warns(TrackWarning, match="below the minimum 0.4 m"):
        get_track(str(tmp_path / "too_tight.csv"))


def test_the_generator_makes_real_like_tracks():
    """`REAL_LIKE`: 2.2 m wide, 250 to 550 m, chicanes as tight as real circuits' (0.42 to 1.82 m)."""
    radii = []
    for seed in range(4):
        track = get_track(f"generated-tight-{seed}")
        assert track.name == f"generated-tight-{seed}" and track_problems(track) == []
        assert 250.0 <= track.length <= 550.0
        assert track.width_left_grid.min() == track.width_right_grid.min() == pytest.approx(1.1)
        radius = 1 / np.abs(track.curvature_grid)
        radii.append(radius.min())
        assert (radius < 1.1).any()  # bends tighter than the half-width: the inner edge is a corner there
        np.testing.assert_array_equal(track.points, generate_track(seed, **REAL_LIKE).points)
    assert 0.4 <= min(radii) < 0.6 and max(radii) < 1.82


def test_the_off_track_test_is_the_distance_to_the_centerline_on_tight_bends():
    """Where a bend is tighter than the half-width, a point is on the track when it lies within the width of
    some centerline point (the oracle: the nearest of 1 cm samples, by a k-d tree). Cars placed all over the
    tightest bends of a real-like track are flagged off it exactly when a body corner is beyond that width."""
    from scipy.spatial import cKDTree

    track = get_track("generated-tight-1")
    vehicle = VehicleParams()
    rng = np.random.default_rng(0)
    tight = track.s_grid[np.abs(track.curvature_grid) > 1 / 1.1]
    n = 400
    s = rng.choice(tight, n) + rng.uniform(-1.5, 1.5, n)
    d = rng.uniform(-1.4, 1.4, n)
    states = np.zeros((n, 7))
    states[:, :2] = track.to_cartesian(s, d)
    states[:, PSI] = track.heading(s) + rng.uniform(-0.6, 0.6, n)
    states[:, V] = 1.0
    sim = RaceSim(track, n, collisions=False, crash_mode="ignore")
    sim.reset(states)

    fine = np.arange(0.0, track.length, 0.01)
    tree = cKDTree(track.position(fine))
    c, sn = np.cos(states[:, PSI]), np.sin(states[:, PSI])
    worst = np.zeros(n)
    for a, b in [(1, 1), (1, -1), (-1, 1), (-1, -1)]:
        along, across = a * vehicle.length / 2, b * vehicle.width / 2
        corner = states[:, :2] + np.column_stack([along * c - across * sn, along * sn + across * c])
        worst = np.maximum(worst, tree.query(corner)[0])
    clear = np.abs(worst - 1.1) > 0.01  # the 1 cm oracle cannot tell closer calls
    assert clear.sum() > 0.9 * n and 0.2 < (worst > 1.1).mean() < 0.8, (worst > 1.1).mean()
    np.testing.assert_array_equal(sim.off_track[clear], (worst > 1.1)[clear])
