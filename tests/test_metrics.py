"""Trajectory metrics (benchmarks.metrics): ADE, FDE, heading and miss on hand-computed cases, the exact box IoU
against closed-form overlaps, its symmetry and invariances, agreement with shapely on random boxes and convex
polygons, and the input checks."""

import subprocess
import sys

import numpy as np
import pytest

from benchmarks.metrics import (
    TrajectoryMetrics,
    box_corners,
    box_iou,
    convex_intersection_area,
    displacement_errors,
    heading_errors,
    trajectory_metrics,
)
from f1race_env.vehicle import DEFAULT_PARAMS, VehicleParams

L, W = DEFAULT_PARAMS.length, DEFAULT_PARAMS.width
DIAGONAL = float(np.hypot(L, W))


def _random_poses(rng, shape, spread=100.0, turns=3.0):
    """Poses (*shape, 3) anywhere in a world of +-spread metres, headings over several turns."""
    return np.concatenate(
        [rng.uniform(-spread, spread, (*shape, 2)), rng.uniform(-turns * np.pi, turns * np.pi, (*shape, 1))], axis=-1
    )


def _offset(poses, along, across, dtheta=0.0):
    """Poses moved by `along` / `across` metres in each one's own frame and turned by dtheta."""
    c, s = np.cos(poses[..., 2]), np.sin(poses[..., 2])
    return np.stack(
        [poses[..., 0] + along * c - across * s, poses[..., 1] + along * s + across * c, poses[..., 2] + dtheta],
        axis=-1,
    )


def _unit(angle):
    """Unit vectors (2, ...) at `angle`."""
    return np.stack([np.cos(angle), np.sin(angle)])


def _rigid(poses, angle, shift):
    """A common rigid motion: rotate about the origin by `angle`, then translate by `shift`."""
    c, s = np.cos(angle), np.sin(angle)
    x, y = poses[..., 0], poses[..., 1]
    return np.stack([c * x - s * y + shift[0], s * x + c * y + shift[1], poses[..., 2] + angle], axis=-1)


def _signed_area(polygons):
    x, y = polygons[..., 0], polygons[..., 1]
    return 0.5 * (x * np.roll(y, -1, axis=-1) - np.roll(x, -1, axis=-1) * y).sum(axis=-1)


# ---------------------------------------------------------------------------------------------------------
# Position and heading errors
# ---------------------------------------------------------------------------------------------------------


def test_a_constant_offset_of_3_4_is_an_error_of_5_everywhere():
    rng = np.random.default_rng(0)
    truth = np.concatenate([_random_poses(rng, (7, 12)), rng.uniform(0, 9, (7, 12, 1))], axis=-1)
    pred = truth.copy()
    pred[..., :2] += [3.0, 4.0]
    np.testing.assert_allclose(displacement_errors(pred, truth), 5.0, rtol=0, atol=1e-12)
    m = trajectory_metrics(pred, truth)
    for values in (m.ade, m.fde, m.error_step):
        np.testing.assert_allclose(values, 5.0, rtol=0, atol=1e-12)
    assert m.ade.shape == m.fde.shape == m.iou.shape == m.heading.shape == m.miss.shape == (7,)
    assert m.error_step.shape == m.iou_step.shape == (12,)
    np.testing.assert_array_equal(m.iou, 0.0)  # 5 m apart: no overlap
    np.testing.assert_allclose(m.heading, 0.0, atol=0)
    assert m.miss.all() and m.miss.dtype == np.bool_


def test_ade_and_fde_of_a_linear_drift():
    """Error k * 0.5 m at step k = 1..T: ADE = 0.5 (T + 1) / 2, FDE = 0.5 T, error_step[k - 1] = 0.5 k."""
    horizon = 60
    truth = np.zeros((3, horizon, 4))
    truth[..., 0] = np.arange(horizon) * 0.1  # driving along x
    k = np.arange(1, horizon + 1)[None, :, None]
    pred = truth.copy()
    pred[..., :2] += k * np.array([0.3, 0.4])
    m = trajectory_metrics(pred, truth)
    np.testing.assert_allclose(m.ade, 0.5 * (horizon + 1) / 2, rtol=1e-12)
    np.testing.assert_allclose(m.fde, 0.5 * horizon, rtol=1e-12)
    np.testing.assert_allclose(m.error_step, 0.5 * k.ravel(), rtol=1e-12)


def test_position_errors_need_only_two_columns_and_the_column_counts_may_differ():
    truth = np.zeros((2, 5, 7))
    pred = np.ones((2, 5, 2))
    np.testing.assert_allclose(displacement_errors(pred, truth), np.sqrt(2.0), rtol=1e-15)


@pytest.mark.parametrize(
    ("pred_theta", "true_theta", "expected"),
    [
        (np.pi - 0.1, -np.pi + 0.1, 0.2),  # across the +-pi seam
        (-np.pi + 0.05, np.pi - 0.05, 0.1),
        (0.1 + 6 * np.pi, 0.1, 0.0),  # whole turns do not count
        (0.0, np.pi, np.pi),  # the largest error
        (0.5, -0.5, 1.0),
        (2.0, 2.0 + np.pi + 0.3, np.pi - 0.3),
    ],
)
def test_heading_error_wraps_to_zero_pi(pred_theta, true_theta, expected):
    pred = np.array([[[0.0, 0.0, pred_theta]]])
    truth = np.array([[[1.0, 2.0, true_theta]]])
    assert heading_errors(pred, truth)[0, 0] == pytest.approx(expected, abs=1e-12)
    assert trajectory_metrics(pred, truth).heading[0] == pytest.approx(expected, abs=1e-12)


def test_heading_error_equals_the_angle_between_the_heading_vectors():
    rng = np.random.default_rng(1)
    pred, truth = _random_poses(rng, (40, 30), turns=8.0), _random_poses(rng, (40, 30), turns=8.0)
    d = pred[..., 2] - truth[..., 2]
    angle_between = np.arctan2(np.abs(np.sin(d)), np.cos(d))  # independent oracle, in [0, pi]
    err = heading_errors(pred, truth)
    np.testing.assert_allclose(err, angle_between, rtol=0, atol=1e-12)
    assert err.min() >= 0.0 and err.max() <= np.pi


# ---------------------------------------------------------------------------------------------------------
# Boxes
# ---------------------------------------------------------------------------------------------------------


def test_box_corners_are_counter_clockwise_around_the_pose():
    rng = np.random.default_rng(2)
    poses = np.concatenate([_random_poses(rng, (5, 3)), np.ones((5, 3, 1))], axis=-1)  # an extra column
    corners = box_corners(poses, L, W)
    assert corners.shape == (5, 3, 4, 2)
    np.testing.assert_allclose(_signed_area(corners), L * W, rtol=1e-9)  # positive: counter-clockwise
    np.testing.assert_allclose(corners.mean(axis=-2), poses[..., :2], rtol=0, atol=1e-12)
    first_edge = corners[..., 1, :] - corners[..., 0, :]  # rear right -> front right: along the heading
    heading = np.stack([np.cos(poses[..., 2]), np.sin(poses[..., 2])], axis=-1)
    np.testing.assert_allclose(first_edge, L * heading, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(corners[..., 2, :] - corners[..., 1, :], axis=-1), W, rtol=1e-12)
    assert box_corners(np.array([0.0, 0.0, 0.0]), 2.0, 1.0).tolist() == [[-1, -0.5], [1, -0.5], [1, 0.5], [-1, 0.5]]


def test_identical_boxes_have_iou_one():
    rng = np.random.default_rng(3)
    poses = _random_poses(rng, (50, 20), spread=500.0, turns=20.0)
    np.testing.assert_allclose(box_iou(poses, poses), 1.0, rtol=0, atol=1e-12)


def test_disjoint_and_touching_boxes_have_iou_zero():
    rng = np.random.default_rng(4)
    truth = _random_poses(rng, (30, 10))
    direction = rng.uniform(-np.pi, np.pi, (30, 10))
    far = truth.copy()
    far[..., 0] += (DIAGONAL + 1e-6) * np.cos(direction)
    far[..., 1] += (DIAGONAL + 1e-6) * np.sin(direction)
    far[..., 2] = rng.uniform(-np.pi, np.pi, (30, 10))
    np.testing.assert_array_equal(box_iou(far, truth), 0.0)
    # Nearer than a diagonal but apart: side by side, nose to tail, and one standing across above the other.
    for pred in (
        _offset(truth, 0.0, W + 1e-3),
        _offset(truth, -L - 1e-3, 0.0),
        _offset(truth, 0.0, W / 2 + L / 2 + 1e-3, np.pi / 2),
    ):
        np.testing.assert_array_equal(box_iou(pred, truth), 0.0)
    # Touching along a side or at a corner: zero area (up to rounding of the rotated coordinates).
    for pred in (_offset(truth, L, 0.0), _offset(truth, 0.0, -W), _offset(truth, L, W)):
        np.testing.assert_allclose(box_iou(pred, truth), 0.0, rtol=0, atol=1e-12)
    aligned = np.zeros((1, 1, 3))
    assert box_iou(_offset(aligned, L, 0.0), aligned)[0, 0] == 0.0  # exact in the axis-aligned case


@pytest.mark.parametrize("dx", [1e-9, 0.01, 0.1, 0.29, 0.5, L - 1e-3])
def test_a_shift_along_the_length_gives_l_minus_dx_over_l_plus_dx(dx):
    """Overlap (L - dx) W, union (L + dx) W, whatever the pose; parallel edges lie on each other."""
    rng = np.random.default_rng(5)
    truth = _random_poses(rng, (20, 6))
    expected = (L - dx) / (L + dx)
    for pred in (_offset(truth, dx, 0.0), _offset(truth, -dx, 0.0)):
        np.testing.assert_allclose(box_iou(pred, truth), expected, rtol=1e-9)
        np.testing.assert_allclose(box_iou(truth, pred), expected, rtol=1e-9)


@pytest.mark.parametrize(("dx", "dy"), [(0.0, 0.1), (0.0, W - 1e-3), (0.2, 0.1), (0.5, 0.3)])
def test_a_shift_in_the_box_frame_gives_the_rectangle_overlap(dx, dy):
    rng = np.random.default_rng(6)
    truth = _random_poses(rng, (20, 6))
    inter = (L - dx) * (W - dy)
    np.testing.assert_allclose(box_iou(_offset(truth, dx, -dy), truth), inter / (2 * L * W - inter), rtol=1e-9)


@pytest.mark.parametrize("turn", [np.pi / 2, -np.pi / 2, 3 * np.pi / 2])
def test_a_quarter_turn_about_the_centre_gives_w2_over_2lw_minus_w2(turn):
    """The turned box spans W along the length and L across: the overlap is the W x W square in the middle."""
    rng = np.random.default_rng(7)
    truth = _random_poses(rng, (20, 6))
    np.testing.assert_allclose(box_iou(_offset(truth, 0.0, 0.0, turn), truth), W * W / (2 * L * W - W * W), rtol=1e-9)


def test_a_square_turned_by_45_degrees_overlaps_in_a_regular_octagon():
    """Square of side a and its 45-degree turn: a regular octagon of inradius a/2, area 8 (a/2)^2 tan(pi/8)
    = 2 (sqrt 2 - 1) a^2, so IoU = 2 (sqrt 2 - 1) / (2 - 2 (sqrt 2 - 1)) = 1 / sqrt 2."""
    rng = np.random.default_rng(8)
    truth = _random_poses(rng, (10, 4))
    pred = _offset(truth, 0.0, 0.0, np.pi / 4)
    np.testing.assert_allclose(box_iou(pred, truth, W, W), 1 / np.sqrt(2), rtol=1e-9)
    area = convex_intersection_area(
        box_corners(pred, W, W).reshape(-1, 4, 2), box_corners(truth, W, W).reshape(-1, 4, 2)
    )
    np.testing.assert_allclose(area, 2 * (np.sqrt(2) - 1) * W * W, rtol=1e-9)


def _overlapping_pairs(rng, shape):
    """Truth poses and predictions within about a box length of them at any relative heading."""
    truth = _random_poses(rng, shape)
    pred = _offset(
        truth, rng.uniform(-0.7, 0.7, shape), rng.uniform(-0.5, 0.5, shape), rng.uniform(-np.pi, np.pi, shape)
    )
    return pred, truth


def test_box_iou_is_symmetric_and_invariant_under_a_common_rigid_motion():
    rng = np.random.default_rng(9)
    pred, truth = _overlapping_pairs(rng, (200, 10))
    iou = box_iou(pred, truth)
    assert (iou > 0).mean() > 0.3 and (iou == 0).any()  # the test sees overlaps and misses
    np.testing.assert_allclose(box_iou(truth, pred), iou, rtol=0, atol=1e-12)
    for angle, shift in ((0.7, (120.0, -40.0)), (-2.5, (0.0, 300.0)), (2 * np.pi, (0.0, 0.0))):
        moved = box_iou(_rigid(pred, angle, shift), _rigid(truth, angle, shift))
        np.testing.assert_allclose(moved, iou, rtol=0, atol=1e-11)
    turned = pred.copy()
    turned[..., 2] += 2 * np.pi * rng.integers(-3, 4, pred.shape[:2])
    np.testing.assert_allclose(box_iou(turned, truth), iou, rtol=0, atol=1e-12)


def test_box_iou_agrees_with_the_general_polygon_intersection():
    rng = np.random.default_rng(10)
    pred, truth = _overlapping_pairs(rng, (100, 20))
    inter = convex_intersection_area(
        box_corners(pred, L, W).reshape(-1, 4, 2), box_corners(truth, L, W).reshape(-1, 4, 2)
    ).reshape(100, 20)
    np.testing.assert_allclose(box_iou(pred, truth), inter / (2 * L * W - inter), rtol=0, atol=1e-12)
    # the defaults are the car's size
    np.testing.assert_array_equal(box_iou(pred, truth), box_iou(pred, truth, DEFAULT_PARAMS.length, W))
    assert not np.array_equal(box_iou(pred, truth, 2 * L, W), box_iou(pred, truth))


def test_any_float_dtype_and_memory_layout_give_the_same_values():
    rng = np.random.default_rng(11)
    pred, truth = _overlapping_pairs(rng, (30, 8))
    pred32, truth32 = pred.astype(np.float32), truth.astype(np.float32)
    ref = box_iou(pred32.astype(np.float64), truth32.astype(np.float64))
    np.testing.assert_array_equal(box_iou(pred32, truth32), ref)
    strided = np.zeros((30, 16, 5), dtype=np.float32)
    strided[:, ::2, 1:4] = pred32
    view = strided[:, ::2, 1:]
    assert not view.flags.c_contiguous
    np.testing.assert_array_equal(box_iou(view, np.asfortranarray(truth32)), ref)
    m, m_ref = trajectory_metrics(view, truth32), trajectory_metrics(pred32.astype(float), truth32.astype(float))
    for name in ("ade", "fde", "iou", "heading", "miss", "error_step", "iou_step"):
        np.testing.assert_array_equal(getattr(m, name), getattr(m_ref, name))
        assert getattr(m, name).dtype == (np.bool_ if name == "miss" else np.float64)


# ---------------------------------------------------------------------------------------------------------
# General convex polygons
# ---------------------------------------------------------------------------------------------------------


def _square(cx, cy, side):
    h = side / 2
    return np.array([[cx - h, cy - h], [cx + h, cy - h], [cx + h, cy + h], [cx - h, cy + h]])


def test_convex_intersection_area_of_hand_made_cases():
    big = _square(0.0, 0.0, 3.0)
    cases = [
        (_square(0.2, -0.3, 1.0), big, 1.0),  # one inside the other
        (big, _square(0.2, -0.3, 1.0), 1.0),
        (big, big, 9.0),  # identical
        (_square(1.0, 1.0, 2.0), _square(2.0, 2.0, 2.0), 1.0),  # corner overlap, parallel edges
        (_square(0.0, 0.0, 2.0), _square(2.0, 0.0, 2.0), 0.0),  # sharing an edge
        (_square(0.0, 0.0, 2.0), _square(2.0, 2.0, 2.0), 0.0),  # sharing a corner
        (_square(0.0, 0.0, 1.0), _square(5.0, 0.0, 1.0), 0.0),  # apart
    ]
    p = np.stack([c[0] for c in cases])
    q = np.stack([c[1] for c in cases])
    expected = [c[2] for c in cases]
    np.testing.assert_allclose(convex_intersection_area(p, q), expected, rtol=1e-12, atol=1e-15)
    # clockwise input, in either polygon or both, gives the same areas
    np.testing.assert_allclose(convex_intersection_area(p[:, ::-1], q), expected, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(convex_intersection_area(p, q[:, ::-1]), expected, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(convex_intersection_area(p[:, ::-1], q[:, ::-1]), expected, rtol=1e-12, atol=1e-15)


def test_convex_intersection_area_of_triangles_and_collinear_vertices():
    # Right triangle (0,0) (2,0) (0,2) against the unit square: the square lies inside it, area 1; against
    # the square [1, 3] x [0, 2]: the triangle (1,0) (2,0) (1,1), area 1/2.
    tri = np.array([[[0.0, 0.0], [2.0, 0.0], [0.0, 2.0]]] * 2)
    squares = np.stack([_square(0.5, 0.5, 1.0), _square(2.0, 1.0, 2.0)])
    np.testing.assert_allclose(convex_intersection_area(tri, squares), [1.0, 0.5], rtol=1e-12)
    np.testing.assert_allclose(convex_intersection_area(squares, tri), [1.0, 0.5], rtol=1e-12)
    # a square given with an extra vertex in the middle of an edge is the same square
    five = np.array([[[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]]])
    assert convex_intersection_area(five, _square(1.0, 1.0, 2.0)[None])[0] == pytest.approx(4.0, rel=1e-12)


def test_convex_intersection_area_far_from_the_origin():
    offset = np.array([1e5, -3e5])
    p = np.stack([_square(0.0, 0.0, 2.0), _square(0.3, 0.1, 1.0)]) + offset
    q = np.stack([_square(1.0, 1.0, 2.0), _square(0.0, 0.0, 0.5)]) + offset
    # [-1, 1]^2 with [0, 2]^2; [-0.2, 0.8] x [-0.4, 0.6] with [-0.25, 0.25]^2
    np.testing.assert_allclose(convex_intersection_area(p, q), [1.0, 0.45 * 0.5], rtol=1e-9)


# ---------------------------------------------------------------------------------------------------------
# Agreement with shapely
# ---------------------------------------------------------------------------------------------------------


def _shapely_areas(p, q):
    shapely = pytest.importorskip("shapely")
    a, b = shapely.polygons(p), shapely.polygons(q)
    return shapely.area(shapely.intersection(a, b)), shapely.area(a), shapely.area(b)


def test_box_iou_agrees_with_shapely_on_10000_random_pairs():
    rng = np.random.default_rng(12)
    n = 2500
    truth = _random_poses(rng, (4, n))
    away = (DIAGONAL + rng.uniform(1e-3, 0.5, n)) * _unit(rng.uniform(-np.pi, np.pi, n))  # (2, n)
    groups = [
        # heavy overlap: a few centimetres and degrees off
        _offset(truth[0], rng.uniform(-0.03, 0.03, n), rng.uniform(-0.03, 0.03, n), rng.uniform(-0.05, 0.05, n)),
        # partial overlap: shifted by about 40 to 85 % of the length
        _offset(
            truth[1],
            rng.uniform(0.22, 0.5, n) * rng.choice([-1, 1], n),
            rng.uniform(-0.02, 0.02, n),
            rng.uniform(-0.05, 0.05, n),
        ),
        # no overlap: centres farther apart than a diagonal, in any direction
        _offset(truth[2], away[0], away[1], rng.uniform(-np.pi, np.pi, n)),
        # anything: within a box length at any relative heading
        _offset(truth[3], rng.uniform(-0.7, 0.7, n), rng.uniform(-0.5, 0.5, n), rng.uniform(-np.pi, np.pi, n)),
    ]
    pred = np.stack(groups)
    inter, _, _ = _shapely_areas(box_corners(pred, L, W).reshape(-1, 4, 2), box_corners(truth, L, W).reshape(-1, 4, 2))
    expected = (inter / (2 * L * W - inter)).reshape(4, n)
    iou = box_iou(pred, truth)
    np.testing.assert_allclose(iou, expected, rtol=0, atol=1e-9)
    assert (expected[0] > 0.5).all()
    assert ((expected[1] > 0) & (expected[1] < 0.5)).all()
    assert (expected[2] == 0).all() and (iou[2] == 0).all()
    assert 0.1 < (expected[3] > 0).mean() < 0.9


def _rotation(angle):
    """Rotation matrices (n, 2, 2)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def test_box_iou_agrees_with_shapely_in_degenerate_configurations():
    """Offsets on a grid of half sides and quarter turns: coincident edges, shared corners, vertices on edges."""
    steps = np.array([0.0, W / 2, W, L / 2, L - W, L, L + W / 2])
    steps = np.concatenate([-steps[1:], steps])
    dx, dy, turn = np.meshgrid(steps, steps, np.arange(-4, 5) * (np.pi / 4), indexing="ij")
    base = np.zeros(dx.size)
    results = []
    for heading in (0.0, np.pi / 2, 0.3):  # axis-aligned, turned, and generic world frames
        truth = np.stack([base + 1.0, base - 2.0, base + heading], axis=-1)[None]
        pred = _offset(truth, dx.ravel()[None], dy.ravel()[None], turn.ravel()[None])
        corners_p, corners_t = box_corners(pred, L, W)[0], box_corners(truth, L, W)[0]
        inter, _, _ = _shapely_areas(corners_p, corners_t)
        np.testing.assert_allclose(convex_intersection_area(corners_p, corners_t), inter, rtol=0, atol=1e-9)
        expected = inter / (2 * L * W - inter)
        np.testing.assert_allclose(box_iou(pred, truth)[0], expected, rtol=0, atol=1e-9)
        np.testing.assert_allclose(box_iou(truth, pred)[0], expected, rtol=0, atol=1e-9)
        results.append(expected)
    assert (np.concatenate(results) == 0).mean() > 0.2 and (np.concatenate(results) > 0).mean() > 0.2


def _random_convex(rng, n, k, centres, scale=1.0):
    """n convex k-gons around `centres` (n, 2): vertices at jittered, evenly spread angles on a unit circle
    (every angular gap < pi, so the centre is inside), stretched and turned by a random linear map, half of
    them listed clockwise."""
    angles = (np.arange(k) + rng.uniform(-0.3, 0.3, (n, k))) * (2 * np.pi / k) + rng.uniform(0, 2 * np.pi, (n, 1))
    unit = np.stack([np.cos(angles), np.sin(angles)], axis=-1)
    a, b = rng.uniform(0, np.pi, n), rng.uniform(0, np.pi, n)
    stretch = np.zeros((n, 2, 2))
    stretch[:, 0, 0], stretch[:, 1, 1] = rng.uniform(0.3, 1.0, n) * scale, rng.uniform(0.3, 1.0, n) * scale
    linear = _rotation(a) @ stretch @ _rotation(b)
    poly = np.einsum("nij,nkj->nki", linear, unit) + centres[:, None, :]
    flip = rng.random(n) < 0.5
    poly[flip] = poly[flip, ::-1]
    return poly


@pytest.mark.parametrize(("k", "m", "n"), [(4, 4, 10000), (3, 5, 2000), (6, 4, 2000)])
def test_convex_intersection_area_agrees_with_shapely(k, m, n):
    rng = np.random.default_rng(13 + k + m)
    centres = rng.uniform(-50, 50, (n, 2))
    third = n // 3
    direction = rng.uniform(-np.pi, np.pi, n)
    distance = np.concatenate(
        [
            rng.uniform(0.0, 0.1, third),  # heavy overlap
            rng.uniform(0.4, 1.2, third),  # partial
            rng.uniform(2.01, 4.0, n - 2 * third),
        ]
    )  # apart: beyond both circumradii
    shift = distance[:, None] * _unit(direction).T
    p = _random_convex(rng, n, k, centres)
    q = _random_convex(rng, n, m, centres + shift)
    inter, area_p, area_q = _shapely_areas(p, q)
    np.testing.assert_allclose(convex_intersection_area(p, q), inter, rtol=0, atol=1e-9)
    np.testing.assert_allclose(convex_intersection_area(q, p), inter, rtol=0, atol=1e-9)
    ratio = inter / np.minimum(area_p, area_q)
    assert (ratio > 0.5).sum() > n // 10  # heavy overlap
    assert ((ratio > 0) & (ratio < 0.5)).sum() > n // 10  # partial
    assert (ratio[2 * third :] == 0).all()  # apart by construction


# ---------------------------------------------------------------------------------------------------------
# TrajectoryMetrics
# ---------------------------------------------------------------------------------------------------------


def test_the_miss_flag_is_fde_strictly_above_the_threshold():
    truth = np.zeros((3, 4, 3))
    pred = truth.copy()
    pred[:, -1, :2] = [[3.0, 4.0], [0.0, 2.0], [6.0, 8.0]]  # fde 5, 2, 10 exactly
    m = trajectory_metrics(pred, truth, miss_threshold=5.0)
    assert m.fde.tolist() == [5.0, 2.0, 10.0]
    assert m.miss.tolist() == [False, False, True]
    assert trajectory_metrics(pred, truth, miss_threshold=np.nextafter(5.0, 0.0)).miss.tolist() == [True, False, True]
    assert trajectory_metrics(pred, truth).miss.tolist() == [True, True, True]  # default 1 m
    assert m.miss_threshold == 5.0
    assert m.summary()["miss_rate"] == pytest.approx(1 / 3)


def test_trajectory_metrics_combine_the_per_step_errors():
    rng = np.random.default_rng(14)
    pred, truth = _overlapping_pairs(rng, (25, 15))
    m = trajectory_metrics(pred, truth)
    assert isinstance(m, TrajectoryMetrics)
    err, iou, head = displacement_errors(pred, truth), box_iou(pred, truth), heading_errors(pred, truth)
    np.testing.assert_allclose(m.ade, err.mean(axis=1), rtol=1e-15)
    np.testing.assert_array_equal(m.fde, err[:, -1])
    np.testing.assert_allclose(m.iou, iou.mean(axis=1), rtol=1e-15)
    np.testing.assert_allclose(m.heading, head.mean(axis=1), rtol=1e-15)
    np.testing.assert_allclose(m.error_step, err.mean(axis=0), rtol=1e-15)
    np.testing.assert_allclose(m.iou_step, iou.mean(axis=0), rtol=1e-15)
    summary = m.summary()
    assert summary["ade"] == pytest.approx(err.mean()) and summary["iou"] == pytest.approx(iou.mean())
    with pytest.raises(ValueError, match="read-only"):
        m.ade[0] = 0.0
    # the boxes take the vehicle's size
    big = VehicleParams(length=2 * L, width=2 * W)
    np.testing.assert_allclose(
        trajectory_metrics(pred, truth, vehicle=big).iou, box_iou(pred, truth, 2 * L, 2 * W).mean(axis=1), rtol=1e-15
    )


def test_the_metrics_module_does_not_import_torch():
    code = "import sys, benchmarks.metrics\nprint(any(m.split('.')[0] == 'torch' for m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


# ---------------------------------------------------------------------------------------------------------
# Bad input
# ---------------------------------------------------------------------------------------------------------


def test_bad_pose_arrays_are_rejected_with_the_shapes():
    good = np.zeros((2, 5, 3))
    with pytest.raises(ValueError, match=r"pred and truth shapes differ: pred \(2, 4, 3\), truth \(2, 5, 3\)"):
        trajectory_metrics(np.zeros((2, 4, 3)), good)
    with pytest.raises(ValueError, match="shapes differ"):
        displacement_errors(np.zeros((3, 5, 2)), good)
    for fn in (heading_errors, box_iou, trajectory_metrics):
        with pytest.raises(ValueError, match=r"pred must have shape \(N, T, C\) with C >= 3.*got \(2, 5, 2\)"):
            fn(np.zeros((2, 5, 2)), good)
        with pytest.raises(ValueError, match=r"truth must have shape .*got \(5, 3\)"):
            fn(good, np.zeros((5, 3)))
    with pytest.raises(ValueError, match=r"C >= 2.*got \(2, 5, 1\)"):
        displacement_errors(good, np.zeros((2, 5, 1)))
    bad = good.copy()
    bad[1, 3, 2] = np.nan
    for fn in (heading_errors, box_iou, trajectory_metrics):
        with pytest.raises(ValueError, match=r"pred must be finite.*\(1, 3, 2\)"):
            fn(bad, good)
    bad[1, 3, 2] = 0.0
    bad[0, 0, 0] = np.inf
    for fn in (displacement_errors, box_iou, trajectory_metrics):
        with pytest.raises(ValueError, match=r"truth must be finite.*\(0, 0, 0\)"):
            fn(good, bad)
    bad[0, 0, 0] = 0.0
    bad[0, 0, 2] = np.nan  # the heading column is not used by the position errors
    assert displacement_errors(good, bad).shape == (2, 5)
    with pytest.raises(TypeError, match="real-valued"):
        box_iou(good.astype(complex), good)
    with pytest.raises(ValueError, match=r"at least one sample and one step.*\(0, 5\)"):
        trajectory_metrics(np.zeros((0, 5, 3)), np.zeros((0, 5, 3)))
    with pytest.raises(ValueError, match=r"at least one sample and one step.*\(2, 0\)"):
        trajectory_metrics(np.zeros((2, 0, 3)), np.zeros((2, 0, 3)))


def test_bad_thresholds_sizes_and_vehicles_are_rejected():
    good = np.zeros((2, 5, 3))
    for value in (0.0, -1.0, np.nan, np.inf):
        with pytest.raises(ValueError, match="miss_threshold must be a finite number > 0"):
            trajectory_metrics(good, good, miss_threshold=value)
    with pytest.raises(TypeError, match="miss_threshold"):
        trajectory_metrics(good, good, miss_threshold=True)
    with pytest.raises(TypeError, match="vehicle must be a VehicleParams"):
        trajectory_metrics(good, good, vehicle={"length": L})
    with pytest.raises(ValueError, match="length must be a finite number > 0"):
        box_iou(good, good, length=0.0)
    with pytest.raises(ValueError, match="width must be a finite number > 0"):
        box_corners(good, L, -W)
    with pytest.raises(ValueError, match=r"poses must have shape \(\.\.\., C\) with C >= 3"):
        box_corners(np.zeros((4, 2)), L, W)
    with pytest.raises(ValueError, match=r"poses must be finite.*\(1, 0\)"):
        box_corners(np.array([[0.0, 0.0, 0.0], [np.inf, 0.0, 0.0]]), L, W)


def test_bad_polygons_are_rejected():
    sq = _square(0.0, 0.0, 1.0)[None]
    with pytest.raises(ValueError, match=r"p must have shape \(N, k, 2\) with k >= 3.*got \(1, 2, 2\)"):
        convex_intersection_area(sq[:, :2], sq)
    with pytest.raises(ValueError, match=r"q must have shape.*got \(1, 4, 3\)"):
        convex_intersection_area(sq, np.zeros((1, 4, 3)))
    with pytest.raises(ValueError, match=r"same number N of polygons.*\(2, 4, 2\).*\(1, 4, 2\)"):
        convex_intersection_area(np.concatenate([sq, sq]), sq)
    bow_tie = sq[:, [0, 1, 3, 2]]
    with pytest.raises(ValueError, match="q must hold convex polygons.*polygon 0"):
        convex_intersection_area(sq, bow_tie)
    arrow = np.array([[[0.0, 0.0], [2.0, 1.0], [0.0, 2.0], [1.0, 1.0]]])  # concave
    with pytest.raises(ValueError, match="p must hold convex polygons"):
        convex_intersection_area(arrow, sq)
    nan = sq.copy()
    nan[0, 2, 1] = np.nan
    with pytest.raises(ValueError, match="p must be finite"):
        convex_intersection_area(nan, sq)
