"""Safety filters in series: each stage filters the action the previous stage returned.

The named cascades (the paper's formulation with a crowd-safe backstop, the lean one) are in
:mod:`cbfqp.presets`.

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
