"""The paper's Table I from a results folder alone: :func:`table1_table`.

Rows: the non-learned methods of ``config.baselines`` (a ``cbfqp evaluate`` ``results.json``,
when it exists; one deterministic evaluation each), then the learned methods of the config from
their seeds' ``evaluation.json`` (summaries of the config's evaluation rounds and env only).
Per scenario and metric (:data:`~models.experiments.table1.config.TABLE_METRICS`): mean and
sample std (``ddof = 1``) over the training seeds. Rates are fractions in the dict and % in the
text; done time is in s. Reads files, writes none (:mod:`models.experiments.table1.report`
writes them).
"""

from __future__ import annotations

import json
from collections.abc import Collection, Mapping, Sequence
from typing import Any

from envs.files import json_ready
from models.experiments.table1.config import METHOD_NAMES, TABLE_METRICS, Table1Config
from models.experiments.table1.stats import stat
from models.experiments.table1.storage import read_evaluation, usable_summaries

__all__ = ["table1_table"]

Row = dict[str, Any]
"""One row of the table: ``method``, ``kind`` ("learned" / "baseline"), ``scenarios`` (label
-> cell: ``seeds`` and per metric ``mean``, ``std``, ``n``, ``values``), and for a learned row
``seeds`` (the configured ones)."""


def _cell(values: Sequence[Any], seeds: list[int]) -> dict[str, Any]:
    """A table cell: its seeds and per metric the stats of ``values[k]`` (a metric -> value
    mapping per seed)."""
    cell: dict[str, Any] = {"seeds": seeds}
    for metric in TABLE_METRICS:
        column = [v.get(metric) for v in values]
        cell[metric] = {**stat(column), "values": column}
    return cell


def _learned_rows(config: Table1Config, leave_out: Collection[str]) -> list[Row]:
    """One row per learned method of ``config``, from its seeds' ``evaluation.json`` (seeds
    named in ``leave_out`` skipped)."""
    rows = []
    for method in config.methods:
        per_seed: dict[int, dict[str, dict[str, Any]]] = {}
        for seed in config.seeds:
            if f"{method}/seed{seed}" in leave_out:
                continue
            evaluation = read_evaluation(config.result_dir(method, seed) / "evaluation.json")
            usable = usable_summaries(evaluation, config.eval_seed_list, config.eval_env)
            if usable:
                per_seed[seed] = usable
        scenarios: dict[str, dict[str, Any]] = {}
        for scenario in config.eval_labels:
            seeds = [s for s in config.seeds if scenario in per_seed.get(s, {})]
            if seeds:
                scenarios[scenario] = _cell([per_seed[s][scenario] for s in seeds], seeds)
        rows.append({"method": method, "kind": "learned", "seeds": list(config.seeds),
                     "scenarios": scenarios})  # fmt: skip
    return rows


def _baseline_rows(config: Table1Config) -> tuple[list[Row], dict[str, Any] | None]:
    """Rows of the non-learned methods in ``config.baselines`` and where they came from (the
    path and its evaluation seeds); none when the file is missing."""
    path = config.baselines
    if path is None or not path.exists():
        return [], None
    data = json.loads(path.read_text(encoding="utf-8"))
    labels = config.eval_labels
    wanted = config.baseline_methods
    rows: dict[str, Row] = {}
    for summary in data.get("results", []):
        method, scenario = summary["method"], summary["scenario"]
        if scenario not in labels:
            continue
        if (method in METHOD_NAMES) if wanted is None else (method not in wanted):
            continue
        row = rows.setdefault(method, {"method": method, "kind": "baseline", "scenarios": {}})
        row["scenarios"][scenario] = _cell([summary], [0])
    source = {"path": str(path), "eval_seeds": data.get("seeds")}
    if wanted is not None:
        return [rows[m] for m in wanted if m in rows], source
    return list(rows.values()), source


def _cell_text(cell: Mapping[str, Any] | None, metric: str, seeds: int) -> str:
    """``mean ± std`` of one metric in display units, ``(n=k)`` when fewer than ``seeds``."""
    if cell is None or cell[metric]["mean"] is None:
        return "-"
    scale = TABLE_METRICS[metric][1]
    entry = cell[metric]
    text = f"{scale * entry['mean']:.1f}"
    if entry["std"] is not None:
        text += f" ± {scale * entry['std']:.1f}"
    if entry["n"] < seeds:
        text += f" (n={entry['n']})"
    return text


def _wide_lines(config: Table1Config, rows: Sequence[Row]) -> list[str]:
    """The markdown table with one column per (scenario, metric)."""
    labels = config.eval_labels
    header = ["method"] + [f"{s} {TABLE_METRICS[m][0]}" for s in labels for m in TABLE_METRICS]
    lines = ["| " + " | ".join(header) + " |", "|---|" + "---:|" * (len(header) - 1)]
    for row in rows:
        seeds = len(config.seeds) if row["kind"] == "learned" else 1
        cells = [
            _cell_text(row["scenarios"].get(s), m, seeds) for s in labels for m in TABLE_METRICS
        ]
        lines.append(f"| {row['method']} | " + " | ".join(cells) + " |")
    return lines


def _compact_lines(config: Table1Config, rows: Sequence[Row]) -> list[str]:
    """The markdown table with one column per scenario (``success / collision / done time``);
    a learned row with fewer seeds than configured says how many."""
    labels = config.eval_labels
    lines = ["| method | " + " | ".join(labels) + " |", "|---|" + "---|" * len(labels)]
    for row in rows:
        cells = [
            " / ".join(_cell_text(row["scenarios"].get(s), m, 0) for m in TABLE_METRICS)
            for s in labels
        ]
        name = row["method"]
        found = [c[m]["n"] for c in row["scenarios"].values() for m in TABLE_METRICS]
        if row["kind"] == "learned" and max(found, default=0) < len(config.seeds):
            name += f" ({max(found, default=0)} of {len(config.seeds)} seeds)"
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return lines


def _seeds_text(seeds: Any) -> str:
    """``0..N-1`` for the seeds 0 to N-1, else the seeds as given."""
    if isinstance(seeds, list) and seeds == list(range(len(seeds))) and seeds:
        return f"0..{len(seeds) - 1}"
    return str(seeds)


def _intro_lines(
    config: Table1Config,
    baselines: Sequence[Row],
    source: Mapping[str, Any] | None,
    leave_out: Mapping[str, str],
) -> list[str]:
    """The title and the paragraphs above the tables: what was trained and evaluated, what a
    cell is, where the baseline rows come from, and which stored runs are left out."""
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
    return intro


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
    baselines, source = _baseline_rows(config)
    rows = baselines + _learned_rows(config, leave_out)
    compact_intro = (
        "The same numbers, one cell per scenario: success % / collision % / done time s."
    )
    text = "\n".join([
        *_intro_lines(config, baselines, source, leave_out), "", *_wide_lines(config, rows),
        "", compact_intro, "", *_compact_lines(config, rows),
    ]) + "\n"  # fmt: skip
    data = {
        "training": {"scenario": config.scenario, "episodes": config.episodes,
                     "seeds": list(config.seeds)},
        "evaluation": {"scenarios": config.eval_labels, "seeds": config.eval_seed_list,
                       "env": config.eval_env},
        "std": "sample standard deviation over the training seeds (ddof = 1); null for one",
        "baselines": source,
        "left_out": leave_out,
        "rows": rows,
    }  # fmt: skip
    return text, json_ready(data)
