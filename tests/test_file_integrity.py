"""Every file the project loads refuses code, corruption and bad fields with one-line
CheckpointErrors: TD3 policies, training checkpoints (``state.pt``) and the replay memory."""

from __future__ import annotations

import builtins
import copy
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from cbfqp import FilterConfig
from models.checkpoint import CheckpointError, tree_checksum
from models.experiments.methods import policy_method
from models.rl.networks import Actor, NetConfig, TwinCritic
from models.rl.policy import POLICY_VERSION, TD3Policy
from models.rl.replay import Field, ReplayBuffer
from models.rl.td3 import TD3, TD3Config
from models.rl.train import (
    EPISODE_COLUMNS,
    FILTERED,
    TrainConfig,
    config_json,
    load_checkpoint,
    save_checkpoint,
)

ROOT = Path(__file__).resolve().parents[1]


def _tracked_policies() -> list[str]:
    """Every TD3 policy file git tracks (``policy.pt`` under ``results/``, the shipped
    checkpoint); the files of a checkout without git history: those on disk."""
    try:
        listed = subprocess.run(
            ["git", "ls-files", "-z", "--", "results/**/policy.pt", "models/checkpoints/td3_*.pt"],
            cwd=ROOT, capture_output=True, check=True,
        ).stdout.decode().split("\0")  # fmt: skip
    except (OSError, subprocess.CalledProcessError):
        listed = [
            str(p.relative_to(ROOT))
            for p in [*ROOT.glob("results/**/policy.pt"), *ROOT.glob("models/checkpoints/td3_*.pt")]
        ]
    return sorted(str(ROOT / name) for name in listed if name and (ROOT / name).exists())


COMMITTED = _tracked_policies()
NET = NetConfig(grid=16, channels=(4,), hidden=(8,), embed=4)  # a few hundred weights
CONFIG = {"method": "rl_cbf_joint", "layer": "single", "world_model": "quasi_static"}
INFO = {"method": "rl_cbf_joint", "episodes": 3, "config": CONFIG}


class Evil:
    """Unpickling this runs code: it writes ``marker``."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (builtins.exec, (f"open({str(self.marker)!r}, 'w').write('ran')",))


def _policy_file(path: Path, info: dict | None = None) -> Path:
    torch.manual_seed(0)
    return TD3Policy(Actor(NET), NET, INFO if info is None else info).save(path)


def _blob(path: Path) -> dict:
    return torch.load(path, map_location="cpu", weights_only=True)


def _save_with_checksum(blob: dict, path: Path) -> Path:
    """The blob with a valid checksum: only the field validation can refuse it."""
    body = {k: v for k, v in blob.items() if k != "checksum"}
    torch.save({**body, "checksum": tree_checksum(body)}, path)
    return path


def _flip_high_byte(tensor: torch.Tensor, index: int = 0) -> torch.Tensor:
    """A copy with the sign / exponent byte of float32 element ``index`` inverted."""
    flipped = tensor.clone()
    raw = flipped.view(-1).view(torch.uint8)
    high = 4 * index + (3 if sys.byteorder == "little" else 0)
    raw[high] = raw[high] ^ 0xFF
    return flipped


# --------------------------------------------------------------------------- policies
def test_policy_round_trips_with_a_version_and_checksum(tmp_path):
    path = _policy_file(tmp_path / "p.pt")
    blob = _blob(path)
    assert blob["version"] == POLICY_VERSION and len(blob["checksum"]) == 64
    policy = TD3Policy.load(path)
    assert policy.net == NET and policy.info == INFO
    for name, tensor in policy.actor.state_dict().items():
        assert torch.equal(tensor, blob["actor"][name])


@pytest.mark.parametrize("field", ["method", "config", "episodes", "net", "actor", "version"])
def test_pickled_object_in_any_policy_field_runs_no_code(tmp_path, field):
    path = _policy_file(tmp_path / "p.pt")
    marker = tmp_path / "marker"
    torch.save({**_blob(path), field: Evil(marker)}, tmp_path / "evil.pt")
    with pytest.raises(CheckpointError, match=r"pickled Python object \(exec\)") as err:
        TD3Policy.load(tmp_path / "evil.pt")
    assert "\n" not in str(err.value) and str(tmp_path / "evil.pt") in str(err.value)
    with pytest.raises(CheckpointError, match="pickled"):
        policy_method(tmp_path / "evil.pt")
    assert not marker.exists()


def test_cli_evaluate_of_a_pickled_policy_exits_2_without_running_it(tmp_path, capsys):
    from models.experiments.cli import main

    path = _policy_file(tmp_path / "p.pt")
    marker = tmp_path / "marker"
    torch.save({**_blob(path), "method": Evil(marker)}, tmp_path / "evil.pt")
    argv = ["evaluate", "--policy", str(tmp_path / "evil.pt"), "--out", str(tmp_path / "out"),
            "--no-gif", "--no-progress"]  # fmt: skip
    assert main(argv) == 2
    assert not marker.exists()
    assert "pickled Python object" in capsys.readouterr().err


def test_flipped_float_byte_in_goal_scale_is_a_checksum_mismatch(tmp_path):
    blob = _blob(_policy_file(tmp_path / "p.pt"))
    flipped = _flip_high_byte(blob["actor"]["trunk.goal_scale"])
    assert flipped.item() == -1.25  # 5 -> -1.25, still finite
    blob["actor"]["trunk.goal_scale"] = flipped
    torch.save(blob, tmp_path / "flipped.pt")
    with pytest.raises(CheckpointError, match="checksum mismatch: the weights or the metadata"):
        TD3Policy.load(tmp_path / "flipped.pt")


@pytest.mark.parametrize(
    ("field", "value"),
    [("episodes", 4), ("method", "rl"), ("config", {**CONFIG, "layer": "cascade"}),
     ("net", {**NET.__dict__, "goal_scale": 5.5})],
)  # fmt: skip
def test_changed_metadata_is_a_checksum_mismatch(tmp_path, field, value):
    blob = _blob(_policy_file(tmp_path / "p.pt"))
    torch.save({**blob, field: value}, tmp_path / "changed.pt")
    with pytest.raises(CheckpointError, match="checksum mismatch"):
        TD3Policy.load(tmp_path / "changed.pt")


def test_single_flipped_bytes_are_refused_or_change_nothing(tmp_path):
    path = _policy_file(tmp_path / "p.pt")
    data, original = path.read_bytes(), TD3Policy.load(path)
    rejected = 0
    for i in range(0, len(data), 17):
        path.write_bytes(data[:i] + bytes([data[i] ^ 0xFF]) + data[i + 1 :])
        try:
            loaded = TD3Policy.load(path)
        except CheckpointError as exc:
            assert "\n" not in str(exc)
            rejected += 1
            continue
        assert loaded.info == original.info and loaded.net == original.net
        for name, tensor in loaded.actor.state_dict().items():
            assert torch.equal(tensor, original.actor.state_dict()[name]), (i, name)
    assert rejected > 0


@pytest.mark.parametrize(
    ("name", "value"),
    [("goal_scale", 0.0), ("goal_scale", -5.0), ("goal_scale", math.nan),
     ("goal_scale", math.inf), ("velocity_scale", (1.0, 0.0)), ("max_range", 0.0)],
)  # fmt: skip
def test_net_scale_out_of_range_is_refused(tmp_path, name, value):
    blob = _blob(_policy_file(tmp_path / "p.pt"))
    blob["net"] = {**blob["net"], name: value}
    buffer = f"trunk.{name}"
    if buffer in blob["actor"]:  # consistent with the net config: only the range is wrong
        blob["actor"][buffer] = torch.tensor(value, dtype=torch.float32)
    _save_with_checksum(blob, tmp_path / "bad.pt")
    with pytest.raises(CheckpointError, match=rf"{name}\b.*finite"):  # the net or its buffer
        TD3Policy.load(tmp_path / "bad.pt")
    with pytest.raises(ValueError, match=rf"NetConfig\.{name}"):
        NetConfig(**{name: value})


def test_input_scale_that_disagrees_with_the_net_config_is_refused(tmp_path):
    blob = _blob(_policy_file(tmp_path / "p.pt"))
    blob["actor"]["trunk.goal_scale"] = torch.tensor(2.0)
    _save_with_checksum(blob, tmp_path / "bad.pt")
    with pytest.raises(CheckpointError, match=r"trunk\.goal_scale = 2\.0 disagrees"):
        TD3Policy.load(tmp_path / "bad.pt")


@pytest.mark.parametrize("method", ["rl_cbf_joinu", 7, None, "", "RL"])
def test_unknown_method_never_loads_and_never_runs_unfiltered(tmp_path, method):
    blob = _blob(_policy_file(tmp_path / "p.pt"))
    _save_with_checksum({**blob, "method": method}, tmp_path / "bad.pt")
    with pytest.raises(CheckpointError, match="unknown training method"):
        TD3Policy.load(tmp_path / "bad.pt")
    with pytest.raises(CheckpointError, match="unknown training method"):
        policy_method(tmp_path / "bad.pt")
    with pytest.raises(ValueError, match="unknown training method"):
        TD3Policy(Actor(NET), NET, {"method": method})


def test_filtered_policy_runs_filtered_unless_the_user_says_none(tmp_path):
    path = _policy_file(tmp_path / "p.pt")
    assert policy_method(path).env_wrapper is not None
    assert policy_method(path, "none").env_wrapper is None
    _save_with_checksum({**_blob(path), "config": {**CONFIG, "method": "rl"}}, tmp_path / "x.pt")
    with pytest.raises(CheckpointError, match=r"config\.method 'rl' is not the method"):
        policy_method(tmp_path / "x.pt")


@pytest.mark.parametrize(
    ("config", "message"),
    [([1, 2], "config must be a mapping"), ("rl", "config must be a mapping"),
     ({"layer": "bogus"}, r"config\.layer: expected 'cascade' or 'single' or 'lean'"),
     ({"world_model": 3}, r"config\.world_model"), ({"typo": 1}, r"unknown field\(s\) \['typo'\]"),
     ({"filter": {"r_min": "x"}}, r"config\.filter: Barrier\.r_min must be a finite number"),
     ({"filter": {"lambda0": 1.0}}, r"config\.filter: unknown FilterConfig field\(s\)"),
     ({"filter": {"barrier": {"r_min": 0.3}}}, r"config\.filter: unknown FilterConfig"),
     ({"filter": [1]}, r"config\.filter: expected FilterConfig"),
     ({"net": {**CONFIG, "frames": 4}}, r"config\.net: unknown field"),
     ({"net": {"frames": 9}}, r"config\.net .* is not the policy's net"),
     ({"seed": torch.tensor(1)}, "config is not plain JSON data")],
)  # fmt: skip
def test_bad_config_is_a_checkpoint_error(tmp_path, config, message):
    blob = _blob(_policy_file(tmp_path / "p.pt"))
    _save_with_checksum({**blob, "config": config}, tmp_path / "bad.pt")
    with pytest.raises(CheckpointError, match=message):
        TD3Policy.load(tmp_path / "bad.pt")
    with pytest.raises(CheckpointError):
        policy_method(tmp_path / "bad.pt")


@pytest.mark.parametrize(
    ("change", "message"),
    [({"net": [1, 2]}, "net must be a mapping"),
     ({"net": {"frames": "4"}}, r"net\.frames: expected int"),
     ({"net": {"inputs": "pixels"}}, r"net\.inputs: expected 'costmap' or 'scan'"),
     ({"net": {"bogus": 1}}, r"net: unknown field"), ({"episodes": -1}, "episodes must be"),
     ({"episodes": True}, "episodes must be"), ({"extra": 1}, r"unknown field\(s\) \['extra'\]"),
     ({"actor": [1.0]}, "actor is not a dict of named tensors")],
)  # fmt: skip
def test_bad_fields_are_checkpoint_errors(tmp_path, change, message):
    blob = _blob(_policy_file(tmp_path / "p.pt"))
    _save_with_checksum({**blob, **change}, tmp_path / "bad.pt")
    with pytest.raises(CheckpointError, match=message):
        TD3Policy.load(tmp_path / "bad.pt")


def test_missing_method_or_checksum_is_refused(tmp_path):
    blob = _blob(_policy_file(tmp_path / "p.pt"))
    _save_with_checksum({k: v for k, v in blob.items() if k != "method"}, tmp_path / "a.pt")
    with pytest.raises(CheckpointError, match=r"missing field\(s\) \['method'\]"):
        TD3Policy.load(tmp_path / "a.pt")
    torch.save({k: v for k, v in blob.items() if k != "checksum"}, tmp_path / "b.pt")
    with pytest.raises(CheckpointError, match=r"missing field\(s\) \['checksum'\]"):
        TD3Policy.load(tmp_path / "b.pt")


def test_weights_that_do_not_fit_or_are_not_finite_are_refused(tmp_path):
    blob = _blob(_policy_file(tmp_path / "p.pt"))
    doubled = {k: v.double() for k, v in blob["actor"].items()}
    _save_with_checksum({**blob, "actor": doubled}, tmp_path / "f64.pt")
    with pytest.raises(CheckpointError, match=r"is torch\.float64 .* the net takes torch\.float32"):
        TD3Policy.load(tmp_path / "f64.pt")
    fewer = dict(list(blob["actor"].items())[1:])
    _save_with_checksum({**blob, "actor": fewer}, tmp_path / "fewer.pt")
    with pytest.raises(CheckpointError, match="do not fit its net: missing"):
        TD3Policy.load(tmp_path / "fewer.pt")
    name = next(iter(blob["actor"]))
    nan = {**blob["actor"], name: torch.full_like(blob["actor"][name], math.nan)}
    _save_with_checksum({**blob, "actor": nan}, tmp_path / "nan.pt")
    with pytest.raises(CheckpointError, match=f"'{name}' has non-finite values"):
        TD3Policy.load(tmp_path / "nan.pt")


@pytest.mark.parametrize("fraction", [0.0, 0.1, 0.5, 0.99])
def test_truncated_policy_is_a_checkpoint_error(tmp_path, fraction):
    data = _policy_file(tmp_path / "p.pt").read_bytes()
    (tmp_path / "cut.pt").write_bytes(data[: int(len(data) * fraction)])
    with pytest.raises(CheckpointError, match="not a readable torch checkpoint"):
        TD3Policy.load(tmp_path / "cut.pt")
    with pytest.raises(CheckpointError, match="TD3 policy not found"):
        TD3Policy.load(tmp_path / "missing.pt")


@pytest.mark.parametrize(
    ("blob", "message"),
    [({"format": "cbfqp-world-model", "version": 2}, "is not a cbfqp TD3 policy"),
     ({"version": 2}, "is not a cbfqp TD3 policy"), ([1, 2], "it holds a list"),
     ({"format": "cbfqp-td3-policy", "version": 1}, "version 1, this code reads 2; .*checksum"),
     ({"format": "cbfqp-td3-policy", "version": 3}, "version 3, this code reads 2"),
     ({"format": "cbfqp-td3-policy", "version": "2"}, "version '2', this code reads 2"),
     ({"format": "cbfqp-td3-policy", "version": 2.0}, "version 2.0, this code reads 2")],
)  # fmt: skip
def test_wrong_format_or_version_is_refused(tmp_path, blob, message):
    torch.save(blob, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match=message):
        TD3Policy.load(tmp_path / "other.pt")


def test_version_1_policy_is_refused(tmp_path):
    blob = _blob(_policy_file(tmp_path / "p.pt"))
    old = {k: v for k, v in blob.items() if k != "checksum"} | {"version": 1}
    torch.save(old, tmp_path / "v1.pt")
    with pytest.raises(CheckpointError, match="version 1 had no checksum"):
        TD3Policy.load(tmp_path / "v1.pt")


def test_save_refuses_info_it_could_not_load(tmp_path):
    with pytest.raises(ValueError, match="unknown field"):
        TD3Policy(Actor(NET), NET, {"method": "rl", "note": "x"})
    with pytest.raises(ValueError, match=r"'fdmca' takes net\.inputs = 'scan'"):
        TD3Policy(Actor(NET), NET, {"method": "fdmca"})
    scan = NetConfig(inputs="scan", frames=3, hidden=(8,), beams=40, scan_hidden=8)
    no_method = TD3Policy(Actor(scan), scan)  # reads as "rl", which takes costmaps
    with pytest.raises(ValueError, match=r"'rl' takes net\.inputs = 'costmap'"):
        no_method.save(tmp_path / "p.pt")
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("path", COMMITTED, ids=lambda p: str(Path(p).relative_to(ROOT)))
def test_committed_policies_are_version_2_and_filtered_as_trained(path):
    assert _blob(Path(path))["version"] == POLICY_VERSION
    policy = TD3Policy.load(path)
    assert (policy_method(path).env_wrapper is not None) == (policy.method in FILTERED)


@pytest.mark.parametrize("path", COMMITTED, ids=lambda p: str(Path(p).relative_to(ROOT)))
def test_committed_policies_keep_the_flat_filter_config_and_it_loads(path):
    """The stored ``filter`` is the flat form (:meth:`FilterConfig.to_flat`): it reads back to
    a FilterConfig and writes back unchanged, and a new run stores the same form."""
    stored = TD3Policy.load(path).info["config"]["filter"]
    config = FilterConfig.from_flat(stored)
    assert json.loads(json.dumps(config.to_flat())) == stored
    assert json.loads(config_json(TrainConfig(filter=config)))["filter"] == stored


# --------------------------------------------------------------------------- state.pt
def _agent(seed: int = 0) -> TD3:
    torch.manual_seed(seed)
    return TD3(Actor(NET), TwinCritic(NET), TD3Config(), seed=seed)


def _buffer() -> ReplayBuffer:
    buffer = ReplayBuffer(8, {"goal": Field((2,))}, {"reward": Field(())}, seed=1)
    slots = buffer.start({"goal": np.zeros((2, 2))})
    buffer.add(slots, {"goal": np.ones((2, 2))}, reward=np.array([0.5, -1.0]))
    return buffer


def _run(out: Path) -> Path:
    """A run folder with one checkpoint of a tiny agent; returns its state.pt."""
    row = dict.fromkeys(EPISODE_COLUMNS, 0.0)
    rng = np.random.default_rng(3).bit_generator.state
    progress = {"episode": 1, "global_step": 5, "rows": [row], "rng": rng}
    save_checkpoint(out, _agent(), _buffer(), progress)
    return out / "checkpoint" / "ep00001" / "state.pt"


def test_checkpoint_round_trips(tmp_path):
    _run(tmp_path)
    agent = _agent(seed=9)
    buffer, progress = load_checkpoint(tmp_path, agent)
    reference = _agent().state_dict()
    for name, tensor in agent.actor.state_dict().items():
        assert torch.equal(tensor, reference["actor"][name])
    assert progress["global_step"] == 5 and len(buffer) == 2


def test_pickled_object_in_state_runs_no_code(tmp_path):
    path = _run(tmp_path)
    marker = tmp_path / "marker"
    state = _blob(path)
    state["progress"]["rows"][0]["noise"] = Evil(marker)
    torch.save(state, path)
    with pytest.raises(CheckpointError, match="pickled Python object"):
        load_checkpoint(tmp_path, _agent())
    assert not marker.exists()


def test_flipped_byte_in_state_is_a_checksum_mismatch(tmp_path):
    path = _run(tmp_path)
    state = _blob(path)
    name = "q1.0.weight"
    state["agent"]["critic"][name] = _flip_high_byte(state["agent"]["critic"][name], 1)
    torch.save(state, path)
    with pytest.raises(CheckpointError, match="checksum mismatch"):
        load_checkpoint(tmp_path, _agent())


def test_state_of_older_code_or_another_version_is_refused(tmp_path):
    path = _run(tmp_path)
    state = _blob(path)
    torch.save({k: state[k] for k in ("agent", "progress", "world")}, path)
    with pytest.raises(CheckpointError, match=r"older code .* delete .*checkpoint"):
        load_checkpoint(tmp_path, _agent())
    _save_with_checksum({**state, "version": 0}, path)
    with pytest.raises(CheckpointError, match="version 0, this code reads 1"):
        load_checkpoint(tmp_path, _agent())


def test_bad_state_fields_are_checkpoint_errors(tmp_path):
    path = _run(tmp_path)
    state = _blob(path)
    nan = copy.deepcopy(state)
    name = next(iter(nan["agent"]["actor"]))
    nan["agent"]["actor"][name].view(-1)[0] = math.nan
    cases = [
        (nan, f"'agent/actor/{name}' has non-finite"),
        ({**state, "progress": {**state["progress"], "episode": -1}}, r"progress\.episode"),
        ({**state, "progress": {**state["progress"], "episode": 2}}, r"progress\.rows"),
        ({**state, "progress": {**state["progress"], "rng": {"x": 1}}}, r"progress\.rng"),
        ({**state, "world": {"net": {}}}, "deep-world-model learner state"),
        ({**state, "agent": {**state["agent"], "config": {"gamma": 0.5}}}, "does not fit"),
        ({**state, "extra": 1}, "expected"),
    ]
    for blob, message in cases:
        _save_with_checksum(blob, path)
        with pytest.raises(CheckpointError, match=message):
            load_checkpoint(tmp_path, _agent())


@pytest.mark.parametrize("pointer", ['{"dir": "../../elsewhere"}', "not json", '{"dir": 3}', "[]"])
def test_bad_latest_pointer_is_refused(tmp_path, pointer):
    _run(tmp_path)
    (tmp_path / "checkpoint" / "latest.json").write_text(pointer)
    with pytest.raises(CheckpointError, match=r"latest\.json"):
        load_checkpoint(tmp_path, _agent())


def test_truncated_state_is_refused(tmp_path):
    path = _run(tmp_path)
    path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(CheckpointError, match="not a readable torch checkpoint"):
        load_checkpoint(tmp_path, _agent())


# --------------------------------------------------------------------------- replay memory
def _replay(tmp_path: Path) -> tuple[Path, dict[str, np.ndarray]]:
    path = _buffer().save(tmp_path / "replay.npz")
    with np.load(path) as archive:
        return path, {k: archive[k] for k in archive.files}


def _resave(path: Path, arrays: dict[str, np.ndarray], checksum: bool = True) -> None:
    body = {k: v for k, v in arrays.items() if k != "checksum"}
    if checksum:
        body["checksum"] = np.array(tree_checksum(body))
    else:
        body["checksum"] = arrays["checksum"]
    np.savez(path, **body)


def test_replay_round_trips_with_a_checksum(tmp_path):
    path, arrays = _replay(tmp_path)
    assert len(str(arrays["checksum"])) == 64
    assert json.loads(str(arrays["meta"]))["format"] == "cbfqp-replay"
    loaded = ReplayBuffer.load(path)
    np.testing.assert_array_equal(loaded._data["reward"][:2], [0.5, -1.0])


def test_flipped_byte_in_replay_is_a_checksum_mismatch(tmp_path):
    path, arrays = _replay(tmp_path)
    reward = arrays["data/reward"].copy()
    reward.view(np.uint8)[3 if sys.byteorder == "little" else 0] ^= 0xFF
    _resave(path, {**arrays, "data/reward": reward}, checksum=False)
    with pytest.raises(CheckpointError, match="checksum mismatch: the arrays"):
        ReplayBuffer.load(path)


def test_pickled_object_in_replay_runs_no_code(tmp_path):
    path, arrays = _replay(tmp_path)
    marker = tmp_path / "marker"
    evil = np.empty(1, dtype=object)
    evil[0] = Evil(marker)
    np.savez(path, **arrays, evil=evil)
    with pytest.raises(CheckpointError, match="not a readable replay memory"):
        ReplayBuffer.load(path)
    assert not marker.exists()


@pytest.mark.parametrize(
    ("change", "message"),
    [({"data/reward": np.array([0.5, math.nan], dtype=np.float32)}, "non-finite"),
     ({"data/reward": np.zeros(3, dtype=np.float32)}, r"'data/reward' is float32 \[3\]"),
     ({"ends": np.full((2, 2), 99)}, "slot outside"), ({"x": np.zeros(1)}, "unknown array")],
)  # fmt: skip
def test_bad_replay_arrays_are_refused(tmp_path, change, message):
    path, arrays = _replay(tmp_path)
    _resave(path, {**arrays, **change})
    with pytest.raises(CheckpointError, match=message):
        ReplayBuffer.load(path)


def test_replay_of_older_code_bad_meta_or_truncated_is_refused(tmp_path):
    path, arrays = _replay(tmp_path)
    meta = json.loads(str(arrays["meta"]))
    old = {k: v for k, v in meta.items() if k not in ("format", "version")}
    _resave(path, {**arrays, "meta": np.array(json.dumps(old))})
    with pytest.raises(CheckpointError, match="is not a 'cbfqp-replay' file"):
        ReplayBuffer.load(path)
    bad = {**meta, "capacity": "8"}
    _resave(path, {**arrays, "meta": np.array(json.dumps(bad))})
    with pytest.raises(CheckpointError, match=r"meta\.capacity must be an integer"):
        ReplayBuffer.load(path)
    bad = {**meta, "fields": {"reward": [[], "object", False]}}
    _resave(path, {**arrays, "meta": np.array(json.dumps(bad))})
    with pytest.raises(CheckpointError, match=r"meta\.fields\.reward"):
        ReplayBuffer.load(path)
    path.write_bytes(path.read_bytes()[:200])
    with pytest.raises(CheckpointError, match="not a readable replay memory"):
        ReplayBuffer.load(path)
    with pytest.raises(CheckpointError, match="replay memory not found"):
        ReplayBuffer.load(tmp_path / "missing.npz")


def test_the_shipped_policy_is_among_the_checked_files():
    assert str(ROOT / "models" / "checkpoints" / "td3_rl_cbf_joint.pt") in COMMITTED
    assert any("/results/" in path for path in COMMITTED)
