"""A braking limiter in the style of neonavigation's ``safety_limiter`` as a safety layer.

Implemented from the public description of ``safety_limiter`` (its README and parameter list)
and the behaviour of its public source, written anew here (no code is taken from it). Per robot
and call, with the obstacle points of the robot's own observation
(:func:`models.safety_layers.common.obstacle_points`) and the box-projected nominal command
``(v, w)``:

1. **Predict the path.** The footprint (the robot disc, ``footprint_radius``) is moved along the
   commanded arc at ``t_k = k dt``, ``k = 0, 1, ...`` while ``t_k < t_max``, with the node's
   horizon ``t_max = 1.5 max(lin_vel / lin_acc, ang_vel / ang_acc) + max(d_margin / lin_vel,
   yaw_margin / ang_vel)`` (``lin_vel``, ``ang_vel``: the fastest command expected).
2. **Free distance and yaw.** The first pose whose footprint holds an obstacle point ends the
   free path: ``d_col = |v| t_k`` (m) and ``yaw_col = |w| t_k`` (rad) travelled before it.
   A robot whose footprint already holds a point now (``k = 0``) may still *escape*: a later
   colliding pose counts only once the escape allowance is used up (``|v| t_k >= d_escape`` or
   ``|w| t_k >= yaw_escape``); if one then counts, it cannot escape and stops (``d_col =
   yaw_col = 0``).
3. **Braking ratio.** The free distance less the margin, corrected for the reaction delay
   ``delay = 1 / freq + dt`` during which the command still runs: ``d = max(0, d_col -
   d_margin + a delay^2 - sqrt((a delay^2)^2 + 2 a delay^2 d_col))`` with ``a = lin_acc``
   (this ``d`` plus the distance covered during the delay at the braking speed is at most
   ``d_col - d_margin``), the same for the yaw with ``ang_acc`` and ``yaw_margin``.
   ``r = min(sqrt(2 lin_acc d) / |v|, sqrt(2 ang_acc yaw) / |w|)`` (a term with a zero
   command is 1). The robot commanded at ``r (v, w)`` can then stop within the free distance
   (and yaw) at the set deceleration.
4. **Limit.** With no colliding pose, or ``r >= 1``, the command is unchanged; otherwise both
   ``v`` and ``w`` are multiplied by ``r`` (same path, slower).

The yaw term follows the node: with a collision predicted before the robot has turned
``yaw_margin``, any nonzero ``w`` gives ``r = 0`` (it stops), however straight it drives
(``trigger = "yaw"``). The node's voxel downsampling of the point cloud is not needed (at most
360 points), its hold time and watchdog are about message timing and are left out: every call
is one prediction for the command it returns.

Units: metres, seconds, radians, m/s, rad/s, m/s^2, rad/s^2; robot frame x forward, y left;
``w`` counter-clockwise positive.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cbfqp.actions import ActionBounds
from cbfqp.grid import GridSpec
from cbfqp.specs import Choice, Instance, Interval, Real, Spec, validate_fields
from models.safety_layers.common import (
    MAX_RANGE,
    POINT_SOURCES,
    ROBOT_RADIUS,
    PointSource,
    ScalingResult,
    arc_poses,
    inside_circle,
    obstacle_points,
    points_in_pose_frames,
    scaled_result,
    validate_action,
    within_reach,
)

__all__ = ["BrakingLimiter", "BrakingLimiterConfig", "braking_ratio"]


@dataclass(frozen=True)
class BrakingLimiterConfig:
    """Settings of :class:`BrakingLimiter` (``safety_limiter`` defaults unless stated).

    Attributes:
        lin_vel: fastest linear command expected, m/s; sets the horizon only. The node's
            default is 0.5; here the robot's ``v_max`` 1.0.
        ang_vel: fastest angular command expected, rad/s; sets the horizon only. Node
            default 0.8; here the robot's ``w_max`` 1.5.
        lin_acc: linear deceleration the robot is assumed to brake at, m/s^2 (1.0).
        ang_acc: angular deceleration, rad/s^2 (1.6).
        dt: prediction step, s (0.1).
        freq: prediction rate, Hz, for the delay ``1 / freq + dt``. The node's default is 6;
            here the control rate of the env, 10 (the layer runs once per control period).
        d_margin: distance kept free, m (0.2).
        yaw_margin: yaw kept free, rad (0.2).
        d_escape: distance a robot already in collision may move to escape, m (0.05).
        yaw_escape: yaw a robot already in collision may turn to escape, rad (0.05).
        footprint_radius: the footprint disc, m: the robot radius (the node takes the
            footprint as given, with no padding).
        yaw_term: apply the yaw term of step 3 (the node always does). False limits by the
            free distance alone: a deviation from the node, for a sensitivity run only.
        source: obstacle points, ``"auto"`` / ``"scan"`` / ``"costmap"``.
        max_range: lidar range, m.
        grid: costmap geometry (for ``source = "costmap"``).
        bounds: action box; the nominal is clipped onto it before scaling.
    """

    lin_vel: float = 1.0
    ang_vel: float = 1.5
    lin_acc: float = 1.0
    ang_acc: float = 1.6
    dt: float = 0.1
    freq: float = 10.0
    d_margin: float = 0.2
    yaw_margin: float = 0.2
    d_escape: float = 0.05
    yaw_escape: float = 0.05
    footprint_radius: float = ROBOT_RADIUS
    yaw_term: bool = True
    source: PointSource = "auto"
    max_range: float = MAX_RANGE
    grid: GridSpec = field(default_factory=GridSpec)
    bounds: ActionBounds = field(default_factory=ActionBounds)

    def __post_init__(self) -> None:
        validate_fields(self, _LIMITER_SPECS)

    @property
    def horizon_s(self) -> float:
        """``t_max`` (s) of the prediction (module docstring)."""
        stop = max(self.lin_vel / self.lin_acc, self.ang_vel / self.ang_acc)
        return 1.5 * stop + max(self.d_margin / self.lin_vel, self.yaw_margin / self.ang_vel)

    @property
    def steps(self) -> int:
        """Poses of the prediction: ``t_k = k dt < t_max``."""
        return int(np.ceil(self.horizon_s / self.dt - 1e-9))

    @property
    def delay_s(self) -> float:
        """Reaction delay ``1 / freq + dt`` (s) the braking distance allows for."""
        return 1.0 / self.freq + self.dt


def _positive(unit: str) -> Real:
    return Real(Interval(0.0, low_open=True, unit=unit))


def _nonnegative(unit: str) -> Real:
    return Real(Interval(0.0, unit=unit))


_LIMITER_SPECS: Mapping[str, Spec] = {
    "lin_vel": _positive("m/s"),
    "ang_vel": _positive("rad/s"),
    "lin_acc": _positive("m/s^2"),
    "ang_acc": _positive("rad/s^2"),
    "dt": _positive("s"),
    "freq": _positive("Hz"),
    "d_margin": _nonnegative("m"),
    "yaw_margin": _nonnegative("rad"),
    "d_escape": _nonnegative("m"),
    "yaw_escape": _nonnegative("rad"),
    "footprint_radius": _positive("m"),
    "yaw_term": Instance(bool),
    "source": Choice(POINT_SOURCES),
    "max_range": _positive("m"),
    "grid": Instance(GridSpec),
    "bounds": Instance(ActionBounds),
}
"""The check of each :class:`BrakingLimiterConfig` field (:mod:`cbfqp.specs`)."""


def braking_ratio(
    speed: np.ndarray, free: np.ndarray, margin: float, decel: float, delay: float
) -> np.ndarray:
    """``sqrt(2 decel d) / |speed|`` with ``d`` the free distance (or yaw) ``free`` less
    ``margin`` and corrected for ``delay`` s of reaction (module docstring, step 3); 1 where
    ``speed`` is 0. Units: m and m/s (or rad and rad/s), ``decel`` per s^2."""
    speed = np.abs(np.asarray(speed, dtype=np.float64))
    free = np.abs(np.asarray(free, dtype=np.float64))
    ad2 = decel * delay * delay
    d = np.maximum(0.0, free - margin + ad2 - np.sqrt(ad2 * ad2 + 2.0 * ad2 * free))
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.sqrt(2.0 * decel * d) / speed
    return np.where(speed > 0.0, ratio, 1.0)


class BrakingLimiter:
    """``safety_limiter``-style braking limiter as a :class:`cbfqp.safety_layer.SafetyLayer`
    (module docstring)."""

    def __init__(self, config: BrakingLimiterConfig | None = None) -> None:
        self.config = config or BrakingLimiterConfig()

    def __repr__(self) -> str:
        return f"BrakingLimiter({self.config!r})"

    def filter(self, obs: Mapping[str, Any], action: Any) -> ScalingResult:
        """Scale each robot's nominal ``action [N, 2]`` (m/s, rad/s) so that it can brake in time.

        Raises:
            ValueError: malformed ``action`` or observation (shape, NaN / inf, missing key).
        """
        start = time.perf_counter()
        cfg = self.config
        nominal = validate_action(action)
        n = nominal.shape[0]
        points, valid, source = obstacle_points(
            obs, n, source=cfg.source, grid=cfg.grid, max_range=cfg.max_range
        )
        command = cfg.bounds.clip(nominal)
        times = cfg.dt * np.arange(cfg.steps)
        reach = cfg.footprint_radius + np.abs(command[:, 0]) * times[-1]
        near, near_valid = within_reach(points, valid, reach)
        x, y, theta = arc_poses(command, times)
        qx, qy = points_in_pose_frames(near, x, y, theta)
        inside = inside_circle(qx, qy, cfg.footprint_radius) & near_valid[:, None, :]
        colliding = inside.any(axis=2)
        speed, turn = np.abs(command[:, 0]), np.abs(command[:, 1])
        travelled = speed[:, None] * times[None, :]  # [N, T] m
        turned = turn[:, None] * times[None, :]  # [N, T] rad
        now = colliding[:, 0]
        escape_d = np.where(now, cfg.d_escape, 0.0)[:, None] - travelled
        escape_yaw = np.where(now, cfg.yaw_escape, 0.0)[:, None] - turned
        counts = colliding & ((escape_d <= 0.0) | (escape_yaw <= 0.0))
        hit = counts.any(axis=1)
        first = np.argmax(counts, axis=1)
        rows = np.arange(n)
        stuck = hit & now  # in collision now and the escape runs into one
        d_col = np.where(stuck, 0.0, travelled[rows, first])
        yaw_col = np.where(stuck, 0.0, turned[rows, first])
        d_r = braking_ratio(speed, d_col, cfg.d_margin, cfg.lin_acc, cfg.delay_s)
        yaw_r = braking_ratio(turn, yaw_col, cfg.yaw_margin, cfg.ang_acc, cfg.delay_s)
        if not cfg.yaw_term:
            yaw_r = np.ones(n)
        r = np.where(hit, np.minimum(d_r, yaw_r), 1.0)
        ratio = np.where(r < 1.0 - 1e-6, r, 1.0)
        trigger = [
            "escape" if s else ("yaw" if yr < dr else "distance")
            for s, dr, yr in zip(stuck.tolist(), d_r.tolist(), yaw_r.tolist(), strict=True)
        ]
        t_collision = np.where(hit, times[first], np.nan)
        return scaled_result(nominal, command, ratio, trigger, t_collision, valid, source, start)
