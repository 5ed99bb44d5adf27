"""Lidar: closed-form ranges on a circular track, other cars, max range, noise, and the fast kernel against
a brute-force every-beam-against-every-segment reference."""

import numpy as np
import pytest

from f1race_env import lidar as lidar_module
from f1race_env.lidar import Lidar
from f1race_env.sim import states_on_path
from f1race_env.track import Track
from f1race_env.vehicle import PSI, STATE_DIM, VehicleParams

VEH = VehicleParams()
R, WIDTH = 20.0, 2.2
R_IN, R_OUT = R - WIDTH / 2, R + WIDTH / 2


@pytest.fixture(scope="module")
def circle():
    return Track.circle(R, WIDTH)


def _pose(x, y, psi):
    state = np.zeros(STATE_DIM)
    state[0], state[1], state[PSI] = x, y, psi
    return state


def _lane_pose(angle, radius=R):
    """A car on the circle of `radius` at polar `angle`, facing along the (counter-clockwise) lane."""
    return _pose(radius * np.cos(angle), radius * np.sin(angle), angle + np.pi / 2)


def _ray_circle(p, u, rho):
    """Distance along unit rays u (B, 2) from p to the circle of radius rho about the origin (inf: miss)."""
    b = u @ p
    disc = b * b - (p @ p - rho * rho)
    root = np.sqrt(np.maximum(disc, 0.0))
    near, far = -b - root, -b + root
    dist = np.where(near >= 0.0, near, far)
    return np.where((disc >= 0.0) & (far >= 0.0), dist, np.inf)


def _chord_sagitta(lidar, rho):
    """Largest gap between a circle of radius rho and the chords of the wall polyline that stands for it."""
    walls = [w for w in lidar.walls if abs(np.linalg.norm(w, axis=1).mean() - rho) < 0.1]
    assert len(walls) == 1
    chords = np.linalg.norm(np.roll(walls[0], -1, axis=0) - walls[0], axis=1)
    return float((chords**2).max() / (8.0 * rho))


@pytest.mark.parametrize("n_beams, fov", [(1080, 4.7), (721, 2 * np.pi)])
@pytest.mark.parametrize("angle, offset", [(0.0, 0.0), (2.0, 0.0), (-2.5, 0.4), (4.0, -0.6)])
def test_circle_closed_form(circle, n_beams, fov, angle, offset):
    lidar = Lidar(circle, n_beams=n_beams, fov=fov, max_range=30.0, noise_std=0.0)
    state = _lane_pose(angle, R + offset)
    got = lidar.scan(state[None])[0].astype(np.float64)
    p = state[:2]
    phi = state[PSI] + lidar.beam_angles
    u = np.stack([np.cos(phi), np.sin(phi)], axis=1)
    d_in, d_out = _ray_circle(p, u, R_IN), _ray_circle(p, u, R_OUT)
    want = np.minimum(np.minimum(d_in, d_out), 30.0)
    # The walls are chords of the circles: a hit may be short of the circle by the sagitta over the cosine
    # of the incidence angle. Leave out grazing hits, where that bound is loose (and a chord can be missed).
    hit = p + want[:, None] * u
    cos_inc = np.abs(np.einsum("ij,ij->i", u, hit)) / np.linalg.norm(hit, axis=1)
    sagitta = max(_chord_sagitta(lidar, R_IN), _chord_sagitta(lidar, R_OUT))
    keep = cos_inc > 0.2
    assert keep.mean() > 0.85
    bound = sagitta / cos_inc[keep] + 1e-5  # float32 output: about 2e-6 at 30 m
    err = want[keep] - got[keep]
    assert np.all(np.abs(err) <= bound), np.abs(err).max()
    assert np.abs(err[cos_inc[keep] > 0.5]).max() < 1e-3
    # chords lie inside the circles: nearer than the outer wall, farther than the inner one
    outer = (d_out <= d_in)[keep] & (want[keep] < 30.0)
    assert np.all(err[outer] >= -1e-5) and np.all(err[~outer] <= 1e-5)


def test_beams_beyond_max_range_return_max_range(circle):
    lidar = Lidar(circle, n_beams=541, fov=4.7, max_range=5.0, noise_std=0.0)
    state = _lane_pose(1.0)
    got = lidar.scan(state[None])[0]
    p = state[:2]
    phi = state[PSI] + lidar.beam_angles
    u = np.stack([np.cos(phi), np.sin(phi)], axis=1)
    true = np.minimum(_ray_circle(p, u, R_IN), _ray_circle(p, u, R_OUT))
    far = true > 5.0 + 1e-3
    assert far.sum() > 50 and (~far).sum() > 50
    assert np.all(got[far] == np.float32(5.0))
    assert np.all(got <= 5.0)
    # with noise, ranges are still clipped to [0, max_range]
    noisy = Lidar(circle, n_beams=541, fov=4.7, max_range=5.0, noise_std=0.5).scan(
        state[None], rng=np.random.default_rng(0)
    )
    assert noisy.max() == np.float32(5.0) and noisy.min() >= 0.0


@pytest.mark.parametrize("mount", [0.0, 0.2])
def test_car_ahead_rear_face(circle, mount):
    lidar = Lidar(circle, n_beams=1081, fov=4.7, noise_std=0.0, mount_offset=mount)
    ego = _lane_pose(0.3)
    gap = 3.0
    heading = np.array([np.cos(ego[PSI]), np.sin(ego[PSI])])
    other = _pose(*(ego[:2] + gap * heading), ego[PSI])
    ranges = lidar.scan(np.stack([ego, other])).astype(np.float64)[0]
    centre = (lidar.n_beams - 1) // 2
    assert abs(lidar.beam_angles[centre]) < 1e-12
    face = gap - VEH.length / 2 - mount
    assert ranges[centre] == pytest.approx(face, abs=1e-5)
    # every beam that meets the rear face: range = face / cos(angle), out to the face's corners
    theta = lidar.beam_angles
    on_face = np.abs(np.tan(theta)) * face < VEH.width / 2 - 1e-6
    on_face &= np.abs(theta) < np.pi / 2
    assert on_face.sum() >= 10
    np.testing.assert_allclose(ranges[on_face], face / np.cos(theta[on_face]), atol=1e-5)
    # just outside the face the walls are seen, far beyond it
    outside = np.flatnonzero(on_face)[[0, -1]] + [-2, 2]
    assert np.all(ranges[outside] > gap + 1.0)


def test_car_broadside_and_inactive(circle):
    lidar = Lidar(circle, n_beams=1081, fov=4.7, noise_std=0.0)
    ego = _lane_pose(-1.0)
    heading = np.array([np.cos(ego[PSI]), np.sin(ego[PSI])])
    other = _pose(*(ego[:2] + 4.0 * heading), ego[PSI] + np.pi / 2)
    states = np.stack([ego, other])
    centre = (lidar.n_beams - 1) // 2
    seen = lidar.scan(states)
    assert seen[0, centre] == pytest.approx(4.0 - VEH.width / 2, abs=1e-5)
    # the other car is turned a quarter left, so the ego car lies on its left (+pi/2) and shows its front
    look = np.argmin(np.abs(lidar.beam_angles - np.pi / 2))
    assert seen[1, look] == pytest.approx(4.0 - VEH.length / 2, abs=1e-4)
    alone = lidar.scan(ego[None])
    hidden = lidar.scan(states, active=np.array([True, False]))
    np.testing.assert_array_equal(hidden[0], alone[0])  # an inactive car is not an obstacle
    assert hidden[0, centre] > 6.0  # the outer wall, sqrt(R_OUT**2 - R**2) ahead
    # an inactive car still gets a scan of the walls and the active cars
    np.testing.assert_array_equal(hidden[1], seen[1])


def test_noise(circle):
    std = 0.05
    lidar = Lidar(circle, n_beams=1080, noise_std=std, max_range=30.0)
    states = np.stack([_lane_pose(a) for a in (0.0, 1.5, 3.0, 4.5)])
    clean = lidar.distances(states)
    a = lidar.scan(states, rng=np.random.default_rng(7))
    b = lidar.scan(states, rng=np.random.default_rng(7))
    c = lidar.scan(states, rng=np.random.default_rng(8))
    assert a.dtype == np.float32 and a.shape == (4, 1080)
    np.testing.assert_array_equal(a, b)
    assert np.mean(a != c) > 0.99
    free = clean < 30.0 - 6 * std  # clipping at max_range would bias the residuals
    resid = (a.astype(np.float64) - clean)[free]
    n = resid.size
    assert n > 3000
    # sample std of n normals: standard error std / sqrt(2 n); float32 rounding adds < 2e-6
    assert abs(resid.std() - std) < 5 * std / np.sqrt(2 * n) + 1e-5
    assert abs(resid.mean()) < 5 * std / np.sqrt(n) + 1e-5
    np.testing.assert_array_equal(lidar.scan(states), clean.astype(np.float32))  # rng None: no noise
    quiet = Lidar(circle, n_beams=1080, noise_std=0.0)
    np.testing.assert_array_equal(quiet.scan(states, rng=np.random.default_rng(7)), clean.astype(np.float32))


# --- brute force reference -------------------------------------------------------------------------------


def _box_segments(state):
    c, s = np.cos(state[PSI]), np.sin(state[PSI])
    hl, hw = VEH.length / 2, VEH.width / 2
    local = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]])
    corners = local @ np.array([[c, s], [-s, c]]) + state[:2]
    return np.hstack([corners, np.roll(corners, -1, axis=0)])


def _brute_force(lidar, states, active):
    """Every beam against every wall and car segment, in world coordinates."""
    walls = np.concatenate([np.hstack([w, np.roll(w, -1, axis=0)]) for w in lidar.walls])
    out = np.empty((len(states), lidar.n_beams))
    for i, state in enumerate(states):
        others = [_box_segments(states[j]) for j in range(len(states)) if j != i and active[j]]
        seg = np.concatenate([walls, *others])
        psi = state[PSI]
        p = state[:2] + lidar.mount_offset * np.array([np.cos(psi), np.sin(psi)])
        phi = psi + lidar.beam_angles
        dx, dy = np.cos(phi)[:, None], np.sin(phi)[:, None]  # (B, 1)
        ax, ay = seg[:, 0] - p[0], seg[:, 1] - p[1]  # (S,)
        ex, ey = seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1]
        denom = dx * ey - dy * ex  # (B, S)
        with np.errstate(divide="ignore", invalid="ignore"):
            r = (ax * ey - ay * ex) / denom
            t = (ax * dy - ay * dx) / denom
        ok = (denom != 0.0) & (r >= 0.0) & (t >= 0.0) & (t <= 1.0)
        out[i] = np.minimum(np.where(ok, r, np.inf).min(axis=1), lidar.max_range)
    return out


@pytest.fixture(scope="module")
def wobbly():
    a = np.linspace(0.0, 2 * np.pi, 240, endpoint=False)
    radius = 25.0 + 5.0 * np.sin(3 * a) + 2.0 * np.cos(7 * a)
    pts = np.stack([radius * np.cos(a), 0.7 * radius * np.sin(a)], axis=1)
    widths = 1.1 + 0.3 * np.sin(5 * a)
    return Track(pts, widths, widths[::-1].copy(), name="wobbly")


def _random_states(track, rng, n):
    s = rng.uniform(0.0, track.length, n)
    s[: n // 2] = s[0] + rng.uniform(0.0, 6.0, n // 2)  # a pack of cars that see each other
    d = rng.uniform(-0.8, 0.8, n)
    states = states_on_path(track, s, d)
    states[:, PSI] += rng.normal(0.0, 0.6, n)
    return states


@pytest.mark.parametrize(
    "kw",
    [
        {},
        {"fov": 2 * np.pi, "n_beams": 999, "mount_offset": 0.25},
        {"fov": 1.0, "n_beams": 64, "max_range": 8.0},
        {"n_beams": 1, "fov": 0.5},
        {"n_beams": 2, "fov": 2 * np.pi, "max_range": 60.0},
    ],
)
def test_kernel_matches_brute_force(wobbly, kw):
    lidar = Lidar(wobbly, noise_std=0.0, **kw)
    rng = np.random.default_rng(len(kw) + lidar.n_beams)
    for n_cars in (1, 3, 8):
        states = _random_states(wobbly, rng, n_cars)
        active = rng.random(n_cars) < 0.75
        got = lidar.distances(states, active)
        want = _brute_force(lidar, states, active)
        np.testing.assert_allclose(got, want, rtol=0.0, atol=1e-9)


def test_parallel_path_matches_serial(wobbly, monkeypatch):
    lidar = Lidar(wobbly, n_beams=360, noise_std=0.0)
    states = _random_states(wobbly, np.random.default_rng(11), 40)
    assert len(states) >= lidar_module.PARALLEL_MIN_CARS  # runs the threaded kernel
    threaded = lidar.distances(states)
    monkeypatch.setattr(lidar_module, "PARALLEL_MIN_CARS", 10**6)
    serial = lidar.distances(states)
    np.testing.assert_array_equal(threaded, serial)
    active = np.ones(40, dtype=bool)
    np.testing.assert_allclose(serial, _brute_force(lidar, states, active), rtol=0.0, atol=1e-9)


def test_brute_force_sees_cars(wobbly):
    """The reference check above is only meaningful if cars block beams in it: make sure they do."""
    lidar = Lidar(wobbly, noise_std=0.0)
    states = _random_states(wobbly, np.random.default_rng(3), 6)
    with_cars = lidar.distances(states)
    walls_only = np.stack([lidar.distances(st[None])[0] for st in states])
    assert np.mean(with_cars < walls_only - 1e-6) > 0.01


def test_bad_arguments(circle):
    with pytest.raises(ValueError, match="n_beams"):
        Lidar(circle, n_beams=0)
    with pytest.raises(ValueError, match="fov"):
        Lidar(circle, fov=7.0)
    with pytest.raises(ValueError, match="max_range"):
        Lidar(circle, max_range=-1.0)
    with pytest.raises(ValueError, match="noise_std"):
        Lidar(circle, noise_std=-0.1)
    lidar = Lidar(circle, n_beams=10)
    with pytest.raises(ValueError, match="shape"):
        lidar.scan(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="NaN"):
        lidar.scan(np.full((1, STATE_DIM), np.nan))
    with pytest.raises(ValueError, match="active"):
        lidar.scan(np.zeros((2, STATE_DIM)), active=np.ones(3, dtype=bool))
    assert lidar.beam_angles.shape == (10,)
    assert lidar.beam_angles[0] == pytest.approx(-2.35) and lidar.beam_angles[-1] == pytest.approx(2.35)
