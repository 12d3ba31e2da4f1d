"""TD3 navigation training: smoke runs of every method, resume, stored actions and rewards."""

from __future__ import annotations

import csv
import dataclasses

import numpy as np
import pytest
import torch

import models.rl.train as train_module
from cbfqp.actions import ActionBounds
from cbfqp.wrappers import SafetyFilterWrapper
from envs import MultiRobotNavGymEnv
from models.rl.replay import ReplayBuffer
from models.rl.td3 import normalise_action
from models.rl.train import METHODS, TrainConfig, train

SCENARIO = "train_4"
TIMING = {"env_s", "filter_s", "policy_s", "update_s"}


def _tiny(out, **overrides) -> TrainConfig:
    base = dict(
        scenario=SCENARIO, episodes=2, max_episode_steps=12, random_steps=10, batch_size=8,
        update_every=1, checkpoint_every=1, out=out, threads=1, progress=False,
    )  # fmt: skip
    return TrainConfig(**(base | overrides))


def _rows(path) -> list[dict[str, str]]:
    with open(path) as handle:
        return [{k: v for k, v in row.items() if k not in TIMING} for row in csv.DictReader(handle)]


def _buffer(out) -> ReplayBuffer:
    checkpoints = sorted((out / "checkpoint").glob("ep*"))
    return ReplayBuffer.load(checkpoints[-1] / "replay.npz")


@pytest.mark.parametrize("method", METHODS)
def test_every_method_trains_on_a_tiny_budget(tmp_path, method):
    progress = train(_tiny(tmp_path, method=method))
    assert progress["episode"] == 2 and len(_rows(tmp_path / "episodes.csv")) == 2
    policy = torch.load(tmp_path / "policy.pt", weights_only=False)
    assert policy["method"] == method and policy["format"] == "cbfqp-td3-policy"
    assert (tmp_path / "config.json").exists() and any((tmp_path / "tb").iterdir())
    assert 0 < len(_buffer(tmp_path)) <= 4 * progress["global_step"]  # active robots only


def test_resumed_run_equals_an_uninterrupted_one(tmp_path):
    straight, resumed = tmp_path / "straight", tmp_path / "resumed"
    train(_tiny(straight, episodes=3))
    train(_tiny(resumed, episodes=2))  # stops after episode 2 (the "kill")
    train(_tiny(resumed, episodes=3))  # picks up from the checkpoint
    assert _rows(straight / "episodes.csv") == _rows(resumed / "episodes.csv")
    a = torch.load(straight / "policy.pt", weights_only=False)["actor"]
    b = torch.load(resumed / "policy.pt", weights_only=False)["actor"]
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    x, y = _buffer(straight), _buffer(resumed)
    assert x.added == y.added
    np.testing.assert_array_equal(x._data["executed"], y._data["executed"])


def test_stored_executed_action_is_what_the_env_received_and_joint_reward_is_r_g_plus_r_c(
    tmp_path, monkeypatch
):
    received, infos = [], []

    class RecordingEnv(MultiRobotNavGymEnv):
        def step(self, action):
            received.append(
                (np.array(action, dtype=np.float64), ~(self.core.arrived | self.core.collided))
            )
            return super().step(action)

    class RecordingWrapper(SafetyFilterWrapper):
        def step(self, action):
            result = super().step(action)
            infos.append(result[4])
            return result

    monkeypatch.setattr(train_module, "MultiRobotNavGymEnv", RecordingEnv)
    monkeypatch.setattr(train_module, "SafetyFilterWrapper", RecordingWrapper)
    train(_tiny(tmp_path, method="rl_cbf_joint", episodes=1, random_steps=100))
    bounds = ActionBounds()
    executed = np.concatenate(
        [normalise_action(a, bounds.low, bounds.high)[m] for a, m in received]
    )
    reward = np.concatenate(
        [(i["robot_reward"] + i["cbf_r_c"])[m] for i, (_, m) in zip(infos, received, strict=True)]
    )
    buffer = _buffer(tmp_path)
    assert any(np.asarray(i["cbf_interventions"]).any() for i in infos)  # the filter acted
    np.testing.assert_allclose(buffer._data["executed"][: len(buffer)], executed, atol=1e-6)
    np.testing.assert_allclose(buffer._data["reward"][: len(buffer)], reward, rtol=1e-6)
    assert all(float(np.asarray(i["reward_terms"]["collision"]).sum()) == 0.0 for i in infos)


def test_config_is_a_typed_dataclass_with_documented_defaults():
    config = TrainConfig()
    assert config.method == "rl_cbf_joint" and config.episodes == 200
    assert dataclasses.is_dataclass(config.td3) and config.td3.policy_delay == 2


def test_trained_policy_loads_acts_in_the_box_and_round_trips(tmp_path):
    from models.policies import Policy
    from models.policies.td3 import TD3Policy

    train(_tiny(tmp_path, method="rl", episodes=1))
    policy = TD3Policy.load(tmp_path / "policy.pt")
    assert isinstance(policy, Policy) and policy.method == "rl"
    env = MultiRobotNavGymEnv(SCENARIO)
    obs, _ = env.reset(seed=3)
    actions = policy.act(obs)
    bounds = ActionBounds()
    assert actions.shape == (4, 2) and actions.dtype == np.float64
    assert np.all(actions >= bounds.low) and np.all(actions <= bounds.high)
    again = TD3Policy.load(policy.save(tmp_path / "copy.pt"))
    np.testing.assert_array_equal(again.act(obs), actions)
    with pytest.raises(ValueError, match="not a cbfqp TD3 policy"):
        torch.save({"format": "other"}, tmp_path / "bad.pt")
        TD3Policy.load(tmp_path / "bad.pt")
    blob = torch.load(tmp_path / "policy.pt", weights_only=False)
    name = next(iter(blob["actor"]))
    blob["actor"][name].view(-1)[0] = float("nan")
    torch.save(blob, tmp_path / "nan.pt")
    with pytest.raises(ValueError, match="non-finite"):
        TD3Policy.load(tmp_path / "nan.pt")
    raw = (tmp_path / "policy.pt").read_bytes()
    (tmp_path / "cut.pt").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(ValueError, match="cannot be read"):
        TD3Policy.load(tmp_path / "cut.pt")


def test_cli_trains_and_evaluates_a_policy(tmp_path, capsys):
    from cbfqp.cli import main

    run = tmp_path / "run"
    argv = ["train", "--method", "rl_cbf_refine", "--scenario", SCENARIO, "--episodes", "1",
            "--max-episode-steps", "5", "--random-steps", "5", "--batch-size", "4",
            "--threads", "1", "--no-progress", "--out", str(run)]  # fmt: skip
    assert main(argv) == 0
    assert '"episodes": 1' in capsys.readouterr().out
    out = tmp_path / "eval"
    argv = ["evaluate", "--policy", str(run / "policy.pt"), "--scenarios", "empty_8",
            "--seeds", "1", "--out", str(out), "--no-gif", "--no-progress"]  # fmt: skip
    assert main(argv) == 0
    assert (out / "rl_cbf_refine" / "empty_8" / "summary.json").exists()
    assert not (out / "goal").exists()  # --policy alone evaluates only the policy
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    assert main(["evaluate", "--policy", str(bad), "--out", str(out), "--no-gif"]) == 2
