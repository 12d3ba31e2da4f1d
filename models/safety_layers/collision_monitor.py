"""The ROS 2 Nav2 Collision Monitor as a safety layer: stop, slowdown and approach zones.

Implemented from the public description of ``nav2_collision_monitor`` (its README, the
"Configuring Collision Monitor" guide and the parameter files of the package and of
``nav2_bringup``) and the behaviour of its public source, written anew here (no code is taken
from it). Per robot and call, with the obstacle points of
the robot's own observation (:func:`models.safety_layers.common.obstacle_points`: the newest
lidar scan, or the newest costmap's occupied cells) and the box-projected nominal command
``(v, w)``:

* ``stop`` zone: at least ``min_points`` points inside the zone (fixed in the robot frame)
  -> command ``(0, 0)``.
* ``slowdown`` zone: at least ``min_points`` inside -> command times ``slowdown_ratio``.
* ``approach`` zone (the robot's footprint): the footprint is rolled forward at the *commanded*
  velocity in steps of ``simulation_time_step`` s, pose ``k + 1`` at ``(k + 1) dt`` for
  ``k = 0, 1, ..., floor(time_before_collision / dt)``; the first step ``k`` whose footprint
  holds at least ``min_points`` points gives the collision time ``t_c = k dt`` (Nav2 reports
  the loop time before the step, one step behind the pose, so a hit at the first projected
  pose gives 0; the current pose itself is not checked). Command times
  ``t_c / time_before_collision``; no hit, no change. Nav2 accumulates the loop time in floating
  point, which can skip the last step at exactly ``time_before_collision``; it is included here.
* Every zone is evaluated and the most restrictive one wins (the smallest factor), as Nav2's
  "stop > slowdown > approach" ordering by resulting speed.

Scaling the whole command keeps the curvature ``w / v``: the layer never steers. The obstacle
points are treated as static (Nav2 does the same: the approach model has no notion of a moving
obstacle).

Units: metres, seconds, m/s, rad/s; robot frame x forward, y left; ``w`` counter-clockwise
positive.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from cbfqp.actions import ActionBounds
from cbfqp.grid import GridSpec
from cbfqp.specs import (
    Choice,
    Instance,
    Int,
    Interval,
    Real,
    RealTuple,
    Spec,
    Tuple,
    validate_fields,
)
from models.safety_layers.common import (
    MAX_RANGE,
    POINT_SOURCES,
    ROBOT_RADIUS,
    PointSource,
    ScalingResult,
    arc_poses,
    inside_circle,
    inside_polygon,
    obstacle_points,
    points_in_pose_frames,
    scaled_result,
    validate_action,
    within_reach,
)

__all__ = [
    "NAV2_FOOTPRINT_PADDING",
    "CollisionMonitor",
    "CollisionMonitorConfig",
    "Zone",
]

NAV2_FOOTPRINT_PADDING = 0.01
"""m, ``footprint_padding`` default of Nav2's costmap, whose published footprint the bring-up's
approach zone follows (``/local_costmap/published_footprint``)."""

ActionType = Literal["stop", "slowdown", "approach"]


@dataclass(frozen=True)
class Zone:
    """One Nav2 polygon (a "zone").

    Attributes:
        name: reported as the result's ``trigger`` when the zone sets the factor.
        action_type: ``"stop"``, ``"slowdown"`` or ``"approach"``.
        shape: ``"circle"`` (``radius`` about the robot centre) or ``"polygon"``
            (``vertices``).
        radius: circle radius, m.
        vertices: polygon vertices ``(x, y)`` in the robot frame, m, in order (at least 3).
        min_points: points inside that trigger the zone (Nav2 node default 4).
        slowdown_ratio: factor of a triggered slowdown zone (Nav2 node default 0.5).
        time_before_collision: approach horizon ``M``, s (Nav2 node default 2.0; the
            ``nav2_bringup`` parameters use 1.2).
        simulation_time_step: approach rollout step, s (Nav2 default 0.1).
    """

    name: str
    action_type: ActionType
    shape: Literal["circle", "polygon"] = "circle"
    radius: float = ROBOT_RADIUS
    vertices: tuple[tuple[float, float], ...] = ()
    min_points: int = 4
    slowdown_ratio: float = 0.5
    time_before_collision: float = 2.0
    simulation_time_step: float = 0.1

    def __post_init__(self) -> None:
        validate_fields(self, _ZONE_SPECS)
        if self.shape == "polygon" and len(self.vertices) < 3:
            raise ValueError(
                f"Zone.vertices must be at least 3 points for a polygon, got {self.vertices!r}"
            )

    def contains(self, qx: np.ndarray, qy: np.ndarray) -> np.ndarray:
        """Bool: the points (in the zone's frame, m) lie inside the zone."""
        if self.shape == "circle":
            return inside_circle(qx, qy, self.radius)
        return inside_polygon(qx, qy, self.vertices)

    @property
    def steps(self) -> int:
        """Approach rollout steps: ``floor(time_before_collision / simulation_time_step) + 1``."""
        return int(np.floor(self.time_before_collision / self.simulation_time_step + 1e-9)) + 1


_ZONE_SPECS: Mapping[str, Spec] = {
    "name": Choice(),
    "action_type": Choice(("stop", "slowdown", "approach")),
    "shape": Choice(("circle", "polygon")),
    "radius": Real(Interval(0.0, low_open=True, unit="m")),
    "vertices": Tuple(RealTuple(Interval(unit="m"), length=2)),
    "min_points": Int(Interval(1)),
    "slowdown_ratio": Real(Interval(0.0, 1.0)),
    "time_before_collision": Real(Interval(0.0, low_open=True, unit="s")),
    "simulation_time_step": Real(Interval(0.0, low_open=True, unit="s")),
}
"""The check of each :class:`Zone` field (:mod:`cbfqp.specs`; the vertices as tuples of
floats); a polygon has at least 3 vertices too."""


def bringup_approach(
    robot_radius: float = ROBOT_RADIUS, footprint_padding: float = NAV2_FOOTPRINT_PADDING
) -> Zone:
    """``FootprintApproach`` of ``nav2_bringup``'s ``nav2_params.yaml``: approach, the robot
    footprint (here the disc ``robot_radius + footprint_padding``), ``time_before_collision``
    1.2 s, ``simulation_time_step`` 0.1 s, ``min_points`` 6."""
    return Zone(
        "FootprintApproach",
        "approach",
        radius=robot_radius + footprint_padding,
        min_points=6,
        time_before_collision=1.2,
        simulation_time_step=0.1,
    )


def package_stop() -> Zone:
    """``PolygonStop`` of the package's ``collision_monitor_params.yaml``: the box
    ``x in [0, 0.3], y in [-0.3, 0.3]`` m ahead of the robot centre, ``min_points`` 4."""
    box = ((0.3, 0.3), (0.3, -0.3), (0.0, -0.3), (0.0, 0.3))
    return Zone("PolygonStop", "stop", shape="polygon", vertices=box, min_points=4)


def package_slowdown() -> Zone:
    """``PolygonSlow`` of the package's ``collision_monitor_params.yaml``: the square
    ``|x|, |y| <= 0.4`` m about the robot centre, ``slowdown_ratio`` 0.3, ``min_points`` 4."""
    square = ((0.4, 0.4), (0.4, -0.4), (-0.4, -0.4), (-0.4, 0.4))
    return Zone(
        "PolygonSlow",
        "slowdown",
        shape="polygon",
        vertices=square,
        min_points=4,
        slowdown_ratio=0.3,
    )


@dataclass(frozen=True)
class CollisionMonitorConfig:
    """Settings of :class:`CollisionMonitor`.

    Attributes:
        zones: the polygons, all evaluated every call (the most restrictive wins). Default:
            ``nav2_bringup``'s only zone, the footprint approach (:func:`bringup_approach`).
        source: obstacle points, ``"auto"`` / ``"scan"`` / ``"costmap"``
            (:func:`models.safety_layers.common.obstacle_points`).
        max_range: lidar range, m; scan readings at or beyond it are no return.
        grid: costmap geometry (for ``source = "costmap"``).
        bounds: action box; the nominal is clipped onto it before scaling.
    """

    zones: tuple[Zone, ...] = field(default_factory=lambda: (bringup_approach(),))
    source: PointSource = "auto"
    max_range: float = MAX_RANGE
    grid: GridSpec = field(default_factory=GridSpec)
    bounds: ActionBounds = field(default_factory=ActionBounds)

    def __post_init__(self) -> None:
        validate_fields(self, _MONITOR_SPECS)
        names = [z.name for z in self.zones]
        if len(set(names)) != len(names):
            raise ValueError(f"CollisionMonitorConfig.zones must have unique names, got {names}")

    @classmethod
    def with_stop_and_slowdown(cls, **kwargs: Any) -> CollisionMonitorConfig:
        """The bring-up approach zone plus the package's example ``PolygonStop`` and
        ``PolygonSlow`` (:func:`package_stop`, :func:`package_slowdown`)."""
        return cls(zones=(package_stop(), package_slowdown(), bringup_approach()), **kwargs)


_MONITOR_SPECS: Mapping[str, Spec] = {
    "zones": Tuple(Instance(Zone), min_length=1),
    "source": Choice(POINT_SOURCES),
    "max_range": Real(Interval(0.0, low_open=True, unit="m")),
    "grid": Instance(GridSpec),
    "bounds": Instance(ActionBounds),
}
"""The check of each :class:`CollisionMonitorConfig` field (:mod:`cbfqp.specs`); the zones'
names are unique too."""


def _reach(zone: Zone) -> float:
    """Largest distance (m) of a point of the zone from its origin."""
    if zone.shape == "circle":
        return zone.radius
    return float(np.max(np.hypot(*np.asarray(zone.vertices).T)))


class CollisionMonitor:
    """Nav2 Collision Monitor zones as a :class:`cbfqp.safety_layer.SafetyLayer`
    (module docstring)."""

    def __init__(self, config: CollisionMonitorConfig | None = None) -> None:
        self.config = config or CollisionMonitorConfig()

    def __repr__(self) -> str:
        return f"CollisionMonitor({self.config!r})"

    def filter(self, obs: Mapping[str, Any], action: Any) -> ScalingResult:
        """Scale each robot's nominal ``action [N, 2]`` (m/s, rad/s) by its zones' factor.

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
        ratio = np.ones(n)
        t_collision = np.full(n, np.nan)
        trigger = [""] * n
        for zone in cfg.zones:
            zone_ratio, zone_time = self._zone(zone, command, points, valid)
            better = zone_ratio < ratio
            if better.any():
                ratio = np.where(better, zone_ratio, ratio)
                t_collision = np.where(better, zone_time, t_collision)
                for k in np.flatnonzero(better).tolist():
                    trigger[k] = zone.name
        return scaled_result(nominal, command, ratio, trigger, t_collision, valid, source, start)

    @staticmethod
    def _zone(
        zone: Zone, command: np.ndarray, points: np.ndarray, valid: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(factor [N], collision time [N] s or nan)`` of one zone."""
        n = command.shape[0]
        if zone.action_type != "approach":
            hits = (zone.contains(points[..., 0], points[..., 1]) & valid).sum(axis=1)
            triggered = hits >= zone.min_points
            factor = 0.0 if zone.action_type == "stop" else zone.slowdown_ratio
            return np.where(triggered, factor, 1.0), np.full(n, np.nan)
        dt = zone.simulation_time_step
        steps = zone.steps
        reach = _reach(zone) + np.abs(command[:, 0]) * dt * steps
        points, valid = within_reach(points, valid, reach)
        x, y, theta = arc_poses(command, dt * np.arange(1, steps + 1))
        qx, qy = points_in_pose_frames(points, x, y, theta)
        hits = (zone.contains(qx, qy) & valid[:, None, :]).sum(axis=2)  # [N, steps]
        triggered = hits >= zone.min_points
        first = np.argmax(triggered, axis=1)
        any_hit = triggered.any(axis=1)
        t_c = np.where(any_hit, first * dt, np.nan)
        return np.where(any_hit, t_c / zone.time_before_collision, 1.0), t_c
