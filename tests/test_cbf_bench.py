"""Smoke tests of ``cbfqp bench env|filter|solvers|world|scale|safety-layers|td3-update
--quick`` and of the shared output options (``--json PATH``, ``--write-docs``). They check what
the benches compute, never how fast: timings depend on the machine's load."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from cbfqp import solvers
from models.experiments.bench import filter as filter_bench
from models.experiments.bench.__main__ import command_line, main
from models.experiments.bench.report import begin_marker, end_marker, replace_section


@pytest.fixture(autouse=True)
def _restore_torch_threads():
    """The benches set torch's thread count for the process; put it back."""
    threads = torch.get_num_threads()
    yield
    torch.set_num_threads(threads)


def last_json(out: str) -> tuple[dict, str]:
    """The JSON object of the last line of ``out`` and the text above it."""
    lines = out.strip().splitlines()
    return json.loads(lines[-1]), "\n".join(lines[:-1])


def test_solver_bench_quick(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["solvers", "--quick"]) == 0
    results, text = last_json(capsys.readouterr().out)
    assert "| backend |" in text
    assert results["meta"]["quick"] and results["meta"]["qps"] > 0
    assert set(solvers.available()) <= set(results["backends"])
    for name in solvers.EXACT:
        if name in results["backends"]:
            assert results["backends"][name]["max_action_disagreement"] <= 1e-6
    cmp = results["qp_vs_alm"]
    assert cmp["batches"] > 0 and cmp["alm"]["max_violation_m"] <= 1e-4
    assert cmp["qp_relin0"]["alm_time_ratio"] > 0  # a ratio of two timings, whichever is faster


def test_anchor_path_is_the_option_else_the_env_var_else_the_default(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.delenv(filter_bench.ANCHOR_ENV, raising=False)
    assert filter_bench.anchor_path() == filter_bench.ANCHOR_PATH
    monkeypatch.setenv(filter_bench.ANCHOR_ENV, str(tmp_path / "env.py"))
    assert filter_bench.anchor_path() == tmp_path / "env.py"
    assert filter_bench.anchor_path(tmp_path / "given.py") == tmp_path / "given.py"
    assert filter_bench.anchor(tmp_path / "given.py") is None  # no file: no anchor


@pytest.mark.parametrize("anchor", ["shared", "missing"])
def test_filter_bench_quick(
    anchor: str, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch,
    tmp_path: Path,
) -> None:  # fmt: skip
    monkeypatch.delenv(filter_bench.ANCHOR_ENV, raising=False)
    path = filter_bench.ANCHOR_PATH if anchor == "shared" else tmp_path / "proto_filter.py"
    if not path.is_file() and anchor == "shared":
        pytest.skip(f"no timing anchor at {path}")
    assert main(["filter", "--quick", "--rounds", "0", "2", "--anchor", str(path)]) == 0
    results, text = last_json(capsys.readouterr().out)
    assert "| rounds |" in text
    assert results["meta"]["quick"]
    assert results["meta"]["anchor_path"] == str(path)
    for setting in ("relin0", "relin2"):
        for inputs in ("random", "recorded", "real", "real_drive"):
            for size in ("1", "8"):
                r = results["filter"][setting][inputs][size]
                assert r["calls"] > 0 and 0 < r["time_us"]["median"] <= r["time_us"]["p90"]
                assert 0.0 <= r["qp"] <= 1.0 and 0.0 <= r["intervened"] <= 1.0
    assert set(results["meta"]["real_observations"]) == {"macfirst_floor_take_2",
                                                         "wean_robotdata1"}  # fmt: skip
    if anchor == "missing":
        assert results["anchor"] is None and "No anchor" in text
        return
    assert set(results["anchor"]) == {"relin0", "relin2"} and "| anchor median |" in text
    for sets in results["anchor"].values():
        assert set(sets) == {"random", "real", "real_drive"}
        for r in sets.values():
            assert r["maps"] == 16 and r["anchor_us"] > 0
            assert 0.0 <= r["qp"]["ours"] <= 1.0 and 0.0 <= r["qp"]["anchor"] <= 1.0
            for size in ("1", "8"):
                ours = r[size]["ours_us_per_robot"]
                assert ours > 0 and r[size]["ratio"] == pytest.approx(ours / r["anchor_us"])


def test_env_bench_quick_writes_json_and_docs(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    docs = tmp_path / "benchmarks.md"
    docs.write_text("# Benchmarks\n\nkept above\n\n<!-- bench:env:begin -->\nold\n"
                    "<!-- bench:env:end -->\n\nkept below\n")  # fmt: skip
    path = tmp_path / "env.json"
    argv = ["env", "--quick", "--scenarios", "sparse_4", "--json", str(path), "--write-docs",
            str(docs)]  # fmt: skip
    assert main(argv) == 0
    results, text = last_json(capsys.readouterr().out)
    assert json.loads(path.read_text()) == results
    assert results["meta"]["quick"] and results["sparse_4"]["robot_steps_per_s"] > 0
    irsim = results["irsim_empty_8"]
    if importlib.util.find_spec("irsim") is None:  # the optional bench extra
        assert "error" in irsim
    else:
        assert irsim["robot_steps_per_s"] > 0
    written = docs.read_text()
    assert "old" not in written and "kept above" in written and "kept below" in written
    assert "`cbfqp bench env --quick --scenarios sparse_4`" in written
    assert "--quick smoke run" in written and "| sparse_4 |" in written and "| sparse_4 |" in text


def test_world_bench_quick(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    from models.world.data import collect_episode, save_shard

    rows = collect_episode("sparse_4", "goal", seed=0, max_steps=8)
    t = len(rows["action"])
    rows["scenario"] = np.zeros(t, dtype=np.int16)
    rows["behaviour"] = np.zeros(t, dtype=np.int16)
    rows["scenario_names"] = np.array(["sparse_4"])
    save_shard(tmp_path / "sparse_4.npz", rows)
    assert main(["world", "--quick", "--data", str(tmp_path)]) == 0
    results, text = last_json(capsys.readouterr().out)
    assert results["quick"] and results["torch_threads"] == 2
    assert set(results["prediction"]) == {"sparse_4"}
    assert {"quasi_static", "deep_b_nearest"} <= set(results["prediction"]["sparse_4"])
    assert {"quasi_static", "deep_b"} <= set(results["latency"])
    for per in results["latency"].values():
        for m in (per["1"], per["8"]):
            assert 0 < m["filter_min_ms"] <= m["filter_median_ms"] <= m["filter_p90_ms"]
    assert "| world model |" in text and "| scenario |" in text


def test_world_bench_without_data_skips_prediction(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    assert main(["world", "--quick", "--repeats", "1", "--data", str(tmp_path / "none")]) == 0
    results, text = last_json(capsys.readouterr().out)
    assert results["prediction"] is None and "No validation data" in text


def test_scale_bench_quick(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    path = tmp_path / "scale.json"
    assert main(["scale", "--quick", "--json", str(path)]) == 0
    results, text = last_json(capsys.readouterr().out)
    assert json.loads(path.read_text()) == results
    assert results["meta"]["quick"] and results["meta"]["ratio_against"] == 8
    assert set(results) == {"8", "64", "256", "1024", "meta"}
    for n in ("8", "64", "256", "1024"):
        r = results[n]
        assert r["num_robots"] == int(n) and r["steps"] == 3
        for key in (
            "env_step_ms",
            "filter_ms",
            "total_ms",
            "reset_ms",
            "render_ms",
            "render_cpu_ms",
        ):
            assert r[key] > 0
        assert r["total_us_per_robot"] == pytest.approx(r["total_ms"] * 1e3 / int(n))
        parts = r["parts_cpu_ms"]
        assert set(parts) == {"dynamics", "collisions", "lidar", "stack", "costmaps",
                              "observation", "info", "other", "env_step", "filter"}  # fmt: skip
        assert all(v >= 0 for k, v in parts.items() if k != "other") and parts["env_step"] > 0
    assert results["8"]["per_robot_ratio"] == 1.0
    assert results["meta"]["profile_steps"] == 2 and len(results["meta"]["load_average_end"]) == 3
    assert "| 256 | swarm_256 |" in text and "| 1024 | swarm_1024 |" in text
    assert "### Where the step goes" in text


def test_replace_section_keeps_the_rest_and_appends_when_missing() -> None:
    text = f"a\n{begin_marker('x')}\nold\n{end_marker('x')}\nb\n"
    assert (
        replace_section(text, "x", "new") == f"a\n{begin_marker('x')}\nnew\n{end_marker('x')}\nb\n"
    )
    appended = replace_section("a\n", "y", "body")
    assert appended == f"a\n\n{begin_marker('y')}\nbody\n{end_marker('y')}\n"
    with pytest.raises(ValueError, match="bench:x"):
        replace_section(f"{end_marker('x')}\n{begin_marker('x')}\n", "x", "new")


def test_command_line_drops_the_output_options() -> None:
    argv = ["solvers", "--json", "o.json", "--quick", "--write-docs", "--cache", "r.npz"]
    assert command_line(argv) == "cbfqp bench solvers --quick --cache r.npz"
    argv = ["filter", "--write-docs", "d.md", "--rounds", "0", "--json=o.json"]
    assert command_line(argv) == "cbfqp bench filter --rounds 0"


def test_safety_layers_bench_quick(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["safety-layers", "--quick"]) == 0
    results, text = last_json(capsys.readouterr().out)
    assert results["quick"] and results["samples"] == 16 and "| layer |" in text
    assert {"approach", "brake", "cbf", "cbf-single"} <= set(results["layers"])
    for s in results["layers"].values():
        assert 0 < s["min_ms"] <= s["median_ms"] <= s["p90_ms"]


def test_td3_bench_times_every_variant(capsys: pytest.CaptureFixture[str]) -> None:
    from models.experiments.bench.td3_update import VARIANTS

    assert main(["td3-update", "--batch", "4", "--repeats", "2"]) == 0
    results, text = last_json(capsys.readouterr().out)
    assert list(results["variants"]) == list(VARIANTS) and text.count("x |") == len(VARIANTS)
    first = next(iter(results["variants"].values()))
    assert first["ratio"] == 1.0 and all(v["update_ms"] > 0 for v in results["variants"].values())
    with pytest.raises(SystemExit):
        main(["td3-update", "--batch", "0"])


def test_the_cbfqp_command_runs_the_benches(capsys: pytest.CaptureFixture[str]) -> None:
    from models.experiments.cli import main as cli_main

    assert cli_main(["bench", "td3-update", "--quick", "--threads", "1"]) == 0
    results, _ = last_json(capsys.readouterr().out)
    assert results["quick"] and results["batch"] == 4
