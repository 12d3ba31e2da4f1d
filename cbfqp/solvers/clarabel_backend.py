"""Clarabel backend: interior point, sparse matrices; the QP reference backend.

Gap and feasibility tolerances are tightened from Clarabel's 1e-8 to 1e-12 and the static KKT
regularisation lowered from 1e-8 to 1e-12: with the slack weight in ``q`` (~1e3) and the flat
``w`` direction of ``action_weights = (1, 0.1)`` (``P``'s ``w`` entry 0.02) the defaults left a
visible error on the action against daqp's exact solution (docs/design.md). A solve that finds
nothing (and had no caller settings) is retried once with ``max_step_fraction = 0.9``: Clarabel
can cycle at its default 0.99 (see :mod:`cbfqp.solvers.cvxpy_backend`).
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
