"""Clarabel backend: interior point, sparse matrices; the QP reference backend.

Clarabel's default tolerances (1e-8 on the gap and feasibility) leave up to 1.7e-6 of error on
the action on realistic problems (slack weight in q ~ 1e2..1e3); gap and feasibility tolerances
1e-10 bring it to ~2e-8 (measured against daqp) at no measurable extra time (one or two more
interior-point iterations). The static KKT regularisation is lowered from 1e-8 to 1e-12: at
``action_weights = (1, 0.1)`` (``P``'s ``w`` entry 0.02) the default biased the action by up to
1.7e-6 (1.3e-7 with 1e-12, on 24 recorded QPs against daqp). The flat ``w`` direction also
needs the tighter tolerances 1e-12: at 1e-10 one of 1,265 recorded QPs was 1.6e-6 off daqp's
exact solution (1.6e-9 at 1e-12). A solve that finds nothing (and
had no caller settings) is retried once with ``max_step_fraction = 0.9``: Clarabel can cycle at
its default 0.99 (seen through cvxpy on 1 of 1,500 recorded QPs; see
:mod:`cbfqp.solvers.cvxpy_backend`).
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any

import numpy as np

from cbfqp.solvers._qpsolvers import require, solve_via_qpsolvers
from cbfqp.solvers.solution import Solution

if TYPE_CHECKING:
    from cbfqp.qp import CBFQP

NAME = "clarabel"
require(NAME)
#: Settings of the one retry after a stall (Clarabel cycling at its default step fraction 0.99).
RETRY: dict[str, Any] = {"max_step_fraction": 0.9}
DEFAULTS: dict[str, Any] = {
    "tol_gap_abs": 1e-12,
    "tol_gap_rel": 1e-12,
    "tol_feas": 1e-12,
    "static_regularization_constant": 1e-12,
}


def solve(problem: CBFQP, *, warm_start: np.ndarray | None = None, **settings: Any) -> Solution:
    """Solve a CBF QP with clarabel via qpsolvers (sparse); ``settings`` override DEFAULTS."""
    sol = solve_via_qpsolvers(
        problem, NAME, dense=False, defaults=DEFAULTS, warm_start=warm_start, settings=settings
    )
    if sol.found or settings:
        return sol
    retry = solve_via_qpsolvers(
        problem, NAME, dense=False, defaults=DEFAULTS | RETRY, warm_start=warm_start, settings={}
    )
    return dataclasses.replace(retry, solve_time_s=sol.solve_time_s + retry.solve_time_s)
