"""Scenario files: loading, validation messages, overrides and start/goal sampling."""

import time

import numpy as np
import pymunk
import pytest

from envs.core import NavCore
from envs.geometry import polygon_area
from envs.sampling import sample_episode, sample_starts_goals
from envs.scenario import (
    CircleObstacle,
    PolygonObstacle,
    available_scenarios,
    load_scenario,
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


BUILTIN = [
    "bottleneck_8",
    "circle_crossing",
    "circle_crossing_16",
    "corridor_swap_4",
    "dense_4",
    "doorway_4",
    "empty_8",
    "sparse_4",
    "swarm_1024",
    "swarm_256",
    "swarm_64",
    "train_4",
    "train_4_clutter",
    "train_4_lab_reward",
    "train_4_passages",
    "train_8",
]

FIXED = """
name = "fixed3"
num_robots = 3
arena_size = [6.0, 5.0]
time_limit_s = 20.0

[[obstacles]]
type = "circle"
center = [3.0, 2.5]
radius = 0.4

[sampling]
mode = "fixed"
starts = [[1.0, 1.0], [1.0, 4.0], [5.0, 1.0]]
goals = [[5.0, 4.0], [5.0, 2.0], [1.0, 2.5]]
headings = [0.5, -1.0, 3.0]
"""


def test_builtin_scenarios():
    assert available_scenarios() == BUILTIN
    sparse, dense, empty = (load_scenario(n) for n in ("sparse_4", "dense_4", "empty_8"))
    assert (sparse.num_robots, dense.num_robots, empty.num_robots) == (4, 4, 8)
    assert len(empty.obstacles) == 0 and len(dense.obstacles) > 2 * len(sparse.obstacles)
    assert sparse.arena_size == (10.0, 10.0) and sparse.goal_tolerance_m == 0.2
    assert any(isinstance(o, CircleObstacle) for o in sparse.obstacles)
    assert any(isinstance(o, PolygonObstacle) for o in sparse.obstacles)


@pytest.mark.parametrize("name", ["swarm_64", "swarm_256", "swarm_1024"])
def test_swarm_scenarios_keep_the_density_of_empty_8(name):
    """The swarms: empty_8's arena area per robot, random starts and goals placed as in
    empty_8 and a few random obstacles, reset fast."""
    empty, swarm = load_scenario("empty_8"), load_scenario(name)
    per_robot = np.prod(swarm.arena_size) / swarm.num_robots
    assert per_robot == pytest.approx(np.prod(empty.arena_size) / empty.num_robots, rel=1e-3)
    assert swarm.sampling == empty.sampling
    assert swarm.random_obstacles is not None and swarm.random_obstacles.count[0] >= 2
    diagonal = float(np.hypot(*swarm.arena_size))
    assert swarm.time_limit_s == pytest.approx(3.0 * diagonal, rel=0.01)  # 3 diagonals at 1 m/s
    core = NavCore(swarm)
    rng = np.random.default_rng(0)
    core.reset(rng)  # imports and caches
    start = time.perf_counter()
    core.reset(rng)
    # about 0.03 s for 256 robots (2 s before the first batch checks), 0.2 s for 1024
    assert time.perf_counter() - start < 5.0
    low, high = swarm.random_obstacles.count
    assert low <= len(core.obstacles) <= high
    assert (low + high) / 2 / np.prod(swarm.arena_size) == pytest.approx(0.5 / 100, rel=1e-3)
    r, s = swarm.robot_radius, swarm.sampling
    for points, separation in ((core.positions, s.min_start_separation),
                               (core.goals, s.min_goal_separation)):  # fmt: skip
        gaps = np.linalg.norm(points[:, None] - points[None], axis=-1)
        np.fill_diagonal(gaps, np.inf)
        assert gaps.min() >= separation
        assert core.geometry.signed_distance(points).min() >= r + s.obstacle_clearance
    assert np.linalg.norm(core.goals - core.positions, axis=1).min() >= s.min_start_goal_distance


@pytest.mark.parametrize(
    ("name", "seed", "sums"),
    [
        ("empty_8", 0, (83.02949601262992, 95.65661702087786, 5.049161760449493)),
        ("dense_4", 3, (30.089606721097397, 50.60229303931507, -0.08077680747313298)),
        ("train_8", 1, (74.8699374885301, 87.44874019672262, -8.069701133452458)),
    ],
)
def test_a_seed_keeps_its_layout(name, seed, sums):
    """Sums of the starts, goals and headings that the sampler drew before its candidate
    checks were split (first 16 candidates of a batch, then the rest): the same layouts."""
    layout = sample_episode(load_scenario(name), np.random.default_rng(seed))
    assert (layout.starts.sum(), layout.goals.sum(), layout.headings.sum()) == sums


def test_unknown_name_lists_available():
    with pytest.raises(ValueError, match="available: " + ", ".join(BUILTIN)):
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


@pytest.mark.parametrize(
    ("name", "start0", "heading_last", "goal_last"),
    [
        ("sparse_4", [1.270843, 2.631295], 2.97077, [0.600798, 3.065524]),
        ("dense_4", [1.270843, 2.631295], 2.97077, [4.624183, 0.538732]),
        ("empty_8", [1.270843, 2.631295], -0.203117, [3.040342, 1.70832]),
        ("circle_crossing", [8.434634, 7.050192], 2.894344, [1.121642, 5.978949]),
    ],
)
def test_seed_layouts_are_stable(name, start0, heading_last, goal_last):
    # Stored evaluation rounds are reused by seed: a seed must keep its layout.
    starts, headings, goals = sample_starts_goals(load_scenario(name), np.random.default_rng(3))
    np.testing.assert_allclose(starts[0], start0, atol=1e-6)
    assert headings[-1] == pytest.approx(heading_last, abs=1e-6)
    np.testing.assert_allclose(goals[-1], goal_last, atol=1e-6)


def test_circle_crossing_16():
    scenario = load_scenario("circle_crossing_16")
    assert scenario.num_robots == 16 and scenario.sampling.mode == "circle"
    base = load_scenario("circle_crossing")
    assert scenario.sampling == base.sampling and scenario.arena_size == base.arena_size
    starts, _, goals = sample_starts_goals(scenario, np.random.default_rng(0))
    gaps = np.linalg.norm(starts[:, None] - starts[None], axis=-1) + np.eye(16) * 1e9
    assert gaps.min() >= scenario.sampling.min_start_separation
    np.testing.assert_allclose(goals, 10.0 - starts)


def test_fixed_mode_uses_the_file_points(tmp_path):
    path = tmp_path / "fixed3.toml"
    path.write_text(FIXED)
    scenario = load_scenario(path)
    assert scenario.sampling.mode == "fixed" and scenario.sampling.heading == "fixed"
    for seed in (0, 1):
        rng = np.random.default_rng(seed)
        starts, headings, goals = sample_starts_goals(scenario, rng)
        np.testing.assert_array_equal(starts, [[1.0, 1.0], [1.0, 4.0], [5.0, 1.0]])
        np.testing.assert_array_equal(goals, [[5.0, 4.0], [5.0, 2.0], [1.0, 2.5]])
        np.testing.assert_array_equal(headings, [0.5, -1.0, 3.0])
        # nothing was drawn
        assert rng.random() == np.random.default_rng(seed).random()
    core = NavCore(scenario)
    core.reset(np.random.default_rng(0))
    np.testing.assert_array_equal(core.positions, [[1.0, 1.0], [1.0, 4.0], [5.0, 1.0]])

    towards = load_scenario(path, sampling={"headings": None, "heading": "goal"})
    starts, headings, goals = sample_starts_goals(towards, np.random.default_rng(0))
    delta = goals - starts
    np.testing.assert_allclose(headings, np.arctan2(delta[:, 1], delta[:, 0]))

    spin = load_scenario(path, sampling={"headings": None, "heading": "random"})
    a = sample_starts_goals(spin, np.random.default_rng(0))
    b = sample_starts_goals(spin, np.random.default_rng(1))
    np.testing.assert_array_equal(a[0], b[0])
    assert not np.allclose(a[1], b[1])
    np.testing.assert_array_equal(a[1], sample_starts_goals(spin, np.random.default_rng(0))[1])


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (("[5.0, 1.0]]\ngoals", "]\ngoals"), r"'sampling.starts': expected 3 points"),
        (("headings = [0.5, -1.0, 3.0]", "headings = [0.5]"), r"'sampling.headings': expected 3"),
        (("[1.0, 2.5]]", "[7.0, 2.5]]"), r"'sampling.goals'\[2\]: .* from the arena walls"),
        (
            ("[1.0, 2.5]]", "[0.3, 2.5]]"),
            r"goals'\[2\]: .* needs >= 0.500 m \(robot_radius \+ sampling.wall_clearance",
        ),
        (("[1.0, 2.5]]", "[3.0, 3.0]]"), r"'sampling.goals'\[2\]: .* nearest obstacle"),
        (("[1.0, 4.0]", "[1.0, 1.3]"), r"'sampling.starts': robots 0 and 1 start 0.300 m"),
        (("[1.0, 4.0]", "[1.0, 4.0, 2.0]"), r"'sampling.starts'\[1\]: expected \[x, y\]"),
        (("goals = ", "goal_points = "), r"unknown key\(s\) \['goal_points'\]"),
        (("headings = ", 'heading = "goal"\nheadings = '), "'sampling.heading': leave it out"),
        (('mode = "fixed"', 'mode = "random"'), "'sampling.starts': only allowed with mode"),
        (('mode = "fixed"', 'mode = "fix"'), "'sampling.mode': expected 'random', 'circle' or"),
    ],
)
def test_fixed_mode_validation_names_the_field(tmp_path, edit, match):
    path = tmp_path / "bad.toml"
    assert edit[0] in FIXED
    path.write_text(FIXED.replace(*edit))
    with pytest.raises(ValueError, match=match):
        load_scenario(path)


def test_fixed_mode_requires_goals_and_robot_count(tmp_path):
    path = tmp_path / "fixed3.toml"
    path.write_text(FIXED)
    with pytest.raises(ValueError, match=r"'sampling.goals': missing \(required with mode"):
        load_scenario(path, sampling={"goals": None})
    with pytest.raises(ValueError, match=r"'sampling.starts': expected 4 points .*num_robots = 4"):
        load_scenario(path, num_robots=4)


def test_reset_with_given_points_skips_the_sampler():
    # Starts cannot be drawn here (5 m apart in a 10 m arena), given ones need no draw.
    crowded = load_scenario("empty_8", sampling={"min_start_separation": 5.0, "max_tries": 256})
    with pytest.raises(RuntimeError, match="could not place the start"):
        sample_starts_goals(crowded, np.random.default_rng(0))
    starts = np.array([[1.0 + i, 1.0] for i in range(8)])
    goals = np.array([[1.0 + i, 8.0] for i in range(8)])
    core = NavCore(crowded)
    core.reset(np.random.default_rng(0), starts=starts, goals=goals)
    np.testing.assert_array_equal(core.positions, starts)
    np.testing.assert_array_equal(core.goals, goals)


def test_reset_heading_goal_faces_the_given_goals():
    core = NavCore("circle_crossing")
    starts = np.array([[2.0 + i, 2.0] for i in range(8)])
    goals = np.array([[2.0 + i, 8.0] for i in range(8)])
    core.reset(np.random.default_rng(0), starts=starts, goals=goals)
    np.testing.assert_allclose(core.headings, np.pi / 2)
    # only goals given: the starts are their reflections through the circle centre
    core.reset(np.random.default_rng(0), goals=goals)
    np.testing.assert_allclose(core.positions, 10.0 - goals)
    delta = goals - core.positions
    np.testing.assert_allclose(core.headings, np.arctan2(delta[:, 1], delta[:, 0]))
    # given headings win over heading = "goal"
    core.reset(np.random.default_rng(0), starts=starts, goals=goals, headings=np.zeros(8))
    np.testing.assert_array_equal(core.headings, np.zeros(8))


def test_reset_draws_goals_away_from_given_starts():
    scenario = load_scenario("empty_8")
    starts = np.array([[1.0 + i, 1.0] for i in range(8)])
    for seed in range(5):
        _, _, goals = sample_starts_goals(scenario, np.random.default_rng(seed), starts=starts)
        gaps = np.linalg.norm(goals - starts, axis=1)
        assert np.all(gaps >= scenario.sampling.min_start_goal_distance)
