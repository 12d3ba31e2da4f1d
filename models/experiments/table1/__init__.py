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

The package, one module per part (each imports only the ones above it in this list):

* :mod:`~models.experiments.table1.config`: :class:`Table1Config` and the shared constants;
* :mod:`~models.experiments.table1.stats`: mean, sample std, moving average;
* :mod:`~models.experiments.table1.jobs`: :class:`Job`, :class:`JobOutcome`, planning the
  sweep (:func:`table1_jobs`), its commands, and the stored-run conflicts;
* :mod:`~models.experiments.table1.storage`: the results folder: what a job still needs, storing
  an outcome, reading evaluations, ``commands.md``;
* :mod:`~models.experiments.table1.runners`: running jobs in local processes or on Ray;
* :mod:`~models.experiments.table1.table` and :mod:`~models.experiments.table1.curves`: Table I
  and the paper's Fig. 3 from the results folder;
* :mod:`~models.experiments.table1.report`: writing the report files;
* :mod:`~models.experiments.table1.sweep`: the whole reproduction (:func:`run_table1`);
* :mod:`~models.experiments.table1.cli`: the command (:func:`main`).

This module re-exports their public names.
"""

from __future__ import annotations

from models.experiments.table1.cli import main
from models.experiments.table1.config import (
    CURVE_METRICS,
    EVAL_SCENARIOS,
    METHOD_NAMES,
    TABLE_METRICS,
    MethodName,
    Table1Config,
)
from models.experiments.table1.curves import Curve, plot_training_curves, training_curves
from models.experiments.table1.jobs import (
    Job,
    JobOutcome,
    RunConflict,
    command_line,
    config_differences,
    stored_run_conflicts,
    table1_jobs,
    train_command,
)
from models.experiments.table1.report import write_report
from models.experiments.table1.runners import run_job, run_jobs
from models.experiments.table1.storage import store_outcome
from models.experiments.table1.sweep import Table1Report, run_table1
from models.experiments.table1.table import table1_table

__all__ = [
    "CURVE_METRICS",
    "EVAL_SCENARIOS",
    "METHOD_NAMES",
    "TABLE_METRICS",
    "Curve",
    "Job",
    "JobOutcome",
    "MethodName",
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
    "stored_run_conflicts",
    "table1_jobs",
    "table1_table",
    "train_command",
    "training_curves",
    "write_report",
]
