"""Costmap rasterisation (the cell formula of docs/conventions.md) and ego-motion compensated
stacking."""

import math

import numpy as np

from cbfqp.grid import GridSpec
from cbfqp.observation import rasterize
from envs.core import NavCore
from envs.costmap import world_to_robot
from envs.scenario import load_scenario

GRID = GridSpec(64, 64, 0.1)


def test_cell_formula_matches_spec():
    # Cell centres map back to their own cell; row 0 front-most, column 0 left-most.
    h = w = 64
    res = 0.1
    ii, jj = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    x = (h / 2 - ii - 0.5) * res
    y = (w / 2 - jj - 0.5) * res
    i, j, inside = GRID.point_to_cell(x, y)
    assert inside.all() and np.array_equal(i, ii) and np.array_equal(j, jj)
    i, j, inside = GRID.point_to_cell(np.array([3.15, -3.15, 3.3]), np.array([3.15, -3.15, 0.0]))
    assert (i[0], j[0]) == (0, 0) and (i[1], j[1]) == (63, 63) and not inside[2]


def test_rasterize_only_valid_points():
    pts = np.array([[[1.05, 0.25], [-0.55, -1.05], [1.0, 1.0]]])
    grid = rasterize(pts, np.array([[True, True, False]]))
    assert grid.shape == (1, 64, 64) and grid.dtype == np.float32
    assert grid.sum() == 2
    assert grid[0, math.floor(32 - 10.5), math.floor(32 - 2.5)] == 1  # row 21, column 29
    assert grid[0, math.floor(32 + 5.5), math.floor(32 + 10.5)] == 1  # row 37, column 42


def _wall_ahead_core() -> NavCore:
    # One robot at (5, 5) facing east (+x); a wall (box face) at x = 6.0, i.e. 1.0 m ahead.
    scenario = load_scenario(
        "empty_8",
        num_robots=1,
        obstacles=[{"type": "box", "center": [6.5, 5.0], "size": [1.0, 6.0]}],
        sampling={"min_start_goal_distance": 0.5, "obstacle_clearance": 0.0},
    )
    core = NavCore(scenario)
    core.reset(
        np.random.default_rng(0),
        starts=np.array([[5.0, 5.0]]),
        headings=np.array([0.0]),
        goals=np.array([[2.0, 2.0]]),
    )
    return core


def test_wall_one_metre_ahead_lands_in_row_22():
    core = _wall_ahead_core()
    obs = core.observe()
    assert core.last_scan_ranges[0, 0] == 1.0
    frame = obs["costmap"][0, -1]
    # Straight-ahead beam: x = 1.0, y = 0 -> i = floor(32 - 10) = 22, j = floor(32 - 0) = 32.
    assert frame[22, 32] == 1
    # Rows in front of the wall are empty; the wall face fills row 22 wherever beams are denser
    # than the cells (|y| <= 1.5 m: columns 17..46).
    assert frame[:22].sum() == 0
    assert frame[22, 17:47].all()
    # Nothing behind the robot within 4 m but the arena walls are 5 m away: empty rear half.
    assert frame[32:].sum() == 0
    # All K frames equal the first scan after reset.
    assert np.array_equal(obs["costmap"][0, 0], frame)
    assert np.array_equal(obs["scan"][0, 0], obs["scan"][0, -1])


def test_ego_motion_compensation_keeps_static_obstacle_cells():
    scenario = load_scenario(
        "empty_8",
        num_robots=1,
        obstacles=[
            {"type": "circle", "center": [6.3, 6.2], "radius": 0.4},
            {"type": "box", "center": [4.0, 7.0], "size": [1.0, 0.6], "angle": 0.3},
        ],
        sampling={"min_start_goal_distance": 0.5, "obstacle_clearance": 0.0},
    )
    core = NavCore(scenario)
    core.reset(
        np.random.default_rng(0),
        starts=np.array([[4.5, 4.5]]),
        headings=np.array([0.2]),
        goals=np.array([[1.0, 1.0]]),
    )
    for v, w in [(0.8, 0.0), (0.5, 1.0), (0.6, -1.2)]:
        core.step(np.array([[v, w]]))
    obs = core.observe()
    # Every past scan's world points, re-projected into the current frame, fall on the cells of
    # the same static obstacles: compare each frame to a rasterisation of the true surface.
    stack = obs["costmap"][0]
    assert stack.shape == (4, 64, 64)
    for k, (x, y, _) in enumerate(core._stack.frames):
        local = world_to_robot(np.stack([x, y], axis=-1)[None], core.positions, core.headings)[0]
        i, j, inside = GRID.point_to_cell(local[:, 0], local[:, 1])
        assert inside.sum() > 20
        assert stack[k][i[inside], j[inside]].all()
        # Each occupied cell's centre, taken back to the world, is within a cell of an
        # obstacle or wall surface.
        occ_i, occ_j = np.nonzero(stack[k])
        cx = (32 - occ_i - 0.5) * 0.1
        cy = (32 - occ_j - 0.5) * 0.1
        c, s = np.cos(core.headings[0]), np.sin(core.headings[0])
        world = core.positions[0] + np.stack([c * cx - s * cy, s * cx + c * cy], axis=-1)
        surface = np.minimum(
            np.abs(scenario.geometry.signed_distance(world)),
            np.abs(
                np.min(
                    np.stack([world[:, 0], 10 - world[:, 0], world[:, 1], 10 - world[:, 1]]), axis=0
                )
            ),
        )
        assert surface.max() <= 0.1 * math.sqrt(2) / 2 + 1e-9
    # The robot turned and moved, so the raw (uncompensated) scans differ.
    assert not np.array_equal(obs["scan"][0, 0], obs["scan"][0, -1])
    # Occupied cells of the oldest and newest frame overlap strongly.
    overlap = (stack[0] * stack[-1]).sum() / max(stack[-1].sum(), 1)
    assert overlap > 0.6


def test_turn_in_place_by_whole_beams_keeps_every_cell():
    # Turning by 5 beam spacings a step makes every beam retrace a world direction of the
    # previous scan, so after compensation the K frames are identical (up to rounding at
    # cell borders).
    scenario = load_scenario("sparse_4", num_robots=1, sampling={"min_start_goal_distance": 0.5})
    core = NavCore(scenario)
    core.reset(
        np.random.default_rng(0),
        starts=np.array([[5.0, 5.0]]),
        headings=np.array([0.1]),
        goals=np.array([[1.0, 1.0]]),
    )
    w = 5 * (2 * np.pi / 360) / 0.1
    for _ in range(3):
        core.step(np.array([[0.0, w]]))
    stack = core.observe()["costmap"][0]
    assert stack[-1].sum() > 50
    for k in range(3):
        assert np.abs(stack[k] - stack[-1]).sum() <= 4
