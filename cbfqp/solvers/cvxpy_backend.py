"""Reference backend: an independent cvxpy formulation of the CBF QP, solved by Clarabel.

Written from the meaning of the problem, not by passing ``P, q, G`` to a QP interface:

.. math::

    \\min_{a, \\epsilon} \\sum_k w_k (a_k - a_{nom,k})^2 + \\rho \\epsilon + \\mu \\epsilon^2
    \\quad \\text{s.t.} \\quad g_r^T a + c_r \\epsilon \\le h_r \\ (\\text{each CBF row } r),
    \\quad lb \\le (a, \\epsilon) \\le ub.

The weights are read back from the QP data (``P = diag(2 w_v, 2 w_w, 2 mu)``,
``q = (-2 w a_nom, rho)``), the rows from ``G = [g_r^T, c_r]`` and ``h``. One cvxpy problem with
Parameters is built per (row count, which bounds are finite) and cached, so later solves only
refresh parameter values (DPP: no re-canonicalisation). ``P`` must be diagonal. Clarabel runs
with gap / feasibility tolerances 1e-12 and static regularisation 1e-12, as the Clarabel backend
(looser settings leave the reference off daqp's exact solution in the flat ``w`` direction that
``action_weights = (1, 0.1)`` gives). Clarabel can cycle with its default step fraction 0.99
(gap stuck until max_iter); when no settings were given, a non-optimal solve is retried once with
``max_step_fraction = 0.9``. The figures behind both choices are in ``docs/design.md``.
Objective reported as ``0.5 x'Px + q'x`` like every backend (computed in ``make_solution``).
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import cvxpy as cp
import numpy as np

from cbfqp.exceptions import InputError, SolverFailedError
from cbfqp.solvers.solution import Solution, make_solution, problem_arrays

if TYPE_CHECKING:
    from cbfqp.qp import CBFQP

NAME = "cvxpy"
DEFAULTS: dict[str, Any] = {
    "solver": "CLARABEL",
    "tol_gap_abs": 1e-12,
    "tol_gap_rel": 1e-12,
    "tol_feas": 1e-12,
    "static_regularization_constant": 1e-12,
}
#: Clarabel settings of the one retry after a stall (see the module docstring).
RETRY: dict[str, Any] = {"max_step_fraction": 0.9}


@dataclass
class _Template:
    problem: cp.Problem
    a: cp.Variable
    eps: cp.Variable
    params: dict[str, cp.Parameter]
    rows: cp.Constraint | None
    lower: list[tuple[int, cp.Constraint]]
    upper: list[tuple[int, cp.Constraint]]


_CACHE: dict[tuple[Any, ...], _Template] = {}


def _template(m: int, lb_finite: tuple[bool, ...], ub_finite: tuple[bool, ...]) -> _Template:
    key = (m, lb_finite, ub_finite)
    if key in _CACHE:
        return _CACHE[key]
    a, eps = cp.Variable(2), cp.Variable()
    params = {
        "sqrt_w": cp.Parameter(2, nonneg=True),
        "sqrt_w_nom": cp.Parameter(2),  # sqrt(w) * a_nom (a product of parameters is not DPP)
        "rho": cp.Parameter(),
        "mu": cp.Parameter(nonneg=True),
        "lb": cp.Parameter(3),
        "ub": cp.Parameter(3),
    }
    x = cp.hstack([a, eps])
    cost = cp.sum_squares(cp.multiply(params["sqrt_w"], a) - params["sqrt_w_nom"])
    cost = cost + params["rho"] * eps + params["mu"] * cp.square(eps)
    constraints: list[cp.Constraint] = []
    rows = None
    if m:
        params["g"] = cp.Parameter((m, 2))
        params["c"] = cp.Parameter(m)
        params["h"] = cp.Parameter(m)
        rows = params["g"] @ a + cp.multiply(params["c"], eps) <= params["h"]
        constraints.append(rows)
    lower = [(k, x[k] >= params["lb"][k]) for k in range(3) if lb_finite[k]]
    upper = [(k, x[k] <= params["ub"][k]) for k in range(3) if ub_finite[k]]
    constraints += [c for _, c in lower + upper]
    template = _Template(
        cp.Problem(cp.Minimize(cost), constraints), a, eps, params, rows, lower, upper
    )
    _CACHE[key] = template
    return template


def solve(problem: CBFQP, *, warm_start: np.ndarray | None = None, **settings: Any) -> Solution:
    """Solve a CBF QP with the cvxpy reference formulation (``warm_start`` is ignored)."""
    del warm_start  # Clarabel (interior point) does not warm start
    start = time.perf_counter()
    arrays = problem_arrays(problem)
    m = arrays.h.shape[0]
    p = arrays.P
    if np.any(p != np.diag(np.diag(p))) or p.shape != (3, 3):
        raise InputError("the cvxpy reference formulation needs a diagonal 3x3 P")
    w = np.diag(p)[:2] / 2.0
    a_nom = -arrays.q[:2] / (2.0 * w)
    lb_finite = tuple(bool(v) for v in np.isfinite(arrays.lb))
    ub_finite = tuple(bool(v) for v in np.isfinite(arrays.ub))
    t = _template(m, lb_finite, ub_finite)
    t.params["sqrt_w"].value = np.sqrt(w)
    t.params["sqrt_w_nom"].value = np.sqrt(w) * a_nom
    t.params["rho"].value = float(arrays.q[2])
    t.params["mu"].value = float(p[2, 2] / 2.0)
    t.params["lb"].value = np.where(np.isfinite(arrays.lb), arrays.lb, 0.0)
    t.params["ub"].value = np.where(np.isfinite(arrays.ub), arrays.ub, 0.0)
    if m:
        g = arrays.G
        t.params["g"].value = g[:, :2]
        t.params["c"].value = g[:, 2]
        t.params["h"].value = arrays.h
    options = DEFAULTS | settings
    try:
        with warnings.catch_warnings():  # inaccuracy warnings: reported by status / found
            warnings.simplefilter("ignore")
            t.problem.solve(**options)
            if t.problem.status != cp.OPTIMAL and not settings:  # stalled: retry, shorter steps
                t.problem.solve(**(options | RETRY))
    except Exception as exc:  # any backend error is wrapped, never leaked
        raise SolverFailedError(NAME, f"{type(exc).__name__}: {exc}") from exc
    elapsed = time.perf_counter() - start
    status = str(t.problem.status)
    found = status == cp.OPTIMAL and t.a.value is not None
    x = np.append(t.a.value, t.eps.value) if found else None
    duals_G = duals_box = None
    if found:
        duals_G = np.asarray(t.rows.dual_value).reshape(m) if t.rows is not None else np.zeros(0)
        duals_box = np.zeros(3)
        for k, c in t.upper:
            duals_box[k] += float(c.dual_value)
        for k, c in t.lower:
            duals_box[k] -= float(c.dual_value)
    stats = t.problem.solver_stats
    iterations = -1 if stats is None or stats.num_iters is None else int(stats.num_iters)
    return make_solution(
        NAME,
        arrays,
        x,
        status=status,
        duals_G=duals_G,
        duals_box=duals_box,
        iterations=iterations,
        solve_time_s=elapsed,
    )
