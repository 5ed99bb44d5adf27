"""Renderer: frame shape, cars and overlays where they belong, background off the track, determinism,
no pygame for rgb_array, the human window under SDL's dummy video driver, and the race lines on the envs'
frames."""

import subprocess
import sys

import numpy as np
import pytest

from f1race_env.racelines import centerline
from f1race_env.render import (
    BACKGROUND,
    INACTIVE,
    LINE_COLORS,
    TRACK_SURFACE,
    HumanWindow,
    PolygonOverlay,
    Renderer,
    TrajectoryOverlay,
    car_color,
)
from f1race_env.sim import states_on_path
from f1race_env.track import Track


@pytest.fixture(scope="module")
def track():
    return Track.circle(20.0, 2.2)


@pytest.fixture(scope="module")
def renderer(track):
    return Renderer(track, width=640, height=480)


def _pixel(frame, renderer, xy):
    col, row = np.round(renderer.world_to_pixel(np.asarray(xy, dtype=np.float64))).astype(int)
    return tuple(int(v) for v in frame[row, col])


def _states(track, s, d=0.0):
    return states_on_path(track, np.asarray(s, dtype=np.float64), d)


def test_shape_dtype_and_world_to_pixel(track, renderer):
    frame = renderer.render(_states(track, [0.0, 10.0]))
    assert frame.shape == (480, 640, 3) and frame.dtype == np.uint8
    # the track (radius 21.1 + margin 3) is centred and fits the shorter side
    centre = renderer.world_to_pixel(np.zeros(2))
    np.testing.assert_allclose(centre, [320.0, 240.0])
    top = renderer.world_to_pixel(np.array([0.0, 24.1]))
    assert top[1] == pytest.approx(240.0 - 24.1 * renderer.scale) and 0.0 <= top[1] < 2.0
    right = renderer.world_to_pixel(np.array([1.0, 0.0]))
    assert right[0] > centre[0]  # world x to the right, world y up
    assert renderer.world_to_pixel(np.zeros((3, 5, 2))).shape == (3, 5, 2)


def test_cars_drawn_where_they_are(track, renderer):
    states = _states(track, [0.0, 15.0, 40.0, 70.0], [0.0, 0.4, -0.4, 0.0])
    active = np.array([True, True, False, True])
    frame = renderer.render(states, active)
    for i, st in enumerate(states):
        want = car_color(i) if active[i] else INACTIVE
        assert _pixel(frame, renderer, st[:2]) == want, i
    # distinct colours per index
    assert len({car_color(i) for i in range(8)}) == 8
    # off the track: background; on the track away from cars: asphalt
    assert _pixel(frame, renderer, [0.0, 0.0]) == BACKGROUND
    assert _pixel(frame, renderer, [23.0, 0.0]) == BACKGROUND
    assert _pixel(frame, renderer, track.position(100.0)) == TRACK_SURFACE


def test_heading_mark_points_forward(track, renderer):
    state = _states(track, [30.0])
    frame = renderer.render(state)
    fwd = np.array([np.cos(state[0, 4]), np.sin(state[0, 4])])
    half = 0.5 * renderer.vehicle.length * renderer.car_scale
    near_nose = _pixel(frame, renderer, state[0, :2] + 0.6 * half * fwd)
    near_tail = _pixel(frame, renderer, state[0, :2] - 0.5 * half * fwd)
    assert near_tail == car_color(0)
    assert near_nose != car_color(0) and min(near_nose) > 200  # the light nose triangle


def test_overlays_show_up(track, renderer):
    states = _states(track, [0.0])
    plain = renderer.render(states)
    line = np.array([[-10.0, -5.0], [10.0, -5.0]])  # across the empty infield
    blue = (1, 2, 250)
    frame = renderer.render(states, overlays=[TrajectoryOverlay(line, blue, width_px=3)])
    assert _pixel(plain, renderer, [0.0, -5.0]) == BACKGROUND
    assert _pixel(frame, renderer, [0.0, -5.0]) == blue
    # (N, T, 2) with one colour per trajectory
    two = np.stack([line, line + [0.0, 6.0]])
    frame = renderer.render(states, overlays=[TrajectoryOverlay(two, [blue, (250, 2, 1)])])
    assert _pixel(frame, renderer, [0.0, 1.0]) == (250, 2, 1)
    # regions: one semi-transparent union; an overlap is not darker than a single cover
    sq = np.array([[-4.0, -4.0], [4.0, -4.0], [4.0, 4.0], [-4.0, 4.0]])
    overlay = PolygonOverlay([sq, sq + 2.0], color=(255, 255, 255), alpha=0.5)
    frame = renderer.render(states, overlays=[overlay])
    blended = tuple(int(round(0.5 * b + 0.5 * 255)) for b in BACKGROUND)
    for xy in ([-3.0, -3.0], [1.0, 1.0], [5.0, 5.0]):
        assert np.abs(np.subtract(_pixel(frame, renderer, xy), blended)).max() <= 1, xy
    assert _pixel(frame, renderer, [-5.0, 5.0]) == BACKGROUND

    class Marker:  # any object with draw(canvas) is an overlay
        def draw(self, canvas):
            canvas.circle([0.0, 8.0], 1.0, (0, 255, 0))
            canvas.polygon([[-9.0, 9.0], [-7.0, 9.0], [-8.0, 11.0]], (255, 0, 255), outline=(255, 255, 255))
            canvas.text([-10.0, -10.0], "hello")

    # unbounded (non-finite) regions and points are skipped, not an error
    inf_box = sq.copy()
    inf_box[0, 0] = np.inf
    skipped = [PolygonOverlay([inf_box]), TrajectoryOverlay(np.full((5, 2), np.nan))]
    same = renderer.render(states, overlays=skipped)
    np.testing.assert_array_equal(same, plain)

    frame = renderer.render(states, overlays=[Marker()])
    assert _pixel(frame, renderer, [0.0, 8.0]) == (0, 255, 0)
    assert _pixel(frame, renderer, [-8.0, 9.8]) == (255, 0, 255)


def test_frame_changes_when_a_car_moves_and_is_deterministic(track, renderer):
    a = renderer.render(_states(track, [0.0, 20.0]), labels=["1", "2"])
    b = renderer.render(_states(track, [0.0, 22.0]), labels=["1", "2"])
    assert not np.array_equal(a, b)
    np.testing.assert_array_equal(a, renderer.render(_states(track, [0.0, 20.0]), labels=["1", "2"]))
    twin = Renderer(track, width=640, height=480)
    np.testing.assert_array_equal(a, twin.render(_states(track, [0.0, 20.0]), labels=["1", "2"]))
    # the returned frame is the caller's to keep: writing into it does not touch the cached background
    a[:] = 0
    assert renderer.render(_states(track, [0.0, 20.0]), labels=["1", "2"]).any()


def test_labels_and_lines(track):
    lines = [centerline(track)]
    r = Renderer(track, lines=lines, width=400, height=400)
    states = _states(track, [5.0])
    with_label = r.render(states, labels=["car 0"])
    assert not np.array_equal(with_label, r.render(states))
    assert _pixel(r.render(states), r, track.position(60.0)) != TRACK_SURFACE  # the centre line
    # a mapping of lines (as standard_lines returns) works the same as a sequence
    as_dict = Renderer(track, lines={"center": lines[0]}, width=400, height=400)
    np.testing.assert_array_equal(as_dict.render(states), r.render(states))
    with pytest.raises(ValueError, match="labels"):
        r.render(states, labels=["a", "b"])
    with pytest.raises(ValueError, match="shape"):
        r.render(np.zeros((2, 3)))


def test_camera_view_follows_the_cars(track):
    r = Renderer(track, width=320, height=240, view_m=8.0)
    assert r.scale == pytest.approx(30.0) and r.car_scale == 1.0  # 0.58 m = 17.4 px: no enlargement
    states = _states(track, [10.0, 12.0, 60.0], [0.3, -0.3, 0.0])
    frame = r.render(states[:2])  # centred on the mean of the cars
    mid = states[:2, :2].mean(axis=0)
    # the camera snaps to whole pixels
    np.testing.assert_allclose(r.world_to_pixel(mid), [160.0, 120.0], atol=0.5)
    for i in range(2):
        assert _pixel(frame, r, states[i, :2]) == car_color(i)
    # an explicit centre; the third car is outside this view
    frame = r.render(states, center=states[2, :2])
    assert _pixel(frame, r, states[2, :2]) == car_color(2)
    assert np.all(r.world_to_pixel(states[0, :2]) < 0) or np.any(r.world_to_pixel(states[0, :2]) > 320)
    # the static layers move with the camera: asphalt under the lane, background in the infield
    assert _pixel(frame, r, track.position(58.0)) == TRACK_SURFACE
    inward = states[2, :2] * (1.0 - 3.0 / np.linalg.norm(states[2, :2]))
    assert _pixel(frame, r, inward) == BACKGROUND
    # a camera beyond the edge of the drawn world still gives a full frame, background-filled
    far = r.render(states, center=np.array([100.0, 100.0]))
    assert far.shape == (240, 320, 3) and tuple(far[120, 160]) == BACKGROUND


def test_rgb_array_never_imports_pygame():
    code = (
        "import sys; import numpy as np\n"
        "from f1race_env.track import Track\n"
        "from f1race_env.render import Renderer\n"
        "r = Renderer(Track.circle(10.0, 2.0), width=64, height=64)\n"
        "assert r.render(np.zeros((1, 7))).shape == (64, 64, 3)\n"
        "assert 'pygame' not in sys.modules\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_human_window_dummy_driver(track, renderer, monkeypatch):
    pygame = pytest.importorskip("pygame", reason="pygame is not installed (pip install pygame)")
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    frame = renderer.render(_states(track, [0.0, 8.0]))
    window = HumanWindow("test")
    window.close()  # before any show: fine
    window.show(frame, fps=1000)
    shown = pygame.surfarray.array3d(pygame.display.get_surface()).swapaxes(0, 1)
    np.testing.assert_array_equal(shown, frame)
    window.show(frame[::2, ::2].copy(), fps=0)  # a new size reopens the window
    assert pygame.display.get_surface().get_size() == (320, 240)
    window.close()
    window.close()
    with pytest.raises(ValueError, match="uint8"):
        window.show(frame.astype(np.float32), fps=10)


def test_human_window_without_pygame(monkeypatch):
    monkeypatch.setitem(sys.modules, "pygame", None)  # makes `import pygame` fail
    with pytest.raises(ImportError, match="pip install pygame"):
        HumanWindow().show(np.zeros((8, 8, 3), dtype=np.uint8), fps=10)


# --- the envs' frames ----------------------------------------------------------------------------------


def _share_on_line(frame, renderer, line, color, n=80, tolerance=30):
    """Share of n points along `line` with a pixel of `color` (within `tolerance` per channel) next to them."""
    s = np.linspace(0.0, line.path.length, n, endpoint=False)
    cols_rows = np.round(renderer.world_to_pixel(line.path.position(s))).astype(int)
    hits = 0
    for col, row in cols_rows:
        patch = frame[max(row - 1, 0) : row + 2, max(col - 1, 0) : col + 2].reshape(-1, 3).astype(int)
        hits += int(np.abs(patch - np.asarray(color)).max(axis=1).min() <= tolerance)
    return hits / n


def test_parallel_env_frames_show_the_standard_race_lines():
    from f1race_env.parallel import RaceParallelEnv

    env = RaceParallelEnv(render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    renderer = env.renderer
    assert [line.name for line in renderer.lines] == ["center", "left", "right", "race"]
    bare = Renderer(env.track, width=renderer.width, height=renderer.height).render(env.sim.state, env.sim.active)
    for n, line in enumerate(renderer.lines):
        color = renderer.line_color(line, n)
        assert _share_on_line(frame, renderer, line, color) > 0.5, line.name
        assert _share_on_line(bare, renderer, line, color) < 0.05, line.name  # the track has no such colour
    assert _share_on_line(frame, renderer, renderer.lines[3], LINE_COLORS["race"]) > 0.5


def test_f1race_frames_show_the_opponents_lines():
    import gymnasium as gym

    env = gym.make("F1Race-v0", n_opponents=2, render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    unwrapped = env.unwrapped
    renderer = unwrapped.renderer
    for spec in unwrapped.opponent_specs:  # standard lines take their colour by name
        assert _share_on_line(frame, renderer, spec.line, renderer.line_color(spec.line, 0)) > 0.5, spec.line.name
    env.close()
