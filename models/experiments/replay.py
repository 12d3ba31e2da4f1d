"""``cbfqp replay BAG``: a recorded ROS 2 bag (sqlite3 ``.db3`` or MCAP, read with ``rosbags``,
no ROS install) through the safety filter, scan by scan.

Per ``sensor_msgs/LaserScan`` on ``--scan-topic``, in recording order:

* the odometry poses (``nav_msgs/Odometry`` on ``--odom-topic``, stamped at or before the scan:
  what a robot would have had) and the scan go to :class:`cbfqp.observation.ObservationBuilder`,
  with the laser's mount pose in the base frame read from ``--tf-static-topic`` (the chain of
  static transforms from the base frame to the scan's frame: translation and yaw);
* the nominal action is the latest recorded command (``geometry_msgs/Twist`` on
  ``--cmd-topic``: ``linear.x`` m/s, ``angular.z`` rad/s) at or before the scan (0 before the
  first), or the constant ``--nominal V,W``;
* the safety layer (``--layer``; default :func:`cbfqp.presets.braking`, a braking horizon for
  a driver who may already be too fast) filters it with ``Condition.dt`` set to the control
  period, here the recording's median scan period (s; printed, and stored in
  ``summary.json``).

Times are the messages' header stamps (s), or the bag's receive time where a stamp is zero and
for the unstamped commands. Outputs, written only after the bag was read and checked, each file
atomically (:func:`envs.files.atomic_path`), into ``--out`` (default
``runs/replay/<bag name>``):

* ``bag/``: a rosbag2 folder (sqlite3) with ``/cmd_vel_safe`` (``geometry_msgs/msg/Twist``) and
  ``/cbf_status`` (``std_msgs/msg/String``), one message each per filtered scan, stamped at the
  scan time;
* ``replay.csv``: one row per filtered scan (:data:`CSV_COLUMNS`);
* ``trajectory.png``: the odometry path (odom frame), the scan poses coloured by how much the
  filter changed the speed;
* ``costmap.gif``: a subsample of the observations (the stacked costmaps, older frames dimmer,
  forward up) with the nominal (blue) and safe (green) actions drawn as the 1 s unicycle arc;
* ``summary.json``: counts per status, the fraction of actions changed, the ``dt`` used, the
  mount, scans per second and the real-time factor (recording span / wall time of the whole
  replay, reading and writing included).

A missing path, a file that is not a bag, a bag without the scan or odometry topic (or without
the command topic when no ``--nominal`` is given), or a topic of another message type: one line
on stderr, exit status 2, nothing written.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import tyro

from cbfqp.actions import ActionBounds
from cbfqp.cascade import CascadeFilter
from cbfqp.config import FilterConfig
from cbfqp.observation import LidarMount, ObservationBuilder, scan_points
from cbfqp.presets import braking, build_layer
from cbfqp.safety_filter import SafetyFilter
from models.cli_util import TextValue, one_line

__all__ = [
    "CSV_COLUMNS",
    "Nominal",
    "Recording",
    "ReplayConfig",
    "ReplayError",
    "ReplayRun",
    "first_scan",
    "main",
    "observations",
    "read_recording",
    "replay",
    "write_outputs",
]

REPLAY_OUT = Path("runs/replay")
"""Parent of the default ``--out`` (``runs/replay/<bag name>``)."""

CSV_COLUMNS = (
    "t_s",
    "nominal_v",
    "nominal_w",
    "safe_v",
    "safe_w",
    "status",
    "r_c",
    "slack",
    "nearest_m",
    "clearance_ahead_m",
)
"""``replay.csv``: time since the first scan (s), nominal and safe ``v`` (m/s) and ``w``
(rad/s), the filter's status, ``r_c`` (dimensionless, <= 0), slack (m), the distance from the
base centre to the scan's nearest return (m, inf without one) and the clearance ahead within
the robot's width: the nearest return with ``x > 0`` and ``|y| <= robot_radius`` (base
frame), its ``x`` minus the robot radius (m, inf without one)."""

_LASER_SCAN = "sensor_msgs/msg/LaserScan"
_ODOMETRY = "nav_msgs/msg/Odometry"
_TWIST = "geometry_msgs/msg/Twist"
_TF = "tf2_msgs/msg/TFMessage"
_GIF_FRAMES = 80
"""At most this many observations in ``costmap.gif`` (evenly spaced over the recording)."""
_CHANGED_TOL = 1e-6
"""m/s and rad/s: a safe action further than this from the box-projected nominal one counts
as changed."""


class ReplayError(ValueError):
    """A bag, topic or option that the replay refuses (the message is the one line)."""


class Nominal(tuple, TextValue):  # type: ignore[type-arg]
    """A constant nominal action ``V,W`` (m/s, rad/s), e.g. ``1.0,0.0``."""

    metavar = "V,W"

    def __new__(cls, text: object) -> Nominal:
        parts = str(text).split(",")
        try:
            values = tuple(float(p) for p in parts)
        except ValueError:
            values = ()
        if len(values) != 2 or not all(math.isfinite(v) for v in values):
            raise ValueError(f"{str(text)!r}: expected V,W, two finite numbers (m/s, rad/s)")
        return super().__new__(cls, values)


@dataclass
class ReplayConfig:
    """Replay a ROS 2 bag (sqlite3 or MCAP) through the safety filter: LaserScan and odometry
    to observations, the recorded (or a constant) command as the nominal action, dt the
    recording's median scan period; writes a bag of safe commands, a CSV, a trajectory plot,
    a costmap GIF and a summary."""

    bag: tyro.conf.Positional[Path]
    """the bag: a rosbag2 folder (metadata.yaml), or a .db3 or .mcap file"""
    scan_topic: str = "/scan"
    """sensor_msgs/msg/LaserScan topic"""
    odom_topic: str = "/odom"
    """nav_msgs/msg/Odometry topic (its pose: the base frame in the odom frame)"""
    cmd_topic: str = "/cmd_vel"
    """geometry_msgs/msg/Twist topic of the recorded command (linear.x m/s, angular.z rad/s)"""
    tf_static_topic: str = "/tf_static"
    """tf2_msgs/msg/TFMessage topic of the static transforms (the laser's mount)"""
    base_frame: str | None = None
    """the robot's base frame (default: the odometry's child_frame_id)"""
    nominal: Nominal | None = None
    """a constant nominal action V,W (m/s, rad/s) instead of the recorded command"""
    out: Path | None = None
    """output folder (default: runs/replay/<bag name>)"""
    progress: bool = True
    """a progress bar"""
    layer: Literal["braking", "single", "cascade", "lean"] = "braking"
    """safety layer: braking = cbfqp.presets.braking() (a real robot's braking horizon),
    single = the crowd-safe SafetyFilter, cascade / lean = cbfqp.presets.build_layer's"""
    persistence: bool = False
    """keep a return missing from one scan (a dropout) from the frame before (ObservationBuilder)"""
    self_mask_radius: float = 0.0
    """m: drop returns this close to the base centre (the robot's own body)"""


@dataclass
class Recording:
    """What the replay reads from a bag. Times in s since the epoch; poses in the odom frame.

    Attributes:
        name: the bag's name (its folder, or its file's stem).
        scan_t: [S] scan times.
        scans: S tuples ``(ranges [B] m, angle_min rad, angle_increment rad, range_min m,
            range_max m)``.
        odom: [M, 4] ``(t, x m, y m, yaw rad)`` sorted by time.
        cmd: [C, 3] ``(t, v m/s, w rad/s)`` sorted by time (empty without the topic).
        mount: the laser's pose in the base frame.
        base_frame, scan_frame: the frame names.
    """

    name: str
    scan_t: np.ndarray
    scans: list[tuple[np.ndarray, float, float, float, float]]
    odom: np.ndarray
    cmd: np.ndarray
    mount: LidarMount
    base_frame: str
    scan_frame: str

    @property
    def control_period(self) -> float:
        """s: the median scan period, the filter's ``dt``."""
        return float(np.median(np.diff(self.scan_t)))

    def pose_at(self, t: np.ndarray) -> np.ndarray:
        """[..., 3] ``(x, y, yaw)`` at times ``t`` (s), linearly interpolated (yaw unwrapped),
        held constant outside the odometry's span."""
        yaw = np.unwrap(self.odom[:, 3])
        return np.stack(
            [np.interp(t, self.odom[:, 0], self.odom[:, k]) for k in (1, 2)]
            + [np.interp(t, self.odom[:, 0], yaw)],
            axis=-1,
        )

    def points(self, k: int) -> np.ndarray:
        """[P, 2] the valid returns of scan ``k`` in the base frame (m)."""
        points, valid = scan_points(*self.scans[k], mount=self.mount)
        return points[valid]


@dataclass
class ReplayRun:
    """A finished replay: :data:`CSV_COLUMNS` rows, the poses and observations it needs to
    write its outputs, and its timing.

    Attributes:
        recording: what was read.
        dt: s, the control period the filter used.
        rows: one dict per filtered scan (:data:`CSV_COLUMNS`, ``t_s`` from the first scan).
        scan_index: [R] the recording's scan of each row (scans before the first odometry
            message are skipped).
        stamps_ns: [R] each row's scan time, ns since the epoch.
        gif_obs: ``(row, costmap [K, H, W])`` of the rows drawn in the GIF.
        radius: m, the filter's robot radius.
        seconds: wall time of reading and filtering (s).
    """

    recording: Recording
    dt: float
    rows: list[dict[str, Any]]
    scan_index: np.ndarray
    stamps_ns: np.ndarray
    gif_obs: list[tuple[int, np.ndarray]]
    radius: float
    seconds: float


def _stamp(header: Any, log_ns: int) -> float:
    """s: a header stamp, or the bag's receive time ``log_ns`` (ns) where the stamp is 0."""
    ns = int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)
    return (ns if ns > 0 else log_ns) * 1e-9


def _yaw(q: Any) -> float:
    """rad: the heading (rotation about z) of a quaternion."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def _connections(reader: Any, topic: str, msgtype: str, needed: bool) -> list[Any]:
    """The reader's connections on ``topic``; a :class:`ReplayError` if it has another type,
    or (``needed``) if the bag lacks it."""
    conns = [c for c in reader.connections if c.topic == topic]
    wrong = sorted({c.msgtype for c in conns} - {msgtype})
    if wrong:
        raise ReplayError(f"topic {topic} is {', '.join(wrong)}, expected {msgtype}")
    if needed and not conns:
        topics = ", ".join(sorted({c.topic for c in reader.connections})) or "none"
        raise ReplayError(f"no topic {topic} ({msgtype}) in the bag (its topics: {topics})")
    return conns


def _mount(
    transforms: dict[str, tuple[str, float, float, float]], base: str, laser: str
) -> LidarMount:
    """The pose of frame ``laser`` in frame ``base`` from static transforms ``child -> (parent,
    x m, y m, yaw rad)``: the chain ``base -> ... -> laser`` composed in the plane."""
    chain = []
    frame = laser
    while frame != base:
        if frame not in transforms or len(chain) > len(transforms):
            raise ReplayError(
                f"no static transform chain from {base} to the scan's frame {laser} on the "
                "tf_static topic (give --base-frame, or --tf-static-topic)"
            )
        chain.append(transforms[frame][1:])
        frame = transforms[frame][0]
    x = y = yaw = 0.0
    for tx, ty, tyaw in reversed(chain):
        x, y = (
            x + math.cos(yaw) * tx - math.sin(yaw) * ty,
            y + math.sin(yaw) * tx + math.cos(yaw) * ty,
        )
        yaw += tyaw
    return LidarMount(x=x, y=y, yaw=math.atan2(math.sin(yaw), math.cos(yaw)))


def read_recording(config: ReplayConfig) -> Recording:
    """Read the scans, odometry, commands and static transforms of ``config.bag``.

    Raises:
        ReplayError: a missing path, not a bag, a missing or mistyped topic, fewer than two
            scans, no odometry, no transform chain to the laser.
    """
    from rosbags.highlevel import AnyReader, AnyReaderError
    from rosbags.typesys import Stores, get_typestore

    path = Path(config.bag)
    if not path.exists():
        raise ReplayError(f"{path}: no such file or directory")
    try:
        with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
            return _read(reader, config, path)
    except (AnyReaderError, OSError) as exc:
        raise ReplayError(f"{path}: not a readable ROS 2 bag: {exc}") from None


def _read(reader: Any, config: ReplayConfig, path: Path) -> Recording:
    scan_c = _connections(reader, config.scan_topic, _LASER_SCAN, True)
    odom_c = _connections(reader, config.odom_topic, _ODOMETRY, True)
    cmd_c = _connections(reader, config.cmd_topic, _TWIST, config.nominal is None)
    tf_c = _connections(reader, config.tf_static_topic, _TF, False)
    scan_t: list[float] = []
    scans = []
    odom: list[tuple[float, float, float, float]] = []
    cmd: list[tuple[float, float, float]] = []
    transforms: dict[str, tuple[str, float, float, float]] = {}
    scan_frame = child_frame = ""
    for conn, log_ns, raw in reader.messages(connections=scan_c + odom_c + cmd_c + tf_c):
        msg = reader.deserialize(raw, conn.msgtype)
        if conn in scan_c:
            scan_t.append(_stamp(msg.header, log_ns))
            scan_frame = scan_frame or msg.header.frame_id
            ranges = np.asarray(msg.ranges, dtype=np.float64)
            scans.append((ranges, msg.angle_min, msg.angle_increment, msg.range_min, msg.range_max))
        elif conn in odom_c:
            pose = msg.pose.pose
            odom.append(
                (
                    _stamp(msg.header, log_ns),
                    pose.position.x,
                    pose.position.y,
                    _yaw(pose.orientation),
                )
            )
            child_frame = child_frame or msg.child_frame_id
        elif conn in cmd_c:
            cmd.append((log_ns * 1e-9, msg.linear.x, msg.angular.z))
        else:
            for tf in msg.transforms:
                tr = tf.transform
                transforms[tf.child_frame_id.lstrip("/")] = (
                    tf.header.frame_id.lstrip("/"),
                    tr.translation.x,
                    tr.translation.y,
                    _yaw(tr.rotation),
                )
    if len(scans) < 2:
        raise ReplayError(f"topic {config.scan_topic} has {len(scans)} message(s); need 2")
    if not odom:
        raise ReplayError(f"topic {config.odom_topic} has no message")
    base = (config.base_frame or child_frame).lstrip("/")
    scan_frame = scan_frame.lstrip("/")
    mount = LidarMount() if scan_frame in ("", base) else _mount(transforms, base, scan_frame)
    order = np.argsort(scan_t, kind="stable")
    return Recording(
        name=path.stem if path.is_file() else path.name,
        scan_t=np.asarray(scan_t)[order],
        scans=[scans[k] for k in order],
        odom=np.asarray(sorted(odom)),
        cmd=np.asarray(sorted(cmd)).reshape(-1, 3),
        mount=mount,
        base_frame=base,
        scan_frame=scan_frame,
    )


def _layer(name: str, dt: float) -> SafetyFilter | CascadeFilter:
    """The safety layer ``name`` (:func:`cbfqp.presets.build_layer`) with every stage's
    ``Condition.dt`` (and so its quasi-static world model) set to ``dt`` (s)."""
    if name == "braking":
        return SafetyFilter(braking(dt=dt))
    if name == "single":
        return SafetyFilter(FilterConfig().override(dt=dt))
    cascade = build_layer(name)
    return CascadeFilter([SafetyFilter(stage.config.override(dt=dt)) for stage in cascade.stages])


def _clearances(points: np.ndarray, radius: float) -> tuple[float, float]:
    """m: the distance from the base centre to the nearest of ``points`` [P, 2] (base frame),
    and the clearance ahead within the robot's width (:data:`CSV_COLUMNS`); inf without one."""
    if points.size == 0:
        return math.inf, math.inf
    nearest = float(np.hypot(points[:, 0], points[:, 1]).min())
    ahead = points[(points[:, 0] > 0) & (np.abs(points[:, 1]) <= radius), 0]
    return nearest, float(ahead.min() - radius) if ahead.size else math.inf


def first_scan(rec: Recording) -> int:
    """The recording's first scan at or after its first odometry message (the replay skips
    the scans before it)."""
    return int(np.searchsorted(rec.scan_t, rec.odom[0, 0], side="left"))


def observations(
    config: ReplayConfig, rec: Recording
) -> Iterator[tuple[int, float, dict[str, np.ndarray], np.ndarray]]:
    """``(scan index, scan time s, observation, nominal action [2])`` per scan from
    :func:`first_scan` on, in recording order: the observation of
    :class:`~cbfqp.observation.ObservationBuilder` (``--persistence``, ``--self-mask-radius``)
    fed the odometry up to the scan, and the nominal action (module docstring)."""
    builder = ObservationBuilder(
        mount=rec.mount,
        persistence=config.persistence,
        self_mask_radius=config.self_mask_radius,
    )
    odom_next = 0
    for k in range(first_scan(rec), len(rec.scans)):
        t = rec.scan_t[k]
        while odom_next < len(rec.odom) and rec.odom[odom_next, 0] <= t:
            builder.add_odometry(*rec.odom[odom_next])
            odom_next += 1
        builder.add_scan(t, *rec.scans[k])
        obs = builder.observation()
        if config.nominal is not None:
            nominal = np.asarray(config.nominal, dtype=np.float64)
        else:
            c = int(np.searchsorted(rec.cmd[:, 0], t, side="right")) - 1
            nominal = rec.cmd[c, 1:] if c >= 0 else np.zeros(2)
        yield k, t, obs, nominal


def replay(config: ReplayConfig, recording: Recording | None = None) -> ReplayRun:
    """Filter every scan of the bag (module docstring); ``recording`` if already read.

    Raises:
        ReplayError: as :func:`read_recording`, or a bad ``--self-mask-radius``.
    """
    from tqdm import tqdm

    start = time.perf_counter()
    if not (math.isfinite(config.self_mask_radius) and config.self_mask_radius >= 0):
        raise ReplayError(
            f"--self-mask-radius {config.self_mask_radius}: expected a number >= 0 (m)"
        )
    rec = recording if recording is not None else read_recording(config)
    dt = rec.control_period
    layer = _layer(config.layer, dt)
    radius = layer.config.barrier.robot_radius
    bounds = ActionBounds()
    first = first_scan(rec)
    gif_rows = set(np.linspace(first, len(rec.scans) - 1, _GIF_FRAMES).astype(int).tolist())
    rows: list[dict[str, Any]] = []
    gif_obs: list[tuple[int, np.ndarray]] = []
    steps = tqdm(
        observations(config, rec),
        total=len(rec.scans) - first,
        desc="replay",
        unit="scan",
        disable=not config.progress,
    )
    for k, t, obs, nominal in steps:
        result = layer.filter(obs, nominal)
        safe = np.asarray(result.action, dtype=np.float64).reshape(2)
        nearest, ahead = _clearances(rec.points(k), radius)
        rows.append(
            {
                "t_s": t - rec.scan_t[0],
                "nominal_v": float(nominal[0]),
                "nominal_w": float(nominal[1]),
                "safe_v": float(safe[0]),
                "safe_w": float(safe[1]),
                "status": str(np.asarray(result.status).reshape(-1)[0]),
                "r_c": float(np.asarray(result.r_c).reshape(-1)[0]),
                "slack": float(np.asarray(result.slack).reshape(-1)[0]),
                "nearest_m": nearest,
                "clearance_ahead_m": ahead,
                "changed": bool(
                    np.abs(safe - np.clip(nominal, bounds.low, bounds.high)).max() > _CHANGED_TOL
                ),
            }
        )
        if k in gif_rows:
            gif_obs.append((len(rows) - 1, np.asarray(obs["costmap"])))
    return ReplayRun(
        recording=rec,
        dt=dt,
        rows=rows,
        scan_index=np.arange(first, len(rec.scans)),
        stamps_ns=np.round(rec.scan_t[first:] * 1e9).astype(np.int64),
        gif_obs=gif_obs,
        radius=radius,
        seconds=time.perf_counter() - start,
    )


def _write_bag(run: ReplayRun, folder: Path) -> None:
    """The rosbag2 folder ``folder`` (``/cmd_vel_safe``, ``/cbf_status``), built in a temporary
    folder beside it and moved into place (an older one is removed only then)."""
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    twist, vector3, string = (
        store.types["geometry_msgs/msg/Twist"],
        store.types["geometry_msgs/msg/Vector3"],
        store.types["std_msgs/msg/String"],
    )
    tmp = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", dir=folder.parent))
    try:
        with Writer(tmp / folder.name, version=8) as writer:
            cmd = writer.add_connection("/cmd_vel_safe", twist.__msgtype__, typestore=store)
            status = writer.add_connection("/cbf_status", string.__msgtype__, typestore=store)
            for row, stamp in zip(run.rows, run.stamps_ns.tolist(), strict=True):
                msg = twist(
                    linear=vector3(x=row["safe_v"], y=0.0, z=0.0),
                    angular=vector3(x=0.0, y=0.0, z=row["safe_w"]),
                )
                writer.write(cmd, stamp, store.serialize_cdr(msg, twist.__msgtype__))
                text = string(data=row["status"])
                writer.write(status, stamp, store.serialize_cdr(text, string.__msgtype__))
        old = folder.with_name(f".{folder.name}.old")
        if folder.exists():
            os.replace(folder, old)
        os.replace(tmp / folder.name, folder)
        shutil.rmtree(old, ignore_errors=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _plot_trajectory(run: ReplayRun, path: Path) -> None:
    """``trajectory.png``: the odometry path, the scan poses coloured by ``v_nominal - v_safe``
    (m/s; 0 where the filter left the speed)."""
    from matplotlib.figure import Figure  # no pyplot: the session's backend is left alone

    from envs.files import atomic_path

    rec = run.recording
    pose = rec.pose_at(rec.scan_t[run.scan_index])
    braked = np.array([max(r["nominal_v"] - r["safe_v"], 0.0) for r in run.rows])
    changed = np.array([r["changed"] for r in run.rows])
    fig = Figure(figsize=(7, 6), layout="constrained")
    ax = fig.subplots()
    ax.plot(rec.odom[:, 1], rec.odom[:, 2], color="0.7", lw=1, label="odometry")
    ax.scatter(pose[~changed, 0], pose[~changed, 1], s=6, color="tab:blue", label="unchanged")
    sc = ax.scatter(
        pose[changed, 0],
        pose[changed, 1],
        s=14,
        c=braked[changed],
        cmap="autumn_r",
        vmin=0,
        label="changed",
    )
    fig.colorbar(sc, ax=ax, label="speed removed by the filter (m/s)", shrink=0.8)
    ax.set(aspect="equal", xlabel="x (m, odom)", ylabel="y (m, odom)")
    ax.set_title(
        f"{rec.name}: {int(changed.sum())}/{changed.size} actions changed, dt {run.dt:.3f} s",
        fontsize=10,
    )
    ax.legend(loc="best", fontsize=8)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100)


def _arc(v: float, w: float, scale: float, steps: int = 12) -> list[tuple[float, float]]:
    """Image points (px, forward up) of the unicycle arc of ``(v, w)`` over 1 s from the image
    centre, ``scale`` px per m."""
    t = np.linspace(0.0, 1.0, steps)
    th = w * t
    x = np.where(abs(w) > 1e-9, v * np.sin(th) / (w if abs(w) > 1e-9 else 1.0), v * t)
    y = np.where(abs(w) > 1e-9, v * (1 - np.cos(th)) / (w if abs(w) > 1e-9 else 1.0), 0.0)
    return [(float(-yy * scale), float(-xx * scale)) for xx, yy in zip(x, y, strict=True)]


def _write_gif(run: ReplayRun, path: Path) -> None:
    """``costmap.gif``: each drawn observation's stack (newest brightest), forward up, the
    robot's disc, and the nominal (blue) and safe (green) actions' 1 s arcs."""
    from PIL import Image, ImageDraw

    from envs.files import atomic_path

    zoom = 4
    frames = []
    for row, costmap in run.gif_obs:
        k, h, w = costmap.shape
        weights = np.linspace(0.35, 1.0, k)[:, None, None]
        image = (255 * (costmap > 0.5) * weights).max(axis=0).astype(np.uint8)
        frame = Image.fromarray(image).resize((w * zoom, h * zoom), Image.NEAREST).convert("RGB")
        draw = ImageDraw.Draw(frame)
        scale = zoom / 0.1  # px per m (0.1 m cells)
        cx, cy = w * zoom / 2, h * zoom / 2
        r = run.radius * scale
        draw.ellipse((cx - r, cy - r, cx + r, cy + r), outline=(200, 200, 200))
        data = run.rows[row]
        for (v, om), colour in (
            ((data["nominal_v"], data["nominal_w"]), (80, 140, 255)),
            ((data["safe_v"], data["safe_w"]), (60, 220, 60)),
        ):
            draw.line([(cx + px, cy + py) for px, py in _arc(v, om, scale)], fill=colour, width=2)
        draw.text((3, 3), f"t {data['t_s']:.1f} s  {data['status']}", fill=(255, 255, 0))
        frames.append(frame)
    with atomic_path(path) as tmp:
        frames[0].save(tmp, save_all=True, append_images=frames[1:], duration=150, loop=0)


def write_outputs(run: ReplayRun, out: Path, wall_start: float) -> dict[str, Any]:
    """Write every output of ``run`` into ``out`` (module docstring); returns the summary.
    ``wall_start`` (``time.perf_counter()``) is when the replay began, for the real-time
    factor."""
    from envs.files import csv_text, json_ready, write_text_atomic

    out.mkdir(parents=True, exist_ok=True)
    _write_bag(run, out / "bag")
    write_text_atomic(out / "replay.csv", csv_text(run.rows, CSV_COLUMNS))
    _plot_trajectory(run, out / "trajectory.png")
    _write_gif(run, out / "costmap.gif")
    rec = run.recording
    statuses = [r["status"] for r in run.rows]
    wall = time.perf_counter() - wall_start
    span = float(rec.scan_t[-1] - rec.scan_t[0])
    summary = {
        "bag": rec.name,
        "scans": len(rec.scans),
        "filtered": len(run.rows),
        "skipped_before_odometry": len(rec.scans) - len(run.rows),
        "status_counts": {s: statuses.count(s) for s in sorted(set(statuses))},
        "fraction_changed": float(np.mean([r["changed"] for r in run.rows])),
        "dt_s": run.dt,
        "dt_source": "median scan period",
        "mount": {"x_m": rec.mount.x, "y_m": rec.mount.y, "yaw_rad": rec.mount.yaw},
        "base_frame": rec.base_frame,
        "scan_frame": rec.scan_frame,
        "recording_s": span,
        "filter_wall_s": run.seconds,
        "wall_s": wall,
        "scans_per_s": len(run.rows) / wall,
        "real_time_factor": span / wall,
    }
    write_text_atomic(out / "summary.json", json.dumps(json_ready(summary), indent=2) + "\n")
    return summary


def _fail(prog: str, message: object) -> int:
    """Print ``<prog>: <message>`` on stderr as one line; returns the exit status 2."""
    print(f"{prog}: {one_line(message)}", file=sys.stderr)
    return 2


def main(argv: Sequence[str] | None = None, prog: str = "cbfqp replay") -> int:
    """``cbfqp replay`` (module docstring); returns the exit status."""
    from envs.files import check_output_dir
    from models.cli_util import parse

    config = parse(ReplayConfig, argv, prog)
    start = time.perf_counter()
    bag = Path(config.bag)
    out = (
        config.out
        if config.out is not None
        else REPLAY_OUT / (bag.stem if bag.is_file() else bag.name)
    )
    try:
        check_output_dir(out)
    except ValueError as exc:
        return _fail(prog, f"--out {out}: {exc}")
    try:
        recording = read_recording(config)
        mount = recording.mount
        print(
            f"{recording.name}: {len(recording.scans)} scans, dt = "
            f"{recording.control_period:.4f} s (median scan period), laser at ({mount.x:.3f} m, "
            f"{mount.y:.3f} m, {mount.yaw:.3f} rad) in {recording.base_frame}",
            file=sys.stderr,
        )
        run = replay(config, recording)
    except ReplayError as exc:
        return _fail(prog, exc)
    summary = write_outputs(run, out, start)
    print(
        f"{out}: {summary['filtered']} scans, {100 * summary['fraction_changed']:.1f}% changed "
        f"{summary['status_counts']}, dt {summary['dt_s']:.4f} s, "
        f"{summary['scans_per_s']:.0f} scans/s, {summary['real_time_factor']:.1f}x real time"
    )
    return 0
