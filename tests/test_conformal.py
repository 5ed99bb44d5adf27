"""Conformal regions: the order statistic, CQR coverage laws, union bounds, joint regions, ACI, geometry, I/O.

Statistical tests follow REFERENCE.md section 6: a single coverage number is far too noisy to test, so the
exact laws are tested instead (coverage given the calibration set is Beta(k, n + 1 - k), checked by a KS test
over many independent calibrations), means over repetitions are compared with tolerances derived from the
number of repetitions, and ACI is checked against its deterministic bound. Every random draw is seeded.
"""

from __future__ import annotations

import json
import math
import warnings

import numpy as np
import pytest
from scipy import stats

import predictors
import predictors.conformal.cqr as cqr_module
from benchmarks.dataset import DatasetConfig, load_dataset
from f1race_env.track import Track
from f1race_env.tracks import load_track
from predictors.conformal import (
    CalibrationFileError,
    ConformalRegions,
    Trajectories,
    UnboundedRegionWarning,
    conformal_quantile,
    conformal_rank,
    fit_cqr,
    guarded_ceil,
    min_calibration_size,
    signed_errors,
)

# --- helpers -------------------------------------------------------------------------------------------


def stadium(straight: float = 400.0, radius: float = 30.0) -> Track:
    """A track with two long straights along y = 0 (driven in +x) and y = 2 radius, joined by half circles."""
    xs = np.arange(0.0, straight, 1.0)
    a = np.linspace(-np.pi / 2, np.pi / 2, int(np.pi * radius), endpoint=False)
    pts = np.concatenate(
        [
            np.stack([xs, np.zeros_like(xs)], 1),
            np.stack([straight + radius * np.cos(a), radius + radius * np.sin(a)], 1),
            np.stack([straight - xs, np.full_like(xs, 2 * radius)], 1),
            np.stack([-radius * np.cos(a), radius - radius * np.sin(a)], 1),
        ]
    )
    return Track(pts, 1.1, 1.1, name="stadium")


def ar_errors(rng, n: int, t: int, d: int, rho: float = 0.9, scale: float = 1.0) -> np.ndarray:
    """(n, t, d) errors correlated over the steps (AR(1), unit marginal variance), skewed in dimension 0."""
    e = np.empty((n, t, d))
    e[:, 0] = rng.standard_normal((n, d))
    for k in range(1, t):
        e[:, k] = rho * e[:, k - 1] + math.sqrt(1 - rho**2) * rng.standard_normal((n, d))
    e[..., 0] = np.exp(0.5 * e[..., 0]) - 1.0  # a skewed, asymmetric error along the direction of travel
    return scale * e


def synthetic(errors: np.ndarray) -> Trajectories:
    """Trajectories whose rectangle errors are exactly `errors` (pose at the origin facing +x, prediction 0)."""
    n, t, _ = errors.shape
    pred = np.zeros((n, t, 2))
    return Trajectories(pred, pred + errors, np.zeros((n, 3)))


def higher_quantile(scores, alpha, axis=0, presorted=False):
    """The off-by-one "higher" conformal quantile of tutorials: one order statistic too many."""
    s = np.moveaxis(np.asarray(scores, dtype=np.float64), axis, 0)
    n = len(s)
    return np.quantile(s, min(1.0, math.ceil((n + 1) * (1 - alpha)) / n), axis=0, method="higher")


# --- the order statistic -------------------------------------------------------------------------------


def test_rank_is_the_exact_ceiling_with_a_float_guard():
    assert conformal_rank(19, 0.05) == 19  # 20 * 0.95 = 19 exactly
    assert conformal_rank(99, 0.1) == 90  # 100 * 0.9 = 90 exactly
    assert conformal_rank(100, 0.1) == 91  # 101 * 0.9 = 90.9
    # the paper's level (1 - alpha)(1 + 1/n) times n is 90 in exact arithmetic, 90.00000000000001 in floats
    x = (1 - 0.1) * (1 + 1 / 99) * 99
    assert math.ceil(x) == 91 and guarded_ceil(x) == 90
    x = (1 - 0.05) * (1 + 1 / 19) * 19
    assert guarded_ceil(x) == 19
    # alpha given as a complement: 1 - 0.9 = 0.09999999999999998, 1 - 0.95 = 0.050000000000000044
    assert conformal_rank(99, 1 - 0.9) == 90 and conformal_rank(19, 1 - 0.95) == 19
    # genuinely non-integer products are still rounded up
    assert guarded_ceil(90.3) == 91 and guarded_ceil(90 + 1e-6) == 91 and guarded_ceil(89.9999) == 90


def test_quantile_is_the_kth_smallest():
    rng = np.random.default_rng(1)
    for n in (1, 5, 19, 99, 100, 250):
        for alpha in (0.5, 0.2, 0.1, 0.05, 0.025):
            k = conformal_rank(n, alpha)
            s = rng.standard_normal((n, 3, 2))
            q = conformal_quantile(s, alpha)
            if k > n:
                assert np.all(np.isposinf(q))
                continue
            expect = np.sort(s, axis=0)[k - 1]
            np.testing.assert_array_equal(q, expect)
            np.testing.assert_array_equal(conformal_quantile(np.sort(s, axis=0), alpha, presorted=True), expect)
            np.testing.assert_array_equal(q, np.quantile(s, k / n, axis=0, method="lower"))
            if k < n:  # the tutorials' "higher" form picks the next one
                np.testing.assert_array_equal(higher_quantile(s, alpha), np.sort(s, axis=0)[k])
    # another axis
    s = rng.standard_normal((4, 50))
    expect = np.sort(s, axis=1)[:, conformal_rank(50, 0.1) - 1]
    np.testing.assert_array_equal(conformal_quantile(s, 0.1, axis=1), expect)


def test_unbounded_and_empty_ends():
    s = np.arange(10.0)
    assert conformal_rank(10, 0.05) == 11
    assert np.isposinf(conformal_quantile(s, 0.05))  # k = 11 > n = 10: never clipped to the largest score
    assert conformal_quantile(s, 1 / 11) == 9.0  # the smallest alpha that is still finite
    assert np.isposinf(conformal_quantile(s, 0.0)) and np.isposinf(conformal_quantile(s, -0.3))
    assert np.isneginf(conformal_quantile(s, 1.0)) and np.isneginf(conformal_quantile(s, 1.7))
    with pytest.raises(ValueError, match="NaN"):
        conformal_quantile(np.array([1.0, np.nan]), 0.1)
    assert min_calibration_size(0.05 / 120) == 2399 and min_calibration_size(0.025) == 39


def test_too_little_calibration_data_is_reported_unbounded():
    rng = np.random.default_rng(2)
    t = 60
    fit = ar_errors(rng, 300, t, 2)
    for n_cal, bounded in ((2398, False), (2399, True)):
        cal = ar_errors(rng, n_cal, t, 2)
        if bounded:
            regions = ConformalRegions.from_errors(fit, cal, level="multi")
        else:
            with pytest.warns(UnboundedRegionWarning, match="2399"):
                regions = ConformalRegions.from_errors(fit, cal, level="multi")
        assert regions.unbounded is (not bounded)
        assert bool(np.isfinite(regions.upper).all()) is bounded
        assert regions.k == 2399  # ceil(n_cal (1 - 1/2400) + 1 - 1/2400) for n_cal = 2398 and 2399
    # the unbounded calibration: inf bounds, flags, inf area, no polygon, counted in the report
    test = synthetic(ar_errors(rng, 50, t, 2))
    region = ConformalRegions.from_errors(fit, ar_errors(rng, 100, t, 2), level="multi", warn=False).region(
        test.prediction, test.last_pose
    )
    assert region.unbounded.all() and region.n_unbounded == 50 * t
    assert np.isposinf(region.upper).all() and np.isneginf(region.lower).all()
    assert np.isposinf(region.area()).all()
    assert not np.isfinite(region.polygons()).any()
    report = ConformalRegions.from_errors(fit, ar_errors(rng, 100, t, 2), level="multi", warn=False).evaluate(
        None, test
    )
    assert report.unbounded_fraction == 1.0 and report.trajectory == 1.0 and math.isinf(report.area)


# --- coverage laws -------------------------------------------------------------------------------------


def test_cqr_coverage_follows_its_beta_law(monkeypatch):
    """Given the calibration set, a CQR interval covers F(q_high + E) - F(q_low - E) ~ Beta(k, n + 1 - k).

    2000 independent calibrations of n = 100 run at once as 2000 "steps". The KS test accepts the exact
    k-th order statistic and rejects the off-by-one "higher" quantile of tutorials (monkeypatched in).
    """
    rng = np.random.default_rng(3)
    reps, n, delta_bar = 2000, 100, 0.1
    fit = 0.5 + 2.0 * rng.standard_normal((200, reps, 1))
    cal = 0.5 + 2.0 * rng.standard_normal((n, reps, 1))
    k = conformal_rank(n, delta_bar)
    law = stats.beta(k, n + 1 - k)

    def coverages():
        lower, upper = fit_cqr(fit, cal, delta_bar).bounds()
        return stats.norm.cdf(upper[:, 0], 0.5, 2.0) - stats.norm.cdf(lower[:, 0], 0.5, 2.0)

    exact = coverages()
    assert stats.kstest(exact, law.cdf).pvalue > 0.001
    monkeypatch.setattr(cqr_module, "conformal_quantile", higher_quantile)
    off_by_one = coverages()
    assert stats.kstest(off_by_one, law.cdf).pvalue < 0.001


def _rep_tolerance(values: np.ndarray) -> float:
    """4 standard errors of the mean of independent repetitions (floored at 1e-3)."""
    return max(4.0 * values.std(ddof=1) / math.sqrt(len(values)), 1e-3)


def test_union_bounds_cover_at_least_their_level_over_repeated_splits():
    """Over repeated independent fit / calibration / test draws, the mean coverage of the union-bound levels
    is at least 1 - delta (up to 4 standard errors of the mean over the repetitions). With errors independent
    over the steps, the paper's delta / T variant misses the whole-trajectory level (it ignores D = 2)."""
    rng = np.random.default_rng(4)
    reps, t, delta = 150, 20, 0.05
    single, multi, paper_iid = [], [], []
    for _ in range(reps):
        fit, cal, test = ar_errors(rng, 300, t, 2), ar_errors(rng, 1000, t, 2), ar_errors(rng, 1000, t, 2)
        s = ConformalRegions.from_errors(fit, cal, level="single", delta=delta).evaluate(None, synthetic(test))
        m = ConformalRegions.from_errors(fit, cal, level="multi", delta=delta).evaluate(None, synthetic(test))
        single.append(s.step)  # (T,): every step on its own
        multi.append(m.trajectory)
        fit, cal, test = (ar_errors(rng, n, t, 2, rho=0.0) for n in (300, 1000, 1000))
        p = ConformalRegions.from_errors(fit, cal, level="paper", delta=delta).evaluate(None, synthetic(test))
        paper_iid.append(p.trajectory)
    single, multi, paper_iid = map(np.asarray, (single, multi, paper_iid))
    for step in single.T:  # the single-step guarantee holds at every step
        assert step.mean() >= 1 - delta - _rep_tolerance(step)
    assert multi.mean() >= 1 - delta - _rep_tolerance(multi)
    # 40 independent (step, dim) intervals at delta / T = 1/400 each: about 1 - 2 delta of trajectories
    assert paper_iid.mean() < 1 - delta - _rep_tolerance(paper_iid)


def test_joint_region_has_exact_coverage_and_less_area_than_bonferroni():
    """The max-normalised joint region covers whole trajectories with mean probability in
    [1 - delta, 1 - delta + 1 / (n + 1)] (checked to 4 standard errors over repetitions), i.e. exactly, while
    the union-bound box over-covers; and its area is well below the union box's."""
    rng = np.random.default_rng(5)
    reps, t, delta, n_cal = 40, 60, 0.05, 3000
    joint_cov, multi_cov, ratio = [], [], []
    for _ in range(reps):
        fit, cal, test = ar_errors(rng, 1000, t, 2), ar_errors(rng, n_cal, t, 2), ar_errors(rng, 2000, t, 2)
        j = ConformalRegions.from_errors(fit, cal, level="joint", delta=delta).evaluate(None, synthetic(test))
        m = ConformalRegions.from_errors(fit, cal, level="multi", delta=delta).evaluate(None, synthetic(test))
        joint_cov.append(j.trajectory)
        multi_cov.append(m.trajectory)
        ratio.append(j.area / m.area)
    joint_cov, multi_cov = np.asarray(joint_cov), np.asarray(multi_cov)
    tol = _rep_tolerance(joint_cov)
    assert 1 - delta - tol <= joint_cov.mean() <= 1 - delta + 1 / (n_cal + 1) + tol
    assert multi_cov.mean() > 1 - delta + 1 / (n_cal + 1) + _rep_tolerance(multi_cov)  # Bonferroni over-covers
    assert np.mean(ratio) < 0.8


# --- ACI -----------------------------------------------------------------------------------------------


def _regime_switching(rng, n: int, t: int, period: int, scales=(1.0, 2.5)) -> np.ndarray:
    e = ar_errors(rng, n, t, 2)
    regime = (np.arange(n) // period) % 2
    return e * np.asarray(scales)[regime][:, None, None]


@pytest.mark.parametrize("level", ["joint", "single"])
def test_aci_meets_its_deterministic_bound_with_delayed_feedback(level):
    rng = np.random.default_rng(6)
    t, delay, gamma, delta = 10, 60, 0.01, 0.1
    fit, cal = ar_errors(rng, 500, t, 2), ar_errors(rng, 500, t, 2)
    regions = ConformalRegions.from_errors(fit, cal, level=level, delta=delta)
    stream = synthetic(_regime_switching(rng, 20000, t, period=2500))
    run = regions.adaptive(gamma=gamma).run(stream, delay=delay)
    bound = (max(delta, 1 - delta) + (delay + 1) * gamma) / (gamma * (len(stream) - delay))
    assert run.n_updates == len(stream) - delay and run.bound == pytest.approx(bound)
    assert abs(run.mean_error - delta) <= bound < 0.01
    # the shift is real: the fixed regions miss far more often than delta
    assert run.static_errors.mean() > delta + 0.05
    if level == "joint":
        # at times the level must drop below 1 / (n + 1): those regions are unbounded, reported, and cover
        assert run.unbounded.any() and np.all(run.errors[run.unbounded] == 0)
        assert np.all(run.alphas[run.unbounded] < 1 / (regions.n_cal + 1))


def test_aci_live_api_matches_the_replay():
    rng = np.random.default_rng(7)
    t, delay = 10, 6
    regions = ConformalRegions.from_errors(
        ar_errors(rng, 200, t, 2), ar_errors(rng, 200, t, 2), level="joint", delta=0.1
    )
    stream = synthetic(_regime_switching(rng, 300, t, period=100))
    replay = regions.adaptive(gamma=0.02).run(stream, delay=delay)
    live = regions.adaptive(gamma=0.02)
    pending, alphas = [], []
    for i in range(len(stream)):
        region = live.region(stream.prediction[i], stream.last_pose[i])
        alphas.append(region.alpha)
        pending.append((region, stream.truth[i]))
        if i >= delay:
            live.observe(*pending[i - delay])
    np.testing.assert_allclose(alphas, replay.alphas)
    # a window of recent residuals runs too, and adapts the scale of the regions
    windowed = regions.adaptive(gamma=0.02, window=100).run(stream, delay=delay)
    assert abs(windowed.mean_error - 0.1) <= windowed.bound


# --- geometry ------------------------------------------------------------------------------------------


def _along_track(track: Track, s0: np.ndarray, d0: np.ndarray, v: float, t: int, rng, noise: float):
    """Predictions and truths (N, t, 2) driving along the track from (s0, d0), and aligned last poses."""
    steps = v * 0.01 * np.arange(1, t + 1)
    s = s0[:, None] + steps
    pred = track.to_cartesian(s, np.broadcast_to(d0[:, None], s.shape))
    truth = track.to_cartesian(
        s + noise * rng.standard_normal(s.shape).cumsum(1) / 4, d0[:, None] + noise * rng.standard_normal(s.shape)
    )
    pose = np.concatenate([track.to_cartesian(s0, d0), track.heading(s0)[:, None]], axis=1)
    return Trajectories(pred, truth, pose)


def test_frenet_and_rectangle_regions_agree_on_a_straight():
    track = stadium()
    rng = np.random.default_rng(8)
    fit, cal, test = (
        _along_track(track, rng.uniform(60, 300, n), rng.uniform(-0.5, 0.5, n), 6.0, 60, rng, 0.05)
        for n in (400, 400, 50)
    )
    rect = ConformalRegions.calibrate(None, cal, fit_data=fit, kind="rectangle")
    fren = ConformalRegions.calibrate(None, cal, fit_data=fit, kind="frenet", track=track)
    np.testing.assert_allclose(fren.lower, rect.lower, atol=1e-6)
    np.testing.assert_allclose(fren.upper, rect.upper, atol=1e-6)
    r, f = rect.region(test.prediction, test.last_pose), fren.region(test.prediction)
    m = 8
    fp = f.polygons(points_per_edge=m)
    assert fp.shape == (50, 60, 4 * m, 2) and r.polygons().shape == (50, 60, 4, 2)
    np.testing.assert_allclose(fp[:, :, ::m], r.polygons(), atol=1e-5)  # the corners coincide
    np.testing.assert_allclose(f.area(), r.area(), rtol=1e-6)
    np.testing.assert_array_equal(f.contains(test.truth), r.contains(test.truth))


def test_frenet_region_follows_the_curve():
    radius = 20.0
    track = Track.circle(radius=radius)
    rng = np.random.default_rng(9)
    fit, cal, test = (
        _along_track(track, rng.uniform(0, track.length, n), rng.uniform(-0.5, 0.5, n), 7.0, 60, rng, 0.08)
        for n in (300, 300, 20)
    )
    regions = ConformalRegions.calibrate(None, cal, fit_data=fit, kind="frenet", track=track)
    region = regions.region(test.prediction)
    m = 16
    poly = region.polygons(points_per_edge=m)  # (20, 60, 64, 2)
    box = region.frenet_corners()  # (20, 60, 2, 2): [[s_lo, s_hi], [d_lo, d_hi]]
    s, d = track.to_frenet(poly)
    ds = track.distance_ahead(box[..., 0, 0][..., None], s)  # s measured from s_lo, wrap-aware
    width_s = (box[..., 0, 1] - box[..., 0, 0])[..., None]
    np.testing.assert_allclose(d[..., :m], np.broadcast_to(box[..., 1, 0][..., None], d[..., :m].shape), atol=1e-6)
    np.testing.assert_allclose(
        d[..., 2 * m : 3 * m], np.broadcast_to(box[..., 1, 1][..., None], (20, 60, m)), atol=1e-6
    )
    np.testing.assert_allclose(ds[..., m : 2 * m], np.broadcast_to(width_s, (20, 60, m)), atol=1e-6)
    np.testing.assert_allclose(ds[..., 3 * m :], 0.0, atol=1e-6)
    assert np.all(ds > -1e-6) and np.all(ds < width_s + 1e-6)
    # the region bends: its inner s edge is an arc of radius R - d_lo (the track turns left), whose midpoint
    # lies off the chord by the sagitta (R - d_lo)(1 - cos(ds / 2R))
    mid = poly[..., m // 2, :]
    chord_mid = 0.5 * (poly[..., 0, :] + poly[..., m, :])
    sagitta = np.linalg.norm(mid - chord_mid, axis=-1)
    expect = (radius - box[..., 1, 0]) * (1 - np.cos(width_s[..., 0] / (2 * radius)))
    np.testing.assert_allclose(sagitta, expect, rtol=1e-3)
    assert expect[:, -1].min() > 1e-4
    # the area integral (1 - kappa d) dd ds equals the polygon's (constant curvature: the formula is exact)
    x, y = poly[..., 0], poly[..., 1]
    shoelace = 0.5 * np.sum(x * np.roll(y, -1, -1) - np.roll(x, -1, -1) * y, axis=-1)
    np.testing.assert_allclose(shoelace, region.area(), rtol=2e-3)


def test_frenet_progress_error_wraps_at_the_start_line():
    track = load_track("hairpin")
    length = track.length
    pred = track.to_cartesian(np.array([[length - 0.3, length - 0.1]]), np.array([[0.2, 0.2]]))
    truth = track.to_cartesian(np.array([[0.1, 0.4]]), np.array([[-0.1, 0.5]]))
    e = signed_errors("frenet", pred, truth, track=track)
    np.testing.assert_allclose(e[0], [[0.4, -0.3], [0.5, 0.3]], atol=1e-6)  # metres, not a lap
    # and a region that straddles the line is one band, not a lap long
    regions = ConformalRegions.from_errors(e.repeat(50, 0) * 0.5, e.repeat(50, 0), kind="frenet", track=track)
    poly = regions.region(pred).polygons()
    assert np.ptp(poly[..., 0]) < 5 and np.ptp(poly[..., 1]) < 5


def test_region_shapes_frames_and_membership():
    rng = np.random.default_rng(10)
    fit, cal = ar_errors(rng, 300, 60, 2), ar_errors(rng, 300, 60, 2)
    rect = ConformalRegions.from_errors(fit, cal, kind="rectangle")
    # one prediction facing +y: the frame's x (forward) is the world's +y
    pred = np.stack([np.full(60, 3.0), 1.0 + 0.05 * np.arange(1, 61)], axis=1)
    region = rect.region(pred, np.array([3.0, 1.0, np.pi / 2, 5.0]))
    assert region.single and region.polygons().shape == (60, 4, 2) and region.area().shape == (60,)
    lo, hi = rect.lower[-1], rect.upper[-1]
    corner = region.polygons()[-1, 2]  # (upper_x, upper_y) corner: forward = +y, left = -x
    np.testing.assert_allclose(corner, pred[-1] + [-hi[1], hi[0]], atol=1e-12)
    # a true point just inside the forward bound is inside, just outside is not
    truth = np.tile(pred[-1], (60, 1))
    truth[-1] = pred[-1] + [0.0, hi[0] - 1e-9]
    assert region.contains(truth)[-1].all()
    truth[-1] = pred[-1] + [0.0, hi[0] + 1e-6]
    assert not region.contains(truth)[-1, 0]
    assert region.widths.shape == (60, 2) and np.allclose(region.widths[-1], hi - lo)
    # circles: one-sided radius, (B, T, M, 2) polygons at that radius
    circle_err = signed_errors("circle", np.zeros((300, 60, 2)), ar_errors(rng, 300, 60, 2), None)
    circ = ConformalRegions.from_errors(circle_err, circle_err[::-1].copy() * 1.01, kind="circle")
    cr = circ.region(np.zeros((3, 60, 2)))
    poly = cr.polygons(circle_points=24)
    assert poly.shape == (3, 60, 24, 2)
    np.testing.assert_allclose(np.linalg.norm(poly, axis=-1), np.broadcast_to(circ.upper[None, :, :1], (3, 60, 24)))
    assert np.all(circ.lower == 0) and np.allclose(cr.area(), np.pi * circ.upper[None, :, 0] ** 2)


def test_bad_inputs_are_named():
    rng = np.random.default_rng(11)
    e = ar_errors(rng, 50, 60, 2)
    with pytest.raises(ValueError, match="kind"):
        ConformalRegions.from_errors(e, e, kind="ellipse")
    with pytest.raises(ValueError, match="level"):
        ConformalRegions.from_errors(e, e, level="double")
    with pytest.raises(ValueError, match="delta"):
        ConformalRegions.from_errors(e, e, delta=1.5)
    bad = e.copy()
    bad[3, 4, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        ConformalRegions.from_errors(e, bad)
    with pytest.raises(ValueError, match="track"):
        ConformalRegions.calibrate(None, synthetic(e), kind="frenet")
    with pytest.raises(ValueError, match="last observed pose"):
        ConformalRegions.from_errors(e, e).region(np.zeros((60, 2)))
    # the fitting split must be disjoint from the calibration split
    t = synthetic(e)
    t.ids = np.arange(50)
    with pytest.raises(ValueError, match="disjoint"):
        ConformalRegions.calibrate(None, t.subset(np.arange(25, 50)), fit_data=t.subset(np.arange(30)))


def windowed(rng, n_traces: int, windows: int, keep: float, t: int = 60, history: int = 10, stride: int = 10):
    """A fake dataset: `keep` of the windows (stride 10, 10 input + 60 target steps) of `n_traces` traces of
    `windows` windows each, chosen at random (keep = 1: every window; 0.1: like an interleaved val split)."""
    trace = np.repeat(np.arange(n_traces), windows)
    window = np.tile(np.arange(windows), n_traces)
    idx = np.sort(rng.permutation(len(trace))[: int(round(keep * len(trace)))])
    n = len(idx)
    e = ar_errors(rng, n, t, 2)
    future = np.concatenate([e, np.zeros((n, t, 2))], axis=2)
    meta = {"trace": trace[idx], "window": window[idx], "start": stride * window[idx], "sample_id": idx}
    return type("Data", (), {"history": np.zeros((n, history, 5)), "future": future, "context": None, "meta": meta})()


def recorded_steps(t: Trajectories) -> set:
    """Every (trace, step) a set of trajectories uses as input or target."""
    return {(int(tr), step) for tr, (a, b) in zip(t.trace, t.steps, strict=True) for step in range(a, b)}


def old_group_split(t: Trajectories, windows: np.ndarray, fraction: float, seed: int):
    """The former split: whole groups `window // 7` per trace dealt at random."""
    groups = t.trace * (1 << 32) + windows // 7
    uniq, inverse = np.unique(groups, return_inverse=True)
    order = np.random.default_rng(seed).permutation(len(uniq))
    first = np.zeros(len(uniq), dtype=bool)
    first[order[: int(fraction * len(uniq))]] = True
    return t.subset(np.flatnonzero(first[inverse])), t.subset(np.flatnonzero(~first[inverse]))


@pytest.mark.parametrize("keep", [1.0, 0.1])
def test_fit_and_calibration_parts_share_no_recorded_step(keep):
    """The default fit / calibration split: no (trace, step) is used by both parts, for dense windows (every
    window of a trace) and sparse ones (an interleaved validation split); the former `window // 7` grouping
    fails the same check. The fitting part gives way; the calibration part keeps all its windows."""
    rng = np.random.default_rng(12)
    data = windowed(rng, n_traces=5, windows=400, keep=keep)
    t = Trajectories.from_data(lambda h, c: np.zeros((len(h), 60, 4)), data)
    assert t.trace is not None and np.array_equal(t.steps[:, 1] - t.steps[:, 0], np.full(len(t), 70))
    for seed, fraction in ((0, 0.5), (1, 0.5), (2, 0.3), (3, 0.44)):
        labels = t.split_labels(fraction, seed)
        fit, cal = t.split(fraction, seed)
        assert len(fit) == np.sum(labels == 0) and len(cal) == np.sum(labels == 1)
        assert not recorded_steps(fit) & recorded_steps(cal)
        assert set(fit.ids.tolist()).isdisjoint(cal.ids.tolist())
        for tr in range(5):  # both parts spread over every trace, the calibration part at its share
            mine = t.trace == tr
            assert np.sum(labels[mine] == 0) > 0
            assert abs(np.mean(labels[mine] == 1) - (1 - fraction)) <= 2 * 2 / np.sum(mine) + 1e-9
        # dropped: only fitting windows next to a calibration window, at most 6 at each of the <= 4 boundaries
        # of a trace (2 runs of each part); with dense windows the drop is needed: the dropped windows share
        # steps with the calibration part
        dropped = int(np.sum(labels < 0))
        assert dropped <= 6 * 4 * 5
        if keep == 1.0:
            assert dropped > 0 and t.subset(np.flatnonzero(labels < 0)).shares_steps_with(cal).all()
    old_fit, old_cal = old_group_split(t, data.meta["window"], 0.5, seed=0)
    assert recorded_steps(old_fit) & recorded_steps(old_cal)  # the old grouping shares steps at its boundaries
    # calibrate uses this split and records it
    regions = ConformalRegions.calibrate(None, t, level="joint", seed=1)
    assert regions.n_fit == len(t.split(0.5, 1)[0]) and regions.n_cal == len(t.split(0.5, 1)[1])
    assert regions.info["step_disjoint"] and regions.info["n_dropped"] == np.sum(t.split_labels(0.5, 1) < 0)
    # without step information, samples are dealt one by one
    plain = synthetic(ar_errors(rng, 700, 60, 2))
    fit, cal = plain.split(0.5, seed=3)
    assert (len(fit), len(cal)) == (350, 350)
    with pytest.raises(ValueError, match="go together"):
        Trajectories(plain.prediction, plain.truth, trace=np.zeros(700))


def test_unbounded_multi_level_says_what_to_do():
    """Paper-size validation data (about 4,330 windows) halved for fitting leaves fewer than 2,399 calibration
    windows: "multi" regions are unbounded, and the warning names the ways out with their numbers."""
    rng = np.random.default_rng(14)
    val = Trajectories.from_data(lambda h, c: np.zeros((len(h), 60, 4)), windowed(rng, 24, 1800, keep=0.1))
    n = len(val)
    assert n == 4320
    with pytest.warns(UnboundedRegionWarning) as caught:
        regions = ConformalRegions.calibrate(None, val, level="multi")
    assert regions.unbounded and regions.info["fit"] == "split"
    message = str(caught[0].message)
    assert "2399" in message and "fit_data=train" in message and "fit_fraction=0.44" in message
    assert f"at least {math.ceil(2399 / 0.5)} windows" in message
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        bounded = ConformalRegions.calibrate(None, val, level="multi", fit_fraction=0.44)
    assert not bounded.unbounded and bounded.n_cal >= 2399
    # a separate fitting set: all of data calibrates; too few windows are still reported
    train = Trajectories.from_data(lambda h, c: np.zeros((len(h), 60, 4)), windowed(rng, 24, 100, keep=1.0))
    train.ids = train.ids + 10**6
    assert not ConformalRegions.calibrate(None, val, fit_data=train, level="multi").unbounded
    with pytest.warns(UnboundedRegionWarning, match="calibrate on at least 2399 windows"):
        ConformalRegions.calibrate(None, val.subset(np.arange(2000)), fit_data=train, level="multi")


# --- a real predictor on generated data ----------------------------------------------------------------


def test_ctrv_single_step_coverage_on_generated_data(tmp_path):
    """CTRV on a small generated grid (hairpin, 1 lap per trace), regions calibrated on the validation split.

    The split is the paper's "interleaved" one: windows are dealt to the splits at random (stratified by
    trace), so the test windows are a random sample of the windows, and the coverage indicator of a window
    is a fixed function of it given the calibration: neighbouring windows overlap (and are dependent), but the
    variance of a random sample's mean is still at most the binomial p (1 - p) / n_test (averaging over the 60
    steps only lowers it). The calibration adds the Beta(k, n_cal + 1 - k) spread of the coverage given the
    calibration set. The band is 4 of those combined standard deviations around the guaranteed range:
    [1 - delta, 1 - delta_bar + 1 / (n_cal + 1)] for the union box over the dimensions and exactly
    1 - delta (up to 1 / (n_cal + 1)) for the circle (one dimension, no union bound).
    """
    ds = load_dataset(DatasetConfig(track="hairpin", laps=1.0), cache_dir=tmp_path).noisy(0)
    track = load_track("hairpin")
    parts = ds.split("id", seed=0, mode="interleaved")
    ctrv = predictors.make("ctrv")
    val = Trajectories.from_data(ctrv, ds.subset(parts["val"]))
    test = Trajectories.from_data(ctrv, ds.subset(parts["test"]))
    fit, cal = val.split(0.5, seed=0)  # the split `calibrate` makes: no recorded step in common
    assert len(cal) > 0.45 * len(val) and not recorded_steps(fit) & recorded_steps(cal)
    delta = 0.05
    for kind in ("rectangle", "frenet", "circle"):
        regions = ConformalRegions.calibrate(None, val, kind=kind, level="single", delta=delta, track=track)
        report = regions.evaluate(None, test)
        n, p = regions.n_cal, 1 - delta
        sigma = math.sqrt(p * (1 - p) / (n + 2) + p * (1 - p) / len(test))
        upper = 1 - regions.delta_bar + 1 / (n + 1)
        assert 1 - delta - 4 * sigma <= report.single <= upper + 4 * sigma, report.summary()
        assert report.unbounded_fraction == 0.0 and np.isfinite(report.area)
        assert report.area_step[-1] > 5 * report.area_step[0]  # the regions grow along the horizon


# --- persistence ---------------------------------------------------------------------------------------


def test_save_and_load_round_trip(tmp_path):
    track = load_track("hairpin")
    rng = np.random.default_rng(13)
    s0 = rng.uniform(0, track.length, 400)
    data = _along_track(track, s0, rng.uniform(-0.5, 0.5, 400), 6.0, 60, rng, 0.05)
    for kind, level in (("frenet", "joint"), ("rectangle", "single"), ("circle", "multi")):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            regions = ConformalRegions.calibrate(None, data, kind=kind, level=level, track=track)
        assert [w.category for w in caught] == ([UnboundedRegionWarning] if level == "multi" else [])
        npz, sidecar = regions.save(tmp_path / f"{kind}_{level}")
        assert npz.name == f"{kind}_{level}.npz" and sidecar.name == f"{kind}_{level}.json"
        loaded = ConformalRegions.load(tmp_path / f"{kind}_{level}.npz")  # the built-in track is found by name
        for name in ("lower", "upper", "q_low", "q_high", "residuals"):
            np.testing.assert_array_equal(getattr(loaded, name), getattr(regions, name))
        assert (loaded.kind, loaded.level, loaded.delta, loaded.n_cal, loaded.k) == (
            regions.kind,
            regions.level,
            regions.delta,
            regions.n_cal,
            regions.k,
        )
        a, b = (
            regions.region(data.prediction[:5], data.last_pose[:5]),
            loaded.region(data.prediction[:5], data.last_pose[:5]),
        )
        np.testing.assert_array_equal(a.polygons(), b.polygons())
        meta = json.loads(sidecar.read_text())
        assert meta["kind"] == kind and meta["unbounded"] == (level == "multi")
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        f"{k}_{lv}.{ext}"
        for k, lv in (("frenet", "joint"), ("rectangle", "single"), ("circle", "multi"))
        for ext in ("npz", "json")
    )  # no temp files left
    # a tampered archive, or another track, is refused
    arrays = dict(np.load(tmp_path / "rectangle_single.npz"))
    arrays["q_high"] = arrays["q_high"] + 1.0
    np.savez(tmp_path / "rectangle_single.npz", **arrays)
    with pytest.raises(CalibrationFileError, match="altered"):
        ConformalRegions.load(tmp_path / "rectangle_single")
    with pytest.raises(CalibrationFileError, match="another track"):
        ConformalRegions.load(tmp_path / "frenet_joint", track=load_track("chicane"))
    with pytest.raises(CalibrationFileError):
        ConformalRegions.load(tmp_path / "missing")
