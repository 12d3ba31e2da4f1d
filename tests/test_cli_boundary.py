"""``cbfqp`` at its boundary: a bad scenario, output path, seed count, policy file, demo option or
training option prints one line on stderr naming the input, exits with status 2 and writes
nothing; no run starts, so every case is fast."""

from __future__ import annotations

import math
import re
import tempfile
from pathlib import Path

import pytest

from envs.files import check_output_dir
from envs.scenario import MAX_ROBOTS
from models.experiments.cli import main
from models.experiments.evaluation import MAX_ROUNDS, evaluate
from models.policies import make_policy
from models.rl.train import MAX_SEED, TrainConfig, train
from models.rl.world_learner import WorldLearnerConfig

BASE = """name = "mine"
num_robots = 3
arena_size = [6.0, 5.0]
time_limit_s = 20.0

[[obstacles]]
type = "circle"
center = [3.0, 2.5]
radius = 0.4
"""
FIXED = (
    BASE
    + """
[sampling]
mode = "fixed"
starts = [[1.0, 1.0], [1.0, 4.0], [5.0, 1.0]]
goals = [[5.0, 4.0], [5.0, 2.0], [1.0, 2.5]]
"""
)


def _edit(text: str, old: str, new: str) -> str:
    assert old in text, old
    return text.replace(old, new, 1)


BAD_SCENARIOS: dict[str, str | bytes] = {
    "missing name": _edit(BASE, 'name = "mine"\n', ""),
    "missing num_robots": _edit(BASE, "num_robots = 3\n", ""),
    "missing arena_size": _edit(BASE, "arena_size = [6.0, 5.0]\n", ""),
    "missing time_limit_s": _edit(BASE, "time_limit_s = 20.0\n", ""),
    "missing obstacle radius": _edit(BASE, "radius = 0.4\n", ""),
    "name not a string": _edit(BASE, 'name = "mine"', "name = 3"),
    "num_robots a string": _edit(BASE, "num_robots = 3", 'num_robots = "3"'),
    "num_robots a bool": _edit(BASE, "num_robots = 3", "num_robots = true"),
    "arena_size a string": _edit(BASE, "arena_size = [6.0, 5.0]", 'arena_size = "big"'),
    "time_limit_s a string": _edit(BASE, "time_limit_s = 20.0", 'time_limit_s = "long"'),
    "description a number": "description = 5\n" + BASE,
    "obstacles a number": BASE[: BASE.index("[[obstacles]]")] + "obstacles = 3\n",
    "sampling a number": "sampling = 3\n" + BASE,
    "reward a number": "reward = 3\n" + BASE,
    "unknown key": "colour = 1\n" + BASE,
    "unknown obstacle key": BASE + "colour = 1\n",
    "unknown sampling key": BASE + "\n[sampling]\ngrid = 1\n",
    "unknown reward key": BASE + "\n[reward]\nbonus = 1\n",
    "0 robots": _edit(BASE, "num_robots = 3", "num_robots = 0"),
    "-3 robots": _edit(BASE, "num_robots = 3", "num_robots = -3"),
    "2.5 robots": _edit(BASE, "num_robots = 3", "num_robots = 2.5"),
    "10000 robots": _edit(BASE, "num_robots = 3", "num_robots = 10000"),
    "more robots than the arena holds": _edit(BASE, "num_robots = 3", "num_robots = 200"),
    "an obstacle on a start": _edit(FIXED, "[[1.0, 1.0],", "[[3.0, 2.5],"),
    "a goal in a wall": _edit(FIXED, "[1.0, 2.5]]", "[0.1, 2.5]]"),
    "a goal outside the arena": _edit(FIXED, "[1.0, 2.5]]", "[7.0, 2.5]]"),
    "a goal inside an obstacle": _edit(FIXED, "[1.0, 2.5]]", "[3.0, 2.6]]"),
    "overlapping starts": _edit(FIXED, "[1.0, 4.0]", "[1.0, 1.2]"),
    "malformed": _edit(BASE, "num_robots = 3", "num_robots = 3 3"),
    "unterminated table": "[sampling\n" + BASE,
    "empty": "",
    "binary": bytes(range(256)) * 4,
    "latin-1": ('name = "caf\u00e9"\n' + BASE.split("\n", 1)[1]).encode("latin-1"),
    "inf time limit": _edit(BASE, "time_limit_s = 20.0", "time_limit_s = inf"),
    "nan arena": _edit(BASE, "arena_size = [6.0, 5.0]", "arena_size = [nan, 5.0]"),
    "zero-width arena": _edit(BASE, "arena_size = [6.0, 5.0]", "arena_size = [0.0, 5.0]"),
    "one-sided arena": _edit(BASE, "arena_size = [6.0, 5.0]", "arena_size = [6.0]"),
    "huge robot radius": "robot_radius = 100.0\n" + BASE,
    "zero robot radius": "robot_radius = 0.0\n" + BASE,
    "negative goal tolerance": "goal_tolerance_m = -1.0\n" + BASE,
    "too many random obstacles": BASE + "\n[random_obstacles]\ncount = 500\n",
    "negative random obstacle count": BASE + "\n[random_obstacles]\ncount = -1\n",
    "random obstacles too big": BASE + "\n[random_obstacles]\ncount = 1\nradius_range = [1, 9]\n",
    "unknown obstacle type": _edit(BASE, 'type = "circle"', 'type = "star"'),
    "negative obstacle radius": _edit(BASE, "radius = 0.4", "radius = -0.4"),
    "obstacle outside the arena": _edit(BASE, "center = [3.0, 2.5]", "center = [5.9, 2.5]"),
    "non-convex polygon": BASE + '\n[[obstacles]]\ntype = "polygon"\n'
    "vertices = [[1.0, 1.0], [2.0, 1.0], [1.2, 1.2], [1.0, 2.0]]\n",
    "unknown sampling mode": BASE + "\n[sampling]\nmode = 'grid'\n",
    "zero sampling tries": BASE + "\n[sampling]\nmax_tries = 0\n",
    "circle layout too tight": BASE + "\n[sampling]\nmode = 'circle'\nradius = 0.1\n",
    "negative arrival bonus": BASE + "\n[reward]\narrival_bonus = -1\n",
}
"""Scenario files that the loader rejects, or whose first reset cannot lay them out."""

EVALUATE = ["evaluate", "--methods", "goal", "--seeds", "1", "--no-gif", "--no-progress"]


def _run(capsys, argv: list[str]) -> tuple[int, list[str]]:
    """Exit status of ``cbfqp <argv>`` (returned or raised) and its non-empty stderr lines."""
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code
    lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    return code, lines


def _assert_refused(capsys, argv: list[str], *names: str) -> str:
    """``cbfqp <argv>`` exits 2 with one stderr line that contains each of ``names``."""
    code, lines = _run(capsys, argv)
    assert code == 2, lines
    assert len(lines) == 1, lines
    assert "Traceback" not in lines[0]
    for name in names:
        assert name in lines[0], (name, lines[0])
    return lines[0]


def _absent_or_empty(path: Path) -> bool:
    return not path.exists() or (path.is_dir() and not any(path.iterdir()))


def _scenario_file(tmp_path: Path, kind: str) -> Path:
    path = tmp_path / f"{kind.replace(' ', '_')}.toml"
    content = BAD_SCENARIOS[kind]
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content)
    return path


@pytest.mark.parametrize("kind", list(BAD_SCENARIOS))
def test_evaluate_names_a_bad_scenario_file_and_writes_nothing(tmp_path, capsys, kind):
    path = _scenario_file(tmp_path, kind)
    out = tmp_path / "res"
    argv = [*EVALUATE, "--scenarios", "sparse_4", str(path), "--out", str(out)]
    _assert_refused(capsys, argv, f"cbfqp evaluate: --scenarios {path}: ")
    assert not out.exists()  # sparse_4, before the bad file, did not run either


@pytest.mark.parametrize(
    ("name", "problem"),
    [
        ("nope", "unknown scenario 'nope'"),
        ("dir.toml", "is a directory"),
        ("gone.toml", "does not exist"),
    ],
)
def test_evaluate_names_an_unknown_scenario_a_directory_and_a_missing_path(
    tmp_path, capsys, name, problem
):
    (tmp_path / "dir.toml").mkdir()
    scenario = name if name == "nope" else str(tmp_path / name)
    out = tmp_path / "res"
    argv = [*EVALUATE, "--scenarios", scenario, "--out", str(out)]
    _assert_refused(capsys, argv, f"--scenarios {scenario}: ", problem)
    assert not out.exists()


def test_ten_thousand_robots_are_refused_by_the_loader_at_once(tmp_path, capsys):
    path = _scenario_file(tmp_path, "10000 robots")
    argv = [*EVALUATE, "--scenarios", str(path), "--out", str(tmp_path / "res")]
    _assert_refused(capsys, argv, f"an integer from 1 to {MAX_ROBOTS}, got 10000")


@pytest.mark.parametrize("where", ["a file", "under a file"])
def test_evaluate_refuses_an_out_that_is_or_is_under_a_file(tmp_path, capsys, where):
    blocker = tmp_path / "taken"
    blocker.write_text("keep me\n")
    out = blocker if where == "a file" else blocker / "res"
    argv = [*EVALUATE, "--scenarios", "sparse_4", "--out", str(out)]
    _assert_refused(capsys, argv, f"--out {out}: ", f"{blocker}", "not a directory")
    assert blocker.read_text() == "keep me\n"


def test_evaluate_refuses_an_out_that_cannot_be_written(tmp_path, capsys, monkeypatch):
    def refuse(*args, **kwargs):
        raise PermissionError(13, "Read-only file system")

    monkeypatch.setattr(tempfile, "TemporaryFile", refuse)  # the probe write fails
    out = tmp_path / "res"
    argv = [*EVALUATE, "--scenarios", "sparse_4", "--out", str(out)]
    _assert_refused(capsys, argv, f"--out {out}: {tmp_path} cannot be written to")
    assert not out.exists()


def test_the_writability_probe_leaves_nothing_and_ignores_permission_bits_only_for_root(tmp_path):
    check_output_dir(tmp_path / "a" / "b")
    assert not any(tmp_path.iterdir())
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    try:
        writable = Path(tempfile.mkdtemp(dir=locked)).exists()  # root writes anyway
    except PermissionError:
        writable = False
    if writable:
        check_output_dir(locked / "res")
    else:
        with pytest.raises(ValueError, match="cannot be written to"):
            check_output_dir(locked / "res")
    locked.chmod(0o700)


@pytest.mark.parametrize(
    "seeds", ["100000000000", f"{MAX_ROUNDS + 1}", "5:100000000005", f"0:{MAX_ROUNDS + 1}"]
)
def test_evaluate_refuses_absurd_seed_counts_at_once(tmp_path, capsys, seeds):
    out = tmp_path / "res"
    argv = ["evaluate", "--seeds", seeds, "--methods", "goal", "--out", str(out)]
    _assert_refused(capsys, argv, "--seeds", f"at most {MAX_ROUNDS} rounds")
    assert not out.exists()


def test_evaluate_reads_seeds_lazily_up_to_its_bound(tmp_path):
    with pytest.raises(ValueError, match=f"more than {MAX_ROUNDS} seeds"):
        evaluate(make_policy("goal"), "sparse_4", range(10**11), out_dir=tmp_path / "res")
    with pytest.raises(ValueError, match=f"more than {MAX_ROUNDS} seeds"):
        evaluate(make_policy("goal"), "sparse_4", iter(range(10**11)), progress=False)
    assert not (tmp_path / "res").exists()


@pytest.mark.parametrize(
    "content",
    [b"", b"not a torch file", bytes(range(256)), None],
    ids=["empty", "text", "binary", "directory"],
)
def test_evaluate_names_a_bad_policy_file(tmp_path, capsys, content):
    path = tmp_path / "policy.pt"
    if content is None:
        path.mkdir()
    else:
        path.write_bytes(content)
    out = tmp_path / "res"
    argv = ["evaluate", "--policy", str(path), "--scenarios", "sparse_4", "--out", str(out)]
    _assert_refused(capsys, argv, f"cbfqp evaluate: --policy {path}: ")
    assert not out.exists()


class _Touch:
    """Pickles as a call that creates ``marker``: a file that runs code when it is loaded."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


@pytest.mark.parametrize("field", ["config", "method"])
def test_evaluate_names_a_tampered_policy_file_and_runs_none_of_it(tmp_path, capsys, field):
    import dataclasses

    import torch

    from models.rl.networks import Actor, NetConfig

    marker = tmp_path / "code_ran"
    blob = {
        "format": "cbfqp-td3-policy", "version": 1, "net": dataclasses.asdict(NetConfig()),
        "actor": Actor(NetConfig()).state_dict(), "method": "rl_cbf_joint", "config": {},
    }  # fmt: skip
    blob[field] = [1, 2] if field == "config" else _Touch(marker)
    path = tmp_path / "policy.pt"
    torch.save(blob, path)
    out = tmp_path / "res"
    argv = ["evaluate", "--seeds", "1", "--no-gif", "--no-progress", "--policy", str(path)]
    _assert_refused(capsys, [*argv, "--out", str(out)], f"cbfqp evaluate: --policy {path}: ")
    assert not out.exists() and not marker.exists()


def test_parser_errors_are_one_line(capsys):
    _assert_refused(capsys, ["evaluate", "--methods", "nope"], "invalid choice: 'nope'")
    _assert_refused(capsys, ["evaluate", "--seeds", "10:3"], "argument --seeds: '10:3'")
    _assert_refused(capsys, ["nope"], "cbfqp: ", "invalid choice: 'nope'")


def test_demo_names_an_unknown_scenario(tmp_path, capsys):
    out = tmp_path / "res" / "demo.gif"
    argv = ["demo", "--scenario", "nope", "--method", "goal", "--out", str(out)]
    _assert_refused(capsys, argv, "cbfqp demo: --scenario nope: unknown scenario 'nope'")
    assert not out.parent.exists()


def test_demo_names_a_scenario_that_fails_at_reset(tmp_path, capsys):
    path = _scenario_file(tmp_path, "too many random obstacles")
    out = tmp_path / "res" / "demo.gif"
    argv = ["demo", "--scenario", str(path), "--method", "goal", "--out", str(out)]
    _assert_refused(capsys, argv, f"--scenario {path}: ", "the arena is too full")
    assert not out.parent.exists()


@pytest.mark.parametrize("fps", ["0", "-1", "nan", "inf", "fast"])
def test_demo_refuses_a_frame_rate_that_is_not_a_positive_number(tmp_path, capsys, fps):
    out = tmp_path / "res" / "demo.gif"
    argv = ["demo", "--method", "goal", "--fps", fps, "--out", str(out)]
    _assert_refused(capsys, argv, "cbfqp demo: argument --fps: ", repr(fps), "finite number > 0")
    assert not out.parent.exists()


def test_demo_refuses_a_negative_seed(tmp_path, capsys):
    argv = ["demo", "--method", "goal", "--seed", "-1", "--out", str(tmp_path / "x.gif")]
    _assert_refused(capsys, argv, "argument --seed: '-1': expected an integer >= 0")


@pytest.mark.parametrize("where", ["under a file", "a directory", "not a video"])
def test_demo_refuses_an_out_it_cannot_write(tmp_path, capsys, where):
    blocker = tmp_path / "taken"
    blocker.write_text("keep me\n")
    out = {
        "under a file": blocker / "x.gif",
        "a directory": tmp_path / "folder.gif",
        "not a video": tmp_path / "demo.txt",
    }[where]
    if where == "a directory":
        out.mkdir()
    argv = ["demo", "--method", "goal", "--out", str(out)]
    _assert_refused(capsys, argv, f"cbfqp demo: --out {out}: ")
    assert blocker.read_text() == "keep me\n"
    assert not out.with_suffix(".png").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        ["taken", *(["folder.gif"] if where == "a directory" else [])]
    )


NAN, INF = math.nan, math.inf
TRAIN_OPTIONS = [  # (field, bad value, the admissible range the message states)
    ("checkpoint_every", 0, "an integer >= 1"),
    ("update_every", 0, "an integer >= 1"),
    ("threads", 0, "an integer >= 1"),
    ("max_episode_steps", 0, "an integer >= 1"),
    ("seed", -1, f"an integer in [0, {MAX_SEED}]"),
    ("seed", MAX_SEED + 1, f"an integer in [0, {MAX_SEED}]"),
    ("episodes", -1, "an integer >= 1"),
    ("episodes", 0, "an integer >= 1"),
    ("batch_size", 0, "an integer >= 1"),
    ("buffer_capacity", 0, "an integer >= 1"),
    ("random_steps", -1, "an integer >= 0"),
    ("noise_decay_after", -1, "an integer >= 0"),
    ("deep_from_episode", -1, "an integer >= 0"),
    ("world_update_every", 0, "an integer >= 1"),
    ("exploration_noise", NAN, "a finite number >= 0"),
    ("exploration_noise", -0.1, "a finite number >= 0"),
    ("noise_decay", 1.5, "a finite number in [0, 1]"),
    ("noise_decay", NAN, "a finite number in [0, 1]"),
    ("r_c_weight", INF, "a finite number >= 0"),
    ("world.capacity", 0, "an integer >= 1"),
    ("world.batch_size", 0, "an integer >= 1"),
    ("world.channels", 0, "an integer >= 1"),
    ("world.lr", 0.0, "a finite number > 0"),
    ("world.lr", NAN, "a finite number > 0"),
    ("world.init", "pretrained", "one of ('scratch', 'shipped')"),
]


def _option(field: str) -> str:
    return "--" + field.replace("_", "-")


@pytest.mark.parametrize(("field", "value", "bound"), TRAIN_OPTIONS)
def test_train_refuses_an_option_out_of_range(tmp_path, capsys, field, value, bound):
    out = tmp_path / "run"
    argv = ["train", _option(field), str(value), "--out", str(out), "--no-progress"]
    line = _assert_refused(capsys, argv, f"cbfqp train: TrainConfig.{field} must be", bound)
    assert line.endswith(f"got {value!r}")
    assert not out.exists()


@pytest.mark.parametrize(("field", "value", "bound"), TRAIN_OPTIONS)
def test_train_config_names_the_field_and_its_range(field, value, bound):
    if field.startswith("world."):
        kwargs = {"world": WorldLearnerConfig(**{field.split(".")[1]: value})}
    else:
        kwargs = {field: value}
    with pytest.raises(ValueError, match=re.escape(f"TrainConfig.{field} must be")) as info:
        TrainConfig(**kwargs)
    assert bound in str(info.value) and str(info.value).endswith(f"got {value!r}")


@pytest.mark.parametrize(
    "kind", ["more robots than the arena holds", "too many random obstacles", "huge robot radius"]
)
def test_train_names_a_scenario_that_fails_at_reset_and_writes_nothing(tmp_path, capsys, kind):
    path = _scenario_file(tmp_path, kind)
    out = tmp_path / "run"
    argv = ["train", "--scenario", str(path), "--out", str(out), "--no-progress"]
    _assert_refused(capsys, argv, f"cbfqp train: --scenario {path}: ")
    assert not out.exists()  # no config.json, no tb/
    with pytest.raises(RuntimeError):
        train(TrainConfig(scenario=str(path), out=out, progress=False, threads=1))
    assert not out.exists()


def test_train_names_a_loader_error_and_ten_thousand_robots(tmp_path, capsys):
    path = _scenario_file(tmp_path, "10000 robots")
    out = tmp_path / "run"
    argv = ["train", "--scenario", str(path), "--out", str(out), "--no-progress"]
    _assert_refused(capsys, argv, f"--scenario {path}: ", f"from 1 to {MAX_ROBOTS}, got 10000")
    assert not out.exists()


@pytest.mark.parametrize("where", ["a file", "under a file"])
def test_train_refuses_a_run_directory_it_cannot_write(tmp_path, capsys, where):
    blocker = tmp_path / "taken"
    blocker.write_text("keep me\n")
    out = blocker if where == "a file" else blocker / "run"
    argv = ["train", "--out", str(out), "--no-progress"]
    _assert_refused(capsys, argv, f"cbfqp train: run directory {out}: ", "not a directory")
    assert blocker.read_text() == "keep me\n"


@pytest.mark.parametrize("argv", [["--episodes", "x"], ["--nope", "1"], ["--td3.gamma", "2"]])
def test_train_parse_errors_exit_with_status_2(tmp_path, capsys, argv):
    out = tmp_path / "run"
    code, lines = _run(capsys, ["train", *argv, "--out", str(out)])
    assert code == 2 and lines
    assert not out.exists()


def test_train_names_a_checkpoint_that_does_not_load_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "run"
    (out / "checkpoint").mkdir(parents=True)
    (out / "checkpoint" / "latest.json").write_text("not json\n")
    argv = ["train", "--out", str(out), "--no-progress"]
    _assert_refused(capsys, argv, "cbfqp train: ", "latest.json")
    assert sorted(p.name for p in out.iterdir()) == ["checkpoint"]  # no config.json, no tb/


# --- every command line: tyro, --help, one-line errors ------------------------------------------

BENCHES = ["env", "filter", "solvers", "world", "scale", "safety-layers", "td3-update"]
ENTRY_POINTS = {  # python -m <module>: its main(argv)
    "models.experiments.failure_modes": "python -m models.experiments.failure_modes",
    "models.experiments.safety_layer_report": "python -m models.experiments.safety_layer_report",
    "models.experiments.safety_layer_variants": (
        "python -m models.experiments.safety_layer_variants"
    ),
    "models.experiments.bench.__main__": "cbfqp bench",
    "models.world.data": "python -m models.world.data",
    "models.world.train_world_model": "python -m models.world.train_world_model",
    "models.world.validate": "python -m models.world.validate",
    "models.rl.train": "python -m models.rl.train",
    "models.rl.pendulum": "python -m models.rl.pendulum",
}
COMMAND_LINES = [
    [],
    *([name] for name in ["evaluate", "train", "table1", "figures", "demo", "bench"]),
    *(["bench", name] for name in BENCHES),
]


def _entry(module: str):
    import importlib

    return importlib.import_module(module).main


def _exit_code(call) -> int:
    try:
        code = call()
    except SystemExit as exc:
        code = exc.code
    return 0 if code is None else int(code)


@pytest.mark.parametrize("argv", COMMAND_LINES, ids=" ".join)
def test_every_command_and_subcommand_answers_help(capsys, argv):
    assert _exit_code(lambda: main([*argv, "--help"])) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: {' '.join(['cbfqp', *argv])} ")


@pytest.mark.parametrize("module", list(ENTRY_POINTS))
def test_every_module_entry_point_answers_help(capsys, module):
    assert _exit_code(lambda: _entry(module)(["--help"])) == 0
    assert capsys.readouterr().out.startswith(f"usage: {ENTRY_POINTS[module]} ")


@pytest.mark.parametrize("argv", [a for a in COMMAND_LINES if a[:1] != ["table1"]], ids=" ".join)
def test_an_unknown_option_of_every_command_is_one_line(tmp_path, capsys, monkeypatch, argv):
    monkeypatch.chdir(tmp_path)
    line = _assert_refused(capsys, [*argv, "--nope", "3"], "cbfqp", "--nope", "--help")
    assert "unrecognized arguments" in line or "invalid choice" in line
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize("module", list(ENTRY_POINTS))
def test_an_unknown_option_of_every_module_entry_point_is_one_line(
    tmp_path, capsys, monkeypatch, module
):
    monkeypatch.chdir(tmp_path)
    first = {"models.experiments.safety_layer_report": ["folder"],
             "models.experiments.safety_layer_variants": ["--out", "x"],
             "models.experiments.bench.__main__": ["env"]}.get(module, [])  # fmt: skip
    code, lines = _run_entry(capsys, module, [*first, "--nope", "3"])
    assert code == 2 and len(lines) == 1, lines
    assert lines[0].startswith(f"{ENTRY_POINTS[module]}: ") and "--nope" in lines[0]
    assert not any(tmp_path.iterdir())


def _run_entry(capsys, module: str, argv: list[str]) -> tuple[int, list[str]]:
    code = _exit_code(lambda: _entry(module)(argv))
    return code, [line for line in capsys.readouterr().err.splitlines() if line.strip()]


@pytest.mark.parametrize(
    ("module", "argv", "names"),
    [
        ("models.experiments.bench.__main__", ["filter", "--repeats", "0"],
         ["argument --repeats: '0': expected an integer >= 1"]),
        ("models.experiments.bench.__main__", ["filter", "--write-docs", "a.md", "b.md"],
         ["argument --write-docs", "at most one PATH"]),
        ("models.experiments.bench.__main__", ["env", "--seconds", "nan"],
         ["argument --seconds: 'nan': expected a finite number > 0"]),
        ("models.experiments.failure_modes", [], ["expected at least one evaluation folder"]),
        ("models.experiments.safety_layer_variants", ["--out", "x", "--seeds", "5:5"],
         ["argument --seeds: '5:5': the range A:B is empty"]),
        ("models.experiments.safety_layer_variants", ["--out", "x", "--variants", "nope"],
         ["argument --variants: invalid choice: 'nope'"]),
        ("models.world.data", ["--episodes", "0"], ["argument --episodes: '0'"]),
        ("models.world.train_world_model", ["--variant", "c"], ["--variant", "'c'"]),
        ("models.world.validate", ["--references", "nope"], ["--references", "'nope'"]),
    ],
)  # fmt: skip
def test_a_bad_value_of_a_module_entry_point_is_one_line(
    tmp_path, capsys, monkeypatch, module, argv, names
):
    monkeypatch.chdir(tmp_path)
    code, lines = _run_entry(capsys, module, argv)
    assert code == 2 and len(lines) == 1, lines
    assert "Traceback" not in lines[0] and all(name in lines[0] for name in names), lines[0]
    assert not any(tmp_path.iterdir())


def test_tyro_boxes_are_flattened_when_no_hook_reports_the_error():
    from models.cli_util import _flatten

    box = (
        "╭─ Value error ──────────────╮\n"
        "│ Error parsing --episodes:  │\n"
        "│ invalid literal 'x'        │\n"
        "│ ────────────────────────── │\n"
        "│ Argument helptext:         │\n"
        "╰────────────────────────────╯\n"
    )
    assert _flatten(box) == "Error parsing --episodes: invalid literal 'x'"
    assert _flatten("") == "invalid command line"


def test_no_module_of_the_repository_imports_argparse():
    import ast
    import subprocess

    root = Path(__file__).resolve().parents[1]
    files = subprocess.run(
        ["git", "ls-files", "*.py"], cwd=root, capture_output=True, text=True, check=True
    ).stdout.split()
    found = []
    for name in files:
        if not (root / name).is_file():
            continue
        for node in ast.walk(ast.parse((root / name).read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                modules = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                modules = [node.module or ""]
            else:
                continue
            if any(m.split(".")[0] == "argparse" for m in modules):
                found.append(f"{name}:{node.lineno}")
    assert files and not found, found


@pytest.mark.parametrize("argv", [["--help"], ["evaluate", "--help"], ["demo", "--help"]])
def test_cbfqp_help_loads_neither_the_simulator_nor_torch(argv):
    import subprocess
    import sys

    code = (
        "import sys; from models.experiments.cli import main\n"
        f"try: main({argv!r})\n"
        "except SystemExit: pass\n"
        "heavy = {'torch', 'gymnasium', 'matplotlib'} & set(sys.modules)\n"
        "assert not heavy, heavy"
    )
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True)


def test_a_missing_tyro_is_one_line_naming_the_install():
    import subprocess
    import sys

    for argv, prog in ((["--help"], "cbfqp"), (["evaluate"], "cbfqp evaluate")):
        code = (
            "import sys; sys.modules['tyro'] = None; from models.experiments.cli import main; "
            f"sys.exit(main({argv!r}))"
        )
        run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
        assert run.returncode == 2, run.stderr
        assert run.stderr.strip() == (
            f"{prog}: needs tyro, which is not installed: pip install 'cbfqp[all]'"
        )
