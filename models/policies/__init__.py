"""Navigation policies behind one protocol (:class:`models.policies.base.Policy`), by name.

:data:`POLICIES` is the one registry of policies: the method registry
(:mod:`models.experiments.methods`), and through it the CLI, builds policies only with
:func:`make_policy`, so a new policy plugs in by adding its class here (and a method naming it
there).
"""

from __future__ import annotations

from typing import Any

from models.policies.base import Policy
from models.policies.go_to_goal import GoToGoalPolicy
from models.policies.orca import ORCAPolicy

__all__ = ["POLICIES", "Policy", "make_policy"]

POLICIES: dict[str, type[Policy]] = {"goal": GoToGoalPolicy, "orca": ORCAPolicy}
"""Policy name -> class: ``goal`` go-to-goal (observation only, no avoidance), ``orca`` ORCA
(privileged: reads the simulator's true state)."""


def make_policy(name: str, **kwargs: Any) -> Policy:
    """A new policy of the registered class ``name``, built with ``kwargs``.

    Raises:
        ValueError: ``name`` is not in :data:`POLICIES`; the message lists the known names.
    """
    if name not in POLICIES:
        raise ValueError(f"unknown policy {name!r}; known policies: {', '.join(POLICIES)}")
    return POLICIES[name](**kwargs)
