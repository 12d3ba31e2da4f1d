"""Every registered policy follows the policy protocol; classical parameters round-trip as JSON."""

from __future__ import annotations

import json

import numpy as np
import pytest

from models.experiments.evaluation import make_env
from models.policies import POLICIES, Policy, make_policy
from models.policies.go_to_goal import GoToGoalPolicy
from models.policies.orca import ORCAPolicy

STEPS = 15


@pytest.fixture(scope="module")
def env():
    env = make_env("dense_4")
    yield env
    env.close()


@pytest.mark.parametrize("name", sorted(POLICIES))
def test_actions_are_float64_finite_and_inside_the_action_box(name, env):
    policy = make_policy(name)
    assert isinstance(policy, Policy)
    obs, _ = env.reset(seed=3)
    policy.reset(env)
    low, high = env.action_space.low, env.action_space.high
    for _ in range(STEPS):
        actions = policy.act(obs)
        assert actions.shape == (obs["goal"].shape[0], 2) and actions.dtype == np.float64
        assert np.isfinite(actions).all()
        assert np.all((actions >= low) & (actions <= high)), actions
        obs, _, terminated, truncated, _ = env.step(actions)
        assert not (terminated or truncated)


@pytest.mark.parametrize("name", sorted(POLICIES))
def test_save_then_load_acts_identically(name, env, tmp_path):
    policy = make_policy(name)
    path = policy.save(tmp_path / name)
    loaded = type(policy).load(path)
    assert type(loaded) is type(policy)
    obs, _ = env.reset(seed=4)
    policy.reset(env)
    loaded.reset(env)
    for _ in range(STEPS):
        actions = policy.act(obs)
        np.testing.assert_array_equal(loaded.act(obs), actions)
        obs, *_ = env.step(actions)


@pytest.mark.parametrize(
    "policy",
    [
        GoToGoalPolicy(k_v=0.5, k_w=1.25, v_max=0.8, w_max=1.0),
        ORCAPolicy(time_horizon=3.5, radius_margin=0.1, circle_segments=12, k_w=2.5),
    ],
    ids=lambda p: type(p).__name__,
)
def test_classical_parameters_round_trip_as_json(policy, tmp_path):
    path = policy.save(tmp_path / "policy.json")
    data = json.loads(path.read_text())
    assert data == {"policy": type(policy).__name__, "parameters": policy.parameters()}
    loaded = type(policy).load(path)
    assert loaded == policy and loaded.parameters() != type(policy)().parameters()


def test_load_refuses_another_policy_class(tmp_path):
    path = GoToGoalPolicy().save(tmp_path / "goal.json")
    with pytest.raises(ValueError, match="holds policy 'GoToGoalPolicy', not 'ORCAPolicy'"):
        ORCAPolicy.load(path)


def test_unknown_policy_name_lists_the_known_ones():
    with pytest.raises(ValueError, match="unknown policy 'td3'; known policies: goal, orca"):
        make_policy("td3")
