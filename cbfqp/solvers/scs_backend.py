"""SCS backend: conic ADMM (first order), sparse matrices.

First-order: tight tolerances ``eps_abs = eps_rel = 1e-9`` are needed for ~1e-6 agreement on the
action; it is slow and kept for cross-checking only, not as a filter backend.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from cbfqp.solvers._qpsolvers import require, solve_via_qpsolvers
from cbfqp.solvers.solution import Solution

if TYPE_CHECKING:
    from cbfqp.qp import CBFQP

NAME = "scs"
require(NAME)
DEFAULTS: dict[str, Any] = {"eps_abs": 1e-9, "eps_rel": 1e-9, "max_iters": 100000}


def solve(problem: CBFQP, *, warm_start: np.ndarray | None = None, **settings: Any) -> Solution:
    """Solve a CBF QP with scs via qpsolvers (sparse); ``settings`` override DEFAULTS."""
    return solve_via_qpsolvers(
        problem, NAME, dense=False, defaults=DEFAULTS, warm_start=warm_start, settings=settings
    )
