"""Whole-filter benchmark: wall time of ``SafetyFilter.filter`` for 1 robot and batches of 8.

``cbfqp bench filter [--quick] [--cache rec.npz] [--rounds 0 1 ...] [--bags DIR ...]``

What is timed: one call of :meth:`cbfqp.safety_filter.SafetyFilter.filter` (what ``cbfqp.filter(obs,
action)`` runs, validation and the dense outputs included) with the quasi-static model and the
default :class:`~cbfqp.config.FilterConfig` (``relinearize_rounds`` from ``--rounds``), wall
clock by ``time.perf_counter`` around the call, on three sets of inputs:

* ``random``: 64 x 64 costmaps (all ``K`` frames alike) with 50 to 600 occupied cells drawn
  uniformly at random, velocity ``(v, w)`` and nominal action uniform in the action box
  (seeded, ``--cases`` of each size);
* ``recorded``: robot observations and go-to-goal nominal actions recorded from simulator
  rollouts (:func:`models.experiments.bench.solvers.record`; ``dense_4`` and ``empty_8`` by
  default, reused from ``--cache``), pooled over robots: single robots, and batches of 8
  consecutive robots of the pool;
* ``real``: observations of the real recordings (``--bags``: rosbag2 folders; by default the
  repository's :data:`REAL_DATA`, ``tests/data/real/<name>/``, xz-decompressed into a temporary
  folder), built scan by scan with :class:`cbfqp.ObservationBuilder` exactly as ``cbfqp replay``
  does (:func:`models.experiments.replay.observations`, default replay options), the recorded
  command as the nominal action, pooled over the bags in recording order (:func:`real_pool`),
  spread as ``recorded``: single observations, and batches of 8 consecutive ones;
* ``real_drive``: the same real observations with nominal actions drawn uniformly in the
  anchor's action range (``v`` in [0, 1] m/s, ``w`` in [-1.5, 1.5] rad/s; seeded), so that the
  QP path runs on real maps too (the recorded commands rarely need the filter).

Every case is run ``--repeats`` times after one warm-up pass. Reported per setting and input
set: median and p90 of the call time (us) for 1 robot and for a batch of 8, the batch figures
per robot, the fraction of robots the filter changed, the fraction that solved a QP (a
backend ran: ``FilterResult.solver`` not empty), and ``backend_us``, the median summed
backend time (``FilterResult.solve_time_s``) of a call. Torch threads are fixed
(``--threads``) although the quasi-static model does not use torch. The machine may be
shared: compare medians and ratios within one run.

Timing anchor (optional): the file ``--anchor PATH``, else the file named by the environment
variable ``CBFQP_BENCH_ANCHOR``, else ``../shared/bench/proto_filter.py`` beside the
repository's folder (:data:`ANCHOR_PATH`), when it exists: a plain numpy quasi-static filter
(one robot, no re-linearisation, no dense outputs, no validation; :func:`anchor`). Per
setting, on the anchor's own maps (its ``random_cases()``: 200 maps of 50-600 random cells,
the velocity and nominal action of each case), every call of ours is followed by the anchor on
the same map(s) in the same process (``--repeats`` passes, ``--anchor-cases`` maps, batches of
8 consecutive maps), and likewise on the ``real`` observations (``--anchor-cases`` of them, in
batches of 8 consecutive ones spread over the pool; the anchor reads a map's last frame, as it
does for its own maps): median us per robot of ours and of the anchor, their ratio, and the
fraction of calls of each that solved a QP. Without the file the output says so and the JSON
has ``"anchor": null``.

Output: markdown tables, then, as the LAST line, one JSON object with every figure
(:mod:`models.experiments.bench.__main__`).
"""

from __future__ import annotations

import importlib.util
import lzma
import os
import shutil
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from cbfqp.config import FilterConfig
from models.cli_util import NonNegativeInt, PositiveInt
from models.experiments.bench.options import BenchOptions

__all__ = [
    "ANCHOR_ENV",
    "ANCHOR_PATH",
    "REAL_DATA",
    "Config",
    "anchor",
    "anchor_path",
    "anchor_real_cases",
    "drive_pool",
    "random_cases",
    "real_cases",
    "real_pool",
    "recorded_cases",
    "report",
    "run",
    "time_against_anchor",
    "time_filter",
]

Case = tuple[dict[str, np.ndarray], np.ndarray]
BATCH = 8
ANCHOR_ENV = "CBFQP_BENCH_ANCHOR"
"""Environment variable naming the timing anchor's file when ``--anchor`` is not given."""
ANCHOR_PATH = Path(__file__).resolve().parents[3].parent / "shared" / "bench" / "proto_filter.py"
"""The default timing anchor: ``../shared/bench/proto_filter.py`` beside the repository's
folder (module docstring); used when it exists."""
REAL_DATA = Path(__file__).resolve().parents[3] / "tests" / "data" / "real"
"""The repository's real recordings: one folder per bag (``metadata.yaml``, ``*.db3.xz``)."""


def anchor_path(given: Path | None = None) -> Path:
    """The timing anchor's file: ``given`` (``--anchor``), else ``$CBFQP_BENCH_ANCHOR``, else
    :data:`ANCHOR_PATH`. The file may be missing (then the bench runs without the anchor)."""
    if given is not None:
        return given
    from_env = os.environ.get(ANCHOR_ENV)
    return Path(from_env) if from_env else ANCHOR_PATH


def random_cases(config: FilterConfig, count: int, batch: int, seed: int) -> list[Case]:
    """``count`` random inputs of ``batch`` robots (module docstring); batched if ``batch > 1``."""
    rng = np.random.default_rng(seed)
    height, width = config.barrier.grid.shape
    low, high = config.bounds.low, config.bounds.high
    cases = []
    for _ in range(count):
        costmap = np.zeros((batch, 4, height * width), dtype=np.float32)
        for k in range(batch):
            costmap[k, :, rng.choice(height * width, rng.integers(50, 601), replace=False)] = 1.0
        obs = {
            "costmap": costmap.reshape(batch, 4, height, width),
            "velocity": rng.uniform(low, high, (batch, 2)).astype(np.float32),
        }
        cases.append((obs, rng.uniform(low, high, (batch, 2))))
    return cases if batch > 1 else [_single(obs, action) for obs, action in cases]


def _single(obs: dict[str, np.ndarray], action: np.ndarray) -> Case:
    return {key: value[0] for key, value in obs.items()}, action[0]


def recorded_cases(rec: Any, count: int, batch: int) -> list[Case]:
    """Up to ``count`` inputs of ``batch`` robots from a
    :class:`~models.experiments.bench.solvers.Recording`, evenly spread over its robot-steps."""
    costmap = np.concatenate(rec.costmap).astype(np.float32)
    velocity = np.concatenate(rec.velocity).astype(np.float32)
    return _spread(costmap, velocity, np.concatenate(rec.nominal), count, batch)


def real_pool(bags: Sequence[Path] | None = None) -> dict[str, Any]:
    """Every observation of the real recordings (module docstring): ``costmap`` [N, K, H, W]
    float32, ``velocity`` [N, 2] float32, ``nominal`` [N, 2], ``bags`` {name: observations}.
    ``bags`` None: the folders of :data:`REAL_DATA`, decompressed into a temporary folder."""
    from models.experiments.replay import ReplayConfig, observations, read_recording

    with tempfile.TemporaryDirectory(prefix="cbfqp-real-") as tmp:
        if bags is None:
            bags = []
            for packed in sorted(p for p in REAL_DATA.iterdir() if (p / "metadata.yaml").is_file()):
                folder = Path(tmp) / packed.name
                folder.mkdir()
                shutil.copy(packed / "metadata.yaml", folder)
                for xz in packed.glob("*.xz"):
                    (folder / xz.stem).write_bytes(lzma.decompress(xz.read_bytes()))
                bags.append(folder)
        costmap, velocity, nominal, counts = [], [], [], {}
        for bag in bags:
            config = ReplayConfig(bag=Path(bag), progress=False)
            rec = read_recording(config)
            steps = list(observations(config, rec))
            counts[rec.name] = len(steps)
            costmap += [obs["costmap"] for _, _, obs, _ in steps]
            velocity += [obs["velocity"] for _, _, obs, _ in steps]
            nominal += [action for _, _, _, action in steps]
    return {
        "costmap": np.stack(costmap).astype(np.float32),
        "velocity": np.stack(velocity).astype(np.float32),
        "nominal": np.stack(nominal).astype(np.float64),
        "bags": counts,
    }


def drive_pool(pool: dict[str, Any], seed: int = 0) -> dict[str, Any]:
    """:func:`real_pool` with the ``real_drive`` nominal actions (module docstring)."""
    rng = np.random.default_rng(seed)
    n = pool["nominal"].shape[0]
    nominal = np.column_stack([rng.uniform(0.0, 1.0, n), rng.uniform(-1.5, 1.5, n)])
    return pool | {"nominal": nominal}


def real_cases(pool: dict[str, Any], count: int, batch: int) -> list[Case]:
    """Up to ``count`` inputs of ``batch`` robots from :func:`real_pool`, evenly spread."""
    return _spread(pool["costmap"], pool["velocity"], pool["nominal"], count, batch)


def _spread(
    costmap: np.ndarray, velocity: np.ndarray, nominal: np.ndarray, count: int, batch: int
) -> list[Case]:
    """Up to ``count`` groups of ``batch`` consecutive rows, evenly spread over the rows."""
    groups = costmap.shape[0] // batch
    picks = np.unique(np.linspace(0, groups - 1, min(count, groups)).round().astype(int))
    cases = []
    for g in picks:
        rows = slice(g * batch, (g + 1) * batch)
        cases.append(({"costmap": costmap[rows], "velocity": velocity[rows]}, nominal[rows]))
    return cases if batch > 1 else [_single(obs, action) for obs, action in cases]


def _stats(values: Sequence[float]) -> dict[str, float]:
    arr = np.asarray(values) * 1e6
    return {"median": float(np.median(arr)), "p90": float(np.percentile(arr, 90))}


def time_filter(flt: Any, cases: Sequence[Case], repeats: int) -> dict[str, Any]:
    """Median / p90 wall time (us) of ``flt.filter`` over ``cases`` x ``repeats``."""
    for obs, action in cases:  # warm-up: imports, caches, allocator
        flt.filter(obs, action)
    times, backend, changed, robots, solved = [], [], 0, 0, 0
    for _ in range(repeats):
        for obs, action in cases:
            start = time.perf_counter()
            result = flt.filter(obs, action)
            times.append(time.perf_counter() - start)
            backend.append(float(np.sum(result.solve_time_s)))
            changed += int(np.sum(result.intervened))
            robots += int(np.size(result.intervened))
            solved += _solved(result)
    return {
        "time_us": _stats(times),
        "backend_us": float(np.median(backend) * 1e6),
        "intervened": changed / max(robots, 1),
        "qp": solved / max(robots, 1),
        "calls": len(times),
    }


def _solved(result: Any) -> int:
    """How many robots of a ``FilterResult`` solved a QP (a backend ran)."""
    solver = result.solver
    return int(bool(solver)) if isinstance(solver, str) else sum(bool(s) for s in solver)


def anchor(path: Path) -> ModuleType | None:
    """The anchor module at ``path`` (``anchor_filter``, ``random_cases``), None if no file."""
    if not path.is_file():
        return None
    spec = importlib.util.spec_from_file_location("proto_filter", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def anchor_real_cases(pool: dict[str, Any], count: int) -> list[tuple[Any, ...]]:
    """About ``count`` real observations as the anchor's cases ``(costmap [K, H, W], velocity
    [2], action [2])``: batches of 8 consecutive ones of :func:`real_cases`, flattened."""
    return [
        (obs["costmap"][k], obs["velocity"][k], action[k])
        for obs, action in real_cases(pool, max(count // BATCH, 1), BATCH)
        for k in range(BATCH)
    ]


def time_against_anchor(
    flt: Any, proto: ModuleType, cases: Sequence[tuple[Any, ...]], repeats: int
) -> dict[str, Any]:
    """Our ``flt.filter`` and the anchor's ``anchor_filter`` interleaved on ``cases`` (``(costmap
    [K, H, W], velocity [2], action [2])``, as the anchor's ``random_cases()``): per robot, 1
    robot and batches of 8 consecutive cases (module docstring)."""
    batches = [cases[i : i + BATCH] for i in range(0, len(cases) - BATCH + 1, BATCH)]

    def ours(group: Sequence[Any]) -> float:
        obs = {"costmap": np.stack([c[0] for c in group]),
               "velocity": np.stack([c[1] for c in group])}  # fmt: skip
        action = np.stack([c[2] for c in group])
        if len(group) == 1:
            obs, action = _single(obs, action)
        start = time.perf_counter()
        result = flt.filter(obs, action)
        elapsed = time.perf_counter() - start
        if len(group) == 1:
            solved[0] += _solved(result)
        return elapsed

    def theirs(group: Sequence[Any]) -> list[float]:
        times = []
        for case in group:
            start = time.perf_counter()
            status = proto.anchor_filter(*case)[1]
            times.append(time.perf_counter() - start)
            if len(group) == 1:
                solved[1] += status == "optimal"
        return times

    solved = [0, 0]

    for group in [[c] for c in cases] + batches:  # warm-up
        ours(group), theirs(group)
    solved = [0, 0]
    one, eight, base = [], [], []
    for _ in range(repeats):
        for case in cases:
            one.append(ours([case]))
            base += theirs([case])
        for group in batches:
            eight.append(ours(group) / BATCH)
            base += theirs(group)
    anchor_us = float(np.median(base) * 1e6)
    out: dict[str, Any] = {"anchor_us": anchor_us, "maps": len(cases),
                           "qp": {"ours": solved[0] / max(len(one), 1),
                                  "anchor": solved[1] / max(len(one), 1)}}  # fmt: skip
    for key, values in (("1", one), (str(BATCH), eight)):
        median = float(np.median(values) * 1e6) if values else float("nan")
        out[key] = {"ours_us_per_robot": median, "ratio": median / anchor_us}
    return out


@dataclass
class Config(BenchOptions):
    """Whole-filter latency."""

    cases: PositiveInt = 300
    """inputs per set and size"""
    repeats: PositiveInt = 3
    """timed passes over the inputs"""
    rounds: list[NonNegativeInt] = field(default_factory=lambda: [NonNegativeInt(0)])
    """relinearize_rounds settings to time"""
    scenarios: list[str] = field(default_factory=lambda: ["dense_4", "empty_8"])
    """scenarios of the recording"""
    seeds: list[NonNegativeInt] = field(
        default_factory=lambda: [NonNegativeInt(0), NonNegativeInt(1)]
    )
    """seeds of the recording's rollouts"""
    steps: PositiveInt = 300
    """env steps per rollout"""
    cache: Path | None = None
    """.npz of the recording (reused when it exists, else written)"""
    threads: PositiveInt = 2
    """torch threads"""
    anchor: Path | None = None
    """timing anchor file (default: $CBFQP_BENCH_ANCHOR, else ANCHOR_PATH when it exists)"""
    anchor_cases: PositiveInt = 200
    """anchor maps (of its random_cases, and of the real observations) per setting"""
    bags: list[Path] | None = None
    """rosbag2 folders of the real input set (default: tests/data/real/*, decompressed)"""


def report(results: dict[str, Any]) -> str:
    """Markdown tables of the results."""
    header = ["rounds", "inputs", "1 robot median us", "1 robot p90 us", "8 robots median us",
              "8 robots p90 us", "8 robots median us / robot", "intervened (1 / 8)",
              "QP solved (1 / 8)"]  # fmt: skip
    lines = ["### Whole filter (quasi-static model, daqp)", "",
             "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]  # fmt: skip
    for key, sets in results["filter"].items():
        for name, r in sets.items():
            one, eight = r["1"], r[str(BATCH)]
            lines.append("| " + " | ".join([
                key, name, f"{one['time_us']['median']:.0f}", f"{one['time_us']['p90']:.0f}",
                f"{eight['time_us']['median']:.0f}", f"{eight['time_us']['p90']:.0f}",
                f"{eight['time_us']['median'] / BATCH:.0f}",
                f"{one['intervened']:.2f} / {eight['intervened']:.2f}",
                f"{one['qp']:.2f} / {eight['qp']:.2f}",
            ]) + " |")  # fmt: skip
    lines += ["", "### Against the timing anchor (same maps, same run; us per robot)", ""]
    if results["anchor"] is None:
        lines.append(f"No anchor: {results['meta']['anchor_path']} not found.")
        return "\n".join(lines)
    header = ["rounds", "inputs", "maps", "anchor median", "ours 1 robot median", "ratio",
              f"ours batch of {BATCH} median / robot", "ratio",
              "QP solved, ours / anchor"]  # fmt: skip
    lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for key, sets in results["anchor"].items():
        for name, r in sets.items():
            one, eight = r["1"], r[str(BATCH)]
            lines.append("| " + " | ".join([
                key, name, str(r["maps"]), f"{r['anchor_us']:.0f}",
                f"{one['ours_us_per_robot']:.0f}", f"{one['ratio']:.2f}",
                f"{eight['ours_us_per_robot']:.0f}", f"{eight['ratio']:.2f}",
                f"{r['qp']['ours']:.2f} / {r['qp']['anchor']:.2f}",
            ]) + " |")  # fmt: skip
    return "\n".join(lines)


def run(args: Config) -> tuple[dict[str, Any], str]:
    """Measure (module docstring); returns the JSON object and its markdown tables."""
    import torch

    from cbfqp.safety_filter import SafetyFilter
    from models.experiments.bench.solvers import load_or_record

    torch.set_num_threads(args.threads)

    config = FilterConfig()
    if args.quick:
        args.cases, args.repeats = min(args.cases, 8), 1
        args.scenarios, args.seeds, args.steps = args.scenarios[:1], args.seeds[:1], 12
        args.anchor_cases = min(args.anchor_cases, 2 * BATCH)
    path = anchor_path(args.anchor)
    proto = anchor(path)
    rec = load_or_record(args, config)
    pool = real_pool(args.bags)
    drive = drive_pool(pool)
    inputs = {
        size: {
            "random": random_cases(config, args.cases, size, seed=size),
            "recorded": recorded_cases(rec, args.cases, size),
            "real": real_cases(pool, args.cases, size),
            "real_drive": real_cases(drive, args.cases, size),
        }
        for size in (1, BATCH)
    }
    results: dict[str, Any] = {
        "meta": {
            "cases": args.cases,
            "repeats": args.repeats,
            "recorded_robot_steps": int(sum(c.shape[0] for c in rec.costmap)),
            "scenarios": sorted(set(rec.scenario)),
            "real_observations": pool["bags"],
            "threads": args.threads,
            "quick": bool(args.quick),
            "anchor_path": str(path),
        },
        "filter": {},
        "anchor": None if proto is None else {},
    }
    anchor_inputs = {} if proto is None else {
        "random": proto.random_cases()[: args.anchor_cases],
        "real": anchor_real_cases(pool, args.anchor_cases),
        "real_drive": anchor_real_cases(drive, args.anchor_cases),
    }  # fmt: skip
    for rounds in args.rounds:
        flt = SafetyFilter(config.override(relinearize_rounds=rounds))
        results["filter"][f"relin{rounds}"] = {
            name: {str(size): time_filter(flt, inputs[size][name], args.repeats)
                   for size in (1, BATCH)}
            for name in inputs[1]
        }  # fmt: skip
        if proto is not None:
            results["anchor"][f"relin{rounds}"] = {
                name: time_against_anchor(flt, proto, cases, args.repeats)
                for name, cases in anchor_inputs.items()
            }
    return results, report(results)
