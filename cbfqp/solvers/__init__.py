"""Registry of CBF-QP solver backends: ``solve(problem, solver, **settings) -> Solution``.

Every backend module exposes ``solve(problem, *, warm_start=None, **settings) -> Solution``
(see :mod:`cbfqp.solvers.solution`). A backend whose library does not import is left out of
:data:`SOLVERS`. A dense backend that only reads its inputs also exposes ``solve_arrays(arrays,
...)`` on :class:`ProblemArrays` (:data:`ARRAY_SOLVERS`, :func:`solve_arrays`): the filter
builds those arrays itself and checks them with :func:`checked_arrays`, which skips the
:class:`~cbfqp.qp.CBFQP` and the copies that cost more than DAQP's own solve. ``cvxpy`` is the
independent reference formulation (slow; for checks). When the chain starts with DAQP, the
filter solves the QPs of all robots of a round in one compiled call instead
(:mod:`cbfqp.solvers.daqp_batch`, the same results).

Speed, accuracy and failures of every backend on recorded QPs: ``cbfqp bench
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
from types import ModuleType
from typing import TYPE_CHECKING, Any

from cbfqp.exceptions import SolverError, SolverFailedError, SolverNotFoundError
from cbfqp.solvers.solution import PRIMAL_TOL, ProblemArrays, Solution, checked_arrays

if TYPE_CHECKING:
    import numpy as np

    from cbfqp.qp import CBFQP

__all__ = [
    "ARRAY_SOLVERS",
    "EXACT",
    "PRIMAL_TOL",
    "SOLVERS",
    "ProblemArrays",
    "Solution",
    "SolverError",
    "SolverFailedError",
    "SolverNotFoundError",
    "available",
    "checked_arrays",
    "solve",
    "solve_arrays",
]

_BACKENDS = ("daqp", "quadprog", "piqp", "proxqp", "clarabel", "highs", "osqp", "scs", "cvxpy")
#: Backends that solve the QP to round-off (active set) or tight interior-point tolerance.
EXACT = ("daqp", "quadprog", "highs", "clarabel", "piqp", "proxqp", "cvxpy")


def _load(name: str) -> ModuleType | None:
    try:
        return importlib.import_module(f"cbfqp.solvers.{name}_backend")
    except ImportError:
        return None


_MODULES = {name: module for name in _BACKENDS if (module := _load(name)) is not None}
SOLVERS: dict[str, Callable[..., Solution]] = {name: m.solve for name, m in _MODULES.items()}
#: Backends that also solve checked :class:`ProblemArrays` as they are (no copy, no
#: :class:`~cbfqp.qp.CBFQP`): their module's ``solve_arrays``, the filter's path.
ARRAY_SOLVERS: dict[str, Callable[..., Solution]] = {
    name: m.solve_arrays for name, m in _MODULES.items() if hasattr(m, "solve_arrays")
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


def solve_arrays(
    arrays: ProblemArrays, solver: str, *, warm_start: np.ndarray | None = None, **settings: Any
) -> Solution:
    """Solve checked ``arrays`` (:func:`checked_arrays`) with backend ``solver`` of
    :data:`ARRAY_SOLVERS`, which only reads them; the same :class:`Solution` as :func:`solve`.

    Raises:
        SolverNotFoundError: ``solver`` is not in :data:`ARRAY_SOLVERS` (a ValueError).
        SolverFailedError: the backend raised; the original exception is the ``__cause__``.
    """
    try:
        backend = ARRAY_SOLVERS[solver]
    except KeyError:
        raise SolverNotFoundError(solver, list(ARRAY_SOLVERS)) from None
    return backend(arrays, warm_start=warm_start, **settings)
