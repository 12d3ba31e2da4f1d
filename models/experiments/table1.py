"""The Table I reproduction runner: train every learned method on every seed, evaluate each
policy, and build the paper's Table I and Fig. 3 (``cbfqp table1``)::

    cbfqp table1                                  # the whole reproduction (5 methods x 3 seeds)
    cbfqp table1 --ray auto                       # the same jobs on a running Ray cluster
    cbfqp table1 --report-only                    # table and curves from results/table1 alone
    python -m models.experiments.table1 --help    # the same command

One job is one (method, seed): :func:`models.rl.train.train` on the training scenario in
``runs/<method>/<scenario>/seed<k>`` (the scratch runs folder, ignored by git; a run resumes
from its checkpoint, a finished one returns at once), then
:func:`models.experiments.evaluation.evaluate` of its ``policy.pt`` with the safety layer it
was trained with (:func:`models.experiments.methods.policy_method`) on every evaluation
scenario (resumable too: one file per finished round under ``eval/`` of the run). Jobs run in
parallel: ``workers`` local processes by default, or Ray tasks with ``--ray ADDRESS`` (the
``ray`` extra: ``pip install -e ".[ray]"``). A failing job is reported (job name and error)
and the others go on.

Each finished job's small files go to ``results/<method>/<scenario>/seed<k>/`` (tracked):
``config.json``, ``episodes.csv`` and ``policy.pt`` of the run (not its ``checkpoint/`` or
``tb/``), ``evaluation.json`` (the evaluation summaries, the layout of ``cbfqp evaluate``'s
``results.json``, plus the commands that made them) and ``evaluation.md``. From these files
alone (so without the runs) the report is built:

* ``table.md`` / ``table.json``: the paper's Table I layout, one row per method and per
  scenario the success rate (%), collision rate (%) and done time (s), as mean ± std over the
  training seeds (std: the sample standard deviation, ``ddof = 1``; none for one seed; the
  number of seeds is shown when fewer than configured have finished). Rows of the non-learned
  methods (go-to-goal, ORCA, the filter alone) come from an existing ``cbfqp evaluate``
  ``results.json`` when there is one (``--baselines``, ``--baseline-methods``), one
  deterministic evaluation each.
* ``training_curves.png`` / ``training_curves.csv``: the paper's Fig. 3, success rate,
  collision rate and steps per episode against the episode, one line per method: the mean over
  seeds of each seed's trailing moving average (``--smooth`` episodes) with a ±std band, over
  the episodes every seed of the method has reached.
* ``commands.md``: the command that produced each file.

Resuming: a (method, seed) whose results folder holds a finished run and every evaluation is
skipped; one with a finished run but missing evaluations is only evaluated (its policy sent to
the worker), so the table can be built over several runs of the command and machines. A
results folder that holds a run of another training config (another safety layer, other
hyper-parameters; :func:`config_differences`) is never overwritten: the job fails, saying what
differs.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import json
import math
import os
import shlex
import sys
import time
import traceback
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from envs.files import atomic_path, csv_text, json_ready, write_text_atomic
from models.experiments.cli import DEFAULT_SCENARIOS, EVALUATE_OUT
from models.rl.train import METHODS as TRAINING_METHODS
from models.rl.train import MethodName

__all__ = [
    "CURVE_METRICS",
    "EVAL_SCENARIOS",
    "METHOD_NAMES",
    "TABLE_METRICS",
    "Curve",
    "Job",
    "JobOutcome",
    "RunConflict",
    "Table1Config",
    "Table1Report",
    "command_line",
    "config_differences",
    "main",
    "plot_training_curves",
    "run_job",
    "run_jobs",
    "run_table1",
    "store_outcome",
    "table1_jobs",
    "table1_table",
    "train_command",
    "training_curves",
    "write_report",
]

METHOD_NAMES: tuple[str, ...] = TRAINING_METHODS
"""The learned methods of Table I: every training method (:data:`models.rl.train.METHODS`)."""

EVAL_SCENARIOS: tuple[str, ...] = DEFAULT_SCENARIOS
"""The evaluation scenarios (the columns of the table): ``cbfqp evaluate``'s default
(:data:`models.experiments.cli.DEFAULT_SCENARIOS`)."""

TABLE_METRICS: dict[str, tuple[str, float]] = {
    "success_rate": ("success %", 100.0),
    "collision_rate": ("collision %", 100.0),
    "done_time_s": ("done time s", 1.0),
}
"""Summary key -> (column header, display scale) of the table's three columns per scenario."""

CURVE_METRICS: dict[str, str] = {
    "success": "success rate",
    "collision": "collision rate",
    "steps": "steps per episode",
}
"""``episodes.csv`` column -> panel title of the training curves (the paper's Fig. 3)."""

RUN_FILES = ("config.json", "episodes.csv", "policy.pt")
"""The files of a finished run that are copied to the results folder."""

IGNORED_FIELDS = frozenset({"episodes", "out", "threads", "progress", "checkpoint_every"})
"""Training config fields that do not change what a run learns (``episodes`` is checked on its
own: a shorter run is continued, a longer one is a conflict)."""

LEGACY_DEFAULTS: dict[str, Any] = {"layer": "single"}
"""The value a config field had before it existed, for run configs written before then (a run
without ``layer`` used the single default filter, as ``policy_method`` assumes). Other fields
absent from a stored config are not compared."""

LAYER_FIELDS = frozenset({"layer", "filter"})
"""Fields that only matter to the filtered methods (not compared for the unfiltered ones)."""


@dataclass
class Table1Config:
    """What ``cbfqp table1`` trains, evaluates and reports (every field is a command-line
    option: ``--methods rl rl_cbf_joint``, ``--eval-seeds 20``, ...)."""

    methods: tuple[MethodName, ...] = METHOD_NAMES
    """learned methods to train (the rows of the table; models.rl.train --method)"""
    seeds: tuple[int, ...] = (0, 1, 2)
    """training seeds per method (the table's mean and std are over these)"""
    scenario: str = "train_4"
    """training scenario (built-in name or TOML path)"""
    episodes: int = 200
    """training episodes per run"""
    eval_scenarios: tuple[str, ...] = EVAL_SCENARIOS
    """evaluation scenarios (the table's columns; built-in names or TOML paths)"""
    eval_seeds: int = 20
    """evaluation rounds per scenario: seeds 0..N-1 (the protocol: 20)"""
    eval_time_limit_s: float | None = None
    """override of the evaluation scenarios' time limit (s; for smoke runs only; None: the
    scenario's own)"""
    runs: Path = Path("runs/table1")
    """scratch folder of the runs (checkpoints, TensorBoard, evaluation rounds; ignored by git)"""
    results: Path = Path("results/table1")
    """tracked results folder: per-run small files, the table, the curves, the commands"""
    baselines: Path | None = EVALUATE_OUT / "results.json"
    """results.json of `cbfqp evaluate` whose methods (go-to-goal, ORCA, the filter, shipped
    policies) become extra rows, when the file exists (None: no such rows)"""
    baseline_methods: tuple[str, ...] | None = None
    """the methods of --baselines to show, in this order (None: all but the learned ones)"""
    workers: int = 2
    """jobs at once: local processes (0: one after the other in this process), or with --ray
    the CPUs of the local instance it starts"""
    ray: str | None = None
    """None: local processes; 'local': start a local Ray instance; 'auto' or an address
    (host:port, ray://host:10001): run the jobs as tasks on that Ray cluster"""
    threads: int = 1
    """torch / OpenMP threads per job"""
    max_episode_steps: int | None = None
    """training override (None: the TrainConfig default)"""
    random_steps: int | None = None
    """training override (None: the TrainConfig default)"""
    batch_size: int | None = None
    """training override (None: the TrainConfig default)"""
    update_every: int | None = None
    """training override (None: the TrainConfig default)"""
    checkpoint_every: int | None = None
    """training override (None: the TrainConfig default)"""
    layer: Literal["cascade", "single", "lean"] | None = None
    """safety layer of the filtered methods (None: the TrainConfig default)"""
    critic_action: Literal["nominal", "executed"] | None = None
    """training override: the action the critic learns on (None: each method's default,
    models.rl.train.CRITIC_ACTIONS)"""
    pre_activation_weight: float | None = None
    """training override: TD3Config.pre_activation_weight, the penalty on the actor's squared
    pre-tanh outputs (None: the TrainConfig default, no penalty)"""
    r_c_weight: float | None = None
    """training override of rl_cbf_joint's jobs: the weight of r_c in its reward (None: the
    TrainConfig default, the paper's 1)"""
    joint_proximity_weight: float | None = None
    """training override of rl_cbf_joint's jobs: the env's proximity penalty kept in r_g
    (None: the TrainConfig default, none, as in the paper)"""
    smooth: int = 10
    """moving-average window of the training curves, episodes (1: raw)"""
    report_only: bool = False
    """train and evaluate nothing: rebuild the table, curves and commands from --results"""
    progress: bool = True
    """show a progress bar over the jobs"""

    def __post_init__(self) -> None:
        self.methods = tuple(self.methods)
        self.seeds = tuple(int(s) for s in self.seeds)
        self.eval_scenarios = tuple(str(s) for s in self.eval_scenarios)
        self.runs, self.results = Path(self.runs), Path(self.results)
        if self.baselines is not None:
            self.baselines = Path(self.baselines)
        for name, values in (("methods", self.methods), ("seeds", self.seeds)):
            if len(set(values)) != len(values):
                raise ValueError(f"{name} {values} repeats an entry")
        labels = [_label(s) for s in self.eval_scenarios]
        if len(set(labels)) != len(labels):
            raise ValueError(f"eval scenarios {self.eval_scenarios} share a name: {labels}")
        for name in ("episodes", "eval_seeds", "threads", "smooth"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.workers < 0:
            raise ValueError(f"workers must be >= 0, got {self.workers}")
        for name in ("pre_activation_weight", "r_c_weight", "joint_proximity_weight"):
            weight = getattr(self, name)
            if weight is not None and not 0.0 <= weight < math.inf:
                raise ValueError(f"{name} must be finite and >= 0, got {weight}")

    @property
    def eval_seed_list(self) -> list[int]:
        """The evaluation rounds' seeds."""
        return list(range(self.eval_seeds))

    @property
    def eval_env(self) -> dict[str, Any]:
        """Env overrides of the evaluation (``time_limit_s`` when set)."""
        if self.eval_time_limit_s is None:
            return {}
        return {"time_limit_s": float(self.eval_time_limit_s)}

    @property
    def scenario_label(self) -> str:
        """The training scenario's folder name."""
        return _label(self.scenario)


def _label(scenario: str) -> str:
    """Folder / column name of a scenario (as ``evaluation.scenario_label``)."""
    return Path(scenario).stem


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


def _evaluate_command(config: Table1Config, policy: Path) -> str | None:
    """The ``cbfqp evaluate`` command giving the same evaluation numbers (None with a time
    limit override, which it has no option for)."""
    if config.eval_env:
        return None
    return shlex.join(
        ["cbfqp", "evaluate", "--policy", str(policy), "--scenarios", *config.eval_scenarios,
         "--seeds", str(config.eval_seeds), "--no-gif"]
    )  # fmt: skip


def _result_dir(config: Table1Config, method: str, seed: int) -> Path:
    return config.results / method / config.scenario_label / f"seed{seed}"


def table1_jobs(config: Table1Config) -> list[Job]:
    """The sweep's jobs, method-major (method x seed), each a training config in
    ``runs/<method>/<scenario>/seed<k>`` and the evaluation settings."""
    overrides = {
        name: getattr(config, name)
        for name in ("max_episode_steps", "random_steps", "batch_size", "update_every",
                     "checkpoint_every", "layer", "critic_action")
        if getattr(config, name) is not None
    }  # fmt: skip
    if config.pre_activation_weight is not None:
        from models.rl.td3 import TD3Config

        overrides["td3"] = TD3Config(pre_activation_weight=config.pre_activation_weight)
    joint_overrides = {
        name: getattr(config, name)
        for name in ("r_c_weight", "joint_proximity_weight")
        if getattr(config, name) is not None
    }
    command = command_line(config)
    jobs = []
    for method in config.methods:
        for seed in config.seeds:
            out = config.runs / method / config.scenario_label / f"seed{seed}"
            train = {
                "method": method, "scenario": config.scenario, "seed": seed,
                "episodes": config.episodes, **overrides,
                **(joint_overrides if method == "rl_cbf_joint" else {}), "out": out,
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


def _wanted_config(job: Job) -> dict[str, Any]:
    from models.rl.train import config_json

    return json.loads(config_json(job.train_config()))


def _check_run_config(path: Path, job: Job) -> None:
    """Raise when ``path`` (a ``config.json``) belongs to a run of another config."""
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


class RunConflict(RuntimeError):
    """A runs or results folder holds a run of another training config."""


def stored_run_conflicts(config: Table1Config) -> dict[str, str]:
    """Job name -> why its run in ``config.results`` was trained with another config than
    ``config`` asks for (such a run's numbers are not this config's)."""
    conflicts = {}
    for job in table1_jobs(config):
        try:
            _check_run_config(_result_dir(config, job.method, job.seed) / "config.json", job)
        except RunConflict as exc:
            conflicts[job.name] = str(exc)
    return conflicts


def _episode_rows(path: Path) -> int:
    """Rows of an ``episodes.csv`` (0 when missing)."""
    if not path.exists():
        return 0
    with open(path, encoding="utf-8", newline="") as handle:
        return sum(1 for _ in csv.DictReader(handle))


def _read_evaluation(path: Path) -> dict[str, Any]:
    """A results folder's ``evaluation.json`` (empty dict when missing or unreadable)."""
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}


def _usable_summaries(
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


def _plan(job: Job, config: Table1Config) -> tuple[str, Job]:
    """What a job still needs, from its results folder: ``"done"`` (nothing), ``"evaluate"``
    (the finished run is shipped with the job) or ``"train"``. Raises RunConflict."""
    folder = _result_dir(config, job.method, job.seed)
    _check_run_config(folder / "config.json", job)
    if not all((folder / name).exists() for name in RUN_FILES):
        return "train", job
    if _episode_rows(folder / "episodes.csv") < config.episodes:
        return "train", job  # a shorter run: continue it (from the runs folder's checkpoint)
    stored = _usable_summaries(
        _read_evaluation(folder / "evaluation.json"), job.eval_seeds, job.eval_env
    )
    todo = tuple(s for s in job.eval_scenarios if _label(s) not in stored)
    if not todo:
        return "done", job
    shipped = {name: (folder / name).read_bytes() for name in RUN_FILES}
    return "evaluate", dataclasses.replace(job, eval_scenarios=todo, shipped=shipped)


def _set_threads(threads: int) -> None:
    """Limit this process's torch and OpenMP threads (a worker's first act)."""
    for name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ[name] = str(threads)
    import torch

    torch.set_num_threads(threads)


def _write_bytes_if_changed(path: Path, data: bytes) -> bool:
    """Write ``data`` atomically unless the file already holds it; True when written."""
    if path.exists() and path.read_bytes() == data:
        return False
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return True


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()[:16]


def run_job(job: Job) -> JobOutcome:
    """Run one job (in a worker process, a Ray task or this process): train (or resume) unless
    the run was shipped, then evaluate the policy on the job's scenarios. Never raises: a
    failure comes back as the outcome's ``error`` and ``traceback``."""
    start = time.perf_counter()
    try:
        _set_threads(job.threads)
        outcome = _run_job(job)
    except Exception as exc:
        return JobOutcome(
            job.name, error=f"{type(exc).__name__}: {exc}", traceback=traceback.format_exc(),
            seconds=time.perf_counter() - start,
        )  # fmt: skip
    outcome.seconds = time.perf_counter() - start
    return outcome


def _run_job(job: Job) -> JobOutcome:
    from models.experiments.evaluation import evaluate, scenario_label
    from models.experiments.methods import policy_method
    from models.rl.train import train

    config = job.train_config()
    out = job.run_dir
    _check_run_config(out / "config.json", job)
    if job.shipped:
        source = out / "from_results"  # kept apart from the run's own files
        for name, data in job.shipped.items():
            _write_bytes_if_changed(source / name, data)
        policy_path = source / "policy.pt"
    else:
        progress = train(config)
        if progress["episode"] < config.episodes:
            raise RuntimeError(f"training stopped at episode {progress['episode']}")
        policy_path = out / "policy.pt"
    policy_bytes = policy_path.read_bytes()
    method = policy_method(policy_path)
    summaries = {}
    for scenario in job.eval_scenarios:
        label = scenario_label(scenario)
        result = evaluate(
            method.policy, scenario, job.eval_seeds, env_wrapper=method.env_wrapper,
            out_dir=out / "eval" / _sha(policy_bytes) / label, progress=False,
            method=method.name, **method.env_kwargs, **job.eval_env,
        )  # fmt: skip
        summaries[label] = result.summary()
    files = {} if job.shipped else {name: (out / name).read_bytes() for name in RUN_FILES}
    return JobOutcome(job.name, trained=not job.shipped, files=files, summaries=summaries)


def _failed(job: Job, exc: BaseException) -> JobOutcome:
    text = "".join(traceback.format_exception(exc))
    return JobOutcome(job.name, error=f"{type(exc).__name__}: {exc}", traceback=text)


def run_jobs(
    jobs: Sequence[Job],
    *,
    workers: int = 2,
    ray: str | None = None,
    progress: bool = True,
    on_outcome: Callable[[Job, JobOutcome], None] | None = None,
) -> list[JobOutcome]:
    """Run the jobs in parallel and return their outcomes in the order of ``jobs``.

    Args:
        jobs: the jobs (:func:`table1_jobs`).
        workers: local processes (spawned, each limited to its job's threads); 0 runs the jobs
            one after the other in this process. With ``ray = "local"``: the CPUs of the local
            Ray instance (``workers x threads``).
        ray: None for local processes; ``"local"`` starts a local Ray instance (shut down at
            the end); ``"auto"`` or an address connects to a running cluster (whose workers
            must have this project installed). Each job is a task of ``threads`` CPUs.
        progress: a tqdm bar over the jobs (stderr).
        on_outcome: called in this process with each (job, outcome) as it finishes (e.g. to
            store its results at once).

    Raises:
        ImportError: ``ray`` given but the package is missing (the ``ray`` extra).
    """
    from tqdm import tqdm

    outcomes: dict[int, JobOutcome] = {}
    bar = tqdm(total=len(jobs), desc="table1 jobs", disable=not progress, file=sys.stderr)

    def finish(index: int, outcome: JobOutcome) -> None:
        outcomes[index] = outcome
        if on_outcome is not None:
            on_outcome(jobs[index], outcome)
        bar.update(1)
        failed = sum(o.error is not None for o in outcomes.values())
        bar.set_postfix_str(f"last {outcome.name}" + (f", {failed} failed" if failed else ""))

    try:
        if not jobs:
            pass
        elif ray is not None:
            _run_ray(jobs, ray, workers, finish)
        elif workers == 0:
            for index, job in enumerate(jobs):
                finish(index, run_job(job))
        else:
            _run_processes(jobs, workers, finish)
    finally:
        bar.close()
    return [outcomes[i] for i in range(len(jobs))]


def _run_processes(
    jobs: Sequence[Job], workers: int, finish: Callable[[int, JobOutcome], None]
) -> None:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    threads = max(job.threads for job in jobs)
    context = multiprocessing.get_context("spawn")  # no forked torch / OpenMP state
    pool = ProcessPoolExecutor(
        max_workers=min(workers, len(jobs)), mp_context=context,
        initializer=_set_threads, initargs=(threads,),
    )  # fmt: skip
    try:
        futures = {pool.submit(run_job, job): index for index, job in enumerate(jobs)}
        for future in as_completed(futures):
            index = futures[future]
            try:
                outcome = future.result()
            except Exception as exc:  # the worker died (killed, out of memory, ...)
                outcome = _failed(jobs[index], exc)
            finish(index, outcome)
    except BaseException:  # Ctrl-C: drop the queued jobs, leave (runs resume from checkpoints)
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown()


def _import_ray() -> Any:
    try:
        import ray
    except ImportError as exc:
        raise ImportError(
            "cbfqp table1 --ray needs the ray package, the project's `ray` extra: "
            'pip install -e ".[ray]"'
        ) from exc
    return ray


def _run_ray(
    jobs: Sequence[Job], address: str, workers: int, finish: Callable[[int, JobOutcome], None]
) -> None:
    ray = _import_ray()
    threads = max(job.threads for job in jobs)
    started = not ray.is_initialized()
    if started:
        if address == "local":
            ray.init(
                num_cpus=max(workers, 1) * threads, include_dashboard=False,
                log_to_driver=False,
            )  # fmt: skip
        else:
            ray.init(address=address, log_to_driver=False)
    try:
        task = ray.remote(num_cpus=threads, max_retries=0)(run_job)
        refs = {task.remote(job): index for index, job in enumerate(jobs)}
        pending = list(refs)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            for ref in ready:
                index = refs[ref]
                try:
                    outcome = ray.get(ref)
                except Exception as exc:  # the task's worker died
                    outcome = _failed(jobs[index], exc)
                finish(index, outcome)
    finally:
        if started:
            ray.shutdown()


def _json_text(data: Any) -> str:
    return json.dumps(json_ready(data), indent=2, default=str) + "\n"


class _StoredResult:
    """A stored summary in the shape ``format_table`` reads (``scenario``, ``summary()``)."""

    def __init__(self, summary: Mapping[str, Any]) -> None:
        self.scenario = summary["scenario"]
        self._summary = {
            k: (math.nan if v is None else v) for k, v in summary.items()
        }  # JSON null -> nan

    def summary(self) -> dict[str, Any]:
        return self._summary


def store_outcome(config: Table1Config, job: Job, outcome: JobOutcome) -> Path | None:
    """Write a finished job's files into its results folder (atomically, a file only when its
    content changed): the run's files when it trained, and ``evaluation.json`` /
    ``evaluation.md`` with this job's summaries plus the stored ones it did not redo. Returns
    the folder, or None for a failed job (nothing written)."""
    from models.experiments.evaluation import format_table

    if outcome.error is not None:
        return None
    folder = _result_dir(config, job.method, job.seed)
    for name, data in outcome.files.items():
        _write_bytes_if_changed(folder / name, data)
    previous = _read_evaluation(folder / "evaluation.json")
    kept: dict[str, dict[str, Any]] = {}
    if not outcome.trained:  # the same policy: keep its earlier summaries
        kept = _usable_summaries(previous, job.eval_seeds, job.eval_env)
    by_label = {**kept, **outcome.summaries}
    labels = [_label(s) for s in config.eval_scenarios]  # the config's order, then the others
    summaries = [by_label[k] for k in labels if k in by_label]
    summaries += [s for k, s in by_label.items() if k not in labels]
    commands = dict(previous.get("commands", {})) if not outcome.trained else {}
    if outcome.trained:
        commands["trained_by"] = job.command
        commands["train_equivalent"] = train_command(job)
    commands["evaluated_by"] = job.command
    commands.pop("evaluate_equivalent", None)
    equivalent = _evaluate_command(config, folder / "policy.pt")
    if equivalent is not None:
        commands["evaluate_equivalent"] = equivalent
    evaluation = {
        "seeds": list(job.eval_seeds), "skipped_methods": [], "results": summaries,
        "eval_env": dict(job.eval_env), "commands": commands,
    }  # fmt: skip
    _write_bytes_if_changed(folder / "evaluation.json", _json_text(evaluation).encode())
    stored = [_StoredResult(json_ready(s)) for s in summaries]
    table = format_table({job.method: stored}, details=True)
    _write_bytes_if_changed(folder / "evaluation.md", (table + "\n").encode())
    return folder


def _stat(values: Sequence[float]) -> dict[str, Any]:
    """Mean, sample std (None for one value) and count of the finite values."""
    finite = [float(v) for v in values if v is not None and math.isfinite(v)]
    n = len(finite)
    mean = sum(finite) / n if n else None
    std = None
    if n > 1:
        std = math.sqrt(sum((v - mean) ** 2 for v in finite) / (n - 1))
    return {"mean": mean, "std": std, "n": n}


def _learned_rows(config: Table1Config, leave_out: Collection[str]) -> list[dict[str, Any]]:
    rows = []
    for method in config.methods:
        per_seed: dict[int, dict[str, dict[str, Any]]] = {}
        for seed in config.seeds:
            if f"{method}/seed{seed}" in leave_out:
                continue
            evaluation = _read_evaluation(_result_dir(config, method, seed) / "evaluation.json")
            usable = _usable_summaries(evaluation, config.eval_seed_list, config.eval_env)
            if usable:
                per_seed[seed] = usable
        scenarios: dict[str, dict[str, Any]] = {}
        for scenario in map(_label, config.eval_scenarios):
            seeds = [s for s in config.seeds if scenario in per_seed.get(s, {})]
            if not seeds:
                continue
            cell: dict[str, Any] = {"seeds": seeds}
            for metric in TABLE_METRICS:
                values = [per_seed[s][scenario].get(metric) for s in seeds]
                cell[metric] = {**_stat(values), "values": values}
            scenarios[scenario] = cell
        rows.append({"method": method, "kind": "learned", "seeds": list(config.seeds),
                     "scenarios": scenarios})  # fmt: skip
    return rows


def _baseline_rows(config: Table1Config) -> tuple[list[dict[str, Any]], dict[str, Any] | None]:
    """Rows of the non-learned methods in ``config.baselines`` (none when it is missing)."""
    path = config.baselines
    if path is None or not path.exists():
        return [], None
    data = json.loads(path.read_text(encoding="utf-8"))
    labels = list(map(_label, config.eval_scenarios))
    wanted = config.baseline_methods
    rows: dict[str, dict[str, Any]] = {}
    for summary in data.get("results", []):
        method, scenario = summary["method"], summary["scenario"]
        if scenario not in labels:
            continue
        if (method in METHOD_NAMES) if wanted is None else (method not in wanted):
            continue
        row = rows.setdefault(method, {"method": method, "kind": "baseline", "scenarios": {}})
        cell: dict[str, Any] = {"seeds": [0]}
        for metric in TABLE_METRICS:
            value = summary.get(metric)
            cell[metric] = {**_stat([value]), "values": [value]}
        row["scenarios"][scenario] = cell
    source = {"path": str(path), "eval_seeds": data.get("seeds")}
    if wanted is not None:
        return [rows[m] for m in wanted if m in rows], source
    return list(rows.values()), source


def _cell_text(cell: Mapping[str, Any] | None, metric: str, seeds: int) -> str:
    if cell is None or cell[metric]["mean"] is None:
        return "-"
    scale = TABLE_METRICS[metric][1]
    stat = cell[metric]
    text = f"{scale * stat['mean']:.1f}"
    if stat["std"] is not None:
        text += f" ± {scale * stat['std']:.1f}"
    if stat["n"] < seeds:
        text += f" (n={stat['n']})"
    return text


def table1_table(
    config: Table1Config, leave_out: Mapping[str, str] | None = None
) -> tuple[str, dict[str, Any]]:
    """Table I from the results folder: the markdown text and the same numbers as a dict.

    Rows: the methods of ``config.baselines`` (when that file exists; ``baseline_methods``, or
    all but the learned ones), then the learned methods of ``config`` from their seeds'
    ``evaluation.json`` (summaries made with ``config``'s evaluation rounds only). Per scenario
    and metric (:data:`TABLE_METRICS`): ``mean``, ``std`` (sample std over the seeds, None for
    one), ``n`` (seeds), ``values`` (per seed, in ``seeds`` order) and ``seeds``. Rates are
    fractions in the dict, % in the text. ``leave_out``: job name (``<method>/seed<k>``) ->
    why its stored run is not used (the text and the dict say so).
    """
    leave_out = dict(leave_out or {})
    labels = list(map(_label, config.eval_scenarios))
    baselines, source = _baseline_rows(config)
    rows = baselines + _learned_rows(config, leave_out)
    header = ["method"] + [f"{s} {TABLE_METRICS[m][0]}" for s in labels for m in TABLE_METRICS]
    lines = ["| " + " | ".join(header) + " |", "|---|" + "---:|" * (len(header) - 1)]
    for row in rows:
        seeds = len(config.seeds) if row["kind"] == "learned" else 1
        cells = [
            _cell_text(row["scenarios"].get(s), m, seeds) for s in labels for m in TABLE_METRICS
        ]
        lines.append(f"| {row['method']} | " + " | ".join(cells) + " |")
    compact = ["| method | " + " | ".join(labels) + " |", "|---|" + "---|" * len(labels)]
    for row in rows:
        cells = [
            " / ".join(_cell_text(row["scenarios"].get(s), m, 0) for m in TABLE_METRICS)
            for s in labels
        ]
        name = row["method"]
        found = [c[m]["n"] for c in row["scenarios"].values() for m in TABLE_METRICS]
        if row["kind"] == "learned" and max(found, default=0) < len(config.seeds):
            name += f" ({max(found, default=0)} of {len(config.seeds)} seeds)"
        compact.append(f"| {name} | " + " | ".join(cells) + " |")
    seeds_text = ", ".join(map(str, config.seeds))
    intro = [
        "# Table I",
        "",
        f"Learned methods: trained on `{config.scenario}` for {config.episodes} episodes with "
        f"seeds {seeds_text}; each policy evaluated for {config.eval_seeds} rounds (seeds "
        f"0..{config.eval_seeds - 1}) per scenario"
        + (f", time limit {config.eval_time_limit_s:g} s" if config.eval_env else "")
        + ". Cells: mean ± std over the training seeds (sample std; `(n=k)`: only k seeds "
        "finished so far). Success and collision rates in % of robot-episodes, done time in s "
        "(mean episode duration).",
    ]
    if source is not None:
        intro += [
            "",
            f"Rows without a spread ({', '.join(r['method'] for r in baselines) or 'none'}): "
            f"one evaluation each (no training seeds), from `{source['path']}` (evaluation "
            f"seeds {_seeds_text(source['eval_seeds'])}).",
        ]
    if leave_out:
        intro += ["", "Left out, trained with another config than this table's command:"]
        intro += [f"- `{name}`: {why}" for name, why in leave_out.items()]
    compact_intro = (
        "The same numbers, one cell per scenario: success % / collision % / done time s."
    )
    text = "\n".join([*intro, "", *lines, "", compact_intro, "", *compact]) + "\n"
    data = {
        "training": {"scenario": config.scenario, "episodes": config.episodes,
                     "seeds": list(config.seeds)},
        "evaluation": {"scenarios": labels, "seeds": config.eval_seed_list,
                       "env": config.eval_env},
        "std": "sample standard deviation over the training seeds (ddof = 1); null for one",
        "baselines": source,
        "left_out": leave_out,
        "rows": rows,
    }  # fmt: skip
    return text, json_ready(data)


def _seeds_text(seeds: Any) -> str:
    if isinstance(seeds, list) and seeds == list(range(len(seeds))) and seeds:
        return f"0..{len(seeds) - 1}"
    return str(seeds)


def _read_curve(path: Path) -> dict[str, list[float]]:
    with open(path, encoding="utf-8", newline="") as handle:
        rows = list(csv.DictReader(handle))
    return {metric: [float(r[metric]) for r in rows] for metric in CURVE_METRICS}


def _moving_average(values: Sequence[float], window: int) -> list[float]:
    """Trailing moving average: entry k is the mean of the last ``min(k + 1, window)``."""
    out, total = [], 0.0
    for k, value in enumerate(values):
        total += value
        if k >= window:
            total -= values[k - window]
        out.append(total / min(k + 1, window))
    return out


@dataclass
class Curve:
    """One method's training curves over seeds.

    Attributes:
        method: training method.
        seeds: the seeds with an ``episodes.csv``.
        lengths: episodes each of those seeds has reached.
        episodes: the common length plotted (the shortest seed's).
        mean: metric -> per-episode mean over seeds of the smoothed curves.
        std: metric -> per-episode sample std over seeds (None for one seed).
    """

    method: str
    seeds: list[int]
    lengths: list[int]
    episodes: int
    mean: dict[str, list[float]]
    std: dict[str, list[float] | None]


def training_curves(
    results: Path,
    methods: Sequence[str],
    scenario: str,
    seeds: Sequence[int],
    smooth: int = 10,
    leave_out: Collection[str] = (),
) -> list[Curve]:
    """The curves of the paper's Fig. 3 from ``results/<method>/<scenario>/seed<k>/
    episodes.csv``: per method, each seed's :data:`CURVE_METRICS` smoothed by a trailing moving
    average of ``smooth`` episodes, cut to the shortest seed's length, then mean and sample std
    over the seeds. Methods without any file, and the runs named in ``leave_out``
    (``<method>/seed<k>``), are left out."""
    curves = []
    for method in methods:
        found = {}
        for seed in seeds:
            if f"{method}/seed{seed}" in leave_out:
                continue
            path = Path(results) / method / _label(scenario) / f"seed{seed}" / "episodes.csv"
            if path.exists():
                data = _read_curve(path)
                if data["steps"]:
                    found[seed] = data
        if not found:
            continue
        lengths = [len(d["steps"]) for d in found.values()]
        common = min(lengths)
        mean: dict[str, list[float]] = {}
        std: dict[str, list[float] | None] = {}
        for metric in CURVE_METRICS:
            smoothed = [_moving_average(d[metric], smooth)[:common] for d in found.values()]
            stats = [_stat(column) for column in zip(*smoothed, strict=True)]
            mean[metric] = [s["mean"] for s in stats]
            std[metric] = [s["std"] for s in stats] if len(found) > 1 else None
        curves.append(Curve(method, list(found), lengths, common, mean, std))
    return curves


def plot_training_curves(curves: Sequence[Curve], path: Path, smooth: int = 10) -> Path | None:
    """Plot the paper's Fig. 3 (success rate, collision rate, steps per episode against the
    episode; one line per method with a ±std band) to ``path`` (PNG, Agg, atomically). A
    method whose seeds have different lengths is plotted over the common episodes and says so
    in the legend. Returns the path, or None when there is no curve (nothing written)."""
    if not curves:
        return None
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=(15, 4.2), layout="constrained")
    FigureCanvasAgg(figure)
    axes = figure.subplots(1, len(CURVE_METRICS))
    for k, curve in enumerate(curves):
        color = f"C{k}"
        episodes = list(range(1, curve.episodes + 1))
        label = f"{curve.method} ({len(curve.seeds)} seed{'s' if len(curve.seeds) > 1 else ''}"
        if len(set(curve.lengths)) > 1:
            label += f"; first {curve.episodes} of {max(curve.lengths)} episodes"
        label += ")"
        for ax, metric in zip(axes, CURVE_METRICS, strict=True):
            mean = curve.mean[metric]
            ax.plot(episodes, mean, color=color, label=label, linewidth=1.5)
            std = curve.std[metric]
            if std is not None:
                low = [m - s for m, s in zip(mean, std, strict=True)]
                high = [m + s for m, s in zip(mean, std, strict=True)]
                ax.fill_between(episodes, low, high, color=color, alpha=0.2, linewidth=0)
    for ax, title in zip(axes, CURVE_METRICS.values(), strict=True):
        ax.set_title(title)
        ax.set_xlabel("episode")
        ax.grid(alpha=0.3)
    for ax in axes[:2]:
        ax.set_ylim(-0.02, 1.02)
    axes[0].legend(fontsize=8, loc="best")
    figure.suptitle(f"Training curves: mean ± std over seeds, moving average of {smooth} episodes")
    with atomic_path(path) as tmp:
        figure.savefig(tmp, dpi=110, format="png")
    return Path(path)


def _curves_csv(curves: Sequence[Curve]) -> str:
    columns = ["method", "episode", "seeds"]
    for metric in CURVE_METRICS:
        columns += [f"{metric}_mean", f"{metric}_std"]
    rows = []
    for curve in curves:
        for e in range(curve.episodes):
            row: list[Any] = [curve.method, e + 1, len(curve.seeds)]
            for metric in CURVE_METRICS:
                std = curve.std[metric]
                row += [f"{curve.mean[metric][e]:.6g}", "" if std is None else f"{std[e]:.6g}"]
            rows.append(row)
    return csv_text(rows, columns)


def _commands_md(config: Table1Config) -> str:
    report = command_line(config)
    rerun = command_line(dataclasses.replace(config, report_only=True))
    lines = [
        "# Commands",
        "",
        "Written by `cbfqp table1` (`models/experiments/table1.py`); run from the repository root.",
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
            folder = _result_dir(config, method, seed)
            if not (folder / "episodes.csv").exists():
                continue
            commands = _read_evaluation(folder / "evaluation.json").get("commands", {})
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
            lines.append(f"| `{relative}` | {trained} | {evaluated} |")
    return "\n".join(lines) + "\n"


def write_report(config: Table1Config) -> dict[str, Path]:
    """Build ``table.md``, ``table.json``, ``training_curves.png`` (when a run has an
    ``episodes.csv``), ``training_curves.csv`` and ``commands.md`` in ``config.results`` from
    the files there alone; returns name -> path of what was written. A run there trained with
    another config than ``config`` asks for (:func:`stored_run_conflicts`) is left out of the
    table and the curves, which say so; with ``config.report_only`` it is an error instead.

    Raises:
        RunConflict: ``config.report_only`` and a stored run of another config (nothing is
            written).
    """
    conflicts = stored_run_conflicts(config)
    if conflicts and config.report_only:
        raise RunConflict(
            "the results folder holds runs of another config than the one asked for; give the "
            "options they were trained with:\n" + "\n".join(conflicts.values())
        )
    text, data = table1_table(config, conflicts)
    data["command"] = command_line(config)
    written = {
        "table.md": write_text_atomic(config.results / "table.md", text),
        "table.json": write_text_atomic(config.results / "table.json", _json_text(data)),
    }
    curves = training_curves(
        config.results, config.methods, config.scenario, config.seeds, config.smooth, conflicts
    )
    png = plot_training_curves(curves, config.results / "training_curves.png", config.smooth)
    if png is not None:
        written["training_curves.png"] = png
        written["training_curves.csv"] = write_text_atomic(
            config.results / "training_curves.csv", _curves_csv(curves)
        )
    written["commands.md"] = write_text_atomic(config.results / "commands.md", _commands_md(config))
    return written


@dataclass
class Table1Report:
    """What :func:`run_table1` did.

    Attributes:
        done: jobs that were already finished and evaluated (nothing run).
        trained: jobs that trained (or resumed training) and were evaluated.
        evaluated: jobs whose finished run was only evaluated.
        failed: job name -> error (``"<Type>: <message>"``).
        tracebacks: job name -> traceback text of the failure.
        written: report file name -> path.
    """

    done: list[str] = field(default_factory=list)
    trained: list[str] = field(default_factory=list)
    evaluated: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)
    tracebacks: dict[str, str] = field(default_factory=dict)
    written: dict[str, Path] = field(default_factory=dict)


def run_table1(config: Table1Config) -> Table1Report:
    """The whole reproduction: plan every (method, seed) from the results folder, run what is
    left (:func:`run_jobs`), store each finished job at once (:func:`store_outcome`) and write
    the report (:func:`write_report`). With ``config.report_only`` only the report."""
    report = Table1Report()
    if not config.report_only:
        todo: list[Job] = []
        jobs = table1_jobs(config)
        for job in jobs:
            try:
                status, planned = _plan(job, config)
            except Exception as exc:  # a conflict, an unknown method with stored files, ...
                report.failed[job.name] = f"{type(exc).__name__}: {exc}"
                report.tracebacks[job.name] = traceback.format_exc()
                continue
            if status == "done":
                report.done.append(job.name)
            else:
                todo.append(planned)

        def on_outcome(job: Job, outcome: JobOutcome) -> None:
            if outcome.error is not None:
                report.failed[job.name] = outcome.error
                report.tracebacks[job.name] = outcome.traceback
                return
            try:
                store_outcome(config, job, outcome)
            except Exception as exc:
                report.failed[job.name] = f"storing the results: {type(exc).__name__}: {exc}"
                report.tracebacks[job.name] = traceback.format_exc()
                return
            (report.trained if outcome.trained else report.evaluated).append(job.name)

        run_jobs(
            todo, workers=config.workers, ray=config.ray, progress=config.progress,
            on_outcome=on_outcome,
        )  # fmt: skip
        order = {job.name: k for k, job in enumerate(jobs)}  # the job order, not completion's
        report.trained.sort(key=order.__getitem__)
        report.evaluated.sort(key=order.__getitem__)
        report.failed = dict(sorted(report.failed.items(), key=lambda item: order[item[0]]))
    report.written = write_report(config)
    return report


def main(argv: Sequence[str] | None = None, prog: str | None = None) -> int:
    """``cbfqp table1`` / ``python -m models.experiments.table1``: parse the typed config, run
    the sweep, print what happened and the table; exit status 1 when a job failed."""
    import tyro

    config = tyro.cli(Table1Config, args=argv, prog=prog or "cbfqp table1")
    try:
        report = run_table1(config)
    except RunConflict as exc:
        print(f"cbfqp table1: error: {exc}", file=sys.stderr)
        return 2
    for title, names in (("done before", report.done), ("trained", report.trained),
                         ("evaluated", report.evaluated)):  # fmt: skip
        if names:
            print(f"cbfqp table1: {title}: {', '.join(names)}", file=sys.stderr)
    for name, error in report.failed.items():
        print(f"cbfqp table1: FAILED {name}: {error}", file=sys.stderr)
    print(report.written["table.md"].read_text(encoding="utf-8"))
    print("wrote " + ", ".join(str(p) for p in report.written.values()), file=sys.stderr)
    return 1 if report.failed else 0


if __name__ == "__main__":  # through the package name, so that workers unpickle its objects
    from models.experiments.table1 import main as _main

    raise SystemExit(_main())
