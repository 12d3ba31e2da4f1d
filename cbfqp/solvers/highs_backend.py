"""HiGHS backend: the HiGHS QP solver (active set), sparse matrices.

``qp_regularization_value = 0``: HiGHS adds 1e-7 to the Hessian diagonal by default, which moved
the action by up to 7e-6 against the reference once ``action_weights = (1, 0.1)`` made ``P``'s
``w`` entry 0.02 (2.7e-7 without it, on the test problems); ``P`` is positive definite anyway
(``mu > 0``), so no regularisation is needed. ``time_limit = 1 s``: on a few recorded
re-linearised QPs (trust-region bounds) HiGHS's active-set loop did not return at all; with the
limit it stops and the filter moves to the next backend of its chain. Feasibility tolerances
``primal_feasibility_tolerance = dual_feasibility_tolerance = 1e-7`` are HiGHS's defaults,
pinned: on 1,068 recorded QPs with mirrored rows or trust-region bounds added, HiGHS stayed within
2.6e-8 of quadprog with residuals <= 1.4e-9, while 1e-9 gave 16 instead of 13 failures.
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
