"""Writing the Table I report into a results folder, from the files there alone:
:func:`write_report`.

It writes ``table.md`` / ``table.json`` (:func:`~models.experiments.table1.table.table1_table`,
plus the command), ``training_curves.png`` / ``training_curves.csv`` (the paper's Fig. 3,
:mod:`models.experiments.table1.curves`; only when a run has an ``episodes.csv``) and
``commands.md`` (:func:`~models.experiments.table1.storage.commands_md`), each atomically.
"""

from __future__ import annotations

from pathlib import Path

from envs.files import write_text_atomic
from models.experiments.table1.config import Table1Config
from models.experiments.table1.curves import curves_csv, plot_training_curves, training_curves
from models.experiments.table1.jobs import RunConflict, command_line, stored_run_conflicts
from models.experiments.table1.storage import commands_md, json_text
from models.experiments.table1.table import table1_table

__all__ = ["write_report"]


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
        "table.json": write_text_atomic(config.results / "table.json", json_text(data)),
    }
    curves = training_curves(
        config.results, config.methods, config.scenario, config.seeds, config.smooth, conflicts
    )
    png = plot_training_curves(curves, config.results / "training_curves.png", config.smooth)
    if png is not None:
        written["training_curves.png"] = png
        written["training_curves.csv"] = write_text_atomic(
            config.results / "training_curves.csv", curves_csv(curves)
        )
    written["commands.md"] = write_text_atomic(config.results / "commands.md", commands_md(config))
    return written
