"""Copies of a race step on their own, and the curvature kernel is scipy's spline derivatives exactly."""

import copy

import numpy as np
import pytest

from f1race_env.controllers import DriverSpec, ScriptedCars
from f1race_env.core import race_line
from f1race_env.sim import RaceSim
from f1race_env.starts import start_states
from f1race_env.tracks import get_track


def _race(n=3):
    track = get_track("hairpin")
    sim = RaceSim(track, n)
    sim.reset(start_states("grid", track, n, np.random.default_rng(0)))
    lines = ["left", "right", "race"]
    specs = [DriverSpec(race_line(track, lines[k % 3], sim.vehicle), "pure_pursuit", 0.9) for k in range(n)]
    cars = ScriptedCars(specs, range(n), n, sim.vehicle)
    cars.reset(sim.state)
    return sim, cars


def _drive(sim, cars, steps):
    trace = []
    for _ in range(steps):
        sim.step(cars.inputs(sim, "highlevel"))
        trace.append(sim.state.copy())
    return np.stack(trace)


def test_a_copy_of_the_race_steps_on_its_own_and_as_the_original_would():
    sim, cars = _race()
    _drive(sim, cars, 50)
    before = copy.deepcopy((sim.state, sim.progress, sim.laps, sim.time, cars.drivers._s))
    sim_copy, cars_copy = sim.copy(), cars.copy()
    ahead = _drive(sim_copy, cars_copy, 200)
    np.testing.assert_array_equal(sim.state, before[0])  # the original did not move
    np.testing.assert_array_equal(sim.progress, before[1])
    np.testing.assert_array_equal(cars.drivers._s, before[4])
    assert sim.time == before[3]
    np.testing.assert_array_equal(_drive(sim, cars, 200), ahead)  # the original then goes exactly the same way
    assert sim_copy.track is sim.track and sim_copy.lap_times is not sim.lap_times


@pytest.mark.parametrize("name", ["sweeper", "hairpin", "chicane", "speedway", "generated-1"])
def test_the_curvature_kernel_is_scipys_spline_derivatives_bit_for_bit(name):
    path = get_track(name)
    rng = np.random.default_rng(1)
    s = np.concatenate([rng.uniform(-path.length, 2 * path.length, 5000), path._breaks, [0.0, path.length]])
    wrapped = path.wrap_s(s)
    d1, d2 = path._spline(wrapped, 1), path._spline(wrapped, 2)
    reference = (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / np.linalg.norm(d1, axis=-1) ** 3
    np.testing.assert_array_equal(path.curvature(s), reference)


def test_the_curvature_of_a_circle_is_one_over_its_radius():
    from f1race_env.path import ClosedPath

    radius = 7.0
    t = np.linspace(0, 2 * np.pi, 200, endpoint=False)
    circle = ClosedPath(np.stack([radius * np.cos(t), radius * np.sin(t)], axis=1))
    np.testing.assert_allclose(circle.curvature(np.linspace(0, circle.length, 50)), 1 / radius, rtol=1e-4)
