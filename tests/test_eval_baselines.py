"""Classical policies: go-to-goal control law and reaching; ORCA avoiding a head-on collision."""

from __future__ import annotations

import numpy as np
import pytest

from envs.core import V_MAX, W_MAX
from models.experiments.evaluation import make_env, run_episode
from models.policies.go_to_goal import GoToGoalPolicy
from models.policies.orca import ORCAPolicy

HEAD_ON = """
name = "head_on_2"
num_robots = 2
arena_size = [8.0, 8.0]
time_limit_s = 30.0
goal_tolerance_m = 0.2

[sampling]
mode = "circle"
heading = "goal"
radius = 3.0
random_rotation = false
"""

EMPTY_1 = """
name = "empty_1"
num_robots = 1
arena_size = [10.0, 10.0]
time_limit_s = 30.0

[sampling]
mode = "random"
min_start_goal_distance = 5.0
"""


@pytest.fixture
def scenario_file(tmp_path):
    def write(text: str) -> str:
        path = tmp_path / "scenario.toml"
        path.write_text(text)
        return str(path)

    return write


def test_go_to_goal_control_law():
    policy = GoToGoalPolicy()
    goals = np.array([[3.0, 0.0], [0.2, 0.0], [-1.0, 0.0], [1.0, 1.0]], np.float32)
    a = policy.act({"goal": goals})
    assert a.shape == (4, 2) and a.dtype == np.float64
    np.testing.assert_allclose(a[0], [V_MAX, 0.0])  # straight ahead, far: full speed
    np.testing.assert_allclose(a[1], [0.2, 0.0], atol=1e-6)  # near: k_v * dist
    assert a[2, 0] == 0.0 and abs(a[2, 1]) == pytest.approx(W_MAX)  # behind: turn on the spot
    # 45 deg left, sqrt(2) m away: v = v_max * cos 45 deg, w = k_w * pi / 4 saturates
    np.testing.assert_allclose(a[3], [V_MAX * np.cos(np.pi / 4), W_MAX])


def test_go_to_goal_reaches_goal_in_empty_arena(scenario_file):
    env = make_env(scenario_file(EMPTY_1))
    for seed in range(3):
        episode = run_episode(env, GoToGoalPolicy(), seed)
        assert episode.robots[0].success
        assert episode.duration_s < 20.0


def test_orca_avoids_head_on_collision_where_go_to_goal_collides(scenario_file):
    env = make_env(scenario_file(HEAD_ON))
    naive = run_episode(env, GoToGoalPolicy(), 0)
    assert all(r.collision and r.collision_kind == "robot" for r in naive.robots)
    orca = run_episode(env, ORCAPolicy(), 0)
    assert all(r.success for r in orca.robots)
    assert min(r.min_clearance_m for r in orca.robots) > 0.0


def test_orca_requires_reset():
    with pytest.raises(RuntimeError, match="reset"):
        ORCAPolicy().act({"goal": np.zeros((1, 2))})
