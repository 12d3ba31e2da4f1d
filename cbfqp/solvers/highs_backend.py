"""HiGHS backend: the HiGHS QP solver (active set), sparse matrices.

``qp_regularization_value = 0``: HiGHS adds 1e-7 to the Hessian diagonal by default, which moves
the action visibly once ``action_weights = (1, 0.1)`` makes ``P``'s ``w`` entry 0.02; ``P`` is
positive definite anyway (``mu > 0``), so no regularisation is needed. ``time_limit = 1 s``: on
some re-linearised QPs (trust-region bounds) HiGHS's active-set loop did not return; with the
limit it stops and the filter moves to the next backend of its chain. Feasibility tolerances
``primal_feasibility_tolerance = dual_feasibility_tolerance = 1e-7`` are HiGHS's defaults,
pinned (tighter ones failed more often). Figures: docs/design.md.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from cbfqp.solvers._qpsolvers import require, solve_via_qpsolvers
from cbfqp.solvers.solution import Solution

if TYPE_CHECKING:
    from cbfqp.qp import CBFQP

NAME = "highs"
require(NAME)
DEFAULTS: dict[str, Any] = {
    "qp_regularization_value": 0.0,
    "time_limit": 1.0,
    "primal_feasibility_tolerance": 1e-7,
    "dual_feasibility_tolerance": 1e-7,
}


def solve(problem: CBFQP, *, warm_start: np.ndarray | None = None, **settings: Any) -> Solution:
    """Solve a CBF QP with highs via qpsolvers (sparse); ``settings`` override DEFAULTS."""
    return solve_via_qpsolvers(
        problem, NAME, dense=False, defaults=DEFAULTS, warm_start=warm_start, settings=settings
    )
