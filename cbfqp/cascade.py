"""Safety filters in series: each stage filters the action the previous stage returned.

:meth:`CascadeFilter.paper_with_backstop` is the configuration the evaluation runs as
``goal+cbf``: the paper's formulation first (:meth:`FilterConfig.paper`: signed velocity term,
``(1 - alpha) h`` on every cell, no distance floor, no stop check, ``r_min`` 0.35 m), then
the crowd-safe rules of the default :class:`FilterConfig` with a smaller safe distance
(``r_min`` 0.30 m) as a backstop. The first stage slides along static obstacles inside its
margin when its QP turns infeasible, which is what gets robots around them; the backstop
leaves such actions alone as long as they keep 0.30 m and the crowd-safe conditions, and stops
the mutual closing-in of robots that the paper's formulation allows (``docs/design.md``, "Crowd
safety with the paper's success", has the figures that decided it).

:meth:`CascadeFilter.lean` is the least-intervening configuration, for a nominal policy that
already avoids other robots and obstacles (ORCA, ``orca+cbf-lean``): both stages without the
velocity term (``t_h = 0``) and at ``r_min`` 0.28 m; the paper stage at ``alpha = 1`` (each
step only has to end outside ``r_min``), the crowd-safe backstop at ``alpha = 0.5`` (the
largest for which its distance floor keeps two robots apart). The paper's cascade keeps margins
that such a policy does not need, and its robots wait (``docs/practitioner_layers.md``).
``r_min`` 0.28 m is the robot radius (0.2 m) plus half a cell's diagonal (0.071 m) and a little:
the obstacle may lie anywhere in an occupied cell. At 0.25 m go-to-goal collided behind it.

The merged :class:`~cbfqp.safety_filter.FilterResult`, per robot:

* ``action``, the dense grids (``h``, ``margin``, ...) and ``objective``: the last stage's
  (the grids under the last stage's barrier, the objective of its own QP);
* ``nominal``, ``projected`` and ``r_c``: the first stage's (``r_c`` judges the policy's
  nominal action under the first stage's conditions);
* ``status``, ``slack``, ``solver``, residuals and ``num_rows``: those of the last stage that
  changed the action (status not ``"unchanged"``), else the first stage's;
* ``velocity_clipped`` and ``contact``: any stage's; times and iterations: summed.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from cbfqp.config import FilterConfig
from cbfqp.exceptions import InputError
from cbfqp.safety_filter import FilterResult, SafetyFilter
from cbfqp.world_model import WorldModel

#: m, safe distance of the backstop stage of :meth:`CascadeFilter.paper_with_backstop`
BACKSTOP_R_MIN = 0.30
#: m, safe distance of both stages of :meth:`CascadeFilter.lean`: robot radius plus half a
#: cell's diagonal and a little (module docstring; docs/practitioner_layers.md)
LEAN_R_MIN = 0.28
_DECIDED = ("status", "slack", "solver", "primal_residual", "dual_residual", "num_rows")
_SUMMED = ("solve_time_s", "iterations")


class CascadeFilter:
    """Stages of :class:`SafetyFilter` in series (module docstring).

    Args:
        stages: the filters, applied in this order: a list or tuple of at least one object with
            a ``filter(obs, action)`` method (a :class:`SafetyFilter` or a
            :class:`CascadeFilter`); :class:`~cbfqp.exceptions.InputError` (a ValueError)
            otherwise.

    Attributes:
        stages: the filters, as a tuple.
    """

    def __init__(self, stages: Sequence[SafetyFilter]) -> None:
        if not isinstance(stages, list | tuple):
            raise InputError(
                f"CascadeFilter stages must be a list or tuple of filters, got "
                f"{type(stages).__name__}"
            )
        if len(stages) == 0:
            raise InputError("CascadeFilter needs at least one stage")
        bad = [
            f"{k}: {type(stage).__name__}"
            for k, stage in enumerate(stages)
            if not callable(getattr(stage, "filter", None))
        ]
        if bad:
            raise InputError(
                f"CascadeFilter stages must be filters (SafetyFilter, CascadeFilter), got "
                f"{', '.join(bad)}"
            )
        self.stages = tuple(stages)

    @classmethod
    def paper_with_backstop(
        cls,
        world_models: tuple[WorldModel, WorldModel] | None = None,
        backstop_r_min: float = BACKSTOP_R_MIN,
    ) -> CascadeFilter:
        """The paper's formulation, then the default crowd-safe rules at ``backstop_r_min``
        (m). ``world_models``: one per stage (default: a quasi-static model each)."""
        first, second = _two_models(world_models)
        return cls(
            [
                SafetyFilter(FilterConfig.paper(), first),
                SafetyFilter(FilterConfig(r_min=backstop_r_min), second),
            ]
        )

    @classmethod
    def lean(
        cls, world_models: tuple[WorldModel, WorldModel] | None = None, r_min: float = LEAN_R_MIN
    ) -> CascadeFilter:
        """The least-intervening cascade (module docstring) at safe distance ``r_min`` (m):
        ``FilterConfig.paper(r_min, t_h=0, alpha=1)``, then ``FilterConfig(r_min, t_h=0,
        alpha=0.5)``. ``world_models``: one per stage (default: a quasi-static model each)."""
        first, second = _two_models(world_models)
        return cls(
            [
                SafetyFilter(FilterConfig.paper(r_min=r_min, t_h=0.0, alpha=1.0), first),
                SafetyFilter(FilterConfig(r_min=r_min, t_h=0.0, alpha=0.5), second),
            ]
        )

    @property
    def config(self) -> FilterConfig:
        """The first stage's config (its ``r_c`` and nominal projection are the result's)."""
        return self.stages[0].config

    def __call__(self, obs: Mapping[str, Any], action: Any) -> FilterResult:
        return self.filter(obs, action)

    def filter(self, obs: Mapping[str, Any], action: Any) -> FilterResult:
        """Filter nominal action(s) ``[2]`` or ``[N, 2]`` (m/s, rad/s) through every stage.

        ``obs`` as for :meth:`SafetyFilter.filter`; returns the merged :class:`FilterResult`
        (module docstring), unbatched for an unbatched ``obs``."""
        results = []
        for stage in self.stages:
            results.append(stage.filter(obs, action))
            action = results[-1].action
        if len(results) == 1:
            return results[0]
        first, last = results[0], results[-1]
        single = isinstance(first.status, str)
        statuses = np.array([[r.status] if single else r.status for r in results], dtype=object)
        changed = statuses != "unchanged"
        # per robot: the last stage that changed the action, else the first
        decided = np.where(changed.any(axis=0), len(results) - 1 - changed[::-1].argmax(0), 0)
        robots = np.arange(decided.size)
        fields = dict(last.__dict__)  # raw: keeps the dense grids deferred
        for name in _DECIDED:
            stacked = np.array([np.atleast_1d(getattr(r, name)) for r in results], dtype=object)
            picked = stacked[decided, robots]
            if name in ("status", "solver"):
                fields[name] = str(picked[0]) if single else [str(v) for v in picked]
            else:
                values = np.asarray(picked.tolist(), dtype=np.asarray(getattr(last, name)).dtype)
                fields[name] = values[0] if single else values
        for name in _SUMMED:
            fields[name] = sum(np.asarray(getattr(r, name)) for r in results)
        for name in ("velocity_clipped", "contact"):
            fields[name] = np.logical_or.reduce([np.asarray(getattr(r, name)) for r in results])
        fields["nominal"], fields["projected"], fields["r_c"] = (
            first.nominal, first.projected, first.r_c,
        )  # fmt: skip
        fields["filter_time_s"] = sum(r.filter_time_s for r in results)
        return FilterResult(**fields)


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
