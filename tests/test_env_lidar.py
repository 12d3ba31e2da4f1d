"""Lidar ray casting against pymunk's own segment queries (envs.oracle), noise and max-range
behaviour."""

import numpy as np
import pymunk
import pytest

from envs.core import NavCore
from envs.lidar import beam_angles, beam_directions, cast_rays
from envs.oracle import pymunk_space
from envs.scenario import load_scenario


def _random_scene(seed: int) -> NavCore:
    rng = np.random.default_rng(seed)
    obstacles = []
    for _ in range(rng.integers(2, 7)):
        c = rng.uniform(1.5, 8.5, 2)
        if rng.random() < 0.5:
            obstacles.append(
                {"type": "circle", "center": c.tolist(), "radius": rng.uniform(0.2, 0.8)}
            )
        else:
            obstacles.append(
                {
                    "type": "box",
                    "center": c.tolist(),
                    "size": rng.uniform(0.2, 1.5, 2).tolist(),
                    "angle": float(rng.uniform(-np.pi, np.pi)),
                }
            )
    obstacles.append({"type": "polygon", "vertices": [[0.5, 0.5], [1.2, 0.6], [0.9, 1.3]]})
    scenario = load_scenario(
        "sparse_4",
        num_robots=int(rng.integers(2, 7)),
        obstacles=obstacles,
        sampling={"min_start_goal_distance": 1.0, "obstacle_clearance": 0.05},
    )
    core = NavCore(scenario)
    core.reset(rng)
    return core


@pytest.mark.parametrize("seed", range(6))
def test_lidar_matches_pymunk_segment_query(seed):
    core = _random_scene(seed)
    space = pymunk_space(core)
    angles = core.beam_angles
    for i, (p, th) in enumerate(zip(core.positions, core.headings, strict=True)):
        flt = pymunk.ShapeFilter(group=i + 1)
        expected = np.empty(len(angles))
        for k, a in enumerate(angles):
            end = p + core.max_range * np.array([np.cos(th + a), np.sin(th + a)])
            hit = space.segment_query_first(tuple(p), tuple(end), 0.0, flt)
            expected[k] = core.max_range if hit is None else hit.alpha * core.max_range
        np.testing.assert_allclose(core.last_scan_ranges[i], expected, atol=1e-6, rtol=0)
    # Return points lie at the measured range along each beam.
    d = np.linalg.norm(core.last_scan_points - core.positions[:, None], axis=-1)
    np.testing.assert_allclose(d, core.last_scan_ranges, atol=1e-9)


def test_beam_layout_and_known_ranges():
    angles = beam_angles(360)
    assert angles[0] == 0.0 and np.isclose(angles[90], np.pi / 2)
    # Robot at (5, 5) facing east in a 10 m square: wall 5 m ahead is beyond range; a disc of
    # radius 0.5 centred 2 m ahead gives 1.5 m; a segment 1 m to the left gives 1 m at beam 90.
    heading = np.array([0.0])
    ranges = cast_rays(
        np.array([[5.0, 5.0]]),
        heading,
        beam_directions(heading, angles),
        4.0,
        np.array([[7.0, 5.0]]),
        np.array([0.5]),
        np.array([[3.0, 6.0]]),
        np.array([[7.0, 6.0]]),
    )
    assert ranges[0, 0] == pytest.approx(1.5, abs=1e-12)
    assert ranges[0, 90] == pytest.approx(1.0, abs=1e-12)
    assert ranges[0, 180] == 4.0  # no return reads exactly max range
    assert ranges.max() == 4.0


def test_lidar_noise_only_on_returns_and_clipped():
    core = NavCore("empty_8", lidar_noise_std=0.05)
    core.reset(np.random.default_rng(3))
    clean = NavCore("empty_8")
    clean.reset(np.random.default_rng(3))
    noisy, exact = core.last_scan_ranges, clean.last_scan_ranges
    assert np.all((noisy >= 0) & (noisy <= core.max_range))
    miss = exact == core.max_range
    assert np.all(noisy[miss] == core.max_range)
    diff = (noisy - exact)[~miss & (exact < core.max_range - 0.3)]
    assert 0.03 < diff.std() < 0.07


@pytest.mark.parametrize("name", ["dense_4", "circle_crossing"])
def test_lidar_matches_pymunk_while_driving(name):
    core = NavCore(name)
    rng = np.random.default_rng(11)
    core.reset(rng)
    for _ in range(15):
        core.step(np.stack([np.full(core.num_robots, 0.8), rng.uniform(-1, 1, core.num_robots)], 1))
    space = pymunk_space(core)
    for i in np.flatnonzero(core.clearances() > 0):
        p, th = core.positions[i], core.headings[i]
        flt = pymunk.ShapeFilter(group=int(i) + 1)
        for k in range(0, core.num_beams, 7):
            a = th + core.beam_angles[k]
            end = p + core.max_range * np.array([np.cos(a), np.sin(a)])
            hit = space.segment_query_first(tuple(p), tuple(end), 0.0, flt)
            expected = core.max_range if hit is None else hit.alpha * core.max_range
            assert abs(core.last_scan_ranges[i, k] - expected) < 1e-6
