"""DAQP backend: dual active-set, exact (to round-off) on these small dense QPs.

The fastest exact backend for the CBF QP. DAQP's own Python API is called directly (not through
qpsolvers, whose problem wrapping cost ~10 us a solve, as much as the solve itself), with the
arrays qpsolvers would pass, so the results are the same to the last bit: the 3 bounds as
DAQP's simple bounds (the first entries of ``bupper`` / ``blower``), then the rows ``G x <= h``
with lower side ``-1e30``, all of sense 0 (inequality). Duals: ``lam[:3]`` for the box (positive
where an upper bound is active, the qpsolvers sign), ``lam[3:]`` for the rows (>= 0). Status:
DAQP's exit flag by name (``found`` iff the flag is positive, as in qpsolvers); iterations from
DAQP's report. ``settings`` are DAQP's keyword arguments (``primal_tol``, ``iter_limit``, ...).
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

import daqp
import numpy as np

from cbfqp.exceptions import SolverFailedError
from cbfqp.solvers.solution import Solution, make_solution, problem_arrays

if TYPE_CHECKING:
    from cbfqp.qp import CBFQP

NAME = "daqp"
DEFAULTS: dict[str, Any] = {}
_NO_LOWER = -1e30  # DAQP's "no bound" (what qpsolvers passes for the lower side of G x <= h)
#: DAQP exit flags (daqp/include/constants.h).
EXIT_FLAGS = {
    1: "optimal",
    2: "soft_optimal",
    -1: "infeasible",
    -2: "cycling",
    -3: "unbounded",
    -4: "iteration_limit",
    -5: "nonconvex",
    -6: "overdetermined_initial_active_set",
}


def solve(problem: CBFQP, *, warm_start: np.ndarray | None = None, **settings: Any) -> Solution:
    """Solve a CBF QP with DAQP (dense); ``settings`` override DEFAULTS."""
    start = time.perf_counter()
    arrays = problem_arrays(problem)
    n, m = arrays.q.shape[0], arrays.h.shape[0]
    upper = np.concatenate([arrays.ub, arrays.h])
    lower = np.full(n + m, _NO_LOWER)
    lower[:n] = arrays.lb
    sense = np.zeros(n + m, dtype=np.intc)
    start_x = None if warm_start is None else np.asarray(warm_start, dtype=np.float64)
    try:
        x, _, flag, info = daqp.solve(arrays.P, arrays.q, arrays.G, upper, lower, sense,
                                      primal_start=start_x, **(DEFAULTS | settings))  # fmt: skip
    except Exception as exc:  # any backend error is wrapped, never leaked
        raise SolverFailedError(NAME, f"{type(exc).__name__}: {exc}") from exc
    elapsed = time.perf_counter() - start
    found = flag > 0
    lam = np.asarray(info["lam"]) if found else None
    return make_solution(
        NAME,
        arrays,
        x if found else None,
        status=EXIT_FLAGS.get(flag, f"exit_flag_{flag}"),
        duals_G=None if lam is None else lam[n:],
        duals_box=None if lam is None else lam[:n],
        iterations=int(info.get("iterations", -1)),
        solve_time_s=elapsed,
    )
