"""The whole Table I reproduction: :func:`run_table1` plans every (method, seed) from the
results folder, runs what is left, stores each finished job at once and writes the report;
:class:`Table1Report` says what it did.

A failing job (a conflicting stored run, an error in training or evaluation, a failure to
store its results) is recorded in the report with its traceback and the other jobs go on; the
report's lists are in the jobs' order (method-major), not in the order they finished.
"""

from __future__ import annotations

import traceback
from dataclasses import dataclass, field
from pathlib import Path

from models.experiments.table1.config import Table1Config
from models.experiments.table1.jobs import Job, JobOutcome, table1_jobs
from models.experiments.table1.report import write_report
from models.experiments.table1.runners import run_jobs
from models.experiments.table1.storage import plan, store_outcome

__all__ = ["Table1Report", "run_table1"]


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

    def fail(self, job: Job, error: str, text: str | None = None) -> None:
        """Record ``job`` as failed with ``error`` and the traceback ``text`` (None: the
        exception being handled)."""
        self.failed[job.name] = error
        self.tracebacks[job.name] = traceback.format_exc() if text is None else text


def _planned(config: Table1Config, jobs: list[Job], report: Table1Report) -> list[Job]:
    """The jobs still to run (as :func:`plan` adjusts them); the finished ones go to
    ``report.done``, the unplannable ones to ``report.failed``."""
    todo = []
    for job in jobs:
        try:
            status, planned = plan(job, config)
        except Exception as exc:  # a conflict, an unknown method with stored files, ...
            report.fail(job, f"{type(exc).__name__}: {exc}")
            continue
        if status == "done":
            report.done.append(job.name)
        else:
            todo.append(planned)
    return todo


def _record(config: Table1Config, report: Table1Report, job: Job, outcome: JobOutcome) -> None:
    """Store a finished job's results at once and record it in ``report``."""
    if outcome.error is not None:
        report.fail(job, outcome.error, outcome.traceback)
        return
    try:
        store_outcome(config, job, outcome)
    except Exception as exc:
        report.fail(job, f"storing the results: {type(exc).__name__}: {exc}")
        return
    (report.trained if outcome.trained else report.evaluated).append(job.name)


def _sort_by_job_order(report: Table1Report, jobs: list[Job]) -> None:
    order = {job.name: k for k, job in enumerate(jobs)}
    report.trained.sort(key=order.__getitem__)
    report.evaluated.sort(key=order.__getitem__)
    report.failed = dict(sorted(report.failed.items(), key=lambda item: order[item[0]]))


def run_table1(config: Table1Config) -> Table1Report:
    """The whole reproduction: plan every (method, seed) from the results folder, run what is
    left (:func:`run_jobs`), store each finished job at once (:func:`store_outcome`) and write
    the report (:func:`write_report`). With ``config.report_only`` only the report.

    Raises:
        RunConflict: from :func:`write_report` (``config.report_only`` and a stored run of
            another config).
    """
    report = Table1Report()
    if not config.report_only:
        jobs = table1_jobs(config)
        run_jobs(
            _planned(config, jobs, report), workers=config.workers, ray=config.ray,
            progress=config.progress,
            on_outcome=lambda job, outcome: _record(config, report, job, outcome),
        )  # fmt: skip
        _sort_by_job_order(report, jobs)
    report.written = write_report(config)
    return report
