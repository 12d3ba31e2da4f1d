"""Filter configuration: one frozen :class:`FilterConfig` made of parts that each mean one thing.

========================  ==============================================================
part (``FilterConfig.``)   what it fixes
========================  ==============================================================
``barrier``: Barrier      ``h`` on the costmap (eq. 6): safe distance, range, robot disc,
                          look-ahead, velocity term, occupancy threshold, grid
``condition``: Condition  the rows of the QP (eq. 8): ``alpha``, control period, unsafe
                          cells' rule, the distance floor
``objective``: Objective  the QP objective and slack: action weights, slack weights, cap
``solve``: Solve          how a solution is found and accepted: solver chain, pruning,
                          re-linearisation rounds, feasibility tolerance, stop check
``reward``: Reward        the CBF reward ``r_c`` (paper IV-B)
``bounds``: ActionBounds  the action box (m/s, rad/s; :class:`cbfqp.actions.ActionBounds`)
========================  ==============================================================

Each part's docstring carries its math, sign convention and units; :mod:`cbfqp.presets` names
the configurations (the paper's formulation, the cascades). Every field is validated at
construction by its part's spec table (``_BARRIER_SPECS``, ...; :mod:`cbfqp.specs`: type,
finiteness, range; ints given for float fields are stored as float, lists as tuples); a bad
value raises a ``ValueError`` naming the part and field, e.g. ``Barrier.t_h must be a finite
number >= 0 s, got -1``. ``Barrier`` also checks ``r_max >= r_min`` and ``robot_radius <= r_min``.

The stored (flat) form: a training run keeps its config as one flat mapping of the 25 names
in :data:`FLAT_FIELDS` (``r_min``, ..., ``alm_lambda0``, ..., ``stop_check``; ``grid`` and
``bounds`` as mappings), as in every ``results/**/config.json`` and policy file.
:meth:`FilterConfig.from_flat` reads it, :meth:`FilterConfig.to_flat` writes it, and
:meth:`FilterConfig.override` replaces fields by their flat names (each routed to its part).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from types import MappingProxyType
from typing import Any

from cbfqp.actions import DT, ActionBounds
from cbfqp.grid import GridSpec
from cbfqp.specs import (
    Choice,
    Instance,
    Int,
    Interval,
    Names,
    Real,
    RealTuple,
    Spec,
    validate_fields,
)

__all__ = [
    "FLAT_FIELDS",
    "Barrier",
    "Condition",
    "FilterConfig",
    "Objective",
    "Reward",
    "Solve",
]


@dataclass(frozen=True)
class Barrier:
    """The barrier on the costmap (paper eq. 6), SI units.

    ``h_ij = min(r_ij - v_ij * t_h - r_min, r_max)`` (m) on occupied cells, ``r_max`` on free
    ones, with ``r_ij`` (m) the range of cell ``ij``'s centre and ``v_ij`` the robot's speed
    towards it. Sign convention: ``h >= 0`` is safe (:mod:`cbfqp.barrier`).

    Attributes:
        r_min: m, the minimum safe distance from the robot centre (robot radius 0.2 m +
            0.15 m margin for the 0.1 m cells and for obstacles that move, which the
            quasi-static model does not foresee); ``robot_radius <= r_min``.
        r_max: m, the maximum considered distance (``r_max >= r_min``).
        robot_radius: m, ``0 < robot_radius <= r_min``: the robot is a disc of this radius; an
            occupied cell whose centre is within it (``r_ij <= robot_radius``) is reported as
            ``FilterResult.contact``, and is an obstacle like any other (with the distance
            floor on, the contact rule keeps it from coming closer; ``cbfqp.safety_filter``).
        t_h: s, the look-ahead time of the velocity term (the paper's ``Delta t`` in eq. 6).
        velocity_term: ``"closing"`` (default, a crowd-safety rule) uses
            ``v_ij = v max(cos, 0)``, so a cell behind a moving robot gets no bonus from its
            speed and braking never lowers any ``h`` under the quasi-static model;
            ``"signed"`` is eq. 6 as written (``v cos``).
        occupancy_threshold: dimensionless, in ``[0, 1)``: a costmap value above it is an
            occupied cell.
        grid: the costmap geometry (:class:`~cbfqp.grid.GridSpec`, cells of metres).

    ``r_min = 0.35`` is tuned (the paper's starting value is 0.3; ``docs/conventions.md``), on
    seeds that the evaluation never uses; the figures are in docs/design.md.
    """

    r_min: float = 0.35
    r_max: float = 2.0
    robot_radius: float = 0.2
    t_h: float = 0.3
    velocity_term: str = "closing"
    occupancy_threshold: float = 0.5
    grid: GridSpec = field(default_factory=GridSpec)

    def __post_init__(self) -> None:
        validate_fields(self, _BARRIER_SPECS)
        if self.r_max < self.r_min:
            raise ValueError(f"Barrier.r_max must be >= r_min = {self.r_min} m, got {self.r_max}")
        if self.robot_radius > self.r_min:
            raise ValueError(
                f"Barrier.robot_radius must be <= r_min = {self.r_min} m (the safe distance "
                f"from the robot centre includes the robot), got {self.robot_radius}"
            )


@dataclass(frozen=True)
class Condition:
    """The rows of the QP: the discrete CBF condition (paper eq. 8) and its crowd-safety rules.

    ``h_next_ij(a) - h_ij >= -alpha * h_ij - eps`` (m) for ``h_ij >= 0``, with slack
    ``eps >= 0`` (m; :class:`Objective`) and ``h_next`` the world model's prediction one
    control period ``dt`` ahead under action ``a``. ``h_ij < 0`` follows ``unsafe_cells``.

    Attributes:
        alpha: dimensionless, ``0 < alpha <= 1``: the largest fraction of ``h`` one step may
            use up.
        dt: s, ``> 0``: the control period used by the world model.
        unsafe_cells: a crowd-safety rule: ``"no_worse"`` (default) asks a cell with ``h < 0``
            only not to get worse (``h_next >= h``); ``"paper"`` asks it to grow by
            ``alpha |h|`` (eq. 8 as written), which a robot at rest cannot do, so its QP turns
            infeasible and the relaxed optimum drove on.
        distance_floor: a crowd-safety rule: an extra row per cell on ``h0 = r - r_min``
            (eq. 6 without the velocity term), on ``"moving"`` cells (default: occupied now
            but not in every earlier frame) and every cell inside ``r_min`` (the contact rule:
            such a cell may not come closer), on ``"all"`` cells, or ``"off"`` (the paper); see
            :func:`cbfqp.world_model.floor_cells` for why two robots that both trade distance
            for braking collide without it.

    The crowd-safety rules (these two, ``Barrier.velocity_term`` and ``Solve.stop_check``)
    depart from the paper; each was added because the paper's formulation let robots of a
    crowd (``circle_crossing``) collide (docs/design.md has the figures);
    :func:`cbfqp.presets.paper` restores the paper's.
    """

    alpha: float = 0.3
    dt: float = DT
    unsafe_cells: str = "no_worse"
    distance_floor: str = "moving"

    def __post_init__(self) -> None:
        validate_fields(self, _CONDITION_SPECS)


@dataclass(frozen=True)
class Objective:
    """The QP's objective and slack (``cbfqp.qp``): ``||W (a - a_nom)||^2 + rho eps + mu eps^2``.

    The objective is dimensionless, computed on the values in m/s, rad/s and m; the weights
    carry no unit. ``eps`` is bounded by ``[0, slack_max]``.

    Attributes:
        action_weights: ``(w_v, w_w)``, both ``> 0``: ``W = diag(action_weights)``. The default
            ``(1, 0.1)`` departs from the paper's equal weights: with equal weights the
            cheapest repair is braking, so a robot facing an obstacle stops and waits; a low
            weight on ``w`` makes turning cheap, so it steers around (tuned on seeds that the
            evaluation never uses; ``docs/conventions.md``, docs/design.md).
        slack_weight: ``rho > 0``, the linear exact penalty: the slack is zero whenever the
            linearised conditions are feasible and every multiplier is below ``rho``;
            ``1e3`` is the smallest weight that was exact on the measured QPs (docs/design.md).
        slack_quadratic: ``mu > 0``, small: keeps ``P`` positive definite and well
            conditioned (a stiff quadratic slack weight makes OSQP miss the exact solution);
            ``mu = 1`` gives ``P = 2 diag(w_v^2, w_w^2, 1)``.
        slack_max: m, ``> 0``: the cap on ``eps`` (a finite cap keeps every backend's bound
            handling simple; any needed slack is below ``r_max + r_min + v_max * t_h`` plus
            linearisation error, far below the cap).
    """

    action_weights: tuple[float, float] = (1.0, 0.1)
    slack_weight: float = 1.0e3
    slack_quadratic: float = 1.0
    slack_max: float = 1.0e3

    def __post_init__(self) -> None:
        validate_fields(self, _OBJECTIVE_SPECS)


@dataclass(frozen=True)
class Solve:
    """How the QP is solved and its solution accepted (``cbfqp.safety_filter``).

    Attributes:
        solver: the backend tried first (:mod:`cbfqp.solvers`); daqp, because it is exact
            (dual active set) and the fastest on these tiny QPs.
        fallback_solvers: then each of these in turn when one raises or finds nothing: PIQP
            (proximal interior point, another algorithm family) and Clarabel (interior
            point); OSQP (first order) is not in the chain (docs/design.md). When every one
            fails the filter returns the documented stop action
            ``(clip(0, v_min, v_max), clip(w_nom))`` with status ``"fallback"``: under the
            quasi-static model ``v = 0`` keeps every obstacle at its current distance.
        prune: drop the rows that hold for every action in the box (exact: the solution does
            not change).
        relinearize_rounds: 0-3, the most extra rounds of adaptive re-linearisation: a robot
            whose solution still violates the nonlinear condition is re-linearised there and
            re-solved inside a trust region, keeping its round of lowest violation; each round
            costs model predictions and solves (docs/design.md for the default 2); the paper's
            formulation has none.
        feasibility_tol: m, ``>= 0``: what ``"optimal"`` means: the slack is at most this and
            every nonlinear condition holds within it at the returned action (else
            ``"relaxed"``); a nominal action is kept unchanged only if every nonlinear
            condition holds with margin ``>= 0``.
        stop_check: a crowd-safety rule (not in the paper): compare a violating solution with
            the stop actions under the nonlinear condition, and turn a stopped robot towards
            ``w_nom`` (:mod:`cbfqp.safety_filter`, step 4).
    """

    solver: str = "daqp"
    fallback_solvers: tuple[str, ...] = ("piqp", "clarabel")
    prune: bool = True
    relinearize_rounds: int = 2
    feasibility_tol: float = 1.0e-6
    stop_check: bool = True

    def __post_init__(self) -> None:
        validate_fields(self, _SOLVE_SPECS)

    @functools.cached_property
    def chain(self) -> tuple[str, ...]:
        """``solver`` followed by the fallbacks, without duplicates."""
        return tuple(dict.fromkeys((self.solver, *self.fallback_solvers)))


@dataclass(frozen=True)
class Reward:
    """The CBF reward (paper IV-B, :mod:`cbfqp.reward`): ``r_c = -L_sigma(a_nom) <= 0``.

    ``L_sigma`` is the initial value of the augmented Lagrangian (eq. 9); all dimensionless.

    Attributes:
        lambda0: ``>= 0``, every initial multiplier.
        sigma0: ``> 0``, the initial penalty.
        gamma: ``> 0``, the dynamics normalisation.
    """

    lambda0: float = 1.0
    sigma0: float = 1.0
    gamma: float = 1.0

    def __post_init__(self) -> None:
        validate_fields(self, _REWARD_SPECS)


@dataclass(frozen=True)
class FilterConfig:
    """All parameters of the costmap CBF safety filter, as parts (module docstring); frozen and
    hashable. ``FilterConfig()`` is the crowd-safe default; :mod:`cbfqp.presets` has the
    others.

    Library code reads the parts (``config.barrier.r_min``); there are no flat aliases, so a
    field has one name. A flat name read here raises an ``AttributeError`` that names its part.
    :meth:`override` (flat names, for code) and :meth:`from_flat` / :meth:`to_flat` (the stored
    form) route each flat name to its part.

    >>> from cbfqp.config import Barrier, FilterConfig, Solve
    >>> config = FilterConfig(barrier=Barrier(r_min=0.3), solve=Solve(relinearize_rounds=0))
    >>> config.barrier.r_min, config.solve.chain
    (0.3, ('daqp', 'piqp', 'clarabel'))
    >>> config == FilterConfig().override(r_min=0.3, relinearize_rounds=0)
    True
    >>> FilterConfig.from_flat(config.to_flat()) == config
    True
    """

    barrier: Barrier = field(default_factory=Barrier)
    condition: Condition = field(default_factory=Condition)
    objective: Objective = field(default_factory=Objective)
    solve: Solve = field(default_factory=Solve)
    reward: Reward = field(default_factory=Reward)
    bounds: ActionBounds = field(default_factory=ActionBounds)

    def __post_init__(self) -> None:
        validate_fields(self, _CONFIG_SPECS)

    def __hash__(self) -> int:
        """The hash of the parts, computed once (a config is hashed on every cached lookup of
        the filter's hot path, and its fields never change)."""
        cached = self.__dict__.get("_hash")
        if cached is None:
            cached = self.__dict__["_hash"] = hash(
                tuple(getattr(self, f.name) for f in fields(self))
            )
        return cached

    def __getstate__(self) -> dict[str, Any]:
        # the fields only: a str hash differs between processes (PYTHONHASHSEED)
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def __getattr__(self, name: str) -> Any:
        # only reached for a missing attribute: name the part of a flat field
        route = FLAT_FIELDS.get(name)
        if route is None or route[0] is None:
            raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")
        part, key = route
        raise AttributeError(f"FilterConfig has no field {name!r}: it is config.{part}.{key}")

    def override(self, **flat: Any) -> FilterConfig:
        """A copy with the fields named by their flat names (:data:`FLAT_FIELDS`) replaced,
        each routed to its part, e.g. ``config.override(r_min=0.3, relinearize_rounds=0)``.

        Raises:
            TypeError: an unknown name.
            ValueError: an invalid value (naming the part and field).
        """
        unknown = sorted(set(flat) - set(FLAT_FIELDS))
        if unknown:
            raise TypeError(
                f"FilterConfig has no field(s) {unknown}; the flat names are {list(FLAT_FIELDS)}"
            )
        changes: dict[str, dict[str, Any]] = {}
        top: dict[str, Any] = {}
        for name, value in flat.items():
            part, key = FLAT_FIELDS[name]
            if part is None:
                top[key] = value
            else:
                changes.setdefault(part, {})[key] = value
        parts = {part: dataclasses.replace(getattr(self, part), **c) for part, c in changes.items()}
        return dataclasses.replace(self, **parts, **top)

    @classmethod
    def from_flat(cls, flat: Mapping[str, Any]) -> FilterConfig:
        """The config of a flat mapping (the stored form, module docstring): names of
        :data:`FLAT_FIELDS`, a missing one at its default (a file of an older config lacks the
        newer fields); ``grid`` and ``bounds`` as a :class:`GridSpec` / :class:`ActionBounds`
        or a mapping of their fields, lists for tuples.

        Raises:
            ValueError: not a mapping, an unknown name, or an invalid value (naming it).
        """
        if not isinstance(flat, Mapping):
            raise ValueError(f"a flat FilterConfig must be a mapping, got {flat!r}")
        unknown = sorted(set(flat) - set(FLAT_FIELDS))
        if unknown:
            raise ValueError(
                f"unknown FilterConfig field(s) {unknown}; the flat names are {list(FLAT_FIELDS)}"
            )
        values = dict(flat)
        for name, kind in (("grid", GridSpec), ("bounds", ActionBounds)):
            value = values.get(name)
            if isinstance(value, Mapping):
                try:
                    values[name] = kind(**value)
                except TypeError as exc:  # unknown or missing fields
                    raise ValueError(f"FilterConfig {name} {dict(value)!r}: {exc}") from None
        return cls().override(**values)

    def to_flat(self) -> dict[str, Any]:
        """The flat form (module docstring): :data:`FLAT_FIELDS` order, ``grid`` and ``bounds``
        as dicts, tuples as tuples (what ``dataclasses.asdict`` of the flat config gave);
        :meth:`from_flat` reads it back to an equal config."""
        out: dict[str, Any] = {}
        for name, (part, key) in FLAT_FIELDS.items():
            value = getattr(self if part is None else getattr(self, part), key)
            out[name] = dataclasses.asdict(value) if dataclasses.is_dataclass(value) else value
        return out


FLAT_FIELDS: Mapping[str, tuple[str | None, str]] = MappingProxyType(
    {
        "r_min": ("barrier", "r_min"),
        "r_max": ("barrier", "r_max"),
        "robot_radius": ("barrier", "robot_radius"),
        "t_h": ("barrier", "t_h"),
        "alpha": ("condition", "alpha"),
        "dt": ("condition", "dt"),
        "bounds": (None, "bounds"),
        "grid": ("barrier", "grid"),
        "occupancy_threshold": ("barrier", "occupancy_threshold"),
        "action_weights": ("objective", "action_weights"),
        "slack_weight": ("objective", "slack_weight"),
        "slack_quadratic": ("objective", "slack_quadratic"),
        "slack_max": ("objective", "slack_max"),
        "solver": ("solve", "solver"),
        "fallback_solvers": ("solve", "fallback_solvers"),
        "prune": ("solve", "prune"),
        "relinearize_rounds": ("solve", "relinearize_rounds"),
        "feasibility_tol": ("solve", "feasibility_tol"),
        "alm_lambda0": ("reward", "lambda0"),
        "alm_sigma0": ("reward", "sigma0"),
        "alm_gamma": ("reward", "gamma"),
        "velocity_term": ("barrier", "velocity_term"),
        "unsafe_cells": ("condition", "unsafe_cells"),
        "distance_floor": ("condition", "distance_floor"),
        "stop_check": ("solve", "stop_check"),
    }
)
"""Flat name of the stored form -> ``(part, field)`` (part None: a field of FilterConfig
itself), in the order the stored form lists them."""

_NONNEGATIVE_M = Interval(0.0, unit="m")
_POSITIVE_M = Interval(0.0, low_open=True, unit="m")
_POSITIVE = Interval(0.0, low_open=True)

# Every part's field checks (``validate_fields`` needs an entry for each field). A field of
# str choices gets ``Choice(("a", "b"))``; checks across fields live in ``__post_init__``.
_BARRIER_SPECS: Mapping[str, Spec] = {
    "r_min": Real(_NONNEGATIVE_M),
    "r_max": Real(_POSITIVE_M),
    "robot_radius": Real(_POSITIVE_M),
    "t_h": Real(Interval(0.0, unit="s")),
    "velocity_term": Choice(("closing", "signed")),
    "occupancy_threshold": Real(Interval(0.0, 1.0, high_open=True)),
    "grid": Instance(GridSpec),
}
_CONDITION_SPECS: Mapping[str, Spec] = {
    "alpha": Real(Interval(0.0, 1.0, low_open=True)),
    "dt": Real(Interval(0.0, low_open=True, unit="s")),
    "unsafe_cells": Choice(("no_worse", "paper")),
    "distance_floor": Choice(("moving", "all", "off")),
}
_OBJECTIVE_SPECS: Mapping[str, Spec] = {
    "action_weights": RealTuple(_POSITIVE, length=2),
    "slack_weight": Real(_POSITIVE),
    "slack_quadratic": Real(_POSITIVE),
    "slack_max": Real(_POSITIVE_M),
}
_SOLVE_SPECS: Mapping[str, Spec] = {
    "solver": Choice(),
    "fallback_solvers": Names(),
    "prune": Instance(bool),
    "relinearize_rounds": Int(Interval(0, 3)),
    "feasibility_tol": Real(_NONNEGATIVE_M),
    "stop_check": Instance(bool),
}
_REWARD_SPECS: Mapping[str, Spec] = {
    "lambda0": Real(Interval(0.0)),
    "sigma0": Real(_POSITIVE),
    "gamma": Real(_POSITIVE),
}
_CONFIG_SPECS: Mapping[str, Spec] = {
    "barrier": Instance(Barrier),
    "condition": Instance(Condition),
    "objective": Instance(Objective),
    "solve": Instance(Solve),
    "reward": Instance(Reward),
    "bounds": Instance(ActionBounds),
}
