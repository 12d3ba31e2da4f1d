"""``cbfqp evaluate --workers``: rounds in parallel processes give the very files of the serial
loop (wall times aside), and an interrupted parallel run resumes."""

from __future__ import annotations

import csv
import io
import json
import re
from importlib import resources
from pathlib import Path
from typing import Any

from models.experiments.cli import main

_WALL = "wall_time_s"


def _scenario(folder: Path, name: str) -> str:
    """The built-in scenario ``name`` with an 8 s time limit, as ``folder/<name>.toml``."""
    text = resources.files("envs").joinpath("scenarios", f"{name}.toml").read_text()
    text = re.sub(r"(?m)^time_limit_s = .*$", "time_limit_s = 8.0", text)
    path = folder / f"{name}.toml"
    path.write_text(text)
    return str(path)


def _without_wall(data: Any) -> Any:
    """``data`` (parsed JSON) without its wall-time keys, at any depth."""
    if isinstance(data, dict):
        return {k: _without_wall(v) for k, v in data.items() if k != _WALL}
    if isinstance(data, list):
        return [_without_wall(v) for v in data]
    return data


def _contents(out: Path) -> dict[str, Any]:
    """Every file under ``out`` by relative path: JSON and CSV without wall times, else bytes."""
    files: dict[str, Any] = {}
    for path in sorted(p for p in out.rglob("*") if p.is_file()):
        name = path.relative_to(out).as_posix()
        if path.suffix == ".json":
            files[name] = _without_wall(json.loads(path.read_text()))
        elif path.suffix == ".csv":
            rows = list(csv.DictReader(io.StringIO(path.read_text())))
            files[name] = [{k: v for k, v in row.items() if k != _WALL} for row in rows]
        else:
            files[name] = path.read_bytes()
    return files


def test_parallel_rounds_write_the_files_of_the_serial_loop_and_resume(tmp_path):
    scenarios = [_scenario(tmp_path, "dense_4"), _scenario(tmp_path, "circle_crossing")]
    argv = ["evaluate", "--methods", "goal", "goal+cbf", "--seeds", "3", "--no-progress"]
    argv += ["--scenarios", *scenarios]
    serial, parallel = tmp_path / "serial", tmp_path / "parallel"
    assert main([*argv, "--workers", "1", "--out", str(serial)]) == 0
    assert main([*argv, "--workers", "2", "--out", str(parallel)]) == 0
    expected = _contents(serial)
    assert (serial / "goal+cbf" / "dense_4" / "episode_seed0.gif").exists()
    assert len([n for n in expected if "/episodes/" in n]) == 2 * 2 * 3
    assert _contents(parallel) == expected

    # an interrupted parallel run: two rounds (one of them the GIF's) and every summary lost
    setup = parallel / "goal+cbf" / "dense_4"
    for name in ("episodes/seed_0000.json", "episodes/seed_0002.json", "episode_seed0.gif"):
        (setup / name).unlink()
    for path in [*parallel.rglob("summary.json"), parallel / "results.json"]:
        path.unlink()
    kept = parallel / "goal" / "circle_crossing" / "episodes" / "seed_0001.json"
    before = kept.stat().st_mtime_ns
    assert main([*argv, "--workers", "2", "--out", str(parallel)]) == 0
    assert kept.stat().st_mtime_ns == before  # a stored round is not run again
    assert _contents(parallel) == expected
