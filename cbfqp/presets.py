"""Named configurations of the filter, and the one table of safety layers by name.

Filter configs:

* :func:`crowd_safe`: ``FilterConfig()``, the default: the paper's formulation with the
  crowd-safety rules (``Barrier.velocity_term``, ``Condition.unsafe_cells``,
  ``Condition.distance_floor``, ``Solve.stop_check``; :mod:`cbfqp.config`).
* :func:`paper`: the paper's formulation (eqs. 6-8): signed velocity term, ``(1 - alpha) h`` on
  every cell, no distance floor, no stop check; every other field as in ``FilterConfig()``.
* :func:`braking`: a braking horizon for a real robot whose driver (a person, or a policy that
  never met the filter) may already be too fast: ``crowd_safe(t_h=BRAKING_T_H, alpha=1,
  unsafe_cells="paper")``, so every step must end with ``h_next >= 0`` whatever the measured
  speed was (``cbfqp replay``'s default).

Both take overrides by their flat names (``paper(r_min=0.28, relinearize_rounds=0)``), each
routed to its part (:meth:`FilterConfig.override <cbfqp.config.FilterConfig.override>`).

Cascades (:class:`~cbfqp.cascade.CascadeFilter`, two stages each; ``world_models`` is None, a
quasi-static model per stage, or a pair, one per stage):

* :func:`paper_with_backstop`, what the evaluation runs as ``goal+cbf``: :func:`paper`, then
  the crowd-safe rules of ``FilterConfig()`` at ``r_min = BACKSTOP_R_MIN`` (0.30 m):
  ``crowd_safe(r_min=BACKSTOP_R_MIN)``.
* :func:`lean`, the least-intervening cascade, for a nominal policy that already avoids other
  robots and obstacles (``orca+cbf-lean``): ``paper(r_min, t_h=0, alpha=1)``, then
  ``crowd_safe(r_min, t_h=0, alpha=0.5)``, at ``r_min = LEAN_R_MIN`` (0.28 m: the robot
  radius 0.2 m, half a 0.1 m cell's diagonal, 0.071 m, and a little).

Safety layers by name (:data:`LAYERS`, :func:`build_layer`): ``"single"`` (one
:class:`~cbfqp.safety_filter.SafetyFilter`), ``"cascade"`` (:func:`paper_with_backstop`) and
``"lean"`` (:func:`lean`). These are the names training runs store (``TrainConfig.layer`` of
``models.rl.train``); the evaluation's layer names (``models.experiments.methods``) are built
from them. ``docs/design.md`` has the figures that chose each preset.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

from cbfqp.cascade import CascadeFilter
from cbfqp.config import FilterConfig
from cbfqp.exceptions import InputError
from cbfqp.safety_filter import SafetyFilter
from cbfqp.world_model import QuasiStaticModel, WorldModel

__all__ = [
    "BACKSTOP_R_MIN",
    "BRAKING_T_H",
    "LAYERS",
    "LEAN_R_MIN",
    "LayerPreset",
    "braking",
    "build_layer",
    "crowd_safe",
    "lean",
    "paper",
    "paper_with_backstop",
]

#: m, safe distance of the backstop stage of :func:`paper_with_backstop`
BACKSTOP_R_MIN = 0.30
#: m, safe distance of both stages of :func:`lean`: robot radius plus half a cell's diagonal
#: and a little (module docstring)
LEAN_R_MIN = 0.28

#: s, look-ahead of :func:`braking`: head-on, the speed towards an obstacle at centre distance
#: ``r`` is bounded by ``(r - r_min) / (dt + t_h)`` (m/s), 0.29 m/s at 0.5 m clearance from
#: a 0.2 m robot (``r`` = 0.7 m, ``dt`` = 0.1 s)
BRAKING_T_H = 1.1

_PAPER_RULES: Mapping[str, Any] = MappingProxyType(
    {
        "velocity_term": "signed",
        "unsafe_cells": "paper",
        "distance_floor": "off",
        "stop_check": False,
    }
)


def crowd_safe(**overrides: Any) -> FilterConfig:
    """``FilterConfig()`` (the crowd-safe default, module docstring) with ``overrides`` by their
    flat names (e.g. ``r_min=0.3``), each routed to its part. Raises ``ValueError`` (naming
    the part and field) for an invalid value, ``TypeError`` for an unknown name."""
    return FilterConfig().override(**overrides)


def paper(**overrides: Any) -> FilterConfig:
    """The paper's formulation (module docstring) as a :class:`FilterConfig`; ``overrides``
    replace any field by its flat name (e.g. ``relinearize_rounds=0`` for the single
    linearisation), each routed to its part. Raises ``ValueError`` (naming the part and
    field) for an invalid value, ``TypeError`` for an unknown name."""
    return FilterConfig().override(**(dict(_PAPER_RULES) | overrides))


def braking(**overrides: Any) -> FilterConfig:
    """The braking-horizon preset (module docstring): ``t_h = BRAKING_T_H`` s, ``alpha = 1``
    and ``unsafe_cells = "paper"``, so ``required_next(h) = 0`` on every cell: each step must
    end with every obstacle outside ``r_min + v t_h`` along the closing direction, a bound on
    the speed that the measured speed cannot loosen (under ``"no_worse"`` a robot that is
    already too fast only has to get no worse). The distance floor and the contact rule are
    the default's. ``overrides`` as :func:`crowd_safe`."""
    rules = {"t_h": BRAKING_T_H, "alpha": 1.0, "unsafe_cells": "paper"}
    return FilterConfig().override(**(rules | overrides))


def paper_with_backstop(
    world_models: tuple[WorldModel, WorldModel] | None = None,
    backstop_r_min: float = BACKSTOP_R_MIN,
) -> CascadeFilter:
    """:func:`paper`, then ``crowd_safe(r_min=backstop_r_min)`` (m) as a backstop.
    ``world_models``: one per stage (default: a quasi-static model each); :class:`InputError`
    unless None or a pair of world models, ``ValueError`` for an invalid ``backstop_r_min``."""
    first, second = _two_models(world_models)
    return CascadeFilter(
        [
            SafetyFilter(paper(), first),
            SafetyFilter(crowd_safe(r_min=backstop_r_min), second),
        ]
    )


def lean(
    world_models: tuple[WorldModel, WorldModel] | None = None, r_min: float = LEAN_R_MIN
) -> CascadeFilter:
    """The least-intervening cascade at safe distance ``r_min`` (m): ``paper(r_min=r_min,
    t_h=0, alpha=1)``, then ``crowd_safe(r_min=r_min, t_h=0, alpha=0.5)``. ``world_models``
    and errors as for :func:`paper_with_backstop`."""
    first, second = _two_models(world_models)
    return CascadeFilter(
        [
            SafetyFilter(paper(r_min=r_min, t_h=0.0, alpha=1.0), first),
            SafetyFilter(crowd_safe(r_min=r_min, t_h=0.0, alpha=0.5), second),
        ]
    )


@dataclass(frozen=True)
class LayerPreset:
    """A named safety layer of :data:`LAYERS`.

    Attributes:
        build: ``(world_model, config) -> layer``; see :func:`build_layer` for the arguments.
        takes_config: whether ``build`` takes a :class:`FilterConfig` (else it must be None).
        description: one line for the command-line help.
    """

    build: Callable[[WorldModel | None, FilterConfig | None], SafetyFilter | CascadeFilter]
    takes_config: bool
    description: str


def _single(world_model: WorldModel | None, config: FilterConfig | None) -> SafetyFilter:
    return SafetyFilter(config, world_model=world_model)


def _cascade(
    build: Callable[[tuple[WorldModel, WorldModel] | None], CascadeFilter],
) -> Callable[[WorldModel | None, FilterConfig | None], CascadeFilter]:
    """The :class:`LayerPreset` builder of a two-stage cascade preset ``build``: the world
    model drives the first stage, the backstop keeps the quasi-static model (under which
    stopping never brings an obstacle closer)."""

    def make(world_model: WorldModel | None, config: FilterConfig | None) -> CascadeFilter:
        if world_model is None:
            return build(None)
        return build((world_model, QuasiStaticModel()))

    return make


LAYERS: Mapping[str, LayerPreset] = MappingProxyType(
    {
        "single": LayerPreset(
            _single, True, "one SafetyFilter (default config: the crowd-safe FilterConfig())"
        ),
        "cascade": LayerPreset(
            _cascade(paper_with_backstop),
            False,
            "the paper's formulation, then the crowd-safe backstop at 0.30 m (goal+cbf)",
        ),
        "lean": LayerPreset(
            _cascade(lean),
            False,
            "the least-intervening cascade at 0.28 m, for a policy that already avoids (ORCA)",
        ),
    }
)
"""Safety-layer name -> :class:`LayerPreset` (module docstring)."""


def build_layer(
    name: str, world_model: WorldModel | None = None, config: FilterConfig | None = None
) -> SafetyFilter | CascadeFilter:
    """The safety layer ``name`` of :data:`LAYERS`.

    Args:
        name: ``"single"``, ``"cascade"`` or ``"lean"``.
        world_model: the model of the single filter, or of a cascade's first stage (its
            backstop keeps a :class:`QuasiStaticModel`); None: quasi-static throughout.
        config: the single filter's config (None: ``FilterConfig()``); a cascade's stages have
            theirs, so it must be None there.

    Raises:
        InputError: (a ValueError) an unknown ``name``, or a ``config`` for a cascade.
    """
    preset = LAYERS.get(name)
    if preset is None:
        raise InputError(f"unknown safety layer kind {name!r}: one of {', '.join(LAYERS)}")
    if config is not None and not preset.takes_config:
        raise InputError(f"safety layer {name!r} has fixed stage configs; give no config")
    return preset.build(world_model, config)


def _two_models(
    world_models: tuple[WorldModel, WorldModel] | None,
) -> tuple[WorldModel | None, WorldModel | None]:
    """The two stages' world models (None: each stage's default); :class:`InputError` unless
    ``world_models`` is None or a pair (each model is checked by :class:`SafetyFilter`)."""
    if world_models is None:
        return None, None
    if not isinstance(world_models, list | tuple) or len(world_models) != 2:
        raise InputError(
            "world_models must be None or a pair (first stage's, second stage's), got "
            f"{type(world_models).__name__} {world_models!r:.80}"
        )
    return world_models[0], world_models[1]
