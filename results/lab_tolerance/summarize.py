"""Table I of the every-row-alike policies at two arrival tolerances: ours (0.2 m, the SPEC's)
and the paper's authors' lab code's (0.5 m), beside the paper's figures.

    python results/lab_tolerance/summarize.py

Reads ``results/table1_alike/<method>/train_4_lab_reward/seed<N>/evaluation.json`` (0.2 m) and
``results/lab_tolerance/<method>/seed<N>/results.json`` (0.5 m, written by the commands in
``README.md`` here), and the same for the unfiltered learners trained on the cluttered scene
(``results/table1_alike_clutter/<method>/...``, ``results/lab_tolerance/<method>_clutter/``);
writes ``table.md`` and ``table.json`` here. The 0.5 m scenes are the paper's three scenes with only
``goal_tolerance_m`` changed, so each seed draws the same layout at both tolerances; a robot has
arrived (and stops, staying an obstacle for the others) as soon as its centre is within the
tolerance of its goal. Cells: success % / collision %, mean ± sample std
over training seeds 0, 1, 2.
"""

import json
from pathlib import Path

from models.experiments.table1.stats import stat

HERE = Path(__file__).resolve().parent
# row: (method of the paper's table, the 0.2 m runs' folder, the 0.5 m evaluations' folder)
ROWS = {
    method: (method, HERE.parent / "table1_alike" / method / "train_4_lab_reward", HERE / method)
    for method in ("rl", "fdmca", "mnds", "rl_cbf_refine", "rl_cbf_joint")
}
for method in ("rl", "fdmca", "mnds"):
    ROWS[f"{method}, train_4_clutter_lab_reward"] = (
        method,
        HERE.parent / "table1_alike_clutter" / method / "train_4_clutter_lab_reward",
        HERE / f"{method}_clutter",
    )
SCENES = ("sparse_4", "dense_4", "empty_8")
SEEDS = (0, 1, 2)
SUFFIX = "_lab_tolerance"  # the 0.5 m scenes' names: <scene>_lab_tolerance
LABELS = {"tolerance_0.2_m": "0.2 m (ours)", "tolerance_0.5_m": "0.5 m (lab code)"}
# The paper's Table I (../shared/SPEC.md): success %, collision %.
PAPER = {
    "fdmca": ((97.50, 2.50), (97.50, 2.50), (91.25, 5.00)),
    "mnds": ((37.50, 62.50), (23.75, 76.25), (30.63, 64.38)),
    "rl": ((96.25, 3.75), (92.90, 6.25), (75.63, 23.75)),
    "rl_cbf_refine": ((90.00, 0.00), (80.00, 0.00), (90.00, 0.00)),
    "rl_cbf_joint": ((97.50, 0.00), (92.50, 0.00), (96.88, 0.00)),
}


def _rates(path: Path, suffix: str) -> dict[str, tuple[float, float]]:
    results = json.loads(path.read_text())["results"]
    by_scene = {r["scenario"]: r for r in results}
    rates = {}
    for scene in SCENES:
        row = by_scene[scene + suffix]
        rates[scene] = (100 * row["success_rate"], 100 * row["collision_rate"])
    return rates


def _cell(values: list[tuple[float, float]]) -> dict[str, list[float]]:
    success, collision = stat([v[0] for v in values]), stat([v[1] for v in values])
    return {
        "success": [success["mean"], success["std"]],
        "collision": [collision["mean"], collision["std"]],
    }


def _text(cell: dict[str, list[float]]) -> str:
    (s, s_sd), (c, c_sd) = cell["success"], cell["collision"]
    return f"{s:.1f} ± {s_sd:.1f} / {c:.1f} ± {c_sd:.1f}"


def main() -> None:
    table: dict[str, dict[str, dict[str, object]]] = {}
    for row, (method, runs, evaluations) in ROWS.items():
        strict = [_rates(runs / f"seed{n}" / "evaluation.json", "") for n in SEEDS]
        loose = [_rates(evaluations / f"seed{n}" / "results.json", SUFFIX) for n in SEEDS]
        table[row] = {
            scene: {
                "paper": dict(zip(("success", "collision"), PAPER[method][i], strict=True)),
                "tolerance_0.2_m": _cell([r[scene] for r in strict]),
                "tolerance_0.5_m": _cell([r[scene] for r in loose]),
            }
            for i, scene in enumerate(SCENES)
        }
    lines = [
        "# Every row alike at the lab code's arrival tolerance",
        "",
        "Written by `python results/lab_tolerance/summarize.py`. Success % / collision %, mean",
        "± std over training seeds 0, 1, 2 (20 evaluation rounds each); the paper's beside them.",
        "",
        "| method | tolerance | " + " | ".join(SCENES) + " |",
        "|---|---|" + "---|" * len(SCENES),
    ]
    for method, scenes in table.items():
        paper = (scenes[s]["paper"] for s in SCENES)
        cells = [f"{p['success']:.2f} / {p['collision']:.2f}" for p in paper]
        lines.append(f"| {method} | the paper | {' | '.join(cells)} |")
        for key, label in LABELS.items():
            cells = [_text(scenes[s][key]) for s in SCENES]
            lines.append(f"| {method} | {label} | {' | '.join(cells)} |")
    (HERE / "table.md").write_text("\n".join(lines) + "\n")
    (HERE / "table.json").write_text(json.dumps(table, indent=1) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
