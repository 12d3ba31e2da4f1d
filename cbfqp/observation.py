"""The filter's observation from a real robot's lidar and odometry (numpy only).

A robot has a ``sensor_msgs/LaserScan``-style scan, odometry poses with timestamps and a
policy; :class:`ObservationBuilder` turns the first two into the observation that
``cbfqp.filter(obs, action)`` reads, in the convention of ``docs/conventions.md``:
``costmap`` float32 ``[K, H, W]`` (the last ``K`` scans rasterised in the robot frame at the last
scan's time, oldest first) and ``velocity`` ``[2]`` ``(v, w)`` in m/s and rad/s.

Frames (SI units, angles counter-clockwise): the *laser frame* is the scan's own (beam ``k`` at
``angle_min + k * angle_increment``); the *base frame* is the robot's (x forward, y left, origin
at the base centre), with the laser at :class:`LidarMount` in it; the *odom frame* is the
odometry's world frame. Returns are kept in the odom frame at the robot's pose at their scan's
time and re-projected into the base frame at the observation's time (ego-motion compensation).

This module is also the simulator's (``envs.costmap``): :func:`rasterize` and
:func:`stack_costmaps` are the one implementation of rasterising and stacking, so the
simulator's observations and a real robot's are the same code.

**Unseen space.** A lidar with a limited field of view (a front-only 180 deg scanner) sees
nothing behind the robot; those cells read 0, and the filter takes them as free. That is sound
for the filter's robot and action box: a disc robot with ``v >= 0`` (``ActionBounds``: ``v`` in
``[0, 1]`` m/s) never drives backwards into the unseen half, and turning in place moves no part
of a round robot. A scanner that misses the sides too, or an action box with ``v < 0``, needs
the unseen cells marked occupied by the caller.

**No return.** A beam reading ``inf``, ``NaN``, ``<= 0``, ``< range_min`` or ``>= range_max`` is
not a return (ROS conventions); no cell is marked along it.

**dt.** The filter's discrete-time condition uses ``FilterConfig().condition.dt``, the control
period (0.1 s by default, the simulator's). A robot's control loop sets it to its own period:
``FilterConfig(condition=Condition(dt=period_s))`` (:mod:`cbfqp.config`). The scan period is
a different thing: the builder takes scans whenever they come.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from cbfqp.exceptions import InputError
from cbfqp.grid import GridSpec
from cbfqp.specs import Instance, Int, Interval, Real, Spec, validate_fields

__all__ = ["LidarMount", "ObservationBuilder", "rasterize", "scan_points", "stack_costmaps"]


@dataclass(frozen=True)
class LidarMount:
    """The laser's pose in the base frame: ``x``, ``y`` (m) and ``yaw`` (rad, counter-clockwise).

    E.g. ``LidarMount(x=0.25)`` for a laser 0.25 m ahead of the base centre, ``yaw=math.pi``
    for one mounted backwards (read them from ``/tf_static``). A non-finite value, a bool or a
    str raises a ``ValueError`` naming the field (:mod:`cbfqp.specs`).
    """

    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0

    def __post_init__(self) -> None:
        validate_fields(self, _MOUNT_SPECS)


_MOUNT_SPECS: Mapping[str, Spec] = {
    "x": Real(Interval(unit="m")),
    "y": Real(Interval(unit="m")),
    "yaw": Real(Interval(unit="rad")),
}


def _finite(name: str, value: object) -> float:
    """``value`` as a finite float, else :class:`InputError` naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise InputError(f"{name} must be a finite number, got {value!r}")
    out = float(value)
    if not math.isfinite(out):
        raise InputError(f"{name} must be a finite number, got {value!r}")
    return out


def _real_array(name: str, value: object) -> np.ndarray:
    """``value`` as a float64 array of a real dtype (not bool), else :class:`InputError`."""
    array = np.asarray(value)
    if array.dtype == np.bool_ or not (
        np.issubdtype(array.dtype, np.floating) or np.issubdtype(array.dtype, np.integer)
    ):
        raise InputError(f"{name} must be an array of real numbers, got dtype {array.dtype}")
    return array.astype(np.float64, copy=False)


def scan_points(
    ranges: np.ndarray,
    angle_min: float,
    angle_increment: float,
    range_min: float,
    range_max: float,
    mount: LidarMount = LidarMount(),
) -> tuple[np.ndarray, np.ndarray]:
    """Base-frame end points of a scan's beams and the mask of the beams that returned.

    Args:
        ranges: ``[B]`` ranges (m), beam ``k`` at ``angle_min + k * angle_increment`` (rad) in
            the laser frame; ``inf``, ``NaN``, ``<= 0``, ``< range_min`` or ``>= range_max``
            reads "no return".
        angle_min, angle_increment: rad; the increment is non-zero (negative: clockwise scan).
        range_min, range_max: m, ``0 <= range_min < range_max``, both finite.
        mount: the laser's pose in the base frame.

    Returns:
        ``(points, valid)``: float64 ``[B, 2]`` base-frame points (m; NaN for the beams that did
        not return) and bool ``[B]``, True for the returns.

    Raises:
        InputError: ``ranges`` not a 1-D non-empty real array, a non-finite angle or range
            limit, ``angle_increment == 0``, or ``range_min`` outside ``[0, range_max)``.
    """
    r = _real_array("ranges", ranges)
    if r.ndim != 1 or r.size == 0:
        raise InputError(f"ranges must be a non-empty 1-D array [B], got shape {r.shape}")
    a0 = _finite("angle_min", angle_min)
    step = _finite("angle_increment", angle_increment)
    if step == 0.0:
        raise InputError("angle_increment must be non-zero, got 0")
    lo, hi = _finite("range_min", range_min), _finite("range_max", range_max)
    if not 0.0 <= lo < hi:
        raise InputError(f"need 0 <= range_min < range_max (m), got {lo}, {hi}")
    if not isinstance(mount, LidarMount):
        raise InputError(f"mount must be a LidarMount, got {type(mount).__name__}")
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(r) & (r > 0.0) & (r >= lo) & (r < hi)
    rr = np.where(valid, r, np.nan)
    angle = a0 + np.arange(r.size) * step + mount.yaw
    points = np.stack([mount.x + rr * np.cos(angle), mount.y + rr * np.sin(angle)], axis=-1)
    return points, valid


def _scatter(flat: np.ndarray, n_maps: int, grid: GridSpec) -> np.ndarray:
    """Maps ``[n_maps, H, W]`` float32, 1 at the flat cell indices ``flat``, else 0."""
    out = np.zeros(n_maps * grid.height * grid.width, dtype=np.float32)
    out[flat] = 1.0
    return out.reshape(n_maps, grid.height, grid.width)


def rasterize(points: np.ndarray, valid: np.ndarray, grid: GridSpec = GridSpec()) -> np.ndarray:  # noqa: B008
    """Occupancy maps of robot-frame points: a cell is 1 where a valid point falls in it.

    The cell of a point is :meth:`GridSpec.point_to_cell` (``docs/conventions.md``); points off
    the grid and invalid points mark nothing.

    Args:
        points: ``[..., P, 2]`` robot-frame points ``(x, y)`` (m); invalid ones may be NaN.
        valid: bool ``[..., P]``, the points that count (lidar returns).
        grid: the costmap grid.

    Returns:
        float32 ``[..., H, W]`` in {0, 1}.

    Raises:
        InputError: wrong shapes or dtypes, or a valid point that is not finite.
    """
    pts = _real_array("points", points)
    mask = np.asarray(valid)
    if pts.ndim < 2 or pts.shape[-1] != 2:
        raise InputError(f"points must be [..., P, 2], got shape {pts.shape}")
    if mask.dtype != np.bool_ or mask.shape != pts.shape[:-1]:
        raise InputError(
            f"valid must be bool {pts.shape[:-1]}, got {mask.dtype} of shape {mask.shape}"
        )
    if not isinstance(grid, GridSpec):
        raise InputError(f"grid must be a GridSpec, got {type(grid).__name__}")
    lead, p = pts.shape[:-2], pts.shape[-2]
    n_maps = math.prod(lead)
    sel = mask.reshape(-1)
    kept = pts.reshape(-1, 2)[sel]
    if not np.isfinite(kept).all():
        raise InputError("points marked valid must be finite")
    owner = (np.arange(sel.size, dtype=np.int64) // max(p, 1))[sel]
    i, j, inside = grid.point_to_cell(kept[:, 0], kept[:, 1])
    flat = (owner * grid.height + i) * grid.width + j
    return _scatter(flat[inside], n_maps, grid).reshape(*lead, *grid.shape)


def stack_costmaps(
    x: np.ndarray,
    y: np.ndarray,
    robot: np.ndarray,
    frame: np.ndarray,
    positions: np.ndarray,
    headings: np.ndarray,
    frames: int,
    grid: GridSpec = GridSpec(),  # noqa: B008
) -> np.ndarray:
    """Stacked occupancy of world-frame returns, every frame in each robot's current frame.

    The ego-motion compensated stack of ``docs/conventions.md``: return ``p`` of robot ``n``'s
    frame ``k`` lands in the cell of ``R(-heading_n) (p - position_n)``. The simulator's hot
    path, so the inputs are trusted (the builder checks its own).

    Args:
        x, y: ``[P]`` world-frame returns (m).
        robot: int ``[P]``, the robot (``0 .. N-1``) whose scan each return belongs to.
        frame: int ``[P]``, its frame (``0 .. frames-1``, oldest first).
        positions: ``[N, 2]`` (m) and ``headings`` ``[N]`` (rad): the robots' current poses.
        frames: ``K``, the number of stacked frames.
        grid: the costmap grid.

    Returns:
        float32 ``[N, K, H, W]`` in {0, 1}.
    """
    h, w, res = grid.height, grid.width, grid.resolution
    # Robot-frame (px, py) = R(-heading) (p - position); the cell formula is affine in p:
    # i = floor(h/2 - px/res) = floor(ax x + ay y + a0), j = floor(w/2 - py/res) likewise.
    c, s = np.cos(headings) / res, np.sin(headings) / res
    ox, oy = positions[:, 0], positions[:, 1]
    ai = np.stack([-c, -s, h / 2 + c * ox + s * oy])[:, robot]
    aj = np.stack([s, -c, w / 2 - s * ox + c * oy])[:, robot]
    i = np.floor(ai[0] * x + ai[1] * y + ai[2]).astype(np.int64)
    j = np.floor(aj[0] * x + aj[1] * y + aj[2]).astype(np.int64)
    keep = (i.view(np.uint64) < h) & (j.view(np.uint64) < w)
    flat = ((robot * frames + frame) * h + i) * w + j
    n = len(headings)
    return _scatter(flat[keep], n * frames, grid).reshape(n, frames, h, w)


def _wrap(angle: float) -> float:
    """``angle`` (rad) wrapped into ``[-pi, pi)``."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


class ObservationBuilder:
    """The filter's observation from scans and odometry with real timestamps.

    Feed odometry poses (:meth:`add_odometry`) and scans (:meth:`add_scan`) as they come, each
    stream in time order; :meth:`observation` gives the observation at the last scan's time.

    * **Pose of a scan**: linear interpolation in x, y and shortest-arc interpolation in yaw
      between the odometry messages around its time ``t``. A scan after the last odometry
      message is placed at the last pose extrapolated with the estimated velocity by
      ``min(t - t_last, velocity_window_s)`` (odometry that lags the scan a little), then held.
      A scan before the first odometry message raises :class:`InputError`.
    * **Stack**: the last ``frames`` scans, oldest first, re-projected into the base frame at the
      last scan's pose (:func:`stack_costmaps`, the simulator's code). Until ``frames`` scans
      have come, the oldest is repeated (as the simulator does after a reset).
    * **Velocity**: a least-squares line through the odometry poses (x, y, unwrapped yaw) of the
      last ``velocity_window_s`` up to the observation's time, so a pair of messages 1 ms apart
      or a duplicated message cannot dominate; a window spanning less than half its length is
      widened back to the earlier messages until it spans that much (or holds all of them).
      ``v`` is the world velocity along the heading, ``w`` the yaw rate; no odometry span at
      all gives ``(0, 0)``.
    * **Self mask**: returns closer than ``self_mask_radius`` (m) to the base centre are dropped
      (a lidar that sees its own mount or the robot's body). The filter itself ignores no cell:
      an occupied cell inside the robot counts (the contact rule), so a self-seeing lidar needs
      this setting.
    * **Persistence** (off by default): a cell occupied in the two frames before the last (both
      re-projected into the current frame) but empty in the last is set in the last frame, so a
      single-scan dropout of a persistent obstacle does not vanish from the quasi-static
      model's view; only the output is changed (a cell is kept at most one scan too long), and
      only once three scans have come.

    Memory: every odometry message is kept (32 bytes each) and the last ``max(frames, 3)``
    scans' returns.

    The filter's ``dt`` is the control period, not the scan period: a robot's control loop
    sets ``FilterConfig(condition=Condition(dt=period_s))`` to its own period (module
    docstring).

    Args:
        grid: the costmap grid (64 x 64 cells of 0.1 m by default).
        frames: ``K`` stacked frames (an integer >= 1; 4, the simulator's, by default).
        mount: the laser's pose in the base frame.
        velocity_window_s: s (> 0), the velocity fit's window and the longest extrapolation.
        persistence: the single-scan dropout rule above.
        self_mask_radius: m (>= 0).

    Raises:
        InputError: a bad setting, naming the field in the form of :mod:`cbfqp.specs`
            (``ObservationBuilder.frames must be an integer >= 1 frames, got 0``).
    """

    def __init__(
        self,
        grid: GridSpec = GridSpec(),  # noqa: B008
        frames: int = 4,
        mount: LidarMount = LidarMount(),
        velocity_window_s: float = 0.3,
        persistence: bool = False,
        self_mask_radius: float = 0.0,
    ) -> None:
        if not isinstance(grid, GridSpec):
            raise InputError(f"grid must be a GridSpec, got {type(grid).__name__}")
        if not isinstance(mount, LidarMount):
            raise InputError(f"mount must be a LidarMount, got {type(mount).__name__}")
        self.grid, self.mount = grid, mount
        self.frames = _setting(self, "frames", frames)
        self.velocity_window_s = _setting(self, "velocity_window_s", velocity_window_s)
        self.persistence = _setting(self, "persistence", persistence)
        self.self_mask_radius = _setting(self, "self_mask_radius", self_mask_radius)
        self._odom = np.empty((64, 4))  # rows (t, x, y, unwrapped yaw); the first _n are used
        self._n = 0
        # (t, odom-frame returns [P, 2], pose (x, y, yaw)) of the last scans, oldest first
        self._scans: deque[tuple[float, np.ndarray, np.ndarray]] = deque(maxlen=max(self.frames, 3))

    # ------------------------------------------------------------------ inputs
    def add_odometry(self, t: float, x: float, y: float, yaw: float) -> None:
        """One odometry pose: time ``t`` (s), position ``x``, ``y`` (m) and ``yaw`` (rad) in the
        odom frame.

        Raises:
            InputError: a non-finite value, or ``t`` before the previous message's time (equal
                times, a duplicated message, are accepted).
        """
        t, x, y, yaw = (_finite(k, v) for k, v in (("t", t), ("x", x), ("y", y), ("yaw", yaw)))
        if self._n:
            last = self._odom[self._n - 1]
            if t < last[0]:
                raise InputError(f"odometry times must be non-decreasing, got {t} after {last[0]}")
            yaw = last[3] + _wrap(yaw - last[3])  # unwrapped: shortest arc from the last one
        if self._n == len(self._odom):
            self._odom = np.concatenate([self._odom, np.empty_like(self._odom)])
        self._odom[self._n] = (t, x, y, yaw)
        self._n += 1

    def add_scan(
        self,
        t: float,
        ranges: np.ndarray,
        angle_min: float,
        angle_increment: float,
        range_min: float,
        range_max: float,
    ) -> None:
        """One scan taken at time ``t`` (s): its returns (:func:`scan_points`, with the builder's
        mount and self mask) are kept in the odom frame at the robot's pose at ``t``.

        Raises:
            InputError: bad scan fields (:func:`scan_points`), a non-finite ``t``, ``t`` before
                the previous scan's, or no odometry at or before ``t``.
        """
        t = _finite("t", t)
        if self._scans and t < self._scans[-1][0]:
            raise InputError(
                f"scan times must be non-decreasing, got {t} after {self._scans[-1][0]}"
            )
        points, valid = scan_points(
            ranges, angle_min, angle_increment, range_min, range_max, self.mount
        )
        if self.self_mask_radius > 0.0:
            valid &= np.hypot(points[:, 0], points[:, 1]) >= self.self_mask_radius
        pose = self.pose_at(t)
        c, s = math.cos(pose[2]), math.sin(pose[2])
        p = points[valid]
        world = np.stack(
            [pose[0] + c * p[:, 0] - s * p[:, 1], pose[1] + s * p[:, 0] + c * p[:, 1]], axis=-1
        )
        self._scans.append((t, world, pose))

    # ------------------------------------------------------------------ estimates
    def pose_at(self, t: float) -> np.ndarray:
        """The robot's odom-frame pose ``(x, y, yaw)`` (m, m, rad) at time ``t`` (s), float64
        ``[3]`` (class docstring: interpolated, or extrapolated past the last message).

        Raises:
            InputError: a non-finite ``t``, or ``t`` before the first odometry message.
        """
        t = _finite("t", t)
        odom = self._odom[: self._n]
        if not self._n or t < odom[0, 0]:
            first = f"the first odometry message at {odom[0, 0]}" if self._n else "no odometry"
            raise InputError(f"no pose at t = {t}: {first}")
        last = odom[-1]
        if t >= last[0]:
            ahead = min(t - last[0], self.velocity_window_s)
            vx, vy, w = self._fit(last[0]) if ahead > 0.0 else (0.0, 0.0, 0.0)
            yaw = last[3] + w * ahead
            return np.array([last[1] + vx * ahead, last[2] + vy * ahead, _wrap(yaw)])
        k = int(np.searchsorted(odom[:, 0], t, side="right"))  # odom[k-1, 0] <= t < odom[k, 0]
        a, b = odom[k - 1], odom[k]
        f = (t - a[0]) / (b[0] - a[0])
        x, y, yaw = a[1:] + f * (b[1:] - a[1:])
        return np.array([x, y, _wrap(yaw)])

    def _fit(self, t: float) -> tuple[float, float, float]:
        """Least-squares world velocity ``(vx, vy, w)`` (m/s, m/s, rad/s) of the odometry up to
        ``t`` (s) over the velocity window (class docstring)."""
        odom = self._odom[: self._n]
        end = int(np.searchsorted(odom[:, 0], t, side="right"))
        start = int(np.searchsorted(odom[:, 0], t - self.velocity_window_s, side="left"))
        start = min(start, max(end - 1, 0))  # the last message at least, if any
        # widen back until the samples span half the window (or all messages are taken)
        while start > 0 and odom[end - 1, 0] - odom[start, 0] < 0.5 * self.velocity_window_s:
            start -= 1
        sample = odom[start:end]
        dt = sample[:, 0] - sample[:, 0].mean()
        denom = float(dt @ dt)
        if len(sample) < 2 or denom == 0.0:
            return 0.0, 0.0, 0.0
        vx, vy, w = (dt @ sample[:, 1:]) / denom
        return float(vx), float(vy), float(w)

    def velocity_at(self, t: float) -> np.ndarray:
        """The robot-frame ``(v, w)`` (m/s, rad/s) at time ``t`` (s), float64 ``[2]``: the
        window fit (class docstring), ``v`` along the heading at ``t``.

        Raises:
            InputError: as :meth:`pose_at`.
        """
        yaw = self.pose_at(t)[2]
        vx, vy, w = self._fit(t)
        return np.array([vx * math.cos(yaw) + vy * math.sin(yaw), w])

    # ------------------------------------------------------------------ output
    def observation(self) -> dict[str, np.ndarray | float]:
        """The observation at the last scan's time.

        Returns:
            ``{"costmap": float32 [frames, H, W], "velocity": float64 [2] (v, w), "time": float
            (s, the last scan's time), "pose": float64 [3] (x, y, yaw) odom-frame pose at that
            time}``; ``cbfqp.filter`` reads the first two and ignores the others.

        Raises:
            InputError: no scan yet.
        """
        if not self._scans:
            raise InputError("no scan yet: call add_scan first")
        t, _, pose = self._scans[-1]
        scans = list(self._scans)
        count = len(scans)
        slots = max(self.frames, 3)
        padded = [scans[0]] * (slots - count) + scans
        x = np.concatenate([s[1][:, 0] for s in padded])
        y = np.concatenate([s[1][:, 1] for s in padded])
        frame = np.repeat(np.arange(slots), [len(s[1]) for s in padded])
        robot = np.zeros(len(frame), dtype=np.int64)
        maps = stack_costmaps(x, y, robot, frame, pose[None, :2], pose[2:], slots, self.grid)[0]
        if self.persistence and count >= 3:
            maps[-1] = np.maximum(maps[-1], maps[-2] * maps[-3])
        return {
            "costmap": maps[slots - self.frames :],
            "velocity": self.velocity_at(t),
            "time": t,
            "pose": pose.copy(),
        }


def _setting(builder: ObservationBuilder, field: str, value: object) -> Any:
    """``value`` of setting ``field`` as :data:`_BUILDER_SPECS` stores it, else
    :class:`InputError` with the spec's message."""
    try:
        return _BUILDER_SPECS[field].check(f"{type(builder).__name__}.{field}", value)
    except ValueError as error:
        raise InputError(str(error)) from None


_BUILDER_SPECS: Mapping[str, Spec] = {
    "frames": Int(Interval(1, unit="frames")),
    "velocity_window_s": Real(Interval(0.0, low_open=True, unit="s")),
    "persistence": Instance(bool),
    "self_mask_radius": Real(Interval(0.0, unit="m")),
}
