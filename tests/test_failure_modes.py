"""Failure-mode classification of timed-out robots, and the report over evaluation logs."""

from __future__ import annotations

import json

import numpy as np

from models.experiments.evaluation import evaluate
from models.experiments.failure_modes import classify_timeout, deadlock_holder, failure_modes, main
from models.experiments.methods import build_method

T = 150  # 15 s of steps


def test_a_robot_that_waits_is_a_deadlock():
    actions = np.tile([0.01, 0.4], (T, 1))
    assert classify_timeout(actions, np.ones(T)) == "deadlock"


def test_a_filter_flipping_the_turn_every_step_is_an_oscillation():
    actions = np.stack([np.full(T, 0.3), np.where(np.arange(T) % 4 < 2, 0.8, -0.8)], axis=1)
    assert classify_timeout(actions, np.ones(T)) == "oscillation"
    # the same flips from the policy alone (the filter did not act) are not the filter's
    assert classify_timeout(actions, np.zeros(T)) == "wandering"


def test_without_a_filter_the_policy_flipping_its_turn_is_an_oscillation():
    actions = np.stack([np.full(T, 0.3), np.where(np.arange(T) % 4 < 2, 0.8, -0.8)], axis=1)
    assert classify_timeout(actions, None) == "oscillation"
    assert classify_timeout(np.tile([0.5, 0.6], (T, 1)), None) == "wandering"
    assert classify_timeout(np.tile([0.0, 0.6], (T, 1)), None) == "deadlock"


def test_a_robot_driving_a_steady_arc_is_wandering():
    actions = np.tile([0.5, 0.6], (T, 1))
    assert classify_timeout(actions, np.ones(T)) == "wandering"


def test_only_the_last_window_counts():
    early_stop = np.concatenate([np.tile([0.0, 0.0], (T, 1)), np.tile([0.6, 0.0], (T, 1))])
    assert classify_timeout(early_stop, np.zeros(2 * T)) == "wandering"


def test_a_deadlock_is_held_by_the_policy_that_asks_to_wait_or_by_the_filter_that_stops_it():
    assert deadlock_holder(np.tile([0.02, 0.3], (T, 1))) == "policy"
    assert deadlock_holder(np.tile([0.8, 0.0], (T, 1))) == "filter"
    # judged over the last window only: a policy that drove, then asked to wait
    drove_then_waited = np.concatenate([np.tile([0.8, 0.0], (T, 1)), np.tile([0.0, 0.0], (T, 1))])
    assert deadlock_holder(drove_then_waited) == "policy"


def test_report_counts_every_robot_episode_of_an_evaluation(tmp_path, capsys):
    built = build_method("goal+cbf")
    out = tmp_path / "eval"
    evaluate(built.policy, "dense_4", [0, 1], env_wrapper=built.env_wrapper, out_dir=out,
             progress=False, time_limit_s=3.0)  # fmt: skip
    (record,) = failure_modes(tmp_path)
    assert record["robot_episodes"] == 8
    classified = sum(record["timeouts"].values()) + sum(record["collisions"].values())
    assert record["success"] + classified == 8 and "unclassified" not in record["timeouts"]
    assert main([str(tmp_path)]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1]) == [record]


def test_report_splits_deadlocks_by_who_holds_the_robot(tmp_path):
    # one round, three timed-out robots: the filter stops 0, robot 1's policy waits, 2 wanders
    nominal = np.zeros((T, 3, 2))
    nominal[:, 0] = [0.8, 0.0]
    nominal[:, 2] = [0.5, 0.6]
    action = nominal.copy()
    action[:, 0] = [0.0, 0.0]
    robots = [
        {"robot": k, "success": False, "collision": False, "collision_kind": None, "timeout": True}
        for k in range(3)
    ]
    log = {"nominal": nominal.tolist(), "action": action.tolist(),
           "intervention": np.abs(action - nominal).sum(axis=2).tolist()}  # fmt: skip
    episodes = tmp_path / "dense_4" / "episodes"
    episodes.mkdir(parents=True)
    (episodes / "seed_0000.json").write_text(
        json.dumps({"episode": {"robots": robots, "steps_log": log}})
    )
    (record,) = failure_modes(tmp_path)
    assert record["timeouts"] == {"deadlock": 2, "wandering": 1}
    assert record["deadlocks_held_by"] == {"filter": 1, "policy": 1}


class _WaitOrDrive:
    """Robot 0 waits, the others ask for more than the top speed (clipped by the env)."""

    def reset(self, env):
        self.n = env.unwrapped.core.num_robots

    def act(self, obs):
        action = np.tile([3.0, 0.0], (self.n, 1))
        action[0] = [0.0, 0.0]
        return action


def test_unfiltered_rounds_log_the_executed_action_and_are_classified(tmp_path):
    out = tmp_path / "eval"
    result = evaluate(_WaitOrDrive(), "empty_8", [0], out_dir=out, progress=False,
                      time_limit_s=2.0)  # fmt: skip
    log = result.episodes[0].steps_log
    assert "nominal" not in log and "status" not in log
    assert log["action"].shape == (20, 8, 2)
    assert np.all(log["action"][:, 0] == 0.0) and np.all(log["action"][:, 1:, 0] == 1.0)
    (record,) = failure_modes(tmp_path)
    assert "unclassified" not in record["timeouts"]
    assert record["timeouts"]["deadlock"] == 1 and record["deadlocks_held_by"] == {"policy": 1}
    assert record["timeouts"]["wandering"] == 8 - 1 - sum(record["collisions"].values())
