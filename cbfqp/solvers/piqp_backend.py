"""PIQP backend: proximal interior point, dense backend (3 variables: dense is the fast path).

At default tolerances the action is off by up to 2.5e-6 (the duality-gap test stops early);
with residual and duality-gap tolerances 1e-12 it agrees with daqp to ~3e-9 (at 1e-10 it was
5e-6 off on one recorded QP, in the flat ``w`` direction of ``action_weights = (1, 0.1)``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from cbfqp.solvers._qpsolvers import require, solve_via_qpsolvers
from cbfqp.solvers.solution import Solution

if TYPE_CHECKING:
    from cbfqp.qp import CBFQP

NAME = "piqp"
require(NAME)
DEFAULTS: dict[str, Any] = {
    "backend": "dense",
    "eps_abs": 1e-12,
    "eps_rel": 1e-12,
    "eps_duality_gap_abs": 1e-12,
    "eps_duality_gap_rel": 1e-12,
}


def solve(problem: CBFQP, *, warm_start: np.ndarray | None = None, **settings: Any) -> Solution:
    """Solve a CBF QP with piqp via qpsolvers (dense); ``settings`` override DEFAULTS."""
    return solve_via_qpsolvers(
        problem, NAME, dense=True, defaults=DEFAULTS, warm_start=warm_start, settings=settings
    )
