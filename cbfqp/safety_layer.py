"""The safety-layer protocol: what the env wrappers and the evaluation need from a safety layer.

A safety layer sits between a policy and the robots: given a batch of observations and the
policy's nominal actions it returns the actions the robots execute. The costmap CBF filter
(:class:`cbfqp.SafetyFilter`) is one; a reactive layer (a braking limiter, a time-to-collision
scaler) plugs into the same wrappers (:mod:`cbfqp.wrappers`, keyword ``layer``) and the same
evaluation by implementing :class:`SafetyLayer`. Both are structural
(:class:`typing.Protocol`): no base class to inherit.

Batch layout (``docs/conventions.md``): ``obs`` is a mapping with ``costmap`` float32
``[N, K, H, W]`` (robot-centric occupancy, oldest frame first) and ``velocity`` ``[N, 2]``
(current ``v`` m/s, ``w`` rad/s), other keys allowed and ignored; ``action`` is ``[N, 2]``
nominal ``(v, w)`` in m/s and rad/s.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = ["SafetyLayer", "SafetyLayerResult"]


@runtime_checkable
class SafetyLayerResult(Protocol):
    """What a safety layer returns for a batch of ``N`` robots (fields read-only).

    ``intervened`` counts as a change only what the layer decided (``status != "unchanged"``);
    projecting a nominal action outside the action box onto it is not an intervention.
    """

    @property
    def action(self) -> np.ndarray:
        """``[N, 2]`` the actions to execute ``(v m/s, w rad/s)``, inside the action box."""
        ...

    @property
    def nominal(self) -> np.ndarray:
        """``[N, 2]`` the nominal actions as given ``(v m/s, w rad/s)``, before any projection."""
        ...

    @property
    def status(self) -> list[str]:
        """``[N]`` what the layer did per robot; ``"unchanged"`` when it kept the action."""
        ...

    @property
    def intervened(self) -> np.ndarray:
        """``[N]`` bool: the layer changed the robot's action (``status != "unchanged"``)."""
        ...

    @property
    def r_c(self) -> np.ndarray:
        """``[N]`` safety reward (dimensionless, <= 0; 0 for a safe nominal action inside the
        box), added to the policy's reward by the wrappers' ``cbf_reward_weight``; a layer
        without one returns zeros."""
        ...

    @property
    def slack(self) -> np.ndarray:
        """``[N]`` how far the layer had to relax its own constraint (m, >= 0); zeros for a
        layer without a relaxation."""
        ...


@runtime_checkable
class SafetyLayer(Protocol):
    """A safety layer: ``filter(obs, action)`` for a batch (module docstring)."""

    def filter(self, obs: Mapping[str, Any], action: Any) -> SafetyLayerResult:
        """The safe actions for nominal ``action [N, 2]`` (m/s, rad/s) given the batch ``obs``."""
        ...
