"""The public observation builder (cbfqp.observation): synthetic scans of known geometry in every
mount and field-of-view case, no-return beams, the self mask, pose interpolation, the velocity
estimate on jittered odometry, ego-motion compensation, equality with the simulator's costmaps
on the same returns, and the input checks."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import cbfqp
from cbfqp.exceptions import InputError
from cbfqp.grid import GridSpec
from cbfqp.observation import LidarMount, ObservationBuilder, rasterize, scan_points

# A box room around the robot (base frame, robot at the origin, heading 0): walls at
# x = +-1.05 m and y = +-1.55 m, each in the middle of a cell row or column.
ROOM_X, ROOM_Y = 1.05, 1.55
ROW_FRONT, ROW_BACK = 21, 42  # floor(32 -+ 10.5)
COL_LEFT, COL_RIGHT = 16, 47  # floor(32 -+ 15.5)

FIELDS_OF_VIEW = {
    "360": (0.0, 2 * math.pi / 360, 360),
    "front-180": (-math.pi / 2, math.pi / 180, 181),
    "270-negative-min": (-3 * math.pi / 4, math.pi / 360, 541),
}
MOUNTS = {
    "centre": LidarMount(),
    "ahead-0.25": LidarMount(x=0.25),
    "rotated-90": LidarMount(yaw=math.pi / 2),
    "rotated-180": LidarMount(yaw=math.pi),
    "ahead-and-rotated": LidarMount(x=0.25, y=0.05, yaw=math.pi / 2),
}


def _room_ranges(mount: LidarMount, angle_min: float, step: float, beams: int) -> np.ndarray:
    """Exact ranges (m) from the laser at ``mount`` to the box room, per beam."""
    theta = mount.yaw + angle_min + step * np.arange(beams)  # base-frame beam directions
    c, s = np.cos(theta), np.sin(theta)
    with np.errstate(divide="ignore"):
        tx = np.where(c > 0, (ROOM_X - mount.x) / c, (-ROOM_X - mount.x) / c)
        ty = np.where(s > 0, (ROOM_Y - mount.y) / s, (-ROOM_Y - mount.y) / s)
    return np.minimum(np.abs(tx), np.abs(ty))


def _expected_cells(mount: LidarMount, angle_min: float, step: float, beams: int) -> set:
    """Cells ``(i, j)`` of the hits, by the formula of docs/conventions.md written out."""
    r = _room_ranges(mount, angle_min, step, beams)
    theta = mount.yaw + angle_min + step * np.arange(beams)
    x, y = mount.x + r * np.cos(theta), mount.y + r * np.sin(theta)
    return {
        (math.floor(32 - xi * 10), math.floor(32 - yi * 10)) for xi, yi in zip(x, y, strict=True)
    }


def _builder_at_origin(**kwargs: object) -> ObservationBuilder:
    builder = ObservationBuilder(**kwargs)
    builder.add_odometry(0.0, 0.0, 0.0, 0.0)
    return builder


@pytest.mark.parametrize("fov", FIELDS_OF_VIEW)
@pytest.mark.parametrize("mount_name", MOUNTS)
def test_a_room_lands_in_the_documented_cells(fov: str, mount_name: str) -> None:
    mount = MOUNTS[mount_name]
    angle_min, step, beams = FIELDS_OF_VIEW[fov]
    builder = _builder_at_origin(mount=mount)
    ranges = _room_ranges(mount, angle_min, step, beams)
    builder.add_scan(0.0, ranges, angle_min, step, 0.05, 12.0)
    frame = builder.observation()["costmap"][-1]
    cells = set(zip(*np.nonzero(frame), strict=True))
    assert cells == _expected_cells(mount, angle_min, step, beams)
    # every occupied cell is on a wall: its row or column is a wall's
    assert all(i in (ROW_FRONT, ROW_BACK) or j in (COL_LEFT, COL_RIGHT) for i, j in cells)
    # the directions the laser sees, and only those
    if fov == "360":
        assert frame[ROW_FRONT].sum() >= 20 and frame[ROW_BACK].sum() >= 20
    elif fov == "front-180" and mount_name in ("centre", "ahead-0.25"):
        assert frame[ROW_FRONT].sum() >= 20 and not frame[ROW_BACK].any()
    elif fov == "front-180" and mount_name == "rotated-180":
        assert frame[ROW_BACK].sum() >= 20 and not frame[ROW_FRONT].any()
    elif fov == "front-180":  # facing left: the left wall, never the right one
        assert frame[:, COL_LEFT].sum() >= 20 and not frame[:, COL_RIGHT].any()


def test_the_front_wall_one_metre_ahead_in_row_21_column_32() -> None:
    # one beam straight ahead from a laser 0.25 m ahead: the hit at x = 1.05, y = 0
    builder = _builder_at_origin(mount=LidarMount(x=0.25))
    builder.add_scan(0.0, np.array([0.8]), 0.0, 0.01, 0.0, 4.0)
    frame = builder.observation()["costmap"][-1]
    assert frame.sum() == 1 and frame[21, 32] == 1


def test_no_return_beams_mark_nothing() -> None:
    ranges = np.array([np.inf, np.nan, 4.0, 5.0, 0.0, -1.0, 0.04, 1.0, 2.5])
    points, valid = scan_points(ranges, 0.0, 0.001, 0.05, 4.0)
    assert valid.tolist() == [False] * 7 + [True, True]
    assert np.isnan(points[~valid]).all() and np.isfinite(points[valid]).all()
    assert points.shape == (9, 2) and points.dtype == np.float64
    builder = _builder_at_origin()
    builder.add_scan(0.0, ranges, 0.0, 0.001, 0.05, 4.0)
    assert builder.observation()["costmap"][-1].sum() == 2


def test_the_self_mask_drops_returns_on_the_robot() -> None:
    ranges = np.array([0.15, 0.3])  # both straight ahead-ish
    for radius, kept in ((0.0, 2), (0.2, 1), (0.35, 0)):
        builder = _builder_at_origin(self_mask_radius=radius)
        builder.add_scan(0.0, ranges, 0.0, math.pi / 2, 0.0, 4.0)
        assert builder.observation()["costmap"][-1].sum() == kept


def test_the_scan_pose_is_interpolated_between_odometry_messages() -> None:
    builder = ObservationBuilder()
    builder.add_odometry(0.0, 0.0, 0.0, 3.0)
    builder.add_odometry(1.0, 1.0, 2.0, -3.0)  # the short way round: through pi
    x, y, yaw = builder.pose_at(0.25)
    assert (x, y) == pytest.approx((0.25, 0.5))
    assert math.cos(yaw) == pytest.approx(math.cos(3.0 + 0.25 * (2 * math.pi - 6.0)))
    assert math.sin(yaw) == pytest.approx(math.sin(3.0 + 0.25 * (2 * math.pi - 6.0)))
    assert builder.pose_at(1.0) == pytest.approx([1.0, 2.0, -3.0])
    # a scan placed at the interpolated pose: a point 1 m ahead lands 1 m along the heading
    builder.add_scan(0.5, np.array([1.0]), 0.0, 0.1, 0.0, 4.0)
    obs = builder.observation()
    assert obs["time"] == 0.5 and obs["pose"][:2] == pytest.approx([0.5, 1.0])
    with pytest.raises(InputError, match="first odometry"):
        builder.pose_at(-0.1)


def test_past_the_last_odometry_message_the_pose_is_extrapolated_by_the_window_at_most() -> None:
    builder = ObservationBuilder(velocity_window_s=0.3)
    for k in range(11):
        builder.add_odometry(0.1 * k, 0.5 * 0.1 * k, 0.0, 0.0)  # 0.5 m/s along x
    assert builder.pose_at(1.1)[0] == pytest.approx(0.55)
    assert builder.pose_at(5.0)[0] == pytest.approx(0.5 + 0.5 * 0.3)


def _unicycle(t: np.ndarray, v: float, w: float) -> np.ndarray:
    yaw = 0.3 + w * t
    x = 1.0 + v / w * (np.sin(yaw) - math.sin(0.3))
    y = -2.0 - v / w * (np.cos(yaw) - math.cos(0.3))
    return np.stack([x, y, yaw], axis=-1)


def test_the_velocity_is_robust_to_jittered_odometry() -> None:
    rng = np.random.default_rng(3)
    v, w = 0.5, 0.4
    gaps = rng.uniform(0.03, 0.07, 200)
    gaps[::17] = 0.001  # 1 ms gaps
    gaps[5::23] = 0.3  # 0.3 s gaps
    t = np.cumsum(gaps)
    t = np.insert(t, 50, t[50])  # a duplicated message
    poses = _unicycle(t, v, w)
    poses[:, :2] += rng.normal(0.0, 0.002, (len(t), 2))  # 2 mm odometry noise
    builder = ObservationBuilder()
    worst_pair = 0.0
    for k, (tk, pose) in enumerate(zip(t, poses, strict=True)):
        builder.add_odometry(tk, *pose)
        if k >= 10:
            est = builder.velocity_at(tk)
            assert est == pytest.approx([v, w], abs=0.08), (k, est)
            if t[k] > t[k - 1]:
                pair = np.hypot(*(poses[k, :2] - poses[k - 1, :2])) / (t[k] - t[k - 1])
                worst_pair = max(worst_pair, pair)
    assert worst_pair > 2.0  # what one pair of messages would have read


def test_a_static_wall_keeps_its_cells_across_the_stack_while_the_robot_drives() -> None:
    # Wall at odom x = 3.05; the robot drives along +x at 1 m/s with a slight turn, one scan
    # per 0.1 s; every frame re-projected at the last pose shows the wall in the same cells.
    builder = ObservationBuilder()
    angle_min, step, beams = -math.pi / 2, math.pi / 360, 361
    for k in range(6):
        t = 0.1 * k
        x, yaw = 1.0 * t, 0.0
        builder.add_odometry(t, x, 0.0, yaw)
        theta = angle_min + step * np.arange(beams)
        ranges = np.where(np.cos(theta) > 0.2, (3.05 - x) / np.cos(theta), np.inf)
        builder.add_scan(t, ranges, angle_min, step, 0.0, 10.0)
    stack = builder.observation()["costmap"]
    row = math.floor(32 - (3.05 - 0.5) * 10)  # the wall 2.55 m ahead of the last pose
    for frame in stack:
        rows = set(np.nonzero(frame)[0])
        assert rows == {row}
        assert frame[row, 20:45].all()


def test_turning_while_driving_is_compensated() -> None:
    builder = ObservationBuilder()
    point = np.array([2.0, 0.5])  # a static post, odom frame
    for k in range(4):
        t = 0.15 * k
        x, y, yaw = 0.2 * t, 0.05 * t, 0.6 * t
        builder.add_odometry(t, x, y, yaw)
        d = point - (x, y)
        builder.add_scan(t, np.array([np.hypot(*d)]), math.atan2(d[1], d[0]) - yaw, 0.1, 0, 9)
    stack = builder.observation()["costmap"]
    cells = [tuple(np.argwhere(frame)[0]) for frame in stack]
    assert len(set(cells)) == 1 and all(frame.sum() == 1 for frame in stack)


def test_fewer_scans_than_frames_repeat_the_oldest() -> None:
    builder = _builder_at_origin()
    builder.add_scan(0.0, np.array([1.0]), 0.0, 0.1, 0.0, 4.0)
    stack = builder.observation()["costmap"]
    assert stack.shape == (4, 64, 64) and stack.dtype == np.float32
    assert all(np.array_equal(frame, stack[-1]) for frame in stack)


def test_persistence_restores_a_single_scan_dropout_once() -> None:
    builder = _builder_at_origin(persistence=True)
    seen, gone = np.array([1.0]), np.array([np.inf])
    for t, ranges in enumerate([seen, seen, gone]):
        builder.add_scan(float(t), ranges, 0.0, 0.1, 0.0, 4.0)
    assert builder.observation()["costmap"][-1].sum() == 1  # restored
    builder.add_scan(3.0, gone, 0.0, 0.1, 0.0, 4.0)
    assert builder.observation()["costmap"][-1].sum() == 0  # kept one scan too long at most
    plain = _builder_at_origin()
    for t, ranges in enumerate([seen, seen, gone]):
        plain.add_scan(float(t), ranges, 0.0, 0.1, 0.0, 4.0)
    assert plain.observation()["costmap"][-1].sum() == 0


def _border_flips(a: np.ndarray, b: np.ndarray) -> int:
    """The number of cells where stacks ``a`` and ``b`` [K, H, W] differ; each such cell must
    have an 8-neighbour set in the other stack's frame (a return moved across a border)."""
    diff = np.argwhere(a != b)
    for k, i, j in diff:
        other = b if a[k, i, j] else a
        assert other[k, max(i - 1, 0) : i + 2, max(j - 1, 0) : j + 2].any(), (k, i, j)
    return len(diff)


def test_the_simulators_costmaps_equal_the_builders_on_the_same_returns() -> None:
    from envs.core import NavCore
    from envs.scenario import load_scenario

    core = NavCore(load_scenario("sparse_4", num_robots=3), lidar_noise_std=0.01)
    rng = np.random.default_rng(11)
    core.reset(rng)
    builders = [ObservationBuilder() for _ in range(3)]
    flips = []
    for step in range(12):
        obs = core.observe()
        for n, builder in enumerate(builders):
            t = step * core.dt
            builder.add_odometry(t, *core.positions[n], core.headings[n])
            ranges = core.last_scan_ranges[n]
            builder.add_scan(t, ranges, 0.0, 2 * math.pi / core.num_beams, 0.0, core.max_range)
            mine, sims = builder.observation()["costmap"], obs["costmap"][n]
            flips.append(_border_flips(mine, sims))
        core.step(np.stack([rng.uniform(0, 1, 3), rng.uniform(-1.5, 1.5, 3)], axis=1))
    # the simulator and the builder share the stacking code; their end points differ only in
    # the last bit (the simulator casts beams in the world frame, a LaserScan is read in the
    # laser frame), which can move a return lying on a cell border to the next cell
    assert sum(flips) <= 3, flips


def test_the_observation_goes_through_the_filter() -> None:
    builder = _builder_at_origin()
    builder.add_odometry(0.1, 0.05, 0.0, 0.0)
    builder.add_scan(0.1, np.full(360, 0.6), 0.0, 2 * math.pi / 360, 0.0, 4.0)
    result = cbfqp.filter(builder.observation(), np.array([1.0, 0.0]))
    assert result.action[0] < 1.0


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: scan_points(np.zeros((2, 3)), 0, 0.1, 0, 4), "1-D"),
        (lambda: scan_points(np.array([]), 0, 0.1, 0, 4), "non-empty"),
        (lambda: scan_points(np.array([True]), 0, 0.1, 0, 4), "real numbers"),
        (lambda: scan_points(np.array(["a"]), 0, 0.1, 0, 4), "real numbers"),
        (lambda: scan_points(np.ones(3), 0, 0.0, 0, 4), "angle_increment must be non-zero"),
        (lambda: scan_points(np.ones(3), math.nan, 0.1, 0, 4), "angle_min"),
        (lambda: scan_points(np.ones(3), 0, math.inf, 0, 4), "angle_increment"),
        (lambda: scan_points(np.ones(3), 0, 0.1, 5, 4), "range_min < range_max"),
        (lambda: scan_points(np.ones(3), 0, 0.1, -1, 4), "range_min < range_max"),
        (lambda: scan_points(np.ones(3), 0, 0.1, 0, math.inf), "range_max"),
        (lambda: scan_points(np.ones(3), 0, 0.1, 0, 4, mount=(0, 0, 0)), "LidarMount"),
        (lambda: rasterize(np.zeros((3, 3)), np.ones(3, bool)), r"\[\.\.\., P, 2\]"),
        (lambda: rasterize(np.zeros((3, 2)), np.ones(3)), "valid must be bool"),
        (lambda: rasterize(np.zeros((3, 2)), np.ones(2, bool)), "valid must be bool"),
        (lambda: rasterize(np.full((1, 2), np.nan), np.ones(1, bool)), "finite"),
        (lambda: rasterize(np.zeros((1, 2)), np.ones(1, bool), (64, 64, 0.1)), "GridSpec"),
        (lambda: ObservationBuilder(frames=0), "ObservationBuilder.frames"),
        (lambda: ObservationBuilder(velocity_window_s=0), "velocity_window_s"),
        (lambda: ObservationBuilder(persistence=1), "persistence"),
        (lambda: ObservationBuilder(self_mask_radius=-0.1), "self_mask_radius"),
        (lambda: ObservationBuilder(grid=64), "GridSpec"),
        (lambda: ObservationBuilder(mount=0.25), "LidarMount"),
        (lambda: ObservationBuilder().observation(), "no scan yet"),
        (lambda: ObservationBuilder().add_odometry(math.nan, 0, 0, 0), "t must be a finite"),
        (lambda: ObservationBuilder().add_odometry(0, 0, math.inf, 0), "y must be a finite"),
        (lambda: ObservationBuilder().add_odometry(0, 0, 0, "1"), "yaw must be a finite"),
        (lambda: ObservationBuilder().add_scan(0, np.ones(3), 0, 0.1, 0, 4), "no odometry"),
        (lambda: _builder_at_origin().add_scan(-1, np.ones(3), 0, 0.1, 0, 4), "first odometry"),
        (lambda: _builder_at_origin().add_scan(math.nan, np.ones(3), 0, 0.1, 0, 4), "t must"),
        (lambda: _builder_at_origin().add_scan(0, np.ones(3), 0, 0, 0, 4), "non-zero"),
    ],
)
def test_every_bad_input_is_an_input_error(call, match: str) -> None:
    with pytest.raises(InputError, match=match):
        call()


def test_times_must_not_go_back() -> None:
    builder = _builder_at_origin()
    builder.add_odometry(1.0, 0, 0, 0)
    builder.add_odometry(1.0, 0, 0, 0)  # a duplicate is fine
    with pytest.raises(InputError, match="non-decreasing"):
        builder.add_odometry(0.5, 0, 0, 0)
    builder.add_scan(1.0, np.ones(3), 0, 0.1, 0, 4)
    with pytest.raises(InputError, match="non-decreasing"):
        builder.add_scan(0.9, np.ones(3), 0, 0.1, 0, 4)


def test_a_bad_mount_names_the_field() -> None:
    with pytest.raises(ValueError, match=r"LidarMount\.yaw must be a finite number"):
        LidarMount(yaw=math.nan)
    assert cbfqp.LidarMount is LidarMount and cbfqp.ObservationBuilder is ObservationBuilder


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.floats(-4, 4, allow_nan=False), st.floats(-4, 4, allow_nan=False), st.booleans()
        ),
        min_size=0,
        max_size=40,
    )
)
def test_rasterize_marks_exactly_the_cells_of_the_valid_points(rows: list) -> None:
    grid = GridSpec(16, 24, 0.25)
    points = np.array([(x, y) for x, y, _ in rows], dtype=np.float64).reshape(-1, 2)
    valid = np.array([v for *_, v in rows], dtype=bool)
    out = rasterize(points, valid, grid)
    expected = np.zeros(grid.shape, np.float32)
    for (x, y), v in zip(points, valid, strict=True):
        i, j = math.floor(8 - x / 0.25), math.floor(12 - y / 0.25)
        if v and 0 <= i < 16 and 0 <= j < 24:
            expected[i, j] = 1
    assert np.array_equal(out, expected)


@settings(max_examples=60, deadline=None)
@given(
    st.floats(-math.pi, math.pi),
    st.floats(0.2, 2.8),  # with the mount offset, inside the 6.4 m grid in every direction
    st.floats(-math.pi, math.pi),
    st.floats(-0.3, 0.3),
)
def test_a_point_lands_where_its_base_frame_position_says(
    beam: float, r: float, yaw: float, mx: float
) -> None:
    # one return, any mount: its cell is the cell of the base-frame point, whatever the pose
    mount = LidarMount(x=mx, yaw=yaw)
    points, valid = scan_points(np.array([r]), beam, 0.1, 0.0, 4.0, mount)
    base = np.array([mx + r * math.cos(beam + yaw), r * math.sin(beam + yaw)])
    assert valid[0] and points[0] == pytest.approx(base, abs=1e-12)
    builder = ObservationBuilder(mount=mount)
    builder.add_odometry(0.0, 3.0, -1.0, 2.0)
    builder.add_scan(0.0, np.array([r]), beam, 0.1, 0.0, 4.0)
    marked = np.argwhere(builder.observation()["costmap"][-1])
    i, j, _ = GridSpec().point_to_cell(points[0, 0], points[0, 1])
    assert len(marked) == 1
    assert abs(marked[0][0] - i) <= 1 and abs(marked[0][1] - j) <= 1  # a cell border at most
