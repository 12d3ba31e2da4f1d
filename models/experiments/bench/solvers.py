"""Solver benchmark: QP backends, whole filter, and the QP path against the ALM path.

``cbfqp bench solvers [--quick] [--cache rec.npz]``

1. Recording. The gymnasium team env (``dense_4`` and ``empty_8``) is rolled out under the
   go-to-goal policy (:class:`models.policies.go_to_goal.GoToGoalPolicy`, default gains) as the
   nominal controller, with the safety filter (default :class:`~cbfqp.config.FilterConfig`,
   daqp) applied, so the robots go where a filtered robot goes. Every step's observation
   (costmap, velocity) and nominal action is kept in memory (``--cache file.npz`` stores /
   reuses them). From each robot-step whose nominal action violates the nonlinear condition,
   the filter's QP is rebuilt with :func:`cbfqp.qp.build_qp` under the quasi-static model
   (linearised at the nominal, pruned).
2. Backends. Every installed backend solves every recorded QP: median and p90 solve time, max
   action disagreement against the reference (cvxpy formulation, Clarabel at 1e-10), max
   constraint violation ``max(G x - h, lb - x, x - ub, 0)`` and failures (found=False or raised).
   ``osqp-fresh`` is OSQP with its workspace cache cleared before every solve (setup each time).
3. Whole filter. :class:`~cbfqp.safety_filter.SafetyFilter` with one backend and no fallback on
   every recorded batch: median / p90 of the wall time per batch (all robots of a step).
4. QP path against ALM path, on the batches where some nominal action is unsafe: the whole
   filter call (:meth:`~cbfqp.safety_filter.SafetyFilter.filter`, daqp,
   ``FilterResult.filter_time_s``:
   validation, ``prepare``, the QPs and the dense outputs) with ``relinearize_rounds`` 0 to 3
   (adaptive: at most that many rounds, see :class:`~cbfqp.config.FilterConfig`) against
   :func:`cbfqp.alm.solve_alm` (from ``prepare`` to the result, default
   :class:`~cbfqp.alm.ALMSettings`, tol 1e-4 m), both on the nonlinear condition
   ``h_next(a) - (1 - alpha) h >= 0`` of the quasi-static model: median time per batch, ratio
   ALM / QP, max violation (m), the fraction of robots within 1e-6 m, and the robots where one
   path violates (> 1e-6 m) while the other satisfies the condition. Each batch gets one
   untimed filter call first and the settings run in a rotating order (no setting always pays
   for the first touch of the batch's memory).
5. (full mode) OSQP slack study: the recorded QPs rebuilt for several slack weights (rho, mu):
   OSQP failures and disagreement with daqp, and how often the slack is used although the hard
   problem (eps = 0) is feasible (the linear penalty is then not exact).

Output: a markdown report, then, as the LAST line, one JSON object with every figure
(:mod:`models.experiments.bench.__main__`). Progress
bars (tqdm) go to stderr. Torch threads are set (``--threads``, default 2) in case a torch world
model is used. Timings are wall clock on a shared machine: compare medians and ratios of one run.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cbfqp import solvers
from cbfqp.alm import ALMSettings, nonlinear_violation, solve_alm
from cbfqp.barrier import CostmapBarrier
from cbfqp.config import FilterConfig
from cbfqp.qp import CBFQP, build_qp
from cbfqp.world_model import QuasiStaticModel
from models.cli_util import NonNegativeInt, PositiveInt
from models.experiments.bench.options import BenchOptions
from models.experiments.bench.report import markdown_table

__all__ = ["Config", "Recording", "record", "report", "run"]

REFERENCE = "cvxpy"


@dataclass
class Recording:
    """Recorded batches: one entry per env step (all robots of the scenario)."""

    costmap: list[np.ndarray] = field(default_factory=list)  # [N, K, H, W] uint8 (0 / 1)
    velocity: list[np.ndarray] = field(default_factory=list)  # [N, 2]
    nominal: list[np.ndarray] = field(default_factory=list)  # [N, 2]
    scenario: list[str] = field(default_factory=list)

    def obs(self, t: int) -> dict[str, np.ndarray]:
        return {"costmap": self.costmap[t].astype(np.float32), "velocity": self.velocity[t]}

    def save(self, path: Path) -> None:
        arrays = {}
        for t in range(len(self.costmap)):
            arrays[f"c{t}"], arrays[f"v{t}"] = self.costmap[t], self.velocity[t]
            arrays[f"n{t}"] = self.nominal[t]
        np.savez_compressed(path, scenario=np.array(self.scenario), **arrays)

    @classmethod
    def load(cls, path: Path) -> Recording:
        data = np.load(path)
        rec = cls(scenario=[str(s) for s in data["scenario"]])
        for t in range(len(rec.scenario)):
            rec.costmap.append(data[f"c{t}"])
            rec.velocity.append(data[f"v{t}"])
            rec.nominal.append(data[f"n{t}"])
        return rec


def record(
    scenarios: Sequence[str], seeds: Sequence[int], steps: int, config: FilterConfig
) -> Recording:
    """Roll out the filtered go-to-goal controller and keep every step (module docstring)."""
    from tqdm import tqdm

    import envs  # the benchmark composes the simulator; cbfqp itself never imports it
    from cbfqp.safety_filter import SafetyFilter
    from models.policies.go_to_goal import GoToGoalPolicy

    flt = SafetyFilter(config)
    policy = GoToGoalPolicy()
    rec = Recording()
    runs = [(name, seed) for name in scenarios for seed in seeds]
    for name, seed in tqdm(runs, desc="record rollouts", file=sys.stderr):
        env = envs.MultiRobotNavGymEnv(name)
        obs, _ = env.reset(seed=seed)
        for _ in range(steps):
            nominal = policy.act(obs)
            costmap = obs["costmap"]
            rec.costmap.append(np.rint(costmap).astype(np.uint8))
            rec.velocity.append(np.asarray(obs["velocity"], dtype=np.float64))
            rec.nominal.append(nominal)
            rec.scenario.append(name)
            action = flt.filter(obs, nominal).action
            obs, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                break
        env.close()
    return rec


def build_problems(rec: Recording, config: FilterConfig) -> list[CBFQP]:
    """The filter's QP of every recorded robot-step whose nominal action is unsafe."""
    model, barrier = QuasiStaticModel(config.condition.dt), CostmapBarrier(config)
    problems = []
    for t in range(len(rec.costmap)):
        obs = rec.obs(t)
        nominal = np.clip(rec.nominal[t], config.bounds.low, config.bounds.high)
        pred = model.predict(model.prepare(obs["costmap"], obs["velocity"], barrier), nominal)
        unsafe = nonlinear_violation(pred, config) > 0.0
        problems += [build_qp(pred, int(k), nominal[k], config) for k in np.flatnonzero(unsafe)]
    return [p for p in problems if p.num_rows]


def _stats(values: Sequence[float], scale: float = 1e6) -> dict[str, float]:
    if len(values) == 0:
        return {"median": float("nan"), "p90": float("nan")}
    arr = np.asarray(values) * scale
    return {"median": float(np.median(arr)), "p90": float(np.percentile(arr, 90))}


def bench_backends(problems: Sequence[CBFQP], names: Sequence[str]) -> dict[str, dict[str, Any]]:
    """Solve time (us), disagreement with the reference, violation and failures per backend."""
    from tqdm import tqdm

    from cbfqp.solvers import osqp_backend

    reference = [solvers.solve(p, REFERENCE) for p in problems]
    out: dict[str, dict[str, Any]] = {}
    for name in tqdm(names, desc="backends", file=sys.stderr):
        backend = "osqp" if name == "osqp-fresh" else name
        times, disagreement, violation, failures = [], 0.0, 0.0, 0
        for problem, ref in zip(problems, reference, strict=True):
            if name == "osqp-fresh":
                osqp_backend._WORKSPACES.clear()
            try:
                sol = solvers.solve(problem, backend)
            except solvers.SolverError:
                failures += 1
                continue
            if not sol.found:
                failures += 1
                continue
            times.append(sol.solve_time_s)
            if ref.found:
                disagreement = max(disagreement, float(np.max(np.abs(sol.x[:2] - ref.x[:2]))))
            violation = max(violation, sol.primal_residual)
        out[name] = {
            "solve_us": _stats(times),
            "solve_us_each": [round(t * 1e6, 2) for t in times],
            "max_action_disagreement": disagreement,
            "max_violation": violation,
            "failures": failures,
            "solves": len(problems),
        }
    return out


def bench_filter(
    rec: Recording, names: Sequence[str], config: FilterConfig
) -> dict[str, dict[str, Any]]:
    """Whole-filter wall time per recorded batch (us) with each backend alone."""
    from tqdm import tqdm

    from cbfqp.safety_filter import SafetyFilter

    out: dict[str, dict[str, Any]] = {}
    for name in tqdm(names, desc="whole filter", file=sys.stderr):
        flt = SafetyFilter(config.override(solver=name, fallback_solvers=()))
        times, fallbacks = [], 0
        for t in range(len(rec.costmap)):
            result = flt.filter(rec.obs(t), rec.nominal[t])
            times.append(result.filter_time_s)
            fallbacks += sum(s == "fallback" for s in result.status)
        out[name] = {"filter_us": _stats(times), "fallbacks": fallbacks}
    return out


def bench_qp_vs_alm(
    rec: Recording, config: FilterConfig, rounds: Sequence[int], alm: ALMSettings
) -> dict[str, Any]:
    """QP path (filter, daqp, re-linearisation rounds) against the ALM path on unsafe batches."""
    from tqdm import tqdm

    from cbfqp.safety_filter import SafetyFilter

    model, barrier = QuasiStaticModel(config.condition.dt), CostmapBarrier(config)
    filters = {r: SafetyFilter(config.override(relinearize_rounds=r), model) for r in rounds}
    qp_times: dict[int, list[float]] = {r: [] for r in rounds}
    qp_viol: dict[int, list[np.ndarray]] = {r: [] for r in rounds}
    alm_times, alm_viol, alm_iters, nominal_viol = [], [], [], []
    for t in tqdm(range(len(rec.costmap)), desc="QP vs ALM", file=sys.stderr):
        obs = rec.obs(t)
        nominal = np.clip(rec.nominal[t], config.bounds.low, config.bounds.high)
        pred = model.predict(model.prepare(obs["costmap"], obs["velocity"], barrier), nominal)
        before = nonlinear_violation(pred, config)
        if not np.any(before > 0.0):
            continue
        nominal_viol.append(before)
        filters[rounds[0]].filter(obs, rec.nominal[t])  # untimed: first touch of this batch
        shift = t % len(rounds)  # rotate the order, so that no setting always runs first
        for r in [*rounds[shift:], *rounds[:shift]]:
            result = filters[r].filter(obs, rec.nominal[t])
            qp_times[r].append(result.filter_time_s)
            margin = np.where(result.considered, result.margin, np.inf)
            worst = margin.reshape(margin.shape[0], -1).min(axis=1)
            qp_viol[r].append(np.maximum(-worst, 0.0))
        start = time.perf_counter()
        prepared = model.prepare(obs["costmap"], obs["velocity"], barrier)
        res = solve_alm(model, prepared, rec.nominal[t], alm)
        alm_times.append(time.perf_counter() - start)
        alm_viol.append(res.violation)
        alm_iters.append(res.iterations)

    def summary(times: list[float], viol: list[np.ndarray]) -> dict[str, Any]:
        v = np.concatenate(viol) if viol else np.zeros(0)
        return {
            "time_us": _stats(times),
            "max_violation_m": float(v.max(initial=0.0)),
            "frac_within_1e-6": float(np.mean(v <= 1e-6)) if v.size else float("nan"),
        }

    out: dict[str, Any] = {"batches": len(alm_times)}
    if nominal_viol:
        out["nominal_max_violation_m"] = float(np.concatenate(nominal_viol).max())
    out["alm"] = summary(alm_times, alm_viol)
    out["alm"]["median_outer_iterations"] = (
        float(np.median(np.concatenate(alm_iters))) if alm_iters else float("nan")
    )
    alm_all = np.concatenate(alm_viol) if alm_viol else np.zeros(0)
    for r in rounds:
        key = f"qp_relin{r}"
        out[key] = summary(qp_times[r], qp_viol[r])
        out[key]["alm_time_ratio"] = out["alm"]["time_us"]["median"] / out[key]["time_us"]["median"]
        qp_all = np.concatenate(qp_viol[r]) if qp_viol[r] else np.zeros(0)
        out[key]["violated_where_alm_satisfied"] = int(np.sum((qp_all > 1e-6) & (alm_all <= 1e-6)))
        out[key]["satisfied_where_alm_violated"] = int(np.sum((qp_all <= 1e-6) & (alm_all > 1e-6)))
    return out


def bench_slack_study(
    rec: Recording, config: FilterConfig, weights: Sequence[tuple[float, float]]
) -> dict[str, Any]:
    """OSQP against daqp for several slack weights (rho, mu); exactness of the linear penalty."""
    from tqdm import tqdm

    out: dict[str, Any] = {}
    for rho, mu in tqdm(weights, desc="slack study", file=sys.stderr):
        cfg = config.override(slack_weight=rho, slack_quadratic=mu)
        problems = build_problems(rec, cfg)
        failures, disagreement, inexact, times, iterations = 0, 0.0, 0, [], []
        for p in problems:
            exact = solvers.solve(p, "daqp")
            hard = solvers.solve(dataclasses.replace(p, ub=np.array([*p.ub[:2], 0.0])), "daqp")
            if hard.found and hard.primal_residual <= 1e-9 and exact.x[2] > 1e-9:
                inexact += 1
            sol = solvers.solve(p, "osqp")
            if not sol.found:
                failures += 1
                continue
            times.append(sol.solve_time_s)
            iterations.append(sol.iterations)
            disagreement = max(disagreement, float(np.max(np.abs(sol.x[:2] - exact.x[:2]))))
        out[f"rho={rho:g},mu={mu:g}"] = {
            "osqp_failures": failures,
            "osqp_max_disagreement": disagreement,
            "osqp_solve_us": _stats(times),
            "osqp_median_iterations": float(np.median(iterations)) if iterations else float("nan"),
            "slack_used_although_hard_feasible": inexact,
            "problems": len(problems),
        }
    return out


def report(results: dict[str, Any]) -> str:
    """Markdown tables of the results."""
    meta = results["meta"]
    parts = [
        f"### Solver benchmark ({meta['qps']} recorded QPs from {meta['batches']} env steps of "
        f"{', '.join(meta['scenarios'])}; reference {REFERENCE})",
        "",
    ]
    rows = []
    for name, b in results["backends"].items():
        f = results["filter"].get(name, {})
        rows.append([
            name,
            f"{b['solve_us']['median']:.0f}",
            f"{b['solve_us']['p90']:.0f}",
            f"{f['filter_us']['median']:.0f}" if f else "-",
            f"{b['max_action_disagreement']:.1e}",
            f"{b['max_violation']:.1e}",
            f"{b['failures']}/{b['solves']}",
        ])  # fmt: skip
    header = ["backend", "solve median us", "solve p90 us", "filter median us",
              "max dis. vs ref", "max viol.", "failures"]  # fmt: skip
    parts.append(markdown_table(header, rows))
    cmp = results["qp_vs_alm"]
    parts += ["", f"### QP path vs ALM path ({cmp['batches']} batches with an unsafe nominal)", ""]
    rows = []
    for key in [k for k in cmp if k.startswith("qp_relin")] + ["alm"]:
        c = cmp[key]
        rows.append([
            key,
            f"{c['time_us']['median']:.0f}",
            f"{c.get('alm_time_ratio', 1.0):.1f}",
            f"{c['max_violation_m']:.2e}",
            f"{c['frac_within_1e-6']:.3f}",
            str(c.get("violated_where_alm_satisfied", "-")),
            str(c.get("satisfied_where_alm_violated", "-")),
        ])  # fmt: skip
    header = ["path", "median us / batch", "ALM time / this", "max violation m",
              "robots within 1e-6 m", "viol. where ALM ok", "ok where ALM viol."]  # fmt: skip
    parts.append(markdown_table(header, rows))
    if results.get("slack_study"):
        parts += ["", "### OSQP slack study (vs daqp)", ""]
        rows = [
            [k, f"{v['osqp_failures']}/{v['problems']}", f"{v['osqp_max_disagreement']:.1e}",
             f"{v['osqp_solve_us']['median']:.0f}", f"{v['osqp_median_iterations']:.0f}",
             str(v["slack_used_although_hard_feasible"])]
            for k, v in results["slack_study"].items()
        ]  # fmt: skip
        header = ["slack weights", "osqp failures", "max dis.", "median us", "median iters",
                  "slack used, hard feasible"]  # fmt: skip
        parts.append(markdown_table(header, rows))
    return "\n".join(parts)


@dataclass
class Config(BenchOptions):
    """Every QP backend on recorded QPs."""

    scenarios: list[str] = field(default_factory=lambda: ["dense_4", "empty_8"])
    """scenarios of the recording"""
    seeds: list[NonNegativeInt] = field(
        default_factory=lambda: [NonNegativeInt(0), NonNegativeInt(1)]
    )
    """seeds of the recording's rollouts"""
    steps: PositiveInt = 300
    """env steps per rollout"""
    max_qps: PositiveInt = 1500
    """cap on recorded QPs"""
    cache: Path | None = None
    """.npz of the recording (reused when it exists, else written)"""
    threads: PositiveInt = 2
    """torch threads"""


def load_or_record(args: Config, config: FilterConfig) -> Recording:
    """The recording cached at ``args.cache``, else a new one (saved there when given)."""
    if args.cache is not None and args.cache.exists():
        return Recording.load(args.cache)
    rec = record(args.scenarios, args.seeds, args.steps, config)
    if args.cache is not None:
        rec.save(args.cache)
    return rec


def run(args: Config) -> tuple[dict[str, Any], str]:
    """Measure (module docstring); returns the JSON object and its markdown tables."""
    import torch

    torch.set_num_threads(args.threads)
    config = FilterConfig()
    if args.quick:
        args.seeds, args.steps, args.max_qps = args.seeds[:1], min(args.steps, 12), 20
    rec = load_or_record(args, config)
    problems = build_problems(rec, config)
    if len(problems) > args.max_qps:  # an even subsample over the whole recording
        keep = np.linspace(0, len(problems) - 1, args.max_qps).round().astype(int)
        problems = [problems[i] for i in keep]
    names = [*solvers.available(), "osqp-fresh"]
    results: dict[str, Any] = {
        "meta": {
            "scenarios": sorted(set(rec.scenario)),
            "batches": len(rec.costmap),
            "qps": len(problems),
            "rows_median": float(np.median([p.num_rows for p in problems])) if problems else 0.0,
            "rows_max": int(max((p.num_rows for p in problems), default=0)),
            "config": {
                "slack_weight": config.objective.slack_weight,
                "slack_quadratic": config.objective.slack_quadratic,
            },
            "quick": bool(args.quick),
        },
        "backends": bench_backends(problems, names),
        "filter": bench_filter(rec, solvers.available(), config),
        "qp_vs_alm": bench_qp_vs_alm(rec, config, (0, 1, 2, 3), ALMSettings.from_config(config)),
    }
    if not args.quick:
        weights = [(1e2, 1e-2), (1e2, 1.0), (1e3, 1e-2), (1e3, 1.0), (1e4, 1.0)]
        results["slack_study"] = bench_slack_study(rec, config, weights)
    return results, report(results)
