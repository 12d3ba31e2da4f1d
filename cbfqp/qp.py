r"""Assembly of one robot's CBF quadratic program (pure: no solver is imported here).

Variables ``x = (v, w, eps)`` (m/s, rad/s, m). With ``W = diag(action_weights)``::

    min   ||W (a - a_nom)||^2 + rho eps + mu eps^2  =  1/2 x^T P x + q^T x + const
    s.t.  h_next(a_lin) + J (a - a_lin) - (1 - alpha) h >= -eps        (one row per considered cell)
          a_min <= a <= a_max,   0 <= eps <= slack_max

i.e. ``P = 2 diag(w_v^2, w_w^2, mu)``, ``q = (-2 w_v^2 v_nom, -2 w_w^2 w_nom, rho)`` and rows
``[-J_v, -J_w, -1] x <= h_next(a_lin) - J a_lin - (1 - alpha) h`` (3 non-zeros a row). This is
the linearisation around ``a_lin`` of the nonlinear condition
``h_next(a) - h >= -alpha h - eps`` (paper eq. 8).

Exact pruning: a row ``g . a - eps <= b`` holds for every ``a`` in the box with ``eps = 0``
iff ``max_box g . a = sum_k max(g_k lo_k, g_k hi_k) <= b``; such rows do not change the
feasible set and are dropped (the solution is identical; see the tests).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import scipy.sparse as sp

from cbfqp.config import FilterConfig
from cbfqp.world_model import BarrierPrediction


@dataclass(frozen=True)
class CBFQP:
    """One robot's QP; variables ``x = (v, w, eps)``."""

    P: sp.csc_matrix  # 3x3, positive definite
    q: np.ndarray  # [3]
    G: sp.csc_matrix  # [M, 3], rows G x <= h (3 non-zeros a row: v, w, eps)
    h: np.ndarray  # [M]
    lb: np.ndarray  # [3] (v_min, w_min, 0)
    ub: np.ndarray  # [3] (v_max, w_max, slack_max)
    cells: np.ndarray  # [M] flat cell index (i * W + j) of each row
    a_lin: np.ndarray  # [2] linearisation point

    @property
    def num_rows(self) -> int:
        return int(self.h.shape[0])

    def objective(self, x: np.ndarray) -> float:
        """``1/2 x^T P x + q^T x`` (without the constant ``||W a_nom||^2``)."""
        x = np.asarray(x, dtype=np.float64)
        return float(0.5 * x @ (self.P @ x) + self.q @ x)

    def constraint_violation(self, x: np.ndarray) -> float:
        """``max(G x - h, lb - x, x - ub, 0)``."""
        x = np.asarray(x, dtype=np.float64)
        worst = max(float(np.max(self.lb - x)), float(np.max(x - self.ub)), 0.0)
        if self.num_rows:
            worst = max(worst, float(np.max(self.G @ x - self.h)))
        return worst


@lru_cache(maxsize=32)
def _constant_parts(config: FilterConfig) -> tuple[sp.csc_matrix, np.ndarray, np.ndarray]:
    """``P``, ``lb``, ``ub`` of a config (shared by every QP of that config; never mutated)."""
    wv, ww = config.action_weights
    P = sp.csc_matrix(np.diag([2.0 * wv * wv, 2.0 * ww * ww, 2.0 * config.slack_quadratic]))
    b = config.bounds
    lb = np.array([b.v_min, b.w_min, 0.0])
    ub = np.array([b.v_max, b.w_max, config.slack_max])
    lb.flags.writeable = ub.flags.writeable = False
    return P, lb, ub


def condition_rows(
    h_next: np.ndarray, jacobian: np.ndarray, h: np.ndarray, a_lin: np.ndarray, alpha: float
) -> tuple[np.ndarray, np.ndarray]:
    """Rows ``g [M, 2]`` and right-hand sides ``b [M]`` of ``g . a - eps <= b``."""
    g = -jacobian
    b = h_next - jacobian @ a_lin - (1.0 - alpha) * h
    return g, b


def prunable(g: np.ndarray, b: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Bool ``[M]``: rows that hold for every action in ``[low, high]`` with ``eps = 0``."""
    worst = np.maximum(g * low, g * high).sum(axis=1)
    return worst <= b


def build_qp(
    prediction: BarrierPrediction,
    robot: int,
    nominal: np.ndarray,
    config: FilterConfig,
    *,
    a_lin: np.ndarray | None = None,
    prune: bool = True,
) -> CBFQP:
    """The QP of robot ``robot`` of a batch ``prediction`` made at ``a_lin`` (default ``nominal``).

    ``nominal`` is the (box-projected) nominal action ``[2]``; ``prediction.jacobian`` must be
    present. Rows come from the considered cells in row-major order.
    """
    if prediction.jacobian is None:
        raise ValueError("build_qp needs prediction.jacobian (predict with jacobian=True)")
    cells = np.flatnonzero(prediction.considered[robot])
    return assemble_qp(
        cells,
        prediction.h_next[robot].ravel()[cells],
        prediction.jacobian[robot].reshape(-1, 2)[cells],
        prediction.h[robot].ravel()[cells],
        nominal,
        config,
        a_lin=a_lin,
        prune=prune,
    )


def assemble_qp(
    cells: np.ndarray,
    h_next: np.ndarray,
    jacobian: np.ndarray,
    h: np.ndarray,
    nominal: np.ndarray,
    config: FilterConfig,
    *,
    a_lin: np.ndarray | None = None,
    prune: bool = True,
) -> CBFQP:
    """The QP from one robot's considered cells ``[M]``: ``h_next [M]`` and ``jacobian [M, 2]``
    at ``a_lin`` (default ``nominal``) and the current ``h [M]`` (what :func:`build_qp` gathers)."""
    nominal = np.asarray(nominal, dtype=np.float64).reshape(2)
    a_lin = nominal if a_lin is None else np.asarray(a_lin, dtype=np.float64).reshape(2)
    g, b = condition_rows(h_next, jacobian, h, a_lin, config.alpha)
    P, lb, ub = _constant_parts(config)
    if prune and cells.size:
        keep = ~prunable(g, b, lb[:2], ub[:2])
        cells, g, b = cells[keep], g[keep], b[keep]
    m = cells.shape[0]
    data = np.concatenate([g[:, 0], g[:, 1], np.full(m, -1.0)])
    indices = np.tile(np.arange(m, dtype=np.int32), 3)
    indptr = np.array([0, m, 2 * m, 3 * m], dtype=np.int32)
    G = sp.csc_matrix((data, indices, indptr), shape=(m, 3))
    wv, ww = config.action_weights
    q = np.array([-2.0 * wv * wv * nominal[0], -2.0 * ww * ww * nominal[1], config.slack_weight])
    return CBFQP(P=P, q=q, G=G, h=b, lb=lb, ub=ub, cells=cells, a_lin=a_lin)
