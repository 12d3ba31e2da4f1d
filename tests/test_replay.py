"""``cbfqp replay BAG`` on the two shared real recordings (``tests/data/real/``, decompressed
once per session) and on synthetic bags written here with rosbags' Writer: the checks that a
replay on human driving must pass, the outputs, and one-line errors for bad bags.

The checks, per bag, on ``replay.csv``:

* recorded command as the nominal: under 1% of the actions are changed (safe further than
  1e-6 from the box-projected nominal) where the nearest return is more than 0.6 m from the
  base centre;
* the disc check: holding the safe action for one control period ``dt`` along its unicycle
  arc (sampled every ``dt / 20``), the robot's disc (radius 0.2 m) never reaches a return it
  was clear of, the returns being the *next* scan's, placed in the current base frame through
  the odometry (so obstacles that moved are included); a return is clear when it is more than
  the radius from the base centre now;
* ``--nominal 1.0,0.0``: the safe speed is at most 0.3 m/s wherever the clearance ahead within
  the robot's width is under 0.5 m.
"""

from __future__ import annotations

import csv
import json
import lzma
import math
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags")

from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from cbfqp.presets import BRAKING_T_H, braking
from models.experiments.cli import main
from models.experiments.replay import ReplayConfig, read_recording

DATA = Path(__file__).parent / "data" / "real"
BAGS = ("macfirst_floor_take_2", "wean_robotdata1")
RADIUS = 0.2  # m, the filter's robot radius (FilterConfig().barrier.robot_radius)
STORE = get_typestore(Stores.ROS2_HUMBLE)


@pytest.fixture(scope="session")
def real_bags(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The shared bags, decompressed (stdlib lzma) into a session folder."""
    root = tmp_path_factory.mktemp("real")
    bags = {}
    for name in BAGS:
        folder = root / name
        folder.mkdir()
        shutil.copy(DATA / name / "metadata.yaml", folder)
        for packed in (DATA / name).glob("*.xz"):
            (folder / packed.stem).write_bytes(lzma.decompress(packed.read_bytes()))
        bags[name] = folder
    return bags


def _replay(bag: Path, out: Path, *options: str) -> tuple[list[dict[str, float | str]], dict]:
    """Run ``cbfqp replay`` and read back its CSV rows (numbers as floats) and summary."""
    assert main(["replay", str(bag), "--out", str(out), "--no-progress", *options]) == 0
    with open(out / "replay.csv", newline="") as handle:
        rows = [
            {k: (v if k == "status" else float(v)) for k, v in row.items()}
            for row in csv.DictReader(handle)
        ]
    return rows, json.loads((out / "summary.json").read_text())


@pytest.fixture(scope="session")
def replays(
    real_bags: dict[str, Path], tmp_path_factory: pytest.TempPathFactory
) -> Callable[[str, str], tuple[list[dict], dict]]:
    """``(bag, "recorded" | "full") -> (rows, summary)``, each replay run once."""
    cache: dict[tuple[str, str], tuple[list[dict], dict]] = {}

    def get(name: str, nominal: str) -> tuple[list[dict], dict]:
        if (name, nominal) not in cache:
            options = ("--nominal", "1.0,0.0") if nominal == "full" else ()
            out = tmp_path_factory.mktemp(f"{name}-{nominal}")
            cache[name, nominal] = _replay(real_bags[name], out / "replay", *options)
        return cache[name, nominal]

    return get


def _changed(row: dict) -> bool:
    nominal = np.clip([row["nominal_v"], row["nominal_w"]], [0.0, -1.5], [1.0, 1.5])
    return bool(np.abs(np.array([row["safe_v"], row["safe_w"]]) - nominal).max() > 1e-6)


def _arc(v: float, w: float, t: np.ndarray) -> np.ndarray:
    """[T, 2] unicycle positions after times ``t`` (s) from the origin, heading +x."""
    if abs(w) < 1e-9:
        return np.stack([v * t, np.zeros_like(t)], axis=-1)
    return np.stack([v * np.sin(w * t) / w, v * (1 - np.cos(w * t)) / w], axis=-1)


def _disc_violations(bag: Path, rows: list[dict], dt: float) -> tuple[int, float]:
    """The disc check of the module docstring: (violations, smallest margin in m between the
    disc and a return it was clear of)."""
    rec = read_recording(ReplayConfig(bag=bag))
    first = len(rec.scans) - len(rows)
    violations, margin = 0, math.inf
    times = np.linspace(0.0, dt, 21)
    for n, row in enumerate(rows[:-1]):
        k = first + n
        here, there = rec.pose_at(rec.scan_t[k]), rec.pose_at(rec.scan_t[k + 1])
        points = rec.points(k + 1)
        c, s = math.cos(there[2]), math.sin(there[2])
        world = there[:2] + points @ np.array([[c, s], [-s, c]])
        c, s = math.cos(here[2]), math.sin(here[2])
        local = (world - here[:2]) @ np.array([[c, -s], [s, c]])
        clear = local[np.hypot(local[:, 0], local[:, 1]) > RADIUS]
        if clear.size == 0:
            continue
        path = _arc(row["safe_v"], row["safe_w"], times)
        gap = np.hypot(*(clear[None, :, :] - path[:, None, :]).transpose(2, 0, 1)).min() - RADIUS
        margin = min(margin, float(gap))
        violations += int(gap < 0)
    return violations, margin


@pytest.mark.parametrize("name", BAGS)
def test_recorded_driving_is_left_alone_far_from_returns(replays, name: str) -> None:
    rows, _ = replays(name, "recorded")
    far = [r for r in rows if r["nearest_m"] > 0.6]
    assert len(far) > 0.5 * len(rows)
    changed = sum(_changed(r) for r in far)
    assert changed < 0.01 * len(far), (changed, len(far))


@pytest.mark.parametrize("nominal", ["recorded", "full"])
@pytest.mark.parametrize("name", BAGS)
def test_the_disc_never_reaches_a_return_it_was_clear_of(
    real_bags, replays, name: str, nominal: str
) -> None:
    rows, summary = replays(name, nominal)
    violations, margin = _disc_violations(real_bags[name], rows, summary["dt_s"])
    assert violations == 0, (violations, margin)


@pytest.mark.parametrize("name", BAGS)
def test_full_ahead_is_slowed_near_an_obstacle_ahead(replays, name: str) -> None:
    rows, _ = replays(name, "full")
    close = [r for r in rows if r["clearance_ahead_m"] < 0.5]
    assert all(r["safe_v"] <= 0.3 + 1e-9 for r in close), [r["safe_v"] for r in close]
    assert all(r["nominal_v"] == 1.0 for r in rows)


@pytest.mark.parametrize("name", BAGS)
def test_real_replay_outputs(real_bags, replays, name: str) -> None:
    rows, summary = replays(name, "recorded")
    rec = read_recording(ReplayConfig(bag=real_bags[name]))
    assert summary["dt_s"] == pytest.approx(float(np.median(np.diff(rec.scan_t))))
    assert summary["filtered"] == len(rows) > 0.9 * summary["scans"]
    assert summary["real_time_factor"] >= 20
    assert summary["wall_s"] < 60
    assert all(np.isfinite([r["safe_v"], r["safe_w"]]).all() for r in rows)


# --- synthetic bags ---------------------------------------------------------------------------

WALL_X = 2.0  # m, a wall x = WALL_X in the odom frame (robot driving +x towards it)
MOUNT = (
    0.1,
    0.05,
    math.pi / 2,
)  # laser in base_link: x m, y m, yaw rad (rotated, as on a Create 3)


def _quaternion(yaw: float) -> object:
    q = STORE.types["geometry_msgs/msg/Quaternion"]
    return q(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))


def _header(t: float, frame: str) -> object:
    time_t = STORE.types["builtin_interfaces/msg/Time"]
    sec = int(t)
    return STORE.types["std_msgs/msg/Header"](
        stamp=time_t(sec=sec, nanosec=round((t - sec) * 1e9)), frame_id=frame
    )


def write_wall_bag(
    path: Path,
    speed: float = 0.5,
    period: float = 0.1,
    steps: int = 30,
    storage: StoragePlugin = StoragePlugin.SQLITE3,
    scan_type: str = "sensor_msgs/msg/LaserScan",
) -> Path:
    """A bag of a robot driving at ``speed`` (m/s) from x = 0 towards the wall x = WALL_X, with
    a 360-beam laser at :data:`MOUNT`, scans and odometry every ``period`` (s), the command
    ``(speed, 0)`` and the mount on ``/tf_static``. ``scan_type`` other than LaserScan writes
    ``/scan`` as a String instead."""
    types = STORE.types
    vec, point = types["geometry_msgs/msg/Vector3"], types["geometry_msgs/msg/Point"]
    t0 = 1_700_000_000.0
    with Writer(path, version=8, storage_plugin=storage) as writer:
        scan_c = writer.add_connection("/scan", scan_type, typestore=STORE)
        odom_c = writer.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=STORE)
        cmd_c = writer.add_connection("/cmd_vel", "geometry_msgs/msg/Twist", typestore=STORE)
        tf_c = writer.add_connection("/tf_static", "tf2_msgs/msg/TFMessage", typestore=STORE)
        mount = types["geometry_msgs/msg/TransformStamped"](
            header=_header(t0, "base_link"),
            child_frame_id="laser",
            transform=types["geometry_msgs/msg/Transform"](
                translation=vec(x=MOUNT[0], y=MOUNT[1], z=0.2), rotation=_quaternion(MOUNT[2])
            ),
        )
        tf = types["tf2_msgs/msg/TFMessage"](transforms=[mount])
        writer.write(tf_c, int(t0 * 1e9), STORE.serialize_cdr(tf, tf.__msgtype__))
        beams = 360
        angles = -math.pi + 2 * math.pi * np.arange(beams) / beams
        for k in range(steps):
            t = t0 + k * period
            x = speed * k * period
            ns = round(t * 1e9)
            pose = types["geometry_msgs/msg/PoseWithCovariance"](
                pose=types["geometry_msgs/msg/Pose"](
                    position=point(x=x, y=0.0, z=0.0), orientation=_quaternion(0.0)
                ),
                covariance=np.zeros(36),
            )
            twist = types["geometry_msgs/msg/TwistWithCovariance"](
                twist=types["geometry_msgs/msg/Twist"](
                    linear=vec(x=speed, y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=0.0)
                ),
                covariance=np.zeros(36),
            )
            odom = types["nav_msgs/msg/Odometry"](
                header=_header(t, "odom"), child_frame_id="base_link", pose=pose, twist=twist
            )
            writer.write(odom_c, ns, STORE.serialize_cdr(odom, odom.__msgtype__))
            cmd = types["geometry_msgs/msg/Twist"](
                linear=vec(x=speed, y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=0.0)
            )
            writer.write(cmd_c, ns, STORE.serialize_cdr(cmd, cmd.__msgtype__))
            # beam direction in base_link: angle + mount yaw; the wall is WALL_X - x - MOUNT_x ahead
            heading = np.cos(angles + MOUNT[2])
            gap = WALL_X - x - MOUNT[0]
            with np.errstate(divide="ignore"):
                ranges = np.where(heading > 1e-6, gap / heading, np.inf)
            ranges = np.where(ranges < 8.0, ranges, np.inf).astype(np.float32)
            if scan_type == "sensor_msgs/msg/LaserScan":
                scan = types[scan_type](
                    header=_header(t, "laser"),
                    angle_min=-math.pi,
                    angle_max=math.pi - 2 * math.pi / beams,
                    angle_increment=2 * math.pi / beams,
                    time_increment=0.0,
                    scan_time=period,
                    range_min=0.05,
                    range_max=8.0,
                    ranges=ranges,
                    intensities=np.zeros(0, np.float32),
                )
            else:
                scan = types[scan_type](data="not a scan")
            writer.write(scan_c, ns, STORE.serialize_cdr(scan, scan.__msgtype__))
    return path


@pytest.mark.parametrize("storage", [StoragePlugin.SQLITE3, StoragePlugin.MCAP])
def test_synthetic_wall(tmp_path: Path, storage: StoragePlugin) -> None:
    bag = write_wall_bag(tmp_path / "wall", storage=storage)
    rows, summary = _replay(bag, tmp_path / "out", "--nominal", "1.0,0.0")
    assert summary["dt_s"] == pytest.approx(0.1, abs=1e-6)
    assert summary["mount"] == pytest.approx(
        {"x_m": MOUNT[0], "y_m": MOUNT[1], "yaw_rad": MOUNT[2]}
    )
    assert len(rows) == 30
    for k, row in enumerate(rows):
        ahead = WALL_X - 0.5 * k * 0.1  # m from the base centre to the wall
        assert row["nearest_m"] == pytest.approx(ahead, abs=1e-4)
        assert row["clearance_ahead_m"] == pytest.approx(ahead - RADIUS, abs=1e-4)
    for k, row in enumerate(rows):
        assert row["safe_v"] <= _wall_bound(WALL_X - 0.5 * k * 0.1, 0.5, 0.1) + 0.01
    assert rows[0]["safe_v"] == pytest.approx(1.0)  # 2 m from the wall: full speed kept
    assert _disc_violations(bag, rows, summary["dt_s"])[0] == 0
    for name in ("trajectory.png", "costmap.gif", "summary.json"):
        assert (tmp_path / "out" / name).stat().st_size > 0
    with AnyReader([tmp_path / "out" / "bag"], default_typestore=STORE) as reader:
        got: dict[str, list] = {}
        for conn, stamp, raw in reader.messages():
            got.setdefault(conn.topic, []).append((stamp, reader.deserialize(raw, conn.msgtype)))
    assert {c: len(m) for c, m in got.items()} == {"/cmd_vel_safe": 30, "/cbf_status": 30}
    safe = got["/cmd_vel_safe"]
    assert [m.linear.x for _, m in safe] == pytest.approx([r["safe_v"] for r in rows])
    assert [m.data for _, m in got["/cbf_status"]] == [r["status"] for r in rows]
    assert safe[1][0] - safe[0][0] == pytest.approx(1e8, abs=1e3)  # at the scan times (1 us)


def _wall_bound(ahead: float, measured_v: float, dt: float) -> float:
    """m/s: the fastest head-on speed the default filter's condition allows with the wall
    ``ahead`` m from the base centre, the measured speed ``measured_v`` (m/s) and period ``dt``
    (s): ``h = r - v_c t_h - r_min`` on the nearest wall cell (centre at distance ``r``, m),
    ``h_next = r - v dt - v t_h - r_min >= (1 - alpha) h``, so
    ``v <= (alpha (r - r_min) + (1 - alpha) measured_v t_h) / (dt + t_h)``."""
    x_cell = (32 - math.floor(32 - ahead / 0.1) - 0.5) * 0.1
    r = math.hypot(x_cell, 0.05)
    alpha, r_min, t_h = 0.3, 0.35, 0.3
    return max(alpha * (r - r_min) + (1 - alpha) * measured_v * t_h, 0.0) / (dt + t_h)


def test_synthetic_full_ahead_slowed_under_half_a_metre(tmp_path: Path) -> None:
    """At most 0.3 m/s within 0.5 m of a wall ahead, on a wall the open-loop recording keeps
    driving at (0.5 m/s), behind the replay's default braking horizon."""
    rows, _ = _replay(write_wall_bag(tmp_path / "wall"), tmp_path / "out", "--nominal", "1.0,0.0")
    close = [r for r in rows if r["clearance_ahead_m"] < 0.5]
    assert close and all(r["safe_v"] <= 0.3 for r in close)


def test_the_crowd_safe_filter_lets_a_fast_recording_keep_its_speed(tmp_path: Path) -> None:
    """Why the replay's default is the braking horizon: the crowd-safe default only asks a cell
    already inside ``r_min + v0 t_h`` not to get worse, so with the recording's measured 0.5
    m/s it allows ``(alpha (r - r_min) + (1 - alpha) v0 t_h) / (dt + t_h)`` head-on, above
    0.3 m/s at 0.5 m clearance."""
    wall = write_wall_bag(tmp_path / "wall")
    rows, _ = _replay(wall, tmp_path / "out", "--nominal", "1.0,0.0", "--layer", "single")
    close = [r for r in rows if r["clearance_ahead_m"] < 0.5]
    assert close and max(r["safe_v"] for r in close) > 0.3


def test_synthetic_recorded_command(tmp_path: Path) -> None:
    """The recorded command is the nominal action: 0.5 m/s, braked near the wall."""
    bag = write_wall_bag(tmp_path / "wall", steps=34)
    rows, _ = _replay(bag, tmp_path / "out")
    assert all(r["nominal_v"] == pytest.approx(0.5) for r in rows)
    # the braking horizon leaves 0.5 m/s alone while the wall is beyond r_min + v (dt + t_h)
    reach = braking().barrier.r_min + 0.5 * (0.1 + BRAKING_T_H)
    far = [r for r in rows if r["nearest_m"] > reach + 0.05]
    assert far and not any(_changed(r) for r in far)
    assert rows[-1]["safe_v"] < 0.5


def _refused(capsys: pytest.CaptureFixture[str], out: Path, *argv: str) -> str:
    try:
        status = main(["replay", *argv, "--out", str(out), "--no-progress"])
    except SystemExit as exc:  # the parser's refusal (models.cli_util.parse)
        status = exc.code
    assert status == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1, err
    assert not out.exists()
    return err


def test_bad_bags_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    assert "no such file" in _refused(capsys, out, str(tmp_path / "missing"))
    junk = tmp_path / "junk.db3"
    junk.write_bytes(b"not a bag")
    assert "not a readable ROS 2 bag" in _refused(capsys, out, str(junk))
    wall = write_wall_bag(tmp_path / "wall", steps=3)
    assert "no topic /laser" in _refused(capsys, out, str(wall), "--scan-topic", "/laser")
    assert "no topic /o" in _refused(capsys, out, str(wall), "--odom-topic", "/o")
    assert "no topic /c" in _refused(capsys, out, str(wall), "--cmd-topic", "/c")
    err = _refused(capsys, out, str(wall), "--odom-topic", "/cmd_vel")
    assert "is geometry_msgs/msg/Twist, expected nav_msgs/msg/Odometry" in err
    strings = write_wall_bag(tmp_path / "strings", steps=3, scan_type="std_msgs/msg/String")
    assert "expected sensor_msgs/msg/LaserScan" in _refused(capsys, out, str(strings))
    assert "no static transform" in _refused(capsys, out, str(wall), "--base-frame", "base")
    assert "V,W" in _refused(capsys, out, str(wall), "--nominal", "1.0")
