"""Gymnasium and PettingZoo API conformance, registration and rendering."""

import importlib.metadata
import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test

import envs

# Gymnasium's check_env always warns that a wrapped env (as returned by gymnasium.make) differs
# from its unwrapped version; that one message is by design, every other warning is an error.
WRAPPED_NOTE = ".*is different from the unwrapped version"


@pytest.mark.parametrize("scenario", ["sparse_4", "empty_8"])
def test_check_env_unwrapped_no_warnings(scenario):
    env = gymnasium.make(envs.GYM_ENV_ID, scenario=scenario)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)


def test_check_env_direct_instance_no_warnings():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(envs.MultiRobotNavGymEnv("dense_4", lidar_noise_std=0.01), skip_render_check=True)


def test_check_env_through_make_no_other_warnings():
    env = gymnasium.make(envs.GYM_ENV_ID, scenario="circle_crossing", num_robots=5)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warnings.filterwarnings("ignore", message=WRAPPED_NOTE)
        check_env(env)
    assert env.unwrapped.core.num_robots == 5


@pytest.mark.parametrize("scenario", ["sparse_4", "dense_4", "empty_8", "circle_crossing"])
def test_parallel_api(scenario):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        parallel_api_test(envs.MultiRobotNavEnv(scenario), num_cycles=1000)


def test_registration_is_idempotent_and_entry_point_resolves():
    envs.register_envs()
    envs.register_envs()
    assert envs.GYM_ENV_ID in gymnasium.registry
    eps = importlib.metadata.entry_points(group="gymnasium.envs")
    (ep,) = [e for e in eps if e.name == "cbfqp"]
    assert ep.value == "envs:register_envs" and ep.load() is envs.register_envs
    env = gymnasium.make("envs:" + envs.GYM_ENV_ID, scenario="empty_8")
    assert env.unwrapped.core.num_robots == 8


def test_spaces_and_bounds():
    env = envs.MultiRobotNavGymEnv("sparse_4")
    assert env.action_space.shape == (4, 2)
    np.testing.assert_array_equal(env.action_space.low[0], [0.0, -1.5])
    np.testing.assert_array_equal(env.action_space.high[0], [1.0, 1.5])
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    for key, value in obs.items():
        assert value.dtype == np.float32, key
    pz = envs.MultiRobotNavEnv("sparse_4")
    assert pz.observation_space("robot_0") is pz.observation_space("robot_0")
    assert pz.action_space("robot_1").shape == (2,)


def test_render_rgb_array():
    env = envs.MultiRobotNavGymEnv("sparse_4", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    pz = envs.MultiRobotNavEnv("empty_8", render_mode="rgb_array")
    pz.reset(seed=0)
    assert pz.render().dtype == np.uint8
    assert envs.MultiRobotNavGymEnv("sparse_4").render() is None
    with pytest.raises(ValueError, match="render_mode"):
        envs.MultiRobotNavGymEnv("sparse_4", render_mode="human")


def test_reset_options_place_robots():
    env = envs.MultiRobotNavGymEnv("empty_8", num_robots=2)
    starts = np.array([[2.0, 2.0], [8.0, 8.0]])
    goals = np.array([[8.0, 2.0], [2.0, 8.0]])
    obs, _ = env.reset(seed=0, options={"starts": starts, "goals": goals, "headings": [0.0, 0.0]})
    np.testing.assert_array_equal(env.unwrapped.core.positions, starts)
    np.testing.assert_allclose(obs["goal"], [[6.0, 0.0], [-6.0, 0.0]])
    with pytest.raises(ValueError, match="starts"):
        env.reset(options={"starts": np.zeros((3, 2))})


def test_overrides_are_routed():
    env = envs.MultiRobotNavGymEnv(
        "sparse_4", num_robots=3, time_limit_s=5.0, reward={"arrival_bonus": 3.0}, num_beams=90
    )
    core = env.unwrapped.core
    assert core.num_robots == 3 and core.max_steps == 50 and core.num_beams == 90
    assert core.reward_config.arrival_bonus == 3.0
    assert env.observation_space["scan"].shape == (3, 4, 90)
    with pytest.raises(ValueError, match="unknown field"):
        envs.MultiRobotNavGymEnv("sparse_4", lidar_nois_std=0.1)
