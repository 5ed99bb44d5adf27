"""RaceSim: collisions against an independent polygon clipper, off-track at its exact threshold, laps,
crash modes, steering delay, determinism."""

import numpy as np
import pytest

from f1race_env.path import ClosedPath
from f1race_env.sim import RaceSim, boxes_overlap, states_on_path
from f1race_env.track import Track
from f1race_env.vehicle import DELTA, PSI, STATE_DIM, V, VehicleParams

VEH = VehicleParams()
HL, HW = VEH.length / 2, VEH.width / 2


def _box(x, y, psi):
    c, s = np.cos(psi), np.sin(psi)
    local = np.array([[HL, HW], [-HL, HW], [-HL, -HW], [HL, -HW]])
    return local @ np.array([[c, s], [-s, c]]) + [x, y]


def _clip_area(subject, clip):
    """Area of the intersection of two convex CCW polygons (Sutherland-Hodgman), an independent check."""
    out = list(subject)
    for k in range(len(clip)):
        a, b = clip[k], clip[(k + 1) % len(clip)]
        inp, out = out, []

        def inside(p, a=a, b=b):
            return (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]) >= 0

        for i in range(len(inp)):
            p, q = inp[i], inp[(i + 1) % len(inp)]
            if inside(q):
                if not inside(p):
                    out.append(_intersect(p, q, a, b))
                out.append(q)
            elif inside(p):
                out.append(_intersect(p, q, a, b))
        if not out:
            return 0.0
    pts = np.array(out)
    return 0.5 * abs(np.dot(pts[:, 0], np.roll(pts[:, 1], -1)) - np.dot(pts[:, 1], np.roll(pts[:, 0], -1)))


def _intersect(p, q, a, b):
    d1, d2 = np.subtract(q, p), np.subtract(b, a)
    t = ((a[0] - p[0]) * d2[1] - (a[1] - p[1]) * d2[0]) / (d1[0] * d2[1] - d1[1] * d2[0])
    return np.add(p, t * d1)


def test_separating_axis_matches_polygon_clipping():
    rng = np.random.default_rng(1)
    agree = 0
    for _ in range(3000):
        a = (0.0, 0.0, rng.uniform(-np.pi, np.pi))
        b = (rng.uniform(-0.7, 0.7), rng.uniform(-0.7, 0.7), rng.uniform(-np.pi, np.pi))
        area = _clip_area(_box(*a), _box(*b))
        if 1e-9 < area < 1e-6:
            continue  # grazing contact: either answer is fine
        expected = area > 1e-9
        assert boxes_overlap(*a, *b, HL, HW) == expected, (a, b, area)
        agree += 1
    assert agree > 2900


def _placed(track, s_list, d_list, v=0.0, **kw):
    sim = RaceSim(track, n_cars=len(s_list), **kw)
    sim.reset(states_on_path(track, np.array(s_list), np.array(d_list), v))
    return sim


def test_off_track_at_the_exact_corner_threshold():
    radius, half = 20.0, 1.1
    track = Track.circle(radius, width=2 * half)
    # CCW circle: left is inward. Car at offset d, aligned with the track: the outer (right) front corner
    # sits at radius sqrt((R - d + HW)^2 + HL^2); it leaves when that exceeds R + half.
    d_right_limit = radius - np.sqrt((radius + half) ** 2 - HL**2) + HW  # most negative d still inside
    d_left_limit = radius - HW - np.sqrt((radius - half) ** 2 - HL**2)  # inner corners at R - half
    eps = 2e-3
    ds = [d_right_limit + eps, d_right_limit - eps, d_left_limit - eps, d_left_limit + eps]
    sim = _placed(track, [0.0, 30.0, 60.0, 90.0], ds, collisions=False, crash_mode="ignore")
    sim.step(np.zeros((4, 2)), action_type="raw")
    np.testing.assert_array_equal(sim.off_track, [False, True, False, True])


def test_collision_detection_and_crash_modes():
    track = Track.circle(20.0)
    for mode in ("stop", "remove", "ignore"):
        sim = _placed(track, [0.0, 0.4, 10.0], [0.0, 0.0, 0.0], v=3.0, crash_mode=mode)
        sim.step(np.zeros((3, 2)), action_type="raw")
        np.testing.assert_array_equal(sim.collided, [True, True, False])
        x_after_hit = sim.state[:2, 0].copy()
        for _ in range(20):
            sim.step(np.zeros((3, 2)), action_type="raw")
        if mode == "stop":
            np.testing.assert_array_equal(sim.crashed, [True, True, False])
            np.testing.assert_array_equal(sim.state[:2, 0], x_after_hit)
            assert np.all(sim.state[:2, V] == 0.0) and sim.state[2, V] > 2.9
            assert sim.collided[:2].all()  # still touching, still reported
        elif mode == "remove":
            np.testing.assert_array_equal(sim.active, [False, False, True])
            assert not sim.collided.any()
        else:
            assert not sim.crashed.any()
            assert np.all(sim.state[:2, V] > 2.9)


def test_collisions_can_be_switched_off():
    sim = _placed(Track.circle(20.0), [0.0, 0.1], [0.0, 0.0], v=2.0, collisions=False)
    sim.step(np.zeros((2, 2)), action_type="raw")
    assert not sim.collided.any() and not sim.crashed.any()


def test_laps_and_lap_times_on_a_circle():
    """Constant speed and the steady-state steering of a circle: lap time = length / speed."""
    radius, speed = 20.0, 3.0
    track = Track.circle(radius)
    sim = _placed(track, [5.0], [0.0], v=speed, crash_mode="ignore", steer_delay=0)
    # steer to keep the CoG on the circle: feed-forward plus heading and offset feedback
    steer = np.arctan(VEH.wheelbase / radius)
    sim.state[0, DELTA] = steer
    psi0 = sim.state[0, PSI]
    n_steps = int(2.2 * track.length / speed / sim.dt)
    for _ in range(n_steps):
        heading_error = np.angle(np.exp(1j * (track.heading(sim.s[0]) - sim.state[0, PSI])))
        correction = 1.0 * heading_error - 0.3 * sim.d[0]
        sim.step(np.array([[steer + correction, speed]]))
    assert sim.laps[0] == 2
    assert len(sim.lap_times[0]) == 2
    np.testing.assert_allclose(sim.lap_times[0], track.length / speed, rtol=5e-3)
    assert not sim.off_track.any()
    # yaw is continuous: 2.2 laps counter-clockwise add about 2.2 turns, while `yaw` is wrapped
    assert sim.state[0, PSI] - psi0 == pytest.approx(2 * np.pi * sim.progress[0] / track.length, abs=0.05)
    assert -np.pi < sim.yaw[0] <= np.pi


def test_steering_delay_shifts_the_steering_response():
    track = Track.circle(50.0)
    rates = np.zeros(60)
    rates[5:15] = 1.0
    rates[30:35] = -2.0
    traces = {}
    for delay in (0, 2, 5):
        sim = _placed(track, [0.0], [0.0], v=0.0, steer_delay=delay)
        trace = []
        for r in rates:
            sim.step(np.array([[r, 0.0]]), action_type="raw")
            trace.append(sim.state[0, DELTA])
        traces[delay] = np.array(trace)
    for delay in (2, 5):
        np.testing.assert_allclose(traces[delay][delay:], traces[0][:-delay], atol=1e-15)
        assert np.all(traces[delay][:delay] == 0.0)


@pytest.mark.parametrize("action_type", ["highlevel", "raw"])
def test_a_delayed_car_holds_its_initial_steering(action_type):
    """Before the first delayed command arrives the steering stays where it was, for either action type."""
    track = Track.circle(50.0)
    sim = _placed(track, [0.0], [0.0], v=2.0, steer_delay=3)
    sim.state[0, DELTA] = 0.3
    hold = np.array([[0.3, 2.0]]) if action_type == "highlevel" else np.array([[0.0, 0.0]])
    for _ in range(6):
        sim.step(hold, action_type=action_type)
        assert sim.state[0, DELTA] == pytest.approx(0.3, abs=1e-12)


def test_laps_count_only_full_forward_laps():
    """Rolling back over the start line and forward again does not count a lap twice; a car starting
    behind the line completes its first lap one track length after its own start."""
    track = Track.circle(10.0)
    length = track.length
    sim = _placed(track, [length - 1.0], [0.0], v=0.0, crash_mode="ignore", steer_delay=0)
    start = sim.state.copy()
    # teleport along the centerline (as if driving) in small steps: forward 2 m, back 2 m, forward again
    path = np.concatenate([np.linspace(0, 2, 21), np.linspace(2, 0, 21), np.linspace(0, length + 0.5, 2000)])
    for ds in path:
        state = start.copy()
        state[0, :2] = track.position(length - 1.0 + ds)
        sim.state = state
        sim.step(np.zeros((1, 2)), action_type="raw")
        sim.state = state
    assert sim.laps[0] == 1
    assert sim.progress[0] == pytest.approx(length + 0.5, abs=0.05)
    assert len(sim.lap_times[0]) == 1


def test_same_inputs_same_trajectory():
    track = Track.circle(15.0)
    rng = np.random.default_rng(0)
    actions = np.stack([rng.uniform(-0.3, 0.3, (400, 3)), rng.uniform(1, 4, (400, 3))], axis=2)
    runs = []
    for _ in range(2):
        sim = _placed(track, [0.0, 20.0, 40.0], [0.0, 0.0, 0.0], v=1.0, crash_mode="ignore", collisions=False)
        for a in actions:
            sim.step(a)
        runs.append(sim.state.copy())
    np.testing.assert_array_equal(runs[0], runs[1])


def test_bad_input_is_rejected_with_clear_messages():
    sim = RaceSim(Track.circle(20.0), n_cars=2)
    with pytest.raises(ValueError, match="finite"):
        sim.step(np.array([[0.0, np.nan], [0.0, 1.0]]))
    with pytest.raises(ValueError, match="shape"):
        sim.step(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="crash_mode"):
        RaceSim(Track.circle(20.0), crash_mode="explode")
    with pytest.raises(ValueError, match="action_type"):
        sim.step(np.zeros((2, 2)), action_type="torque")
    with pytest.raises(ValueError, match="shape"):
        sim.reset(np.zeros((1, STATE_DIM)))


def test_states_on_path_face_along_the_path():
    path = ClosedPath(20.0 * np.stack([np.cos(a := np.linspace(0, 2 * np.pi, 200, endpoint=False)), np.sin(a)], 1))
    st = states_on_path(path, np.array([0.0, path.length / 4]), 0.0, 2.0)
    np.testing.assert_allclose(st[:, PSI], [np.pi / 2, np.pi], atol=1e-6)
    np.testing.assert_allclose(st[:, V], 2.0)


@pytest.mark.parametrize("spec", ["sweeper", "hairpin", "chicane", "generated-3"])
def test_off_track_is_any_body_corner_beyond_an_edge(spec):
    """Against the exact Frenet projection of the four corners (the simulator skips them deep inside)."""
    from f1race_env.tracks import get_track

    track = get_track(spec)
    vehicle = VehicleParams()
    rng = np.random.default_rng(0)
    n = 400
    s = rng.uniform(0.0, track.length, n)
    d = rng.uniform(-1.0, 1.0, n) * np.maximum(track.width_left(s), track.width_right(s))
    states = states_on_path(track, s, d)
    states[:, PSI] += rng.uniform(-0.8, 0.8, n)
    sim = RaceSim(track, n, vehicle=vehicle, collisions=False, crash_mode="ignore")
    sim.reset(states)
    corners = np.stack([_box(x, y, psi) for x, y, psi in states[:, [0, 1, PSI]]])  # (n, 4, 2)
    sc, dc = track.to_frenet(corners.reshape(-1, 2))
    beyond = np.maximum(dc - track.width_left(sc), -dc - track.width_right(sc)).reshape(n, 4).max(axis=1)
    clear = np.abs(beyond) > 0.01  # leave out cars with a corner within 1 cm of an edge
    assert (beyond > 0.01).any() and (beyond < -0.01).any()
    np.testing.assert_array_equal(sim.off_track[clear], beyond[clear] > 0)
    assert sim.n_off_track == int(sim.off_track.sum())
