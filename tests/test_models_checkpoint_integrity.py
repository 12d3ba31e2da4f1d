"""World-model checkpoint integrity: checksum, finite weights, corrupted and truncated files."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest
import torch

from models.world.world_model import (
    CHECKPOINT_VERSION,
    DEFAULT_CHECKPOINT,
    CheckpointError,
    DeepWorldModel,
    load_checkpoint,
    save_checkpoint,
)

SHIPPED = [DEFAULT_CHECKPOINT, DEFAULT_CHECKPOINT.with_name("world_model_a.pt")]
WEIGHT = "fuse.0.weight"  # a float32 conv weight present in both variants


def _blob(path: Path) -> dict:
    return torch.load(path, map_location="cpu", weights_only=True)


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_shipped_checkpoints_carry_a_checksum_and_load(path: Path) -> None:
    blob = _blob(path)
    assert blob["version"] == CHECKPOINT_VERSION
    assert isinstance(blob["checksum"], str) and len(blob["checksum"]) == 64
    net, loaded = load_checkpoint(path)
    assert loaded["checksum"] == blob["checksum"]
    for name, tensor in net.state_dict().items():
        assert torch.equal(tensor, blob["state_dict"][name])
    assert DeepWorldModel.load(path).variant == blob["config"]["variant"]


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_non_finite_weight_is_rejected_naming_the_tensor(tmp_path: Path, value: float) -> None:
    net, blob = load_checkpoint(DEFAULT_CHECKPOINT)
    with torch.no_grad():
        net.get_parameter(WEIGHT).view(-1)[7] = value
    path = tmp_path / "nan.pt"
    save_checkpoint(path, net, blob["meta"])  # a valid checksum over the bad weights
    with pytest.raises(CheckpointError, match=rf"'{WEIGHT}' has non-finite values"):
        load_checkpoint(path)
    with pytest.raises(CheckpointError, match="non-finite"):
        DeepWorldModel.load(path)


def test_flipped_weight_byte_under_the_old_checksum_is_a_mismatch(tmp_path: Path) -> None:
    blob = _blob(DEFAULT_CHECKPOINT)
    weight = blob["state_dict"][WEIGHT].clone()
    assert weight.dtype == torch.float32
    raw = weight.view(-1).view(torch.uint8)
    high = 3 if sys.byteorder == "little" else 0  # the sign / exponent byte of element 0
    raw[high] = raw[high] ^ 0xFF
    assert torch.isfinite(weight).all()  # still finite: only the checksum can catch it
    assert not torch.equal(weight, blob["state_dict"][WEIGHT])
    path = tmp_path / "flipped.pt"
    torch.save({**blob, "state_dict": {**blob["state_dict"], WEIGHT: weight}}, path)
    with pytest.raises(CheckpointError, match="checksum mismatch: the weights are corrupted"):
        load_checkpoint(path)


def test_missing_or_non_str_checksum_is_a_mismatch(tmp_path: Path) -> None:
    blob = _blob(DEFAULT_CHECKPOINT)
    path = tmp_path / "no_checksum.pt"
    for bad in ({k: v for k, v in blob.items() if k != "checksum"}, {**blob, "checksum": 0}):
        torch.save(bad, path)
        with pytest.raises(CheckpointError, match="checksum mismatch"):
            load_checkpoint(path)


def test_state_dict_that_is_not_named_tensors_is_rejected(tmp_path: Path) -> None:
    blob = _blob(DEFAULT_CHECKPOINT)
    path = tmp_path / "odd.pt"
    torch.save({**blob, "state_dict": {WEIGHT: [1.0, 2.0]}}, path)
    with pytest.raises(CheckpointError, match="not a dict of named tensors"):
        load_checkpoint(path)


def test_old_version_without_checksum_is_refused(tmp_path: Path) -> None:
    blob = _blob(DEFAULT_CHECKPOINT)
    old = {k: v for k, v in blob.items() if k != "checksum"} | {"version": 2}
    path = tmp_path / "v2.pt"
    torch.save(old, path)
    with pytest.raises(CheckpointError, match=f"version 2, this code reads {CHECKPOINT_VERSION}"):
        load_checkpoint(path)


def test_corrupted_file_bytes_raise_checkpoint_error_or_load_intact(tmp_path: Path) -> None:
    data = DEFAULT_CHECKPOINT.read_bytes()
    original = _blob(DEFAULT_CHECKPOINT)["state_dict"]
    path = tmp_path / "corrupt.pt"
    middle = len(data) // 2
    path.write_bytes(
        data[:middle] + bytes(b ^ 0xFF for b in data[middle : middle + 16]) + data[middle + 16 :]
    )
    with pytest.raises(CheckpointError):
        load_checkpoint(path)
    # Single flipped bytes across the file: a clear CheckpointError, or (a flip outside the
    # weights, e.g. zip padding or metadata) the exact original weights; never another error.
    rejected = 0
    for i in range(0, len(data), 61):
        path.write_bytes(data[:i] + bytes([data[i] ^ 0xFF]) + data[i + 1 :])
        try:
            net, _ = load_checkpoint(path)
        except CheckpointError:
            rejected += 1
            continue
        for name, tensor in net.state_dict().items():
            assert torch.equal(tensor, original[name]), (i, name)
    assert rejected > 0


@pytest.mark.parametrize("fraction", [0.0, 0.01, 0.25, 0.5, 0.9, 0.999])
def test_truncated_file_raises_checkpoint_error(tmp_path: Path, fraction: float) -> None:
    data = DEFAULT_CHECKPOINT.read_bytes()
    path = tmp_path / "truncated.pt"
    path.write_bytes(data[: int(len(data) * fraction)])
    with pytest.raises(CheckpointError, match="not a readable torch checkpoint"):
        load_checkpoint(path)
