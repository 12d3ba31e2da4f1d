"""Per-robot reward of the navigation task.

For each robot that was still active at the start of the step (robots already done get 0):

- ``progress  = progress_weight * (d_prev - d_now)`` with ``d`` the centre-to-goal distance (m);
- ``arrival   = arrival_bonus`` on the step the robot reaches its goal;
- ``collision = -collision_penalty`` on the step the robot touches a robot, obstacle or wall;
- ``proximity = -proximity_weight * (1 - c / proximity_threshold_m)`` when the clearance ``c``
  (surface distance to the nearest obstacle, wall or other robot, m) is below the threshold
  (so the term lies in ``[-proximity_weight, 0]``, clipped at the threshold and at contact).

The robot's reward is the sum of the four terms; each term is reported separately.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np

REWARD_TERMS: tuple[str, ...] = ("progress", "arrival", "collision", "proximity")


@dataclass(frozen=True)
class RewardConfig:
    """Reward weights (all non-negative).

    Attributes:
        progress_weight: reward per metre of decrease of the goal distance (1/m).
        arrival_bonus: one-off reward on reaching the goal.
        collision_penalty: one-off penalty (subtracted) on a collision.
        proximity_threshold_m: clearance (m) below which the proximity penalty applies.
        proximity_weight: largest proximity penalty per step (at contact).
    """

    progress_weight: float = 1.0
    arrival_bonus: float = 10.0
    collision_penalty: float = 10.0
    proximity_threshold_m: float = 0.3
    proximity_weight: float = 0.2

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"reward.{f.name}: expected a number, got {value!r}")
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"reward.{f.name}: must be finite and >= 0, got {value!r}")

    def updated(self, overrides: Mapping[str, Any] | RewardConfig | None) -> RewardConfig:
        """A copy with ``overrides`` applied (a mapping of field names, or a whole config)."""
        if overrides is None:
            return self
        if isinstance(overrides, RewardConfig):
            return overrides
        names = {f.name for f in fields(self)}
        unknown = sorted(set(overrides) - names)
        if unknown:
            raise ValueError(f"reward: unknown key(s) {unknown}; valid keys: {sorted(names)}")
        return replace(self, **dict(overrides))


def compute_rewards(
    config: RewardConfig,
    was_active: np.ndarray,
    prev_goal_distance: np.ndarray,
    goal_distance: np.ndarray,
    arrived_now: np.ndarray,
    collided_now: np.ndarray,
    clearance: np.ndarray,
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Per-robot rewards [N] and the terms (``REWARD_TERMS`` -> [N]) for one step.

    Args:
        config: reward weights.
        was_active: [N] bool, robot active at the start of the step.
        prev_goal_distance, goal_distance: [N] goal distance before / after the step (m).
        arrived_now, collided_now: [N] bool events of this step.
        clearance: [N] clearance after the step (m).
    """
    active = was_active.astype(float)
    progress = config.progress_weight * (prev_goal_distance - goal_distance) * active
    arrival = config.arrival_bonus * (arrived_now & was_active)
    collision = -config.collision_penalty * (collided_now & was_active)
    if config.proximity_threshold_m > 0:
        closeness = np.clip(1.0 - clearance / config.proximity_threshold_m, 0.0, 1.0)
    else:
        closeness = np.zeros_like(clearance)
    proximity = -config.proximity_weight * closeness * active
    terms = {
        "progress": progress.astype(np.float64),
        "arrival": arrival.astype(np.float64),
        "collision": collision.astype(np.float64),
        "proximity": proximity.astype(np.float64),
    }
    total = progress + arrival + collision + proximity
    return total.astype(np.float64), terms
