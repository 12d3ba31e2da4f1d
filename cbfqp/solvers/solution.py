"""The backend-independent :class:`Solution` and the helpers every backend shares.

A CBF QP (:class:`cbfqp.qp.CBFQP`, one robot, variables ``x = (v, w, eps)``) is

.. math::

    \\min_x \\tfrac12 x^T P x + q^T x
    \\quad \\text{s.t.} \\quad G x \\le h, \\quad lb \\le x \\le ub,

the qpsolvers convention (note the factor 1/2: ``P = diag(2, 2, 2 mu)`` and
``q = (-2 a_nom, rho)`` encode ``||a - a_nom||^2 + rho eps + mu eps^2`` up to a constant).

Residuals are computed here, uniformly from the returned ``x`` and duals, never taken from a
backend's own report, so that they compare across backends:

* ``primal_residual = max(max(G x - h), max(lb - x), max(x - ub), 0)`` (units of the rows: m);
* ``dual_residual = ||P x + q + G^T z + z_box||_inf`` (stationarity of the Lagrangian
  ``L = f(x) + z^T (G x - h) + z_box^T x`` with the qpsolvers box-dual sign: ``z_box > 0`` where
  an upper bound is active, ``< 0`` where a lower bound is);
* ``objective = 0.5 x^T P x + q^T x``.

A solve that finds no solution gives ``found=False``, ``x=None`` and NaN figures.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
import scipy.sparse as sp

from cbfqp.exceptions import InputError

if TYPE_CHECKING:
    from cbfqp.qp import CBFQP

__all__ = ["ProblemArrays", "Solution", "make_solution", "problem_arrays"]


@dataclass(frozen=True)
class Solution:
    """Result of one CBF-QP solve by one backend (see the module docstring for the figures)."""

    solver: str
    x: np.ndarray | None  # [3] (v, w, eps), or None when not found
    found: bool
    status: str  # the solver's own status word where it has one
    duals_G: np.ndarray | None  # [M] >= 0, multipliers of G x <= h
    duals_box: np.ndarray | None  # [3] (positive: upper active, negative: lower active)
    objective: float
    primal_residual: float  # max(G x - h, lb - x, x - ub, 0)
    dual_residual: float  # ||P x + q + G^T z + z_box||_inf
    iterations: int  # -1 where the backend does not report it
    solve_time_s: float  # wall time of the whole backend call, conversions included

    @property
    def action(self) -> np.ndarray | None:
        """The action ``(v, w)`` part of ``x`` (m/s, rad/s), or None."""
        return None if self.x is None else self.x[:2]

    @property
    def slack(self) -> float:
        """The slack ``eps`` (m), NaN when not found."""
        return float("nan") if self.x is None else float(self.x[2])


class ProblemArrays(NamedTuple):
    """Validated problem data: ``P`` and ``G`` as CSC matrices, vectors as float64 arrays."""

    P: sp.csc_matrix
    q: np.ndarray
    G: sp.csc_matrix
    h: np.ndarray
    lb: np.ndarray
    ub: np.ndarray


def problem_arrays(problem: CBFQP) -> ProblemArrays:
    """Check shapes and values of a CBF QP; raise :class:`InputError` on anything malformed."""
    try:
        P = sp.csc_matrix(problem.P, dtype=np.float64)
        G = sp.csc_matrix(problem.G, dtype=np.float64)
        q = np.asarray(problem.q, dtype=np.float64).reshape(-1)
        h = np.asarray(problem.h, dtype=np.float64).reshape(-1)
        lb = np.asarray(problem.lb, dtype=np.float64).reshape(-1)
        ub = np.asarray(problem.ub, dtype=np.float64).reshape(-1)
    except (AttributeError, TypeError, ValueError) as exc:
        raise InputError(f"not a CBF QP: {exc}") from exc
    n = q.shape[0]
    if P.shape != (n, n) or lb.shape != (n,) or ub.shape != (n,):
        raise InputError(f"inconsistent shapes: P {P.shape}, q {q.shape}, lb {lb.shape}")
    if G.shape[1] != n or G.shape[0] != h.shape[0]:
        raise InputError(f"inconsistent shapes: G {G.shape}, h {h.shape}, n = {n}")
    if not (np.all(np.isfinite(P.data)) and np.all(np.isfinite(q))):
        raise InputError("P and q must be finite")
    if not (np.all(np.isfinite(G.data)) and np.all(np.isfinite(h))):
        raise InputError("G and h must be finite")
    if np.any(np.isnan(lb)) or np.any(np.isnan(ub)) or np.any(lb > ub):
        raise InputError(f"invalid bounds lb={lb}, ub={ub}")
    return ProblemArrays(P, q, G, h, lb, ub)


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

    An ``x`` that is None, of the wrong shape or not finite yields ``found=False``.
    """
    n, m = arrays.q.shape[0], arrays.h.shape[0]
    if x is not None:
        x = np.asarray(x, dtype=np.float64).reshape(-1)
        if x.shape != (n,) or not np.all(np.isfinite(x)):
            x, status = None, f"invalid_output ({status})"
    if x is None:
        nan = float("nan")
        return Solution(solver, None, False, status, None, None, nan, nan, nan, iterations,
                        solve_time_s)  # fmt: skip
    z = None if duals_G is None else np.asarray(duals_G, dtype=np.float64).reshape(m)
    zb = None if duals_box is None else np.asarray(duals_box, dtype=np.float64).reshape(n)
    violation = [0.0, float(np.max(arrays.lb - x)), float(np.max(x - arrays.ub))]
    if m:
        violation.append(float(np.max(arrays.G @ x - arrays.h)))
    if z is not None and zb is not None:
        stationarity = arrays.P @ x + arrays.q + arrays.G.T @ z + zb
        dual_residual = float(np.max(np.abs(stationarity)))
    else:
        dual_residual = float("nan")
    objective = float(0.5 * x @ (arrays.P @ x) + arrays.q @ x)
    return Solution(
        solver=solver,
        x=x,
        found=True,
        status=status,
        duals_G=z,
        duals_box=zb,
        objective=objective,
        primal_residual=max(violation),
        dual_residual=dual_residual,
        iterations=int(iterations),
        solve_time_s=float(solve_time_s),
    )
