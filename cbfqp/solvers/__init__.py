"""Registry of CBF-QP solver backends: ``solve(problem, solver, **settings) -> Solution``.

Every backend module exposes ``solve(problem, *, warm_start=None, **settings) -> Solution``
(see :mod:`cbfqp.solvers.solution`). A backend whose library does not import is left out of
:data:`SOLVERS`. ``cvxpy`` is the independent reference formulation (slow; for checks).

Measured on 1,500 QPs recorded from filtered rollouts (``python -m cbfqp.bench solvers``; median
solve time on a shared 2-core machine, max action disagreement with cvxpy, failures):
daqp 49 us / 1.8e-7 / 0, quadprog 58 us / 1.8e-7 / 0, piqp 75 us / 2.5e-7 / 0,
proxqp 229 us / 1.8e-7 / 0, clarabel 693 us / 4.5e-7 / 0, highs 725 us / 1.8e-7 / 0,
osqp 335 us / 1.8e-7 / 18 (found=False, never a wrong answer), scs 852 us / 3.5e-7 / 0.
Suggested filter chain: daqp, then piqp (a different algorithm family, as fast), then clarabel.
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
