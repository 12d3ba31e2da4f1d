"""HiGHS backend: the HiGHS QP solver (active set), sparse matrices. Default settings."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from cbfqp.solvers._qpsolvers import require, solve_via_qpsolvers
from cbfqp.solvers.solution import Solution

if TYPE_CHECKING:
    from cbfqp.qp import CBFQP

NAME = "highs"
require(NAME)
DEFAULTS: dict[str, Any] = {}


def solve(problem: CBFQP, *, warm_start: np.ndarray | None = None, **settings: Any) -> Solution:
    """Solve a CBF QP with highs via qpsolvers (sparse); ``settings`` override DEFAULTS."""
    return solve_via_qpsolvers(
        problem, NAME, dense=False, defaults=DEFAULTS, warm_start=warm_start, settings=settings
    )
