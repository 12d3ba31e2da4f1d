"""Gymnasium and PettingZoo wrappers: actions are filtered, interventions counted."""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
import pytest
from gymnasium import spaces
from pettingzoo import ParallelEnv

from cbfqp.wrappers import SafetyFilterParallelWrapper, SafetyFilterWrapper


def team_obs() -> dict[str, np.ndarray]:
    """Robot 0 drives at 1 m/s towards a wall 0.6 m ahead; robot 1 sees nothing."""
    costmap = np.zeros((2, 4, 64, 64), np.float32)
    costmap[0, -1, 26, 24:40] = 1
    return {
        "costmap": costmap,
        "velocity": np.array([[1.0, 0.0], [1.0, 0.0]], np.float32),
        "goal": np.ones((2, 2), np.float32),
    }


class FakeTeamEnv(gymnasium.Env):
    """Static observations; remembers the actions it was given."""

    def __init__(self) -> None:
        self.action_space = spaces.Box(
            np.tile(np.float32([0.0, -1.5]), (2, 1)),
            np.tile(np.float32([1.0, 1.5]), (2, 1)),
            dtype=np.float32,
        )
        self.observation_space = spaces.Dict(
            {
                "costmap": spaces.Box(0, 1, (2, 4, 64, 64), np.float32),
                "velocity": spaces.Box(-2, 2, (2, 2), np.float32),
                "goal": spaces.Box(-10, 10, (2, 2), np.float32),
            }
        )
        self.received: list[np.ndarray] = []

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        return team_obs(), {}

    def step(self, action):
        self.received.append(np.array(action))
        return team_obs(), 1.0, False, False, {}


def test_gym_wrapper_filters_and_counts() -> None:
    env = SafetyFilterWrapper(FakeTeamEnv(), cbf_reward_weight=1.0)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.ones((2, 2)))
    _, info = env.reset(seed=0)
    np.testing.assert_array_equal(info["cbf_interventions_total"], [0, 0])
    nominal = np.array([[1.0, 0.0], [1.0, 0.2]])
    for step in range(1, 4):
        _, reward, _, _, info = env.step(nominal)
        np.testing.assert_array_equal(info["cbf_interventions"], [True, False])
        np.testing.assert_array_equal(info["cbf_interventions_total"], [step, 0])
        assert info["cbf_status"][1] == "unchanged" and info["cbf_status"][0] != "unchanged"
        assert info["cbf_r_c"].shape == (2,) and info["cbf_r_c"][0] < 0
        assert reward == pytest.approx(1.0 + info["cbf_r_c"].sum())
    sent = env.unwrapped.received[-1]
    assert sent.dtype == np.float32 and sent[0, 0] < 1.0
    np.testing.assert_allclose(sent[1], [1.0, 0.2], rtol=1e-6)
    assert env.last_result is not None and env.last_result.action.shape == (2, 2)


class FakeParallelEnv(ParallelEnv):
    metadata: dict[str, Any] = {"name": "fake_parallel"}  # noqa: RUF012

    def __init__(self) -> None:
        self.possible_agents = ["robot_0", "robot_1"]
        self.agents: list[str] = []
        self.received: dict[str, np.ndarray] = {}

    def _obs(self) -> dict[str, dict[str, np.ndarray]]:
        team = team_obs()
        return {a: {k: v[i] for k, v in team.items()} for i, a in enumerate(self.possible_agents)}

    def reset(self, seed=None, options=None):
        self.agents = list(self.possible_agents)
        return self._obs(), {a: {} for a in self.agents}

    def step(self, actions):
        self.received = dict(actions)
        infos = {a: {} for a in self.agents}
        rewards = dict.fromkeys(self.agents, 0.0)
        done = dict.fromkeys(self.agents, False)
        return self._obs(), rewards, done, dict(done), infos

    def observation_space(self, agent):
        return spaces.Dict({})

    def action_space(self, agent):
        return spaces.Box(np.float32([0.0, -1.5]), np.float32([1.0, 1.5]), dtype=np.float32)


def test_parallel_wrapper_filters_and_counts() -> None:
    env = SafetyFilterParallelWrapper(FakeParallelEnv())
    _, infos = env.reset(seed=0)
    assert infos["robot_0"]["cbf_interventions_total"] == 0
    nominal = {"robot_0": np.array([1.0, 0.0]), "robot_1": np.array([0.5, 0.0])}
    for step in range(1, 3):
        _, rewards, _, _, infos = env.step(nominal)
        assert infos["robot_0"]["cbf_interventions"] is True
        assert infos["robot_0"]["cbf_interventions_total"] == step
        assert infos["robot_1"]["cbf_interventions"] is False
        assert infos["robot_1"]["cbf_status"] == "unchanged"
        assert isinstance(infos["robot_0"]["cbf_r_c"], float)
        assert rewards["robot_0"] == 0.0  # cbf_reward_weight defaults to 0
    assert env.unwrapped.received["robot_0"][0] < 1.0
    np.testing.assert_allclose(env.unwrapped.received["robot_1"], [0.5, 0.0])


def _greedy(obs: dict[str, np.ndarray]) -> np.ndarray:
    goal = np.asarray(obs["goal"])
    heading = np.arctan2(goal[:, 1], goal[:, 0])
    return np.column_stack([np.ones(goal.shape[0]), np.clip(2.0 * heading, -1.5, 1.5)])


def test_end_to_end_with_the_simulator() -> None:
    envs = pytest.importorskip("envs")
    if not hasattr(envs, "MultiRobotNavGymEnv"):
        pytest.skip("envs.MultiRobotNavGymEnv not available")
    env = SafetyFilterWrapper(envs.MultiRobotNavGymEnv("dense_4"))
    obs, _ = env.reset(seed=1)
    total = 0
    for _ in range(80):
        obs, _, terminated, truncated, info = env.step(_greedy(obs))
        total += int(info["cbf_interventions"].sum())
        if terminated or truncated:
            break
    assert total > 0
    np.testing.assert_array_equal(info["cbf_interventions_total"].sum(), total)
    assert not np.any(np.asarray(info["collision_kind"]) == "obstacle")


def test_end_to_end_parallel_env() -> None:
    envs = pytest.importorskip("envs")
    if not hasattr(envs, "MultiRobotNavEnv"):
        pytest.skip("envs.MultiRobotNavEnv not available")
    env = SafetyFilterParallelWrapper(envs.MultiRobotNavEnv("sparse_4"))
    obs, _ = env.reset(seed=0)
    for _ in range(10):
        live = list(env.env.agents)
        if not live:
            break
        batch = {"goal": np.stack([obs[a]["goal"] for a in live])}
        nominal = dict(zip(live, _greedy(batch), strict=True))
        obs, _, _, _, infos = env.step(nominal)
        for agent in live:
            assert infos[agent]["cbf_status"] in ("unchanged", "optimal", "relaxed", "fallback")
