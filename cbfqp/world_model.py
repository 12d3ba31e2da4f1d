r"""World-model interface and the analytic quasi-static model (paper IV-C).

A world model predicts the barrier after one control period ``dt`` under an action, already
brought back onto the *current* grid by the inverse affine transform ``T^-1`` (paper eq. 7),
so that ``h_next_ij - h_ij`` compares the same obstacle cell. The filter only ever calls
``prepare`` once per observation (action-independent work, e.g. one network pass) and
``predict`` for one or a few actions. Any object with these two methods plugs in (a torch
model computing ``jacobian`` by forward-mode autograd included).

Quasi-static model: obstacles (the occupied cells of the LAST costmap frame) stay fixed in
the world; the robot moves along the exact unicycle arc under ``a = (v, w)`` for ``dt``::

    phi = w dt,   p = (v sin(phi) / w, v (1 - cos(phi)) / w)
                    = v dt (sin(phi) / phi, (1 - cos(phi)) / phi)

(Taylor series near ``phi = 0``), turns by ``phi`` and its next velocity is ``a``. An
obstacle point ``d_ij`` is then at ``d' = R(-phi) (d_ij - p)`` in the new robot frame, and::

    f_ij(a) = |d'| - v t_h d'_x / |d'| - r_min,     h_next_ij = min(f_ij, r_max)

(with ``max(d'_x / |d'|, 0)`` in the velocity term under the default ``velocity_term =
"closing"``). ``R(phi)`` is the counter-clockwise rotation by ``phi``: a positive ``w`` turns
the robot left (``phi > 0``; ``p_y > 0`` when also ``v > 0``). Units: metres, seconds, radians.
Because the cell is tracked through ``T^-1``, ``h_next`` lives on the current grid.
``jacobian`` is the analytic derivative of the smooth ``f`` (not of the cap): the condition
``min(f, r_max) >= required_next(h)`` holds iff ``f >= required_next(h)``, because
``required_next(h) <= max(h, 0) <= r_max``, so the cap can be dropped inside the condition
exactly. A cell where ``f > r_max`` reports ``h_next = r_max <= f``, so a row linearised there
is conservative. The degenerate point ``d' ~ 0`` (robot centre on the obstacle point) is
handled with a floored norm: finite values, ``f ~ -r_min``, never NaN.

Everything is computed on occupied cells only (flat index lists over the whole batch); the
dense ``[N, H, W]`` arrays of :class:`BarrierPrediction` are filled from them.

Optional capabilities, each declared by a protocol that the filter checks with ``isinstance``:
:class:`CellWorldModel` (``predict_cells``, the considered cells only: the filter's fast path),
:class:`AnalyticJacobianModel` (class attribute ``analytic_jacobian``) and
:class:`FinitePredictionsModel` (class attribute ``finite_predictions``). A model without one
of them gets the plain path: ``predict`` and its considered cells extracted, the Jacobian asked
for only when a QP needs it, and every prediction checked for NaN and inf.
:class:`QuasiStaticModel` declares all three; the deep models of ``models.world`` the first two.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from types import ModuleType
from typing import Any, Protocol, runtime_checkable

import numpy as np

from cbfqp import kernels
from cbfqp.actions import DT
from cbfqp.barrier import CostmapBarrier, required_next
from cbfqp.config import FilterConfig
from cbfqp.records import DeferredCall, frozen_record, lazy_fields

_TAYLOR_PHI = 1e-2  # below this |w dt| the arc uses its Taylor series
_RHO_FLOOR = 1e-9  # m, floor of |d'| in the degenerate cell


@dataclass(frozen=True)
class BarrierPrediction:
    """Barrier now and after ``dt`` under one action per robot (metres, on the current grid).

    ``h``, ``h_next`` and ``jacobian`` are float (float64 from :class:`QuasiStaticModel`);
    ``h >= 0`` is safe.
    """

    h: np.ndarray  # [N, H, W] current barrier (capped at r_max), metres
    h_next: np.ndarray  # [N, H, W] m, predicted barrier after dt, current grid (T^-1 applied)
    # [N, H, W, 2] d h_next / d(v, w): m per (m/s) = s, m per (rad/s) = m s/rad; None when not
    # asked for (a model may return None when asked: the filter then uses central differences)
    jacobian: np.ndarray | None
    considered: np.ndarray  # [N, H, W] bool: cells whose CBF condition enters the problem


@dataclass(frozen=True)
class CellPrediction:
    """A :class:`BarrierPrediction` restricted to its considered cells (flat lists): what the
    filter actually uses. Same units and meaning per cell. :func:`cells_from_dense` sorts them
    by robot then cell; :meth:`QuasiStaticModel.predict_cells` gives per robot its considered
    cells, then its distance-floor rows (a cell may then appear twice); the filter sorts any
    other order by robot."""

    robot: np.ndarray  # [C] int, robot index
    cell: np.ndarray  # [C] int, flat cell index i * W + j
    h: np.ndarray  # [C] current barrier, m
    h_next: np.ndarray  # [C] predicted barrier, m
    jacobian: np.ndarray | None  # [C, 2] d h_next / d(v, w) (s, m s/rad), None when not asked


def cells_from_dense(prediction: BarrierPrediction) -> CellPrediction:
    """The considered cells of a dense prediction, in flat (robot, row-major cell) order."""
    flat = np.flatnonzero(prediction.considered)
    robot, cell = np.divmod(flat, prediction.h.shape[1] * prediction.h.shape[2])
    jac = None if prediction.jacobian is None else prediction.jacobian.reshape(-1, 2)[flat]
    return CellPrediction(
        robot, cell, prediction.h.ravel()[flat], prediction.h_next.ravel()[flat], jac
    )


@runtime_checkable
class WorldModel(Protocol):
    """What the filter needs from a world transition model."""

    def prepare(self, costmap: np.ndarray, velocity: np.ndarray, barrier: CostmapBarrier) -> Any:
        """Action-independent work for a batch (costmap [N,K,H,W], velocity [N,2]).

        ``costmap``: numeric occupancy, frames oldest first (``docs/conventions.md``);
        ``velocity``: float64 measured ``(v m/s, w rad/s)``, clipped into the action box by the
        filter; ``barrier``: the filter's :class:`CostmapBarrier`. E.g. one network pass."""
        ...

    def predict(
        self, prepared: Any, action: np.ndarray, *, jacobian: bool = True
    ) -> BarrierPrediction:
        """Barrier prediction for action [N, 2] (float64, ``v`` m/s, ``w`` rad/s); with
        ``jacobian=False`` the result's ``jacobian`` may be None."""
        ...


@runtime_checkable
class CellWorldModel(WorldModel, Protocol):
    """A :class:`WorldModel` that also predicts its considered cells alone (the filter's fast
    path: no dense ``[N, H, W]`` array per prediction)."""

    def predict_cells(
        self, prepared: Any, action: np.ndarray, *, jacobian: bool = True
    ) -> CellPrediction:
        """``predict(prepared, action, jacobian=jacobian)`` on its considered cells (the
        cells of :func:`cells_from_dense`, robots in any order), followed by the distance-floor
        rows the model evaluates (:func:`floor_cells`: ``h`` and ``h_next`` of ``min(r - r_min,
        r_max)``, m). The filter adds no floor rows to these cells; a model without this method
        gets them from a second ``prepare`` with ``t_h = 0``."""
        ...


@runtime_checkable
class AnalyticJacobianModel(Protocol):
    """A model that declares, as a class attribute, how its Jacobian costs."""

    #: True: the Jacobian costs little next to the values, so the filter asks for it with the
    #: first prediction (one call) rather than in a second call when a robot needs a QP.
    analytic_jacobian: bool


@runtime_checkable
class FinitePredictionsModel(Protocol):
    """A model that declares, as a class attribute, whether its predictions are finite."""

    #: True: every prediction for finite inputs with the action in the box is finite, so the
    #: filter skips its NaN / inf checks of the predictions (``cbfqp.safety_filter``).
    finite_predictions: bool


def _arc_scalar(v: float, w: float, dt: float) -> tuple[float, ...]:
    """:func:`unicycle_arc` for one robot on floats: the same formula and small-angle switch,
    compiled (:func:`cbfqp.kernels.arc`), tested to agree to round-off."""
    return kernels.arc(float(v), float(w), float(dt), _TAYLOR_PHI)


def unicycle_arc(v: Any, w: Any, dt: Any, xp: ModuleType = np) -> tuple[Any, ...]:
    """Exact unicycle displacement over ``dt`` and its derivatives, stable at ``w -> 0``.

    Returns ``(px, py, phi, dpx_dv, dpy_dv, dpx_dw, dpy_dw)`` (metres, radians; derivatives in
    m per (m/s) and m per (rad/s)) for arrays ``v`` (m/s), ``w`` (rad/s) and ``dt`` (s; a
    float, or an array, e.g. of several horizons) that broadcast together: the
    robot starts at the origin heading along +x (its own frame), drives at ``v`` and turns at
    ``w`` (counter-clockwise positive) for ``dt`` seconds, ending at ``(px, py)`` with heading
    ``phi = w dt``. With ``A = sin(phi) / phi`` and ``B = (1 - cos(phi)) / phi``: ``p = v dt
    (A, B)``, ``A' = (cos(phi) - A) / phi``, ``B' = A - B / phi``; for ``|phi| < 1e-2`` their
    Taylor series are used (truncation error below 3e-16).

    ``xp`` is the array module: numpy (float64) or torch (tensors in their dtype, differentiable
    in both autograd modes; ``models.world.geometry`` uses it for the deep model). The one
    formula of the arc in the project; :func:`_arc_scalar` is its compiled float twin.
    """
    if xp is np:
        v, w = np.asarray(v, dtype=np.float64), np.asarray(w, dtype=np.float64)
    phi = w * dt
    s, c = xp.sin(phi), xp.cos(phi)
    small = xp.abs(phi) < _TAYLOR_PHI
    p = xp.where(small, xp.ones_like(phi), phi)
    q = phi * phi
    a = xp.where(small, 1.0 - q / 6.0 * (1.0 - q / 20.0), s / p)
    b = xp.where(small, 0.5 * phi * (1.0 - q / 12.0 * (1.0 - q / 30.0)), (1.0 - c) / p)
    da = xp.where(small, -phi / 3.0 * (1.0 - q / 10.0 * (1.0 - q / 28.0)), (c - a) / p)
    db = xp.where(small, 0.5 * (1.0 - q / 4.0 * (1.0 - q / 18.0)), a - b / p)
    vdt = v * dt
    return vdt * a, vdt * b, phi, dt * a, dt * b, vdt * dt * da, vdt * dt * db


@dataclass(frozen=True)
class QuasiStaticPrepared:
    """Occupied cells of the last frame of a batch as flat lists (:class:`QuasiStaticModel`)."""

    n: int  # number of robots
    robot: np.ndarray  # [P] int, robot index of each occupied cell
    cell: np.ndarray  # [P] int, flat cell index i * W + j
    x: np.ndarray  # [P] robot-frame cell centre, m (forward)
    y: np.ndarray  # [P] m (left)
    # [N, H, W] float64 current barrier (dense), m; given as an array, or as a Deferred that
    # builds it on first read (cbfqp.records.LazyField)
    h: np.ndarray
    considered: np.ndarray  # [N, H, W] bool (given like h)
    t_h: float  # s, barrier parameters of the config used by `prepare`
    r_min: float  # m
    r_max: float  # m
    selected: np.ndarray | None = None  # [C] positions in the lists above of considered cells
    closing_only: bool = True  # velocity term on the closing part of the bearing only
    floor: FloorCells | None = None  # the distance-floor rows (None: no floor)

    @cached_property
    def rows(self) -> ConditionRows:
        """The rows :meth:`QuasiStaticModel.predict_cells` evaluates, built on first use: per
        robot, its considered cells, then its distance-floor cells (in cell order each;
        action-independent, read-only)."""
        sel = self.selected
        if sel is None:
            hw = self.h.shape[1] * self.h.shape[2]
            sel = np.flatnonzero(self.considered.ravel()[self.robot * hw + self.cell])
        robot, cell, x, y = self.robot[sel], self.cell[sel], self.x[sel], self.y[sel]
        h = self.h.reshape(self.n, -1)[robot, cell]
        weight = np.ones(sel.size)
        fl = self.floor
        if fl is not None and fl.robot.size:
            weight = np.concatenate([np.ones(sel.size), np.zeros(fl.robot.size)])
            robot, cell = np.concatenate([robot, fl.robot]), np.concatenate([cell, fl.cell])
            x, y = np.concatenate([x, fl.x]), np.concatenate([y, fl.y])
            h = np.concatenate([h, fl.h])
            order = np.argsort(robot, kind="stable")
            robot, cell, x, y, h, weight = (a[order] for a in (robot, cell, x, y, h, weight))
        rows = ConditionRows(robot, cell, x, y, h, weight)
        rows.freeze()
        return rows


lazy_fields(QuasiStaticPrepared, ("h", "considered"))


def _dense_h(
    n: int, height: int, width: int, occupied: np.ndarray, h: np.ndarray, r_max: float
) -> np.ndarray:
    """``[N, H, W]``: ``h`` (m) on the ``occupied [3, P]`` cells (robot, cell rows of
    :func:`cbfqp.kernels.prepare_cells`), ``r_max`` elsewhere."""
    dense = np.full((n, height * width), r_max)
    dense[occupied[0], occupied[1]] = h
    return dense.reshape(n, height, width)


def _dense_considered(
    n: int, height: int, width: int, occupied: np.ndarray, selected: np.ndarray
) -> np.ndarray:
    """Bool ``[N, H, W]``: the occupied cells at the positions ``selected``."""
    dense = np.zeros((n, height * width), dtype=bool)
    dense[occupied[0, selected], occupied[1, selected]] = True
    return dense.reshape(n, height, width)


@dataclass(frozen=True)
class ConditionRows:
    """The cells of a :class:`QuasiStaticPrepared` that enter conditions (flat lists, [M])."""

    robot: np.ndarray  # [M] robot index
    cell: np.ndarray  # [M] flat cell index i * W + j
    x: np.ndarray  # [M] robot-frame cell centre, m (forward)
    y: np.ndarray  # [M] m (left)
    h: np.ndarray  # [M] current barrier of the row, m
    weight: np.ndarray  # [M] factor of t_h: 1 barrier row, 0 distance floor

    def freeze(self) -> None:
        """Make the arrays read-only: they are shared by every prediction of a batch."""
        for array in (self.robot, self.cell, self.x, self.y, self.h, self.weight):
            array.setflags(write=False)


@dataclass(frozen=True)
class FloorCells:
    """Occupied cells that get a distance-floor row (see :func:`floor_cells`), flat lists."""

    robot: np.ndarray  # [F] int, robot index
    cell: np.ndarray  # [F] int, flat cell index i * W + j
    x: np.ndarray  # [F] robot-frame cell centre, m (forward)
    y: np.ndarray  # [F] m (left)
    h: np.ndarray  # [F] current distance barrier min(r - r_min, r_max), m


def floor_cells(costmap: np.ndarray, barrier: CostmapBarrier, dt: float) -> FloorCells | None:
    r"""The cells of the distance floor for a batch ``costmap [N, K, H, W]`` (None when off).

    The floor is the barrier without its velocity term, ``h0 = min(r - r_min, r_max)`` (m),
    with the same condition (:func:`cbfqp.barrier.required_next`) as an extra row per cell.
    Eq. 6 trades distance for speed: inside ``r_min + v t_h`` a robot may keep closing in as
    long as it brakes, which is sound for a static obstacle but not when the obstacle is
    another robot doing the same (both close in; docs/design.md, crowd safety). ``h0`` cannot
    be traded, and its condition bounds each robot's own approach to ``alpha h0`` per step, so two
    robots that both hold it close in by at most ``2 alpha h0`` (``alpha <= 0.5`` keeps ``h0 >=
    0``). ``config.condition.distance_floor``: ``"all"`` occupied cells of the last frame,
    ``"moving"`` those not occupied in every earlier frame of the stack (static obstacles keep
    their cells in the ego-motion-compensated stack, so they are left to eq. 6 alone) and every
    cell inside ``r_min``, ``"off"`` none.

    The contact rule: every occupied cell inside ``r_min`` (``h0 < 0``), static or moving, the
    robot's own disc included, gets a floor row. Under ``unsafe_cells = "no_worse"`` its
    condition is ``h0_next >= h0``: the cell's next-step distance may not shrink. Eq. 6 alone
    would let it shrink: a cell beside the robot loses its velocity term as the robot passes
    it, so ``h`` "improves" while the distance falls (a cell 0.21 m away at 45 degrees ended
    0.16 m away under ``a = (1, 0)``). The stop action keeps every distance, so the rule is
    always satisfiable when ``v = 0`` is in the box. Cells whose floor holds for every action
    in the box (``r - v_abs_max dt - r_min >= required``) are left out. Indices and ``x``,
    ``y`` (m) of the returned :class:`FloorCells` are flat lists sorted by robot, then cell.
    """
    c = barrier.config
    if c.condition.distance_floor == "off":
        return None
    n, _, height, width = costmap.shape
    occupied = costmap[:, -1].reshape(n, height * width) > c.barrier.occupancy_threshold
    robot, cell = np.divmod(np.flatnonzero(occupied), height * width)
    x, y, r, _ = barrier.cell_table[cell].T
    h0 = np.minimum(r - c.barrier.r_min, c.barrier.r_max)
    violable = r - c.bounds.v_abs_max * dt - c.barrier.r_min < required_next(h0, c)
    return _floor_rows(costmap, robot, cell, x, y, r, violable, c)


def _floor_rows(
    costmap: np.ndarray,
    robot: np.ndarray,
    cell: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    r: np.ndarray,
    candidate: np.ndarray,
    config: FilterConfig,
) -> FloorCells:
    """:func:`floor_cells` from the occupied cells of the last frame (flat lists ``[P]`` sorted
    by robot then cell; ``x``, ``y``, ``r`` their robot-frame centre and range, m) and
    ``candidate [P]``, the cells whose floor can fail; the ``"moving"`` test is applied here
    (cells inside ``r_min`` pass it)."""
    keep = np.flatnonzero(candidate)
    if (
        config.condition.distance_floor == "moving" and keep.size
    ):  # not occupied in every earlier frame
        n, frames, height, width = costmap.shape
        earlier = costmap.reshape(n, frames, height * width)[robot[keep], :-1, cell[keep]]
        static = (earlier > config.barrier.occupancy_threshold).all(axis=1)
        keep = keep[~static | (r[keep] < config.barrier.r_min)]
    h0 = np.minimum(r[keep] - config.barrier.r_min, config.barrier.r_max)
    return FloorCells(robot[keep], cell[keep], x[keep], y[keep], h0)


class QuasiStaticModel:
    """Analytic world model: static obstacles, exact unicycle ego-motion (module docstring).

    ``considered`` marks the occupied cells whose condition can fail for SOME action in the
    box, by an exact bound: the robot moves at most ``|v| dt`` and the velocity term is at most
    ``|v| t_h``, so ``f >= r - v_abs_max (dt + t_h) - r_min``; a cell with that lower bound
    ``>= required_next(h)`` holds for every admissible action and is left out. A cell inside
    the robot's own disc (``r <= config.barrier.robot_radius``) is an obstacle like any other: with
    the distance floor on it gets the contact rule's row (:func:`floor_cells`), so the robot
    may not move closer to it. Returns from the robot's own body are the sensor's to remove
    (a minimum range, or a footprint mask), not the filter's.
    """

    #: The Jacobian is a few multiplications next to the values (see :mod:`cbfqp.safety_filter`).
    analytic_jacobian = True
    #: Finite inputs in the action box give finite predictions (the floored norm of the module
    #: docstring), so the filter skips its checks for non-finite ones. A subclass gets False
    #: unless it sets the attribute itself: it may predict otherwise.
    finite_predictions = True

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if "finite_predictions" not in cls.__dict__:
            cls.finite_predictions = False

    def __init__(self, dt: float = DT) -> None:
        """``dt`` (s, > 0; ``ValueError`` otherwise): the prediction horizon, one period."""
        if not dt > 0:
            raise ValueError(f"QuasiStaticModel: dt must be > 0 s, got {dt}")
        self.dt = float(dt)
        # (barrier, table, floor candidates) of the last barrier seen by prepare (_cell_table)
        self._tables: tuple[CostmapBarrier, np.ndarray, np.ndarray] | None = None

    def prepare(
        self, costmap: np.ndarray, velocity: np.ndarray, barrier: CostmapBarrier
    ) -> QuasiStaticPrepared:
        """Occupied cells of the last frame, current ``h`` (m) and ``considered`` for a batch
        ``costmap [N, K, H, W]``, ``velocity [N, 2]`` (m/s, rad/s; only ``v`` enters ``h``)."""
        c, cond = barrier.config.barrier, barrier.config.condition
        n, frames, height, width = costmap.shape
        hw = height * width
        table, floor_candidate = self._cell_table(barrier)
        velocity = np.asarray(velocity, dtype=np.float64).reshape(n, 2)
        maps = kernels.compilable(costmap.reshape(n, frames, hw))
        occupied, occupied_xyh, row_index, rows, selected = kernels.prepare_cells(
            maps, float(c.occupancy_threshold), table, floor_candidate, velocity, c.t_h, c.r_min,
            c.r_max, cond.alpha, cond.unsafe_cells == "no_worse",
            kernels.FLOOR_MODES[cond.distance_floor],
        )  # fmt: skip
        row_index.setflags(write=False)  # the rows are shared by every prediction of the batch
        rows.setflags(write=False)
        row_robot, row_cell = row_index[0], row_index[1]
        floor = None
        if cond.distance_floor != "off":
            n_sel = selected.shape[0]  # one robot: its floor rows come last
            pick = slice(n_sel, None) if n == 1 else np.flatnonzero(rows[3] == 0.0)
            floor = frozen_record(FloorCells, {
                "robot": row_robot[pick], "cell": row_cell[pick], "x": rows[0, pick],
                "y": rows[1, pick], "h": rows[2, pick],
            })  # fmt: skip
        x, y, h_rows, weight = rows[0], rows[1], rows[2], rows[3]  # (iterating is slower)
        return frozen_record(QuasiStaticPrepared, {
            "n": n, "robot": occupied[0], "cell": occupied[1], "x": occupied_xyh[0],
            "y": occupied_xyh[1],
            # the dense grids, built on first read (the filter's path never reads them)
            "h": DeferredCall(_dense_h, n, height, width, occupied, occupied_xyh[2], c.r_max),
            "considered": DeferredCall(_dense_considered, n, height, width, occupied, selected),
            "t_h": c.t_h, "r_min": c.r_min,
            "r_max": c.r_max, "selected": selected, "closing_only": barrier.closing_only,
            "floor": floor,
            # the cached property, from the same pass
            "rows": frozen_record(ConditionRows, {
                "robot": row_robot, "cell": row_cell, "x": x, "y": y, "h": h_rows,
                "weight": weight,
            }),
        })  # fmt: skip

    def _cell_table(self, barrier: CostmapBarrier) -> tuple[np.ndarray, np.ndarray]:
        """Action- and velocity-independent constants per flat cell, cached per barrier.

        ``[H * W, 5]``: x, y, r (m), the velocity factor of eq. 6, and the lower bound
        ``r - v_abs_max (dt + t_h) - r_min`` of ``f`` over the box; ``[H * W]`` bool: the cell
        gets a distance-floor row when occupied (``r - v_abs_max dt - r_min <
        required_next(min(r - r_min, r_max))``), before the ``"moving"`` test."""
        cached = self._tables
        if cached is not None and cached[0] is barrier:
            return cached[1], cached[2]
        c = barrier.config
        x, y, r, factor = barrier.cell_table.T
        lower = r - c.bounds.v_abs_max * (self.dt + c.barrier.t_h) - c.barrier.r_min
        h0 = np.minimum(r - c.barrier.r_min, c.barrier.r_max)
        floor = r - c.bounds.v_abs_max * self.dt - c.barrier.r_min < required_next(h0, c)
        # cell-major: the kernel reads the five constants of one cell together (one cache line)
        table = np.stack([x, y, r, factor, lower], axis=1)
        self._tables = (barrier, table, floor)
        return table, floor

    def predict(
        self, prepared: QuasiStaticPrepared, action: np.ndarray, *, jacobian: bool = True
    ) -> BarrierPrediction:
        """Dense prediction for action [N, 2] (m/s, rad/s); ``jacobian`` (of the uncapped ``f``,
        module docstring; None unless asked) is filled on occupied cells and zero elsewhere."""
        f, jac = self.barrier_next(prepared, action, jacobian=jacobian)
        r_max = prepared.r_max
        n, height, width = prepared.h.shape
        flat = prepared.robot * (height * width) + prepared.cell
        h_next = np.full((n, height, width), r_max)
        h_next.ravel()[flat] = np.minimum(f, r_max)
        dense_jac = None
        if jac is not None:
            dense_jac = np.zeros((n, height, width, 2))
            dense_jac.reshape(-1, 2)[flat] = jac
        return BarrierPrediction(prepared.h, h_next, dense_jac, prepared.considered)

    def predict_cells(
        self, prepared: QuasiStaticPrepared, action: np.ndarray, *, jacobian: bool = True
    ) -> CellPrediction:
        """:meth:`predict` on the considered cells only (no dense arrays: the filter's path),
        then the distance-floor rows (:attr:`QuasiStaticPrepared.rows`)."""
        rows = prepared.rows
        a = np.asarray(action, dtype=np.float64).reshape(prepared.n, 2)
        points = (rows.robot, rows.x, rows.y, rows.weight)
        h_next, jac = _points_next(prepared, points, a, self.dt, jacobian=jacobian,
                                   cap=prepared.r_max)  # fmt: skip
        return frozen_record(CellPrediction, {
            "robot": rows.robot, "cell": rows.cell, "h": rows.h, "h_next": h_next, "jacobian": jac
        })  # fmt: skip

    def barrier_next(
        self, prepared: QuasiStaticPrepared, action: np.ndarray, *, jacobian: bool = True
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """Uncapped ``f`` [P] (m) on the occupied cells and its Jacobian [P, 2] (s, m s/rad; or
        None) under action [N, 2] (m/s, rad/s)."""
        a = np.asarray(action, dtype=np.float64).reshape(prepared.n, 2)
        points = (prepared.robot, prepared.x, prepared.y, np.ones(prepared.robot.size))
        return _points_next(prepared, points, a, self.dt, jacobian=jacobian, cap=math.inf)


def _points_next(
    prepared: QuasiStaticPrepared,
    points: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    action: np.ndarray,
    dt: float,
    *,
    jacobian: bool,
    cap: float,
) -> tuple[np.ndarray, np.ndarray | None]:
    """``min(f, cap)`` [P] (m) and ``df / d(v, w)`` [P, 2] of the uncapped ``f`` (None unless
    ``jacobian``) of obstacle ``points = (robot, x, y, weight)`` ``[P]`` each (obstacle points
    ``(x, y)``, m, robot frame, of robots ``robot``) under ``action [N, 2]`` (m/s, rad/s) over
    ``dt`` (s), with the ``t_h``, ``r_min`` and ``closing_only`` of ``prepared``.

    ``closing_only``: the velocity term uses ``max(d'_x / |d'|, 0)`` (points behind the robot
    get no bonus from its speed), else the signed bearing of eq. 6. ``weight`` [P] multiplies
    ``t_h`` per point (0: a distance-floor row, eq. 6 without its velocity term).

    With ``d' = R(-phi) (d - p)``, ``u = d' / |d'|``, ``g_v = d d'/dv`` and ``r_w = R(-phi)
    dp/dw`` (both the same for every point of a robot), ``d d'/dw = dt (d'_y, -d'_x) - r_w``
    and ``u . (d'_y, -d'_x) = 0``::

        f = |d'| - v t_h' u_x' - r_min
        df/dv = u . g_v - t_h ahead - k (u_y g_vx - u_x g_vy),    k = v t_h' u_y / |d'|
        df/dw = -u . r_w - k (dt d' . u + u_x r_wy - u_y r_wx)

    where ``u_x'`` and ``ahead`` are ``max(u_x, 0)`` (``u_x`` when signed) and ``t_h'`` is
    ``t_h`` times the weight where the velocity term applies, else 0; ``|d'|`` is floored at
    ``_RHO_FLOOR``. The loop is :func:`cbfqp.kernels.points_next`.
    """
    robot, x, y, weight = points
    a = np.ascontiguousarray(action, dtype=np.float64).reshape(-1, 2)
    f, jac = kernels.points_next(
        robot, x, y, weight, a, float(dt), float(prepared.t_h), prepared.r_min, cap, _RHO_FLOOR,
        prepared.closing_only, jacobian, _TAYLOR_PHI,
    )  # fmt: skip
    return f, (jac if jacobian else None)
