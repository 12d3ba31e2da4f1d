"""The backend-independent :class:`Solution` and the helpers every backend shares.

A CBF QP (:class:`cbfqp.qp.CBFQP`, one robot, variables ``x = (v, w, eps)``) is

.. math::

    \\min_x \\tfrac12 x^T P x + q^T x
    \\quad \\text{s.t.} \\quad G x \\le h, \\quad lb \\le x \\le ub,

the qpsolvers convention (note the factor 1/2: ``P = 2 diag(w_v^2, w_w^2, mu)`` and
``q = (-2 w_v^2 v_nom, -2 w_w^2 w_nom, rho)`` encode ``||W (a - a_nom)||^2 + rho eps + mu eps^2``
up to a constant, ``W = diag(action_weights)``; :mod:`cbfqp.qp`). Units: ``v`` m/s, ``w``
rad/s, ``eps`` m (>= 0); the rows ``G x <= h`` in metres of barrier; the objective
dimensionless.

Residuals are computed here, uniformly from the returned ``x`` and duals, never taken from a
backend's own report, so that they compare across backends:

* ``primal_residual = max(max(G x - h), max(lb - x), max(x - ub), 0)`` (units of the rows: m);
* ``dual_residual = ||P x + q + G^T z + z_box||_inf`` (stationarity of the Lagrangian
  ``L = f(x) + z^T (G x - h) + z_box^T x`` with the qpsolvers box-dual sign: ``z_box > 0`` where
  an upper bound is active, ``< 0`` where a lower bound is);
* ``objective = 0.5 x^T P x + q^T x``.

A solve that finds no solution gives ``found=False``, ``x=None`` and NaN figures.

Acceptance: ``found`` only says the backend returned a finite ``x`` with a status that means
a solution. :meth:`Solution.acceptable` also requires ``primal_residual <= PRIMAL_TOL``
(1e-6, absolute, in the rows' units: metres of barrier for ``G x <= h``, m/s, rad/s and m for
the bounds). The rows are O(1) m and the backends solve to far tighter residuals than that
(``cbfqp bench solvers`` reports each one's worst violation), so 1e-6 m only rejects
a solve that really violates a constraint (e.g. DAQP at its default ``primal_tol`` 1e-6); it
is absolute, not relative to ``1 + |h|``, because
``h`` is already in metres of the same scale for every row and a relative test would loosen it
at the slack cap (``eps <= 1e3``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from cbfqp import kernels
from cbfqp.exceptions import InputError
from cbfqp.records import frozen_record

if TYPE_CHECKING:
    from cbfqp.qp import CBFQP

__all__ = [
    "PRIMAL_TOL",
    "ProblemArrays",
    "Solution",
    "checked_arrays",
    "make_solution",
    "problem_arrays",
]

#: Largest primal residual (m for the barrier rows; m/s, rad/s, m for the bounds) of an
#: acceptable solution (module docstring).
PRIMAL_TOL = 1e-6


@dataclass(frozen=True)
class Solution:
    """Result of one CBF-QP solve by one backend (see the module docstring for the figures)."""

    solver: str  # backend name
    x: np.ndarray | None  # [3] float64 (v m/s, w rad/s, eps m), or None when not found
    found: bool
    status: str  # the solver's own status word where it has one
    duals_G: np.ndarray | None  # [M] >= 0, multipliers of G x <= h
    duals_box: np.ndarray | None  # [3] (positive: upper active, negative: lower active)
    objective: float  # 0.5 x^T P x + q^T x (dimensionless; NaN when not found)
    primal_residual: float  # max(G x - h, lb - x, x - ub, 0) (>= 0, m; NaN when not found)
    dual_residual: float  # ||P x + q + G^T z + z_box||_inf (NaN without both duals)
    iterations: int  # -1 where the backend does not report it
    solve_time_s: float  # s, wall time of the backend call, its data conversions included

    @property
    def action(self) -> np.ndarray | None:
        """The action ``(v, w)`` part of ``x`` (m/s, rad/s), or None."""
        return None if self.x is None else self.x[:2]

    @property
    def slack(self) -> float:
        """The slack ``eps`` (m), NaN when not found."""
        return float("nan") if self.x is None else float(self.x[2])

    def acceptable(self, tol: float = PRIMAL_TOL) -> bool:
        """Found, and ``primal_residual <= tol`` (m; see the module docstring)."""
        return self.found and self.primal_residual <= tol


class ProblemArrays(NamedTuple):
    """Validated problem data, dense float64: ``P [n, n]``, ``G [M, n]`` (C-contiguous) and
    the vectors. Sparse backends take the CSC views ``problem.P`` / ``problem.G`` instead."""

    P: np.ndarray
    q: np.ndarray
    G: np.ndarray
    h: np.ndarray
    lb: np.ndarray
    ub: np.ndarray


_NO_DUALS = np.zeros(0)  # what make_solution passes for unknown duals


def _vector(value: object) -> np.ndarray:
    """A private, writable float64 copy of ``value`` as a flat vector."""
    if type(value) is np.ndarray and value.dtype == np.float64 and value.ndim == 1:
        return value.copy()
    return np.array(value, dtype=np.float64).reshape(-1)


def problem_arrays(problem: CBFQP) -> ProblemArrays:
    """Check shapes and values of a CBF QP; raise :class:`InputError` on anything malformed.

    Returns writable float64 :class:`ProblemArrays`: ``P [n, n]``, ``G [M, n]`` (the problem's
    cached dense matrices) and private copies of ``q [n]``, ``h [M]`` (m), ``lb``, ``ub [n]``
    (``n = 3`` for a CBF QP)."""
    try:
        P = problem.P_dense
        G = problem.G_dense
        # copies: writable (backends refuse read-only buffers) and private to the solve
        q, h, lb, ub = (_vector(problem.q), _vector(problem.h), _vector(problem.lb),
                        _vector(problem.ub))  # fmt: skip
    except (AttributeError, TypeError, ValueError) as exc:
        raise InputError(f"not a CBF QP: {exc}") from exc
    return checked_arrays(ProblemArrays(P, q, G, h, lb, ub))


def checked_arrays(arrays: ProblemArrays) -> ProblemArrays:
    """``arrays`` (float64 ndarrays) if their shapes agree, ``P``, ``q``, ``G``, ``h`` are finite
    and ``lb <= ub``; :class:`InputError` naming the problem otherwise."""
    P, q, G, h, lb, ub = arrays
    n = q.shape[0]
    if P.shape != (n, n) or lb.shape != (n,) or ub.shape != (n,):
        raise InputError(f"inconsistent shapes: P {P.shape}, q {q.shape}, lb {lb.shape}")
    if G.ndim != 2 or G.shape[1] != n or G.shape[0] != h.shape[0]:
        raise InputError(f"inconsistent shapes: G {G.shape}, h {h.shape}, n = {n}")
    error = kernels.qp_data_error(P, q, G, h, lb, ub)
    if error == 1:
        raise InputError("P and q must be finite")
    if error == 2:
        raise InputError("G and h must be finite")
    if error == 3:  # lb > ub, or NaN
        raise InputError(f"invalid bounds lb={lb}, ub={ub}")
    return arrays


def make_solution(
    solver: str,
    arrays: ProblemArrays,
    x: np.ndarray | None,
    *,
    status: str,
    duals_G: np.ndarray | None,
    duals_box: np.ndarray | None,
    iterations: int,
    solve_time_s: float,
) -> Solution:
    """Build a :class:`Solution`, computing objective and residuals from ``x`` and the duals.

    An ``x`` that is None, of the wrong shape or not finite yields ``found=False``. ``x [n]``,
    ``duals_G [M]`` and ``duals_box [n]`` (sign as in the module docstring) follow ``arrays``;
    ``solve_time_s`` in seconds.
    """
    n, m = arrays.q.shape[0], arrays.h.shape[0]
    if x is not None:
        x = np.asarray(x, dtype=np.float64).reshape(-1)
        if x.shape != (n,) or not math.isfinite(sum(x.tolist())):
            x, status = None, f"invalid_output ({status})"
    if x is None:
        nan = float("nan")
        return Solution(solver, None, False, status, None, None, nan, nan, nan, iterations,
                        solve_time_s)  # fmt: skip
    z = None if duals_G is None else np.asarray(duals_G, dtype=np.float64).reshape(m)
    zb = None if duals_box is None else np.asarray(duals_box, dtype=np.float64).reshape(n)
    unknown = _NO_DUALS if z is None or zb is None else None
    objective, violation, dual_residual = kernels.qp_residuals(
        arrays.P, arrays.q, arrays.G, arrays.h, arrays.lb, arrays.ub, x,
        z if unknown is None else unknown, zb if unknown is None else unknown,
    )  # fmt: skip
    return frozen_record(Solution, {
        "solver": solver, "x": x, "found": True, "status": status, "duals_G": z, "duals_box": zb,
        "objective": objective, "primal_residual": violation, "dual_residual": dual_residual,
        "iterations": int(iterations), "solve_time_s": float(solve_time_s),
    })  # fmt: skip
