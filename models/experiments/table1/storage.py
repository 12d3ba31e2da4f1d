"""The results folder of a Table I sweep: what is stored there, read from it and written to it.

Per (method, seed), ``<results>/<method>/<scenario>/seed<k>/`` holds the run's
:data:`~models.experiments.table1.config.RUN_FILES` and ``evaluation.json`` /
``evaluation.md``. :func:`plan` reads a job's folder and says what the job still needs;
:func:`store_outcome` writes a finished job's files there (atomically, a file only when its
content changed); :func:`read_evaluation` and :func:`usable_summaries` read the stored
evaluation summaries back (those of other evaluation rounds or env overrides are not used);
:func:`commands_md` is the folder's ``commands.md``, the command that made each file.

Standard library and :mod:`envs.files` at import time; :mod:`models.experiments.evaluation`
(and through it the simulator) only when a job is stored.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import shlex
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

from envs.files import atomic_path, json_ready
from models.experiments.table1.config import RUN_FILES, Table1Config, scenario_label
from models.experiments.table1.jobs import (
    Job,
    JobOutcome,
    check_run_config,
    command_line,
    train_command,
)

__all__ = [
    "commands_md",
    "episode_rows",
    "json_text",
    "plan",
    "read_evaluation",
    "store_outcome",
    "usable_summaries",
    "write_bytes_if_changed",
]


def json_text(data: Any) -> str:
    """``data`` as the results' JSON files hold it: non-finite numbers as null, indented."""
    return json.dumps(json_ready(data), indent=2, default=str) + "\n"


def write_bytes_if_changed(path: Path, data: bytes) -> bool:
    """Write ``data`` atomically unless the file already holds it; True when written."""
    if path.exists() and path.read_bytes() == data:
        return False
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return True


def episode_rows(path: Path) -> int:
    """Rows of an ``episodes.csv`` (0 when missing)."""
    if not path.exists():
        return 0
    with open(path, encoding="utf-8", newline="") as handle:
        return sum(1 for _ in csv.DictReader(handle))


def read_evaluation(path: Path) -> dict[str, Any]:
    """A results folder's ``evaluation.json`` (empty dict when missing or unreadable)."""
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}


def usable_summaries(
    evaluation: Mapping[str, Any], seeds: Sequence[int], eval_env: Mapping[str, Any]
) -> dict[str, dict[str, Any]]:
    """Scenario label -> stored summary, for the summaries made with these rounds and env."""
    if dict(evaluation.get("eval_env", {})) != dict(eval_env):
        return {}
    return {
        s["scenario"]: s
        for s in evaluation.get("results", [])
        if list(s.get("seeds", [])) == list(seeds)
    }


def plan(job: Job, config: Table1Config) -> tuple[Literal["done", "evaluate", "train"], Job]:
    """What a job still needs, from its results folder: ``"done"`` (nothing), ``"evaluate"``
    (the finished run is shipped with the job, which evaluates only the scenarios missing) or
    ``"train"`` (also a shorter run, continued from the runs folder's checkpoint).

    Raises:
        RunConflict: the folder holds a run of another config.
    """
    folder = config.result_dir(job.method, job.seed)
    check_run_config(folder / "config.json", job)
    if not all((folder / name).exists() for name in RUN_FILES):
        return "train", job
    if episode_rows(folder / "episodes.csv") < config.episodes:
        return "train", job
    stored = usable_summaries(
        read_evaluation(folder / "evaluation.json"), job.eval_seeds, job.eval_env
    )
    todo = tuple(s for s in job.eval_scenarios if scenario_label(s) not in stored)
    if not todo:
        return "done", job
    shipped = {name: (folder / name).read_bytes() for name in RUN_FILES}
    return "evaluate", dataclasses.replace(job, eval_scenarios=todo, shipped=shipped)


class _StoredResult:
    """A stored summary in the shape ``format_table`` reads (``scenario``, ``summary()``)."""

    def __init__(self, summary: Mapping[str, Any]) -> None:
        self.scenario = summary["scenario"]
        self._summary = {
            k: (math.nan if v is None else v) for k, v in summary.items()
        }  # JSON null -> nan

    def summary(self) -> dict[str, Any]:
        return self._summary


def _evaluate_command(config: Table1Config, policy: Path) -> str | None:
    """The ``cbfqp evaluate`` command giving the same evaluation numbers (None with a time
    limit override, which it has no option for)."""
    if config.eval_env:
        return None
    return shlex.join(
        ["cbfqp", "evaluate", "--policy", str(policy), "--scenarios", *config.eval_scenarios,
         "--seeds", str(config.eval_seeds), "--no-gif"]
    )  # fmt: skip


def _merged_summaries(
    config: Table1Config, job: Job, outcome: JobOutcome, previous: Mapping[str, Any]
) -> list[dict[str, Any]]:
    """The job's new summaries plus, when the run was not retrained, the stored ones it did not
    redo: the config's scenario order first, then the others."""
    kept: dict[str, dict[str, Any]] = {}
    if not outcome.trained:  # the same policy: keep its earlier summaries
        kept = usable_summaries(previous, job.eval_seeds, job.eval_env)
    by_label = {**kept, **outcome.summaries}
    labels = config.eval_labels
    summaries = [by_label[k] for k in labels if k in by_label]
    summaries += [s for k, s in by_label.items() if k not in labels]
    return summaries


def _recorded_commands(
    config: Table1Config, job: Job, outcome: JobOutcome, previous: Mapping[str, Any], folder: Path
) -> dict[str, str]:
    """``evaluation.json``'s ``commands``: what trained the run (kept from ``previous`` when
    this job only evaluated it), what evaluated it, and the equivalent plain commands."""
    commands = dict(previous.get("commands", {})) if not outcome.trained else {}
    if outcome.trained:
        commands["trained_by"] = job.command
        commands["train_equivalent"] = train_command(job)
    commands["evaluated_by"] = job.command
    commands.pop("evaluate_equivalent", None)
    equivalent = _evaluate_command(config, folder / "policy.pt")
    if equivalent is not None:
        commands["evaluate_equivalent"] = equivalent
    return commands


def store_outcome(config: Table1Config, job: Job, outcome: JobOutcome) -> Path | None:
    """Write a finished job's files into its results folder (atomically, a file only when its
    content changed): the run's files when it trained, and ``evaluation.json`` /
    ``evaluation.md`` with this job's summaries plus the stored ones it did not redo. Returns
    the folder, or None for a failed job (nothing written)."""
    from models.experiments.evaluation import format_table

    if outcome.error is not None:
        return None
    folder = config.result_dir(job.method, job.seed)
    for name, data in outcome.files.items():
        write_bytes_if_changed(folder / name, data)
    previous = read_evaluation(folder / "evaluation.json")
    summaries = _merged_summaries(config, job, outcome, previous)
    evaluation = {
        "seeds": list(job.eval_seeds), "skipped_methods": [], "results": summaries,
        "eval_env": dict(job.eval_env),
        "commands": _recorded_commands(config, job, outcome, previous, folder),
    }  # fmt: skip
    write_bytes_if_changed(folder / "evaluation.json", json_text(evaluation).encode())
    stored = [_StoredResult(json_ready(s)) for s in summaries]
    table = format_table({job.method: stored}, details=True)
    write_bytes_if_changed(folder / "evaluation.md", (table + "\n").encode())
    return folder


def _commands_row(config: Table1Config, folder: Path) -> str:
    """``commands.md``'s table row of one run's results folder."""
    commands = read_evaluation(folder / "evaluation.json").get("commands", {})
    trained = commands.get("trained_by")
    if trained:
        trained = f"`{trained}` (the run: `{commands['train_equivalent']}`)"
    else:
        trained = "not recorded here (see README.md)"
    evaluated = commands.get("evaluated_by")
    if evaluated:
        evaluated = f"`{evaluated}`"
        if commands.get("evaluate_equivalent"):
            evaluated += f" (the same numbers: `{commands['evaluate_equivalent']}`)"
    elif (folder / "evaluation.json").exists():
        evaluated = "not recorded here (see README.md)"
    else:
        evaluated = "not evaluated yet"
    relative = folder.relative_to(config.results).as_posix()
    return f"| `{relative}` | {trained} | {evaluated} |"


def commands_md(config: Table1Config) -> str:
    """The results folder's ``commands.md``: the command that wrote the report, the one that
    rebuilds it from the folder alone, and per run with an ``episodes.csv`` the commands
    recorded in its ``evaluation.json``."""
    report = command_line(config)
    rerun = command_line(dataclasses.replace(config, report_only=True))
    lines = [
        "# Commands",
        "",
        "Written by `cbfqp table1` (`models/experiments/table1/`); run from the repository root.",
        "",
        f"`table.md`, `table.json`, `training_curves.png`, `training_curves.csv`, this file: "
        f"`{report}`",
        "",
        f"The same from the files here alone (no training or evaluation): `{rerun}`",
        "",
        "| run | config.json, episodes.csv, policy.pt | evaluation.json, evaluation.md |",
        "|---|---|---|",
    ]
    for method in config.methods:
        for seed in config.seeds:
            folder = config.result_dir(method, seed)
            if (folder / "episodes.csv").exists():
                lines.append(_commands_row(config, folder))
    return "\n".join(lines) + "\n"
