"""Registry of CBF-QP solver backends: ``solve(problem, solver, **settings) -> Solution``.

Every backend module exposes ``solve(problem, *, warm_start=None, **settings) -> Solution``
(see :mod:`cbfqp.solvers.solution`). A backend whose library does not import is left out of
:data:`SOLVERS`. ``cvxpy`` is the independent reference formulation (slow; for checks).

Speed, accuracy and failures of every backend on recorded QPs: ``python -m cbfqp.bench
solvers`` (figures in docs/design.md). Filter chain (``FilterConfig``): daqp, then piqp (a
different algorithm family), then clarabel.

The tolerances that decide each backend's accuracy are set explicitly in its module's
``DEFAULTS`` (quadprog has none), and ``found`` is True only for a status that means a solution
(daqp: exit flag 1; piqp / clarabel / highs / scs / proxqp / osqp: their "solved" status).
:data:`PRIMAL_TOL` (1e-6 m, absolute) is the largest primal residual
``max(G x - h, lb - x, x - ub, 0)`` of an acceptable solution, computed by
:func:`~cbfqp.solvers.solution.make_solution` from ``x``, never taken from the backend; test it
with :meth:`Solution.acceptable` (see :mod:`cbfqp.solvers.solution`).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from cbfqp.exceptions import SolverError, SolverFailedError, SolverNotFoundError
from cbfqp.solvers.solution import PRIMAL_TOL, Solution

if TYPE_CHECKING:
    import numpy as np

    from cbfqp.qp import CBFQP

__all__ = [
    "EXACT",
    "PRIMAL_TOL",
    "SOLVERS",
    "Solution",
    "SolverError",
    "SolverFailedError",
    "SolverNotFoundError",
    "available",
    "solve",
]

_BACKENDS = ("daqp", "quadprog", "piqp", "proxqp", "clarabel", "highs", "osqp", "scs", "cvxpy")
#: Backends that solve the QP to round-off (active set) or tight interior-point tolerance.
EXACT = ("daqp", "quadprog", "highs", "clarabel", "piqp", "proxqp", "cvxpy")


def _load(name: str) -> Callable[..., Solution] | None:
    try:
        return importlib.import_module(f"cbfqp.solvers.{name}_backend").solve
    except ImportError:
        return None


SOLVERS: dict[str, Callable[..., Solution]] = {
    name: fn for name in _BACKENDS if (fn := _load(name)) is not None
}


def available() -> list[str]:
    """Installed backends: exact ones by measured speed, then first-order ones, then cvxpy."""
    return list(SOLVERS)


def solve(
    problem: CBFQP, solver: str, *, warm_start: np.ndarray | None = None, **settings: Any
) -> Solution:
    """Solve ``problem`` with backend ``solver``.

    Raises:
        SolverNotFoundError: ``solver`` is unknown or not installed (a ValueError).
        SolverFailedError: the backend raised; the original exception is the ``__cause__``.
        InputError: the problem data are malformed.
    """
    try:
        backend = SOLVERS[solver]
    except KeyError:
        raise SolverNotFoundError(solver, available()) from None
    return backend(problem, warm_start=warm_start, **settings)
