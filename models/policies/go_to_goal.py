"""Go-to-goal: the nominal controller (no avoidance) that the safety filter makes safe.

It reads only the observation (the robot-frame goal), so it is a sensor-based policy like the
learned ones; its control law :func:`unicycle_tracking` is shared with :mod:`models.policies.orca`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from envs.core import V_MAX, W_MAX
from models.policies.base import JSONParameters

__all__ = ["K_V", "K_W", "GoToGoalPolicy", "unicycle_tracking"]

K_V = 1.0
"""Default distance gain of :class:`GoToGoalPolicy`, (m/s) per m: full speed until 1 / K_V m
from the goal, then slowing down linearly."""

K_W = 2.0
"""Default heading gain of :class:`GoToGoalPolicy`, (rad/s) per rad: ``w`` saturates beyond a
heading error of ``w_max / K_W`` rad, and a small heading error decays with time constant
``1 / K_W`` s."""


def _wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Angles wrapped to [-pi, pi), radians."""
    return (np.asarray(angle, dtype=np.float64) + np.pi) % (2.0 * np.pi) - np.pi


def unicycle_tracking(
    heading_error: np.ndarray,
    speed: np.ndarray,
    *,
    k_w: float,
    v_max: float = V_MAX,
    w_max: float = W_MAX,
) -> np.ndarray:
    """(v, w) that steer a unicycle onto a desired direction of travel.

    ``w = clip(k_w * err, -w_max, w_max)`` and ``v = clip(speed, 0, v_max) * max(cos err, 0)``:
    full speed when aligned, slowing with the cosine of the heading error and turning on the spot
    when the desired direction is more than 90 degrees off.

    Args:
        heading_error: ``[N]`` desired direction minus heading, radians (any range).
        speed: ``[N]`` desired speed, m/s.
        k_w: heading gain, (rad/s) per rad.
        v_max: linear velocity bound, m/s.
        w_max: angular velocity bound, rad/s.

    Returns:
        ``float64 [N, 2]`` actions ``(v, w)``.
    """
    err = _wrap_angle(heading_error)
    w = np.clip(k_w * err, -w_max, w_max)
    v = np.clip(np.asarray(speed, dtype=np.float64), 0.0, v_max) * np.maximum(np.cos(err), 0.0)
    return np.stack([v, w], axis=-1)


@dataclass
class GoToGoalPolicy(JSONParameters):
    """Proportional unicycle controller driving each robot straight at its goal.

    From the observation's robot-frame goal ``(gx, gy)`` (metres): heading error
    ``err = atan2(gy, gx)``, ``w = clip(k_w * err)``, ``v = clip(k_v * dist) * max(cos err, 0)``
    (:func:`unicycle_tracking`). It ignores obstacles and other robots.

    Args:
        k_v: distance gain, (m/s) per m (:data:`K_V`).
        k_w: heading gain, (rad/s) per rad (:data:`K_W`).
        v_max: linear velocity bound, m/s.
        w_max: angular velocity bound, rad/s.
    """

    k_v: float = K_V
    k_w: float = K_W
    v_max: float = V_MAX
    w_max: float = W_MAX

    def act(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        """Actions ``float64 [N, 2]`` (m/s, rad/s) from a batched observation's ``goal``."""
        goal = np.asarray(obs["goal"], dtype=np.float64).reshape(-1, 2)
        err = np.arctan2(goal[:, 1], goal[:, 0])
        dist = np.hypot(goal[:, 0], goal[:, 1])
        return unicycle_tracking(
            err, self.k_v * dist, k_w=self.k_w, v_max=self.v_max, w_max=self.w_max
        )

    def reset(self, env: Any) -> None:
        """Nothing to reset: the policy has no memory."""
