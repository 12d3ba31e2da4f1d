"""NavCore dynamics and ground-truth events; bad input; determinism; info contents."""

import gymnasium
import numpy as np
import pytest

import envs
from envs.core import NavCore
from envs.reward import REWARD_TERMS
from envs.scenario import load_scenario

RNG = np.random.default_rng


def _core(name: str, n: int, starts, headings, goals, **overrides) -> NavCore:
    scenario = load_scenario(name, num_robots=n, sampling={"min_start_goal_distance": 0.5})
    core = NavCore(scenario, **overrides)
    core.reset(RNG(0), starts=np.array(starts), headings=np.array(headings), goals=np.array(goals))
    return core


def test_unicycle_arc_is_exact():
    core = _core("empty_8", 1, [[3.0, 3.0]], [0.3], [[9.0, 9.0]])
    for _ in range(10):
        core.step(np.array([[0.8, 1.2]]))
    t = 1.0
    x = 3.0 + 0.8 / 1.2 * (np.sin(0.3 + 1.2 * t) - np.sin(0.3))
    y = 3.0 - 0.8 / 1.2 * (np.cos(0.3 + 1.2 * t) - np.cos(0.3))
    np.testing.assert_allclose(core.positions[0], [x, y], atol=1e-12)
    assert core.headings[0] == pytest.approx(0.3 + 1.2)
    assert core.path_length_m[0] == pytest.approx(0.8)
    assert core.time_s == pytest.approx(1.0) and core.step_count == 10
    assert core.position_history.shape == (11, 1, 2)
    assert core.heading_history.shape == (11, 1)
    np.testing.assert_array_equal(core.velocities[0], [0.8, 1.2])


def test_robot_robot_collision():
    core = _core("empty_8", 2, [[4.0, 5.0], [4.55, 5.0]], [0.0, np.pi], [[1.0, 1.0], [9.0, 9.0]])
    r = core.step(np.array([[1.0, 0.0], [1.0, 0.0]]))
    assert r.collided_now.all() and core.collided.all() and not core.active.any()
    assert core.collision_kind == ["robot", "robot"]
    assert r.terminated and not r.truncated
    np.testing.assert_allclose(core.done_time_s, [0.1, 0.1])
    np.testing.assert_array_equal(r.reward_terms["collision"], [-10.0, -10.0])
    assert np.all(core.velocities == 0)


@pytest.mark.parametrize(
    ("start", "heading", "kind"),
    [
        ([2.25, 6.5], 0.0, "obstacle"),  # disc of radius 0.5 at (3, 6.5) in sparse_4
        ([3.0, 2.05], np.pi / 2, "obstacle"),  # rotated box at (3.5, 3.0)
        ([0.25, 5.0], np.pi, "wall"),
        ([5.0, 9.75], np.pi / 2, "wall"),
    ],
)
def test_obstacle_and_wall_collisions(start, heading, kind):
    core = _core("sparse_4", 1, [start], [heading], [[9.0, 1.0]])
    assert core.clearances()[0] > 0
    for _ in range(6):
        core.step(np.array([[1.0, 0.0]]))
    assert core.collided[0] and core.collision_kind == [kind] and not core.arrived[0]
    assert core.min_clearance_m[0] <= 0.0


def test_arrival_then_robot_stays_as_obstacle():
    # Robot 0 arrives at (5.45, 5); robot 1 then drives into it from the east.
    core = _core(
        "empty_8",
        2,
        [[5.0, 5.0], [7.5, 5.0]],
        [0.0, np.pi],
        [[5.45, 5.0], [1.0, 5.0]],
    )
    act = np.array([[1.0, 0.0], [0.0, 0.0]])
    r1 = core.step(act)
    r2 = core.step(act)
    assert not core.arrived[0]
    r3 = core.step(act)
    assert r3.arrived_now[0] and core.arrived[0] and not core.active[0]
    assert core.done_time_s[0] == pytest.approx(0.3) and np.isnan(core.done_time_s[1])
    assert r3.reward_terms["arrival"][0] == 10.0
    assert sum(r.reward_terms["progress"][0] for r in (r1, r2, r3)) == pytest.approx(0.3)
    parked = core.positions[0].copy()
    # Robot 1 sees the parked robot straight ahead with its lidar.
    gap = np.linalg.norm(core.positions[1] - parked) - core.radius
    assert core.last_scan_ranges[1, 0] == pytest.approx(gap, abs=1e-9)
    for _ in range(30):
        r = core.step(np.array([[1.0, 0.0], [1.0, 0.0]]))
        np.testing.assert_array_equal(core.positions[0], parked)
        assert r.rewards[0] == 0.0
        if core.collided[1]:
            break
    assert core.collision_kind == ["", "robot"]
    assert core.arrived[0] and not core.collided[0]
    assert r.terminated


def test_time_limit_truncates():
    scenario = load_scenario("empty_8", num_robots=2, time_limit_s=1.0)
    core = NavCore(scenario)
    core.reset(RNG(1))
    results = [core.step(np.zeros((2, 2))) for _ in range(10)]
    assert [r.truncated for r in results] == [False] * 9 + [True]
    assert not any(r.terminated for r in results)
    core.step(np.zeros((2, 2)))  # stepping past the end does not crash


@pytest.mark.parametrize(
    ("action", "match"),
    [
        (np.zeros((4, 3)), r"shape \(4, 2\)"),
        (np.zeros(8), r"shape \(4, 2\)"),
        (np.array([[0, 0], [0, 0], [np.nan, 0.5], [0, 0]]), r"robot_2: action \[nan, 0.5\]"),
        (np.array([[0, 0], [np.inf, 0], [0, 0], [0, 0]]), r"robot_1: action \[inf, 0.0\]"),
        ([["a", "b"]] * 4, "numeric"),
    ],
)
def test_bad_actions_raise(action, match):
    env = envs.MultiRobotNavGymEnv("sparse_4")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=match):
        env.step(action)
    env.step(np.zeros((4, 2), np.float32))  # the env is still usable


def test_pettingzoo_bad_actions():
    env = envs.MultiRobotNavEnv("sparse_4")
    env.reset(seed=0)
    good = {a: np.zeros(2, np.float32) for a in env.agents}
    with pytest.raises(ValueError, match="robot_3"):
        env.step({k: v for k, v in good.items() if k != "robot_3"})
    with pytest.raises(ValueError, match="robot_9"):
        env.step({**good, "robot_9": np.zeros(2)})
    with pytest.raises(ValueError, match="robot_1"):
        env.step({**good, "robot_1": np.array([np.nan, 0.0])})
    with pytest.raises(ValueError, match="shape"):
        env.step({**good, "robot_0": np.zeros(3)})


def test_clipping_counted():
    env = envs.MultiRobotNavGymEnv("sparse_4")
    env.reset(seed=0)
    action = np.array([[2.0, -3.0], [0.5, 0.0], [-1.0, 0.0], [0.5, 1.5]], np.float32)
    obs, _, _, _, info = env.step(action)
    np.testing.assert_array_equal(info["clipped_actions"], [1, 0, 1, 0])
    np.testing.assert_array_equal(obs["velocity"][0], [1.0, -1.5])
    np.testing.assert_array_equal(obs["velocity"][2], [0.0, 0.0])
    _, _, _, _, info = env.step(action)
    np.testing.assert_array_equal(info["clipped_actions_total"], [2, 0, 2, 0])


def _rollout(seed: int, steps: int = 40):
    env = envs.MultiRobotNavGymEnv("dense_4", lidar_noise_std=0.02)
    obs, _ = env.reset(seed=seed)
    env.action_space.seed(seed)
    out = [obs]
    for _ in range(steps):
        obs, *_ = env.step(env.action_space.sample())
        out.append(obs)
    return out, env.unwrapped.core.position_history


def test_determinism_by_seed():
    a, traj_a = _rollout(5)
    b, traj_b = _rollout(5)
    c, _ = _rollout(6, steps=0)
    for oa, ob in zip(a, b, strict=True):
        for key in oa:
            np.testing.assert_array_equal(oa[key], ob[key])
    np.testing.assert_array_equal(traj_a, traj_b)
    assert not np.allclose(a[0]["goal"], c[0]["goal"])


def test_different_seeds_give_different_starts():
    starts = []
    for seed in range(3):
        env = envs.MultiRobotNavGymEnv("empty_8")
        env.reset(seed=seed)
        starts.append(env.unwrapped.core.positions.copy())
    assert not np.allclose(starts[0], starts[1]) and not np.allclose(starts[1], starts[2])


def test_gym_info_keys_and_types():
    env = envs.MultiRobotNavGymEnv("sparse_4")
    _, info0 = env.reset(seed=0)
    obs, reward, _, _, info = env.step(np.tile([0.5, 0.2], (4, 1)).astype(np.float32))
    keys = {
        "robot_reward",
        "reward_terms",
        "arrived",
        "collided",
        "collision_kind",
        "done_time_s",
        "path_length_m",
        "min_clearance_m",
        "time_s",
        "clipped_actions",
        "clipped_actions_total",
    }
    assert set(info) == keys and set(info0) == keys
    assert set(info["reward_terms"]) == {"progress", "arrival", "collision", "proximity"}
    assert isinstance(reward, float) and reward == pytest.approx(info["robot_reward"].sum())
    terms = sum(info["reward_terms"].values())
    np.testing.assert_allclose(terms, info["robot_reward"])
    assert info["time_s"] == pytest.approx(0.1)
    assert np.all(np.isinf(info["done_time_s"]))  # +inf while not done
    assert info["collision_kind"] == ["", "", "", ""]
    assert obs["costmap"].shape == (4, 4, 64, 64) and obs["scan"].shape == (4, 4, 360)
    made = gymnasium.make(envs.GYM_ENV_ID, scenario="sparse_4")  # wrapped by gymnasium
    made.reset(seed=0)
    _, _, _, _, made_info = made.step(np.tile([0.5, 0.2], (4, 1)).astype(np.float32))
    core = made.unwrapped.core  # the core behind the wrappers is the one that stepped
    assert isinstance(core, envs.NavCore) and core.step_count == 1
    np.testing.assert_array_equal(core.path_length_m, made_info["path_length_m"])


def test_pettingzoo_infos_are_scalars():
    env = envs.MultiRobotNavEnv("circle_crossing", num_robots=6)
    obs, infos = env.reset(seed=1)
    assert env.agents == [f"robot_{i}" for i in range(6)]
    assert obs["robot_0"]["costmap"].shape == (4, 64, 64)
    _, rewards, _, _, infos = env.step({a: np.array([0.5, 0.0]) for a in env.agents})
    info = infos["robot_2"]
    assert isinstance(info["arrived"], bool) and isinstance(info["path_length_m"], float)
    assert isinstance(info["clipped_actions"], int) and isinstance(info["collision_kind"], str)
    assert info["robot_reward"] == rewards["robot_2"]
    assert set(info["reward_terms"]) == {"progress", "arrival", "collision", "proximity"}
    assert env.state().shape == (6, 7)


def test_proximity_penalty():
    core = _core("sparse_4", 1, [[2.25, 6.5]], [np.pi / 2], [[9.0, 1.0]])
    r = core.step(np.zeros((1, 2)))
    # clearance 0.05 m, threshold 0.3 m, weight 0.2 -> -0.2 * (1 - 0.05 / 0.3)
    assert r.reward_terms["proximity"][0] == pytest.approx(-0.2 * (1 - 0.05 / 0.3))
    custom = _core(
        "sparse_4", 1, [[2.25, 6.5]], [0.0], [[9.0, 1.0]], reward={"proximity_weight": 1.0}
    )
    assert custom.step(np.zeros((1, 2))).reward_terms["proximity"][0] == pytest.approx(
        -(1 - 0.05 / 0.3)
    )


def test_step_before_reset_is_an_error():
    core = NavCore("sparse_4")
    with pytest.raises(RuntimeError, match="reset"):
        core.step(np.zeros((4, 2)))
    with pytest.raises(RuntimeError, match="reset"):
        core.observe()


def _infos_entry_by_entry(env, info, rewards, terms, agents):
    """``MultiRobotNavEnv._infos`` before it converted whole columns: every entry on its own."""

    def scalar(value):
        if isinstance(value, np.bool_):
            return bool(value)
        if isinstance(value, np.integer):
            return int(value)
        if isinstance(value, np.floating):
            return float(value)
        return value

    out = {}
    for agent in agents:
        i = env._index[agent]
        entry = {k: (v if k == "time_s" else scalar(v[i])) for k, v in info.items()}
        entry["robot_reward"] = float(rewards[i])
        entry["reward_terms"] = {k: float(v[i]) for k, v in terms.items()}
        out[agent] = entry
    return out


def _same(a, b):
    """Equal values of the same types, recursively (no tolerance)."""
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    return type(a) is type(b) and a == b


def test_pettingzoo_infos_equal_those_built_entry_by_entry():
    """Straight at full speed in dense_4: collisions, done times and clipped commands."""
    env = envs.MultiRobotNavEnv("dense_4")
    env.reset(seed=3)
    core, kinds = env.core, set()
    for _ in range(60):
        live = list(env.agents)
        if not live:
            break
        _, rewards, _, _, infos = env.step({a: np.array([1.4, 0.3]) for a in live})
        info = core.info(np.ones(core.num_robots, dtype=np.int64))
        terms = {k: np.arange(core.num_robots) * 0.5 for k in REWARD_TERMS}
        robot = np.linspace(-1.0, 1.0, core.num_robots)
        expected = _infos_entry_by_entry(env, info, robot, terms, live)
        assert _same(env._infos(info, robot, terms, live), expected)
        assert all(infos[a]["robot_reward"] == rewards[a] for a in live)
        kinds |= {infos[a]["collision_kind"] for a in live}
    assert kinds - {""}  # some robot collided
