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
