"""``cbfqp export``: the ONNX graph of a policy gives torch's physical actions within 1e-5 (the
shipped policy and a tiny one of each input kind), for any batch size; it carries its metadata;
bad input is one line and exit status 2; :class:`cbfqp.onnx_policy.OnnxPolicy` refuses a
malformed observation."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import onnx
import pytest

from cbfqp.exceptions import InputError
from cbfqp.onnx_policy import OnnxPolicy
from models.experiments.cli import main
from models.experiments.export import (
    CHECK_BATCH,
    ONNX_FORMAT,
    TOLERANCE,
    check_observations,
    export_onnx,
)
from models.rl.networks import Actor, NetConfig
from models.rl.policy import TD3Policy

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "models" / "checkpoints" / "td3_rl_cbf_joint.pt"

TINY: dict[str, NetConfig] = {
    "costmap 2d": NetConfig(frames=2, channels=(2, 2, 2), embed=4, hidden=(8,)),
    "costmap 3d": NetConfig(frames=3, pool=4, channels=(2, 2), conv="3d", embed=4, hidden=(8,)),
    "scan": NetConfig(
        inputs="scan", frames=2, beams=40, scan_channels=(3, 3), scan_hidden=8, hidden=(8,)
    ),
}


@pytest.fixture(scope="module")
def shipped(tmp_path_factory: pytest.TempPathFactory) -> tuple[TD3Policy, Path]:
    path = tmp_path_factory.mktemp("export") / "policy.onnx"
    assert main(["export", str(SHIPPED), "--onnx", str(path)]) == 0
    return TD3Policy.load(SHIPPED), path


def _tiny(net: NetConfig, seed: int = 0) -> TD3Policy:
    import torch

    torch.manual_seed(seed)
    return TD3Policy(Actor(net).eval(), net)


@pytest.mark.parametrize("batch", [1, 8])
def test_the_shipped_policy_matches_torch_at_any_batch_size(
    shipped: tuple[TD3Policy, Path], batch: int
) -> None:
    policy, path = shipped
    obs = check_observations(policy.net, batch, seed=7)
    action = OnnxPolicy(path).act(obs)
    assert action.shape == (batch, 2)
    np.testing.assert_allclose(action, policy.act(obs), rtol=0, atol=TOLERANCE)


def test_one_robot_without_the_batch_axis(shipped: tuple[TD3Policy, Path]) -> None:
    policy, path = shipped
    obs = check_observations(policy.net, 1, seed=3)
    one = {key: value[0] for key, value in obs.items()}
    np.testing.assert_allclose(OnnxPolicy(path).act(one), policy.act(obs)[0], atol=TOLERANCE)


@pytest.mark.parametrize("kind", list(TINY))
def test_a_tiny_policy_of_each_input_kind_matches_torch(tmp_path: Path, kind: str) -> None:
    policy = _tiny(TINY[kind])
    error = export_onnx(policy, tmp_path / "tiny.onnx")
    assert error <= TOLERANCE
    runtime = OnnxPolicy(tmp_path / "tiny.onnx")
    assert list(runtime.inputs) == [policy.net.inputs, "velocity", "goal"]
    for batch in (1, 8):
        obs = check_observations(policy.net, batch, seed=11)
        np.testing.assert_allclose(runtime.act(obs), policy.act(obs), rtol=0, atol=TOLERANCE)


def test_the_graph_documents_its_interface(shipped: tuple[TD3Policy, Path]) -> None:
    import hashlib

    policy, path = shipped
    model = onnx.load(str(path))
    assert "PHYSICAL units" in model.doc_string and "robot frame" in model.doc_string
    meta = OnnxPolicy(path).metadata
    assert meta["format"] == ONNX_FORMAT and meta["method"] == policy.method == "rl_cbf_joint"
    assert json.loads(meta["net"])["frames"] == policy.net.frames
    assert json.loads(meta["action_low"]) == [0.0, -1.5]
    assert json.loads(meta["action_high"]) == [1.0, 1.5]
    assert meta["source_sha256"] == hashlib.sha256(SHIPPED.read_bytes()).hexdigest()
    assert float(meta["max_abs_error"]) <= TOLERANCE
    inputs = {i.name: [d.dim_param or d.dim_value for d in i.type.tensor_type.shape.dim]
              for i in model.graph.input}  # fmt: skip
    assert inputs == {"costmap": ["N", 4, 64, 64], "velocity": ["N", 2], "goal": ["N", 2]}


def test_the_command_prints_the_measured_error(
    shipped: tuple[TD3Policy, Path], capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    assert main(["export", str(SHIPPED), "--onnx", str(tmp_path / "a" / "p.onnx")]) == 0
    line = capsys.readouterr().out.strip()
    assert f"over {CHECK_BATCH} observations" in line and "max |onnxruntime - torch|" in line


def _refused(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    with pytest.raises(SystemExit) as exc:
        main(["export", *argv])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("cbfqp export"), err
    return err


def test_bad_input_is_one_line_and_exit_status_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = str(tmp_path / "p.onnx")
    assert "not found" in _refused([str(tmp_path / "missing.pt"), "--onnx", out], capsys)
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a policy")
    _refused([str(garbage), "--onnx", out], capsys)
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert "not a directory" in _refused([str(SHIPPED), "--onnx", str(blocker / "p.onnx")], capsys)
    assert "is a directory" in _refused([str(SHIPPED), "--onnx", str(tmp_path)], capsys)
    _refused([str(SHIPPED)], capsys)  # --onnx is required
    assert not (tmp_path / "p.onnx").exists()


def test_a_failed_check_writes_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """The check compares against TD3Policy.act: a torch side that drifts is caught."""
    act = TD3Policy.act
    monkeypatch.setattr(TD3Policy, "act", lambda self, obs: act(self, obs) + 1e-3)
    err = _refused([str(SHIPPED), "--onnx", str(tmp_path / "p.onnx")], capsys)
    assert "differ from torch's by 0.001" in err
    assert list(tmp_path.iterdir()) == []


def test_the_runtime_refuses_a_malformed_observation(shipped: tuple[TD3Policy, Path]) -> None:
    policy, path = shipped
    runtime = OnnxPolicy(path)
    obs = check_observations(policy.net, 4)
    with pytest.raises(InputError, match="obs has no 'goal'"):
        runtime.act({k: v for k, v in obs.items() if k != "goal"})
    bad_shapes = {
        "costmap": obs["costmap"][:, :3],  # 3 frames, the policy stacks 4
        "velocity": obs["velocity"][:3],  # another batch size
        "goal": obs["goal"][:, :1],
    }
    for key, value in bad_shapes.items():
        with pytest.raises(InputError, match=f"obs\\['{key}'\\] has the wrong shape"):
            runtime.act(obs | {key: value})
    with pytest.raises(InputError, match="NaN or inf"):
        runtime.act(obs | {"velocity": np.full((4, 2), np.nan, np.float32)})
    with pytest.raises(InputError, match="not a numeric array"):
        runtime.act(obs | {"goal": [["a", "b"]] * 4})
    with pytest.raises(FileNotFoundError):
        OnnxPolicy(path.with_name("missing.onnx"))
    with pytest.raises(InputError, match="not an ONNX model"):
        OnnxPolicy(SHIPPED)


def test_the_runtime_names_the_install_when_onnxruntime_is_missing(
    shipped: tuple[TD3Policy, Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "onnxruntime", None)  # import onnxruntime: ImportError
    with pytest.raises(ImportError, match=r"pip install 'cbfqp\[onnx\]'"):
        OnnxPolicy(shipped[1])
