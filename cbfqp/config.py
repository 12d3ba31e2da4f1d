"""Filter configuration: barrier parameters, QP weights, solver chain and tolerances.

Every field is validated at construction by its entry in ``_FIELD_SPECS`` (type, finiteness and
range; ints given for float fields are stored as float, lists as tuples); a bad value raises a
``ValueError`` naming the field, e.g. ``FilterConfig.t_h must be a finite number >= 0 s``. Two
cross-field checks follow: ``r_max >= r_min`` and ``robot_radius <= r_min`` (so ``r_min > 0``).
"""

from __future__ import annotations

import functools
import math
import numbers
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any, NoReturn

from cbfqp.actions import DT, ActionBounds
from cbfqp.grid import GridSpec


def _fail(name: str, requirement: str, value: object) -> NoReturn:
    raise ValueError(f"FilterConfig.{name} must be {requirement}, got {value!r}")


@dataclass(frozen=True)
class _Interval:
    """Admissible values ``low .. high`` of a numeric field, in ``unit`` (open or closed ends)."""

    low: float
    high: float = math.inf
    low_open: bool = False
    high_open: bool = False
    unit: str = ""

    def __contains__(self, x: float) -> bool:
        above = x > self.low if self.low_open else x >= self.low
        below = x < self.high if self.high_open else x <= self.high
        return above and below

    def __str__(self) -> str:
        unit = f" {self.unit}" if self.unit else ""
        if math.isinf(self.high):
            return f"{'>' if self.low_open else '>='} {self.low:g}{unit}"
        left, right = "(" if self.low_open else "[", ")" if self.high_open else "]"
        return f"in {left}{self.low:g}, {self.high:g}{right}{unit}"


@dataclass(frozen=True)
class _Real:
    """Finite real number in ``interval`` (int accepted, bool and str rejected); stored as float."""

    interval: _Interval

    def check(self, name: str, value: object) -> float:
        requirement = f"a finite number {self.interval}"
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            _fail(name, requirement, value)
        x = float(value)
        if not (math.isfinite(x) and x in self.interval):
            _fail(name, requirement, value)
        return x


@dataclass(frozen=True)
class _Int:
    """An integer (bool and 1.5 rejected) in ``interval``; stored as int."""

    interval: _Interval

    def check(self, name: str, value: object) -> int:
        requirement = f"an integer {self.interval}"
        if isinstance(value, bool) or not isinstance(value, numbers.Integral):
            _fail(name, requirement, value)
        if int(value) not in self.interval:
            _fail(name, requirement, value)
        return int(value)


@dataclass(frozen=True)
class _RealTuple:
    """A tuple or list of ``length`` finite real numbers, each in ``interval``; stored as tuple."""

    length: int
    interval: _Interval

    def check(self, name: str, value: object) -> tuple[float, ...]:
        requirement = f"a tuple of {self.length} finite numbers {self.interval}"
        if not isinstance(value, tuple | list) or len(value) != self.length:
            _fail(name, requirement, value)
        element = _Real(self.interval)
        try:
            return tuple(element.check(name, x) for x in value)
        except ValueError:
            _fail(name, requirement, value)


@dataclass(frozen=True)
class _Str:
    """A non-empty str; with ``choices``, one of them."""

    choices: tuple[str, ...] = ()

    def check(self, name: str, value: object) -> str:
        if not isinstance(value, str) or value == "":
            _fail(name, "a non-empty str", value)
        if self.choices and value not in self.choices:
            _fail(name, f"one of {self.choices}", value)
        return value


@dataclass(frozen=True)
class _StrTuple:
    """A tuple or list (may be empty) of non-empty str, not a bare str; stored as tuple."""

    def check(self, name: str, value: object) -> tuple[str, ...]:
        if isinstance(value, str):
            _fail(name, f"a tuple of names such as ({value!r},), not a bare str", value)
        if not isinstance(value, tuple | list) or not all(
            isinstance(x, str) and x != "" for x in value
        ):
            _fail(name, "a tuple of non-empty str", value)
        return tuple(value)


@dataclass(frozen=True)
class _Instance:
    """An instance of ``cls`` (``bool`` for flags: 0 and 1 are rejected)."""

    cls: type

    def check(self, name: str, value: object) -> Any:
        if not isinstance(value, self.cls):
            _fail(name, f"a {self.cls.__name__}", value)
        return value


_Spec = _Real | _Int | _RealTuple | _Str | _StrTuple | _Instance


@dataclass(frozen=True)
class FilterConfig:
    """All parameters of the costmap CBF safety filter (SI units; frozen and hashable).

    Barrier (paper eq. 6): ``h_ij = min(r_ij - v_ij * t_h - r_min, r_max)`` on occupied cells,
    ``r_max`` on free ones. ``r_min`` (m) is the minimum safe distance from the robot centre
    (robot radius 0.2 m + 0.15 m margin for the 0.1 m cells and for obstacles that move, which
    the quasi-static model does not foresee), ``r_max`` (m) the maximum considered distance,
    ``t_h`` (s) the look-ahead time of the velocity term (the paper's ``Delta t`` in eq. 6).
    ``robot_radius`` (m, ``0 < robot_radius <= r_min``): the robot is a disc of this radius;
    an occupied cell whose centre is within it (``r_ij <= robot_radius``) is reported as
    ``FilterResult.contact``, and is an obstacle like any other (with the distance floor on,
    the contact rule keeps it from coming closer; ``cbfqp.safety_filter``). Sign convention:
    ``h >= 0`` is safe (:mod:`cbfqp.barrier`).
    ``occupancy_threshold`` (dimensionless, in ``[0, 1)``): a costmap value above it is an
    occupied cell. ``grid`` (:class:`~cbfqp.grid.GridSpec`, cells of metres) is the costmap
    geometry, ``bounds`` (:class:`~cbfqp.actions.ActionBounds`, m/s and rad/s) the action box.

    Condition (paper eq. 8): ``h_next_ij(a) - h_ij >= -alpha * h_ij - eps`` (for ``h_ij >= 0``;
    ``unsafe_cells`` below for ``h_ij < 0``) with ``0 < alpha <= 1`` (dimensionless), slack
    ``eps >= 0`` (m) and the control period ``dt`` (s) used by the world model.

    QP (``cbfqp.qp``): objective ``||W (a - a_nom)||^2 + rho * eps + mu * eps^2`` with
    ``W = diag(action_weights)`` (see "Tuned defaults" below), ``rho = slack_weight`` (linear
    exact penalty: the slack is zero whenever the linearised conditions are feasible and every
    multiplier is below ``rho``) and
    ``mu = slack_quadratic`` (small, keeps ``P`` positive definite and well conditioned; a stiff
    quadratic slack weight makes OSQP miss the exact solution). The objective is dimensionless,
    computed on the values in m/s, rad/s and m; ``action_weights``, ``rho`` and ``mu`` (all
    > 0) carry no unit. ``rho = 1e3`` is the smallest
    weight that was exact on the measured QPs (docs/design.md). ``mu = 1`` gives
    ``P = 2 diag(w_v^2, w_w^2, 1)``. ``eps`` is bounded by ``[0, slack_max]`` (m; a finite cap
    keeps every backend's bound handling simple; any needed slack is below
    ``r_max + r_min + v_max * t_h`` plus linearisation error, far below the cap).

    Solvers: ``solver`` is tried first, then each name in ``fallback_solvers``; when every one
    fails the filter returns the documented stop action ``(clip(0, v_min, v_max), clip(w_nom))``
    with status ``"fallback"``: under the quasi-static model ``v = 0`` keeps every obstacle at its
    current distance (turning in place moves nothing for a round robot), see ``SafetyFilter``.
    daqp first because it is exact (dual active set) and the fastest on these tiny QPs; then
    PIQP (proximal interior point, another algorithm family) and Clarabel (interior point).
    OSQP (first order) is not in the chain; the figures are in docs/design.md.

    ``prune`` drops rows that hold for every action in the box (exact, the solution does not
    change). ``relinearize_rounds`` (0-3) is the most extra rounds of adaptive re-linearisation:
    a robot whose solution still violates the nonlinear condition is re-linearised there and
    re-solved inside a trust region, keeping its round of lowest violation (``cbfqp.safety_filter``
    module doc); each round costs model predictions and solves (docs/design.md for the default
    2); the paper's formulation has no such rounds. ``feasibility_tol`` (m) is what
    ``"optimal"`` means: the slack is at most this and every nonlinear condition holds within
    it at the returned action (else ``"relaxed"``); a nominal action is kept unchanged only if
    every nonlinear condition holds with margin ``>= 0``.

    Tuned defaults: ``r_min = 0.35`` and ``action_weights = (1, 0.1)`` depart from the starting
    values ``r_min = 0.3`` and equal weights (``docs/conventions.md``). With equal weights the
    cheapest repair is braking, so a robot facing an obstacle stops and waits; a low weight on
    ``w`` makes turning cheap, so it steers around. They were tuned on seeds that the evaluation
    never uses; the figures are in docs/design.md.

    Crowd safety (our departures from the paper; :func:`cbfqp.presets.paper` restores it):

    - ``velocity_term``: ``"closing"`` (default) uses ``v max(cos, 0)`` in eq. 6, so a cell
      behind a moving robot gets no bonus from its speed and braking never lowers any ``h``
      under the quasi-static model; ``"signed"`` is eq. 6 as written.
    - ``unsafe_cells``: ``"no_worse"`` asks a cell with ``h < 0`` only not to get worse
      (``h_next >= h``); ``"paper"`` asks it to grow by ``alpha |h|``, which a robot at rest
      cannot do, so its QP turns infeasible and the relaxed optimum drove on.
    - ``distance_floor``: an extra row per cell on ``h0 = r - r_min`` (eq. 6 without the velocity
      term), on ``"moving"`` cells (occupied now but not in every earlier frame) and every cell
      inside ``r_min`` (the contact rule: such a cell may not come closer), ``"all"`` cells, or
      ``"off"``; see :func:`cbfqp.world_model.floor_cells` for why two robots that both trade
      distance for braking collide without it.
    - ``stop_check``: compare a violating solution with the stop actions under the
      nonlinear condition, and turn a stopped robot towards ``w_nom`` (:mod:`cbfqp.safety_filter`,
      step 4).

    Each departure was added because the paper's formulation let robots of a crowd
    (``circle_crossing``) collide; docs/design.md has the figures.

    Reward feedback (paper IV-B): ``r_c = -L_sigma(a_nom)``, the negated initial value of the
    augmented Lagrangian (eq. 9) with multipliers ``alm_lambda0`` (>= 0), penalty ``alm_sigma0``
    (> 0) and the dynamics normalisation ``alm_gamma`` (> 0), all dimensionless; ``r_c <= 0``.
    """

    r_min: float = 0.35
    r_max: float = 2.0
    robot_radius: float = 0.2
    t_h: float = 0.3
    alpha: float = 0.3
    dt: float = DT
    bounds: ActionBounds = field(default_factory=ActionBounds)
    grid: GridSpec = field(default_factory=GridSpec)
    occupancy_threshold: float = 0.5
    action_weights: tuple[float, float] = (1.0, 0.1)
    slack_weight: float = 1.0e3
    slack_quadratic: float = 1.0
    slack_max: float = 1.0e3
    solver: str = "daqp"
    fallback_solvers: tuple[str, ...] = ("piqp", "clarabel")
    prune: bool = True
    relinearize_rounds: int = 2
    feasibility_tol: float = 1.0e-6
    alm_lambda0: float = 1.0
    alm_sigma0: float = 1.0
    alm_gamma: float = 1.0
    velocity_term: str = "closing"
    unsafe_cells: str = "no_worse"
    distance_floor: str = "moving"
    stop_check: bool = True

    def __post_init__(self) -> None:
        for f in fields(self):
            value = _FIELD_SPECS[f.name].check(f.name, getattr(self, f.name))
            object.__setattr__(self, f.name, value)
        if self.r_max < self.r_min:
            raise ValueError(
                f"FilterConfig.r_max must be >= r_min = {self.r_min} m, got {self.r_max}"
            )
        if self.robot_radius > self.r_min:
            raise ValueError(
                f"FilterConfig.robot_radius must be <= r_min = {self.r_min} m (the safe distance "
                f"from the robot centre includes the robot), got {self.robot_radius}"
            )

    def __hash__(self) -> int:
        """The hash of the field values, computed once (a config is hashed on every cached
        lookup of the filter's hot path, and its fields never change)."""
        cached = self.__dict__.get("_hash")
        if cached is None:
            values = tuple(getattr(self, f.name) for f in fields(self))
            cached = self.__dict__["_hash"] = hash(values)
        return cached

    def __getstate__(self) -> dict[str, Any]:
        # the fields only: a str hash differs between processes (PYTHONHASHSEED)
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @functools.cached_property
    def solver_chain(self) -> tuple[str, ...]:
        """``solver`` followed by the fallbacks, without duplicates."""
        return tuple(dict.fromkeys((self.solver, *self.fallback_solvers)))


_NONNEGATIVE_M = _Interval(0.0, unit="m")
_POSITIVE_M = _Interval(0.0, low_open=True, unit="m")
_POSITIVE = _Interval(0.0, low_open=True)

# Every FilterConfig field's check (``__post_init__`` needs an entry for each field). A field
# of str choices gets ``_Str(choices=("a", "b"))``; cross-field checks live in ``__post_init__``.
_FIELD_SPECS: Mapping[str, _Spec] = {
    "r_min": _Real(_NONNEGATIVE_M),
    "r_max": _Real(_POSITIVE_M),
    "robot_radius": _Real(_POSITIVE_M),
    "t_h": _Real(_Interval(0.0, unit="s")),
    "alpha": _Real(_Interval(0.0, 1.0, low_open=True)),
    "dt": _Real(_Interval(0.0, low_open=True, unit="s")),
    "bounds": _Instance(ActionBounds),
    "grid": _Instance(GridSpec),
    "occupancy_threshold": _Real(_Interval(0.0, 1.0, high_open=True)),
    "action_weights": _RealTuple(2, _POSITIVE),
    "slack_weight": _Real(_POSITIVE),
    "slack_quadratic": _Real(_POSITIVE),
    "slack_max": _Real(_POSITIVE_M),
    "solver": _Str(),
    "fallback_solvers": _StrTuple(),
    "prune": _Instance(bool),
    "relinearize_rounds": _Int(_Interval(0, 3)),
    "feasibility_tol": _Real(_NONNEGATIVE_M),
    "alm_lambda0": _Real(_Interval(0.0)),
    "alm_sigma0": _Real(_POSITIVE),
    "alm_gamma": _Real(_POSITIVE),
    "velocity_term": _Str(choices=("closing", "signed")),
    "unsafe_cells": _Str(choices=("no_worse", "paper")),
    "distance_floor": _Str(choices=("moving", "all", "off")),
    "stop_check": _Instance(bool),
}
