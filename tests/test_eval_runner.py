"""Evaluation runner: aggregates on hand-made episodes, resume, output files, tables."""

from __future__ import annotations

import csv
import json
import math

import gymnasium as gym
import numpy as np
import pytest

import models.experiments.evaluation as evaluation
from cbfqp.safety_filter import STATUSES
from models.experiments.evaluation import EpisodeOutcome, EvaluationResult, evaluate, format_table

# Scripted final infos per seed (4 robots). Steps per episode = seed + 2.
SCRIPT = {
    0: dict(
        arrived=[True, True, False, False],
        collided=[False, False, True, False],
        collision_kind=["", "", "wall", ""],
        done_time_s=[3.0, 5.0, 1.0, math.nan],
        path_length_m=[3.0, 4.0, 1.0, 2.0],
        min_clearance_m=[0.5, 0.4, 0.0, 0.3],
        time_s=6.0,
    ),
    1: dict(
        arrived=[True, True, True, False],
        collided=[False, False, False, True],
        collision_kind=["", "", "", "robot"],
        done_time_s=[2.0, 2.0, 4.0, 1.5],
        path_length_m=[2.0, 2.0, 4.0, 1.0],
        min_clearance_m=[0.2, 0.2, 0.6, 0.0],
        time_s=4.0,
    ),
    2: dict(
        arrived=[True, True, True, True],
        collided=[False, False, False, False],
        collision_kind=["", "", "", ""],
        done_time_s=[1.0, 1.0, 1.0, 2.0],
        path_length_m=[1.0, 1.0, 1.0, 2.0],
        min_clearance_m=[1.0, 1.0, 1.0, 1.0],
        time_s=2.0,
    ),
}


# Per-step filter info of the fake env: robot 1 is moved by (0.3, 0.4), |change| = 0.5.
FILTER_INFO = dict(
    cbf_status=["unchanged", "optimal", "relaxed", "fallback"],
    cbf_r_c=np.array([0.0, -0.5, -1.0, -2.0]),
    cbf_nominal_action=np.zeros((4, 2)),
    cbf_action=np.array([[0.0, 0.0], [0.3, 0.4], [0.0, 0.0], [0.0, 0.0]]),
)


class FakeEnv:
    """Gymnasium-like team env replaying SCRIPT; ``fail_on`` raises (a killed run)."""

    def __init__(
        self,
        log: list[int],
        fail_on: int | None = None,
        interventions: bool = False,
        filter_log: bool = False,
    ):
        self.log, self.fail_on, self.interventions = log, fail_on, interventions
        self.filter_log = filter_log
        self.unwrapped = self
        self.action_space = gym.spaces.Box(-2.0, 2.0, (4, 2))

    def reset(self, *, seed: int):
        if seed == self.fail_on:
            raise KeyboardInterrupt
        self.seed, self.t = seed, 0
        self.log.append(seed)
        return {"goal": np.zeros((4, 2), np.float32)}, {}

    def step(self, action):
        assert np.asarray(action).shape == (4, 2)
        self.t += 1
        last = self.t == self.seed + 2
        info = {
            k: (np.asarray(v) if k != "collision_kind" else v) for k, v in SCRIPT[self.seed].items()
        }
        info["time_s"] = SCRIPT[self.seed]["time_s"] if last else 0.1 * self.t
        if self.interventions:
            info["cbf_interventions_total"] = np.array([1, 0, 2, 3]) * self.t
        if self.filter_log:
            info.update(FILTER_INFO, cbf_slack=np.array([0.0, 0.123456789, 1e-12, self.t]))
        terminated = last and self.seed != 0
        truncated = last and self.seed == 0
        return {"goal": np.zeros((4, 2), np.float32)}, 0.0, terminated, truncated, info

    def close(self):
        pass


class ZeroPolicy:
    """Stands still; counts its resets."""

    def __init__(self):
        self.resets = 0

    def act(self, obs):
        return np.zeros((obs["goal"].shape[0], 2))

    def reset(self, env):
        self.resets += 1


@pytest.fixture
def fake_make(monkeypatch):
    log: list[int] = []
    settings: dict = {}

    def make(scenario, env_wrapper=None, **kwargs):
        env = FakeEnv(log, **settings)
        return env_wrapper(env) if env_wrapper else env

    monkeypatch.setattr(evaluation, "make_env", make)
    return log, settings


def test_aggregates_exact(fake_make):
    policy = ZeroPolicy()
    result = evaluate(policy, "fake", seeds=range(3), progress=False, method="zero")
    assert policy.resets == 3
    s = result.summary()
    assert s["num_robot_episodes"] == 12
    assert s["success_rate"] == pytest.approx(9 / 12)
    assert s["collision_rate"] == pytest.approx(2 / 12)
    assert s["timeout_rate"] == pytest.approx(1 / 12)
    assert s["done_time_s"] == pytest.approx((6.0 + 4.0 + 2.0) / 3)
    assert s["success_time_s"] == pytest.approx((3 + 5 + 2 + 2 + 4 + 1 + 1 + 1 + 2) / 9)
    assert s["min_clearance_m"] == 0.0
    assert s["collisions_by_kind"] == {"wall": 1, "robot": 1}
    assert math.isnan(s["interventions_per_robot_episode"])
    assert [e.truncated for e in result.episodes] == [True, False, False]
    assert [e.steps for e in result.episodes] == [2, 3, 4]
    timeout = result.episodes[0].robots[3]
    assert timeout.timeout and not timeout.success and math.isnan(timeout.done_time_s)


def test_interventions_aggregated(fake_make):
    _, settings = fake_make
    settings["interventions"] = True
    s = evaluate(ZeroPolicy(), "fake", seeds=[1, 2], progress=False).summary()
    total = 6 * 3 + 6 * 4  # sum([1, 0, 2, 3]) * steps
    assert s["interventions_per_robot_episode"] == pytest.approx(total / 8)
    assert s["intervention_rate"] == pytest.approx(total / (4 * 3 + 4 * 4))


def test_outputs_and_roundtrip(fake_make, tmp_path):
    result = evaluate(ZeroPolicy(), "fake", seeds=range(3), out_dir=tmp_path, progress=False)
    data = json.loads((tmp_path / "summary.json").read_text())
    assert data["summary"]["success_rate"] == pytest.approx(0.75)
    back = EvaluationResult.from_dict(data)
    assert back.summary()["success_time_s"] == pytest.approx(result.summary()["success_time_s"])
    rows = list(csv.DictReader((tmp_path / "robots.csv").open()))
    assert len(rows) == 12 and rows[2]["collision_kind"] == "wall"
    assert sorted(p.name for p in (tmp_path / "episodes").iterdir()) == [
        "seed_0000.json",
        "seed_0001.json",
        "seed_0002.json",
    ]


def test_resume_skips_finished_seeds(fake_make, tmp_path):
    log, settings = fake_make
    settings["fail_on"] = 2
    with pytest.raises(KeyboardInterrupt):
        evaluate(ZeroPolicy(), "fake", seeds=range(3), out_dir=tmp_path, progress=False)
    assert log == [0, 1]
    settings["fail_on"] = None
    log.clear()
    result = evaluate(ZeroPolicy(), "fake", seeds=range(3), out_dir=tmp_path, progress=False)
    assert log == [2]
    assert result.summary()["success_rate"] == pytest.approx(0.75)
    log.clear()
    evaluate(ZeroPolicy(), "fake", seeds=range(3), out_dir=tmp_path, progress=False)
    assert log == []
    # A different setup in the same folder does not reuse the stored rounds.
    evaluate(ZeroPolicy(), "fake", seeds=range(3), out_dir=tmp_path, progress=False, method="x")
    assert log == [0, 1, 2]
    log.clear()
    changed = ZeroPolicy()
    changed.gain = 2.0  # other scalar settings: another setup
    evaluate(changed, "fake", seeds=range(3), out_dir=tmp_path, progress=False, method="x")
    assert log == [0, 1, 2]
    log.clear()
    evaluate(changed, "fake", seeds=[1], out_dir=tmp_path, progress=False, method="x", resume=False)
    assert log == [1]


def test_format_table(fake_make):
    a = evaluate(ZeroPolicy(), "fake", seeds=range(3), progress=False)
    b = evaluate(ZeroPolicy(), "fake", seeds=[2], progress=False)
    b.scenario = "other"
    table = format_table({"zero": [a, b], "one": a}, details=True)
    lines = table.splitlines()
    assert lines[0] == "| method | fake succ / coll / time | other succ / coll / time |"
    assert lines[2] == "| zero | 75.00% / 16.67% / 4.0 s | 100.00% / 0.00% / 2.0 s |"
    assert lines[3] == "| one | 75.00% / 16.67% / 4.0 s | - |"
    assert "8.33% / 0.000 m" in table


def test_gif_requires_out_dir():
    with pytest.raises(ValueError, match="out_dir"):
        evaluate(ZeroPolicy(), "fake", seeds=[0], record_gif_seed=0, progress=False)


def _stored(out, seed):
    return json.loads((out / "episodes" / f"seed_{seed:04d}.json").read_text())


def test_filter_log_stored_with_the_episode(fake_make, tmp_path):
    _, settings = fake_make
    settings["filter_log"] = True
    result = evaluate(ZeroPolicy(), "fake", seeds=[1, 2], out_dir=tmp_path, progress=False)
    steps = 3 + 4
    used = FILTER_INFO["cbf_status"]
    counts = {name: steps * (name in used) for name in STATUSES}
    assert result.summary()["filter_status_counts"] == counts
    assert result.episodes[0].status_counts == {name: 3 * (name in used) for name in STATUSES}

    stored = _stored(tmp_path, 2)["episode"]
    log = stored["steps_log"]
    assert log["status_names"] == list(STATUSES)
    assert log["status"] == [[STATUSES.index(name) for name in used]] * 4
    assert log["slack"][0] == [0.0, 0.1235, 0.0, 1.0]  # 4 significant digits, 1e-12 -> 0
    assert log["intervention"] == [[0.0, 0.5, 0.0, 0.0]] * 4
    assert "clearance_m" not in log  # the fake env has no NavCore

    back = EpisodeOutcome.from_dict(stored)
    assert back.steps_log["status"].tolist() == [FILTER_INFO["cbf_status"]] * 4
    np.testing.assert_array_equal(
        back.steps_log["action"], np.stack([FILTER_INFO["cbf_action"]] * 4)
    )
    assert back.to_dict() == result.episodes[1].to_dict()

    summary = json.loads((tmp_path / "summary.json").read_text())
    assert "steps_log" not in json.dumps(summary)
    assert summary["summary"]["filter_status_counts"] == counts
    assert EvaluationResult.from_dict(summary).summary()["filter_status_counts"]["relaxed"] == 7


def test_resume_from_episode_files_without_log(fake_make, tmp_path):
    log, settings = fake_make
    evaluate(ZeroPolicy(), "fake", seeds=[1], out_dir=tmp_path, progress=False)
    record = _stored(tmp_path, 1)
    assert set(record["episode"]["steps_log"]) == {"action"}  # no filter: the executed action
    assert record["episode"]["status_counts"] == {}
    settings["filter_log"] = True
    evaluate(ZeroPolicy(), "fake", seeds=[2], out_dir=tmp_path, progress=False)
    for seed in (1, 2):  # made into files written before logs existed
        old = _stored(tmp_path, seed)
        del old["episode"]["steps_log"], old["episode"]["status_counts"]
        (tmp_path / "episodes" / f"seed_000{seed}.json").write_text(json.dumps(old))
    log.clear()
    result = evaluate(ZeroPolicy(), "fake", seeds=[1, 2], out_dir=tmp_path, progress=False)
    assert log == []
    assert [e.steps_log for e in result.episodes] == [None, None]
    assert result.summary()["filter_status_counts"] == {}
    assert result.summary()["success_rate"] == pytest.approx(7 / 8)


def test_filter_log_of_a_real_episode(tmp_path):
    from cbfqp.wrappers import SafetyFilterWrapper
    from models.policies.go_to_goal import GoToGoalPolicy

    result = evaluate(
        GoToGoalPolicy(),
        "empty_8",
        seeds=[0],
        env_wrapper=SafetyFilterWrapper,
        out_dir=tmp_path,
        progress=False,
        time_limit_s=2.0,
    )
    episode = EpisodeOutcome.from_dict(_stored(tmp_path, 0)["episode"])
    log, steps = episode.steps_log, episode.steps
    assert steps == 20 and episode.to_dict() == result.episodes[0].to_dict()
    assert set(log) == {
        "status",
        "slack",
        "r_c",
        "nominal",
        "action",
        "intervention",
        "clearance_m",
    }
    for key in ("status", "slack", "r_c", "intervention", "clearance_m"):
        assert log[key].shape == (steps, 8), key
    assert log["nominal"].shape == log["action"].shape == (steps, 8, 2)
    assert set(log["status"].ravel()) <= set(STATUSES)
    change = np.linalg.norm(log["action"] - log["nominal"], axis=-1)
    np.testing.assert_allclose(log["intervention"], change, rtol=2e-3, atol=2e-3)
    assert np.all(log["intervention"][log["status"] == "unchanged"] < 1e-6)
    assert sum(episode.status_counts.values()) == steps * 8
    # per-step clearances never fall below the episode minimum (which also counts the reset)
    episode_min = np.array([r.min_clearance_m for r in episode.robots])
    assert np.all(log["clearance_m"].min(axis=0) >= episode_min - 1e-3)
    collided = [r.collision for r in episode.robots]
    assert (log["clearance_m"].min(axis=0) <= 0).tolist() == collided
