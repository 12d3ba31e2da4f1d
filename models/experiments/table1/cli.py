"""The ``cbfqp table1`` command (also ``python -m models.experiments.table1``): :func:`main`
parses the options into a :class:`~models.experiments.table1.config.Table1Config`, runs the
sweep, prints what happened (stderr) and the table (stdout).

Exit status: 0, 1 when a job failed, 2 for a results folder holding runs of another config
with ``--report-only`` (one line on stderr, nothing written) and for the parser's errors.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

from models.cli_util import parse
from models.experiments.table1.config import Table1Config
from models.experiments.table1.jobs import RunConflict
from models.experiments.table1.sweep import Table1Report, run_table1

__all__ = ["main"]


def _print_report(report: Table1Report) -> None:
    """What each job did and what failed (stderr), the table (stdout), the files (stderr)."""
    for title, names in (("done before", report.done), ("trained", report.trained),
                         ("evaluated", report.evaluated)):  # fmt: skip
        if names:
            print(f"cbfqp table1: {title}: {', '.join(names)}", file=sys.stderr)
    for name, error in report.failed.items():
        print(f"cbfqp table1: FAILED {name}: {error}", file=sys.stderr)
    print(report.written["table.md"].read_text(encoding="utf-8"))
    print("wrote " + ", ".join(str(p) for p in report.written.values()), file=sys.stderr)


def main(argv: Sequence[str] | None = None, prog: str | None = None) -> int:
    """``cbfqp table1`` / ``python -m models.experiments.table1``: parse the typed config, run
    the sweep, print what happened and the table; exit status 1 when a job failed."""
    config = parse(Table1Config, argv, prog or "cbfqp table1")
    try:
        report = run_table1(config)
    except RunConflict as exc:
        print(f"cbfqp table1: error: {exc}", file=sys.stderr)
        return 2
    _print_report(report)
    return 1 if report.failed else 0
