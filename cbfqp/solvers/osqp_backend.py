"""OSQP backend: the osqp API directly, one cached workspace per row count, update + warm start.

OSQP (ADMM, first order) solves ``min 1/2 x'Px + q'x  s.t.  l <= A x <= u`` with here
``A = [G; I_3]``, ``l = [-inf; lb]``, ``u = [h; ub]``. The sparsity pattern of ``A`` is fixed per
row count M (every row of G is stored with all 3 entries, explicit zeros included), so one
workspace is set up per (M, settings) and later solves only call ``update(q, l, u, Px, Ax)``;
OSQP then warm-starts from its previous solution (or from ``warm_start`` when given). Duals:
``y[:M]`` are the multipliers of ``G x <= h`` (>= 0) and ``y[M:]`` those of the box, with the
qpsolvers sign (positive: upper bound active).

Why these settings (measured in ``python -m cbfqp.bench solvers`` and tests/test_cbf_solvers.py):
ADMM's accuracy on the action is governed by the *absolute* tolerance relative to the size of
``q``; the linear slack weight ``rho`` sits in ``q``, so the stiffer the slack (large ``rho`` or a
large quadratic weight ``mu``) the worse the conditioning and the more iterations. SPEC's failures
came from stiff slack weights and from trusting the ADMM iterate. What works is polishing:
``polishing=True`` guesses the active set from the ADMM iterate and solves the reduced KKT system,
which is exact (measured: action within 1e-11 of daqp) whenever it succeeds, already from a loose
ADMM tolerance ``eps_abs = eps_rel = 1e-5`` (tighter tolerances only cost iterations and raise the
max-iteration failures: at rho = 1e3, 10 / 80 failures at 1e-5 versus 16 / 80 at 1e-8). An
unpolished ADMM iterate can be off by 1e-3 on the action, so by default (setting
``require_polish=True``, ours, not OSQP's) ``found`` is True only when OSQP says "solved" *and*
polishing succeeded; anything else (status "maximum iterations reached", "solved inaccurate",
a failed polish, reported as "solved (polish status -1)") gives ``found=False`` so that the
filter falls back to the next backend. ``max_iter = 4000`` bounds the time of a failing solve.
OSQP's iteration count grows with M and with the slack weight rho (median 400 / 700 at
rho = 1e2 / 1e3 on pruned realistic problems), so it is never faster than daqp here; it is kept
as a sparse, warm-startable fallback.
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
    "eps_abs": 1e-5,
    "eps_rel": 1e-5,
    "max_iter": 4000,
    "polishing": True,
    "polish_refine_iter": 10,
    "verbose": False,
}
CACHE_SIZE = 64
_WORKSPACES: OrderedDict[tuple[Any, ...], osqp.OSQP] = OrderedDict()
_P_ROWS = np.array([0, 0, 1, 0, 1, 2])  # full upper triangle of a 3x3 matrix, CSC order
_P_COLS = np.array([0, 1, 1, 2, 2, 2])


def _constraint_matrix(G: sp.csc_matrix) -> tuple[sp.csc_matrix, np.ndarray]:
    """``A = [G; I]`` with a fixed pattern per M: every G entry stored, then the identity."""
    m, n = G.shape
    dense = G.toarray()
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
    require_polish = bool(options.pop("require_polish", True)) and options["polishing"]
    p_dense = arrays.P.toarray()
    p_data = p_dense[_P_ROWS, _P_COLS]
    P = sp.csc_matrix((p_data, _P_ROWS, np.array([0, 1, 3, 6])), shape=(n, n))
    A, a_data = _constraint_matrix(arrays.G)
    lower = np.concatenate([np.full(m, -np.inf), arrays.lb])
    upper = np.concatenate([arrays.h, arrays.ub])
    key = (m, n, tuple(sorted(options.items())))
    try:
        solver, fresh = _workspace(key, P, arrays.q, A, lower, upper, options)
        if not fresh:
            solver.update(q=arrays.q, l=lower, u=upper, Px=p_data, Ax=a_data)
        if warm_start is not None:
            solver.warm_start(x=np.asarray(warm_start, dtype=np.float64))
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
        np.array(result.x) if found else None,
        status=status,
        duals_G=None if y is None else y[:m],
        duals_box=None if y is None else y[m:],
        iterations=int(result.info.iter),
        solve_time_s=elapsed,
    )
