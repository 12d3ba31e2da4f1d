"""Scaling to a thousand robots: env step and filter time per step at N = 8, 64, 256 and 1024.

``cbfqp bench scale [--quick] [--steps S] [--scenarios ...] [--render-frames F]
[--profile-steps P]``

For each scenario (default ``empty_8``, ``swarm_64``, ``swarm_256``, ``swarm_1024``: 8, 64, 256
and 1024 robots at the same density, 12.5 m^2 of arena per robot) one run of ``--steps``
control steps from a reset (seed ``--seed``; an episode that ends is reset with the next seed),
after ``--warmup`` untimed steps. Every step, wall clock by ``time.perf_counter``:

* ``filter_ms``: one call of the default :class:`cbfqp.SafetyFilter` (what ``cbfqp.filter(obs,
  action)`` runs: quasi-static model, default :class:`~cbfqp.config.FilterConfig`) on the batch
  of all N robots, the go-to-goal nominal actions of :class:`models.policies.GoToGoalPolicy`;
* ``env_step_ms``: one ``step`` of the Gymnasium team env (:class:`envs.MultiRobotNavGymEnv`)
  with the filtered actions: dynamics, collisions and clearances, the 360-beam lidar of every
  robot and the stacked costmaps of the next observation;
* ``total_ms``: the two together (the nominal policy, microseconds, is not counted);
* the same three in CPU time of this process (``*_cpu_ms``, ``time.process_time``; with
  ``OMP_NUM_THREADS=1`` everything runs in one thread): on a loaded machine, what the step costs
  without waiting for the other processes.

Reported per N: the median and p90 of each (medians only in CPU time), the median total per
robot (``total_us_per_robot``, also for the env and the filter alone, and in CPU time),
``per_robot_ratio`` (median total per robot over that of the smallest N; the scaling goals are
at most 1.5 at 256 and at most 1 at 1024, against 8) and ``per_robot_ratio_cpu`` (the same in
CPU time), the fraction of robot-steps the filter changed, the median ``reset_ms`` of the
resets, and ``render_ms`` / ``render_cpu_ms``, the median wall and CPU time of
``--render-frames`` frames of :func:`envs.render.render_frame` with the lidar (its default
``lidar_style="auto"``: rays at N = 8, scan outlines at 64 and more) and the trajectories
(default scale, 50 pixels per metre) at the end of the run. Timings are wall clock on whatever
else the machine runs: compare figures of one run, and on a loaded machine read the CPU times
too (the load averages at the start and the end of the run are in ``meta``).

Where the env step goes: after the timed steps, ``--profile-steps`` more steps of the same run
time the parts of the step in CPU time (``parts_cpu_ms``, medians), each a method of the core
wrapped on the instance (so the timed steps above run without the wrappers):

* ``dynamics``: the unicycle integration (``NavCore._move``);
* ``collisions``: clearances, collisions and arrivals (``NavCore._outcomes``);
* ``lidar``: the ray casts of every robot's scan (``NavCore._scan``);
* ``stack``: the scan's returns and raw ranges onto the costmap stack (``NavCore._stack_push``);
* ``costmaps``: rasterising and stacking the K costmaps of every robot
  (``CostmapStack.costmaps``, i.e. :func:`cbfqp.observation.stack_costmaps`);
* ``observation``: the rest of ``NavCore.observe``: the stacked scans, goals and velocities;
* ``info``: the per-robot ``info`` arrays (``NavCore.info``);
* ``other``: the rest of the env step (action checks, rewards, the trajectory record, the
  Gymnasium wrapper);

and ``filter``, the filter call of the same steps.

``--quick`` runs 3 steps after 1 warm-up step, profiles 2 and renders 1 frame: a smoke test.

The JSON object (last line, see :mod:`models.experiments.bench.__main__`) is keyed by N::

    {"8": {"env_step_ms": ..., "filter_ms": ..., "total_ms": ..., ...}, "64": {...},
     "256": {...}, "1024": {...}, "meta": {...}}

where ``env_step_ms``, ``filter_ms`` and ``total_ms`` are medians (ms per step).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from models.cli_util import NonNegativeInt, PositiveInt
from models.experiments.bench.options import BenchOptions
from models.experiments.bench.report import markdown_table

__all__ = ["Config", "bench_scenario", "report", "run"]


def _median_p90(values: list[float]) -> tuple[float, float]:
    """Median and 90th percentile (ms) of durations in seconds."""
    arr = np.asarray(values) * 1e3
    return float(np.median(arr)), float(np.percentile(arr, 90))


def bench_scenario(
    scenario: str, steps: int, warmup: int, seed: int, render_frames: int, profile_steps: int = 0
) -> dict[str, Any]:
    """Time ``steps`` filtered env steps of ``scenario`` (module docstring).

    Returns:
        ``num_robots``, ``steps``; ``env_step_ms``, ``filter_ms``, ``total_ms`` (medians) with
        their ``*_p90_ms`` and their CPU-time medians ``*_cpu_ms``; ``env_us_per_robot``,
        ``filter_us_per_robot``, ``total_us_per_robot``, ``total_cpu_us_per_robot`` (medians
        over N); ``intervened`` (fraction of robot-steps the
        filter changed), ``reset_ms`` (median), ``render_ms`` and ``render_cpu_ms`` (medians
        of the wall and of the process CPU time; None without frames); ``parts_cpu_ms``, the
        median CPU time of each part of ``profile_steps`` further steps (module docstring;
        None without them).
    """
    import envs
    from cbfqp.safety_filter import SafetyFilter
    from envs.render import render_frame
    from models.policies import GoToGoalPolicy

    env = envs.MultiRobotNavGymEnv(scenario)
    resets: list[float] = []

    def reset() -> dict[str, np.ndarray]:
        nonlocal seed
        start = time.perf_counter()
        obs, _ = env.reset(seed=seed)
        resets.append(time.perf_counter() - start)
        seed += 1
        return obs

    obs = reset()
    num_robots = int(obs["goal"].shape[0])
    policy, flt = GoToGoalPolicy(), SafetyFilter()
    times, changed, obs = _timed_steps(env, obs, reset, steps, warmup, policy, flt)
    parts = _profiled_steps(env, obs, reset, profile_steps, policy, flt) if profile_steps else None
    renders, renders_cpu = [], []
    for _ in range(render_frames):
        start, cpu = time.perf_counter(), time.process_time()
        render_frame(env.unwrapped.core, show_lidar=True, show_trajectories=True)
        renders.append(time.perf_counter() - start)
        renders_cpu.append(time.process_time() - cpu)
    env.close()
    out = _step_summary(times, num_robots, steps)
    out["intervened"] = changed / max(steps * num_robots, 1)
    out["reset_ms"] = _median_p90(resets)[0]
    out["render_ms"] = _median_p90(renders)[0] if renders else None
    out["render_cpu_ms"] = _median_p90(renders_cpu)[0] if renders else None
    out["parts_cpu_ms"] = parts
    return out


def _timed_steps(
    env: Any,
    obs: dict[str, np.ndarray],
    reset: Callable[[], dict[str, np.ndarray]],
    steps: int,
    warmup: int,
    policy: Any,
    flt: Any,
) -> tuple[dict[str, list[float]], int, dict[str, np.ndarray]]:
    """``warmup + steps`` steps of ``env`` from ``obs``, the ``policy``'s actions through the
    filter ``flt`` (``reset()`` at an episode's end): the wall and CPU times (s) of the last
    ``steps`` by phase (``filter``, ``env_step``, ``total``; ``*_cpu``), how many of their
    robot-steps the filter changed, and the last observation."""
    times: dict[str, list[float]] = {
        f"{name}{clock}": [] for name in ("env_step", "filter", "total") for clock in ("", "_cpu")
    }
    changed = 0
    for k in range(warmup + steps):
        nominal = policy.act(obs)
        start, start_cpu = time.perf_counter(), time.process_time()
        result = flt.filter(obs, nominal)
        mid, mid_cpu = time.perf_counter(), time.process_time()
        obs, _, terminated, truncated, _ = env.step(result.action)
        end, end_cpu = time.perf_counter(), time.process_time()
        if k >= warmup:
            for name, (a, b, a_cpu, b_cpu) in {
                "filter": (start, mid, start_cpu, mid_cpu),
                "env_step": (mid, end, mid_cpu, end_cpu),
                "total": (start, end, start_cpu, end_cpu),
            }.items():
                times[name].append(b - a)
                times[f"{name}_cpu"].append(b_cpu - a_cpu)
            changed += int(np.sum(result.intervened))
        if terminated or truncated:
            obs = reset()
    return times, changed, obs


#: The parts of the env step that ``--profile-steps`` times: (name, attribute of the core
#: holding the method, or "" for the core itself, method), module docstring.
_PARTS = (
    ("dynamics", "", "_move"),
    ("collisions", "", "_outcomes"),
    ("lidar", "", "_scan"),
    ("stack", "", "_stack_push"),
    ("costmaps", "_stack", "costmaps"),
    ("observe", "", "observe"),
    ("info", "", "info"),
)


def _profiled_steps(
    env: Any,
    obs: dict[str, np.ndarray],
    reset: Callable[[], dict[str, np.ndarray]],
    steps: int,
    policy: Any,
    flt: Any,
) -> dict[str, float]:
    """``steps`` steps as in :func:`_timed_steps` with the methods of :data:`_PARTS` wrapped
    on the core's instance (removed at the end): the median CPU time (ms) of each part, of
    ``observation`` (``observe`` less ``costmaps``), ``other`` (the env step less its parts),
    ``env_step`` and ``filter``."""
    core = env.unwrapped.core
    spent = {name: 0.0 for name, _, _ in _PARTS}

    def timer(name: str, inner: Callable[..., Any]) -> Callable[..., Any]:
        def timed(*args: Any, **kwargs: Any) -> Any:
            start = time.process_time()
            try:
                return inner(*args, **kwargs)
            finally:
                spent[name] += time.process_time() - start

        return timed

    wrapped = []
    for name, owner, method in _PARTS:
        target = getattr(core, owner) if owner else core
        setattr(target, method, timer(name, getattr(target, method)))
        wrapped.append((target, method))
    rows: list[dict[str, float]] = []
    try:
        for _ in range(steps):
            nominal = policy.act(obs)
            start = time.process_time()
            result = flt.filter(obs, nominal)
            mid = time.process_time()
            spent.update(dict.fromkeys(spent, 0.0))
            obs, _, terminated, truncated, _ = env.step(result.action)
            end = time.process_time()
            row = dict(spent, filter=mid - start, env_step=end - mid)
            row["observation"] = row["observe"] - row["costmaps"]
            row["other"] = row["env_step"] - sum(spent[k] for k in spent if k != "costmaps")
            rows.append(row)
            if terminated or truncated:
                obs = reset()
    finally:
        for target, method in wrapped:
            delattr(target, method)
    names = [n for n, _, _ in _PARTS if n != "observe"] + ["observation", "other", "env_step"]
    return {name: float(np.median([r[name] for r in rows])) * 1e3 for name in [*names, "filter"]}


def _step_summary(times: dict[str, list[float]], num_robots: int, steps: int) -> dict[str, Any]:
    """``num_robots``, ``steps``, the median (and p90, wall clock) of each phase's ``times``
    (ms) and the per-robot medians (us)."""
    out: dict[str, Any] = {"num_robots": num_robots, "steps": steps}
    for name, values in times.items():
        median, p90 = _median_p90(values)
        out[f"{name}_ms"] = median
        if not name.endswith("_cpu"):
            out[f"{name}_p90_ms"] = p90
    for name in ("env", "filter", "total"):
        key = "env_step_ms" if name == "env" else f"{name}_ms"
        out[f"{name}_us_per_robot"] = out[key] * 1e3 / num_robots
    out["total_cpu_us_per_robot"] = out["total_cpu_ms"] * 1e3 / num_robots
    return out


@dataclass
class Config(BenchOptions):
    """Env step and filter time per robot at N = 8, 64, 256 and 1024."""

    scenarios: list[str] = field(
        default_factory=lambda: ["empty_8", "swarm_64", "swarm_256", "swarm_1024"]
    )
    """one per N (keyed by its number of robots)"""
    steps: PositiveInt = 300
    """timed steps per scenario"""
    warmup: NonNegativeInt = 5
    """untimed steps first"""
    seed: NonNegativeInt = 0
    """seed of the first reset"""
    render_frames: NonNegativeInt = 3
    """frames rendered (with lidar) at the end of each run"""
    profile_steps: NonNegativeInt = 50
    """steps after the timed ones with the parts of the env step timed (0: none)"""


def run(args: Config) -> tuple[dict[str, Any], str]:
    """Measure (module docstring); returns the JSON object and its markdown table."""
    if args.quick:
        args.steps, args.warmup, args.render_frames = 3, 1, min(args.render_frames, 1)
        args.profile_steps = min(args.profile_steps, 2)
    load_start = os.getloadavg()
    results: dict[str, Any] = {}
    for scenario in args.scenarios:
        r = bench_scenario(
            scenario, args.steps, args.warmup, args.seed, args.render_frames, args.profile_steps
        )
        results[str(r["num_robots"])] = {"scenario": scenario, **r}
    sizes = sorted(results, key=int)
    base, base_cpu = (
        results[sizes[0]][k] for k in ("total_us_per_robot", "total_cpu_us_per_robot")
    )
    for n in sizes:
        results[n]["per_robot_ratio"] = results[n]["total_us_per_robot"] / base
        results[n]["per_robot_ratio_cpu"] = results[n]["total_cpu_us_per_robot"] / base_cpu
    results["meta"] = {
        "steps": args.steps,
        "warmup": args.warmup,
        "seed": args.seed,
        "render_frames": args.render_frames,
        "profile_steps": args.profile_steps,
        "ratio_against": int(sizes[0]),
        "quick": bool(args.quick),
        "load_average_start": list(load_start),
        "load_average_end": list(os.getloadavg()),
        "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
    }
    return results, report(results)


def report(results: dict[str, Any]) -> str:
    """Markdown tables: per N the step times, the per-robot cost and its ratio, reset, render;
    then the CPU time of the env step's parts and of the filter (when profiled)."""
    meta = results["meta"]
    sizes = sorted((k for k in results if k != "meta"), key=int)
    rows = []
    for n in sizes:
        r = results[n]
        render = "-"
        if r["render_ms"] is not None:
            render = f"{r['render_ms']:.0f} / {r['render_cpu_ms']:.0f}"
        rows.append([
            n, r["scenario"], f"{r['env_step_ms']:.1f} / {r['env_step_p90_ms']:.1f}",
            f"{r['filter_ms']:.1f} / {r['filter_p90_ms']:.1f}",
            f"{r['total_ms']:.1f} / {r['total_p90_ms']:.1f}",
            f"{r['env_step_cpu_ms']:.1f} / {r['filter_cpu_ms']:.1f} / {r['total_cpu_ms']:.1f}",
            f"{r['total_us_per_robot']:.0f} / {r['total_cpu_us_per_robot']:.0f}",
            f"{r['per_robot_ratio']:.2f} / {r['per_robot_ratio_cpu']:.2f}",
            f"{r['intervened']:.2f}", f"{r['reset_ms']:.0f}", render,
        ])  # fmt: skip
    header = ["N", "scenario", "env step ms (median / p90)", "filter ms (median / p90)",
              "total ms (median / p90)", "CPU ms: env / filter / total (medians)",
              "total us / robot (wall / CPU)",
              f"per robot vs N = {meta['ratio_against']} (wall / CPU)", "intervened", "reset ms",
              "render ms (wall / CPU)"]  # fmt: skip
    load = ""
    if "load_average_start" in meta:
        start, end = meta["load_average_start"][0], meta["load_average_end"][0]
        load = f"; 1-minute load average {start:.2f} at the start, {end:.2f} at the end"
    out = [
        f"### Scaling ({meta['steps']} steps per N after {meta['warmup']} warm-up, go-to-goal "
        f"through the default filter, one batch of all robots per step{load})",
        "",
        markdown_table(header, rows),
    ]
    profiled = [n for n in sizes if results[n].get("parts_cpu_ms")]
    if profiled:
        parts = list(results[profiled[0]]["parts_cpu_ms"])
        rows = [[n, *(f"{results[n]['parts_cpu_ms'][p]:.2f}" for p in parts)] for n in profiled]
        out += [
            "",
            f"### Where the step goes (CPU ms, medians over {meta['profile_steps']} further "
            "steps; `models/experiments/bench/scale.py` says what each part is)",
            "",
            markdown_table(["N", *(p.replace("_", " ") for p in parts)], rows),
        ]
    return "\n".join(out)
