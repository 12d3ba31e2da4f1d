"""Rendering: frames, videos and trajectory plots (envs.render), on a stand-in core."""

from __future__ import annotations

from types import SimpleNamespace

import imageio.v3 as iio
import numpy as np
import pytest

from envs.render import MARGIN_M, plot_core, render_frame, robot_colour, save_episode
from envs.scenario import CircleObstacle, PolygonObstacle

PPM = 50.0


MAX_RANGE = 4.0


def fake_core(num_steps: int = 3, ranges: np.ndarray | None = None) -> SimpleNamespace:
    """The state attributes of a NavCore that the renderer reads: 2 robots, 2 obstacles, 36
    lidar beams of range :data:`MAX_RANGE` (default: beam 0 returns at 1 m, every other misses)."""
    start = np.array([[2.0, 3.0], [7.0, 7.0]])
    history = start[None] + 0.1 * np.arange(num_steps + 1)[:, None, None]
    positions = history[-1]
    beams = np.linspace(0.0, 2.0 * np.pi, 36, endpoint=False)
    if ranges is None:
        ranges = np.full((2, 36), MAX_RANGE)
        ranges[:, 0] = 1.0
    points = positions[:, None] + ranges[..., None] * np.stack([np.cos(beams), np.sin(beams)], -1)
    scenario = SimpleNamespace(
        arena_size=(10.0, 10.0),
        obstacles=(
            CircleObstacle((5.0, 5.0), 0.5),
            PolygonObstacle(((1.0, 8.0), (2.0, 8.0), (2.0, 9.0), (1.0, 9.0))),
        ),
    )
    return SimpleNamespace(
        scenario=scenario,
        obstacles=scenario.obstacles,
        positions=positions,
        headings=np.array([0.0, np.pi / 2]),
        goals=np.array([[8.0, 2.0], [2.0, 2.0]]),
        radius=0.2,
        arrived=np.array([False, False]),
        collided=np.array([False, True]),
        last_scan_points=points,
        last_scan_ranges=ranges,
        max_range=MAX_RANGE,
        position_history=history,
    )


def pixel(frame: np.ndarray, x: float, y: float) -> tuple[int, ...]:
    """Colour of the frame at world point (x, y) m (arena height 10 m)."""
    col = int((x + MARGIN_M) * PPM)
    row = int((10.0 + MARGIN_M - y) * PPM)
    return tuple(int(c) for c in frame[row, col])


def test_frame_shape_dtype_and_robot_pixels():
    core = fake_core()
    frame = render_frame(core, pixels_per_metre=PPM)
    side = 2 * int(np.ceil((10.0 + 2 * MARGIN_M) * PPM / 2))
    assert frame.shape == (side, side, 3)
    assert frame.dtype == np.uint8
    x, y = core.positions[0]
    # 0.1 m north of robot 0's centre: its disc (its heading line points east).
    assert pixel(frame, x, y + 0.1) == robot_colour(0)
    # Obstacle interior is grey, free arena is not a robot colour.
    assert pixel(frame, 5.0, 5.0) == (110, 110, 110)
    assert pixel(frame, 9.0, 5.0) not in {robot_colour(0), robot_colour(1)}


def test_lidar_rays_are_drawn():
    core = fake_core()
    plain = render_frame(core, show_lidar=False, show_trajectories=False)
    rays = render_frame(core, show_lidar=True, show_trajectories=False)
    x, y = core.positions[0]
    assert pixel(plain, x + 0.6, y) != pixel(rays, x + 0.6, y)  # beam 0 goes east
    assert _hit_dot(rays, x + 1.0, y)  # its return dot
    assert not _hit_dot(rays, x + 0.6, y)  # the ray itself is drawn lighter
    assert not _hit_dot(rays, x, y + MAX_RANGE)  # beam 9 (north) misses: no dot at its end


def _hit_dot(frame: np.ndarray, x: float, y: float) -> bool:
    """A return dot (the renderer's lidar-hit red, not the lighter ray colour) at (x, y) m."""
    return pixel(frame, x, y) == (220, 30, 30)


def test_every_beam_hitting_draws_every_return_dot():
    ranges = np.linspace(1.0, 3.5, 36)[None].repeat(2, axis=0)  # all below max range
    core = fake_core(ranges=ranges)
    frame = render_frame(core, show_lidar=True, show_trajectories=False, pixels_per_metre=PPM)
    x, y = core.positions[0]
    for beam in (0, 9, 35):  # the longest real return (beam 35, 3.5 m) included
        px, py = core.last_scan_points[0, beam]
        assert _hit_dot(frame, px, py), beam
    assert not _hit_dot(frame, x + MAX_RANGE, y)  # nothing drawn at the sensor's range


@pytest.mark.parametrize("suffix", [".gif", ".mp4"])
def test_save_episode_roundtrip(tmp_path, suffix):
    frames = [render_frame(fake_core(num_steps=k), pixels_per_metre=20) for k in range(4)]
    path = save_episode(frames, tmp_path / f"episode{suffix}", fps=10)
    assert path.exists()
    back = iio.imread(path, index=None)
    assert back.shape[0] == 4
    assert back.shape[1:3] == frames[0].shape[:2]
    assert list(tmp_path.iterdir()) == [path]  # no temporary left behind


def test_save_episode_rejects_unknown_suffix(tmp_path):
    with pytest.raises(ValueError, match="suffix"):
        save_episode([np.zeros((4, 4, 3), np.uint8)], tmp_path / "x.avi")


def test_plot_trajectories_written(tmp_path):
    path = plot_core(fake_core(num_steps=20), tmp_path / "traj.png", title="test")
    image = iio.imread(path)
    assert image.ndim == 3 and image.shape[0] > 100


@pytest.mark.parametrize("beams", [5, 36])
def test_every_ray_drawn_with_odd_and_even_beam_counts(beams):
    """One polyline per robot draws every ray (an odd count pairs the last beam with itself)."""
    angles = np.linspace(0.0, 2.0 * np.pi, beams, endpoint=False)
    core = fake_core()
    core.last_scan_ranges = np.full((2, beams), 2.0)
    core.last_scan_points = core.positions[:, None] + 2.0 * np.stack(
        [np.cos(angles), np.sin(angles)], -1
    )
    frame = render_frame(core, show_lidar=True, show_trajectories=False, pixels_per_metre=PPM)
    x, y = core.positions[0]
    for a in angles:
        # Halfway out the ray colour lies on the pixel of the exact point or a neighbour.
        col, row = (
            int((x + 1.2 * np.cos(a) + MARGIN_M) * PPM),
            int((10.0 + MARGIN_M - y - 1.2 * np.sin(a)) * PPM),
        )
        around = frame[row - 1 : row + 2, col - 1 : col + 2].reshape(-1, 3).tolist()
        assert [255, 190, 190] in around, a
        assert _hit_dot(frame, x + 2.0 * np.cos(a), y + 2.0 * np.sin(a)), a


def test_lidar_styles():
    """``outline`` draws the closed line through the beam ends (not the rays), with the same
    return dots; ``auto`` draws rays for a small frame; an unknown style is a ValueError."""
    angles = np.linspace(0.0, 2.0 * np.pi, 36, endpoint=False)
    core = fake_core()
    core.last_scan_ranges = np.full((2, 36), 2.0)
    core.last_scan_points = core.positions[:, None] + 2.0 * np.stack(
        [np.cos(angles), np.sin(angles)], -1
    )
    kwargs = dict(show_lidar=True, show_trajectories=False, pixels_per_metre=PPM)
    rays = render_frame(core, lidar_style="rays", **kwargs)
    outline = render_frame(core, lidar_style="outline", **kwargs)
    assert np.array_equal(render_frame(core, **kwargs), rays)
    x, y = core.positions[0]
    halfway = pixel(outline, x + 1.0, y)
    assert halfway != (255, 190, 190) and pixel(rays, x + 1.0, y) == (255, 190, 190)
    for a in angles:
        assert _hit_dot(outline, x + 2.0 * np.cos(a), y + 2.0 * np.sin(a)), a
    between = angles[0] + np.pi / 36  # the outline between the ends of beams 0 and 1
    col = int((x + 1.99 * np.cos(between) + MARGIN_M) * PPM)
    row = int((10.0 + MARGIN_M - y - 1.99 * np.sin(between)) * PPM)
    assert [255, 190, 190] in outline[row - 2 : row + 3, col - 2 : col + 3].reshape(-1, 3).tolist()
    with pytest.raises(ValueError, match="lidar_style"):
        render_frame(core, lidar_style="dots", **kwargs)


def test_swarm_frame_with_lidar():
    """A 256-robot frame of the simulator: the usual size, rays and return dots drawn."""
    from envs.core import NavCore

    core = NavCore("swarm_256")
    core.reset(np.random.default_rng(0))
    ppm = 10.0
    frame = render_frame(core, show_lidar=True, pixels_per_metre=ppm)
    width, height = core.scenario.arena_size
    assert frame.shape == (
        2 * int(np.ceil((height + 2 * MARGIN_M) * ppm / 2)),
        2 * int(np.ceil((width + 2 * MARGIN_M) * ppm / 2)),
        3,
    )
    colours = {tuple(c) for c in frame.reshape(-1, 3)[::7].tolist()}
    assert {(255, 190, 190), (220, 30, 30)} <= colours
    assert np.array_equal(
        render_frame(core, pixels_per_metre=ppm), render_frame(core, pixels_per_metre=ppm)
    )
