"""Registry of CBF-QP solver backends: ``solve(problem, solver, **settings) -> Solution``.

Every backend module exposes ``solve(problem, *, warm_start=None, **settings) -> Solution``
(see :mod:`cbfqp.solvers.solution`). A backend whose library does not import is left out of
:data:`SOLVERS`. ``cvxpy`` is the independent reference formulation (slow; for checks).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from cbfqp.exceptions import SolverError, SolverFailedError, SolverNotFoundError
from cbfqp.solvers.solution import Solution

if TYPE_CHECKING:
    import numpy as np

    from cbfqp.qp import CBFQP

__all__ = [
    "EXACT",
    "SOLVERS",
    "Solution",
    "SolverError",
    "SolverFailedError",
    "SolverNotFoundError",
    "available",
    "solve",
]

_BACKENDS = ("daqp", "quadprog", "highs", "clarabel", "piqp", "proxqp", "osqp", "scs", "cvxpy")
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
    """Names of the installed backends, fastest exact ones first."""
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
