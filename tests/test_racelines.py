"""Race lines: minimum-curvature optimisation, offset lines, speed profiles, CSV round trip."""

import numpy as np
import pytest
from scipy import sparse
from scipy.optimize import lsq_linear

from f1race_env import racelines as rl
from f1race_env.path import ClosedPath
from f1race_env.racelines import (
    RACELINE_KINDS,
    RaceLine,
    centerline,
    lateral_bounds,
    load_raceline,
    make_raceline,
    min_curvature_line,
    offset_line,
    standard_lines,
    velocity_profile,
)
from f1race_env.track import Track
from f1race_env.vehicle import VehicleParams

VEHICLE = VehicleParams()
LIMITS = {"a_lat_max": 6.0, "a_accel_max": 4.0, "a_brake_max": 5.0, "v_max": 8.0}
SLOW = {"a_lat_max": 2.0, "a_accel_max": 1.0, "a_brake_max": 1.5, "v_max": 7.0}  # no bend at the cap


# --- synthetic tracks ---------------------------------------------------------------------------------


def wobbly_circle(width: float = 2.2) -> Track:
    """r = 30 + 5 sin(3 a): bends both ways, about 200 m."""
    a = np.linspace(0.0, 2 * np.pi, 600, endpoint=False)
    r = 30.0 + 5.0 * np.sin(3 * a)
    return Track(np.stack([r * np.cos(a), r * np.sin(a)], axis=1), width / 2, width / 2, name="wobbly")


def rounded_rectangle(length: float = 40.0, height: float = 20.0, radius: float = 5.0) -> Track:
    """Counter-clockwise rectangle with quarter-circle corners: straights and tight bends."""
    hx, hy = length / 2 - radius, height / 2 - radius
    corners = [(hx, hy), (-hx, hy), (-hx, -hy), (hx, -hy)]
    points = []
    for k, (cx, cy) in enumerate(corners):
        a0 = k * np.pi / 2
        arc = a0 + np.linspace(0.0, np.pi / 2, 20, endpoint=False)
        points.append(np.stack([cx + radius * np.cos(arc), cy + radius * np.sin(arc)], axis=1))
        end = np.array([cx + radius * np.cos(a0 + np.pi / 2), cy + radius * np.sin(a0 + np.pi / 2)])
        nxt = np.array(corners[(k + 1) % 4]) + radius * np.array([np.cos(a0 + np.pi / 2), np.sin(a0 + np.pi / 2)])
        u = np.linspace(0.0, 1.0, int(np.linalg.norm(nxt - end) / 0.4), endpoint=False)
        points.append(end + u[:, None] * (nxt - end))
    return Track(np.concatenate(points), 1.1, 1.1, name="rounded-rectangle")


def pinched_track() -> Track:
    """The wobbly circle with a 25 m stretch (s = 87.5 to 112.5) where the left half-width is 0.6 m, not 1.1 m.

    The width changes abruptly (over 1 m): a line that merely followed its bound would jerk sideways.
    """
    base = wobbly_circle()
    s = base.vertex_s
    left = 1.1 - 0.5 * np.clip(12.5 - np.abs(s - 100.0), 0.0, 1.0)
    return Track(base.points, 1.1, left, name="pinched")


SYNTHETIC = {"wobbly": wobbly_circle, "rounded-rectangle": rounded_rectangle, "pinched": pinched_track}


def curvature_energy(line: RaceLine) -> float:
    """Integral of kappa^2 ds along the line."""
    return float(np.sum(line.path.curvature_grid**2) * line.path.ds)


def assert_inside_corridor(line: RaceLine, margin: float, tol: float = 0.01) -> None:
    s, d = line.track.to_frenet(line.path.xy_grid)
    lower, upper = lateral_bounds(line.track, s, VEHICLE, margin)
    assert np.all(d <= upper + tol), float(np.max(d - upper))
    assert np.all(d >= lower - tol), float(np.max(lower - d))
    np.testing.assert_allclose(d, line.offset_grid, atol=1e-9)


# --- minimum curvature --------------------------------------------------------------------------------


@pytest.mark.parametrize("make_track", SYNTHETIC.values(), ids=SYNTHETIC.keys())
def test_min_curvature_line_is_straighter_faster_and_inside(make_track):
    track = make_track()
    margin = 0.1
    race = min_curvature_line(track, VEHICLE, margin=margin, **LIMITS)
    center = centerline(track, VEHICLE, **LIMITS)
    assert curvature_energy(race) < 0.95 * curvature_energy(center)
    assert race.lap_time() < center.lap_time()
    assert_inside_corridor(race, margin)
    # it uses the corridor: somewhere it touches each edge
    assert race.offset_grid.max() > 0.9 * lateral_bounds(track, track.s_grid, VEHICLE, margin)[1].max()
    assert race.offset_grid.min() < -0.9 * (1.1 - VEHICLE.width / 2 - margin)


@pytest.mark.parametrize("clockwise", [False, True])
def test_min_curvature_line_on_a_circle_hugs_the_inner_edge(clockwise):
    a = np.linspace(0.0, 2 * np.pi, 400, endpoint=False)
    points = 20.0 * np.stack([np.cos(a), np.sin(a)], axis=1)
    track = Track(points[::-1] if clockwise else points, 1.1, 1.1)
    margin = 0.15
    bound = 1.1 - VEHICLE.width / 2 - margin
    race = min_curvature_line(track, VEHICLE, margin=margin)
    inner = -bound if clockwise else bound  # the inner edge is on the left of a counter-clockwise circle
    np.testing.assert_allclose(race.offset_grid, inner, atol=2e-3)
    assert race.length == pytest.approx(2 * np.pi * (20.0 - bound), rel=1e-4)


def test_more_margin_gives_a_narrower_line():
    track = rounded_rectangle()
    wide = min_curvature_line(track, VEHICLE, margin=0.05)
    narrow = min_curvature_line(track, VEHICLE, margin=0.4)
    assert np.abs(narrow.offset_grid).max() < np.abs(wide.offset_grid).max() - 0.3
    assert_inside_corridor(narrow, 0.4)
    assert wide.lap_time() < narrow.lap_time()


def test_box_least_squares_matches_scipy():
    rng = np.random.default_rng(0)
    n = 40
    rows = sparse.identity(n, format="csr")[np.arange(60) % n]
    a = (sparse.random(60, n, density=0.2, random_state=1, format="csr") + rows).tocsr()
    b = rng.normal(size=60) * 3
    lower = -rng.uniform(0.1, 1.0, n)
    upper = rng.uniform(0.1, 1.0, n)
    lower[5] = upper[5] = 0.3  # a pinned variable
    ours = rl.box_least_squares(a, b, lower, upper)
    ref = lsq_linear(a.toarray(), b, bounds=(lower - 1e-12 * (lower == upper), upper), tol=1e-14).x
    assert np.sum(ours <= lower + 1e-9) + np.sum(ours >= upper - 1e-9) > 5  # bounds are active
    assert ours[5] == 0.3
    np.testing.assert_allclose(ours, ref, atol=1e-6)


# --- velocity profile ---------------------------------------------------------------------------------


def test_profile_on_a_circle_is_constant_and_capped():
    path = Track.circle(radius=20.0)
    below_cap = velocity_profile(path, a_lat_max=2.0, a_accel_max=3.0, a_brake_max=3.0, v_max=8.0)
    np.testing.assert_allclose(below_cap, np.sqrt(2.0 * 20.0), rtol=1e-4)  # spline curvature of a polygon
    capped = velocity_profile(path, a_lat_max=6.0, a_accel_max=3.0, a_brake_max=3.0, v_max=8.0)
    np.testing.assert_allclose(capped, 8.0, rtol=1e-12)


@pytest.mark.parametrize("make_track", SYNTHETIC.values(), ids=SYNTHETIC.keys())
def test_profile_respects_its_limits_around_the_whole_loop(make_track):
    path = make_track()
    v = velocity_profile(path, **SLOW)
    kappa = np.abs(path.curvature_grid)
    assert np.all(v <= SLOW["v_max"] + 1e-12)
    assert np.all(v**2 * kappa <= SLOW["a_lat_max"] * (1 + 1e-9))
    # consecutive samples including the wrap from the last sample to the first
    dv2 = np.roll(v, -1) ** 2 - v**2
    use = v**2 * kappa / SLOW["a_lat_max"]
    accel_budget = SLOW["a_accel_max"] * np.sqrt(np.clip(1 - use**2, 0, None))
    assert np.all(dv2 <= 2 * accel_budget * path.ds + 1e-9)
    brake_budget = SLOW["a_brake_max"] * np.sqrt(np.clip(1 - np.roll(use, -1) ** 2, 0, None))
    assert np.all(-dv2 <= 2 * brake_budget * path.ds + 1e-9)
    assert np.all(dv2 <= 2 * SLOW["a_accel_max"] * path.ds + 1e-9)
    assert np.all(-dv2 <= 2 * SLOW["a_brake_max"] * path.ds + 1e-9)
    # not trivially slow: the profile reaches its cap and runs free between bends
    cap = np.minimum(np.sqrt(SLOW["a_lat_max"] / np.maximum(kappa, 1e-12)), SLOW["v_max"])
    assert np.isclose(v, cap).mean() > 0.02
    assert (v < 0.98 * cap).mean() > 0.05  # braking and acceleration zones exist


def test_profile_closes_the_loop_whatever_the_start():
    """The profile of a path does not depend on where the path starts."""
    path = rounded_rectangle()  # a track is its centerline path
    k = len(path.points) // 3
    rolled = ClosedPath(np.roll(path.points, -k, axis=0), resolution=path.ds)  # starts at point k
    v = velocity_profile(path, **LIMITS)
    v_rolled = velocity_profile(rolled, **LIMITS)
    s_rolled = np.mod(path.vertex_s[k] + rolled.s_grid, path.length)  # the same places on the first path
    assert abs(rolled.length - path.length) < 1e-6
    np.testing.assert_allclose(v_rolled, np.interp(s_rolled, path.s_grid, v, period=path.length), atol=0.05)


def test_bad_profile_limits_are_rejected():
    path = Track.circle()
    with pytest.raises(ValueError, match="a_brake_max"):
        velocity_profile(path, a_lat_max=5.0, a_accel_max=3.0, a_brake_max=0.0)
    with pytest.raises(ValueError, match="v_max"):
        velocity_profile(path, 5.0, 3.0, 3.0, v_max=float("nan"))


def test_default_limits_come_from_the_vehicle():
    slippery = VehicleParams(mu=0.5)
    line = centerline(rounded_rectangle(), slippery)
    grippy = centerline(rounded_rectangle(), VEHICLE)
    assert line.lap_time() > grippy.lap_time()
    limits = rl.profile_limits(slippery)
    assert limits["a_lat_max"] == pytest.approx(rl.PROFILE_LATERAL_FACTOR * 0.5 * 9.81)
    assert limits["a_accel_max"] <= slippery.a_max and limits["v_max"] <= slippery.v_max


# --- offset lines -------------------------------------------------------------------------------------


@pytest.mark.parametrize("offset", [0.5, -0.5, 0.3])
def test_offset_line_lies_at_the_requested_offset(offset):
    track = wobbly_circle()
    line = offset_line(track, offset, vehicle=VEHICLE)
    np.testing.assert_allclose(line.offset_grid, offset, atol=1e-4)
    # a parallel curve: its length is the centerline's minus offset x total turning (2 pi)
    assert line.length == pytest.approx(track.length - 2 * np.pi * offset, abs=0.02)


def test_too_large_offset_is_clipped_into_the_corridor():
    track = wobbly_circle()
    margin = 0.2
    bound = 1.1 - VEHICLE.width / 2 - margin
    for offset in (2.0, -2.0):
        line = offset_line(track, offset, vehicle=VEHICLE, margin=margin)
        assert_inside_corridor(line, margin, tol=1e-4)
        np.testing.assert_allclose(line.offset_grid, np.sign(offset) * bound, atol=1e-4)


def test_offset_line_eases_smoothly_through_a_narrow_stretch():
    track = pinched_track()
    margin = 0.2
    line = offset_line(track, 0.5, vehicle=VEHICLE, margin=margin)
    assert_inside_corridor(line, margin, tol=2e-3)
    s, d = track.to_frenet(line.path.xy_grid)
    far = np.abs(track.distance_ahead(100.0, s)) > 12.5 + 2 * rl.OFFSET_TRANSITION + 0.5
    np.testing.assert_allclose(d[far], 0.5, atol=1e-4)
    assert d.min() < 0.3  # pulled in at the pinch (bound there 0.6 - 0.155 - 0.2 = 0.245)
    order = np.argsort(s)
    slope = np.diff(d[order]) / np.diff(s[order])
    assert np.abs(slope).max() < 0.15


def test_offset_stays_regular_in_a_tight_bend():
    track = Track.circle(radius=0.8, width=2.2, n_points=120)
    lower, upper = lateral_bounds(track, track.s_grid, VEHICLE, 0.1)
    assert np.all(upper * np.abs(track.curvature_grid) <= rl.MAX_CURVATURE_OFFSET + 1e-9)
    line = offset_line(track, 1.0, vehicle=VEHICLE, margin=0.1)
    s, d = track.to_frenet(line.path.xy_grid)
    assert np.all(np.abs(d * track.curvature(s)) < rl.MAX_CURVATURE_OFFSET + 0.01)
    assert np.all(line.path.curvature_grid > 0)  # still a convex loop, not folded


# --- factory, CSV, validation -------------------------------------------------------------------------


def test_make_raceline_and_standard_lines():
    track = rounded_rectangle()
    lines = standard_lines(track)
    assert tuple(lines) == RACELINE_KINDS
    for kind, line in lines.items():
        assert line.name == kind and line.track is track
        assert line.speed_grid.shape == line.path.s_grid.shape == line.offset_grid.shape
    np.testing.assert_allclose(lines["left"].offset_grid, 0.5, atol=1e-4)
    np.testing.assert_allclose(lines["right"].offset_grid, -0.5, atol=1e-4)
    assert lines["race"].lap_time() < lines["center"].lap_time()
    right = make_raceline(track, "right", offset=0.3, margin=0.2)
    np.testing.assert_allclose(right.offset_grid, -0.3, atol=1e-4)
    with pytest.raises(ValueError, match="unknown race line kind 'fast'"):
        make_raceline(track, "fast")
    with pytest.raises(ValueError, match="distance"):
        make_raceline(track, "left", offset=-0.5)


def test_speed_interpolation_and_lap_time():
    track = Track.circle(radius=20.0)
    line = centerline(track, VEHICLE, a_lat_max=2.0, a_accel_max=3.0, a_brake_max=3.0)
    v = np.sqrt(40.0)
    np.testing.assert_allclose(line.speed(np.array([-3.0, 0.0, 17.3, line.length + 1.0])), v, rtol=1e-4)
    assert line.lap_time() == pytest.approx(line.length / v, rel=1e-4)
    assert line.lap_time(0.5) == pytest.approx(2 * line.lap_time())
    with pytest.raises(ValueError, match="speed_factor"):
        line.lap_time(0.0)
    with pytest.raises(ValueError, match="shape"):
        RaceLine("bad", track, line.path, line.speed_grid[:-1])


def test_csv_round_trip(tmp_path):
    pytest.importorskip("f1race_env.io")
    track = wobbly_circle()
    line = min_curvature_line(track, VEHICLE)
    file = tmp_path / "race.csv"
    line.to_csv(file)
    loaded = load_raceline(file, track)
    assert loaded.name == "race"
    assert loaded.length == pytest.approx(line.length, abs=1e-6)
    s = np.linspace(0.0, line.length, 777, endpoint=False)
    np.testing.assert_allclose(loaded.path.position(s), line.path.position(s), atol=1e-6)
    np.testing.assert_allclose(loaded.speed(s), line.speed(s), atol=1e-4)
    assert loaded.lap_time() == pytest.approx(line.lap_time(), rel=1e-5)
    np.testing.assert_allclose(
        loaded.offset_grid, np.interp(loaded.path.s_grid, line.path.s_grid, line.offset_grid), atol=1e-4
    )


def _builtin_tracks() -> list[str]:
    try:
        from f1race_env.tracks import list_tracks
    except ImportError:
        return []
    return list_tracks()


@pytest.mark.parametrize("name", _builtin_tracks())
def test_standard_lines_on_builtin_tracks(name):
    from f1race_env.tracks import load_track

    track = load_track(name)
    lines = standard_lines(track)
    race, center = lines["race"], lines["center"]
    assert_inside_corridor(race, rl.DEFAULT_MARGIN)
    assert curvature_energy(race) < curvature_energy(center)
    assert race.lap_time() < center.lap_time()
    for kind, sign in (("left", 1.0), ("right", -1.0)):
        line = lines[kind]
        assert_inside_corridor(line, rl.DEFAULT_MARGIN, tol=2e-3)
        fits = line.offset_grid * sign > rl.DEFAULT_OFFSET - 1e-3
        assert fits.mean() > 0.8  # at the requested offset except where the corridor is narrower
