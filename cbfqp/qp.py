r"""Assembly of one robot's CBF quadratic program (pure: no solver is imported here).

Variables ``x = (v, w, eps)`` (m/s, rad/s, m). With ``W = diag(action_weights)``::

    min   ||W (a - a_nom)||^2 + rho eps + mu eps^2  =  1/2 x^T P x + q^T x + const
    s.t.  h_next(a_lin) + J (a - a_lin) - req(h) >= -eps        (one row per considered cell)
          a_min <= a <= a_max,   0 <= eps <= slack_max

with ``req = required_next`` (:func:`cbfqp.barrier.required_next`: ``(1 - alpha) h`` for
``h >= 0``), i.e. ``P = 2 diag(w_v^2, w_w^2, mu)``, ``q = (-2 w_v^2 v_nom, -2 w_w^2 w_nom, rho)``
and rows ``[-J_v, -J_w, -1] x <= h_next(a_lin) - J a_lin - req(h)`` (3 non-zeros a row; ``h``,
``h_next``, the right-hand sides and ``eps`` in metres, ``J = d h_next / d(v, w)`` in s and
m s/rad). This is the linearisation around ``a_lin`` of the nonlinear condition
``h_next(a) - h >= -alpha h - eps`` (paper eq. 8, for ``h >= 0``).

Exact pruning: a row ``g . a - eps <= b`` holds for every ``a`` in the box with ``eps = 0``
iff ``max_box g . a = sum_k max(g_k lo_k, g_k hi_k) <= b``; such rows do not change the
feasible set and are dropped (the solution is identical; see the tests).

Matrices: ``P`` and ``G`` of a :class:`CBFQP` may be given as scipy sparse matrices or dense
arrays. Reading ``problem.P`` / ``problem.G`` always gives CSC (built on first read and
cached; ``G`` keeps all 3 entries of every row, explicit zeros included, so its pattern is
fixed by ``M``), ``problem.P_dense`` / ``problem.G_dense`` always a dense float64 array (also
cached). The filter (and :func:`assemble_qp`, the same path for one robot) builds them dense,
so a dense backend (daqp) never pays for scipy.sparse and a sparse one converts once.

One assembly path: :func:`linearise` builds and prunes the rows of a whole batch,
:func:`objective_vector` gives ``q``, :func:`make_qp` one robot's :class:`CBFQP`; the filter
calls these, and :func:`assemble_qp` / :func:`build_qp` compose them for one robot.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np
import scipy.sparse as sp

from cbfqp import kernels
from cbfqp.config import FilterConfig
from cbfqp.records import frozen_record
from cbfqp.world_model import BarrierPrediction


class _Matrix:
    """Data descriptor of a :class:`CBFQP` matrix field: stores what it is given (sparse or
    dense), reads as CSC; :meth:`dense` gives a writable, C-contiguous float64 array. Both are
    built once, cached on the instance (a CBFQP is immutable)."""

    def __init__(self, name: str, *, full_pattern: bool) -> None:
        self.raw, self.csc, self.array = f"_{name}", f"_{name}_csc", f"_{name}_dense"
        self.full_pattern = full_pattern  # CSC of a dense input stores every entry

    def __set__(self, obj: Any, value: Any) -> None:
        obj.__dict__[self.raw] = value

    def __get__(self, obj: Any, owner: type | None = None) -> Any:
        if obj is None:
            return self
        cached = obj.__dict__.get(self.csc)
        if cached is None:
            raw = obj.__dict__[self.raw]
            if sp.issparse(raw) or not self.full_pattern:
                cached = sp.csc_matrix(raw, dtype=np.float64)
            else:
                cached = _full_csc(np.asarray(raw, dtype=np.float64))
            obj.__dict__[self.csc] = cached
        return cached

    def dense(self, obj: Any) -> np.ndarray:
        cached = obj.__dict__.get(self.array)
        if cached is None:
            raw = obj.__dict__[self.raw]
            if sp.issparse(raw):
                cached = raw.toarray().astype(np.float64, copy=False)
            else:
                cached = np.ascontiguousarray(raw, dtype=np.float64)
            if not cached.flags.writeable:  # backends (Cython memoryviews) refuse read-only
                cached = cached.copy()
            obj.__dict__[self.array] = cached
        return cached


def _full_csc(dense: np.ndarray) -> sp.csc_matrix:
    """CSC of a dense ``[M, n]`` array storing all ``M n`` entries (explicit zeros kept)."""
    m, n = dense.shape
    indices = np.tile(np.arange(m, dtype=np.int32), n)
    indptr = np.arange(n + 1, dtype=np.int32) * m
    return sp.csc_matrix((dense.T.ravel(), indices, indptr), shape=(m, n))


@dataclass(frozen=True)
class CBFQP:
    """One robot's QP; variables ``x = (v, w, eps)`` (module docstring for the matrices)."""

    P: sp.csc_matrix  # 3x3, positive definite
    q: np.ndarray  # [3] float64
    G: sp.csc_matrix  # [M, 3], rows G x <= h (3 non-zeros a row: v, w, eps)
    h: np.ndarray  # [M] float64 right-hand sides (m)
    lb: np.ndarray  # [3] (v_min m/s, w_min rad/s, 0 m)
    ub: np.ndarray  # [3] (v_max m/s, w_max rad/s, slack_max m)
    cells: np.ndarray  # [M] int, flat cell index (i * W + j) of each row
    a_lin: np.ndarray  # [2] linearisation point (v m/s, w rad/s)

    @property
    def num_rows(self) -> int:
        """``M``, the number of rows of ``G x <= h``."""
        return int(self.h.shape[0])

    @property
    def P_dense(self) -> np.ndarray:
        """``P`` as a dense float64 ``[3, 3]`` array (cached)."""
        return _P.dense(self)

    @property
    def G_dense(self) -> np.ndarray:
        """``G`` as a dense, C-contiguous float64 ``[M, 3]`` array (cached)."""
        return _G.dense(self)

    def objective(self, x: np.ndarray) -> float:
        """``1/2 x^T P x + q^T x`` (without the constant ``||W a_nom||^2``)."""
        x = np.asarray(x, dtype=np.float64)
        return float(0.5 * x @ (self.P_dense @ x) + self.q @ x)

    def constraint_violation(self, x: np.ndarray) -> float:
        """``max(G x - h, lb - x, x - ub, 0)`` (m for the rows; m/s, rad/s, m for the bounds)."""
        x = np.asarray(x, dtype=np.float64)
        worst = max(float(np.max(self.lb - x)), float(np.max(x - self.ub)), 0.0)
        if self.num_rows:
            worst = max(worst, float(np.max(self.G_dense @ x - self.h)))
        return worst


# set after @dataclass, so that the descriptors are not taken for field defaults
CBFQP.P = _P = _Matrix("P", full_pattern=False)  # type: ignore[misc]
CBFQP.G = _G = _Matrix("G", full_pattern=True)  # type: ignore[misc]


@lru_cache(maxsize=32)
def constant_parts(config: FilterConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Dense ``P``, ``lb``, ``ub`` of a config (shared by every QP of that config; read-only)."""
    wv, ww = config.objective.action_weights
    P = np.diag([2.0 * wv * wv, 2.0 * ww * ww, 2.0 * config.objective.slack_quadratic])
    b = config.bounds
    lb = np.array([b.v_min, b.w_min, 0.0])
    ub = np.array([b.v_max, b.w_max, config.objective.slack_max])
    P.flags.writeable = lb.flags.writeable = ub.flags.writeable = False
    return P, lb, ub


def objective_vector(nominal: np.ndarray, config: FilterConfig) -> np.ndarray:
    """``q = (-2 w_v^2 v_nom, -2 w_w^2 w_nom, rho)``, float64 ``[3]`` or ``[N, 3]`` for
    ``nominal`` ``(v m/s, w rad/s)`` ``[2]`` or ``[N, 2]``."""
    wv, ww = config.objective.action_weights
    a = np.asarray(nominal, dtype=np.float64)
    batch = a if a.ndim == 2 else a.reshape(-1, 2)
    q = kernels.objective_vectors(
        batch, -2.0 * wv * wv, -2.0 * ww * ww, config.objective.slack_weight
    )
    return q if a.ndim == 2 else q.reshape(*a.shape[:-1], 3)


def make_qp(
    config: FilterConfig,
    q: np.ndarray,
    G: np.ndarray,
    b: np.ndarray,
    cells: np.ndarray,
    a_lin: np.ndarray,
    *,
    trust: np.ndarray | None = None,
) -> CBFQP:
    """A :class:`CBFQP` of ``config`` from ``q [3]``, dense ``G [M, 3]``, ``b [M]`` (m), the
    flat ``cells [M]`` of the rows and ``a_lin [2]`` (m/s, rad/s) (no checks).

    ``trust [2]`` (m/s, rad/s), when given, also bounds the action to ``|a - a_lin| <= trust``
    (a trust region around the linearisation point, intersected with the action box)."""
    P, lb, ub = constant_parts(config)
    if trust is not None:
        lb, ub = trust_bounds(lb, ub, a_lin, trust)
    return CBFQP(P=P, q=q, G=G, h=b, lb=lb, ub=ub, cells=cells, a_lin=a_lin)


def trust_bounds(
    lb: np.ndarray, ub: np.ndarray, a_lin: np.ndarray, trust: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """New bounds ``lb``, ``ub [3]`` of ``x = (v, w, eps)`` that also keep the action within
    ``trust [2]`` (m/s, rad/s) of ``a_lin [2]``: ``max(lb, a_lin - trust)``, ``min(ub, a_lin +
    trust)`` on ``(v, w)``, the slack's bounds as they are."""
    # on floats: a handful of numpy calls would cost more than the QP
    (v, w), (dv, dw) = a_lin.tolist(), trust.tolist()
    (v_lo, w_lo, s_lo), (v_hi, w_hi, s_hi) = lb.tolist(), ub.tolist()
    return (np.array([max(v_lo, v - dv), max(w_lo, w - dw), s_lo]),
            np.array([min(v_hi, v + dv), min(w_hi, w + dw), s_hi]))  # fmt: skip


@dataclass(frozen=True)
class LinearisedRows:
    """The rows ``G x <= b`` of a batch of robots, sorted by robot, after exact pruning."""

    robot: np.ndarray  # [M] int, robot index of each row
    cell: np.ndarray  # [M] int, flat cell index (i * W + j) of each row
    G: np.ndarray  # [M, 3] float64, dense, C-contiguous: (g_v, g_w, -1) per row (s, m s/rad, -)
    b: np.ndarray  # [M] right-hand side (m)

    def robot_starts(self, n: int) -> list[int]:
        """``[n + 1]`` offsets: the rows of robot ``k`` are ``starts[k]:starts[k + 1]``."""
        if n == 1:
            return [0, self.robot.shape[0]]
        return np.searchsorted(self.robot, np.arange(n + 1)).tolist()


def linearise(
    robot: np.ndarray,
    cell: np.ndarray,
    h: np.ndarray,
    h_next: np.ndarray,
    jacobian: np.ndarray,
    a_lin: np.ndarray,
    config: FilterConfig,
    *,
    by_robot: bool = False,
) -> LinearisedRows:
    """The QP rows of the cells ``[M]`` (sorted by ``robot``) of a batch, linearised at ``a_lin``.

    ``robot``, ``cell [M]`` are int robot and flat cell indices; ``h [M]`` (m) is the current
    barrier of each cell, ``h_next [M]`` (m) and ``jacobian [M, 2]`` (s, m s/rad) the prediction
    at ``a_lin`` (m/s, rad/s): one action ``[2]``, one per row ``[M, 2]`` or, with
    ``by_robot``, one per robot ``[N, 2]``. The bound on ``h_next`` is
    :func:`cbfqp.barrier.required_next`; with ``config.solve.prune`` the rows that hold for every
    action in the box (exact pruning, module docstring) are dropped; one compiled pass
    (:func:`cbfqp.kernels.linear_rows`). The filter builds every round's rows of all its robots
    with this call; :func:`assemble_qp` is the same for one robot."""
    a = np.asarray(a_lin, dtype=np.float64).reshape(-1, 2)
    b = config.bounds
    index, G, rhs = kernels.linear_rows(
        np.ascontiguousarray(robot, dtype=np.int64), np.ascontiguousarray(cell, dtype=np.int64),
        np.asarray(h, dtype=np.float64), np.asarray(h_next, dtype=np.float64),
        np.asarray(jacobian, dtype=np.float64), a, by_robot, config.condition.alpha,
        config.condition.unsafe_cells == "no_worse", b.low, b.high, config.solve.prune,
    )  # fmt: skip
    return frozen_record(LinearisedRows, {"robot": index[0], "cell": index[1], "G": G, "b": rhs})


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

    ``nominal`` is the (box-projected) nominal action ``[2]`` (m/s, rad/s);
    ``prediction.jacobian`` must be present (``ValueError`` otherwise). Rows come from the
    considered cells in row-major order. ``prune`` (default True) overrides ``config.solve.prune``.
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
    """The QP from one robot's considered cells ``[M]``: ``h_next [M]`` (m) and ``jacobian
    [M, 2]`` (s, m s/rad) at ``a_lin`` (default ``nominal``, ``[2]`` m/s and rad/s) and the
    current ``h [M]`` (m) (what :func:`build_qp` gathers).

    The filter's own path for one robot: :func:`linearise`, :func:`objective_vector`,
    :func:`make_qp`; ``prune`` overrides ``config.solve.prune``."""
    nominal = np.asarray(nominal, dtype=np.float64).reshape(2)
    a_lin = nominal if a_lin is None else np.asarray(a_lin, dtype=np.float64).reshape(2)
    if prune != config.solve.prune:
        config = config.override(prune=prune)
    robot = np.zeros(cells.size, dtype=np.intp)
    rows = linearise(robot, cells, h, h_next, jacobian, a_lin, config)
    return make_qp(config, objective_vector(nominal, config), rows.G, rows.b, rows.cell, a_lin)
