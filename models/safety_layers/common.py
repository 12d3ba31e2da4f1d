"""What the practitioner's safety layers share: input checks, obstacle points, arc rollouts
and the result type.

Both layers (:class:`~models.safety_layers.CollisionMonitor`,
:class:`~models.safety_layers.BrakingLimiter`) scale the robot's whole command ``(v, w)`` by one
factor in ``[0, 1]``; they differ in how they pick the factor. They read only the robot's own
observation (``docs/conventions.md``):

* **Obstacle points** (:func:`obstacle_points`), robot frame (x forward, y left, metres).
  ``source = "scan"``: every return of the newest lidar scan ``obs["scan"][:, -1]`` (beam ``k``
  at angle ``2 pi k / B``, a reading below ``max_range`` is a return), the same 360 points a
  ROS node would get as a ``LaserScan``. ``source = "costmap"``: the centre of every occupied
  cell of the newest costmap frame ``obs["costmap"][:, -1]`` (0.1 m cells, so points are off by
  up to 0.07 m and there is one point per cell rather than per beam). ``"auto"`` (the
  default) takes the scan when the observation has one (the gymnasium team env always does)
  and the costmap otherwise (the PettingZoo wrapper passes only ``costmap`` and ``velocity``).
* **Arc rollouts** (:func:`arc_poses`): the commanded ``(v, w)`` held constant, integrated
  exactly along the unicycle arc, as the simulator does (the ROS nodes integrate first-order
  per step; at 0.1 s steps the two differ by millimetres).

Sign conventions: ``v`` m/s forward positive, ``w`` rad/s counter-clockwise positive, angles
counter-clockwise from the robot's x axis.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from cbfqp.grid import GridSpec
from cbfqp.world_model import unicycle_arc

__all__ = [
    "MAX_RANGE",
    "POINT_SOURCES",
    "ROBOT_RADIUS",
    "PointSource",
    "ScalingResult",
    "arc_poses",
    "inside_circle",
    "inside_polygon",
    "obstacle_points",
    "points_in_pose_frames",
    "scaled_result",
    "validate_action",
    "within_reach",
]

ROBOT_RADIUS = 0.2
"""Robot disc radius, m (``docs/conventions.md``)."""

MAX_RANGE = 4.0
"""Lidar range, m: a reading of exactly this is no return (``docs/conventions.md``)."""

PointSource = Literal["auto", "scan", "costmap"]
POINT_SOURCES: tuple[str, ...] = ("auto", "scan", "costmap")


@dataclass(frozen=True)
class ScalingResult:
    """What a scaling layer returns for a batch of ``N`` robots
    (satisfies :class:`cbfqp.safety_layer.SafetyLayerResult`).

    Attributes:
        action: ``[N, 2]`` executed ``(v m/s, w rad/s)``: ``ratio * projected nominal``, inside
            the action box (the box contains 0 and is convex, so scaling keeps it inside).
        nominal: ``[N, 2]`` the nominal actions as given.
        projected: ``[N]`` bool, the nominal was outside the box and was clipped onto it.
        status: ``[N]`` ``"unchanged"`` (factor 1, or a zero command), ``"scaled"``
            (``0 < ratio < 1``) or ``"stop"`` (``ratio = 0``).
        ratio: ``[N]`` the factor applied to the projected nominal, in ``[0, 1]``.
        trigger: ``[N]`` what set the factor (a zone name for the collision monitor;
            ``"distance"``, ``"yaw"`` or ``"escape"`` for the braking limiter; ``""`` none).
        time_to_collision_s: ``[N]`` the layer's predicted collision time along the commanded
            arc (s; nan when none within its horizon).
        num_points: ``[N]`` int, obstacle points the robot's observation gave.
        source: ``"scan"`` or ``"costmap"``: where the points came from.
        r_c: ``[N]`` zeros (these layers have no safety reward).
        slack: ``[N]`` zeros (no constraint relaxation).
        filter_time_s: wall time of the whole call, all robots, s.
    """

    action: np.ndarray
    nominal: np.ndarray
    projected: np.ndarray
    status: list[str]
    ratio: np.ndarray
    trigger: list[str]
    time_to_collision_s: np.ndarray
    num_points: np.ndarray
    source: str
    r_c: np.ndarray
    slack: np.ndarray
    filter_time_s: float

    @property
    def intervened(self) -> np.ndarray:
        """``[N]`` bool: the layer changed the (projected) action (``status != "unchanged"``)."""
        return np.array([s != "unchanged" for s in self.status], dtype=bool)


def _numeric(name: str, value: Any) -> np.ndarray:
    try:
        array = np.asarray(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} is not an array of numbers: {exc}") from exc
    if array.dtype.kind not in "biuf":
        raise ValueError(f"{name} must be numeric, got dtype {array.dtype}")
    if array.dtype.kind == "f" and not np.isfinite(array).all():
        raise ValueError(f"{name} contains NaN or inf")
    return array.astype(np.float64, copy=False)


def validate_action(action: Any) -> np.ndarray:
    """``action`` as float64 ``[N, 2]``, or ``ValueError`` (wrong shape, NaN, inf, non-numeric)."""
    act = _numeric("action", action)
    if act.ndim != 2 or act.shape[1] != 2:
        raise ValueError(f"action must have shape (N, 2) (v m/s, w rad/s), got {act.shape}")
    return act


@functools.lru_cache(maxsize=8)
def _beam_directions(beams: int) -> np.ndarray:
    """Unit vectors ``[B, 2]`` of the beams, beam ``k`` at ``2 pi k / B``."""
    angles = 2.0 * np.pi * np.arange(beams) / beams
    directions = np.stack([np.cos(angles), np.sin(angles)], axis=-1)
    directions.flags.writeable = False
    return directions


def obstacle_points(
    obs: Mapping[str, Any],
    num_robots: int,
    *,
    source: PointSource = "auto",
    grid: GridSpec | None = None,
    max_range: float = MAX_RANGE,
) -> tuple[np.ndarray, np.ndarray, str]:
    """Robot-frame obstacle points of every robot (module docstring), padded to one length.

    Returns:
        ``(points [N, P, 2] float64 m, valid [N, P] bool, source used)``; ``P`` is the most
        points any robot has (padding rows are ``valid = False``, coordinates 0).

    Raises:
        ValueError: ``obs`` is not a mapping, lacks the key ``source`` needs, the array has the
            wrong shape (``scan [N, K, B]``, ``costmap [N, K, H, W]`` of ``grid``) or a robot
            count other than ``num_robots``, or holds NaN / inf.
    """
    if not isinstance(obs, Mapping):
        raise ValueError(f"obs must be a dict of arrays, got {type(obs).__name__}")
    if source not in POINT_SOURCES:
        raise ValueError(f"source must be one of {POINT_SOURCES}, got {source!r}")
    if source == "auto":
        source = "scan" if "scan" in obs else "costmap"
    if source not in obs:
        raise ValueError(f"obs has no {source!r} (keys {sorted(obs)}); the layer reads it")
    if source == "scan":
        scan = _numeric("obs['scan']", obs["scan"])
        if scan.ndim != 3 or scan.shape[0] != num_robots or scan.shape[2] < 1:
            raise ValueError(
                f"obs['scan'] must have shape (N={num_robots}, K, B), got {scan.shape}"
            )
        ranges = scan[:, -1, :]
        valid = ranges < max_range
        points = np.where(valid, ranges, 0.0)[..., None] * _beam_directions(ranges.shape[1])
        return points, valid, "scan"
    grid = grid or GridSpec()
    costmap = _numeric("obs['costmap']", obs["costmap"])
    expected = (num_robots, grid.height, grid.width)
    if costmap.ndim != 4 or (costmap.shape[0], *costmap.shape[2:]) != expected:
        raise ValueError(
            f"obs['costmap'] must have shape (N={num_robots}, K, {grid.height}, {grid.width}), "
            f"got {costmap.shape}"
        )
    robot, i, j = np.nonzero(costmap[:, -1] > 0.5)
    counts = np.bincount(robot, minlength=num_robots)
    width = int(counts.max()) if counts.size else 0
    # rank of each cell among its robot's cells (np.nonzero is sorted by robot)
    rank = np.arange(robot.size) - np.repeat(np.cumsum(counts) - counts, counts)
    points = np.zeros((num_robots, width, 2))
    valid = np.zeros((num_robots, width), dtype=bool)
    points[robot, rank, 0] = grid.cell_x()[i]
    points[robot, rank, 1] = grid.cell_y()[j]
    valid[robot, rank] = True
    return points, valid, "costmap"


def within_reach(
    points: np.ndarray, valid: np.ndarray, reach: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The points farther than ``reach [N]`` m from their robot dropped (``valid`` False), and
    the point columns no robot keeps removed: a speed-up only, for a footprint that cannot
    leave the disc of that radius about the start."""
    near = valid & (np.einsum("npk,npk->np", points, points) <= (reach * reach)[:, None])
    keep = near.any(axis=0)
    return points[:, keep], near[:, keep]


def arc_poses(action: np.ndarray, times: np.ndarray) -> tuple[np.ndarray, ...]:
    """Poses ``(x, y, theta)``, each ``[N, T]`` (m, m, rad), after driving ``action [N, 2]``
    for ``times [T]`` seconds from the origin facing +x, exactly along the unicycle arc (the
    filter's own formula, :func:`cbfqp.world_model.unicycle_arc`, broadcast over the times)."""
    t = np.asarray(times, dtype=np.float64)[None, :]
    x, y, angle, *_ = unicycle_arc(action[:, :1], action[:, 1:], t)
    return x, y, angle


def points_in_pose_frames(
    points: np.ndarray, x: np.ndarray, y: np.ndarray, theta: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Obstacle points ``[N, P, 2]`` in the frames of the poses ``[N, T]``: ``(qx, qy)``,
    each ``[N, T, P]`` (m)."""
    dx = points[:, None, :, 0] - x[..., None]
    dy = points[:, None, :, 1] - y[..., None]
    c = np.cos(theta)[..., None]
    s = np.sin(theta)[..., None]
    return c * dx + s * dy, c * dy - s * dx


def inside_circle(qx: np.ndarray, qy: np.ndarray, radius: float) -> np.ndarray:
    """Bool: the points lie in the disc of ``radius`` m about the origin (boundary included)."""
    return qx * qx + qy * qy <= radius * radius


def inside_polygon(
    qx: np.ndarray, qy: np.ndarray, vertices: tuple[tuple[float, float], ...]
) -> np.ndarray:
    """Bool: the points lie inside the polygon ``vertices`` (``(x, y)`` m, in order, closed
    implicitly), by the crossing-number rule (a point exactly on an edge may count either way)."""
    inside = np.zeros(np.broadcast(qx, qy).shape, dtype=bool)
    count = len(vertices)
    for k in range(count):
        x1, y1 = vertices[k]
        x2, y2 = vertices[(k + 1) % count]
        if y1 == y2:
            continue  # a horizontal edge crosses no horizontal ray
        spans = (y1 <= qy) != (y2 <= qy)
        cross_x = x1 + (x2 - x1) * (qy - y1) / (y2 - y1)
        inside ^= spans & (qx < cross_x)
    return inside


def scaled_result(
    nominal: np.ndarray,
    command: np.ndarray,
    ratio: np.ndarray,
    trigger: list[str],
    time_to_collision: np.ndarray,
    valid: np.ndarray,
    source: str,
    start: float,
) -> ScalingResult:
    """The result of scaling ``command [N, 2]``, the box-projected ``nominal``, by
    ``ratio [N]``."""
    projected_action = command
    ratio = np.clip(ratio, 0.0, 1.0)
    action = projected_action * ratio[:, None]
    moving = np.any(projected_action != 0.0, axis=1)
    status = [
        "unchanged" if r >= 1.0 or not m else ("stop" if r <= 0.0 else "scaled")
        for r, m in zip(ratio.tolist(), moving.tolist(), strict=True)
    ]
    n = nominal.shape[0]
    return ScalingResult(
        action=action,
        nominal=nominal.copy(),
        projected=np.any(projected_action != nominal, axis=1),
        status=status,
        ratio=ratio,
        trigger=[t if s != "unchanged" else "" for t, s in zip(trigger, status, strict=True)],
        time_to_collision_s=time_to_collision,
        num_points=valid.sum(axis=1).astype(np.int64),
        source=source,
        r_c=np.zeros(n),
        slack=np.zeros(n),
        filter_time_s=time.perf_counter() - start,
    )
