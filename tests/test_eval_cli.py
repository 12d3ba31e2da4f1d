"""``cbfqp`` command line: evaluate and demo smoke tests (tiny budgets), seeds, method registry."""

from __future__ import annotations

import json
import subprocess
import sys
from importlib import resources

import pytest

from models.experiments import methods
from models.experiments.cli import DEFAULT_SCENARIOS, main, method_names, parse_seeds
from models.experiments.methods import DEFAULT_METHODS, METHODS


def test_evaluate_smoke(tmp_path, capsys):
    out = tmp_path / "res"
    argv = ["evaluate", "--seeds", "1", "--scenarios", "sparse_4", "--no-gif", "--no-progress"]
    assert main([*argv, "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "| method | sparse_4 succ / coll / time |" in printed
    data = json.loads((out / "results.json").read_text())
    assert [r["method"] for r in data["results"]] == list(DEFAULT_METHODS)
    assert all(r["num_robot_episodes"] == 4 for r in data["results"])
    assert (out / "results.csv").read_text().count("\n") == 1 + len(DEFAULT_METHODS)
    assert (out / "goal" / "sparse_4" / "episodes" / "seed_0000.json").exists()
    assert not list(out.rglob("*.gif"))


def test_methods_default_to_the_table_all_means_every_registered_one():
    assert method_names(None, with_policy=False) == list(DEFAULT_METHODS)
    assert set(DEFAULT_METHODS) <= set(METHODS)
    assert method_names(None, with_policy=True) == []
    assert method_names(["all"], with_policy=False) == list(METHODS)
    assert method_names(["orca", "all"], with_policy=False)[0] == "orca"
    assert len(method_names(["orca", "all"], with_policy=False)) == len(METHODS)
    assert method_names(["goal+brake", "goal"], with_policy=True) == ["goal+brake", "goal"]


def test_demo_writes_gif_and_plot(tmp_path):
    gif = tmp_path / "demo.gif"
    assert main(["demo", "--scenario", "sparse_4", "--method", "goal", "--out", str(gif)]) == 0
    assert gif.exists() and gif.with_suffix(".png").exists()


def test_cli_module_does_not_import_the_simulator_or_torch():
    code = (
        "import sys, models.experiments.cli; "
        "loaded = {'envs', 'gymnasium', 'torch', 'matplotlib'} & set(sys.modules); "
        "assert not loaded, loaded"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_scratch_output_defaults_to_runs():
    from pathlib import Path

    from models.cli_util import parse
    from models.experiments.cli import DemoConfig, EvaluateConfig

    assert parse(EvaluateConfig, [], "cbfqp evaluate").out == Path("runs/evaluate")
    assert parse(DemoConfig, [], "cbfqp demo").out == Path("runs/demo.gif")
    from models.experiments.table1 import Table1Config

    assert str(Table1Config().baselines) == "runs/evaluate/results.json"


@pytest.mark.parametrize(
    ("text", "seeds"),
    [("20", list(range(20))), ("1", [0]), ("100:120", list(range(100, 120))), ("1,5,9", [1, 5, 9])],
)
def test_parse_seeds(text, seeds):
    assert list(parse_seeds(text)) == seeds


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("0", "count must be >= 1"),
        ("-3", "-3 is negative"),
        ("x", "'x' is not an integer; expected a count N"),
        ("5:5", "range A:B is empty"),
        ("1:2:3", "expected a count N"),
        ("1,,2", "'' is not an integer"),
        ("1,5,1", r"seed\(s\) \[1\] given twice"),
        ("2.5", "'2.5' is not an integer"),
    ],
)
def test_parse_seeds_rejects(text, match):
    with pytest.raises(ValueError, match=match):
        parse_seeds(text)


def test_bad_seeds_exit_with_usage(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["evaluate", "--seeds", "10:3"])
    assert exc.value.code == 2
    assert "argument --seeds: '10:3': the range A:B is empty" in capsys.readouterr().err


def test_default_scenarios_include_circle_crossing_8_and_16():
    from envs.scenario import available_scenarios, load_scenario

    assert {"circle_crossing", "circle_crossing_16"} <= set(DEFAULT_SCENARIOS)
    assert set(DEFAULT_SCENARIOS) <= set(available_scenarios())
    sizes = {load_scenario(n).num_robots for n in ("circle_crossing", "circle_crossing_16")}
    assert sizes == {8, 16}


def test_evaluate_scenario_path_and_seed_range(tmp_path, capsys):
    text = (resources.files("envs") / "scenarios" / "circle_crossing.toml").read_text()
    text = text.replace("num_robots = 8", "num_robots = 12").replace("60.0", "1.0")
    path = (tmp_path / "my scenarios" / "circle_12.toml").resolve()
    path.parent.mkdir()
    path.write_text(text)
    out = tmp_path / "res"
    argv = ["evaluate", "--seeds", "100:102", "--scenarios", str(path), "--methods", "goal"]
    assert main([*argv, "--no-gif", "--no-progress", "--out", str(out)]) == 0
    assert "| method | circle_12 succ / coll / time |" in capsys.readouterr().out
    episodes = out / "goal" / "circle_12" / "episodes"
    assert sorted(p.name for p in episodes.iterdir()) == ["seed_0100.json", "seed_0101.json"]
    data = json.loads((out / "results.json").read_text())
    assert data["seeds"] == [100, 101]
    assert data["results"][0]["scenario"] == "circle_12"
    assert data["results"][0]["num_robot_episodes"] == 24
    assert json.loads((out / "goal" / "circle_12" / "summary.json").read_text())


def test_evaluate_refuses_scenarios_with_the_same_stem(tmp_path, capsys):
    for folder in ("a", "b"):
        (tmp_path / folder).mkdir()
        (tmp_path / folder / "x.toml").write_text("")
    argv = ["evaluate", "--scenarios", str(tmp_path / "a/x.toml"), str(tmp_path / "b/x.toml")]
    assert main([*argv, "--out", str(tmp_path / "res")]) == 2
    assert "would both write to" in capsys.readouterr().err
    assert not (tmp_path / "res").exists()


def test_methods_are_the_registry(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["evaluate", "--methods", "nope"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "invalid choice: 'nope'" in err
    assert all(repr(name) in err for name in METHODS)


def test_a_registered_method_runs_without_touching_the_cli(tmp_path, monkeypatch, capsys):
    spec = methods.MethodSpec("orca", "cbf", "ORCA through the safety filter")
    monkeypatch.setitem(methods.METHODS, "orca+cbf", spec)
    text = (resources.files("envs") / "scenarios" / "circle_crossing.toml").read_text()
    path = tmp_path / "circle_4.toml"
    path.write_text(text.replace("num_robots = 8", "num_robots = 4").replace("60.0", "1.0"))
    out = tmp_path / "res"
    argv = ["evaluate", "--seeds", "1", "--scenarios", str(path), "--methods", "orca+cbf"]
    assert main([*argv, "--no-gif", "--no-progress", "--out", str(out)]) == 0
    assert "| orca+cbf |" in capsys.readouterr().out
    record = json.loads((out / "orca+cbf" / "circle_4" / "episodes" / "seed_0000.json").read_text())
    assert record["fingerprint"]["policy"].startswith("ORCAPolicy ")
    assert record["fingerprint"]["env_wrapper"] == "SafetyLayerWrapper('cbf')"
    assert "status" in record["episode"]["steps_log"]  # the filter ran


def test_a_missing_extra_is_one_line_naming_the_install():
    code = (
        "import sys; sys.modules['torch'] = None; from models.experiments.cli import main; "
        "sys.exit(main(['train', '--help']))"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert run.returncode == 2, run.stderr
    assert run.stderr.strip() == (
        "cbfqp train: needs torch, which is not installed: pip install 'cbfqp[all]'"
    )
