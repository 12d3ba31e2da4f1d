"""DAQP backend: dual active-set, exact (to round-off) on these small dense QPs.

The fastest exact backend for the CBF QP. DAQP's own Python API is called directly (not through
qpsolvers, whose problem wrapping costs as much as the solve itself), with the
arrays qpsolvers would pass: the 3 bounds as DAQP's simple bounds (the first entries of
``bupper`` / ``blower``), then the rows ``G x <= h`` with lower side ``-1e30``, all of sense 0
(inequality). Duals: ``lam[:3]`` for the box (positive where an upper bound is active, the
qpsolvers sign), ``lam[3:]`` for the rows (>= 0). Iterations from DAQP's report. ``settings``
are DAQP's keyword arguments (``primal_tol``, ``iter_limit``, ...) and override DEFAULTS.

Tolerances (DEFAULTS, every one set explicitly; qpsolvers passes none, so DAQP's defaults
apply there). DAQP adds a constraint to its working set only when it is violated by more than
``primal_tol``, so at its default 1e-6 a solution may violate rows by up to 1e-6 m and, where a
row's ``w`` coefficient is small (~1e-2), be off by ~1e-4 on ``w`` (e.g. a symmetric wall with
mirror rows ``g_w = +-c`` whose exact answer is ``w = 0``). These rows are O(1) m with O(1)
coefficients (round-off ~1e-16), so ``primal_tol = 1e-10`` m is far above round-off and makes the
solution exact to round-off (docs/design.md). ``dual_tol = 1e-12``,
``zero_tol = 1e-11``, ``pivot_tol = 1e-8``, ``progress_tol = 1e-14`` and ``cycle_tol = 10`` are
DAQP 0.11's values, pinned; ``iter_limit = 1000`` bounds a failing solve (DAQP: 10000);
``eps_prox = 0`` disables the proximal outer loop (DAQP's default ``-1e-6`` switches it on for a
singular ``P``; the CBF QP's ``P`` is positive definite because ``slack_quadratic > 0``, and a
singular one is reported as ``nonconvex`` instead of being solved approximately).

Exit flags (``EXIT_FLAGS``, DAQP's ``include/constants.h``): ``found`` only for flag 1
(``optimal``: every KKT condition holds to the tolerances above). Flag 2 (``soft_optimal``)
means a *soft* constraint is violated; none is declared here, so it would signal a broken
solve and is refused, as is every other flag, positive or not (some DAQP builds return 4,
optimal after cycling with a hard constraint still violated by more than ``primal_tol``; the
negative flags are infeasible, cycling, unbounded, iteration / time limit, non-convex, ...).
qpsolvers treats every flag > 0 as found. The status word is the flag's name.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

import daqp
import numpy as np

from cbfqp import kernels
from cbfqp.exceptions import SolverFailedError
from cbfqp.solvers.solution import ProblemArrays, Solution, make_solution, problem_arrays

if TYPE_CHECKING:
    from cbfqp.qp import CBFQP

NAME = "daqp"
DEFAULTS: dict[str, Any] = {
    "primal_tol": 1e-10,
    "dual_tol": 1e-12,
    "zero_tol": 1e-11,
    "pivot_tol": 1e-8,
    "progress_tol": 1e-14,
    "cycle_tol": 10,
    "iter_limit": 1000,
    "eps_prox": 0.0,
}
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
    -7: "time_limit",
    -8: "unsupported",
}
#: Exit flags whose ``x`` is returned as a solution (module docstring: optimal only).
ACCEPTED_FLAGS = frozenset({1})


def solve(problem: CBFQP, *, warm_start: np.ndarray | None = None, **settings: Any) -> Solution:
    """Solve a CBF QP with DAQP (dense); ``settings`` override DEFAULTS."""
    return solve_arrays(problem_arrays(problem), warm_start=warm_start, **settings)


def solve_arrays(
    arrays: ProblemArrays, *, warm_start: np.ndarray | None = None, **settings: Any
) -> Solution:
    """:func:`solve` on checked arrays (:func:`~cbfqp.solvers.solution.checked_arrays`), without
    building a :class:`~cbfqp.qp.CBFQP` or copying them: DAQP only reads its inputs (tested).
    ``P``, ``q`` and ``G`` must be writable (DAQP takes Cython memoryviews)."""
    start = time.perf_counter()
    n, m = arrays.q.shape[0], arrays.h.shape[0]
    upper, lower = kernels.daqp_bounds(arrays.lb, arrays.ub, arrays.h, _NO_LOWER)
    sense = np.zeros(n + m, dtype=np.intc)
    start_x = None if warm_start is None else np.asarray(warm_start, dtype=np.float64)
    options = DEFAULTS | settings if settings else DEFAULTS
    try:
        x, _, flag, info = daqp.solve(arrays.P, arrays.q, arrays.G, upper, lower, sense,
                                      primal_start=start_x, **options)  # fmt: skip
    except Exception as exc:  # any backend error is wrapped, never leaked
        raise SolverFailedError(NAME, f"{type(exc).__name__}: {exc}") from exc
    elapsed = time.perf_counter() - start
    found = flag in ACCEPTED_FLAGS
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
