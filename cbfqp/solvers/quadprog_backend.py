"""quadprog backend: Goldfarb-Idnani dual active-set, exact, dense matrices.

quadprog needs P strictly positive definite: the CBF QP has ``P = diag(2, 2, 2 mu)`` so the slack
quadratic weight ``mu`` must be > 0 (FilterConfig.objective.slack_quadratic). quadprog has no
tolerance or iteration settings (its active set is exact to round-off), so DEFAULTS is empty.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from cbfqp.solvers._qpsolvers import require, solve_via_qpsolvers
from cbfqp.solvers.solution import Solution

if TYPE_CHECKING:
    from cbfqp.qp import CBFQP

NAME = "quadprog"
require(NAME)
DEFAULTS: dict[str, Any] = {}


def solve(problem: CBFQP, *, warm_start: np.ndarray | None = None, **settings: Any) -> Solution:
    """Solve a CBF QP with quadprog via qpsolvers (dense); ``settings`` override DEFAULTS."""
    return solve_via_qpsolvers(
        problem, NAME, dense=True, defaults=DEFAULTS, warm_start=warm_start, settings=settings
    )
