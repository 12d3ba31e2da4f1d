"""Smoke test of ``python -m cbfqp.bench solvers --quick --json``."""

from __future__ import annotations

import json

import pytest

from cbfqp import solvers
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
