"""World-model data shards, training (loss goes down), resume after a kill, validation."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

import models.world.train_world_model as train_mod
from models.world.data import KEYS, collect_episode, load_shards, save_shard
from models.world.world_model import load_checkpoint

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def shards(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("wm_data")
    for k, (scenario, behaviour) in enumerate([("sparse_4", "goal"), ("empty_8", "random")]):
        rows = collect_episode(scenario, behaviour, seed=k, max_steps=25)
        t = len(rows["action"])
        rows["scenario"] = np.zeros(t, dtype=np.int16)
        rows["behaviour"] = np.zeros(t, dtype=np.int16)
        rows["scenario_names"] = np.array([scenario])
        save_shard(out / f"{scenario}.npz", rows)
    return out


def test_shards_round_trip(shards: Path) -> None:
    assert sorted(p.name for p in shards.iterdir()) == ["empty_8.npz", "sparse_4.npz"]
    data = load_shards(shards)
    assert set(KEYS) <= set(data)
    t = len(data["action"])
    assert data["costmap"].shape == (t, 4, 64, 64) and data["costmap"].dtype == np.uint8
    assert data["next_current"].shape == (t, 64, 64)
    assert sorted(data["scenario_names"]) == ["empty_8", "sparse_4"]
    # the simulator applies the command: next velocity == clipped action for active robots
    assert np.mean(np.all(np.isclose(data["next_velocity"], data["action"]), axis=1)) > 0.9
    # the next scan in the current frame overlaps the current map (mostly static walls)
    inter = (data["next_current"] & data["costmap"][:, -1]).sum()
    assert inter / max(data["next_current"].sum(), 1) > 0.5


def test_load_shards_skips_a_killed_writers_temp_file(shards: Path, tmp_path: Path) -> None:
    for shard in shards.iterdir():
        (tmp_path / shard.name).write_bytes(shard.read_bytes())
    (tmp_path / ".sparse_4.k1ll3d.npz").write_bytes(b"PK\x03\x04 half a zip")
    data, expected = load_shards(tmp_path), load_shards(shards)
    assert set(data) == set(expected)
    for key, values in expected.items():
        np.testing.assert_array_equal(data[key], values, err_msg=key)


def _args(data: Path, out: Path, steps: int, variant: str = "b") -> list[str]:
    return [
        "--data",
        str(data),
        "--val-data",
        str(data),
        "--out",
        str(out),
        "--steps",
        str(steps),
        "--eval-every",
        "10",
        "--batch-size",
        "8",
        "--threads",
        "1",
        "--variant",
        variant,
        "--lr",
        "3e-3",
    ]


@pytest.mark.parametrize("variant", ["a", "b"])
def test_training_lowers_loss(shards: Path, tmp_path: Path, variant: str) -> None:
    assert train_mod.main(_args(shards, tmp_path, 30, variant)) == 0
    log = [json.loads(line) for line in (tmp_path / "log.jsonl").read_text().splitlines()]
    assert log[-1]["val_loss"] < log[0]["val_loss"]
    net, blob = load_checkpoint(tmp_path / "final.pt")
    assert net.config.variant == variant and blob["meta"]["train_config"]["steps"] == 30


def test_resume_after_kill_repeats_the_run(shards: Path, tmp_path: Path, monkeypatch) -> None:
    train_mod.main(_args(shards, tmp_path / "full", 20))
    real_save = train_mod.save_checkpoint

    def save_then_die(*args, **kwargs):
        real_save(*args, **kwargs)
        raise KeyboardInterrupt

    monkeypatch.setattr(train_mod, "save_checkpoint", save_then_die)
    with pytest.raises(KeyboardInterrupt):
        train_mod.main(_args(shards, tmp_path / "killed", 20))
    monkeypatch.setattr(train_mod, "save_checkpoint", real_save)
    train_mod.main(_args(shards, tmp_path / "killed", 20))
    full, _ = load_checkpoint(tmp_path / "full" / "final.pt")
    resumed, _ = load_checkpoint(tmp_path / "killed" / "final.pt")
    for (name, a), b in zip(full.state_dict().items(), resumed.state_dict().values(), strict=True):
        torch.testing.assert_close(a, b, msg=name)


def test_validate_runs(shards: Path, tmp_path: Path) -> None:
    from models.world.validate import validate

    train_mod.main(_args(shards, tmp_path, 10))
    res = validate(
        shards, str(tmp_path / "final.pt"), None, per_scenario=20, references=("nearest", "softmin")
    )
    assert set(res) == {"sparse_4", "empty_8"}
    for per in res.values():
        assert set(per) == {"quasi_static", "deep_b_nearest", "deep_b_softmin"}
        for label, m in per.items():
            assert 0 <= m["iou"] <= 1 and 0 <= m["infeasible"] <= 1
            # softmin keeps one robot-level row: no per-cell error
            assert np.isnan(m["h_next_mae"]) if label.endswith("softmin") else m["h_next_mae"] >= 0
