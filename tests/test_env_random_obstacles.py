"""Random obstacles ([random_obstacles]): parsing, validation, per-episode placement, and every
reader of the obstacles (collisions, lidar, rendering, ORCA, the gymnasium / PettingZoo APIs)."""

import warnings

import gymnasium
import numpy as np
import pymunk
import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test

import envs
from envs.core import NavCore
from envs.geometry import ObstacleGeometry, segments_cross, shape_gaps
from envs.render import MARGIN_M, plot_core
from envs.sampling import sample_episode, sample_obstacles
from envs.scenario import (
    CircleObstacle,
    PolygonObstacle,
    available_scenarios,
    load_scenario,
    obstacle_geometry,
)

RANDOM = """
name = "random3"
num_robots = 3
arena_size = [6.0, 5.0]
time_limit_s = 20.0

[[obstacles]]
type = "circle"
center = [3.0, 2.5]
radius = 0.4

[random_obstacles]
count = [1, 4]
types = ["circle", "box"]
radius_range = [0.2, 0.5]
side_range = [0.3, 0.9]
clearance = 0.25
max_tries = 500
"""

FIXED = """
name = "fixed_random"
num_robots = 3
arena_size = [6.0, 5.0]
time_limit_s = 20.0

[sampling]
mode = "fixed"
starts = [[1.0, 1.0], [1.0, 4.0], [5.0, 1.0]]
goals = [[5.0, 4.0], [5.0, 2.0], [1.0, 2.5]]

[random_obstacles]
count = 3
radius_range = [0.2, 0.4]
side_range = [0.3, 0.8]
"""


def _core(scenario, seed: int) -> NavCore:
    core = NavCore(scenario)
    core.reset(np.random.default_rng(seed))
    return core


def _random_part(core: NavCore) -> tuple:
    return core.obstacles[len(core.scenario.obstacles) :]


def _local_shape(obstacle) -> tuple[ObstacleGeometry, np.ndarray]:
    """The obstacle as a shape around its own centre (for shape_gaps), and that centre."""
    if isinstance(obstacle, CircleObstacle):
        return ObstacleGeometry.build([((0.0, 0.0), obstacle.radius)], []), np.array(
            obstacle.center
        )
    vertices = np.array(obstacle.vertices)
    center = vertices.mean(axis=0)
    return ObstacleGeometry.build([], [vertices - center]), center


def _boundary(obstacle, spacing: float) -> np.ndarray:
    """Points along the obstacle's outline, at most ``spacing`` m apart."""
    if isinstance(obstacle, CircleObstacle):
        count = int(np.ceil(2 * np.pi * obstacle.radius / spacing))
        angles = np.linspace(0.0, 2.0 * np.pi, count, endpoint=False)
        return np.array(obstacle.center) + obstacle.radius * np.stack(
            [np.cos(angles), np.sin(angles)], axis=-1
        )
    vertices = np.array(obstacle.vertices)
    points = []
    for a, b in zip(vertices, np.roll(vertices, -1, axis=0), strict=True):
        count = int(np.ceil(np.linalg.norm(b - a) / spacing))
        points.append(a + np.linspace(0.0, 1.0, count, endpoint=False)[:, None] * (b - a))
    return np.concatenate(points)


def _pymunk_gap(obstacles: tuple, k: int, spacing: float) -> float:
    """Upper bound (within ``spacing``) of the gap between obstacle k and the others, from
    pymunk's point queries along obstacle k's outline."""
    space = pymunk.Space()
    for j, obstacle in enumerate(obstacles):
        if j == k:
            continue
        if isinstance(obstacle, CircleObstacle):
            space.add(pymunk.Circle(space.static_body, obstacle.radius, obstacle.center))
        else:
            space.add(pymunk.Poly(space.static_body, list(obstacle.vertices)))
    queries = (
        space.point_query_nearest(tuple(p), 100.0, pymunk.ShapeFilter())
        for p in _boundary(obstacles[k], spacing)
    )
    return min(q.distance for q in queries)


# ------------------------------------------------------------------ parsing and validation
def test_training_scenarios_are_built_in_but_not_evaluated():
    from models.experiments.cli import DEFAULT_SCENARIOS

    training = {"train_4", "train_4_clutter", "train_4_lab_reward", "train_4_passages", "train_8"}
    assert training <= set(available_scenarios())
    assert not training & set(DEFAULT_SCENARIOS)
    train_4, train_8 = load_scenario("train_4"), load_scenario("train_8")
    clutter = load_scenario("train_4_clutter")
    assert (train_4.num_robots, train_8.num_robots, clutter.num_robots) == (4, 8, 4)
    assert train_4.obstacles == () and train_8.obstacles == () and clutter.obstacles == ()
    assert train_4.random_obstacles.count == (2, 6) and train_8.random_obstacles.count == (0, 4)
    assert clutter.random_obstacles.count == (4, 14)
    assert train_4.random_obstacles.types == ("circle", "box")
    assert train_4.arena_size == (10.0, 10.0) and train_4.sampling.heading == "random"
    lab = load_scenario("train_4_lab_reward")
    assert (lab.random_obstacles, lab.sampling) == (train_4.random_obstacles, train_4.sampling)
    assert (lab.reward.progress_weight, lab.reward.arrival_bonus) == (9.0, 20.0)
    assert lab.reward.collision_penalty == 20.0
    for name in ("sparse_4", "dense_4", "empty_8", "circle_crossing"):
        assert load_scenario(name).random_obstacles is None


def test_parsing_and_defaults(tmp_path):
    path = tmp_path / "random3.toml"
    path.write_text(RANDOM)
    config = load_scenario(path).random_obstacles
    assert config.count == (1, 4) and config.types == ("circle", "box")
    assert config.radius_range == (0.2, 0.5) and config.side_range == (0.3, 0.9)
    assert config.clearance == 0.25 and config.max_tries == 500
    defaults = load_scenario("empty_8", random_obstacles={"count": 3}).random_obstacles
    assert defaults.count == (3, 3) and defaults.types == ("circle", "box")
    assert defaults.radius_range == (0.2, 0.6) and defaults.side_range == (0.3, 1.2)
    assert defaults.clearance == 0.3 and defaults.max_tries == 1000
    # overrides merge into the file's table
    merged = load_scenario("train_4", random_obstacles={"types": ["box"]}).random_obstacles
    assert merged.types == ("box",) and merged.count == (2, 6)


@pytest.mark.parametrize(
    ("table", "match"),
    [
        ("random_obstacles = 3", "field 'random_obstacles': expected a table"),
        ("[random_obstacles]\ntypes = ['box']", r"'random_obstacles.count': missing"),
        ("[random_obstacles]\ncount = 2\nshape = 1", r"unknown key\(s\) \['shape'\]"),
        ("[random_obstacles]\ncount = -1", r"'random_obstacles.count': expected an integer"),
        ("[random_obstacles]\ncount = [6, 2]", r"'random_obstacles.count': .* min <= max"),
        ("[random_obstacles]\ncount = [1, 2.5]", r"'random_obstacles.count'"),
        ("[random_obstacles]\ncount = [1, 2, 3]", r"'random_obstacles.count'"),
        ("[random_obstacles]\ncount = true", r"'random_obstacles.count'"),
        ("[random_obstacles]\ncount = 2\ntypes = []", r"'random_obstacles.types'"),
        ("[random_obstacles]\ncount = 2\ntypes = ['star']", r"'random_obstacles.types'"),
        ("[random_obstacles]\ncount = 2\ntypes = ['box', 'box']", r"'random_obstacles.types'"),
        ("[random_obstacles]\ncount = 2\ntypes = 'box'", r"'random_obstacles.types'"),
        (
            "[random_obstacles]\ncount = 2\nradius_range = [0.6, 0.2]",
            r"'random_obstacles.radius_range': expected \[min, max\]",
        ),
        ("[random_obstacles]\ncount = 2\nradius_range = [0.0, 0.2]", "'random_obstacles.radius_"),
        ("[random_obstacles]\ncount = 2\nradius_range = [0.2, nan]", "'random_obstacles.radius_"),
        ("[random_obstacles]\ncount = 2\nradius_range = 0.5", "'random_obstacles.radius_range'"),
        ("[random_obstacles]\ncount = 2\nside_range = ['a', 1.0]", "'random_obstacles.side_range'"),
        ("[random_obstacles]\ncount = 2\nside_range = [0.5, inf]", "'random_obstacles.side_range'"),
        (
            "[random_obstacles]\ncount = 2\nclearance = -0.1",
            "'random_obstacles.clearance': expected a finite",
        ),
        (
            "[random_obstacles]\ncount = 2\nclearance = inf",
            "'random_obstacles.clearance': expected a finite",
        ),
        ("[random_obstacles]\ncount = 2\nmax_tries = 0", r"'random_obstacles.max_tries'"),
        (
            "[random_obstacles]\ncount = 2\nradius_range = [0.2, 2.4]",
            r"'random_obstacles.radius_range': a circle of radius 2.4 m .* does not fit",
        ),
        (
            "[random_obstacles]\ncount = 2\ntypes = ['box']\nside_range = [0.3, 3.4]",
            r"'random_obstacles.side_range': a turned box of side 3.4 m .* does not fit",
        ),
        (
            "[sampling]\nmode = 'circle'\nradius = 2.0\n[random_obstacles]\ncount = 2",
            r"'random_obstacles': not available with sampling.mode = 'circle'",
        ),
    ],
)
def test_validation_errors_name_the_field(tmp_path, table, match):
    path = tmp_path / "bad.toml"
    path.write_text(
        'name = "bad"\nnum_robots = 2\narena_size = [6.0, 5.0]\ntime_limit_s = 20.0\n' + table
    )
    with pytest.raises(ValueError, match=match) as error:
        load_scenario(path)
    assert str(error.value).startswith(f"scenario {path}: field ")


def test_a_box_too_large_is_fine_when_only_circles_are_drawn():
    scenario = load_scenario(
        "empty_8", random_obstacles={"count": 1, "types": ["circle"], "side_range": [1.0, 20.0]}
    )
    assert scenario.random_obstacles.side_range == (1.0, 20.0)


# ------------------------------------------------------------------ placement
def test_without_random_obstacles_nothing_is_drawn():
    for name in ("sparse_4", "dense_4"):
        scenario = load_scenario(name)
        rng = np.random.default_rng(0)
        assert sample_obstacles(scenario, rng) is scenario.obstacles
        assert rng.random() == np.random.default_rng(0).random()
        layout = sample_episode(scenario, np.random.default_rng(0))
        assert layout.obstacles is scenario.obstacles and layout.geometry is scenario.geometry


def test_same_seed_same_obstacles_different_seed_different():
    core = NavCore("train_4")
    layouts = {}
    for seed in (0, 1, 0):
        core.reset(np.random.default_rng(seed))
        if seed in layouts:
            assert core.obstacles == layouts[seed][0]
            np.testing.assert_array_equal(core.positions, layouts[seed][1])
        layouts[seed] = (core.obstacles, core.positions.copy())
    assert layouts[0][0] != layouts[1][0]
    env = gymnasium.make(envs.GYM_ENV_ID, scenario="train_4")
    env.reset(seed=5)
    first = env.unwrapped.core.obstacles
    env.reset()
    assert env.unwrapped.core.obstacles != first  # a new layout every episode
    env.reset(seed=5)
    assert env.unwrapped.core.obstacles == first


def test_counts_types_and_sizes_follow_the_table():
    scenario = load_scenario("train_4")
    config = scenario.random_obstacles
    counts, kinds = set(), set()
    for seed in range(60):
        obstacles = sample_obstacles(scenario, np.random.default_rng(seed))
        counts.add(len(obstacles))
        for obstacle in obstacles:
            if isinstance(obstacle, CircleObstacle):
                kinds.add("circle")
                assert config.radius_range[0] <= obstacle.radius <= config.radius_range[1]
            else:
                kinds.add("box")
                vertices = np.array(obstacle.vertices)
                sides = np.linalg.norm(np.roll(vertices, -1, axis=0) - vertices, axis=1)
                assert np.all(sides >= config.side_range[0] - 1e-9)
                assert np.all(sides <= config.side_range[1] + 1e-9)
                np.testing.assert_allclose(sides[:2], sides[2:])  # a rectangle
    assert counts == set(range(2, 7)) and kinds == {"circle", "box"}


def test_the_clutter_scene_places_its_densest_draws():
    """train_4_clutter's upper end (14 obstacles, 0.6 m apart) fits its arena on every seed."""
    scenario = load_scenario("train_4_clutter")
    counts = set()
    for seed in range(40):
        obstacles = sample_obstacles(scenario, np.random.default_rng(seed))
        counts.add(len(obstacles))
    assert min(counts) >= 4 and max(counts) <= 14 and {4, 14} <= counts
    dense = load_scenario("train_4_clutter", random_obstacles={"count": [14, 14]})
    for seed in range(5):
        core = _core(dense, seed)
        assert len(core.obstacles) == 14
        for k, obstacle in enumerate(core.obstacles):
            others = obstacle_geometry(core.obstacles[:k] + core.obstacles[k + 1 :])
            shape, center = _local_shape(obstacle)
            assert shape_gaps(shape, center[None], others)[0] >= 0.6


@pytest.mark.parametrize("seed", range(8))
def test_obstacles_inside_and_clear_of_walls_each_other_starts_and_goals(seed):
    scenario = load_scenario(
        "train_4", random_obstacles={"count": [6, 6], "side_range": [0.3, 1.5]}
    )
    core = _core(scenario, seed)
    clearance = scenario.random_obstacles.clearance
    width, height = scenario.arena_size
    assert len(core.obstacles) == 6
    for k, obstacle in enumerate(core.obstacles):
        outline = _boundary(obstacle, 0.01)
        assert outline[:, 0].min() >= clearance - 1e-9 and outline[:, 1].min() >= clearance - 1e-9
        assert outline[:, 0].max() <= width - clearance + 1e-9
        assert outline[:, 1].max() <= height - clearance + 1e-9
        others = obstacle_geometry(core.obstacles[:k] + core.obstacles[k + 1 :])
        shape, center = _local_shape(obstacle)
        exact = shape_gaps(shape, center[None], others)[0]
        oracle = _pymunk_gap(core.obstacles, k, spacing=0.005)
        assert exact >= clearance
        assert exact - 1e-9 <= oracle <= exact + 0.005
    s, r = scenario.sampling, scenario.robot_radius
    for points in (core.positions, core.goals):
        assert np.all(core.geometry.signed_distance(points) >= r + s.obstacle_clearance)
        assert np.all(
            obstacle_geometry(core.obstacles).signed_distance(points) >= r + s.obstacle_clearance
        )


def test_random_obstacles_keep_clear_of_fixed_and_given_points(tmp_path):
    path = tmp_path / "fixed_random.toml"
    path.write_text(FIXED)
    scenario = load_scenario(path)
    need = scenario.robot_radius + scenario.sampling.obstacle_clearance
    fixed_points = np.array(scenario.sampling.starts + scenario.sampling.goals)
    for seed in range(10):
        core = _core(scenario, seed)
        assert len(core.obstacles) == 3
        np.testing.assert_array_equal(core.positions, scenario.sampling.starts)
        assert core.geometry.signed_distance(fixed_points).min() >= need
    starts = np.array([[1.5, 2.5], [3.0, 4.2], [4.5, 0.8]])
    core = NavCore(scenario)
    for seed in range(10):
        core.reset(np.random.default_rng(seed), starts=starts)
        np.testing.assert_array_equal(core.positions, starts)
        goals = np.array(scenario.sampling.goals)
        assert core.geometry.signed_distance(np.concatenate([starts, goals])).min() >= need
    train = NavCore("train_4")
    starts = np.array([[2.0, 2.0], [8.0, 2.0], [2.0, 8.0], [8.0, 8.0]])
    for seed in range(10):
        train.reset(np.random.default_rng(seed), starts=starts)
        assert train.geometry.signed_distance(starts).min() >= need


def test_a_too_full_arena_raises_naming_the_scenario_and_the_obstacle():
    crowded = load_scenario(
        "train_4", random_obstacles={"count": [40, 40], "types": ["circle"], "max_tries": 200}
    )
    with pytest.raises(
        RuntimeError,
        match=r"scenario train_4: could not place random obstacle \d+ of 40 \(a circle of radius "
        r".* after 200 tries: the arena is too full",
    ):
        NavCore(crowded).reset(np.random.default_rng(0))


def test_shape_gaps_exact_cases():
    box = ObstacleGeometry.build(
        [], [np.array([[-1.0, -0.1], [1.0, -0.1], [1.0, 0.1], [-1.0, 0.1]])]
    )
    disc = ObstacleGeometry.build([((0.0, 0.0), 0.5)], [])
    upright = obstacle_geometry(
        (PolygonObstacle(((4.9, 3.0), (5.1, 3.0), (5.1, 7.0), (4.9, 7.0))),)
    )
    circle = obstacle_geometry((CircleObstacle((5.0, 5.0), 1.0),))
    # the box's end 0.4 m left of the upright box; then crossing it (no corner inside either)
    np.testing.assert_allclose(shape_gaps(box, [[3.5, 5.0], [5.0, 7.6]], upright), [0.4, 0.5])
    assert shape_gaps(box, [[5.0, 5.0]], upright)[0] == -np.inf
    # box vs circle: edge to circle (no vertex near it), and the box deep inside the circle
    np.testing.assert_allclose(shape_gaps(box, [[5.0, 6.3]], circle), [0.2])
    assert shape_gaps(box, [[5.0, 5.0]], circle)[0] < 0
    # disc vs disc and disc vs box edge, the disc swallowing the box
    np.testing.assert_allclose(shape_gaps(disc, [[7.0, 5.0], [5.8, 5.0]], circle), [0.5, -0.7])
    np.testing.assert_allclose(shape_gaps(disc, [[4.0, 5.0]], upright), [0.4])
    assert shape_gaps(disc, [[5.0, 5.0]], upright)[0] < 0
    assert shape_gaps(box, [[5.0, 5.0]], obstacle_geometry(()))[0] == np.inf


def test_segments_cross():
    a1, b1 = np.array([[0.0, 0.0], [0.0, 0.0]]), np.array([[2.0, 2.0], [1.0, 0.0]])
    a2, b2 = np.array([[0.0, 2.0], [3.0, 0.0]]), np.array([[2.0, 0.0], [3.0, 1.0]])
    np.testing.assert_array_equal(segments_cross(a1, b1, a2, b2), [[True, False], [False, False]])
    touching = segments_cross(np.array([[0.0, 0.0]]), np.array([[1.0, 0.0]]), b1[1:], a2[1:])
    assert touching.all()


# ------------------------------------------------------------------ readers of the obstacles
def _single_obstacle_core(kind: str, seed: int) -> tuple[NavCore, object, float]:
    """A one-robot train_4 episode with one random obstacle of ``kind``, the robot turned
    towards its centre (given headings change nothing else of the episode); the distance (m)
    from the robot's centre to the obstacle's centre."""
    scenario = load_scenario(
        "train_4",
        num_robots=1,
        random_obstacles={"count": 1, "types": [kind]},
        sampling={"min_start_goal_distance": 1.0},
    )
    core = _core(scenario, seed)
    (obstacle,) = core.obstacles
    _, center = _local_shape(obstacle)
    start = core.positions[0].copy()
    delta = center - start
    core.reset(np.random.default_rng(seed), headings=[np.arctan2(delta[1], delta[0])])
    assert core.obstacles == (obstacle,)
    np.testing.assert_array_equal(core.positions[0], start)
    return core, obstacle, float(np.hypot(*delta))


@pytest.mark.parametrize("kind", ["circle", "box"])
def test_lidar_sees_a_random_obstacle(kind):
    seed = next(s for s in range(100) if _single_obstacle_core(kind, s)[2] < 3.0)
    core, obstacle, distance = _single_obstacle_core(kind, seed)
    reading = core.last_scan_ranges[0, 0]  # beam 0: straight ahead, at the obstacle's centre
    if isinstance(obstacle, CircleObstacle):
        assert reading == pytest.approx(distance - obstacle.radius, abs=1e-9)
    else:
        space = pymunk.Space()
        space.add(pymunk.Poly(space.static_body, list(obstacle.vertices)))
        origin, heading = core.positions[0], core.headings[0]
        end = origin + 4.0 * np.array([np.cos(heading), np.sin(heading)])
        hit = space.segment_query_first(tuple(origin), tuple(end), 0.0, pymunk.ShapeFilter())
        assert reading == pytest.approx(hit.alpha * 4.0, abs=1e-6)
    assert reading < core.max_range


@pytest.mark.parametrize("kind", ["circle", "box"])
def test_collision_with_a_random_obstacle(kind):
    core, _, distance = _single_obstacle_core(kind, 0)
    assert core.clearances()[0] > 0
    for _ in range(int(np.ceil(distance / 0.1)) + 1):
        core.step(np.array([[1.0, 0.0]]))
        if core.collided[0]:
            break
    assert core.collided[0] and core.collision_kind == ["obstacle"]
    assert core.min_clearance_m[0] <= 0.0


def test_check_env_and_parallel_api_on_train_4():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(gymnasium.make(envs.GYM_ENV_ID, scenario="train_4").unwrapped)
        parallel_api_test(envs.MultiRobotNavEnv("train_8"), num_cycles=200)


def test_rendering_draws_the_episode_obstacles(tmp_path):
    ppm = 50.0
    env = gymnasium.make(
        envs.GYM_ENV_ID,
        scenario="train_4",
        render_mode="rgb_array",
        render_kwargs={"pixels_per_metre": ppm, "show_trajectories": False},
    )
    for seed in (0, 1):
        env.reset(seed=seed)
        frame = env.render()
        for obstacle in _random_part(env.unwrapped.core):
            _, (x, y) = _local_shape(obstacle)
            col, row = int((x + MARGIN_M) * ppm), int((10.0 + MARGIN_M - y) * ppm)
            assert tuple(frame[row, col]) == (110, 110, 110)
    path = plot_core(env.unwrapped.core, tmp_path / "trajectories.png")
    assert path.stat().st_size > 0


def test_orca_reads_the_episode_obstacles():
    from models.policies.orca import ORCAPolicy, _circle_polygon

    env = gymnasium.make(envs.GYM_ENV_ID, scenario="train_4", disable_env_checker=True)
    policy = ORCAPolicy()
    for seed in (3, 4):
        env.reset(seed=seed)
        policy.reset(env)
        sim = policy._sim
        # RVO2 (single precision) may split edges when it builds its tree: every given vertex
        # is there, and maybe more
        vertices = np.array(
            [sim.get_obstacle_vertex(i).to_tuple() for i in range(sim.get_num_obstacle_vertices())]
        )
        for obstacle in _random_part(env.unwrapped.core):
            if isinstance(obstacle, CircleObstacle):
                outline = _circle_polygon(
                    np.array(obstacle.center), obstacle.radius, policy.circle_segments
                )
            else:
                outline = obstacle.vertices
            gaps = np.linalg.norm(np.array(outline)[:, None] - vertices[None], axis=-1)
            assert gaps.min(axis=1).max() < 1e-5
