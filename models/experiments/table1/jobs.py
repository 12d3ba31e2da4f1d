"""The jobs of a Table I sweep and the commands that describe them.

A :class:`Job` is one (method, seed): a :class:`models.rl.train.TrainConfig`'s keyword
arguments and the evaluation settings; a :class:`JobOutcome` is what running it returned
(picklable: it travels back from a worker process or a Ray task). :func:`table1_jobs` plans
every job of a :class:`~models.experiments.table1.config.Table1Config`, method-major.
:func:`command_line` and :func:`train_command` give the shell commands recorded with the
results (parsing either back gives the same config).

A stored run (a ``config.json``) of another training config than a job's is a
:class:`RunConflict` (:func:`check_run_config`; the comparison is :func:`config_differences`):
the runner never trains over it and the report leaves it out (:func:`stored_run_conflicts`).

Standard library at import time; :mod:`models.rl` is imported when a config is built.
"""

from __future__ import annotations

import dataclasses
import json
import shlex
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from models.experiments.table1.config import (
    IGNORED_FIELDS,
    LAYER_FIELDS,
    LEGACY_DEFAULTS,
    METHOD_NAMES,
    Table1Config,
)

__all__ = [
    "Job",
    "JobOutcome",
    "RunConflict",
    "check_run_config",
    "command_line",
    "config_differences",
    "stored_run_conflicts",
    "table1_jobs",
    "train_command",
]

_TRAINING_OVERRIDES = (
    "max_episode_steps", "random_steps", "batch_size", "update_every", "checkpoint_every",
    "layer",
)  # fmt: skip
"""Table1Config fields passed on to every job's TrainConfig when set."""

_FILTERED_OVERRIDES = ("critic_action",)
"""Table1Config fields passed on to the filtered methods' jobs only, when set: without a filter
the nominal and the executed action are the same, so an unfiltered run keeps its default and
stays the run of a sweep without the override."""

_JOINT_OVERRIDES = ("r_c_weight", "joint_proximity_weight")
"""Table1Config fields passed on to the rl_cbf_joint jobs' TrainConfig only, when set."""


@dataclass(frozen=True, eq=False)
class Job:
    """One (method, seed) of the sweep: what to train and how to evaluate it.

    Attributes:
        method: training method (``models.rl.train --method``).
        seed: training seed.
        train: keyword arguments of its :class:`models.rl.train.TrainConfig` (``out`` included).
        eval_scenarios: scenarios to evaluate on (names or TOML paths).
        eval_seeds: evaluation rounds' seeds.
        eval_env: env overrides of the evaluation.
        threads: torch / OpenMP threads.
        shipped: a finished run's files sent along (``policy.pt`` ...): evaluate that policy
            instead of training; empty: train (or resume) in ``train["out"]``.
        command: the ``cbfqp table1`` command of the sweep (recorded with the results).
    """

    method: str
    seed: int
    train: dict[str, Any]
    eval_scenarios: tuple[str, ...]
    eval_seeds: tuple[int, ...]
    eval_env: dict[str, Any] = field(default_factory=dict)
    threads: int = 1
    shipped: dict[str, bytes] = field(default_factory=dict)
    command: str = ""

    @property
    def name(self) -> str:
        """``<method>/seed<k>``, for reports."""
        return f"{self.method}/seed{self.seed}"

    @property
    def run_dir(self) -> Path:
        """The run's scratch folder."""
        return Path(self.train["out"])

    def train_config(self) -> Any:
        """The job's :class:`models.rl.train.TrainConfig` (raises ValueError for an unknown
        method)."""
        from models.rl.train import TrainConfig

        if self.method not in METHOD_NAMES:
            raise ValueError(f"unknown method {self.method!r}; known methods: {METHOD_NAMES}")
        return TrainConfig(**self.train)


@dataclass
class JobOutcome:
    """What a job returned (picklable: it travels back from the worker process or Ray task).

    Attributes:
        name: the job's name.
        error: ``"<Type>: <message>"`` when the job failed, else None.
        traceback: the failure's traceback text ("" on success).
        trained: the job ran training (False: the run came finished from the results).
        files: the run's files to store (name -> bytes; empty when the run was shipped).
        summaries: evaluation summaries made by this job, scenario label -> summary.
        seconds: wall time of the job.
    """

    name: str
    error: str | None = None
    traceback: str = ""
    trained: bool = False
    files: dict[str, bytes] = field(default_factory=dict)
    summaries: dict[str, dict[str, Any]] = field(default_factory=dict)
    seconds: float = 0.0


def command_line(config: Table1Config, prog: str = "cbfqp table1") -> str:
    """The ``cbfqp table1`` command that gives ``config``: the options that differ from the
    defaults (parsing it back gives an equal config)."""
    parts = prog.split()
    for f in dataclasses.fields(Table1Config):
        value, default = getattr(config, f.name), getattr(Table1Config(), f.name)
        if value == default:
            continue
        flag = "--" + f.name.replace("_", "-")
        if isinstance(value, bool):
            parts.append(flag if value else "--no-" + f.name.replace("_", "-"))
        elif isinstance(value, tuple):
            parts += [flag, *(str(v) for v in value)]
        else:
            parts += [flag, str(value)]
    return shlex.join(parts)


def train_command(job: Job) -> str:
    """The ``python -m models.rl.train`` command equivalent to the job's training."""
    parts = ["python", "-m", "models.rl.train"]
    for key, value in job.train.items():
        flag = "--" + key.replace("_", "-")
        if dataclasses.is_dataclass(value):  # a nested config: its non-default fields
            for f in dataclasses.fields(value):
                if getattr(value, f.name) != f.default:
                    parts += [f"{flag}.{f.name.replace('_', '-')}", str(getattr(value, f.name))]
        elif isinstance(value, bool):
            parts.append(flag if value else "--no-" + key.replace("_", "-"))
        else:
            parts += [flag, str(value)]
    return shlex.join(parts)


def _training_overrides(config: Table1Config, method: str) -> dict[str, Any]:
    """The TrainConfig keyword arguments that ``config`` sets for ``method``'s jobs (the
    others keep the TrainConfig defaults)."""
    overrides = {
        name: getattr(config, name)
        for name in _TRAINING_OVERRIDES
        if getattr(config, name) is not None
    }
    if config.pre_activation_weight is not None:
        from models.rl.td3 import TD3Config

        overrides["td3"] = TD3Config(pre_activation_weight=config.pre_activation_weight)
    from models.rl.train import FILTERED

    if method in FILTERED:
        overrides |= {
            name: getattr(config, name)
            for name in _FILTERED_OVERRIDES
            if getattr(config, name) is not None
        }
    if method == "rl_cbf_joint":
        overrides |= {
            name: getattr(config, name)
            for name in _JOINT_OVERRIDES
            if getattr(config, name) is not None
        }
    return overrides


def table1_jobs(config: Table1Config) -> list[Job]:
    """The sweep's jobs, method-major (method x seed), each a training config in
    ``runs/<method>/<scenario>/seed<k>`` and the evaluation settings."""
    command = command_line(config)
    jobs = []
    for method in config.methods:
        overrides = _training_overrides(config, method)
        for seed in config.seeds:
            train = {
                "method": method, "scenario": config.scenario, "seed": seed,
                "episodes": config.episodes, **overrides, "out": config.run_dir(method, seed),
                "threads": config.threads, "progress": False,
            }  # fmt: skip
            jobs.append(
                Job(method, seed, train, config.eval_scenarios, tuple(config.eval_seed_list),
                    config.eval_env, config.threads, command=command)
            )  # fmt: skip
    return jobs


def config_differences(
    stored: Mapping[str, Any], wanted: Mapping[str, Any], method: str | None = None
) -> list[str]:
    """How a stored run config (``config.json``) differs from the wanted one, one line per
    field: fields in :data:`IGNORED_FIELDS` are skipped, a field absent from the stored config
    is compared through :data:`LEGACY_DEFAULTS` (else skipped: the config predates it), nested
    configs field by field, and the safety layer only for the filtered methods."""
    from models.rl.train import FILTERED

    skip = set(IGNORED_FIELDS)
    if (method or wanted.get("method")) not in FILTERED:
        skip |= LAYER_FIELDS
    lines: list[str] = []

    def compare(a: Any, b: Any, path: str) -> None:
        if isinstance(a, Mapping) and isinstance(b, Mapping):
            for key in b:
                if key in a:
                    compare(a[key], b[key], f"{path}.{key}" if path else key)
        elif a != b:
            lines.append(f"{path}: {a!r} (stored) != {b!r} (wanted)")

    for key, value in wanted.items():
        if key in skip:
            continue
        if key in stored:
            compare(stored[key], value, key)
        elif key in LEGACY_DEFAULTS and LEGACY_DEFAULTS[key] != value:
            lines.append(
                f"{key}: absent (stored, so {LEGACY_DEFAULTS[key]!r}) != {value!r} (wanted)"
            )
    return lines


class RunConflict(RuntimeError):
    """A runs or results folder holds a run of another training config."""


def _wanted_config(job: Job) -> dict[str, Any]:
    """The job's training config as its run's ``config.json`` would hold it."""
    from models.rl.train import config_json

    return json.loads(config_json(job.train_config()))


def check_run_config(path: Path, job: Job) -> None:
    """Raise :class:`RunConflict` when ``path`` (a ``config.json``; nothing when missing)
    belongs to a run of another config than ``job``'s, or to a longer run."""
    if not path.exists():
        return
    stored = json.loads(path.read_text(encoding="utf-8"))
    wanted = _wanted_config(job)
    differences = config_differences(stored, wanted, job.method)
    if stored.get("episodes", wanted["episodes"]) > wanted["episodes"]:
        differences.append(f"episodes: {stored['episodes']} (stored) > {wanted['episodes']}")
    if differences:
        raise RunConflict(
            f"{path.parent} holds a run of another config ({'; '.join(differences)}); move it "
            "away to redo it, or give matching options"
        )


def stored_run_conflicts(config: Table1Config) -> dict[str, str]:
    """Job name -> why its run in ``config.results`` was trained with another config than
    ``config`` asks for (such a run's numbers are not this config's)."""
    conflicts = {}
    for job in table1_jobs(config):
        try:
            check_run_config(config.result_dir(job.method, job.seed) / "config.json", job)
        except RunConflict as exc:
            conflicts[job.name] = str(exc)
    return conflicts
