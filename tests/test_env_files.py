"""Atomic writes: complete file or the previous one, never a truncated file or a stray temp."""

from __future__ import annotations

import os

import pytest

from envs.files import atomic_path, write_text_atomic


def test_write_text_creates_parents_and_replaces(tmp_path):
    target = tmp_path / "a" / "b" / "out.json"
    write_text_atomic(target, "one\n")
    write_text_atomic(target, "two\n")
    assert target.read_text() == "two\n"
    assert sorted(p.name for p in target.parent.iterdir()) == ["out.json"]


def test_failed_writer_keeps_the_previous_file_and_leaves_no_temp(tmp_path):
    target = tmp_path / "out.npz"
    target.write_bytes(b"previous")
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        assert tmp.suffix == ".npz" and tmp.parent == tmp_path
        tmp.write_bytes(b"half")
        raise RuntimeError("killed mid-write")
    assert target.read_bytes() == b"previous"
    assert [p.name for p in tmp_path.iterdir()] == ["out.npz"]


def test_permissions_follow_the_umask(tmp_path):
    umask = os.umask(0o022)
    try:
        path = write_text_atomic(tmp_path / "x.txt", "x")
    finally:
        os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o644


def test_csv_text_takes_mappings_and_sequences() -> None:
    from envs.files import csv_text

    text = csv_text([{"a": 1, "b": 2.5, "extra": 9}, {"a": 3}, (4, "x")], ["a", "b"])
    assert text.splitlines() == ["a,b", "1,2.5", "3,", "4,x"]


def test_json_ready_nulls_non_finite_floats_at_any_depth() -> None:
    import math

    from envs.files import json_ready

    value = {"x": math.nan, "y": [1.0, math.inf, (2, -math.inf)], "z": "nan"}
    assert json_ready(value) == {"x": None, "y": [1.0, None, [2, None]], "z": "nan"}
