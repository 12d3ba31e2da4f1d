"""OSQP backend: the osqp API directly, one cached workspace per row count, update + warm start.

OSQP (ADMM, first order) solves ``min 1/2 x'Px + q'x  s.t.  l <= A x <= u`` with here
``A = [G; I_3]``, ``l = [-inf; lb]``, ``u = [h; ub]``. The sparsity pattern of ``A`` is fixed per
row count M (every row of G stored with all 3 entries, explicit zeros included), so with
``cache_workspace=True`` (default) one workspace is set up per (M, settings) and later solves
only call ``update(q, l, u, Px, Ax)``, faster than a fresh setup and with identical results,
because every solve restarts from ``warm_start`` (or zero),
zero duals and the initial ADMM step ``rho``, never from what the workspace solved last. Duals:
``y[:M]`` for ``G x <= h`` (>= 0) and ``y[M:]`` for the box, positive where an upper bound is
active (the qpsolvers sign).

Why these settings (the failure counts that chose them are in docs/design.md). Two things
decide whether OSQP finds the solution of these tiny QPs:

* Slack scaling (``slack_scale = kappa``; ours, not an OSQP setting). The linear slack weight
  ``rho = 1e3`` in ``q`` next to ``O(1)`` action terms is what makes ADMM stall, and more
  iterations barely help. The backend solves for ``eps' = kappa * eps`` (an exact diagonal change
  of variables, duals mapped back); ``kappa = 10`` failed least.
* Polishing. ``polishing=True`` guesses the active set from the ADMM iterate and solves the
  reduced KKT system, exact when it succeeds, already from a loose
  ADMM tolerance ``eps_abs = eps_rel = 1e-3``; tighter tolerances only cost iterations and raise
  the failures. An unpolished iterate is visibly off on the action, so by default
  (``require_polish=True``; ours) ``found`` is True only when OSQP says "solved" AND polishing
  succeeded; any other outcome ("maximum iterations reached", "solved inaccurate", a failed
  polish reported as "solved (polish status -1)") gives ``found=False`` and the filter falls
  back to the next backend.

``max_iter = 4000`` bounds the time of a failing solve. Slack weights: OSQP failures grow with
rho, but a smaller rho is not an exact penalty (docs/design.md), so FilterConfig keeps
rho = 1e3, mu = 1. OSQP is slower than daqp on these QPs; it is a sparse, warm-startable
backend outside the filter's chain.
"""

from __future__ import annotations

import time
from collections import OrderedDict
from typing import TYPE_CHECKING, Any

import numpy as np
import osqp
import scipy.sparse as sp

from cbfqp.exceptions import SolverFailedError
from cbfqp.solvers.solution import Solution, make_solution, problem_arrays

if TYPE_CHECKING:
    from cbfqp.qp import CBFQP

NAME = "osqp"
DEFAULTS: dict[str, Any] = {
    "eps_abs": 1e-3,
    "eps_rel": 1e-3,
    "slack_scale": 10.0,
    "require_polish": True,
    "cache_workspace": True,
    "max_iter": 4000,
    "polishing": True,
    "polish_refine_iter": 10,
    "verbose": False,
}
CACHE_SIZE = 64
_WORKSPACES: OrderedDict[tuple[Any, ...], osqp.OSQP] = OrderedDict()
_P_ROWS = np.array([0, 0, 1, 0, 1, 2])  # full upper triangle of a 3x3 matrix, CSC order
_P_COLS = np.array([0, 1, 1, 2, 2, 2])


def _constraint_matrix(dense: np.ndarray) -> tuple[sp.csc_matrix, np.ndarray]:
    """``A = [G; I]`` with a fixed pattern per M: every G entry stored, then the identity."""
    m, n = dense.shape
    data = np.concatenate([np.append(dense[:, c], 1.0) for c in range(n)])
    rows = np.concatenate([np.append(np.arange(m), m + c) for c in range(n)])
    indptr = np.arange(n + 1) * (m + 1)
    return sp.csc_matrix((data, rows, indptr), shape=(m + n, n)), data


def _workspace(
    key: tuple[Any, ...],
    P: sp.csc_matrix,
    q: np.ndarray,
    A: sp.csc_matrix,
    lower: np.ndarray,
    upper: np.ndarray,
    settings: dict[str, Any],
) -> tuple[osqp.OSQP, bool]:
    """The cached workspace for ``key`` (set up on first use); True when freshly set up."""
    solver = _WORKSPACES.get(key)
    if solver is not None:
        _WORKSPACES.move_to_end(key)
        return solver, False
    solver = osqp.OSQP()
    solver.setup(P, q, A, lower, upper, **settings)
    _WORKSPACES[key] = solver
    if len(_WORKSPACES) > CACHE_SIZE:
        _WORKSPACES.popitem(last=False)
    return solver, True


def solve(problem: CBFQP, *, warm_start: np.ndarray | None = None, **settings: Any) -> Solution:
    """Solve a CBF QP with OSQP; ``settings`` (OSQP setting names) override DEFAULTS."""
    start = time.perf_counter()
    arrays = problem_arrays(problem)
    m, n = arrays.G.shape
    options = DEFAULTS | settings
    require_polish = bool(options.pop("require_polish")) and options["polishing"]
    kappa = float(options.pop("slack_scale"))
    d = np.ones(n)
    d[-1] = 1.0 / kappa  # x = d * x': the slack is solved for as kappa * eps
    p_dense = arrays.P * np.outer(d, d)
    p_data = p_dense[_P_ROWS, _P_COLS]
    P = sp.csc_matrix((p_data, _P_ROWS, np.array([0, 1, 3, 6])), shape=(n, n))
    A, a_data = _constraint_matrix(arrays.G * d)
    q = arrays.q * d
    lower = np.concatenate([np.full(m, -np.inf), arrays.lb / d])
    upper = np.concatenate([arrays.h, arrays.ub / d])
    cache = bool(options.pop("cache_workspace"))
    key = (m, n, tuple(sorted(options.items())))
    try:
        if cache:
            solver, fresh = _workspace(key, P, q, A, lower, upper, options)
        else:
            solver, fresh = osqp.OSQP(), True
            solver.setup(P, q, A, lower, upper, **options)
        if not fresh:
            solver.update(q=q, l=lower, u=upper, Px=p_data, Ax=a_data)
        if not fresh:  # restart a cached workspace from zero duals and the initial ADMM rho
            solver.update_settings(rho=options.get("rho", 0.1))
            solver.warm_start(x=np.zeros(n), y=np.zeros(m + n))
        if warm_start is not None:
            solver.warm_start(x=np.asarray(warm_start, dtype=np.float64) / d, y=np.zeros(m + n))
        result = solver.solve(raise_error=False)
    except Exception as exc:  # any backend error is wrapped, never leaked
        _WORKSPACES.pop(key, None)
        raise SolverFailedError(NAME, f"{type(exc).__name__}: {exc}") from exc
    elapsed = time.perf_counter() - start
    status = str(result.info.status)
    if status == "solved" and require_polish and result.info.status_polish != 1:
        status = f"solved (polish status {result.info.status_polish})"
    found = status == "solved" and result.x is not None
    y = np.asarray(result.y) if found else None
    return make_solution(
        NAME,
        arrays,
        np.array(result.x) * d if found else None,
        status=status,
        duals_G=None if y is None else y[:m],
        duals_box=None if y is None else y[m:] / d,
        iterations=int(result.info.iter),
        solve_time_s=elapsed,
    )
