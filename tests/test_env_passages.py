"""Start and goal regions of ``mode = "random"`` and the passage scenes built on them."""

from __future__ import annotations

import numpy as np
import pytest

import envs
from envs.scenario import load_scenario

PASSAGES = ("doorway_4", "corridor_swap_4", "bottleneck_8")


@pytest.mark.parametrize("name", PASSAGES)
def test_starts_and_goals_lie_in_their_regions(name: str) -> None:
    scenario = load_scenario(name)
    s = scenario.sampling
    env = envs.MultiRobotNavGymEnv(scenario)
    for seed in range(10):
        env.reset(seed=seed)
        core = env.unwrapped.core
        for points, regions in ((core.positions, s.start_regions), (core.goals, s.goal_regions)):
            for i, (x, y) in enumerate(points):
                (x0, y0), (x1, y1) = regions[i % len(regions)]
                assert x0 <= x <= x1 and y0 <= y <= y1
        gaps = np.linalg.norm(core.positions[:, None] - core.positions[None], axis=-1)
        assert gaps[np.triu_indices(len(gaps), 1)].min() >= s.min_start_separation
        travel = np.linalg.norm(core.goals - core.positions, axis=1)
        assert travel.min() >= s.min_start_goal_distance
        clear = scenario.geometry.signed_distance(np.vstack([core.positions, core.goals]))
        assert clear.min() >= scenario.robot_radius + s.obstacle_clearance


def test_same_seed_same_layout() -> None:
    a = envs.MultiRobotNavGymEnv(load_scenario("corridor_swap_4"))
    b = envs.MultiRobotNavGymEnv(load_scenario("corridor_swap_4"))
    a.reset(seed=3)
    b.reset(seed=3)
    assert np.array_equal(a.unwrapped.core.positions, b.unwrapped.core.positions)
    assert np.array_equal(a.unwrapped.core.goals, b.unwrapped.core.goals)


REGION = [[1.0, 1.0], [4.0, 9.0]]


@pytest.mark.parametrize(
    ("base", "sampling", "message"),
    [
        ("circle_crossing", {"start_regions": [REGION], "goal_regions": [REGION]},
         "only allowed with mode = 'random'"),
        ("empty_8", {"start_regions": [REGION]}, "'sampling.goal_regions': missing"),
        ("doorway_4", {"goal_regions": [REGION, REGION]}, "as many rectangles"),
        ("doorway_4", {"start_regions": [[[4.0, 1.0], [1.0, 9.0]]]}, "x_min < x_max"),
        ("doorway_4", {"start_regions": [[[9.6, 1.0], [12.0, 9.0]]]}, "leaves no room"),
        ("doorway_4", {"start_regions": [[1.0, 2.0]]}, "expected [x, y]"),
        ("doorway_4", {"start_regions": [[[1.0, 1.0]]]}, "expected [[x_min"),
        ("doorway_4", {"start_regions": []}, "non-empty list"),
    ],
)  # fmt: skip
def test_bad_regions_are_refused(base: str, sampling: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message.replace("[", r"\[")):
        load_scenario(base, sampling=sampling)


def test_a_region_too_small_to_place_every_robot_says_so() -> None:
    tight = [[[1.0, 1.0], [1.5, 1.5]]]
    scenario = load_scenario("doorway_4", sampling={"start_regions": tight, "max_tries": 512})
    with pytest.raises(RuntimeError, match=r"start_regions\[0\]"):
        envs.MultiRobotNavGymEnv(scenario).reset(seed=0)


# ------------------------------------------------------------------ the random wall with doors
def test_the_random_wall_has_its_doors_and_they_stay_open() -> None:
    from envs.sampling import sample_episode, sample_wall

    scenario = load_scenario("train_4_passages")
    wall = scenario.random_wall
    with_wall = 0
    for seed in range(40):
        layout = sample_episode(scenario, np.random.default_rng(seed))
        drawn = sample_wall(scenario, np.random.default_rng(seed)).pieces  # the first draws
        assert layout.obstacles[: len(drawn)] == drawn
        if not drawn:
            continue
        with_wall += 1
        pieces = [np.array(p.vertices) for p in drawn]
        assert wall.doors[0] + 1 <= len(pieces) <= wall.doors[1] + 1
        lows, highs = (
            np.array([p.min(axis=0) for p in pieces]),
            np.array([p.max(axis=0) for p in pieces]),
        )
        along = 0 if np.ptp(lows[:, 1]) < 1e-9 else 1  # the pieces share their extent across
        thickness = highs[0, 1 - along] - lows[0, 1 - along]
        assert wall.thickness_range[0] <= thickness <= wall.thickness_range[1]
        order = np.argsort(lows[:, along])
        starts, ends = lows[order, along], highs[order, along]
        assert starts[0] == 0.0 and ends[-1] == pytest.approx(scenario.arena_size[along])
        doors = starts[1:] - ends[:-1]
        assert np.all(doors >= wall.door_width_range[0] - 1e-9)
        assert np.all(doors <= wall.door_width_range[1] + 1e-9)
        # every door's centre and both its approaches are clear for a robot
        line = (lows[0, 1 - along] + highs[0, 1 - along]) / 2.0
        offset = thickness / 2.0 + 0.5
        centres = (starts[1:] + ends[:-1]) / 2.0
        points = np.array([[c, line + d] for c in centres for d in (-offset, 0.0, offset)])
        points = points if along == 0 else points[:, ::-1]
        robot_gap = scenario.robot_radius + scenario.sampling.obstacle_clearance
        assert layout.geometry.signed_distance(points).min() >= robot_gap - 1e-9
        every = np.vstack([layout.starts, layout.goals])
        assert layout.geometry.signed_distance(every).min() >= robot_gap - 1e-9
    assert 20 <= with_wall <= 38  # three episodes in four


def test_the_passage_training_scene_fits_its_arena_on_every_seed() -> None:
    from envs.sampling import sample_episode

    scenario = load_scenario("train_4_passages")
    for seed in range(600):  # three training runs of 200 episodes
        sample_episode(scenario, np.random.default_rng(seed))


def test_the_random_wall_is_drawn_from_the_seed_only() -> None:
    from envs.sampling import sample_episode, sample_wall

    scenario = load_scenario("train_4_passages")
    a = sample_episode(scenario, np.random.default_rng(5))
    b = sample_episode(scenario, np.random.default_rng(5))
    assert a.obstacles == b.obstacles and np.array_equal(a.starts, b.starts)
    never = load_scenario(scenario, random_wall={"probability": 0.0})
    for seed in range(10):
        assert sample_wall(never, np.random.default_rng(seed)).pieces == ()


def test_the_random_wall_keeps_clear_of_given_points_or_says_so() -> None:
    from envs.sampling import sample_wall
    from envs.scenario import obstacle_geometry

    scenario = load_scenario("train_4_passages", random_wall={"orientations": ["horizontal"]})
    point = np.array([[5.0, 5.0]])
    robot_gap = scenario.robot_radius + scenario.sampling.obstacle_clearance
    for seed in range(10):
        draw = sample_wall(scenario, np.random.default_rng(seed), keep_clear=point)
        if draw.pieces:
            assert obstacle_geometry(draw.pieces).signed_distance(point).min() >= robot_gap
    fixed = {"position_range": [0.5, 0.5], "orientations": ["horizontal"]}
    blocked = load_scenario("train_4_passages", random_wall=fixed)
    with pytest.raises(RuntimeError, match="random_wall clear of the given starts"):
        sample_wall(blocked, np.random.default_rng(0), keep_clear=np.array([[0.1, 5.0]]))


def test_the_env_contract_holds_with_a_random_wall() -> None:
    from gymnasium.utils.env_checker import check_env

    check_env(envs.MultiRobotNavGymEnv(load_scenario("train_4_passages")), skip_render_check=True)


@pytest.mark.parametrize(
    ("wall", "message"),
    [
        ({"door": 1}, "unknown key"),
        ({"probability": 1.5}, "number in [0, 1]"),
        ({"orientations": ["diagonal"]}, "distinct names"),
        ({"orientations": []}, "distinct names"),
        ({"position_range": [0.2, 1.0]}, "in (0, 1)"),
        ({"position_range": [0.0, 0.5]}, "0 < min <= max"),
        ({"thickness_range": [0.2, 7.0]}, "leaves"),
        ({"doors": 0}, "integer >= 1"),
        ({"doors": [2, 1]}, "min <= max"),
        ({"doors": 6, "door_width_range": [1.0, 1.5]}, "does not fit"),
    ],
)  # fmt: skip
def test_bad_random_walls_are_refused(wall: dict, message: str) -> None:
    escaped = message.replace("[", r"\[").replace("(", r"\(").replace(")", r"\)")
    with pytest.raises(ValueError, match=escaped):
        load_scenario("train_4", random_wall=wall)


def test_a_random_wall_needs_random_starts_and_goals(tmp_path) -> None:
    fixed = tmp_path / "fixed.toml"
    fixed.write_text(
        'name = "fixed1"\nnum_robots = 1\narena_size = [6.0, 6.0]\ntime_limit_s = 10.0\n'
        '[sampling]\nmode = "fixed"\nstarts = [[1.0, 1.0]]\ngoals = [[5.0, 5.0]]\n'
    )
    for base in ("circle_crossing", fixed):
        with pytest.raises(ValueError, match=r"only available with sampling.mode = 'random'"):
            load_scenario(base, random_wall={})
