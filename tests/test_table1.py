"""``cbfqp table1``, the Table I reproduction runner: a tiny sweep in local processes (results
layout, table numbers, training curves, commands, resume, a failing job), a tiny sweep on a
local Ray instance, a finished run of the results folder evaluated without retraining, a
results run of another config left alone, and the report rebuilt from the committed files."""

from __future__ import annotations

import csv
import json
import shlex
import shutil
import statistics
import sys
import typing
from pathlib import Path

import pytest
import tyro
from PIL import Image

import models.experiments.evaluation as evaluation_module
from models.experiments.cli import DEFAULT_SCENARIOS
from models.experiments.cli import main as cli_main
from models.experiments.table1 import (
    EVAL_SCENARIOS,
    METHOD_NAMES,
    MethodName,
    Table1Config,
    command_line,
    plot_training_curves,
    run_jobs,
    run_table1,
    table1_jobs,
    table1_table,
    train_command,
    training_curves,
)
from models.rl.train import METHODS, TrainConfig

ROOT = Path(__file__).resolve().parents[1]
COMMITTED = ROOT / "results" / "table1"
TINY = dict(
    episodes=2, max_episode_steps=12, random_steps=10, batch_size=8, update_every=1,
    checkpoint_every=1, eval_scenarios=("sparse_4",), eval_seeds=1, eval_time_limit_s=3.0,
    progress=False,
)  # fmt: skip
"""A sweep that runs in seconds: 2 training episodes of 12 steps, one 3 s evaluation round."""
RESULT_FILES = {"config.json", "episodes.csv", "policy.pt", "evaluation.json", "evaluation.md"}


def _tiny(tmp: Path, **overrides) -> Table1Config:
    base = {"runs": tmp / "runs", "results": tmp / "results", "baselines": None}
    return Table1Config(**(base | TINY | overrides))


def _folder(config: Table1Config, method: str, seed: int) -> Path:
    return config.results / method / "train_4" / f"seed{seed}"


def _summary(config: Table1Config, method: str, seed: int, scenario: str) -> dict:
    evaluation = json.loads((_folder(config, method, seed) / "evaluation.json").read_text())
    return {s["scenario"]: s for s in evaluation["results"]}[scenario]


def _csv_rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def _row(table_md: str, method: str) -> list[str]:
    """The cells of a method's row in table.md."""
    for line in table_md.splitlines():
        if line.startswith(f"| {method} |"):
            return [c.strip() for c in line.strip("|").split("|")][1:]
    raise AssertionError(f"no row {method!r} in\n{table_md}")


def _valid_png(path: Path) -> tuple[int, int]:
    with Image.open(path) as image:
        image.verify()
    with Image.open(path) as image:
        assert image.format == "PNG"
        return image.size


def _copy_committed(dest: Path, method: str, with_policy: bool = True) -> Path:
    source = COMMITTED / method / "train_4" / "seed0"
    target = dest / method / "train_4" / "seed0"
    target.mkdir(parents=True)
    for name in ("config.json", "episodes.csv", *(("policy.pt",) if with_policy else ())):
        shutil.copy2(source / name, target / name)
    return target


def test_local_sweep_stores_runs_builds_table_curves_commands_and_resumes(tmp_path):
    baselines = tmp_path / "results.json"  # as `cbfqp evaluate` writes it
    goal = {"method": "goal", "scenario": "sparse_4", "success_rate": 0.75,
            "collision_rate": 0.25, "done_time_s": 41.5, "seeds": [0]}  # fmt: skip
    other = goal | {"scenario": "dense_4", "success_rate": 0.1}  # not an eval scenario here
    learned = goal | {"method": "rl"}  # a learned method: its row comes from the sweep
    baselines.write_text(json.dumps({"seeds": [0], "results": [goal, other, learned]}))
    methods = ("rl", "nope", "rl_cbf_joint")  # "nope": a failing job among good ones
    config = _tiny(tmp_path, methods=methods, seeds=(0, 1), workers=2, baselines=baselines)
    report = run_table1(config)

    # every good job trained and was evaluated; the failing one is named, with its error
    good = ["rl/seed0", "rl/seed1", "rl_cbf_joint/seed0", "rl_cbf_joint/seed1"]
    assert sorted(report.trained) == good and report.evaluated == [] and report.done == []
    assert list(report.failed) == ["nope/seed0", "nope/seed1"]
    assert all("unknown method 'nope'" in error for error in report.failed.values())
    assert "Traceback" in report.tracebacks["nope/seed0"]

    # the small files of each run, not its checkpoint or TensorBoard events
    for method in ("rl", "rl_cbf_joint"):
        for seed in (0, 1):
            folder, run = _folder(config, method, seed), config.runs / method / "train_4"
            assert {p.name for p in folder.iterdir()} == RESULT_FILES
            assert (run / f"seed{seed}" / "checkpoint").is_dir()
            assert len(_csv_rows(folder / "episodes.csv")) == 2
            assert json.loads((folder / "config.json").read_text())["seed"] == seed
            policy = (run / f"seed{seed}" / "policy.pt").read_bytes()
            assert (folder / "policy.pt").read_bytes() == policy
            summary = _summary(config, method, seed, "sparse_4")
            assert summary["method"] == method and summary["seeds"] == [0]
            assert summary["num_robot_episodes"] == 4 and summary["done_time_s"] <= 3.0 + 1e-9
            assert (folder / "evaluation.md").read_text().startswith("| method | sparse_4")
    assert not (config.results / "nope").exists()

    # the table: mean and sample std over the seeds' summaries; the baseline row first
    table = json.loads((config.results / "table.json").read_text())
    table_md = (config.results / "table.md").read_text()
    assert [r["method"] for r in table["rows"]] == ["goal", "rl", "nope", "rl_cbf_joint"]
    for row in table["rows"][1:]:
        if row["method"] == "nope":
            assert row["scenarios"] == {} and _row(table_md, "nope") == ["-", "-", "-"]
            continue
        cell = row["scenarios"]["sparse_4"]
        assert cell["seeds"] == [0, 1]
        for metric in ("success_rate", "collision_rate", "done_time_s"):
            values = [_summary(config, row["method"], s, "sparse_4")[metric] for s in (0, 1)]
            stat = cell[metric]
            assert stat["values"] == values and stat["n"] == 2
            assert stat["mean"] == pytest.approx(statistics.mean(values))
            assert stat["std"] == pytest.approx(statistics.stdev(values))
        shown = _row(table_md, row["method"])
        success = cell["success_rate"]
        assert shown[0] == f"{100 * success['mean']:.1f} ± {100 * success['std']:.1f}"
        assert shown[2] == f"{cell['done_time_s']['mean']:.1f} ± {cell['done_time_s']['std']:.1f}"
    assert _row(table_md, "goal") == ["75.0", "25.0", "41.5"]
    rl_rows = [line for line in table_md.splitlines() if line.startswith("| rl |")]
    assert len(rl_rows) == 2  # the wide table, then one cell per scenario
    wide = _row(table_md, "rl")
    assert rl_rows[1] == f"| rl | {' / '.join(wide[:3])} |"
    assert "sparse_4 success %" in table_md and "sparse_4 done time s" in table_md

    # Fig. 3: a valid PNG, and its numbers (the mean of the smoothed seeds) in the CSV
    width, height = _valid_png(config.results / "training_curves.png")
    assert width > 800 and height > 300
    rows = [r for r in _csv_rows(config.results / "training_curves.csv") if r["method"] == "rl"]
    episodes = [_csv_rows(_folder(config, "rl", s) / "episodes.csv") for s in (0, 1)]
    steps = [float(e[0]["steps"]) for e in episodes]
    assert float(rows[0]["steps_mean"]) == pytest.approx(statistics.mean(steps), rel=1e-5)
    assert [r["episode"] for r in rows] == ["1", "2"] and rows[0]["seeds"] == "2"

    # the commands that made each file
    commands = (config.results / "commands.md").read_text()
    assert f"`{command_line(config)}`" in commands
    for job in table1_jobs(config):
        if job.method != "nope":
            assert f"`{train_command(job)}`" in commands

    # a rerun trains and evaluates nothing: the run and result files are untouched
    watched = [p for p in config.results.rglob("*") if p.is_file() and "seed" in str(p)]
    watched += list(config.runs.rglob("episodes.csv")) + list(config.runs.rglob("policy.pt"))
    before = {p: (p.stat().st_mtime_ns, p.read_bytes()) for p in watched}
    again = run_table1(config)
    assert sorted(again.done) == good and again.trained == [] and again.evaluated == []
    assert list(again.failed) == ["nope/seed0", "nope/seed1"]
    assert {p: (p.stat().st_mtime_ns, p.read_bytes()) for p in watched} == before
    assert json.loads((config.results / "table.json").read_text()) == table


def test_sweep_on_a_local_ray_instance(tmp_path):
    import ray  # the test extra installs it: CI runs this for real

    config = _tiny(tmp_path, methods=("rl", "nope"), seeds=(0,), workers=2, ray="local")
    report = run_table1(config)
    assert report.trained == ["rl/seed0"]
    assert list(report.failed) == ["nope/seed0"] and "unknown method" in report.failed["nope/seed0"]
    assert not ray.is_initialized()  # the instance it started is shut down
    folder = _folder(config, "rl", 0)
    assert {p.name for p in folder.iterdir()} == RESULT_FILES
    assert (config.runs / "rl" / "train_4" / "seed0" / "checkpoint").is_dir()
    table = json.loads((config.results / "table.json").read_text())
    cell = table["rows"][0]["scenarios"]["sparse_4"]
    summary = _summary(config, "rl", 0, "sparse_4")
    assert cell["success_rate"]["mean"] == summary["success_rate"]
    assert cell["done_time_s"]["std"] is None  # one seed: no spread


def test_missing_ray_names_the_extra(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    jobs = table1_jobs(_tiny(tmp_path, methods=("rl",), seeds=(0,)))
    with pytest.raises(ImportError, match=r"ray.*pip install -e \"\.\[ray\]\""):
        run_jobs(jobs, ray="local", progress=False)


def test_finished_run_in_results_is_evaluated_without_retraining(tmp_path, monkeypatch):
    # the committed rl run (200 episodes, no evaluation yet), with the training defaults
    folder = _copy_committed(tmp_path / "results", "rl")
    before = {p.name: p.read_bytes() for p in folder.iterdir()}
    evaluated = []
    real_evaluate = evaluation_module.evaluate

    def recording_evaluate(policy, scenario, *args, **kwargs):
        evaluated.append(scenario)
        return real_evaluate(policy, scenario, *args, **kwargs)

    monkeypatch.setattr(evaluation_module, "evaluate", recording_evaluate)
    settings = {k: v for k, v in TINY.items() if k in ("eval_seeds", "eval_time_limit_s")}
    config = Table1Config(
        methods=("rl",), seeds=(0,), eval_scenarios=("sparse_4",), runs=tmp_path / "runs",
        results=tmp_path / "results", baselines=None, workers=0, progress=False, **settings,
    )  # fmt: skip
    report = run_table1(config)
    assert report.evaluated == ["rl/seed0"] and report.trained == [] and not report.failed
    assert evaluated == ["sparse_4"]
    assert {p.name: p.read_bytes() for p in folder.iterdir() if p.name in before} == before
    assert not (config.runs / "rl" / "train_4" / "seed0" / "checkpoint").exists()
    first = _summary(config, "rl", 0, "sparse_4")
    commands = json.loads((folder / "evaluation.json").read_text())["commands"]
    assert "trained_by" not in commands and commands["evaluated_by"] == command_line(config)
    assert "not recorded here" in (config.results / "commands.md").read_text()

    # a later run adds a scenario: only that one is evaluated, the first one is kept
    wider = Table1Config(**(vars(config) | {"eval_scenarios": ("sparse_4", "dense_4")}))
    assert run_table1(wider).evaluated == ["rl/seed0"]
    assert evaluated == ["sparse_4", "dense_4"]
    stored = json.loads((folder / "evaluation.json").read_text())["results"]
    assert [s["scenario"] for s in stored] == ["sparse_4", "dense_4"] and stored[0] == first
    assert run_table1(wider).done == ["rl/seed0"] and evaluated == ["sparse_4", "dense_4"]


def test_results_run_of_another_config_is_reported_and_left_alone(tmp_path):
    # a run that predates --layer (no "layer" field: the single filter); the sweep asks for the
    # cascade
    folder = _copy_committed(tmp_path / "results", "rl_cbf_joint")
    stored = json.loads((folder / "config.json").read_text())
    del stored["layer"]
    (folder / "config.json").write_text(json.dumps(stored))
    before = {p.name: p.read_bytes() for p in folder.iterdir()}
    config = _tiny(tmp_path, methods=("rl_cbf_joint",), seeds=(0,), workers=0, layer="cascade")
    report = run_table1(config)
    assert report.trained == [] and list(report.failed) == ["rl_cbf_joint/seed0"]
    error = report.failed["rl_cbf_joint/seed0"]
    assert "RunConflict" in error and "layer: absent (stored, so 'single')" in error
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == before
    assert not (config.runs / "rl_cbf_joint").exists()
    # the table and the curves leave the run out, and say so
    table_md = (config.results / "table.md").read_text()
    assert "Left out" in table_md and "`rl_cbf_joint/seed0`: " in table_md
    assert "layer: absent (stored, so 'single')" in table_md
    assert "training_curves.png" not in report.written  # its episodes.csv is not plotted
    table = json.loads((config.results / "table.json").read_text())
    assert list(table["left_out"]) == ["rl_cbf_joint/seed0"]


def test_report_only_refuses_runs_of_another_config(tmp_path, capsys):
    results = tmp_path / "results"
    folder = _copy_committed(results, "rl_cbf_joint", with_policy=False)
    shutil.copy2(COMMITTED / "rl_cbf_joint" / "train_4" / "seed0" / "evaluation.json", folder)
    argv = ["table1", "--report-only", "--results", str(results), "--methods", "rl_cbf_joint",
            "--seeds", "0", "--baselines", "None"]  # fmt: skip
    # trained with the nominal critic and the single filter, asked for as something else
    for options, difference in ((["--critic-action", "executed"], "critic_action: 'nominal'"),
                                (["--layer", "cascade"], "layer: 'single'")):  # fmt: skip
        assert cli_main(argv + options) == 2
        error = capsys.readouterr().err
        assert "cbfqp table1: error:" in error and difference in error
        assert "Traceback" not in error and not (results / "table.md").exists()
    assert cli_main(argv) == 0  # the options it was trained with
    assert _row((results / "table.md").read_text(), "rl_cbf_joint")[0] != "-"


def test_report_only_rebuilds_table_and_curves_from_committed_files(tmp_path):
    results = tmp_path / "results"
    shutil.copytree(COMMITTED, results, ignore=shutil.ignore_patterns("policy.pt"))
    # the committed files, cut back to: rl seed 0 trained but not evaluated, joint seed 0
    # evaluated on the paper's three scenes only
    for folder in results.glob("*/train_4/seed*"):
        if folder.relative_to(results).parts not in {
            ("rl", "train_4", "seed0"),
            ("rl_cbf_joint", "train_4", "seed0"),
        }:
            shutil.rmtree(folder)
    (results / "rl" / "train_4" / "seed0" / "evaluation.json").unlink()
    joint_eval = results / "rl_cbf_joint" / "train_4" / "seed0" / "evaluation.json"
    stored = json.loads(joint_eval.read_text())
    stored["results"] = [
        r for r in stored["results"] if r["scenario"] in ("sparse_4", "dense_4", "empty_8")
    ]
    joint_eval.write_text(json.dumps(stored))
    # a second, unfinished rl seed: the curves use the episodes every seed has reached
    rows = _csv_rows(COMMITTED / "rl" / "train_4" / "seed0" / "episodes.csv")[:50]
    short = results / "rl" / "train_4" / "seed1" / "episodes.csv"
    short.parent.mkdir(parents=True)
    with open(short, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    argv = ["table1", "--report-only", "--results", str(results), "--methods", "rl",
            "rl_cbf_joint", "--seeds", "0", "1", "--baselines", "None"]  # fmt: skip
    assert cli_main(argv) == 0
    table_md = (results / "table.md").read_text()
    # the joint evaluation: one seed of two, no circle crossing columns
    committed = {s["scenario"]: s for s in stored["results"]}
    joint = _row(table_md, "rl_cbf_joint")
    assert joint[0] == f"{100 * committed['sparse_4']['success_rate']:.1f} (n=1)"
    assert joint[2] == f"{committed['sparse_4']['done_time_s']:.1f} (n=1)"
    assert joint[9:] == ["-"] * 6  # circle_crossing, circle_crossing_16
    assert _row(table_md, "rl") == ["-"] * 15  # trained, not evaluated
    _valid_png(results / "training_curves.png")
    curves = {c.method: c for c in training_curves(results, ["rl", "rl_cbf_joint"], "train_4",
                                                   [0, 1], smooth=10)}  # fmt: skip
    assert curves["rl"].lengths == [200, 50] and curves["rl"].episodes == 50
    assert curves["rl_cbf_joint"].seeds == [0] and curves["rl_cbf_joint"].std["success"] is None
    full = _csv_rows(COMMITTED / "rl" / "train_4" / "seed0" / "episodes.csv")
    collision = [float(r["collision"]) for r in full]
    assert curves["rl"].mean["collision"][9] == pytest.approx(statistics.mean(collision[:10]))
    assert curves["rl"].mean["collision"][0] == collision[0]  # the window grows at the start
    assert curves["rl"].std["collision"][30] == pytest.approx(0.0)  # both seeds: the same rows
    commands = (results / "commands.md").read_text()
    assert "`rl/train_4/seed0` | not recorded here (see README.md) | not evaluated yet" in commands


def test_table_shows_seed_counts_and_spread(tmp_path):
    config = _tiny(tmp_path, methods=("rl", "mnds"), seeds=(0, 1, 2), eval_scenarios=("a", "b"))
    values = {0: 0.5, 1: 0.75}  # seed 2 not finished
    for seed, success in values.items():
        summaries = [
            {"method": "rl", "scenario": s, "success_rate": success, "collision_rate": 0.125,
             "done_time_s": 10.0 + seed, "seeds": [0]}
            for s in ("a", "b")
        ]  # fmt: skip
        text = json.dumps({"seeds": [0], "results": summaries, "eval_env": config.eval_env})
        folder = _folder(config, "rl", seed)
        folder.mkdir(parents=True)
        (folder / "evaluation.json").write_text(text)
    stale = _folder(config, "mnds", 0)  # evaluated with other rounds: not in the table
    stale.mkdir(parents=True)
    (stale / "evaluation.json").write_text(
        json.dumps({"results": [{"scenario": "a", "seeds": [0, 1], "success_rate": 1.0}]})
    )
    text, data = table1_table(config)
    assert _row(text, "rl")[:3] == ["62.5 ± 17.7 (n=2)", "12.5 ± 0.0 (n=2)", "10.5 ± 0.7 (n=2)"]
    assert _row(text, "mnds") == ["-"] * 6
    stat = data["rows"][0]["scenarios"]["b"]["success_rate"]
    assert stat == {"mean": 0.625, "std": pytest.approx(0.1767767), "n": 2, "values": [0.5, 0.75]}
    # rows from a `cbfqp evaluate` results.json: the chosen methods, in the chosen order
    baselines = tmp_path / "results.json"
    summaries = [
        {"method": m, "scenario": "b", "success_rate": 0.5, "collision_rate": 0.0,
         "done_time_s": 20.0, "seeds": [0]}
        for m in ("goal", "orca", "td3-joint+cbf", "rl")
    ]  # fmt: skip
    baselines.write_text(json.dumps({"seeds": [0], "results": summaries}))
    config.baselines = baselines
    text, data = table1_table(config)
    assert [r["method"] for r in data["rows"]] == ["goal", "orca", "td3-joint+cbf", "rl", "mnds"]
    config.baseline_methods = ("td3-joint+cbf", "goal")
    text, data = table1_table(config)
    assert [r["method"] for r in data["rows"]] == ["td3-joint+cbf", "goal", "rl", "mnds"]
    assert _row(text, "goal") == ["-", "-", "-", "50.0", "0.0", "20.0"]


def test_training_curves_need_no_runs_and_skip_methods_without_files(tmp_path):
    assert training_curves(tmp_path, ["rl"], "train_4", [0]) == []
    assert (
        plot_training_curves([], tmp_path / "x.png") is None and not (tmp_path / "x.png").exists()
    )


def test_command_lines_parse_back_to_the_same_configs(tmp_path):
    config = _tiny(tmp_path, methods=("rl", "mnds"), seeds=(3, 4), layer="single", ray="auto")
    args = shlex.split(command_line(config))
    assert args[:2] == ["cbfqp", "table1"]
    assert tyro.cli(Table1Config, args=args[2:]) == config
    assert command_line(Table1Config()) == "cbfqp table1"
    for job in table1_jobs(config):
        args = shlex.split(train_command(job))
        assert args[:3] == ["python", "-m", "models.rl.train"]
        assert tyro.cli(TrainConfig, args=args[3:]) == job.train_config()
        assert job.train_config().threads == 1 and job.train_config().layer == "single"
    # the critic-action override reaches every job's training config and its command line
    nominal = _tiny(tmp_path, methods=("rl_cbf_refine",), seeds=(0,), critic_action="nominal")
    assert tyro.cli(Table1Config, args=shlex.split(command_line(nominal))[2:]) == nominal
    (job,) = table1_jobs(nominal)
    assert job.train_config().critic_action == "nominal"
    assert "--critic-action nominal" in train_command(job)
    default = table1_jobs(_tiny(tmp_path, methods=("rl_cbf_refine",), seeds=(0,)))[0]
    assert default.train_config().critic_action == "executed"
    # an unfiltered method keeps its own (there is no filter to tell the two actions apart)
    mixed = _tiny(tmp_path, methods=("rl", "rl_cbf_refine"), seeds=(0,), critic_action="nominal")
    unfiltered, filtered = table1_jobs(mixed)
    assert unfiltered.train_config().critic_action == "executed"
    assert "--critic-action" not in train_command(unfiltered)
    assert filtered.train_config().critic_action == "nominal"
    assert default.train_config().td3.pre_activation_weight == 0.0
    # so does the pre-activation penalty, a field of the nested TD3 config
    penalised = _tiny(tmp_path, methods=("rl_cbf_joint",), seeds=(0,), pre_activation_weight=0.01)
    assert tyro.cli(Table1Config, args=shlex.split(command_line(penalised))[2:]) == penalised
    (job,) = table1_jobs(penalised)
    assert job.train_config().td3.pre_activation_weight == 0.01
    args = shlex.split(train_command(job))
    assert "--td3.pre-activation-weight" in args
    assert tyro.cli(TrainConfig, args=args[3:]) == job.train_config()
    # the joint reward's overrides reach the joint jobs only
    shaped = _tiny(tmp_path, methods=("rl_cbf_refine", "rl_cbf_joint"), seeds=(0,),
                   r_c_weight=0.1, joint_proximity_weight=0.2)  # fmt: skip
    assert tyro.cli(Table1Config, args=shlex.split(command_line(shaped))[2:]) == shaped
    refine, joint = table1_jobs(shaped)
    assert (joint.train_config().r_c_weight, joint.train_config().joint_proximity_weight) == (
        0.1, 0.2,
    )  # fmt: skip
    assert refine.train_config().joint_proximity_weight == 0.0
    args = shlex.split(train_command(joint))
    assert "--joint-proximity-weight" in args and "--r-c-weight" in args
    assert tyro.cli(TrainConfig, args=args[3:]) == joint.train_config()


def test_config_checks_and_method_names():
    # one definition each: Table I's methods are the training methods, its columns the
    # default scenarios of `cbfqp evaluate`
    assert METHOD_NAMES is METHODS and typing.get_args(MethodName) == METHODS
    assert EVAL_SCENARIOS is DEFAULT_SCENARIOS
    assert Table1Config().methods == METHODS and Table1Config().seeds == (0, 1, 2)
    for bad in ({"seeds": (0, 0)}, {"eval_seeds": 0}, {"workers": -1},
                {"eval_scenarios": ("dense_4", "x/dense_4.toml")},
                {"pre_activation_weight": -1.0},
                {"pre_activation_weight": float("nan")}, {"r_c_weight": -0.5},
                {"joint_proximity_weight": float("inf")}):  # fmt: skip
        with pytest.raises(ValueError):
            Table1Config(**bad)
    with pytest.raises(SystemExit):  # the command line knows the methods
        cli_main(["table1", "--methods", "nope", "--report-only"])
