"""Tracks: Frenet geometry, built-in circuits, the generator, the F1TENTH CSV formats and get_track."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from f1race_env.io import (
    TrackFileError,
    read_centerline_csv,
    read_raceline_csv,
    write_centerline_csv,
    write_raceline_csv,
)
from f1race_env.path import polyline_self_intersection
from f1race_env.track import Track, TrackError
from f1race_env.tracks import (
    REAL_LIKE,
    UnknownTrackError,
    design,
    generate_track,
    generated_seed,
    get_track,
    list_tracks,
    load_track,
    track_problems,
)

BUILTIN = list_tracks()
HALF_WIDTH = 1.1


@pytest.fixture(scope="module")
def generated() -> Track:
    return generate_track(seed=11)


@pytest.fixture(params=[*BUILTIN, "generated"])
def any_track(request, generated) -> Track:
    return generated if request.param == "generated" else load_track(request.param)


def _angle_diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.angle(np.exp(1j * (np.asarray(a) - np.asarray(b))))


# --- Frenet and boundary geometry ------------------------------------------------------------------


def test_frenet_round_trip(any_track: Track):
    rng = np.random.default_rng(0)
    s = rng.uniform(0.0, any_track.length, 3000)
    left = rng.random(3000) < 0.5
    d = rng.uniform(0.0, 1.0, 3000) * np.where(left, any_track.width_left(s), -any_track.width_right(s))
    xy = any_track.to_cartesian(s, d)
    s2, d2 = any_track.to_frenet(xy)
    assert np.abs(any_track.distance_ahead(s, s2)).max() < 1e-6
    assert np.abs(d2 - d).max() < 1e-6
    assert np.linalg.norm(any_track.to_cartesian(s2, d2) - xy, axis=1).max() < 1e-6


def test_boundaries_lie_at_the_stated_widths(any_track: Track):
    # brute force: the nearest point of a dense centerline sampling to every boundary point is `width` away,
    # so no other part of the track comes closer than the boundary's own foot point
    dense = cKDTree(any_track.position(np.arange(0.0, any_track.length, 0.01)))
    dist_left = dense.query(any_track.left_boundary)[0]
    dist_right = dense.query(any_track.right_boundary)[0]
    np.testing.assert_allclose(dist_left, any_track.width_left_grid, atol=1e-3)
    np.testing.assert_allclose(dist_right, any_track.width_right_grid, atol=1e-3)


def test_circle_curvature_heading_and_boundaries():
    radius, width = 20.0, 2.2
    track = Track.circle(radius, width=width)
    s = np.linspace(0.0, track.length, 500, endpoint=False)
    assert track.length == pytest.approx(2 * math.pi * radius, rel=1e-6)
    np.testing.assert_allclose(track.curvature(s), 1.0 / radius, rtol=1e-4)
    np.testing.assert_allclose(_angle_diff(track.heading(s), s / radius + math.pi / 2), 0.0, atol=1e-6)
    # counter-clockwise: the left boundary is the inner circle
    np.testing.assert_allclose(np.linalg.norm(track.left_boundary, axis=1), radius - width / 2, atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(track.right_boundary, axis=1), radius + width / 2, atol=1e-5)


# --- built-in circuits -----------------------------------------------------------------------------


def test_at_least_four_builtin_tracks():
    assert len(BUILTIN) >= 4
    assert set(design.DESIGNS) == set(BUILTIN)


@pytest.mark.parametrize("name", BUILTIN)
def test_builtin_track_is_raceable(name: str):
    track = load_track(name)
    assert track.name == name
    assert 250.0 <= track.length <= 550.0
    spacing = np.diff(track.vertex_s)
    assert 0.35 < spacing.min() and spacing.max() < 0.45
    np.testing.assert_array_equal(track.point_width_left, HALF_WIDTH)
    np.testing.assert_array_equal(track.point_width_right, HALF_WIDTH)
    assert np.abs(track.curvature_grid).max() <= 1 / 2.0
    assert np.abs(track.curvature_grid).max() * HALF_WIDTH < 0.6
    assert track_problems(track, min_radius=2.0) == []
    assert polyline_self_intersection(track.points) is None


@pytest.mark.parametrize("name", BUILTIN)
def test_builtin_boundaries_do_not_intersect(name: str):
    track = load_track(name)
    left, right = track.left_boundary, track.right_boundary
    assert polyline_self_intersection(left) is None
    assert polyline_self_intersection(right) is None
    gap = cKDTree(right).query(left)[0].min()
    assert gap > 2 * HALF_WIDTH - 0.05


def test_design_script_regenerates_the_files_exactly(capsys):
    assert design.main(["--check"]) == 0
    assert "CHANGED" not in capsys.readouterr().out


def test_track_problems_detects_each_defect():
    tight = Track.circle(1.5)  # radius below 2 m
    assert any("radius" in p for p in track_problems(tight, min_radius=2.0))
    # a bend tighter than the half-width (1.1 m) is allowed: the inner edge is then a corner, as on real tracks
    assert track_problems(Track.circle(1.0)) == []
    # the default minimum radius is 0.4 m, below the tightest real F1TENTH circuit's (0.42 m)
    assert not any("radius" in p for p in track_problems(tight))
    assert any("radius" in p for p in track_problems(Track.circle(0.35, width=0.2)))
    # a long, thin loop whose two sides run 2.4 m apart: surfaces overlap
    s = np.linspace(0.0, 2 * math.pi, 400, endpoint=False)
    pinched = Track(np.column_stack([60 * np.cos(s), 1.2 + 20 * np.sin(s) ** 3]), 1.1, 1.1)
    assert any("apart" in p for p in track_problems(pinched, min_radius=0.1))
    assert track_problems(Track.circle(20.0)) == []


# --- generator -------------------------------------------------------------------------------------


def test_generator_is_deterministic_and_seed_dependent():
    a, b, c = generate_track(5), generate_track(5), generate_track(6)
    np.testing.assert_array_equal(a.points, b.points)
    assert a.name == "generated-5"
    assert a.points.shape != c.points.shape or not np.array_equal(a.points, c.points)


def test_generator_twenty_seeds_valid():
    for seed in range(20):
        track = generate_track(seed, min_radius=3.0)
        assert 250.0 <= track.length <= 550.0, seed
        assert track_problems(track, min_radius=3.0) == [], seed
        assert np.abs(track.curvature_grid).max() <= 1 / 3.0
        assert polyline_self_intersection(track.points) is None, seed


def test_generator_options_and_failure():
    track = generate_track(3, length_range=(300, 320), width=3.0, name="mine")
    assert 300 <= track.length <= 320 and track.name == "mine"
    np.testing.assert_allclose(track.point_width_left, 1.5)
    with pytest.raises(TrackError, match="no valid track"):
        generate_track(0, length_range=(10, 12), max_tries=20)  # shorter than a 3 m radius circle
    with pytest.raises(ValueError, match="length_range"):
        generate_track(0, length_range=(300, 200))


# --- CSV formats -----------------------------------------------------------------------------------


def test_centerline_csv_round_trip(tmp_path: Path):
    rng = np.random.default_rng(1)
    base = load_track("chicane")
    track = Track(base.points, rng.uniform(0.8, 1.4, len(base.points)), rng.uniform(0.8, 1.4, len(base.points)))
    path = tmp_path / "loop.csv"
    write_centerline_csv(path, track)
    assert path.read_text().splitlines()[0] == "# x_m, y_m, w_tr_right_m, w_tr_left_m"
    back = read_centerline_csv(path)
    assert back.name == "loop"
    np.testing.assert_array_equal(back.points, track.points)
    np.testing.assert_array_equal(back.point_width_right, track.point_width_right)
    np.testing.assert_array_equal(back.point_width_left, track.point_width_left)
    assert back.length == track.length
    assert not list(tmp_path.glob("*.tmp"))  # the atomic write left no temporary file


def test_centerline_csv_tolerates_collection_variants(tmp_path: Path):
    """No spaces, a repeated closing point, CRLF line ends, a BOM, a header without '#'."""
    a = np.linspace(0.0, 2 * math.pi, 300, endpoint=False)
    pts = 15 * np.column_stack([np.cos(a), np.sin(a)])
    rows = [f"{float(x)!r},{float(y)!r},1.1,1.1" for x, y in np.vstack([pts, pts[:1]])]
    for header in ("# x_m,y_m,w_tr_right_m,w_tr_left_m", "x_m,y_m,w_tr_right_m,w_tr_left_m"):
        path = tmp_path / "Spielberg_centerline.csv"
        path.write_bytes(("\ufeff" + "\r\n".join([header, *rows]) + "\r\n").encode())
        track = read_centerline_csv(path)
        assert track.name == "Spielberg_centerline"
        assert len(track.points) == 300
        assert track.length == pytest.approx(2 * math.pi * 15, rel=1e-5)


def _circle_raceline(n: int = 200, radius: float = 10.0) -> dict[str, np.ndarray]:
    s = np.linspace(0.0, 2 * math.pi * radius, n + 1)
    a = s / radius
    return {
        "s": s,
        "x": radius * np.cos(a),
        "y": radius * np.sin(a),
        "psi": np.mod(a + math.pi / 2, 2 * math.pi),
        "kappa": np.full(n + 1, 1 / radius),
        "vx": np.linspace(3.0, 8.0, n + 1),
        "ax": np.linspace(-1.0, 1.0, n + 1),
    }


def test_raceline_csv_round_trip(tmp_path: Path):
    line = _circle_raceline()
    line["x"][-1], line["y"][-1] = line["x"][0], line["y"][0]  # exact closing point
    path = tmp_path / "race.csv"
    write_raceline_csv(path, **line)
    lines = path.read_text().splitlines()
    assert all(text.startswith("#") for text in lines[:3]) and not lines[3].startswith("#")
    assert lines[2] == "# s_m; x_m; y_m; psi_rad; kappa_radpm; vx_mps; ax_mps2"
    first, last = lines[3].split("; "), lines[-1].split("; ")
    assert first[1:3] == last[1:3]  # the last point repeats the first
    back = read_raceline_csv(path)
    assert list(back) == ["s", "x", "y", "psi", "kappa", "vx", "ax"]
    for key, values in line.items():
        np.testing.assert_array_equal(back[key], values, err_msg=key)


def test_raceline_write_appends_closing_point_and_wraps_psi(tmp_path: Path):
    line = {k: v[:-1] for k, v in _circle_raceline().items()}  # open loop
    line["psi"] = np.angle(np.exp(1j * line["psi"]))  # in (-pi, pi]
    path = tmp_path / "race.csv"
    write_raceline_csv(path, **line, lap_length=2 * math.pi * 10.0)
    back = read_raceline_csv(path)
    assert len(back["s"]) == len(line["s"]) + 1
    assert back["s"][-1] == 2 * math.pi * 10.0
    assert (back["x"][-1], back["y"][-1]) == (line["x"][0], line["y"][0])
    assert back["psi"].min() >= 0 and back["psi"].max() < 2 * math.pi
    np.testing.assert_allclose(_angle_diff(back["psi"][:-1], line["psi"]), 0.0, atol=1e-12)


def test_raceline_psi_from_the_y_axis_is_converted(tmp_path: Path):
    """The collection's older files measure psi from the y axis (heading - pi/2)."""
    line = _circle_raceline()
    rows = np.column_stack([line[k] for k in ("s", "x", "y", "psi", "kappa", "vx", "ax")])
    rows[:, 3] = np.mod(rows[:, 3] - math.pi / 2, 2 * math.pi)
    path = tmp_path / "old.csv"
    text = "# id\n# version\n# s_m; x_m; y_m; psi_rad; kappa_radpm; vx_mps; ax_mps2\n"
    path.write_text(text + "\n".join("; ".join(f"{v:.7f}" for v in row) for row in rows) + "\n")
    back = read_raceline_csv(path)
    np.testing.assert_allclose(_angle_diff(back["psi"], line["psi"]), 0.0, atol=1e-6)
    as_is = read_raceline_csv(path, psi_zero="x")
    np.testing.assert_allclose(_angle_diff(as_is["psi"], line["psi"] - math.pi / 2), 0.0, atol=1e-6)
    rows[:, 3] = np.mod(rows[:, 3] + 1.0, 2 * math.pi)  # neither convention
    path.write_text(text + "\n".join("; ".join(f"{v:.7f}" for v in row) for row in rows) + "\n")
    with pytest.raises(TrackFileError, match="direction of travel"):
        read_raceline_csv(path)


HEADER = "# x_m, y_m, w_tr_right_m, w_tr_left_m\n"
SQUARE = "0, 0, 1, 1\n10, 0, 1, 1\n10, 10, 1, 1\n0, 10, 1, 1\n"

BAD_CENTERLINES = {
    "columns": (HEADER + "0, 0, 1, 1\n10, 0, 1\n10, 10, 1, 1\n0, 10, 1, 1\n", 3, "expected 4"),
    "separator": (HEADER + "0; 0; 1; 1\n", 2, "separator"),
    "non_numeric": (HEADER + "0, 0, 1, 1\n10, zero, 1, 1\n10, 10, 1, 1\n0, 10, 1, 1\n", 3, "not a number"),
    "nan": (HEADER + SQUARE + "-5, nan, 1, 1\n", 6, "not a finite number"),
    "inf": (HEADER + "0, 0, inf, 1\n" + SQUARE, 2, "not a finite number"),
    "too_few": (HEADER + "0, 0, 1, 1\n10, 0, 1, 1\n10, 10, 1, 1\n", 4, "at least 4"),
    "too_few_closed": (HEADER + "0, 0, 1, 1\n10, 0, 1, 1\n10, 10, 1, 1\n0, 0, 1, 1\n", 4, "at least 4"),
    "zero_width": (
        HEADER + "0, 0, 1, 1\n10, 0, 0, 1\n10, 10, 1, 1\n0, 10, 1, 1\n",
        3,
        "w_tr_right_m must be > 0",
    ),
    "negative_width": (
        HEADER + "# comment\n\n" + SQUARE.replace("10, 10, 1, 1", "10, 10, 1, -2"),
        6,
        "w_tr_left_m",
    ),
    "self_intersecting": (
        HEADER + "0, 0, 1, 1\n10, 10, 1, 1\n10, 0, 1, 1\n0, 10, 1, 1\n",
        2,
        "intersects itself",
    ),
    "repeated_point": (
        HEADER + "0, 0, 1, 1\n10, 0, 1, 1\n10, 0, 1, 1\n10, 10, 1, 1\n0, 10, 1, 1\n",
        4,
        "repeats",
    ),
    "empty": ("", 1, "empty"),
    "only_comments": (HEADER + "# nothing here\n", 3, "no data rows"),
}


@pytest.mark.parametrize("kind", BAD_CENTERLINES)
def test_malformed_centerline_raises(tmp_path: Path, kind: str):
    text, line, problem = BAD_CENTERLINES[kind]
    path = tmp_path / f"bad_{kind}.csv"
    path.write_text(text)
    with pytest.raises(TrackFileError) as info:
        read_centerline_csv(path)
    message = str(info.value)
    assert path.name in message and f"line {line}:" in message and problem in message, message
    assert info.value.line == line
    assert isinstance(info.value, TrackError)


def test_self_intersection_message_names_both_segments(tmp_path: Path):
    text, _, _ = BAD_CENTERLINES["self_intersecting"]
    path = tmp_path / "bowtie.csv"
    path.write_text(text)
    with pytest.raises(TrackFileError, match="from line 2 to line 3 crosses the segment from line 4 to line 5"):
        read_centerline_csv(path)


RL_HEADER = "# a\n# b\n# s_m; x_m; y_m; psi_rad; kappa_radpm; vx_mps; ax_mps2\n"
RL_ROWS = ["0; 0; 0; 0; 0; 1; 0", "1; 1; 0; 0; 0; 1; 0", "2; 2; 0; 0; 0; 1; 0", "3; 3; 0; 0; 0; 1; 0"]

BAD_RACELINES = {
    "columns": (RL_HEADER + "\n".join([*RL_ROWS[:2], "2; 2; 0; 0; 0; 1", *RL_ROWS[3:]]), 6, "expected 7"),
    "comma": (RL_HEADER + "0, 0, 0, 0, 0, 1, 0\n", 4, "separator"),
    "non_numeric": (RL_HEADER + "\n".join([*RL_ROWS[:3], "3; 3; 0; north; 0; 1; 0"]), 7, "not a number"),
    "nan": (RL_HEADER + "\n".join([RL_ROWS[0], "1; 1; 0; 0; 0; nan; 0", *RL_ROWS[2:]]), 5, "not a finite"),
    "too_few": (RL_HEADER + "\n".join(RL_ROWS[:3]), 6, "only 3 point"),
    "s_decreasing": (
        RL_HEADER + "\n".join([*RL_ROWS[:2], "0.5; 2; 0; 0; 0; 1; 0", RL_ROWS[3]]),
        6,
        "must increase",
    ),
    "empty": ("", 1, "empty"),
}


@pytest.mark.parametrize("kind", BAD_RACELINES)
def test_malformed_raceline_raises(tmp_path: Path, kind: str):
    text, line, problem = BAD_RACELINES[kind]
    path = tmp_path / f"bad_{kind}.csv"
    path.write_text(text)
    with pytest.raises(TrackFileError) as info:
        read_raceline_csv(path, psi_zero="x")
    message = str(info.value)
    assert path.name in message and f"line {line}:" in message and problem in message, message


def test_raceline_write_rejects_bad_arrays(tmp_path: Path):
    line = _circle_raceline()
    with pytest.raises(ValueError, match="vx has"):
        write_raceline_csv(tmp_path / "r.csv", **{**line, "vx": line["vx"][:-1]})
    with pytest.raises(ValueError, match="NaN"):
        write_raceline_csv(tmp_path / "r.csv", **{**line, "kappa": np.full_like(line["kappa"], np.nan)})
    assert not list(tmp_path.iterdir())


# --- get_track -------------------------------------------------------------------------------------


def test_get_track_name_path_and_track(tmp_path: Path):
    by_name = get_track("hairpin")
    assert by_name is load_track("hairpin")  # cached
    path = tmp_path / "copy.csv"
    write_centerline_csv(path, by_name)
    for spec in (path, str(path)):
        track = get_track(spec)
        assert track.name == "copy"
        np.testing.assert_array_equal(track.points, by_name.points)
    circle = Track.circle()
    assert get_track(circle) is circle


def test_get_track_unknown_name_lists_the_builtins(tmp_path: Path):
    with pytest.raises(UnknownTrackError) as info:
        get_track("monaco")
    assert isinstance(info.value, ValueError)
    assert all(name in str(info.value) for name in BUILTIN)
    assert "generated-<seed>" in str(info.value)
    with pytest.raises(UnknownTrackError, match="sweeper"):
        load_track("monaco")
    with pytest.raises(FileNotFoundError):
        get_track(str(tmp_path / "missing.csv"))
    with pytest.raises(TypeError):
        get_track(42)


def test_get_track_reads_generated_seed_names():
    track = get_track("generated-7")
    assert track.name == "generated-7"
    np.testing.assert_array_equal(track.points, generate_track(7).points)
    assert get_track("generated-7") is track  # cached, as the built-ins are
    assert generated_seed("generated-7") == 7 and generated_seed("generated-0") == 0
    tight = get_track("generated-tight-7")
    assert tight.name == "generated-tight-7" and generated_seed("generated-tight-7") == 7
    np.testing.assert_array_equal(tight.points, generate_track(7, **REAL_LIKE).points)
    assert tight.length != track.length
    for spec in ("generated-", "generated-x", "generated--1", "generated-7.csv", "generated-tight-", "hairpin", 7):
        assert generated_seed(spec) is None, spec
    for spec in ("generated-", "generated-x", "generated--1", "Generated-7"):
        with pytest.raises(UnknownTrackError, match="generated-<seed>"):
            get_track(spec)


def test_an_existing_file_named_like_a_generated_track_is_read_as_a_file(tmp_path: Path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    write_centerline_csv(tmp_path / "generated-7", Track.circle(9.0))
    assert generated_seed("generated-7") is None
    track = get_track("generated-7")
    assert track.name == "generated-7" and track.length == pytest.approx(2 * math.pi * 9.0, rel=1e-3)
