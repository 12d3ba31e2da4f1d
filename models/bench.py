"""Benchmark of the deep world model: prediction errors and whole-filter latency.

``python -m models.bench world [--json]``: per scenario the validation metrics of
:mod:`models.validate` (quasi-static vs deep), and the median / p90 wall time (ms) of the whole
filter (``cbfqp.SafetyFilter``: network forward + Jacobian + QP) with each world model for 1 and 8
robots on simulator observations, torch on 2 threads.  The last line printed is JSON.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from models.world_model import DEFAULT_CHECKPOINT

#: Variant-a checkpoint shipped next to the default one (for the comparison).
CHECKPOINT_A = DEFAULT_CHECKPOINT.with_name("world_model_a.pt")


def _observations(num_robots: int, count: int, seed: int = 0) -> list[dict[str, np.ndarray]]:
    """``count`` observations of ``num_robots`` robots (robots of empty_8 driven to their goals)."""
    from envs.core import NavCore
    from models.policies.baselines import GoToGoalPolicy

    core = NavCore("empty_8")
    core.reset(np.random.default_rng(seed))
    policy = GoToGoalPolicy()
    out = []
    for _ in range(count):
        obs = core.observe()
        out.append({k: v[:num_robots] for k, v in obs.items()})
        core.step(policy(obs))
    return out


def filter_latency(world_model: Any, num_robots: int, repeats: int = 40) -> dict[str, float]:
    """Median / p90 / min (ms) of ``SafetyFilter.filter`` and of the world model alone (prepare +
    predict with Jacobian) over ``repeats`` observations, nominal action = go-to-goal."""
    from cbfqp.safety_filter import SafetyFilter
    from models.policies.baselines import GoToGoalPolicy

    flt = SafetyFilter(world_model=world_model)
    policy = GoToGoalPolicy()
    obs = _observations(num_robots, repeats + 3)
    total, model_only = [], []
    for k, o in enumerate(obs):
        nominal = policy(o)
        t0 = time.perf_counter()
        flt.filter(o, nominal)
        t1 = time.perf_counter()
        prepared = flt.world_model.prepare(o["costmap"], o["velocity"], flt.barrier)
        flt.world_model.predict(prepared, nominal)
        t2 = time.perf_counter()
        if k >= 3:  # warm-up
            total.append(t1 - t0)
            model_only.append(t2 - t1)
    ms = np.array(total) * 1e3
    return {
        "filter_median_ms": float(np.median(ms)),
        "filter_p90_ms": float(np.percentile(ms, 90)),
        "filter_min_ms": float(ms.min()),  # robust to other load on a shared machine
        "model_median_ms": float(np.median(model_only) * 1e3),
    }


def bench_world(data: str, per_scenario: int, repeats: int) -> dict[str, Any]:
    from cbfqp.world_model import QuasiStaticModel
    from models.validate import validate
    from models.world_model import DeepWorldModel

    torch.set_num_threads(2)
    have_a = CHECKPOINT_A.exists()
    out: dict[str, Any] = {"torch_threads": 2}
    if Path(data).is_dir():
        out["prediction"] = validate(
            data, None, str(CHECKPOINT_A) if have_a else None, per_scenario=per_scenario
        )
    models: dict[str, Any] = {"quasi_static": QuasiStaticModel(), "deep_b": DeepWorldModel.load()}
    if have_a:
        models["deep_a"] = DeepWorldModel.load(CHECKPOINT_A)
    out["latency"] = {
        name: {str(n): filter_latency(model, n, repeats) for n in (1, 8)}
        for name, model in models.items()
    }
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("what", choices=["world"], help="benchmark to run")
    parser.add_argument("--data", default="data/world_model/val", help="validation shards")
    parser.add_argument("--per-scenario", type=int, default=150, help="validation rows each")
    parser.add_argument("--repeats", type=int, default=40, help="timed filter calls")
    parser.add_argument("--json", action="store_true", help="print only the JSON line")
    args = parser.parse_args(argv)
    res = bench_world(args.data, args.per_scenario, args.repeats)
    if not args.json:
        for name, per in res["latency"].items():
            for n, m in per.items():
                print(
                    f"{name:13s} N={n}: filter {m['filter_median_ms']:.2f} ms median "
                    f"(p90 {m['filter_p90_ms']:.2f}, min {m['filter_min_ms']:.2f}), "
                    f"model {m['model_median_ms']:.2f} ms"
                )
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
