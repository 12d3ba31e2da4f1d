r"""The safety filter: ``cbfqp.filter(obs, action)`` and the reusable :class:`SafetyFilter`.

Per robot, given its observation (the dict of ``docs/conventions.md``) and nominal action
``a_nom = (v, w)`` (m/s, rad/s); ``required_next`` is :func:`cbfqp.barrier.required_next`:

1. ``a_nom`` is projected onto the action box (``projected``); the measured velocity is
   clipped into it (``velocity_clipped``).
2. The world model predicts ``h_next(a_nom)`` on the current grid. If ``h_next >=
   required_next(h)`` holds on every considered cell and every distance-floor row
   (:func:`cbfqp.world_model.floor_cells`, the contact rule included), ``a_nom`` is returned:
   status ``"unchanged"``, no QP.
3. Otherwise the rows are linearised at ``a_nom`` (:func:`cbfqp.qp.linearise`), rows that hold
   over the whole box are pruned, and the QP is solved by ``config.solve.chain`` (the first
   backend that returns an acceptable solution). With ``relinearize_rounds = R``, a robot whose
   nonlinear violation at its solution exceeds ``feasibility_tol`` is re-linearised there and
   solved again inside the trust region ``|a - a_lin| <= 2^(r-1) (0.05 m/s, 0.1 rad/s)`` of
   round ``r``, up to R rounds; it keeps its round of lowest violation (the earliest on ties).
4. Status ``"optimal"``: slack ``<= feasibility_tol`` and every nonlinear row holds within
   ``feasibility_tol`` (m) at the returned action, whatever the backend reported; else
   ``"relaxed"``. With ``config.solve.stop_check``: (a) a violating solution is compared with
   the stop actions ``(clip(0, v_min, v_max), w)``, ``w`` in ``{w_nom, 0, w_min, w_max}``;
   the least worst violation wins (then the lower cost), and a winning stop action is moved
   back towards the solution by 6 bisection steps as far as its violation allows: status
   ``"stop"`` or ``"scaled"`` (``"relaxed"`` if even the winner violates); (b) a kept action
   at the stop speed has its ``w`` moved towards ``w_nom`` as far as the violation allows
   (``"scaled"``).
5. If every backend fails, or the world model's prediction is not finite: the stop action
   ``(clip(0, v_min, v_max), clip(w_nom))``, status ``"fallback"``, slack 0, no solver, rows,
   duals or residuals.

Guarantee, under the quasi-static model with the default rules: ``docs/filter.md``, "What the
filter guarantees". The rationale of each step and the figures behind it: ``docs/design.md``.

Sign convention: ``h >= 0`` safe; ``margin = h_next - required_next(h) >= 0`` means the cell's
condition holds; ``slack >= 0``; ``r_c <= 0``. The safe action always lies in the box and no
field of the result is NaN: a non-finite dense ``h`` / ``h_next`` reads ``r_max`` there, and
``status`` says the prediction failed.

World models: a :class:`~cbfqp.world_model.CellWorldModel` is asked for its considered cells
and its own distance-floor rows (``predict_cells``); any other
:class:`~cbfqp.world_model.WorldModel` through ``predict``, with the floor rows predicted at
``t_h = 0``, and a dense prediction with a NaN or inf on any cell falls back. A model without
a Jacobian is differentiated by central differences (step 1e-5 m/s, rad/s).
``analytic_jacobian`` (:class:`~cbfqp.world_model.AnalyticJacobianModel`) asks for the
Jacobian with the first prediction; ``finite_predictions``
(:class:`~cbfqp.world_model.FinitePredictionsModel`) skips the non-finite checks. The dense
``[N, H, W]`` outputs (``h``, ``h_next``, ``margin``, ``considered``, ``active``, ``duals``) are
computed on their first read.

Reward (paper IV-B): ``r_c = -L_sigma(a_nom)`` (:mod:`cbfqp.reward`), 0 iff the nominal action
is safe and in the box.

Contact: ``contact`` flags a robot with an occupied cell within ``barrier.robot_radius`` of its
centre; the cell is an obstacle like any other. Returns from the robot's own body are the
sensor's to remove before the filter.

Batches: a ``[K, H, W]`` costmap gives an unbatched :class:`FilterResult` (no leading axis,
``status`` a str); ``[N, K, H, W]`` gives a leading ``N`` (an empty batch: axis 0 of length 0).
One :class:`SafetyFilter` may serve several threads at once.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import ModuleType
from typing import TYPE_CHECKING, Any

import numpy as np

from cbfqp import kernels
from cbfqp.barrier import CostmapBarrier, required_next
from cbfqp.config import FilterConfig
from cbfqp.exceptions import InputError, SolverError, SolverNotFoundError
from cbfqp.qp import (
    CBFQP,
    LinearisedRows,
    constant_parts,
    linearise,
    make_qp,
    objective_vector,
    trust_bounds,
)
from cbfqp.records import Deferred, frozen_record, lazy_fields
from cbfqp.reward import cbf_reward_and_worst
from cbfqp.world_model import (
    AnalyticJacobianModel,
    BarrierPrediction,
    CellPrediction,
    CellWorldModel,
    FinitePredictionsModel,
    QuasiStaticModel,
    WorldModel,
    cells_from_dense,
    floor_cells,
)

if TYPE_CHECKING:
    from cbfqp.solvers import ProblemArrays, Solution

#: Filter statuses: nominal kept (every condition holds); QP solution that holds every
#: nonlinear condition within feasibility_tol; the least bad action found, which violates a
#: condition (slack or nonlinear violation above feasibility_tol); no solver succeeded or the
#: prediction was non-finite (stop action); stop action, or QP solution scaled back towards
#: it, chosen by the stop check (holds within feasibility_tol).
STATUSES = ("unchanged", "optimal", "relaxed", "fallback", "stop", "scaled")


def _solvers() -> ModuleType:
    """:mod:`cbfqp.solvers`, imported on first use (it loads every backend, cvxpy included)."""
    return importlib.import_module("cbfqp.solvers")


_NO_JACOBIAN = np.zeros((0, 2))  # what _cells passes to the finite check without a Jacobian
_NO_DUALS = np.zeros(0)  # what _solve_robot passes for a solution without duals
_FD_STEP = 1e-5  # (m/s, rad/s) central-difference step for models that return no Jacobian
_ACTIVE_TOL = 1e-7  # m, a row within this of equality (scaled by 1 + |b|) counts as active
#: (m/s, rad/s) trust region of re-linearised round 1, doubled each further round (module doc)
_TRUST_REGION = np.array([0.05, 0.1])
_W_TOL = 1e-6  # rad/s: a kept w this close to w_nom is not moved towards it
# m/s: a kept v this close above the stop speed is stopped (a QP's v = 0 may come out as 1e-28)
_V_TOL = 1e-9
_LINE_SEARCH_STEPS = 6  # bisection steps from the stop action towards a QP solution (1/64)


class _DenseOutputs(Deferred):
    """The dense ``[N, H, W]`` fields of one :class:`FilterResult` (``_DENSE_FIELDS``), computed
    together by ``compute`` on the first read of any of them."""

    __slots__ = ("_compute", "_values")

    def __init__(self, compute: Callable[[], dict[str, np.ndarray]]) -> None:
        self._compute: Callable[[], dict[str, np.ndarray]] | None = compute
        self._values: dict[str, np.ndarray] | None = None

    def values(self) -> dict[str, np.ndarray]:
        if self._values is None:
            assert self._compute is not None
            self._values, self._compute = self._compute(), None  # drops the inputs it held
        return self._values

    def value(self, name: str) -> np.ndarray:
        return self.values()[name]

    def first(self) -> _DenseOutputs:
        """The same outputs without their leading batch axis (still computed on first read)."""
        return _DenseOutputs(lambda: {name: value[0] for name, value in self.values().items()})


_DENSE_FIELDS = ("h", "h_next", "margin", "considered", "active", "duals")


@dataclass(frozen=True)
class FilterResult:
    """Output of the filter. Leading axis ``N`` when the input was batched, none otherwise.

    Grids are ``[N, H, W]`` on the current costmap grid (row 0 front-most, column 0 left-most),
    metres unless stated; arrays are float64 unless stated (the float grids have the world
    model's dtype: float64 under :class:`~cbfqp.world_model.QuasiStaticModel`). Signs:
    ``h >= 0`` safe, ``margin >= 0`` the cell's condition holds, ``slack >= 0``,
    ``r_c <= 0``. The grids are computed when one of them is first read (module docstring);
    each may also be given as an array. A result pickles with them computed.
    """

    action: np.ndarray  # [N, 2] safe action (v m/s, w rad/s), always inside the box
    nominal: np.ndarray  # [N, 2] nominal action as given (before projection)
    projected: np.ndarray  # [N] bool: the nominal action was outside the box and was projected
    velocity_clipped: np.ndarray  # [N] bool: obs["velocity"] was outside the box, clipped into it
    contact: np.ndarray  # [N] bool: an occupied cell's centre is within robot_radius (module doc)
    status: list[str]  # [N] one of STATUSES; "fallback" also for a non-finite prediction
    slack: np.ndarray  # [N] eps >= 0 of the QP (m); 0 unless status "optimal" or "relaxed"
    h: np.ndarray  # [N, H, W] current barrier (m, <= r_max; >= 0 safe)
    h_next: np.ndarray  # [N, H, W] predicted barrier at the safe action (m, current grid)
    margin: np.ndarray  # [N, H, W] h_next - required_next(h) at the safe action (m, >= 0: holds)
    considered: np.ndarray  # [N, H, W] bool: cells whose condition enters the problem
    active: np.ndarray  # [N, H, W] bool: cells whose QP row is tight at the solution
    duals: np.ndarray  # [N, H, W] QP multipliers of the rows (>= 0; 0 elsewhere)
    # [N] dimensionless ||W (a - a_nom)||^2 + rho eps + mu eps^2 at the safe action (a_nom
    # the projected nominal)
    objective: np.ndarray
    r_c: np.ndarray  # [N] CBF reward, -L_sigma at the nominal action (dimensionless, <= 0)
    solver: list[str]  # [N] backend that produced the action ("" when no QP was solved)
    # [N] s, backend wall time, all rounds (calls that raised add 0); a compiled DAQP round
    # (cbfqp.solvers.daqp_batch) charges each of its robots an equal share of its time
    solve_time_s: np.ndarray
    iterations: np.ndarray  # [N] int64, backend iterations summed over rounds (>= 0)
    primal_residual: np.ndarray  # [N] of the kept QP (m), 0 when no QP was solved
    dual_residual: np.ndarray  # [N] of the kept QP, 0 when no QP was solved (NaN unknown)
    num_rows: np.ndarray  # [N] int64, QP rows after pruning (of the kept round)
    filter_time_s: float  # s, wall time of the whole call, all robots

    @property
    def intervened(self) -> np.ndarray | bool:
        """Whether the filter changed the (projected) nominal action: status != "unchanged"
        (bool ``[N]``, a bool when unbatched)."""
        if isinstance(self.status, str):
            return self.status != "unchanged"
        return np.array([s != "unchanged" for s in self.status], dtype=bool)

    def __getstate__(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}


lazy_fields(FilterResult, _DENSE_FIELDS)


def _as_numeric(
    name: str, value: Any, *, check_finite: bool = True, exact: bool = False
) -> np.ndarray:
    """``value`` (an array, a nested list, a tensor, a memoryview, ...) as a numeric array of a
    dtype the kernels take: bool, int, uint, or float up to 64 bits. A float wider than 64 bits
    (``np.longdouble``) is converted to float64; with ``exact``, only if every value is kept
    exactly (NaN and inf included). :class:`InputError` naming ``name`` for anything else: a
    conversion that raises (a ragged list, a tensor that requires grad), a masked array with
    masked entries (their meaning is unknown), another dtype (complex, object, str, datetime,
    structured), an inexact conversion with ``exact`` or, with ``check_finite``, a NaN or an
    infinity (the filter checks its main inputs in ``kernels.box_inputs`` instead, in the pass
    that reads them)."""
    if type(value) is np.ndarray and value.dtype.kind in "biuf" and value.dtype.itemsize <= 8:
        if check_finite and value.dtype.kind == "f" and not _all_finite(value):
            raise InputError(f"{name} contains NaN or inf")
        return value  # the common case, with nothing to convert
    if isinstance(value, np.ma.MaskedArray) and np.ma.is_masked(value):
        raise InputError(
            f"{name} is a masked array with masked entries; fill them with the value they "
            "stand for first (e.g. .filled(1.0): occupied)"
        )
    try:
        array = np.asarray(value)
    except Exception as exc:  # whatever the object's own conversion raises
        raise InputError(f"{name} is not an array of numbers: {type(exc).__name__}: {exc}") from exc
    if array.dtype.kind not in "biuf":
        raise InputError(f"{name} must be numeric (bool, int or float), got dtype {array.dtype}")
    if array.dtype.kind == "f" and array.dtype.itemsize > 8:  # numba has no long double
        with np.errstate(over="ignore"):  # beyond the float64 range: inf
            wide, array = array, array.astype(np.float64)
        if exact and not np.array_equal(array, wide, equal_nan=True):
            raise InputError(
                f"{name} has dtype {wide.dtype}, and some of its values are not float64 "
                "numbers (the filter computes in float64); convert it with "
                ".astype(np.float64) if the rounded values mean the same"
            )
    if check_finite and array.dtype.kind == "f" and not _all_finite(array):  # ints are finite
        raise InputError(f"{name} contains NaN or inf")
    return array


def _all_finite(array: np.ndarray) -> bool:
    """Whether every entry of a float array is finite (one compiled pass; no temporary)."""
    return kernels.all_finite(kernels.compilable(array).reshape(-1))


def _check_shape(name: str, array: np.ndarray, expected: tuple[int, ...], what: str) -> None:
    """:class:`InputError` unless ``array`` has the shape ``expected``; ``what`` says why (which
    costmap shape asks for it)."""
    if array.shape != expected:
        raise InputError(
            f"{name} has the wrong shape: expected {expected} {what}, got {array.shape}"
        )


def _check_arguments(config: Any, world_model: Any, solver: Any) -> None:
    """:class:`InputError` naming the argument unless ``config`` is a :class:`FilterConfig`,
    ``world_model`` has the methods of :class:`~cbfqp.world_model.WorldModel` (``prepare`` and
    ``predict``) and ``solver`` is a non-empty str; each may be None (the default)."""
    if config is not None and not isinstance(config, FilterConfig):
        raise InputError(
            f"config must be a cbfqp.FilterConfig or None, got {type(config).__name__} "
            f"{config!r:.80}"
        )
    if world_model is not None:
        missing = [m for m in ("prepare", "predict") if not callable(getattr(world_model, m, None))]
        if missing:
            raise InputError(
                "world_model must be a cbfqp.world_model.WorldModel (methods prepare and "
                f"predict) or None, got {type(world_model).__name__} without "
                f"{' and '.join(missing)}"
            )
    if solver is not None and (not isinstance(solver, str) or solver == ""):
        raise InputError(
            f"solver must be a non-empty str naming a backend or None, got "
            f"{type(solver).__name__} {solver!r:.80}"
        )


def _validate(
    obs: Any, action: Any, config: FilterConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """``(costmap [N,K,H,W], velocity [N,2], action [N,2], batched)`` or :class:`InputError`
    for a missing key, a wrong shape or dtype; ``filter`` checks the three for NaN and inf (in
    ``kernels.box_inputs``)."""
    if type(obs) is not dict and not isinstance(obs, Mapping):  # (the ABC check is slow)
        raise InputError(
            f"obs must be a dict with 'costmap' and 'velocity', got {type(obs).__name__}"
        )
    for key in ("costmap", "velocity"):
        if key not in obs:  # (keys of mixed types do not sort: their reprs do)
            keys = ", ".join(sorted(map(repr, obs))) or "none"
            raise InputError(f"obs is missing key {key!r} (has {keys})")
    costmap = _as_numeric("obs['costmap']", obs["costmap"], check_finite=False, exact=True)
    grid = config.barrier.grid.shape
    if costmap.ndim not in (3, 4) or costmap.shape[-2:] != grid:
        raise InputError(
            f"obs['costmap'] has the wrong shape: expected (K, {grid[0]}, {grid[1]}) or "
            f"(N, K, {grid[0]}, {grid[1]}), got {costmap.shape}"
        )
    if costmap.shape[-3] < 1:
        raise InputError(
            f"obs['costmap'] has no frames: K = 0 in shape {costmap.shape}; it needs K >= 1 "
            "(the last frame is the current one)"
        )
    if not costmap.dtype.isnative:  # every world model gets native numbers (torch, numba)
        costmap = costmap.astype(costmap.dtype.newbyteorder("="))
    batched = costmap.ndim == 4
    shape = costmap.shape
    if not batched:
        costmap = costmap[None]
    n = costmap.shape[0]
    lead = (n,) if batched else ()
    what = (
        f"for a batch of N = {n} (obs['costmap'] has shape {shape})"
        if batched
        else f"for one robot (obs['costmap'] has shape {shape}, (K, H, W): unbatched)"
    )
    velocity = _as_numeric("obs['velocity']", obs["velocity"], check_finite=False)
    _check_shape("obs['velocity']", velocity, (*lead, 2), what)
    if "goal" in obs:
        _check_shape("obs['goal']", _as_numeric("obs['goal']", obs["goal"]), (*lead, 2), what)
    act = _as_numeric("action", action, check_finite=False)
    _check_shape("action", act, (*lead, 2), what)
    velocity = velocity.astype(np.float64).reshape(n, 2)
    return costmap, velocity, act.astype(np.float64).reshape(n, 2), batched


@dataclass(slots=True)
class _RobotOutputs:
    """Per-robot outputs of one filter call, ``N`` robots; the solve steps write them in place.

    Scalars are Python lists (a numpy scalar write costs more than the arithmetic around it).
    """

    action: np.ndarray  # [N, 2] safe action so far (m/s, rad/s), starts at the projected nominal
    status: list[str]  # one of STATUSES
    solver: list[str]  # backend of the kept QP ("" when none)
    slack: list[float]  # eps of the kept QP solution (m)
    solve_time: list[float]  # s, backend wall time summed over rounds and attempts
    primal: list[float]  # primal residual of the kept QP (m)
    dual: list[float]  # dual residual of the kept QP
    iterations: list[int]  # backend iterations summed over rounds and attempts
    num_rows: list[int]  # QP rows after pruning, of the kept round
    rows: dict[int, _RoundSolution]  # robot -> its kept QP solution (duals and tight rows)

    @classmethod
    def unchanged(cls, nominal: np.ndarray) -> _RobotOutputs:
        """Every robot keeps its projected nominal action ``[N, 2]``."""
        n = nominal.shape[0]
        return cls(
            action=nominal.copy(),
            status=["unchanged"] * n,
            solver=[""] * n,
            slack=[0.0] * n,
            solve_time=[0.0] * n,
            primal=[0.0] * n,
            dual=[0.0] * n,
            iterations=[0] * n,
            num_rows=[0] * n,
            rows={},
        )

    def keep(self, k: int, solution: _RoundSolution, feasibility_tol: float) -> None:
        """Robot ``k`` takes ``solution`` (its rows' duals and activity are written by
        :meth:`write_rows`, once the round to keep is final)."""
        self.action[k] = (solution.v, solution.w)
        self.slack[k] = solution.eps
        self.status[k] = "relaxed" if solution.eps > feasibility_tol else "optimal"
        self.solver[k] = solution.solver
        self.primal[k] = solution.primal
        self.dual[k] = solution.dual
        self.num_rows[k] = solution.num_rows

    def write_rows(self, k: int, solution: _RoundSolution) -> None:
        """Robot ``k``'s kept ``solution``, whose rows' duals and activity the dense outputs
        show."""
        self.rows[k] = solution

    def dense_rows(self, cells: int, bad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``duals [N, cells]`` and bool ``active [N, cells]`` of the kept rows (0 / False
        elsewhere and for the robots ``bad [N]``, which have no rows)."""
        n = len(self.status)
        duals, active = np.zeros((n, cells)), np.zeros((n, cells), dtype=bool)
        for k, solution in self.rows.items():
            if bad[k]:
                continue
            if solution.duals is not None:
                duals[k, solution.cells] = solution.duals
            active[k, solution.cells] = solution.tight
        return duals, active

    def stop(self, k: int, action: np.ndarray, status: str) -> None:
        """Robot ``k`` takes an ``action`` of the stop check (status ``"stop"`` or
        ``"scaled"``; no slack)."""
        self.action[k] = action
        self.status[k] = status
        self.slack[k] = 0.0


@dataclass(slots=True)
class _RoundSolution:
    """One robot's QP solution of one round, as the filter reports it if it keeps that round."""

    v: float  # m/s, clipped into the box
    w: float  # rad/s, clipped into the box
    eps: float  # m, slack (>= 0)
    solver: str  # backend ("" when no row could bind and the nominal action was taken)
    primal: float  # primal residual (m)
    dual: float  # dual residual
    num_rows: int  # rows of the QP after pruning
    cells: np.ndarray  # [M] flat cell index of each row
    duals: np.ndarray | None  # [M] multipliers of the rows (>= 0), None when unknown
    tight: np.ndarray  # [M] bool: rows within _ACTIVE_TOL of equality at the solution


@dataclass(frozen=True, slots=True)
class _RoundProblem:
    """One round's linearised QPs of a batch of ``N`` robots (``SafetyFilter._solve_rounds``)."""

    rows: LinearisedRows  # the pruned rows of every robot, sorted by robot
    starts: list[int]  # [N + 1] robot k's rows are rows[starts[k]:starts[k + 1]]
    q: np.ndarray  # [N, 3] linear objective terms (objective_vector of the projected nominal)
    a_lin: np.ndarray  # [N, 2] linearisation points (m/s, rad/s)
    nominal: np.ndarray  # [N, 2] projected nominal actions (m/s, rad/s)
    trust: np.ndarray | None  # [2] trust-region half-widths (m/s, rad/s), None in round 0


@dataclass(slots=True)
class _Call:
    """The state of one :meth:`SafetyFilter.filter` call on a batch of ``N`` robots, passed
    through its steps: the filter object keeps none, so one filter may serve several threads
    at once."""

    raw: np.ndarray  # [N, 2] float64 nominal action as given (m/s, rad/s)
    nominal: np.ndarray  # [N, 2] the nominal action projected onto the box
    projected: np.ndarray  # [N] bool: raw was outside the box
    velocity_clipped: np.ndarray  # [N] bool: the measured velocity was outside the box
    contact: np.ndarray  # [N] bool: an occupied cell's centre within robot_radius
    batched: bool  # the costmap was [N, K, H, W] (else one robot's [K, H, W])
    prepared: Any  # world_model.prepare(costmap, velocity, barrier) of the batch
    # models without predict_cells: (prepare at t_h = 0, flat cells [F] robot * H * W + cell) of
    # the distance-floor rows; None without such rows
    floor: tuple[Any, np.ndarray] | None
    nonfinite: np.ndarray  # [N] bool: robots with a non-finite prediction (set by _cells)
    any_nonfinite: bool = False  # nonfinite.any(), kept up to date by _cells
    # the actions the fast path predicted (rows of [N, 2], SafetyFilter._predicted)
    seen: list[list[list[float]]] = dataclasses.field(default_factory=list)
    # _arrange of the last cell lists, kept while the model returns the same arrays
    layout: tuple[Any, ...] | None = None


class SafetyFilter:
    """Costmap CBF safety filter with a persistent workspace (see the module docstring).

    Args:
        config: parameters (default :class:`FilterConfig`).
        world_model: any :class:`WorldModel` (default ``QuasiStaticModel(config.condition.dt)``).
        solver: backend name overriding ``config.solve.solver`` (the fallbacks still follow).

    Raises:
        InputError: (a ValueError) ``config`` is not a :class:`FilterConfig`, ``world_model``
            lacks ``prepare`` or ``predict``, or ``solver`` is not a non-empty str.
        SolverNotFoundError: (a ValueError) a solver name is unknown; the message lists the
            available ones.

    Attributes:
        config: the :class:`FilterConfig` in use (``solver`` applied).
        world_model: the world model.
        barrier: the :class:`~cbfqp.barrier.CostmapBarrier` of ``config``.
    """

    def __init__(
        self,
        config: FilterConfig | None = None,
        world_model: WorldModel | None = None,
        solver: str | None = None,
    ) -> None:
        _check_arguments(config, world_model, solver)
        self.config = config if config is not None else FilterConfig()
        if solver is not None:
            self.config = self.config.override(solver=solver)
        self._solvers = _solvers()
        self._array_solvers = self._solvers.ARRAY_SOLVERS
        self._checked_arrays = self._solvers.checked_arrays
        self._problem_arrays = self._solvers.ProblemArrays
        for name in self.config.solve.chain:
            if name not in self._solvers.SOLVERS:
                raise SolverNotFoundError(name, self._solvers.available())
        self.world_model: WorldModel = (
            world_model if world_model is not None else QuasiStaticModel(self.config.condition.dt)
        )
        self.barrier = CostmapBarrier(self.config)
        self._low, self._high = self.config.bounds.low, self.config.bounds.high
        self._box = (self._low.tolist(), self._high.tolist())  # as floats, for per-robot clips
        #: v of the documented stop action, clip(0, v_min, v_max) (m/s)
        self._stop_v = min(max(0.0, float(self._low[0])), float(self._high[0]))
        self._weights = np.asarray(self.config.objective.action_weights)
        # the QP's P and bounds of this config, writable (the array backends take memoryviews
        # and only read them)
        self._P, self._lb, self._ub = (a.copy() for a in constant_parts(self.config))
        # the model's declared capabilities (cbfqp.world_model): the Jacobian with the first
        # prediction; the fast path predict_cells, distance-floor rows included (other models
        # are asked for the floor at t_h = 0); finite predictions, no non-finite checks
        model = self.world_model
        self._cheap_jacobian = isinstance(model, AnalyticJacobianModel) and bool(
            model.analytic_jacobian
        )
        self._sparse = isinstance(model, CellWorldModel)
        self._floor_barrier = CostmapBarrier(self.config.override(t_h=0.0, distance_floor="off"))
        # flat cells whose centre is inside the robot's own disc (module doc, Contact)
        self._inner_cells = np.flatnonzero(
            self.barrier.r.ravel() <= self.config.barrier.robot_radius
        )
        self._finite = isinstance(model, FinitePredictionsModel) and bool(model.finite_predictions)
        # DAQP first: every robot's QP of a round in one compiled call (cbfqp.solvers.daqp_batch;
        # the same results as the per-robot path), where that path checks out on this install
        self._daqp_batch: ModuleType | None = None
        if self.config.solve.chain[0] == "daqp" and "daqp" in self._array_solvers:
            batch = importlib.import_module("cbfqp.solvers.daqp_batch")
            self._daqp_batch = batch if batch.usable() else None

    def __call__(self, obs: Mapping[str, Any], action: Any) -> FilterResult:
        return self.filter(obs, action)

    def _predict(self, prepared: Any, action: np.ndarray, jacobian: bool) -> BarrierPrediction:
        pred = self.world_model.predict(prepared, action, jacobian=jacobian)
        if not jacobian or pred.jacobian is not None:
            return pred
        cols = []
        for k in range(2):
            step = np.zeros(2)
            step[k] = _FD_STEP
            plus = self.world_model.predict(prepared, action + step, jacobian=False).h_next
            minus = self.world_model.predict(prepared, action - step, jacobian=False).h_next
            cols.append((plus - minus) / (2.0 * _FD_STEP))
        return dataclasses.replace(pred, jacobian=np.stack(cols, axis=-1))

    def _cells(
        self, call: _Call, action: np.ndarray, jacobian: bool
    ) -> tuple[CellPrediction, BarrierPrediction | None]:
        """The considered-cell prediction at ``action [N, 2]`` (m/s, rad/s; its Jacobian when
        ``jacobian``), and the dense one where the model only has that.

        Sorted by robot, without the cells of robots with a non-finite prediction (this one
        flags them in ``call.nonfinite``; a dense prediction with a non-finite value on any
        cell flags its robot too)."""
        prepared = call.prepared
        if self._sparse:
            cells = self.world_model.predict_cells(prepared, action, jacobian=jacobian)
            dense = None
            if not self._finite:  # only read by the non-finite check of the safe actions
                call.seen.append(action.tolist())
        else:
            dense = self._predict(prepared, action, jacobian)
            cells = cells_from_dense(dense)
            if call.floor is not None:  # the floor rows, from the model at t_h = 0
                floor_prepared, flat = call.floor
                floor = self._predict(floor_prepared, action, jacobian)
                jac = None
                if cells.jacobian is not None and floor.jacobian is not None:
                    jac = np.concatenate([cells.jacobian, floor.jacobian.reshape(-1, 2)[flat]])
                robot, cell = np.divmod(flat, floor.h.shape[1] * floor.h.shape[2])
                cells = CellPrediction(
                    np.concatenate([cells.robot, robot]),
                    np.concatenate([cells.cell, cell]),
                    np.concatenate([cells.h, floor.h.ravel()[flat]]),
                    np.concatenate([cells.h_next, floor.h_next.ravel()[flat]]),
                    jac,
                )
        layout = call.layout
        key = (cells.robot, cells.cell, cells.h)
        if layout is None or any(a is not b for a, b in zip(layout[:3], key, strict=True)):
            layout = call.layout = _arrange(cells, action.shape[0])
        index, robot, cell, h = layout[3:]
        # a robot with a non-finite value on a considered cell is flagged for the fallback and
        # loses its cells (module doc)
        if not self._finite:
            jac = _NO_JACOBIAN if cells.jacobian is None else cells.jacobian
            found = kernels.flag_nonfinite(cells.robot, cells.h, cells.h_next, jac, call.nonfinite)
            if dense is not None:
                _flag_dense_nonfinite(dense, call.nonfinite)
                found = bool(call.nonfinite.any())
            if found:
                call.any_nonfinite = True
        if call.any_nonfinite:
            keep = ~call.nonfinite[cells.robot]
            index = np.flatnonzero(keep) if index is None else index[keep[index]]
            return _take(cells, index), dense
        if index is None:
            return cells, dense
        jac = None if cells.jacobian is None else cells.jacobian[index]
        return frozen_record(CellPrediction, {
            "robot": robot, "cell": cell, "h": h, "h_next": cells.h_next[index], "jacobian": jac
        }), dense  # fmt: skip

    def _margins(self, cells: CellPrediction, n: int) -> tuple[np.ndarray, np.ndarray]:
        """``margin = h_next - required_next(h)`` ``[C]`` (m) of ``cells`` (sorted by robot) and
        each robot's worst margin ``[n]`` (``inf`` without cells)."""
        cfg = self.config
        return kernels.cell_margins(cells.robot, cells.h, cells.h_next, n, cfg.condition.alpha,
                                    cfg.condition.unsafe_cells == "no_worse")  # fmt: skip

    @staticmethod
    def _predicted(call: _Call, action: np.ndarray) -> np.ndarray:
        """``[N]`` bool: robots whose row of ``action`` a fast-path prediction of ``call`` had."""
        rows = action.tolist()
        return np.array([any(seen[k] == row for seen in call.seen) for k, row in enumerate(rows)])

    def _solve(
        self, arrays: ProblemArrays, problem: Callable[[], CBFQP], first: int = 0
    ) -> tuple[Solution | None, float, int]:
        """First solution of the chain from position ``first``; also the summed time and
        iterations of all attempts.

        A backend of ``solvers.ARRAY_SOLVERS`` solves ``arrays``; the others the
        :class:`CBFQP` that ``problem()`` builds (once) from the same data."""
        spent, iterations = 0.0, 0
        qp = None
        for name in self.config.solve.chain[first:]:
            try:
                if name in self._array_solvers:
                    sol = self._solvers.solve_arrays(arrays, name)
                else:
                    qp = problem() if qp is None else qp
                    sol = self._solvers.solve(qp, name)
            except SolverError:
                continue
            spent += sol.solve_time_s
            iterations += max(sol.iterations, 0)
            if sol.acceptable():  # found, finite, primal residual <= solvers.PRIMAL_TOL
                return sol, spent, iterations
        return None, spent, iterations

    def filter(self, obs: Mapping[str, Any], action: Any) -> FilterResult:
        """Filter nominal action(s) ``[2]`` or ``[N, 2]`` given observation(s) (module doc).

        Args:
            obs: mapping with ``costmap`` ``[K, H, W]`` or ``[N, K, H, W]`` (numeric, occupied
                above ``config.barrier.occupancy_threshold``; frames oldest first, row 0 front-most,
                column 0 left-most) and ``velocity`` ``[2]`` / ``[N, 2]`` (measured ``v`` m/s,
                ``w`` rad/s); a ``goal`` must be ``[2]`` / ``[N, 2]`` (m) if present; other
                keys are ignored.
            action: nominal ``(v, w)`` (m/s, rad/s), ``[2]`` / ``[N, 2]``, finite; outside
                the box it is projected first.

        Returns:
            A :class:`FilterResult`, unbatched for a ``[K, H, W]`` costmap.

        Raises:
            InputError: (a ValueError) a missing key, a wrong shape, a non-numeric array or
                a NaN / inf in ``obs`` or ``action``.
        """
        start = time.perf_counter()
        call = self._begin(obs, action)
        if call is None:
            return _empty_result(self.config.barrier.grid.shape, start)
        out = _RobotOutputs.unchanged(call.nominal)
        cells, dense, r_c, todo = self._at_nominal(call)
        if todo:
            self._solve_violations(call, cells, todo, out)
        dense = self._stop_nonfinite(call, dense, bool(todo), out)
        return self._result(call, out, r_c, dense, start)

    def _begin(self, obs: Mapping[str, Any], action: Any) -> _Call | None:
        """Validate the inputs and prepare the world model: the call's state, or None for an
        empty batch.

        The nominal action is projected and the measured velocity clipped into the box (module
        doc: the clip never loosens for ``v0 > v_max``), the contact flags are set (all in one
        pass), and the model's ``prepare`` runs once (twice for a model without
        ``predict_cells`` whose distance floor has rows: once more at ``t_h = 0``). Raises
        :class:`InputError` as :meth:`filter` documents."""
        cfg = self.config
        costmap, measured, raw, batched = _validate(obs, action, cfg)
        n = raw.shape[0]
        if n == 0:
            return None
        hw = costmap.shape[2] * costmap.shape[3]
        nonfinite, nominal, projected, velocity, velocity_clipped, contact = kernels.box_inputs(
            raw, measured, self._low, self._high,
            kernels.compilable(costmap.reshape(n, costmap.shape[1], hw)), self._inner_cells,
            float(cfg.barrier.occupancy_threshold),
        )  # fmt: skip
        if nonfinite:
            raise InputError(f"{kernels.NONFINITE_INPUTS[nonfinite]} contains NaN or inf")
        prepared = self.world_model.prepare(costmap, velocity, self.barrier)
        floor = None
        if not self._sparse and cfg.condition.distance_floor != "off":
            rows = floor_cells(costmap, self.barrier, cfg.condition.dt)
            if rows is not None and rows.robot.size:
                floor = (
                    self.world_model.prepare(costmap, velocity, self._floor_barrier),
                    rows.robot * hw + rows.cell,
                )
        return _Call(raw, nominal, projected, velocity_clipped, contact, batched, prepared, floor,
                     np.zeros(n, dtype=bool))  # fmt: skip

    def _at_nominal(
        self, call: _Call
    ) -> tuple[CellPrediction, BarrierPrediction | None, np.ndarray, list[int]]:
        """Step 2 of the module docstring: the prediction at the projected nominal action (its
        cells; the dense one for a model without ``predict_cells``, else None; with the
        Jacobian when the model's is cheap), ``r_c [N]`` (dimensionless, ``<= 0``) and the
        robots whose nonlinear condition fails there (worst margin ``< 0`` m), ascending."""
        cells, dense = self._cells(call, call.nominal, self._cheap_jacobian)
        r_c, worst = cbf_reward_and_worst(cells.robot, cells.h, cells.h_next, call.raw,
                                          self.config)  # fmt: skip
        todo = [k for k, m in enumerate(worst.tolist()) if m < 0.0]
        return cells, dense, r_c, todo

    def _solve_violations(
        self, call: _Call, cells: CellPrediction, todo: list[int], out: _RobotOutputs
    ) -> None:
        """Steps 3-5 of the module docstring for the robots ``todo`` (in place on ``out``):
        ``cells`` is the prediction at the nominal action, predicted again with its Jacobian
        when it has none."""
        if cells.jacobian is None:
            cells, _ = self._cells(call, call.nominal, True)
        self._solve_rounds(call, cells, call.nominal, todo, out)

    def _stop_nonfinite(
        self, call: _Call, dense: BarrierPrediction | None, solved: bool, out: _RobotOutputs
    ) -> BarrierPrediction | None:
        """The non-finite fallback (module doc, "Non-finite predictions"), in place on ``out``.

        Makes sure a prediction exists at every safe action of ``out`` (``solved``: some robot's
        action may have changed since the prediction at the nominal one, ``dense``). A robot
        whose prediction was non-finite (``call.nonfinite``, updated here) gets the stop action
        ``(clip(0, v_min, v_max), clip(w_nom))`` (m/s, rad/s) with status ``"fallback"``, no
        solver, slack, residuals or rows. Returns the dense prediction at the final safe actions
        where one was made and still holds (the outputs reuse it), else None."""
        bad = call.nonfinite  # updated in place by _cells
        safe, nominal, stop_v = out.action, call.nominal, self._stop_v
        any_bad = call.any_nonfinite
        if any_bad:
            safe[bad, 0], safe[bad, 1] = stop_v, nominal[bad, 1]
        known = bad.copy()
        if self._sparse:
            dense = None
            # without a solve or a non-finite robot every safe action is the nominal one,
            # predicted first; otherwise e.g. the stop action of a fallback may be new
            if (
                not self._finite
                and (solved or any_bad)
                and not (bad | self._predicted(call, safe)).all()
            ):
                self._cells(call, safe, False)
                any_bad = call.any_nonfinite
        else:  # the dense one, reused when nothing changed and for the outputs
            if dense is None or solved or any_bad:
                dense = self.world_model.predict(call.prepared, safe, jacobian=False)
            _flag_dense_nonfinite(dense, bad)
            any_bad = bool(bad.any())
        if any_bad:
            late = bad & ~known
            if late.any():  # non-finite at a safe action no earlier prediction had
                safe[late, 0], safe[late, 1] = stop_v, nominal[late, 1]
                dense = None  # the outputs predict again, at the stop action
            for k in np.flatnonzero(bad).tolist():
                out.status[k], out.solver[k], out.num_rows[k] = "fallback", "", 0
                out.slack[k], out.primal[k], out.dual[k] = 0.0, 0.0, 0.0
        return dense

    def _result(
        self,
        call: _Call,
        out: _RobotOutputs,
        r_c: np.ndarray,
        dense: BarrierPrediction | None,
        start: float,
    ) -> FilterResult:
        """The :class:`FilterResult` of ``out`` (unbatched for an unbatched call): its dense
        grids deferred to their first read (from ``dense``, the prediction at the safe
        actions, when given), ``filter_time_s`` measured from ``start`` (``perf_counter``, s)."""
        cfg = self.config
        safe = out.action
        slack = np.array(out.slack)
        objective = kernels.weighted_objective(
            safe,
            call.nominal,
            self._weights,
            slack,
            cfg.objective.slack_weight,
            cfg.objective.slack_quadratic,
        )
        grids = _DenseOutputs(
            functools.partial(self._dense_outputs, call, safe.copy(), dense, out, call.nonfinite)
        )
        arrays = {"action": safe, "nominal": call.raw, "projected": call.projected,
                  "velocity_clipped": call.velocity_clipped, "contact": call.contact,
                  "slack": slack, "objective": objective, "r_c": r_c}  # fmt: skip
        per_robot = {"status": (out.status, None), "solver": (out.solver, None),
                     "solve_time_s": (out.solve_time, np.float64),
                     "iterations": (out.iterations, np.int64),
                     "primal_residual": (out.primal, np.float64),
                     "dual_residual": (out.dual, np.float64),
                     "num_rows": (out.num_rows, np.int64)}  # fmt: skip
        if call.batched:
            fields = arrays | dict.fromkeys(_DENSE_FIELDS, grids)
            fields |= {name: values if dtype is None else np.array(values, dtype=dtype)
                       for name, (values, dtype) in per_robot.items()}  # fmt: skip
        else:  # one robot: its entries (numpy scalars of each field's dtype, as indexing gives)
            fields = {name: value[0] for name, value in arrays.items()}
            for name, (values, dtype) in per_robot.items():
                fields[name] = values[0] if dtype is None else dtype(values[0])
            first = grids.first()
            for name in _DENSE_FIELDS:
                fields[name] = first
        fields["filter_time_s"] = time.perf_counter() - start
        return frozen_record(FilterResult, fields)

    def _dense_outputs(
        self,
        call: _Call,
        safe: np.ndarray,
        dense: BarrierPrediction | None,
        out: _RobotOutputs,
        bad: np.ndarray,
    ) -> dict[str, np.ndarray]:
        """The dense fields of a :class:`FilterResult` at the safe actions ``safe [N, 2]``.

        ``dense`` is the model's prediction there when the call has it (else one is made);
        ``out`` holds the kept QPs, ``bad [N]`` the robots with a non-finite prediction (no
        rows). Non-finite ``h`` / ``h_next`` read ``r_max`` (m)."""
        cfg = self.config
        if dense is None:
            dense = self.world_model.predict(call.prepared, safe, jacobian=False)
        shape = dense.considered.shape
        h, h_next = dense.h, dense.h_next
        if not (np.isfinite(h).all() and np.isfinite(h_next).all()):
            h = np.where(np.isfinite(h), h, cfg.barrier.r_max)  # no NaN in the result: r_max (doc)
            h_next = np.where(np.isfinite(h_next), h_next, cfg.barrier.r_max)
        duals, active = out.dense_rows(shape[1] * shape[2], bad)
        return {
            "h": h,
            "h_next": h_next,
            "margin": h_next - required_next(h, cfg),
            "considered": dense.considered,
            "active": active.reshape(shape),
            "duals": duals.reshape(shape),
        }

    def _solve_rounds(
        self,
        call: _Call,
        cells: CellPrediction,
        nominal: np.ndarray,
        todo: list[int],
        out: _RobotOutputs,
    ) -> None:
        """Steps 3-4 of the module docstring for the robots ``todo`` (in place on ``out``).

        ``cells`` is the prediction at ``nominal`` with its Jacobian. Round 0 linearises at the
        nominal action; each further round (up to ``config.solve.relinearize_rounds``)
        re-linearises, at its last solution, every robot whose nonlinear violation there exceeds
        ``feasibility_tol`` and is lower than in all its earlier rounds; a robot keeps its round
        of lowest violation (earliest on ties).
        Rows of all robots of a round are built and pruned at once; only the solves loop.
        """
        n = nominal.shape[0]
        rounds = self.config.solve.relinearize_rounds
        q_all = objective_vector(nominal, self.config)
        a_lin = nominal.copy()
        best = [np.inf] * n  # nonlinear violation (m) of the kept round of each robot
        kept: dict[int, _RoundSolution] = {}
        for round_ in range(rounds + 1):
            problem = self._round_problem(cells, q_all, a_lin, nominal, round_)
            trial, found = self._solve_round(problem, todo, round_, out)
            if rounds:  # the nonlinear condition at this round's solutions
                cells, _ = self._cells(call, trial, round_ < rounds)
                worst = self._margins(cells, n)[1]
                violation = np.maximum(-worst, 0.0).tolist()
            else:
                violation = [0.0] * n
            todo = self._keep_improved(found, violation, best, kept, out)
            if not todo:
                break
            a_lin[todo] = trial[todo]
        if rounds == 0 and kept:  # the nonlinear violation at the solutions (else known)
            cells, _ = self._cells(call, out.action, False)
            worst = self._margins(cells, n)[1]
            for k in kept:
                best[k] = max(-float(worst[k]), 0.0)
        self._settle(call, nominal, kept, best, out)

    def _round_problem(
        self,
        cells: CellPrediction,
        q_all: np.ndarray,
        a_lin: np.ndarray,
        nominal: np.ndarray,
        round_: int,
    ) -> _RoundProblem:
        """Round ``round_``'s linearised problem of the batch: the rows of ``cells`` (with their
        Jacobian) linearised at ``a_lin [N, 2]`` (m/s, rad/s), pruned, sorted by robot; no
        trust region in round 0, ``_TRUST_REGION`` in round 1, doubling in each later one."""
        rows = linearise(cells.robot, cells.cell, cells.h, cells.h_next, cells.jacobian,
                         a_lin, self.config, by_robot=True)  # fmt: skip
        trust = _TRUST_REGION * 2.0 ** (round_ - 1) if round_ else None
        return _RoundProblem(rows, rows.robot_starts(nominal.shape[0]), q_all, a_lin, nominal,
                             trust)  # fmt: skip

    def _solve_round(
        self, problem: _RoundProblem, todo: list[int], round_: int, out: _RobotOutputs
    ) -> tuple[np.ndarray, dict[int, _RoundSolution]]:
        """The QPs of the robots ``todo`` of one round: the actions ``[N, 2]`` (this round's
        solution for the solved robots, ``out.action`` for the others) and the solutions by
        robot. A robot whose every backend fails takes the stop action (status "fallback")
        in round 0, and keeps its earlier rounds' solution in a later one."""
        trial = out.action.copy()
        found: dict[int, _RoundSolution] = {}
        starts, nominal = problem.starts, problem.nominal
        batch, retry = self._solve_batch(problem, todo, out) if self._daqp_batch else ({}, {})
        for k in todo:
            solution = (
                batch[k] if k in batch else self._solve_robot(problem, k, out, retry.get(k, 0))
            )
            if solution is None:
                if round_ == 0:  # every backend failed: the documented stop action
                    out.action[k] = (self._stop_v, nominal[k, 1])
                    out.status[k] = "fallback"
                    out.num_rows[k] = starts[k + 1] - starts[k]
                continue  # a later round keeps the earlier rounds' solution
            trial[k] = (solution.v, solution.w)
            found[k] = solution
        return trial, found

    def _keep_improved(
        self,
        found: dict[int, _RoundSolution],
        violation: list[float],
        best: list[float],
        kept: dict[int, _RoundSolution],
        out: _RobotOutputs,
    ) -> list[int]:
        """Each robot of ``found`` keeps its solution when its nonlinear ``violation`` (m) is
        below its ``best`` so far (``best``, ``kept`` and ``out`` updated in place); returns the
        robots that improved but still violate by more than ``feasibility_tol`` (the next
        round's)."""
        tol = self.config.solve.feasibility_tol
        todo = []
        for k, solution in found.items():
            if violation[k] < best[k]:
                best[k] = violation[k]
                out.keep(k, solution, tol)
                kept[k] = solution
                if violation[k] > tol:  # improved, not there yet: go on
                    todo.append(k)
        return todo

    def _settle(
        self,
        call: _Call,
        nominal: np.ndarray,
        kept: dict[int, _RoundSolution],
        best: list[float],
        out: _RobotOutputs,
    ) -> None:
        """After the rounds: a kept solution whose nonlinear violation ``best`` (m) exceeds
        ``feasibility_tol`` reads "relaxed"; with ``stop_check``, such solutions are compared
        with the stop actions and stopped robots turn towards the nominal ``w``; then the kept
        rows are recorded for the dense outputs (all in place on ``out``)."""
        tol = self.config.solve.feasibility_tol
        # "optimal" promises the nonlinear condition within feasibility_tol (module doc)
        for k in kept:
            if best[k] > tol:
                out.status[k] = "relaxed"
        if self.config.solve.stop_check and kept:
            # a QP solution that violates the nonlinear condition vs the stop actions
            candidates = [k for k in kept if best[k] > tol]
            if candidates:
                self._compare_stop(call, nominal, candidates, best, out)
            turning = self._turning(kept, nominal, out.action)
            if turning:
                self._turn_towards_nominal(call, nominal, turning, best, out)
        for k, solution in kept.items():
            out.write_rows(k, solution)

    def _turning(self, robots: Any, nominal: np.ndarray, safe: np.ndarray) -> list[int]:
        """The ``robots`` whose safe action stops (``v`` at the stop speed) and turns otherwise
        than the nominal ``w`` (:meth:`_turn_towards_nominal`)."""
        stop_v = self._stop_v + _V_TOL
        return [
            k for k in robots if safe[k, 0] <= stop_v and abs(safe[k, 1] - nominal[k, 1]) > _W_TOL
        ]

    def _solve_batch(
        self, problem: _RoundProblem, todo: list[int], out: _RobotOutputs
    ) -> tuple[dict[int, _RoundSolution], dict[int, int]]:
        """DAQP on the QPs of the robots ``todo`` of one round, in one compiled call
        (:mod:`cbfqp.solvers.daqp_batch`): the accepted solutions by robot, and the robots
        the per-robot path takes on, each with the position in the chain it starts from (1
        where DAQP failed, 0 where the QP data are malformed: that path raises the error).
        Robots without rows are left to it too. Each solved robot is charged an equal share of
        the call's time; its DAQP iterations are added to ``out``."""
        rows, starts, batch = problem.rows, problem.starts, self._daqp_batch
        assert batch is not None
        got = batch.solve_round(
            self._P, problem.q, rows.G, rows.b, np.array(starts, dtype=np.int64),
            np.array(todo, dtype=np.int64), self._lb, self._ub, problem.a_lin,
            problem.trust, self._solvers.PRIMAL_TOL, _ACTIVE_TOL,
        )  # fmt: skip
        flags, iterations, offsets = got.status.tolist()
        no_rows, bad_data = batch.NO_ROWS, batch.BAD_DATA
        share = got.seconds / max(sum(f != no_rows for f in flags[: len(todo)]), 1)
        values = got.values.tolist()
        solved: dict[int, _RoundSolution] = {}
        retry: dict[int, int] = {}
        for i, k in enumerate(todo):
            flag = flags[i]
            if flag in (no_rows, bad_data):
                continue
            out.solve_time[k] += share
            out.iterations[k] += max(iterations[i], 0)
            if flag != 1:
                retry[k] = 1
                continue
            lo, hi = starts[k], starts[k + 1]
            v, w, eps, primal, dual = values[i]
            span = slice(offsets[i], offsets[i + 1])
            solved[k] = _RoundSolution(
                v, w, eps, "daqp", primal, dual, hi - lo, rows.cell[lo:hi], got.duals[span],
                got.tight[span],
            )  # fmt: skip
        return solved, retry

    def _solve_robot(
        self, problem: _RoundProblem, k: int, out: _RobotOutputs, first: int = 0
    ) -> _RoundSolution | None:
        """Robot ``k``'s QP of one round from its rows of ``problem`` (linearised at its
        ``a_lin``, within the trust region when there is one), with the backends of the chain
        from position ``first`` on. Adds the solve time and iterations to ``out``; None when
        every backend failed. With no row left after pruning no row can bind and the projected
        nominal action is the solution, without a solve."""
        rows, lo, hi = problem.rows, problem.starts[k], problem.starts[k + 1]
        q, a_lin, trust = problem.q[k], problem.a_lin[k], problem.trust
        m = hi - lo
        if not m:
            v, w = problem.nominal[k].tolist()
            return _RoundSolution(v, w, 0.0, "", 0.0, 0.0, 0, rows.cell[lo:hi], None,
                                  np.zeros(0, dtype=bool))  # fmt: skip
        G, b, cell = rows.G[lo:hi], rows.b[lo:hi], rows.cell[lo:hi]
        lb, ub = self._lb, self._ub
        if trust is not None:
            lb, ub = trust_bounds(lb, ub, a_lin, trust)
        sol, spent, its = self._solve(
            self._checked_arrays(self._problem_arrays(self._P, q, G, b, lb, ub)),
            lambda: make_qp(self.config, q, G, b, cell, a_lin, trust=trust),
            first,
        )
        out.solve_time[k] += spent
        out.iterations[k] += its
        if sol is None:
            return None
        (v_lo, w_lo), (v_hi, w_hi) = self._box
        v, w, eps = sol.x.tolist()
        v, w, eps = min(max(v, v_lo), v_hi), min(max(w, w_lo), w_hi), max(eps, 0.0)
        known = sol.duals_G is not None
        tight, duals = kernels.kept_rows(
            G, b, (v, w, eps), sol.duals_G if known else _NO_DUALS, _ACTIVE_TOL
        )
        duals = duals if known else None
        return _RoundSolution(v, w, eps, sol.solver, sol.primal_residual, sol.dual_residual, m,
                              cell, duals, tight)  # fmt: skip

    def _compare_stop(
        self,
        call: _Call,
        nominal: np.ndarray,
        unsafe: list[int],
        best: list[float],
        out: _RobotOutputs,
    ) -> None:
        """Step 4 of the module docstring for the robots ``unsafe`` (in place on ``out``;
        ``best`` is each robot's nonlinear violation of its kept action, m, updated too).

        Stop candidates ``v = clip(0, v_min, v_max)`` with ``w`` in ``{w_nom, 0, w_min, w_max}``
        are compared with the kept solution under the nonlinear condition: the least worst
        violation wins, then the least ``||W (a - a_nom)||``. A winning stop action is then moved
        back towards the kept solution by bisection, as far as its violation allows."""
        cfg = self.config
        n = nominal.shape[0]
        safe = out.action
        w_lo, w_hi = float(self._low[1]), float(self._high[1])
        stop_v = self._stop_v
        rows = np.array(unsafe)
        choices = [(safe[k].copy(), best[k]) for k in unsafe]
        for w in (None, min(max(0.0, w_lo), w_hi), w_lo, w_hi):
            trial = safe.copy()
            trial[rows, 0] = stop_v
            trial[rows, 1] = nominal[rows, 1] if w is None else w
            cells, _ = self._cells(call, trial, False)
            worst = self._margins(cells, n)[1]
            for i, k in enumerate(unsafe):
                violation = max(-float(worst[k]), 0.0)
                kept, kept_violation = choices[i]
                d_new = (trial[k] - nominal[k]) * self._weights
                d_old = (kept - nominal[k]) * self._weights
                if violation < kept_violation - 1e-9 or (
                    violation <= max(kept_violation, cfg.solve.feasibility_tol)
                    and d_new @ d_new < d_old @ d_old
                ):
                    choices[i] = (trial[k].copy(), violation)
        moved = [i for i, k in enumerate(unsafe) if not np.array_equal(choices[i][0], safe[k])]
        if not moved:
            return
        # from the stop action towards the QP solution: the largest step whose worst violation
        # stays at the stop action's (or feasibility_tol)
        idx = rows[moved]
        start = np.array([choices[i][0] for i in moved])
        end = safe[idx].copy()
        limit = np.array([max(choices[i][1], cfg.solve.feasibility_tol) for i in moved])
        lo_t = self._largest_step(call, safe, idx, start, end, limit, try_full=False)
        for j, i in enumerate(moved):
            k = unsafe[i]
            status = "stop" if lo_t[j] == 0.0 else "scaled"
            if choices[i][1] > cfg.solve.feasibility_tol:  # the least bad, still violating
                status = "relaxed"
            out.stop(k, start[j] + lo_t[j] * (end[j] - start[j]), status)
            best[k] = choices[i][1]

    def _turn_towards_nominal(
        self,
        call: _Call,
        nominal: np.ndarray,
        robots: list[int],
        best: list[float],
        out: _RobotOutputs,
    ) -> None:
        """Move the kept ``w`` of stopped ``robots`` towards ``w_nom`` (in place), as
        far as the nonlinear condition allows: its worst violation may not exceed the kept
        action's (or ``feasibility_tol``). Every such step lowers the cost, and it repairs the
        linearisation's blind spot: at the nominal ``v > 0`` turning moves the obstacles, so a
        QP that brakes to ``v = 0`` still sees turning as unsafe, although turning in place
        moves nothing for a round robot."""
        safe = out.action
        idx = np.array(robots)
        start, end = safe[idx].copy(), safe[idx].copy()
        end[:, 1] = nominal[idx, 1]
        limit = np.maximum(np.array([best[k] for k in robots]), self.config.solve.feasibility_tol)
        step = self._largest_step(call, safe, idx, start, end, limit, try_full=True)
        tol = self.config.solve.feasibility_tol
        for j, k in enumerate(robots):
            if step[j] > 0.0:
                status = "scaled" if best[k] <= tol else "relaxed"
                out.stop(k, start[j] + step[j] * (end[j] - start[j]), status)

    def _largest_step(
        self,
        call: _Call,
        safe: np.ndarray,
        idx: np.ndarray,
        start: np.ndarray,
        end: np.ndarray,
        limit: np.ndarray,
        *,
        try_full: bool,
    ) -> np.ndarray:
        """Per robot of ``idx``, the largest ``t`` in ``[0, 1]`` found by bisection
        (``_LINE_SEARCH_STEPS`` halvings; ``try_full``: ``t = 1`` is tried first) such that
        the action ``start + t (end - start)`` keeps its worst nonlinear violation (m) within
        ``limit``; the other robots stay at ``safe``."""
        n = safe.shape[0]

        def holds(t: np.ndarray) -> np.ndarray:
            trial = safe.copy()
            trial[idx] = start + t[:, None] * (end - start)
            cells, _ = self._cells(call, trial, False)
            worst = self._margins(cells, n)[1]
            return np.maximum(-worst[idx], 0.0) <= limit

        lo_t, hi_t = np.zeros(idx.size), np.ones(idx.size)
        open_ = np.ones(idx.size, dtype=bool)
        if try_full:
            full = holds(hi_t)
            lo_t[full] = 1.0
            open_ = ~full
        for _ in range(_LINE_SEARCH_STEPS):
            if not open_.any():
                break
            mid = np.where(open_, 0.5 * (lo_t + hi_t), lo_t)
            ok = holds(mid)
            lo_t = np.where(open_ & ok, mid, lo_t)
            hi_t = np.where(open_ & ~ok, mid, hi_t)
        return lo_t


def _arrange(cells: CellPrediction, n: int) -> tuple[Any, ...]:
    """``_Call.layout`` of ``cells`` for a batch of ``n``: their robot, cell and ``h`` arrays
    (the key), the positions of the cells in robot order (None: their own order) and the
    robot, cell and ``h`` at those positions."""
    index = None
    if n > 1 and cells.robot.size > 1 and np.any(np.diff(cells.robot) < 0):
        index = np.argsort(cells.robot, kind="stable")
    key = (cells.robot, cells.cell, cells.h)
    picked = key if index is None else tuple(a[index] for a in key)
    return (*key, index, *picked)


def _flag_dense_nonfinite(dense: BarrierPrediction, flags: np.ndarray) -> None:
    """Set ``flags [N]`` (in place) for the robots of ``dense`` with a NaN or inf anywhere in
    ``h`` or ``h_next``, considered or not: a model that fails is danger, not free space."""
    n = flags.shape[0]
    finite = np.isfinite(dense.h.reshape(n, -1)).all(axis=1)
    finite &= np.isfinite(dense.h_next.reshape(n, -1)).all(axis=1)
    flags |= ~finite


def _take(cells: CellPrediction, index: np.ndarray) -> CellPrediction:
    """The cells of ``cells`` picked by ``index`` (positions or a bool mask ``[C]``)."""
    jac = None if cells.jacobian is None else cells.jacobian[index]
    return CellPrediction(
        cells.robot[index], cells.cell[index], cells.h[index], cells.h_next[index], jac
    )


def _empty_result(grid: tuple[int, int], start: float) -> FilterResult:
    """The batched result of an empty batch: every array has leading axis 0, lists are empty."""

    def empty(*shape: int, dtype: type = np.float64) -> np.ndarray:
        return np.zeros((0, *shape), dtype=dtype)

    return FilterResult(
        action=empty(2),
        nominal=empty(2),
        projected=empty(dtype=bool),
        velocity_clipped=empty(dtype=bool),
        contact=empty(dtype=bool),
        status=[],
        slack=empty(),
        h=empty(*grid),
        h_next=empty(*grid),
        margin=empty(*grid),
        considered=empty(*grid, dtype=bool),
        active=empty(*grid, dtype=bool),
        duals=empty(*grid),
        objective=empty(),
        r_c=empty(),
        solver=[],
        solve_time_s=empty(),
        iterations=empty(dtype=np.int64),
        primal_residual=empty(),
        dual_residual=empty(),
        num_rows=empty(dtype=np.int64),
        filter_time_s=time.perf_counter() - start,
    )


_DEFAULT_FILTERS: dict[tuple[FilterConfig, str | None, int], SafetyFilter] = {}
#: the config of ``filter(..., config=None)``, built (and hashed) once: it is frozen
_DEFAULT_CONFIG = FilterConfig()


def filter(
    obs: Mapping[str, Any],
    action: Any,
    *,
    solver: str | None = None,
    world_model: WorldModel | None = None,
    config: FilterConfig | None = None,
) -> FilterResult:
    """Filter one robot's (``costmap [K,H,W]``) or a batch's (``[N,K,H,W]``) nominal action.

    ``obs`` is the observation dict of ``docs/conventions.md`` (``costmap``, ``velocity``;
    ``goal`` and ``scan`` are optional and not used). A :class:`SafetyFilter` is cached per (config,
    solver, world model). See :class:`SafetyFilter` and the module docstring for the algorithm and
    :class:`FilterResult` for the output. Raises :class:`~cbfqp.exceptions.InputError` on
    malformed input or an argument of the wrong type (``config`` not a :class:`FilterConfig`,
    ``world_model`` without ``prepare`` / ``predict``, ``solver`` not a str) and
    :class:`~cbfqp.exceptions.SolverNotFoundError` on an unknown ``solver`` (both
    ValueErrors).

    Example: a wall 0.85 m ahead (costmap row 0 is the front), driving at 1 m/s. The nominal
    ``(v, w) = (1.0, 0.3)`` (m/s, rad/s) would close in too fast; the filter brakes and turns a
    little less, and ``r_c < 0`` says by how much the nominal action broke the conditions. A slow
    nominal action is left alone.

    >>> import numpy as np, cbfqp
    >>> costmap = np.zeros((4, 64, 64), np.float32)  # K = 4 frames, oldest first
    >>> costmap[-1, 23, 20:44] = 1.0
    >>> obs = {"costmap": costmap, "velocity": np.array([1.0, 0.0], np.float32)}
    >>> res = cbfqp.filter(obs, np.array([1.0, 0.3]))
    >>> res.status, res.action.round(2), round(float(res.r_c), 2)
    ('optimal', array([0.9 , 0.27]), -0.18)
    >>> cbfqp.filter(obs, np.array([0.2, 0.0])).status
    'unchanged'
    """
    _check_arguments(config, world_model, solver)  # before they are hashed
    cfg = config if config is not None else _DEFAULT_CONFIG
    key = (cfg, solver, id(world_model))
    flt = _DEFAULT_FILTERS.get(key)
    if flt is None:  # the cache holds world_model, so its id stays unique while cached
        flt = SafetyFilter(cfg, world_model, solver)
        if len(_DEFAULT_FILTERS) > 16:
            _DEFAULT_FILTERS.clear()
        _DEFAULT_FILTERS[key] = flt
    return flt(obs, action)
