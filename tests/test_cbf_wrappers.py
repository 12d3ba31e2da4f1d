"""Gymnasium and PettingZoo wrappers: actions are filtered, interventions counted, any safety
layer plugs in."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium
import numpy as np
import pytest
from gymnasium import spaces
from pettingzoo import ParallelEnv

import cbfqp
import envs
from cbfqp.safety_filter import STATUSES
from cbfqp.safety_layer import SafetyLayer, SafetyLayerResult
from cbfqp.wrappers import SafetyFilterParallelWrapper, SafetyFilterWrapper
from models.policies.go_to_goal import GoToGoalPolicy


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
    np.testing.assert_array_equal(sent, info["cbf_action"])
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
    return GoToGoalPolicy().act(obs)


def test_end_to_end_with_the_simulator() -> None:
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
            assert infos[agent]["cbf_status"] in STATUSES


class RecordingTeamEnv(FakeTeamEnv):
    """A team env whose step records the action object it was handed, then scribbles on it."""

    def step(self, action):
        self.received.append(np.array(action))
        action[...] = -7.0  # an env that clips or normalises in place
        return team_obs(), 1.0, False, False, {}


def test_gym_env_receives_exactly_info_cbf_action() -> None:
    env = SafetyFilterWrapper(RecordingTeamEnv())
    env.reset(seed=0)
    for nominal in ([[1.0, 0.0], [1.0, 0.2]], [[0.7, -0.4], [2.0, 3.0]]):
        _, _, _, _, info = env.step(np.array(nominal))
        np.testing.assert_array_equal(env.unwrapped.received[-1], info["cbf_action"])
        assert info["cbf_action"].dtype == env.action_space.dtype
    assert info["cbf_action"][1, 0] == pytest.approx(1.0)  # projected onto the box, not -7


def test_parallel_env_receives_exactly_info_cbf_action() -> None:
    env = SafetyFilterParallelWrapper(FakeParallelEnv())
    env.reset(seed=0)
    _, _, _, _, infos = env.step({"robot_0": np.array([1.0, 0.0]), "robot_1": [0.5, 0.1]})
    for agent, sent in env.unwrapped.received.items():
        np.testing.assert_array_equal(sent, infos[agent]["cbf_action"])


def test_safety_filter_satisfies_the_safety_layer_protocol() -> None:
    flt = cbfqp.SafetyFilter()
    assert isinstance(flt, SafetyLayer)
    result = flt.filter({k: team_obs()[k] for k in ("costmap", "velocity")}, np.ones((2, 2)))
    assert isinstance(result, SafetyLayerResult)
    assert result.action.shape == (2, 2) and len(result.status) == 2
    assert result.intervened.shape == result.r_c.shape == result.slack.shape == (2,)


@dataclass(frozen=True)
class BrakeResult:
    action: np.ndarray
    nominal: np.ndarray
    status: list[str]
    r_c: np.ndarray
    slack: np.ndarray

    @property
    def intervened(self) -> np.ndarray:
        return np.array([s != "unchanged" for s in self.status])


class HalfSpeedNearObstacles:
    """A reactive layer: halves v for robots with any occupied cell in the newest frame."""

    def filter(self, obs: dict[str, Any], action: Any) -> BrakeResult:
        nominal = np.asarray(action, dtype=np.float64)
        near = np.asarray(obs["costmap"])[:, -1].reshape(len(nominal), -1).any(axis=1)
        safe = nominal.copy()
        safe[near, 0] *= 0.5
        status = ["braked" if n else "unchanged" for n in near]
        zeros = np.zeros(len(nominal))
        return BrakeResult(safe, nominal, status, zeros, zeros)


def test_any_safety_layer_plugs_into_both_wrappers() -> None:
    layer = HalfSpeedNearObstacles()
    assert isinstance(layer, SafetyLayer)
    env = SafetyFilterWrapper(RecordingTeamEnv(), layer=layer)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([[0.8, 0.1], [0.8, 0.1]]))
    np.testing.assert_allclose(info["cbf_action"], [[0.4, 0.1], [0.8, 0.1]], rtol=1e-6)
    assert info["cbf_status"] == ["braked", "unchanged"]
    np.testing.assert_array_equal(info["cbf_interventions_total"], [1, 0])
    penv = SafetyFilterParallelWrapper(FakeParallelEnv(), layer=layer)
    penv.reset(seed=0)
    _, _, _, _, infos = penv.step({"robot_0": [0.8, 0.0], "robot_1": [0.6, 0.0]})
    assert infos["robot_0"]["cbf_status"] == "braked"
    assert infos["robot_0"]["cbf_action"][0] == pytest.approx(0.4)
    assert infos["robot_1"]["cbf_action"][0] == pytest.approx(0.6)


def test_layer_and_filter_keywords_are_exclusive() -> None:
    with pytest.raises(ValueError, match="either layer"):
        SafetyFilterWrapper(FakeTeamEnv(), layer=HalfSpeedNearObstacles(), solver="daqp")
    env = SafetyFilterParallelWrapper(FakeParallelEnv(), solver="piqp")
    assert env.layer.config.solve.solver == "piqp"
