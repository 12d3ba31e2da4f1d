"""Smoke tests of ``python -m cbfqp.bench solvers|filter --quick --json``."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from cbfqp import solvers
from cbfqp.bench import filter as filter_bench
from cbfqp.bench.__main__ import main


def test_solver_bench_quick(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["solvers", "--quick", "--json"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    results = json.loads(out[-1])
    assert "| backend |" in "\n".join(out[:-1])
    assert results["meta"]["quick"] and results["meta"]["qps"] > 0
    assert set(solvers.available()) <= set(results["backends"])
    for name in solvers.EXACT:
        if name in results["backends"]:
            assert results["backends"][name]["max_action_disagreement"] <= 1e-6
    cmp = results["qp_vs_alm"]
    assert cmp["batches"] > 0 and cmp["alm"]["max_violation_m"] <= 1e-4
    assert cmp["qp_relin0"]["alm_time_ratio"] > 1.0


@pytest.mark.parametrize("anchor", ["shared", "missing"])
def test_filter_bench_quick(
    anchor: str,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
    tmp_path: Path,
) -> None:
    if anchor == "missing":
        monkeypatch.setattr(filter_bench, "ANCHOR_PATH", tmp_path / "proto_filter.py")
    elif not filter_bench.ANCHOR_PATH.is_file():
        pytest.skip(f"no timing anchor at {filter_bench.ANCHOR_PATH}")
    assert main(["filter", "--quick", "--json", "--rounds", "0", "2"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    results = json.loads(out[-1])
    text = "\n".join(out[:-1])
    assert "| rounds |" in text
    assert results["meta"]["quick"]
    assert results["meta"]["anchor_path"] == str(filter_bench.ANCHOR_PATH)
    for setting in ("relin0", "relin2"):
        for inputs in ("random", "recorded"):
            for size in ("1", "8"):
                r = results["filter"][setting][inputs][size]
                assert r["calls"] > 0 and 0 < r["time_us"]["median"] <= r["time_us"]["p90"]
                assert 0.0 <= r["intervened"] <= 1.0
    if anchor == "missing":
        assert results["anchor"] is None and "No anchor" in text
        return
    assert set(results["anchor"]) == {"relin0", "relin2"} and "| anchor median |" in text
    for r in results["anchor"].values():
        assert r["maps"] == 16 and r["anchor_us"] > 0
        for size in ("1", "8"):
            ours = r[size]["ours_us_per_robot"]
            assert ours > 0 and r[size]["ratio"] == pytest.approx(ours / r["anchor_us"])
