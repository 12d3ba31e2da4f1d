"""What a Table I sweep is: :class:`Table1Config` (every field a ``cbfqp table1`` option) and the
constants the other modules of the package share: the learned methods and evaluation scenarios
(the table's rows and columns), the table's and the curves' metrics, the files of a finished
run, and which training config fields a stored run is compared on.

Folders: a (method, seed) runs in ``<runs>/<method>/<scenario>/seed<k>``
(:meth:`Table1Config.run_dir`, scratch) and keeps its small files in
``<results>/<method>/<scenario>/seed<k>`` (:meth:`Table1Config.result_dir`, tracked), where
``<scenario>`` is the training scenario's :func:`scenario_label`.

Standard library at import time, plus :mod:`cbfqp.specs` (the field checks) and the constants
of :mod:`models.experiments.cli` and :mod:`models.rl.train`.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from cbfqp.specs import (
    Choice,
    Instance,
    Int,
    Interval,
    IntTuple,
    Names,
    Optional,
    Real,
    Spec,
    validate_fields,
)
from models.experiments.protocol import DEFAULT_SCENARIOS, EVALUATE_OUT
from models.rl.train import METHODS as TRAINING_METHODS
from models.rl.train import MethodName

__all__ = [
    "CURVE_METRICS",
    "EVAL_SCENARIOS",
    "IGNORED_FIELDS",
    "LAYER_FIELDS",
    "LEGACY_DEFAULTS",
    "METHOD_NAMES",
    "RUN_FILES",
    "TABLE_METRICS",
    "MethodName",
    "Table1Config",
    "scenario_label",
]

METHOD_NAMES: tuple[str, ...] = TRAINING_METHODS
"""The learned methods of Table I: every training method (:data:`models.rl.train.METHODS`)."""

EVAL_SCENARIOS: tuple[str, ...] = DEFAULT_SCENARIOS
"""The evaluation scenarios (the columns of the table): ``cbfqp evaluate``'s default
(:data:`models.experiments.protocol.DEFAULT_SCENARIOS`)."""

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


def scenario_label(scenario: str) -> str:
    """Folder / column name of a scenario: the file stem of a TOML path, a built-in name as is
    (as :func:`models.experiments.evaluation.scenario_label` for a name or path)."""
    return Path(scenario).stem


@dataclass
class Table1Config:
    """What ``cbfqp table1`` trains, evaluates and reports (every field is a command-line
    option: ``--methods rl rl_cbf_joint``, ``--eval-seeds 20``, ...).

    Raises:
        ValueError: a field out of range (``_TABLE1_SPECS``, :mod:`cbfqp.specs`;
            ``Table1Config.<field> must be ..., got ...``): a count below 1 (``episodes``,
            ``eval_seeds``, ``threads``, ``smooth``), negative ``workers``, or a reward /
            penalty weight that is negative or not finite; a repeated method or seed, or two
            evaluation scenarios with one label.
    """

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
    """training override of the filtered methods' jobs: the action the critic learns on (None:
    each method's default, models.rl.train.CRITIC_ACTIONS; an unfiltered method's nominal and
    executed actions are the same)"""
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
        if isinstance(self.eval_scenarios, tuple | list):  # TOML paths given as Path: str
            self.eval_scenarios = tuple(
                os.fspath(s) if isinstance(s, os.PathLike) else s for s in self.eval_scenarios
            )
        self.runs, self.results = Path(self.runs), Path(self.results)
        if self.baselines is not None:
            self.baselines = Path(self.baselines)
        validate_fields(self, _TABLE1_SPECS)
        for name in ("methods", "seeds"):
            values = getattr(self, name)
            if len(set(values)) != len(values):
                raise ValueError(f"Table1Config.{name} must not repeat an entry, got {values}")
        labels = [scenario_label(s) for s in self.eval_scenarios]
        if len(set(labels)) != len(labels):
            raise ValueError(
                f"Table1Config.eval_scenarios must have distinct names, got "
                f"{self.eval_scenarios} (names {labels})"
            )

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
        return scenario_label(self.scenario)

    @property
    def eval_labels(self) -> list[str]:
        """The evaluation scenarios' labels, in order (the table's columns)."""
        return [scenario_label(s) for s in self.eval_scenarios]

    def run_dir(self, method: str, seed: int) -> Path:
        """The scratch folder of the (method, seed) run."""
        return self.runs / method / self.scenario_label / f"seed{seed}"

    def result_dir(self, method: str, seed: int) -> Path:
        """The tracked results folder of the (method, seed) run."""
        return self.results / method / self.scenario_label / f"seed{seed}"


_COUNT = Int(Interval(1))
_OVERRIDE_COUNT = Optional(Int(Interval(1)))
_WEIGHT = Optional(Real(Interval(0.0)))
_TABLE1_SPECS: Mapping[str, Spec] = {
    "methods": Names(),
    "seeds": IntTuple(Interval(0)),
    "scenario": Choice(),
    "episodes": _COUNT,
    "eval_scenarios": Names(),
    "eval_seeds": _COUNT,
    "eval_time_limit_s": Optional(Real(Interval(0.0, low_open=True, unit="s"))),
    "runs": Instance(Path),
    "results": Instance(Path),
    "baselines": Optional(Instance(Path)),
    "baseline_methods": Optional(Names()),
    "workers": Int(Interval(0)),
    "ray": Optional(Choice()),
    "threads": _COUNT,
    "max_episode_steps": _OVERRIDE_COUNT,
    "random_steps": Optional(Int(Interval(0))),
    "batch_size": _OVERRIDE_COUNT,
    "update_every": _OVERRIDE_COUNT,
    "checkpoint_every": _OVERRIDE_COUNT,
    "layer": Optional(Choice(("cascade", "single", "lean"))),
    "critic_action": Optional(Choice(("nominal", "executed"))),
    "pre_activation_weight": _WEIGHT,
    "r_c_weight": _WEIGHT,
    "joint_proximity_weight": _WEIGHT,
    "smooth": _COUNT,
    "report_only": Instance(bool),
    "progress": Instance(bool),
}
"""The check of each :class:`Table1Config` field (the training overrides as
:class:`models.rl.train.TrainConfig` checks them)."""
