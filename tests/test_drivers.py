"""Scripted drivers: convergence onto a line, and the full grid of drivers x lines x speed factors driving
two clean laps on every built-in track, on generated tracks and on real-like tight ones (2.2 m wide, chicanes
down to 0.45 m radius), in one batched simulation per track."""

import numpy as np
import pytest

from f1race_env.controllers import DRIVER_KINDS, SPEED_FACTORS, DriverBatch, DriverSpec
from f1race_env.racelines import RACELINE_KINDS, make_raceline, standard_lines
from f1race_env.sim import RaceSim, states_on_path
from f1race_env.track import Track
from f1race_env.tracks import generate_track, get_track, list_tracks, load_track
from f1race_env.vehicle import PSI


@pytest.mark.parametrize("kind", DRIVER_KINDS)
def test_driver_converges_onto_its_line_from_an_offset(kind):
    track = Track.circle(25.0, width=3.0)
    line = make_raceline(track, "center")
    drivers = DriverBatch([DriverSpec(line, kind, 0.8)])
    sim = RaceSim(track, 1, crash_mode="ignore", collisions=False)
    sim.reset(states_on_path(track, np.array([0.0]), 0.6, 2.0))
    drivers.reset(sim.state)
    offsets = []
    for _ in range(1500):
        sim.step(drivers.act(sim.state))
        offsets.append(abs(sim.d[0]))
    # the F1TENTH bang-bang steering (3.2 rad/s x 0.01 s = 0.032 rad per step) and the 2-step delay leave
    # a small chatter around the line at 6.4 m/s: converged means within 0.15 m, from 0.6 m
    assert offsets[0] > 0.5
    assert max(offsets[-300:]) < 0.15, max(offsets[-300:])
    assert not sim.off_track.any()


def test_speed_command_is_the_scaled_profile_and_steering_is_bounded():
    track = Track.circle(25.0)
    line = make_raceline(track, "center")
    drivers = DriverBatch([DriverSpec(line, "pure_pursuit", 0.75), DriverSpec(line, "stanley", 0.5)])
    states = states_on_path(track, np.array([0.0, 50.0]), np.array([0.0, 1.0]), 1.0)
    states[1, PSI] += 1.5  # badly misaligned: the command saturates
    drivers.reset(states)
    cmd = drivers.act(states)
    np.testing.assert_allclose(cmd[:, 1], [0.75, 0.5] * line.speed(drivers.line_progress), rtol=1e-3)
    assert cmd[1, 0] == pytest.approx(drivers.vehicle.s_min)


def test_bad_driver_spec_is_rejected():
    line = make_raceline(Track.circle(25.0), "center")
    with pytest.raises(ValueError, match="kind"):
        DriverSpec(line, "rally")
    with pytest.raises(ValueError, match="speed_factor"):
        DriverSpec(line, "stanley", 0.0)


def _two_clean_laps_for_every_driver_line_and_speed(track):
    lines = standard_lines(track)
    specs = [
        DriverSpec(lines[line], kind, factor)
        for line in RACELINE_KINDS
        for kind in DRIVER_KINDS
        for factor in SPEED_FACTORS
    ]
    drivers = DriverBatch(specs)
    sim = RaceSim(track, len(specs), collisions=False, crash_mode="ignore")
    starts = np.concatenate([states_on_path(spec.line.path, np.array([0.0])) for spec in specs])
    sim.reset(starts)
    drivers.reset(sim.state)
    ever_off = np.zeros(len(specs), dtype=bool)
    max_steps = int(3.0 * track.length / (0.75 * 2.0) / sim.dt)
    for _ in range(max_steps):
        sim.step(drivers.act(sim.state))
        ever_off |= sim.off_track
        if sim.laps.min() >= 2:
            break
    names = [f"{s.kind}/{s.line.name}/{s.speed_factor}" for s in specs]
    assert not ever_off.any(), [n for n, off in zip(names, ever_off, strict=True) if off]
    assert sim.laps.min() >= 2, [n for n, lap in zip(names, sim.laps, strict=True) if lap < 2]
    # faster speed factors finish their laps sooner
    lap2 = np.array([sum(t[:2]) for t in sim.lap_times]).reshape(len(RACELINE_KINDS), len(DRIVER_KINDS), 3)
    assert np.all(np.diff(lap2, axis=2) < 0)


@pytest.mark.parametrize("track_name", list_tracks())
def test_every_driver_line_and_speed_completes_two_clean_laps(track_name):
    """2 drivers x 4 lines x 3 speed factors = 24 cars, one batched simulation, collisions off."""
    _two_clean_laps_for_every_driver_line_and_speed(load_track(track_name))


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(8))
def test_every_driver_line_and_speed_completes_two_clean_laps_on_generated_tracks(seed):
    """The same on procedurally generated tracks (the held-out tracks of cross-track splits)."""
    _two_clean_laps_for_every_driver_line_and_speed(generate_track(seed))


@pytest.mark.parametrize("seed", range(4))
def test_every_driver_line_and_speed_completes_two_clean_laps_on_real_like_tight_tracks(seed):
    """The same on `"generated-tight-<seed>"`: as tight as real F1TENTH circuits, whose centerline radii go
    below the car's own turning radius (0.74 m at full lock) and the track's half-width."""
    track = get_track(f"generated-tight-{seed}")
    assert 1 / np.abs(track.curvature_grid).max() < 0.6
    _two_clean_laps_for_every_driver_line_and_speed(track)


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(4, 16))
def test_every_driver_line_and_speed_completes_two_clean_laps_on_more_real_like_tracks(seed):
    _two_clean_laps_for_every_driver_line_and_speed(get_track(f"generated-tight-{seed}"))
