"""Shared call path of the backends that go through :func:`qpsolvers.solve_problem`.

Each backend module fixes the qpsolvers name, whether the matrices are passed dense or sparse
(active-set solvers such as daqp and quadprog only take dense; for a 3-variable QP dense is
also the fast path of piqp and proxqp) and its default settings; callers' ``**settings`` override
the defaults and are forwarded verbatim to the backend. Duals come from qpsolvers' ``Solution``
(``z`` for ``G x <= h``, ``z_box`` for the bounds). Any exception raised inside the backend is
wrapped in :class:`~cbfqp.exceptions.SolverFailedError` with the backend name.
"""

from __future__ import annotations

import time
import warnings
from typing import TYPE_CHECKING, Any

import numpy as np
import qpsolvers

from cbfqp.exceptions import SolverFailedError
from cbfqp.solvers.solution import Solution, make_solution, problem_arrays

if TYPE_CHECKING:
    from cbfqp.qp import CBFQP

__all__ = ["require", "solve_via_qpsolvers"]


def require(solver: str) -> None:
    """Raise ImportError when qpsolvers cannot use ``solver`` (keeps it out of the registry)."""
    if solver not in qpsolvers.available_solvers:
        raise ImportError(f"qpsolvers backend {solver!r} is not installed")


def _iterations(extras: dict[str, Any]) -> int:
    """Iteration count from a qpsolvers ``Solution.extras`` dict, -1 where not reported."""
    info = extras.get("info")
    if info is not None and hasattr(info, "iter"):
        return int(info.iter)
    if "iter" in extras:
        return int(extras["iter"])
    if "iterations" in extras:  # quadprog: (iterations, inactivated constraints)
        return int(np.asarray(extras["iterations"]).reshape(-1)[0])
    return -1


def _status(extras: dict[str, Any], found: bool) -> str:
    """The backend's own status word where it reports one, else solved / not_found."""
    info = extras.get("info")
    status = extras.get("status", getattr(info, "status", None))
    if status is None:
        return "solved" if found else "not_found"
    return str(status)


def solve_via_qpsolvers(
    problem: CBFQP,
    solver: str,
    *,
    dense: bool,
    defaults: dict[str, Any],
    warm_start: np.ndarray | None,
    settings: dict[str, Any],
) -> Solution:
    """Solve ``problem`` with qpsolvers backend ``solver``; see the module docstring."""
    start = time.perf_counter()
    arrays = problem_arrays(problem)
    m = arrays.h.shape[0]
    P = arrays.P if dense else problem.P  # CSC views of the problem (cached there)
    G = (arrays.G if dense else problem.G) if m else None
    qp = qpsolvers.Problem(P, arrays.q, G, arrays.h if m else None, lb=arrays.lb, ub=arrays.ub)
    initvals = None if warm_start is None else np.asarray(warm_start, dtype=np.float64)
    try:
        with warnings.catch_warnings():  # inaccuracy warnings: reported by status / found instead
            warnings.simplefilter("ignore")
            result = qpsolvers.solve_problem(qp, solver, initvals=initvals, **(defaults | settings))
    except Exception as exc:  # any backend error is wrapped, never leaked
        raise SolverFailedError(solver, f"{type(exc).__name__}: {exc}") from exc
    elapsed = time.perf_counter() - start
    found = bool(result.found) and result.x is not None
    duals_G = result.z if m else np.zeros(0)
    return make_solution(
        solver,
        arrays,
        result.x if found else None,
        status=_status(result.extras, found),
        duals_G=duals_G if found else None,
        duals_box=result.z_box if found else None,
        iterations=_iterations(result.extras),
        solve_time_s=elapsed,
    )
