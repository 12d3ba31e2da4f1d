"""The comparison table of ``docs/practitioner_layers.md`` from a ``cbfqp evaluate`` folder.

``python -m models.experiments.safety_layer_report RESULTS_DIR [--bench BENCH.json]
[--methods ...]``

Reads ``RESULTS_DIR/<method>/<scenario>/summary.json`` (success, collision and timeout rates,
done time: the mean episode duration) and the per-step logs of
``RESULTS_DIR/<method>/<scenario>/episodes/seed_*.json`` for the mean intervention
``|a* - a_nom|`` (the Euclidean norm over ``(v, w)`` of :mod:`models.experiments.evaluation`,
m/s and rad/s added as numbers) over the robot-steps of robots still driving (steps before
the robot arrived or collided; a robot that is done stays in the log but its action is
ignored by the env). With ``--bench`` (a file with the JSON line of ``cbfqp bench
safety-layers``, e.g. its saved stdout or its ``--json`` file) each layer's median latency per
call is added.

Output: a markdown table (rows method, one column group per scenario) on stdout, then, as the
LAST line, one JSON object with every figure.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import tyro

from envs.files import json_ready
from models.cli_util import parse

__all__ = ["LAYER_OF", "TRAINED_LAYER_OF", "collect", "latency_layer", "main", "mean_intervention"]

LAYER_OF = {
    "cbf": "cbf",
    "cbf-cascade": "cbf",
    "cbf-deep": "cbf-deep",
    "cbf-lean": "cbf-lean",
    "approach": "approach",
    "approach+zones": "approach+zones",
    "brake": "brake",
}
"""Method suffix (after the first ``+``) -> layer name in the latency benchmark (a layer not
timed there, e.g. ``brake-noyaw``, gets no latency)."""

TRAINED_LAYER_OF = {"td3-joint+cbf": "cbf-single"}
"""Methods that run the filter their policy was trained with, not the layer their suffix names
(the joint TD3 policy: one default filter, not the ``cbf`` cascade)."""

DT = 0.1


def latency_layer(method: str) -> str | None:
    """The layer of the latency benchmark that ``method`` runs (None: no layer, or one not
    timed): :data:`TRAINED_LAYER_OF`, else :data:`LAYER_OF` of the suffix after the first
    ``+``."""
    if method in TRAINED_LAYER_OF:
        return TRAINED_LAYER_OF[method]
    return LAYER_OF.get(method.split("+", 1)[1]) if "+" in method else None


def mean_intervention(episode_files: Sequence[Path]) -> float:
    """Mean ``|a* - a_nom|`` over the driving robot-steps of the episodes (module docstring);
    nan without logs."""
    total, count = 0.0, 0
    for path in episode_files:
        episode = json.loads(path.read_text(encoding="utf-8"))["episode"]
        log = episode.get("steps_log") or {}
        if "intervention" not in log:
            continue
        change = np.asarray(log["intervention"], dtype=float)  # [T, N]
        steps = change.shape[0]
        for robot in episode["robots"]:
            done = robot["done_time_s"]
            active = steps if done is None else min(steps, round(done / DT))
            total += float(np.nansum(change[:active, robot["robot"]]))
            count += active
    return total / count if count else math.nan


def collect(results_dir: Path, methods: Sequence[str] | None = None) -> list[dict[str, Any]]:
    """One row per (method, scenario) folder with a ``summary.json``."""
    rows = []
    for summary_path in sorted(results_dir.glob("*/*/summary.json")):
        method, scenario = summary_path.parent.parent.name, summary_path.parent.name
        if methods is not None and method not in methods:
            continue
        summary = json.loads(summary_path.read_text(encoding="utf-8"))["summary"]
        episodes = sorted((summary_path.parent / "episodes").glob("seed_*.json"))
        rows.append(
            {
                "method": method,
                "scenario": scenario,
                "success_rate": summary["success_rate"],
                "collision_rate": summary["collision_rate"],
                "timeout_rate": summary["timeout_rate"],
                "done_time_s": summary["done_time_s"],
                "mean_intervention": mean_intervention(episodes),
                "num_robot_episodes": summary["num_robot_episodes"],
                "num_episodes": summary["num_episodes"],
            }
        )
    return rows


SCENARIO_ORDER = ("sparse_4", "dense_4", "empty_8", "circle_crossing", "circle_crossing_16")
"""Column order (``cbfqp evaluate``'s default scenarios); other scenarios follow by name."""


def _table(rows: list[dict[str, Any]], order: Sequence[str] | None, latency: dict) -> str:
    methods = list(order or dict.fromkeys(r["method"] for r in rows))
    found = dict.fromkeys(r["scenario"] for r in rows)
    scenarios = [s for s in SCENARIO_ORDER if s in found]
    scenarios += sorted(s for s in found if s not in SCENARIO_ORDER)
    cell = {(r["method"], r["scenario"]): r for r in rows}
    head = "| method | latency ms | " + " | ".join(scenarios) + " |"
    lines = [head, "|---|---|" + "---|" * len(scenarios)]
    for method in methods:
        layer = latency_layer(method)
        ms = latency.get(layer, {}).get("median_ms") if layer else None
        parts = [method, "-" if ms is None else f"{ms:.3f}"]
        for scenario in scenarios:
            r = cell.get((method, scenario))
            if r is None:
                parts.append("")
                continue
            text = (
                f"{100 * r['success_rate']:.1f} / {100 * r['collision_rate']:.1f} / "
                f"{r['done_time_s']:.1f}"
            )
            if math.isfinite(r["mean_intervention"]):
                text += f" / {r['mean_intervention']:.3f}"
            parts.append(text)
        lines.append("| " + " | ".join(parts) + " |")
    return "\n".join(lines)


def read_bench(path: Path) -> dict[str, Any]:
    """The ``layers`` of the benchmark's JSON line: the last line of ``path`` that starts with
    ``{`` (a saved stdout may end with other output). ``SystemExit`` naming the file when
    there is none, it is not JSON or it has no ``layers``."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise SystemExit(f"--bench {path}: cannot read it ({exc.strerror})") from None
    lines = [line for line in text.splitlines() if line.lstrip().startswith("{")]
    if not lines:
        raise SystemExit(f"--bench {path}: no JSON line (of cbfqp bench safety-layers)")
    try:
        layers = json.loads(lines[-1])["layers"]
    except (json.JSONDecodeError, KeyError, TypeError) as exc:
        raise SystemExit(f"--bench {path}: not the benchmark's JSON line ({exc})") from None
    if not isinstance(layers, dict):
        raise SystemExit(f"--bench {path}: 'layers' is not an object")
    return layers


@dataclass
class ReportConfig:
    """The comparison table of docs/practitioner_layers.md from a cbfqp evaluate folder."""

    results_dir: tyro.conf.Positional[Path]
    """the cbfqp evaluate folder (RESULTS_DIR/<method>/<scenario>/)"""
    bench: Path | None = None
    """a file with the JSON line of cbfqp bench safety-layers (adds each layer's latency)"""
    methods: list[str] | None = None
    """rows, in this order (default: every method of the folder)"""


def main(argv: Sequence[str] | None = None) -> int:
    """Command line (module docstring)."""
    args = parse(ReportConfig, argv, "python -m models.experiments.safety_layer_report")
    rows = collect(args.results_dir, args.methods)
    latency = {}
    if args.bench is not None:
        latency = read_bench(args.bench)
    print("cells: success % / collision % / done time s / mean |a* - a_nom| per driving step\n")
    print(_table(rows, args.methods, latency))
    print(json.dumps(json_ready({"rows": rows, "latency": latency})))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
