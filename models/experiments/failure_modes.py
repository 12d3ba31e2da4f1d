"""Why robot-episodes fail: collisions by kind, and timeouts split into deadlocks, oscillating
refinements and the rest, from the per-step logs of :func:`models.experiments.evaluation.evaluate`.

``python -m models.experiments.failure_modes DIR [DIR ...]`` reads every ``episodes/seed_*.json``
under each DIR (an evaluation's ``out_dir``, or a folder above several) and prints one markdown
row per (folder, scenario), the last line one JSON object.

A timeout is a robot still driving when the round ended (time limit). It is classified over the
last :data:`WINDOW_S` seconds of its executed actions (the filtered action of a filtered
round, the policy's clipped action of an unfiltered one; rounds stored before unfiltered
actions were logged leave their timeouts ``unclassified``):

* ``deadlock``: the mean executed speed is below :data:`STUCK_SPEED` (m/s): the robot waits
  (blocked by the filter or by its own policy);
* ``oscillation``: not stuck, the executed turn rate ``w`` changes sign (between values beyond
  :data:`TURN_THRESHOLD` rad/s) at least :data:`FLIPS_PER_S` times per second, while the filter
  changed the action in at least half of those steps: the refinement flips the robot from one
  side of an obstacle to the other (the paper's "oscillating refinements"). Without a filter
  the flips alone count: the policy itself dithers between the two sides;
* ``wandering``: any other timeout (moving, not oscillating, not arriving).

A deadlock is held either by the policy or by the filter (:func:`deadlock_holder`, from the
policy's nominal actions over the same window): ``policy`` when the nominal speed is below
:data:`STUCK_SPEED` as well (the policy itself asks to wait), ``filter`` when the policy asks to
drive and the filter stops it. A policy trained against ``r_c`` that learned to wait shows as
``policy``; a filter margin that a policy keeps pushing into shows as ``filter``. Every
deadlock of an unfiltered round is the policy's.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import tyro

from models.cli_util import fail, parse

__all__ = ["FailureModesConfig", "classify_timeout", "deadlock_holder", "failure_modes", "main"]

DT = 0.1
"""s, control step of the logs."""
WINDOW_S = 10.0
"""s, the end of the episode a timeout is judged on."""
STUCK_SPEED = 0.05
"""m/s, mean executed speed below which a timeout is a deadlock."""
TURN_THRESHOLD = 0.1
"""rad/s, turn rates closer to 0 do not count as a side."""
FLIPS_PER_S = 1.0
"""sign changes of ``w`` per second from which a timeout oscillates."""
INTERVENED = 1e-6
"""|a* - a| above which a step counts as changed by the filter."""


def _window_steps() -> int:
    """Control steps in the last :data:`WINDOW_S` seconds."""
    return max(1, round(WINDOW_S / DT))


def classify_timeout(actions: np.ndarray, intervention: np.ndarray | None) -> str:
    """``"deadlock"``, ``"oscillation"`` or ``"wandering"`` (module docstring) of one timed-out
    robot, from its executed actions ``[T, 2]`` (m/s, rad/s) and ``|a* - a|`` per step ``[T]``
    (None: no filter ran)."""
    window = _window_steps()
    actions = np.asarray(actions)[-window:]
    if np.mean(np.abs(actions[:, 0])) < STUCK_SPEED:
        return "deadlock"
    w = actions[:, 1]
    sides = np.sign(w[np.abs(w) > TURN_THRESHOLD])
    flips = int(np.count_nonzero(np.diff(sides)))
    seconds = len(actions) * DT
    if flips >= FLIPS_PER_S * seconds and (
        intervention is None or np.mean(np.asarray(intervention)[-window:] > INTERVENED) >= 0.5
    ):
        return "oscillation"
    return "wandering"


def deadlock_holder(nominal: np.ndarray) -> str:
    """``"policy"`` or ``"filter"`` (module docstring) for a deadlocked robot, from the policy's
    nominal actions ``[T, 2]`` (m/s, rad/s) over the episode."""
    speed = np.mean(np.abs(np.asarray(nominal)[-_window_steps() :, 0]))
    return "policy" if speed < STUCK_SPEED else "filter"


def _episode_files(folder: Path) -> dict[str, list[Path]]:
    """Scenario folder -> its round files, for every ``episodes/`` below ``folder``."""
    found: dict[str, list[Path]] = {}
    for path in sorted(folder.rglob("episodes/seed_*.json")):
        found.setdefault(str(path.parent.parent), []).append(path)
    return found


def failure_modes(folder: str | Path) -> list[dict[str, Any]]:
    """One record per scenario folder below ``folder``: ``robot_episodes``, ``success``,
    ``collisions`` (kind -> count), ``timeouts`` (class -> count; ``unclassified`` when the
    round logged no actions) and ``deadlocks_held_by`` (``policy``/``filter`` -> count, over the
    deadlocks of rounds that logged the nominal actions)."""
    records = []
    for scenario_dir, files in _episode_files(Path(folder)).items():
        outcome: Counter[str] = Counter()
        collisions: Counter[str] = Counter()
        timeouts: Counter[str] = Counter()
        held_by: Counter[str] = Counter()
        for path in files:
            episode = json.loads(path.read_text())["episode"]
            log = episode.get("steps_log") or {}
            actions = np.asarray(log["action"]) if "action" in log else None
            intervention = np.asarray(log["intervention"]) if "intervention" in log else None
            nominal = np.asarray(log["nominal"]) if "nominal" in log else None
            filtered = "status" in log or "nominal" in log
            if actions is not None and not filtered:
                nominal = actions  # no filter: the executed action is the policy's
            for robot in episode["robots"]:
                outcome["robot_episodes"] += 1
                if robot["success"]:
                    outcome["success"] += 1
                elif robot["collision"]:
                    collisions[robot["collision_kind"] or "unknown"] += 1
                elif actions is None or (filtered and intervention is None):
                    timeouts["unclassified"] += 1
                else:
                    k = robot["robot"]
                    changed = None if intervention is None else intervention[:, k]
                    kind = classify_timeout(actions[:, k], changed)
                    timeouts[kind] += 1
                    if kind == "deadlock" and nominal is not None:
                        held_by[deadlock_holder(nominal[:, k])] += 1
        records.append({
            "folder": scenario_dir, "robot_episodes": outcome["robot_episodes"],
            "success": outcome["success"], "collisions": dict(collisions),
            "timeouts": dict(timeouts), "deadlocks_held_by": dict(held_by),
        })  # fmt: skip
    return records


def _markdown(records: Sequence[dict[str, Any]]) -> str:
    lines = [
        "| folder | robot-episodes | success | collisions | deadlock (policy / filter) "
        "| oscillation | wandering | unclassified |",
        "|---|---:|---:|---|---:|---:|---:|---:|",
    ]
    for r in records:
        t = r["timeouts"]
        collisions = ", ".join(f"{k} {v}" for k, v in r["collisions"].items()) or "0"
        held = r["deadlocks_held_by"]
        deadlocks = f"{t.get('deadlock', 0)} ({held.get('policy', 0)} / {held.get('filter', 0)})"
        lines.append(
            f"| {r['folder']} | {r['robot_episodes']} | {r['success']} | {collisions} | "
            f"{deadlocks} | {t.get('oscillation', 0)} | {t.get('wandering', 0)} | "
            f"{t.get('unclassified', 0)} |"
        )
    return "\n".join(lines)


@dataclass
class FailureModesConfig:
    """Why robot-episodes fail: collisions by kind, and timeouts split into deadlocks,
    oscillating refinements and the rest."""

    folders: tyro.conf.Positional[tuple[Path, ...]]
    """evaluation output folders (an evaluation's out_dir, or a folder above several)"""


PROG = "python -m models.experiments.failure_modes"


def main(argv: Sequence[str] | None = None) -> int:
    """Print the failure modes of each folder (markdown), then one JSON line."""
    args = parse(FailureModesConfig, argv, PROG)
    if not args.folders:
        fail(PROG, f"expected at least one evaluation folder (see {PROG} --help)")
    records = [r for folder in args.folders for r in failure_modes(folder)]
    if not records:
        fail(PROG, f"no episodes/seed_*.json under {[str(f) for f in args.folders]}")
    print(_markdown(records))
    print(json.dumps(records))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
