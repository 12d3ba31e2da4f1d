"""Latency of the practitioner's layers against the CBF filter, per call on one robot.

``cbfqp bench safety-layers [--samples 200] [--repeats 5] [--deep] [--quick]``

What is timed: one ``layer.filter(obs, action)`` call (validation included), wall clock by
``time.perf_counter`` around it, for each layer on the same inputs:

* ``approach``: :class:`~models.safety_layers.CollisionMonitor` with ``nav2_bringup``'s zone, on
  the 360-beam scan (360 points, what the Nav2 README's "LaserScan (360 points)" row times);
* ``approach+zones``: the same plus the package's stop and slowdown polygons;
* ``brake``: :class:`~models.safety_layers.BrakingLimiter` on the scan;
* ``cbf``: the CBF filter as ``goal+cbf`` evaluates it
  (:func:`cbfqp.presets.paper_with_backstop`, quasi-static model), on the
  64 x 64 costmap built from the same scans;
* ``cbf-lean``: the least-intervening cascade of ``orca+cbf-lean``
  (:func:`cbfqp.presets.lean`), on the same costmap;
* ``cbf-single``: one default :class:`~cbfqp.safety_filter.SafetyFilter` (what
  ``cbfqp.filter`` runs, and the filter the joint TD3 policy was trained and is evaluated
  with), on the same costmap;
* ``cbf-deep`` (with ``--deep``): the same cascade with the shipped deep world model.

Inputs: robot observations and go-to-goal nominal actions recorded from ``goal+cbf`` rollouts
(``dense_4`` seed 0 and ``circle_crossing`` seed 0; robots already done are skipped), the first
``--samples`` of them, alternating between the two scenes. Each input is one robot (a batch of
one); the layers are interleaved on every input (``--repeats`` passes after one warm-up pass),
so machine load falls on all alike. Reported per layer: median, p90 and minimum call time (ms),
the fraction of inputs the layer changed, the median per robot of a batch of 8 inputs, and how
many times below the Collision Monitor README's 4.45 ms (stop / slowdown) and 4.93 ms
(approach, polygon footprint) per 360-point scan the median is. Torch runs on one thread.

Output: a markdown table on stdout, then, as the LAST line, one JSON object with every figure
(:mod:`models.experiments.bench.__main__`).
Timings are wall clock on whatever else the machine runs: compare figures of one run.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from models.cli_util import PositiveInt
from models.experiments.bench.options import BenchOptions

__all__ = ["NAV2_README_MS", "Config", "layers", "record", "run", "time_layers"]

NAV2_README_MS = {"stop/slowdown, 360-point scan": 4.45, "approach, 360-point scan": 4.93}
"""Per-frame processing time of the Nav2 Collision Monitor C++ node, ms, from its README
("LaserScan (360 points)" row: 4.45 for stop/slowdown, 4.93 / 4.86 for approach with a
polygon / circle footprint)."""


def record(samples: int, scenarios: Sequence[str] = ("dense_4", "circle_crossing")) -> list[dict]:
    """``samples`` single-robot inputs ``{"obs": {...[1, ...]}, "action": [1, 2]}`` from
    ``goal+cbf`` rollouts (seed 0 of each scenario), alternating between the scenarios."""
    from models.experiments.evaluation import make_env
    from models.experiments.methods import build_method

    per_scene: list[list[dict]] = []
    for scenario in scenarios:
        method = build_method("goal+cbf")
        env = make_env(scenario, method.env_wrapper)
        found: list[dict] = []
        try:
            obs, _ = env.reset(seed=0)
            method.policy.reset(env)
            done = np.zeros(np.asarray(obs["velocity"]).shape[0], dtype=bool)
            while len(found) < samples:
                action = method.policy.act(obs)
                for k in np.flatnonzero(~done).tolist():
                    robot_obs = {
                        key: np.asarray(value)[k : k + 1].copy() for key, value in obs.items()
                    }
                    found.append({"obs": robot_obs, "action": action[k : k + 1].copy()})
                obs, _, terminated, truncated, info = env.step(action)
                done = np.asarray(info["arrived"]) | np.asarray(info["collided"])
                if terminated or truncated:
                    break
        finally:
            env.close()
        per_scene.append(found)
    mixed = [s for group in zip(*per_scene, strict=False) for s in group]
    return mixed[:samples]


def layers(deep: bool = False) -> dict[str, Any]:
    """The layers timed, by name (module docstring)."""
    from cbfqp.presets import build_layer
    from models.safety_layers import BrakingLimiter, CollisionMonitor, CollisionMonitorConfig

    built: dict[str, Any] = {
        "approach": CollisionMonitor(),
        "approach+zones": CollisionMonitor(CollisionMonitorConfig.with_stop_and_slowdown()),
        "brake": BrakingLimiter(),
        "cbf": build_layer("cascade"),
        "cbf-lean": build_layer("lean"),
        "cbf-single": build_layer("single"),
    }
    if deep:
        from models.world.world_model import DeepWorldModel

        built["cbf-deep"] = build_layer("cascade", DeepWorldModel.load())
    return built


def _batch(inputs: Sequence[dict]) -> dict:
    obs = {key: np.concatenate([s["obs"][key] for s in inputs]) for key in inputs[0]["obs"]}
    return {"obs": obs, "action": np.concatenate([s["action"] for s in inputs])}


def time_layers(
    built: dict[str, Any], inputs: Sequence[dict], repeats: int
) -> dict[str, dict[str, float]]:
    """Call-time statistics (ms) per layer, interleaved on every input (module docstring)."""
    clock: Callable[[], float] = time.perf_counter
    times: dict[str, list[float]] = {name: [] for name in built}
    changed: dict[str, int] = dict.fromkeys(built, 0)
    for rep in range(repeats + 1):
        for sample in inputs:
            for name, layer in built.items():
                start = clock()
                result = layer.filter(sample["obs"], sample["action"])
                elapsed = clock() - start
                if rep:  # pass 0 warms up
                    times[name].append(elapsed)
                    changed[name] += int(np.asarray(result.intervened).sum())
    batches = [_batch(inputs[k : k + 8]) for k in range(0, len(inputs) - 7, 8)]
    batch_times: dict[str, list[float]] = {name: [] for name in built}
    for _ in range(repeats):
        for batch in batches:
            for name, layer in built.items():
                start = clock()
                layer.filter(batch["obs"], batch["action"])
                batch_times[name].append((clock() - start) / 8)
    stats: dict[str, dict[str, float]] = {}
    for name, values in times.items():
        ms = 1e3 * np.asarray(values)
        stats[name] = {
            "median_ms": float(np.median(ms)),
            "p90_ms": float(np.percentile(ms, 90)),
            "min_ms": float(ms.min()),
            "changed_fraction": changed[name] / len(values),
            "batch8_median_ms_per_robot": (
                float(1e3 * np.median(batch_times[name])) if batch_times[name] else float("nan")
            ),
            "calls": len(values),
        }
    return stats


def _table(stats: dict[str, dict[str, float]]) -> str:
    stop_ms = NAV2_README_MS["stop/slowdown, 360-point scan"]
    approach_ms = NAV2_README_MS["approach, 360-point scan"]
    lines = [
        "| layer | median ms | p90 ms | min ms | batch of 8, median ms / robot | changed | "
        f"{stop_ms} ms / median | {approach_ms} ms / median |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, s in stats.items():
        lines.append(
            f"| {name} | {s['median_ms']:.3f} | {s['p90_ms']:.3f} | {s['min_ms']:.3f} | "
            f"{s['batch8_median_ms_per_robot']:.3f} | {s['changed_fraction']:.2f} | "
            f"{stop_ms / s['median_ms']:.1f}x | {approach_ms / s['median_ms']:.1f}x |"
        )
    return "\n".join(lines)


@dataclass
class Config(BenchOptions):
    """Latency of the practitioner's safety layers against the CBF filter."""

    samples: PositiveInt = 200
    """recorded robot inputs"""
    repeats: PositiveInt = 5
    """timed passes over the inputs"""
    deep: bool = False
    """also time the deep-model filter"""


def run(args: Config) -> tuple[dict[str, Any], str]:
    """Measure (module docstring); returns the JSON object and its markdown table."""
    if args.quick:
        args.samples, args.repeats = 16, 1
    import torch

    torch.set_num_threads(1)
    inputs = record(args.samples)
    stats = time_layers(layers(args.deep), inputs, args.repeats)
    tables = (
        f"### Latency per call, one robot ({len(inputs)} recorded inputs x {args.repeats} "
        "passes; 360-beam scan / 64 x 64 costmap)\n\n" + _table(stats)
    )
    results = {
        "samples": len(inputs),
        "repeats": args.repeats,
        "quick": bool(args.quick),
        "nav2_readme_ms": NAV2_README_MS,
        "layers": stats,
    }
    return results, tables


if __name__ == "__main__":
    from models.experiments.bench.__main__ import main

    raise SystemExit(main(["safety-layers", *sys.argv[1:]]))
