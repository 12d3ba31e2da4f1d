"""DAQP backend: dual active-set, exact (to round-off) on these small dense QPs.

The fastest exact backend for the CBF QP (SPEC: 15 us at K=64 through qpsolvers). Matrices are
passed dense (DAQP takes no sparse input). Default settings.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from cbfqp.solvers._qpsolvers import require, solve_via_qpsolvers
from cbfqp.solvers.solution import Solution

if TYPE_CHECKING:
    from cbfqp.qp import CBFQP

NAME = "daqp"
require(NAME)
DEFAULTS: dict[str, Any] = {}


def solve(problem: CBFQP, *, warm_start: np.ndarray | None = None, **settings: Any) -> Solution:
    """Solve a CBF QP with daqp via qpsolvers (dense); ``settings`` override DEFAULTS."""
    return solve_via_qpsolvers(
        problem, NAME, dense=True, defaults=DEFAULTS, warm_start=warm_start, settings=settings
    )
