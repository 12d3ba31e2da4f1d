"""World-model benchmark: prediction errors of each world model and whole-filter latency.

``cbfqp bench world [--quick] [--data DIR] [--per-scenario N] [--repeats N]``

1. Prediction (when ``--data`` holds validation shards of :mod:`models.world.data`, default
   ``data/world_model/val``): per scenario the metrics of :func:`models.world.validate.validate` for
   the quasi-static model, the shipped deep model (variant b) and, when its checkpoint is
   shipped, variant a: ``h_next_mae`` (error of ``h_next`` on the cells occupied next, m),
   ``min_h_err`` (error of the robot-level minimum of ``h_next``, m), ``iou`` (occupancy) and
   ``missed`` (real safety drops the model did not flag). Without the data the JSON has
   ``"prediction": null``.
2. Latency: median / p90 / min wall time (ms) of the whole filter
   (:meth:`cbfqp.SafetyFilter.filter`: network forward, Jacobian, QPs) and of the world model
   alone (``prepare`` + ``predict`` with the Jacobian) with each world model, for 1 and 8 robots
   of ``empty_8`` driven by go-to-goal, nominal action = go-to-goal, ``--repeats`` calls after
   3 warm-up calls. Torch runs on 2 threads.

``--quick``: 3 timed calls and at most 10 validation rows per scenario.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from models.cli_util import PositiveInt
from models.experiments.bench.options import BenchOptions
from models.experiments.bench.report import markdown_table

__all__ = ["Config", "bench_world", "filter_latency", "report", "run"]

TORCH_THREADS = 2
WARMUP_CALLS = 3


def _checkpoint_a() -> Path:
    """Variant-a checkpoint shipped next to the default one (for the comparison)."""
    from models.world.world_model import DEFAULT_CHECKPOINT

    return DEFAULT_CHECKPOINT.with_name("world_model_a.pt")


def _observations(num_robots: int, count: int, seed: int = 0) -> list[dict[str, np.ndarray]]:
    """``count`` observations of ``num_robots`` robots (robots of empty_8 driven to their goals)."""
    from envs.core import NavCore
    from models.policies.go_to_goal import GoToGoalPolicy

    core = NavCore("empty_8")
    core.reset(np.random.default_rng(seed))
    policy = GoToGoalPolicy()
    out = []
    for _ in range(count):
        obs = core.observe()
        out.append({k: v[:num_robots] for k, v in obs.items()})
        core.step(policy.act(obs))
    return out


def filter_latency(world_model: Any, num_robots: int, repeats: int) -> dict[str, float]:
    """Median / p90 / min (ms) of ``SafetyFilter.filter`` and median (ms) of the world model
    alone over ``repeats`` observations (module docstring)."""
    from cbfqp.safety_filter import SafetyFilter
    from models.policies.go_to_goal import GoToGoalPolicy

    flt = SafetyFilter(world_model=world_model)
    policy = GoToGoalPolicy()
    total, model_only = [], []
    for k, obs in enumerate(_observations(num_robots, repeats + WARMUP_CALLS)):
        nominal = policy.act(obs)
        t0 = time.perf_counter()
        flt.filter(obs, nominal)
        t1 = time.perf_counter()
        prepared = flt.world_model.prepare(obs["costmap"], obs["velocity"], flt.barrier)
        flt.world_model.predict(prepared, nominal)
        t2 = time.perf_counter()
        if k >= WARMUP_CALLS:
            total.append(t1 - t0)
            model_only.append(t2 - t1)
    ms = np.array(total) * 1e3
    return {
        "filter_median_ms": float(np.median(ms)),
        "filter_p90_ms": float(np.percentile(ms, 90)),
        "filter_min_ms": float(ms.min()),  # robust to other load on a shared machine
        "model_median_ms": float(np.median(model_only) * 1e3),
    }


def bench_world(data: Path, per_scenario: int, repeats: int) -> dict[str, Any]:
    """Prediction metrics (None without ``data``) and latencies (module docstring)."""
    import torch

    from cbfqp.world_model import QuasiStaticModel
    from models.world.validate import validate
    from models.world.world_model import DeepWorldModel

    torch.set_num_threads(TORCH_THREADS)
    checkpoint_a = _checkpoint_a()
    have_a = checkpoint_a.exists()
    out: dict[str, Any] = {"torch_threads": TORCH_THREADS, "data": str(data), "prediction": None}
    if data.is_dir():
        out["prediction"] = validate(
            data, None, str(checkpoint_a) if have_a else None, per_scenario=per_scenario
        )
    models: dict[str, Any] = {"quasi_static": QuasiStaticModel(), "deep_b": DeepWorldModel.load()}
    if have_a:
        models["deep_a"] = DeepWorldModel.load(checkpoint_a)
    out["latency"] = {
        name: {str(n): filter_latency(model, n, repeats) for n in (1, 8)}
        for name, model in models.items()
    }
    return out


def report(results: dict[str, Any]) -> str:
    """Markdown tables of the results."""
    parts = []
    if results["prediction"] is None:
        parts += [f"No validation data at {results['data']}: prediction errors not measured.", ""]
    else:
        rows = [
            [scenario, model, f"{m['h_next_mae']:.3f}", f"{m['min_h_err']:.4f}",
             f"{m.get('iou', float('nan')):.3f}", f"{m['missed']:.1%}", str(m["samples"])]
            for scenario, per in results["prediction"].items()
            for model, m in per.items()
        ]  # fmt: skip
        header = ["scenario", "model", "h MAE m", "min-h error m", "occupancy IoU", "missed",
                  "rows"]  # fmt: skip
        parts += ["### World-model prediction (held-out simulator data)", ""]
        parts += [markdown_table(header, rows), ""]
    rows = [
        [model, robots, f"{m['filter_median_ms']:.2f}", f"{m['filter_p90_ms']:.2f}",
         f"{m['filter_min_ms']:.2f}", f"{m['model_median_ms']:.2f}"]
        for model, per in results["latency"].items()
        for robots, m in per.items()
    ]  # fmt: skip
    header = ["world model", "robots", "filter median ms", "filter p90 ms", "filter min ms",
              "model alone median ms"]  # fmt: skip
    parts += [
        f"### Whole-filter latency by world model (empty_8, {results['torch_threads']} torch "
        "threads)",
        "",
        markdown_table(header, rows),
    ]
    return "\n".join(parts)


@dataclass
class Config(BenchOptions):
    """The deep world model: prediction errors and filter latency."""

    data: Path = Path("data/world_model/val")
    """validation shards (python -m models.world.data)"""
    per_scenario: PositiveInt = 150
    """validation rows per scenario"""
    repeats: PositiveInt = 40
    """timed filter calls"""


def run(args: Config) -> tuple[dict[str, Any], str]:
    """Measure (module docstring); returns the JSON object and its markdown tables."""
    if args.quick:
        args.repeats, args.per_scenario = min(args.repeats, 3), min(args.per_scenario, 10)
    results = bench_world(args.data, args.per_scenario, args.repeats)
    results["quick"] = bool(args.quick)
    return results, report(results)
