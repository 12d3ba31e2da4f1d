"""ProxQP backend: proxsuite's dense ProxQP called directly, with native box constraints.

Why not through qpsolvers: at default settings (``eps_abs = 1e-5``) ProxQP is far off on the
action, and with tight tolerances it still reports PRIMAL_INFEASIBLE on some of our (always
feasible) test problems (docs/design.md): its infeasibility test (``eps_primal_inf = 1e-4``) fires
on the large multipliers that the slack weight ``rho ~ 1e3`` produces. qpsolvers does not
forward ``eps_primal_inf``, so this module sets up ``proxsuite.proxqp.dense.QP`` itself with

* ``eps_abs = 1e-9``, ``eps_rel = 0``: the action close to daqp's exact one;
* ``eps_primal_inf = eps_dual_inf = 1e-12``: no spurious infeasibility certificates on the test
  problems;
* the bounds as ProxQP box constraints (``box_constraints=True``), infinite bounds as +-1e20.

Duals: ``z[:M]`` for ``G x <= h`` (lower side -1e20, so ``z >= 0``) and ``z[M:]`` for the box,
positive where an upper bound is active (the qpsolvers sign).
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

import numpy as np
import proxsuite

from cbfqp.exceptions import SolverFailedError
from cbfqp.solvers.solution import Solution, make_solution, problem_arrays

if TYPE_CHECKING:
    from cbfqp.qp import CBFQP

NAME = "proxqp"
DEFAULTS: dict[str, Any] = {
    "eps_abs": 1e-9,
    "eps_rel": 0.0,
    "eps_primal_inf": 1e-12,
    "eps_dual_inf": 1e-12,
    "verbose": False,
}
_INF = 1e20


def solve(problem: CBFQP, *, warm_start: np.ndarray | None = None, **settings: Any) -> Solution:
    """Solve a CBF QP with ProxQP (dense); ``settings`` are ProxQP setting names."""
    start = time.perf_counter()
    arrays = problem_arrays(problem)
    m, n = arrays.G.shape
    try:
        qp = proxsuite.proxqp.dense.QP(n, 0, m, True)
        for key, value in (DEFAULTS | settings).items():
            if not hasattr(qp.settings, key):
                raise AttributeError(f"unknown ProxQP setting {key!r}")
            setattr(qp.settings, key, value)
        rows = (arrays.G, np.full(m, -_INF), arrays.h) if m else (None, None, None)
        qp.init(arrays.P, arrays.q, None, None, *rows,
                np.maximum(arrays.lb, -_INF), np.minimum(arrays.ub, _INF))  # fmt: skip
        if warm_start is None:
            qp.solve()
        else:
            qp.settings.initial_guess = proxsuite.proxqp.InitialGuess.WARM_START
            qp.solve(np.asarray(warm_start, dtype=np.float64), None, None)
    except Exception as exc:  # any backend error is wrapped, never leaked
        raise SolverFailedError(NAME, f"{type(exc).__name__}: {exc}") from exc
    elapsed = time.perf_counter() - start
    info = qp.results.info
    status = str(info.status).rsplit(".", 1)[-1]
    found = status == "PROXQP_SOLVED"
    z = np.asarray(qp.results.z)
    return make_solution(
        NAME,
        arrays,
        np.array(qp.results.x) if found else None,
        status=status,
        duals_G=z[:m] if found else None,
        duals_box=z[m:] if found else None,
        iterations=int(info.iter),
        solve_time_s=elapsed,
    )
