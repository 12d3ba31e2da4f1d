"""``cbfqp`` command line and ``python -m envs.bench`` smoke tests (tiny budgets)."""

from __future__ import annotations

import json
import subprocess
import sys

from cbfqp.cli import METHODS, main


def test_evaluate_smoke(tmp_path, capsys):
    out = tmp_path / "res"
    argv = ["evaluate", "--seeds", "1", "--scenarios", "sparse_4", "--no-gif", "--no-progress"]
    assert main([*argv, "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "| method | sparse_4 succ / coll / time |" in printed
    data = json.loads((out / "results.json").read_text())
    assert [r["method"] for r in data["results"]] == list(METHODS)
    assert all(r["num_robot_episodes"] == 4 for r in data["results"])
    assert (out / "results.csv").read_text().count("\n") == 1 + len(METHODS)
    assert (out / "goal" / "sparse_4" / "episodes" / "seed_0000.json").exists()
    assert not list(out.rglob("*.gif"))


def test_demo_writes_gif_and_plot(tmp_path):
    gif = tmp_path / "demo.gif"
    assert main(["demo", "--scenario", "sparse_4", "--method", "goal", "--out", str(gif)]) == 0
    assert gif.exists() and gif.with_suffix(".png").exists()


def test_cli_module_does_not_import_the_simulator():
    code = "import sys, cbfqp.cli; assert not {'envs', 'models'} & set(sys.modules), sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_bench_quick_last_line_is_json():
    run = subprocess.run(
        [sys.executable, "-m", "envs.bench", "--json", "--quick"],
        check=True,
        capture_output=True,
        text=True,
    )
    report = json.loads(run.stdout.strip().splitlines()[-1])
    for scenario in ("sparse_4", "dense_4", "empty_8"):
        assert report[scenario]["robot_steps_per_s"] > 0
    irsim = report["irsim_empty_8"]
    if "error" not in irsim:
        assert irsim["robot_steps_per_s"] > 0
        assert report["ratio_ours_over_irsim"] > 0
