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

RING_16 = """
name = "ring_16"
num_robots = 16
arena_size = [10.0, 10.0]
time_limit_s = 45.0
goal_tolerance_m = 0.2

[sampling]
mode = "circle"
heading = "goal"
radius = 4.0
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


def test_orca_needs_its_perturbation_to_leave_a_symmetric_ring(scenario_file):
    """RVO2's remedy for deadlocks by perfect symmetry: without it the ring jams for good."""
    env = make_env(scenario_file(RING_16))
    exact = run_episode(env, ORCAPolicy(pref_velocity_noise=0.0), 0)
    assert not any(r.success or r.collision for r in exact.robots)
    perturbed = run_episode(env, ORCAPolicy(), 0)
    assert all(r.success for r in perturbed.robots)


def test_orca_perturbation_repeats_per_episode_seed(scenario_file):
    env = make_env(scenario_file(HEAD_ON))
    fresh = run_episode(env, ORCAPolicy(seed=3), 1)
    policy = ORCAPolicy(seed=3)
    run_episode(env, policy, 0)  # an earlier episode does not change the next one
    again = run_episode(env, policy, 1)
    assert [r.done_time_s for r in again.robots] == [r.done_time_s for r in fresh.robots]
    other = run_episode(env, ORCAPolicy(seed=4), 1)
    assert [r.path_length_m for r in other.robots] != [r.path_length_m for r in fresh.robots]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"pref_velocity_noise": -0.1}, "pref_velocity_noise must be a finite number >= 0 m/s"),
        ({"pref_velocity_noise": float("nan")}, "pref_velocity_noise must be a finite number"),
        ({"seed": -1}, "seed must be an integer >= 0"),
        ({"seed": 1.5}, "seed must be an integer >= 0"),
    ],
)
def test_orca_refuses_a_bad_perturbation_setting(kwargs, message):
    with pytest.raises(ValueError, match=message):
        ORCAPolicy(**kwargs)
