"""Scenario files: loading, validation messages, overrides and start/goal sampling."""

import numpy as np
import pymunk
import pytest

from envs.core import NavCore
from envs.geometry import polygon_area
from envs.scenario import (
    CircleObstacle,
    PolygonObstacle,
    available_scenarios,
    load_scenario,
    sample_starts_goals,
)

MINIMAL = """
name = "mine"
num_robots = 3
arena_size = [6.0, 5.0]
time_limit_s = 20.0

[[obstacles]]
type = "circle"
center = [3.0, 2.5]
radius = 0.4
"""


def test_builtin_scenarios():
    assert available_scenarios() == ["circle_crossing", "dense_4", "empty_8", "sparse_4"]
    sparse, dense, empty = (load_scenario(n) for n in ("sparse_4", "dense_4", "empty_8"))
    assert (sparse.num_robots, dense.num_robots, empty.num_robots) == (4, 4, 8)
    assert len(empty.obstacles) == 0 and len(dense.obstacles) > 2 * len(sparse.obstacles)
    assert sparse.arena_size == (10.0, 10.0) and sparse.goal_tolerance_m == 0.2
    assert any(isinstance(o, CircleObstacle) for o in sparse.obstacles)
    assert any(isinstance(o, PolygonObstacle) for o in sparse.obstacles)


def test_unknown_name_lists_available():
    with pytest.raises(ValueError, match="available: circle_crossing, dense_4, empty_8, sparse_4"):
        load_scenario("nope")


def test_user_file_by_path(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text(MINIMAL)
    scenario = load_scenario(path)
    assert scenario.name == "mine" and scenario.num_robots == 3
    assert scenario.goal_tolerance_m == 0.2 and scenario.sampling.mode == "random"
    assert load_scenario(str(path), num_robots=2).num_robots == 2
    core = NavCore(scenario)
    core.reset(np.random.default_rng(0))
    assert core.positions.shape == (3, 2)


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (("num_robots = 3", ""), "field 'num_robots': missing"),
        (("num_robots = 3", 'num_robots = "3"'), "'num_robots': expected an integer"),
        (("radius = 0.4", "radius = -0.4"), r"obstacles\[0\].'radius': must be > 0"),
        (("center = [3.0, 2.5]", "center = [5.9, 2.5]"), r"obstacles\[0\]: circle .* outside"),
        (("time_limit_s = 20.0", "time_limit = 20.0"), "unknown field"),
        (("time_limit_s = 20.0", 'time_limit_s = "long"'), "'time_limit_s': expected a finite"),
        (('type = "circle"', 'type = "star"'), r"obstacles\[0\].'type'"),
        (("arena_size = [6.0, 5.0]", "arena_size = [6.0]"), "'arena_size'"),
        (("radius = 0.4", "radius = 0.4\ncolour = 3"), r"unknown key\(s\) \['colour'\]"),
        (("radius = 0.4", "radius = 0.4\n[sampling]\nmode = 'grid'"), "'sampling.mode'"),
        (("radius = 0.4", "radius = 0.4\n[reward]\narrival_bonus = -1"), "reward.arrival_bonus"),
        (("num_robots = 3", "num_robots = 3 3"), "not valid TOML"),
    ],
)
def test_validation_errors_name_the_field(tmp_path, edit, match):
    path = tmp_path / "bad.toml"
    path.write_text(MINIMAL.replace(*edit))
    with pytest.raises(ValueError, match=match):
        load_scenario(path)


def test_polygon_validation():
    square_cw = [[1.0, 1.0], [1.0, 2.0], [2.0, 2.0], [2.0, 1.0]]
    s = load_scenario("empty_8", obstacles=[{"type": "polygon", "vertices": square_cw}])
    verts = np.array(s.obstacles[0].vertices)
    assert polygon_area(verts) == pytest.approx(1.0)  # stored counter-clockwise
    concave = [[1, 1], [3, 1], [2, 1.5], [3, 3], [1, 3]]
    with pytest.raises(ValueError, match="convex"):
        load_scenario("empty_8", obstacles=[{"type": "polygon", "vertices": concave}])
    with pytest.raises(ValueError, match="outside the arena"):
        load_scenario("empty_8", obstacles=[{"type": "box", "center": [9.8, 5], "size": [1, 1]}])
    with pytest.raises(ValueError, match="unknown field"):
        load_scenario("empty_8", colour="red")


@pytest.mark.parametrize("name", ["sparse_4", "dense_4", "empty_8"])
def test_random_sampling_respects_constraints(name):
    scenario = load_scenario(name)
    s, r = scenario.sampling, scenario.robot_radius
    geometry = scenario.geometry
    for seed in range(20):
        starts, headings, goals = sample_starts_goals(scenario, np.random.default_rng(seed))
        for pts, sep in ((starts, s.min_start_separation), (goals, s.min_goal_separation)):
            d = np.linalg.norm(pts[:, None] - pts[None], axis=-1) + np.eye(len(pts)) * 1e9
            assert d.min() >= sep
            assert np.all(geometry.signed_distance(pts) >= r + s.obstacle_clearance)
            assert np.all(pts >= r + s.wall_clearance) and np.all(pts <= 10 - r - s.wall_clearance)
        assert np.all(np.linalg.norm(goals - starts, axis=1) >= s.min_start_goal_distance)
        assert np.all((headings >= -np.pi) & (headings <= np.pi))


def test_sampling_is_reproducible_and_fails_clearly():
    scenario = load_scenario("dense_4")
    a = sample_starts_goals(scenario, np.random.default_rng(7))
    b = sample_starts_goals(scenario, np.random.default_rng(7))
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    crowded = load_scenario("empty_8", num_robots=200, sampling={"max_tries": 500})
    with pytest.raises(RuntimeError, match="could not place the start of robot"):
        sample_starts_goals(crowded, np.random.default_rng(0))


def test_circle_crossing_layout():
    scenario = load_scenario("circle_crossing", num_robots=6, sampling={"radius": 3.5})
    starts, headings, goals = sample_starts_goals(scenario, np.random.default_rng(0))
    center = np.array([5.0, 5.0])
    np.testing.assert_allclose(np.linalg.norm(starts - center, axis=1), 3.5)
    np.testing.assert_allclose(goals, 2 * center - starts)
    to_goal = goals - starts
    np.testing.assert_allclose(headings, np.arctan2(to_goal[:, 1], to_goal[:, 0]))
    with pytest.raises(RuntimeError, match=r"enlarge sampling\.radius"):
        sample_starts_goals(
            load_scenario("circle_crossing", num_robots=60), np.random.default_rng(0)
        )


def test_signed_distance_matches_pymunk_point_queries():
    scenario = load_scenario("dense_4")
    space = pymunk.Space()
    for o in scenario.obstacles:
        if isinstance(o, CircleObstacle):
            space.add(pymunk.Circle(space.static_body, o.radius, o.center))
        else:
            space.add(pymunk.Poly(space.static_body, list(o.vertices)))
    points = np.random.default_rng(0).uniform(0, 10, (400, 2))
    ours = scenario.geometry.signed_distance(points)
    for p, d in zip(points, ours, strict=True):
        q = space.point_query_nearest(tuple(p), 20.0, pymunk.ShapeFilter())
        assert abs(q.distance - d) < 1e-9
