"""The simulator against its brute-force reference: bit-identical.

The simulator culls by range (``envs.core``, ``envs.lidar``, ``envs.geometry``): the nearest
other robot of the clearances comes from a k-d tree, the clearance to the obstacles is computed
to the shapes that can be the nearest only, the lidar tests each robot against the shapes within
its reach only and intersects the walls for the robots near them only, and the costmap stack
keeps its raw ranges in a ring and reads the scan's returns without building every beam's end
point. :class:`AllPairsCore` below is the simulator as it was before all of that, verbatim:
every (robot, robot), (robot, shape) and (robot, wall) pair tested, every beam's end point
built, the stack of :class:`ShiftedStack`. Both are run side by side on the same episodes, each
driven by its own observations, and every float they produce must be equal (no tolerance).
"""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from cbfqp.observation import stack_costmaps
from envs import geometry
from envs.core import NavCore
from envs.costmap import CostmapStack
from envs.geometry import ObstacleGeometry, box_vertices, point_segment_distances, wall_distance
from envs.lidar import _windows, add_noise, beam_directions, cast_rays


def signed_distance_all_shapes(self: ObstacleGeometry, points: np.ndarray) -> np.ndarray:
    """``ObstacleGeometry.signed_distance`` before culling: every (point, shape) pair."""
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    best = np.full(len(points), np.inf)
    if len(self.circle_radii):
        d = np.hypot(
            points[:, 0:1] - self.circle_centers[None, :, 0],
            points[:, 1:2] - self.circle_centers[None, :, 1],
        )
        best = np.minimum(best, np.min(d - self.circle_radii[None], axis=1))
    if len(self.seg_a):
        dist = point_segment_distances(points, self.seg_a, self.seg_b)  # [P, S]
        nx, ny = self.edge_normals[:, 0], self.edge_normals[:, 1]
        side = (points[:, 0:1] - self.seg_a[None, :, 0]) * nx + (
            points[:, 1:2] - self.seg_a[None, :, 1]
        ) * ny
        starts = self.poly_starts
        inside = np.maximum.reduceat(side, starts, axis=1) < 0.0  # [P, num_polygons]
        dk = np.minimum.reduceat(dist, starts, axis=1)
        best = np.minimum(best, np.min(np.where(inside, -dk, dk), axis=1))
    return best


class ShiftedStack:
    """``envs.costmap.CostmapStack`` before its ring: float64 ranges shifted by one frame at
    every push, frames built from every beam's end point."""

    def __init__(self, num_robots: int, num_beams: int, *, k: int, height: int, width: int,
                 resolution: float) -> None:  # fmt: skip
        self.k = k
        self.grid = CostmapStack(num_robots, num_beams, k=k, height=height, width=width,
                                 resolution=resolution).grid  # fmt: skip
        self.ranges = np.zeros((num_robots, k, num_beams))
        self.frames: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []

    @staticmethod
    def _frame(points: np.ndarray, hits: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        robot, beam = np.nonzero(hits)
        pts = points[robot, beam]
        return pts[:, 0].copy(), pts[:, 1].copy(), robot

    def reset(self, points: np.ndarray, hits: np.ndarray, ranges: np.ndarray) -> None:
        self.frames = [self._frame(points, hits)] * self.k
        self.ranges[:] = ranges[:, None]

    def push(self, points: np.ndarray, hits: np.ndarray, ranges: np.ndarray) -> None:
        self.frames = [*self.frames[1:], self._frame(points, hits)]
        self.ranges[:, :-1] = self.ranges[:, 1:].copy()
        self.ranges[:, -1] = ranges

    def costmaps(self, positions: np.ndarray, headings: np.ndarray) -> np.ndarray:
        x = np.concatenate([f[0] for f in self.frames])
        y = np.concatenate([f[1] for f in self.frames])
        robot = np.concatenate([f[2] for f in self.frames])
        frame = np.repeat(np.arange(self.k), [len(f[2]) for f in self.frames])
        return stack_costmaps(x, y, robot, frame, positions, headings, self.k, self.grid)

    def scans(self) -> np.ndarray:
        return self.ranges.astype(np.float32)


def cast_rays_all_pairs(
    origins: np.ndarray,
    headings: np.ndarray,
    directions: tuple[np.ndarray, np.ndarray],
    max_range: float,
    circle_centers: np.ndarray,
    circle_radii: np.ndarray,
    seg_a: np.ndarray,
    seg_b: np.ndarray,
    exclude: np.ndarray,
    arena_size: tuple[float, float],
) -> np.ndarray:
    """The lidar before range culling: every (robot, disc) and (robot, segment) pair [N, M]."""
    dx, dy = directions
    n, num_beams = dx.shape
    best = np.full((n, num_beams), float(max_range))
    w, h = arena_size
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_x, inv_y = 1.0 / dx, 1.0 / dy
        tx = np.where(dx > 0, (w - origins[:, 0:1]) * inv_x, -origins[:, 0:1] * inv_x)
        ty = np.where(dy > 0, (h - origins[:, 1:2]) * inv_y, -origins[:, 1:2] * inv_y)
    best = np.minimum(best, np.minimum(np.abs(tx), np.abs(ty)))
    flat = best.reshape(-1)
    if len(circle_radii):
        fx = origins[:, 0:1] - circle_centers[None, :, 0]
        fy = origins[:, 1:2] - circle_centers[None, :, 1]
        dist = np.hypot(fx, fy)
        near = (dist - circle_radii[None, :] < max_range) & ~exclude
        inside = near & (dist <= circle_radii[None, :])
        best[inside.any(axis=1)] = 0.0
        n_idx, m_idx = np.nonzero(near & ~inside)
        if len(n_idx):
            rho = circle_radii[m_idx]
            d = dist[n_idx, m_idx]
            center = np.arctan2(-fy[n_idx, m_idx], -fx[n_idx, m_idx])
            pair, rn, beam = _windows(n_idx, center, np.arcsin(rho / d), headings, num_beams)
            px, py = fx[n_idx, m_idx][pair], fy[n_idx, m_idx][pair]
            ux, uy = dx[rn, beam], dy[rn, beam]
            b = ux * px + uy * py
            disc = b * b - (d[pair] ** 2 - rho[pair] ** 2)
            t = -b - np.sqrt(np.maximum(disc, 0.0))
            ok = (disc >= 0.0) & (t >= 0.0)
            np.minimum.at(flat, (rn * num_beams + beam)[ok], t[ok])
    if len(seg_a):
        qax = seg_a[None, :, 0] - origins[:, 0:1]
        qay = seg_a[None, :, 1] - origins[:, 1:2]
        qbx = seg_b[None, :, 0] - origins[:, 0:1]
        qby = seg_b[None, :, 1] - origins[:, 1:2]
        ex, ey = seg_b[:, 0] - seg_a[:, 0], seg_b[:, 1] - seg_a[:, 1]
        length2 = np.maximum(ex * ex + ey * ey, 1e-18)
        u = np.clip(-(qax * ex + qay * ey) / length2, 0.0, 1.0)
        gap = np.hypot(qax + u * ex, qay + u * ey)
        on = gap < 1e-12
        best[on.any(axis=1)] = 0.0
        n_idx, s_idx = np.nonzero((gap < max_range) & ~on)
        if len(n_idx):
            ang_a = np.arctan2(qay[n_idx, s_idx], qax[n_idx, s_idx])
            ang_b = np.arctan2(qby[n_idx, s_idx], qbx[n_idx, s_idx])
            span = (ang_b - ang_a + np.pi) % (2.0 * np.pi) - np.pi
            center = ang_a + 0.5 * span
            pair, rn, beam = _windows(n_idx, center, 0.5 * np.abs(span), headings, num_beams)
            sp = s_idx[pair]
            qx, qy = qax[n_idx, s_idx][pair], qay[n_idx, s_idx][pair]
            ux, uy = dx[rn, beam], dy[rn, beam]
            sx, sy = ex[sp], ey[sp]
            denom = ux * sy - uy * sx
            with np.errstate(divide="ignore", invalid="ignore"):
                inv = 1.0 / denom
                t = (qx * sy - qy * sx) * inv
                s = (qx * uy - qy * ux) * inv
            ok = (t >= 0.0) & (s >= 0.0) & (s <= 1.0)
            np.minimum.at(flat, (rn * num_beams + beam)[ok], t[ok])
    return best


class AllPairsCore(NavCore):
    """NavCore with the brute-force clearances, lidar and costmap stack it had before range
    culling (module docstring)."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)
        g = self.grid_size
        self._stack = ShiftedStack(self.num_robots, self.num_beams, k=self.history, height=g,
                                   width=g, resolution=self.resolution)  # fmt: skip

    def _clearance_parts(self) -> np.ndarray:
        p = self.positions
        robot = np.full(len(p), np.inf)
        if self.num_robots > 1:
            d = np.linalg.norm(p[:, None] - p[None], axis=-1)
            np.fill_diagonal(d, np.inf)
            robot = d.min(axis=1)
        robot = robot - 2.0 * self.radius
        obstacle = signed_distance_all_shapes(self.geometry, p) - self.radius
        wall = wall_distance(p, self._arena) - self.radius
        return np.stack([robot, obstacle, wall], axis=-1)

    def _scan(self) -> None:
        n = self.num_robots
        exclude = np.zeros((n, n + len(self.geometry.circle_radii)), dtype=bool)
        exclude[np.arange(n), np.arange(n)] = True
        centers = np.concatenate([self.positions, self.geometry.circle_centers])
        dx, dy = beam_directions(self.headings, self.beam_angles)
        ranges = cast_rays_all_pairs(
            self.positions,
            self.headings,
            (dx, dy),
            self.max_range,
            centers,
            self._circle_radii,
            self.geometry.seg_a,
            self.geometry.seg_b,
            exclude,
            self._arena,
        )
        ranges = add_noise(ranges, self.max_range, self.lidar_noise_std, self._rng)
        self.last_scan_ranges = ranges
        self.last_scan_points = self.positions[:, None, :] + ranges[..., None] * np.stack(
            [dx, dy], axis=-1
        )
        self._last_hits = ranges < self.max_range

    def _stack_reset(self) -> None:
        self._stack.reset(self.last_scan_points, self._last_hits, self.last_scan_ranges)

    def _stack_push(self) -> None:
        self._stack.push(self.last_scan_points, self._last_hits, self.last_scan_ranges)


def drive(obs: dict[str, np.ndarray], rng: np.random.Generator) -> np.ndarray:
    """Go-to-goal on the robot-frame goal with random turns and speeds above the bound (then
    clipped), turning on the spot when the latest scan shows something within 0.5 m ahead: the
    robots run long episodes and still hit each other, the obstacles and the walls."""
    goal = obs["goal"].astype(float)
    scan = obs["scan"][:, -1]
    beams = scan.shape[1]
    ahead = np.concatenate([scan[:, : beams // 12], scan[:, -beams // 12 :]], axis=1).min(axis=1)
    err = np.arctan2(goal[:, 1], goal[:, 0])
    n = len(goal)
    v = np.clip(np.hypot(goal[:, 0], goal[:, 1]), 0.0, 1.2) * np.maximum(np.cos(err), 0.0)
    v = np.where(ahead < 0.5, 0.0, v + rng.uniform(0.0, 0.3, n))
    w = np.where(ahead < 0.5, 1.5, 2.0 * err) + rng.normal(0.0, 0.6, n)
    return np.stack([v, w], axis=-1)


@pytest.mark.parametrize(
    ("scenario", "steps", "noise", "index"),
    [
        ("dense_4", 300, 0.0, False),
        ("dense_4", 300, 0.0, True),
        ("train_4", 300, 0.02, True),  # random obstacles, redrawn at each reset, lidar noise
        ("circle_crossing_16", 300, 0.0, True),
        ("swarm_64", 200, 0.0, False),  # above INDEX_MIN_PAIRS: the k-d trees by default
        ("swarm_1024", 10, 0.0, False),  # a few steps of the largest swarm (no contact yet)
    ],
)
def test_culled_simulator_is_bit_identical_to_all_pairs(
    scenario: str, steps: int, noise: float, index: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``steps`` steps in all, an ended episode reset with the next seed: every observation,
    scan point, clearance, pose, event and reward equal. ``index``: the spatial queries use the
    k-d trees however few the pairs (else the default threshold decides)."""
    if index:
        monkeypatch.setattr(geometry, "INDEX_MIN_PAIRS", 0)
    culled = NavCore(scenario, lidar_noise_std=noise)
    brute = AllPairsCore(scenario, lidar_noise_std=noise)
    events: Counter[str] = Counter()
    seed, done = 0, True
    for _ in range(steps):
        if done:
            events.update(culled.collision_kind if seed else ())
            culled.reset(np.random.default_rng(seed))
            brute.reset(np.random.default_rng(seed))
            drive_a, drive_b = (np.random.default_rng(100 + seed) for _ in range(2))
            seed += 1
        obs_a, obs_b = culled.observe(), brute.observe()
        for key in obs_a:
            assert np.array_equal(obs_a[key], obs_b[key]), key
        assert np.array_equal(culled.last_scan_points, brute.last_scan_points)
        assert np.array_equal(culled.clearances(), brute.clearances())
        ra = culled.step(drive(obs_a, drive_a))
        rb = brute.step(drive(obs_b, drive_b))
        assert np.array_equal(culled.positions, brute.positions)
        assert np.array_equal(culled.headings, brute.headings)
        assert np.array_equal(ra.collided_now, rb.collided_now)
        assert np.array_equal(ra.arrived_now, rb.arrived_now)
        assert np.array_equal(ra.rewards, rb.rewards)
        assert np.array_equal(culled.min_clearance_m, brute.min_clearance_m)
        assert culled.collision_kind == brute.collision_kind
        done = ra.terminated or ra.truncated
    events.update(culled.collision_kind)
    # The runs exercised the culled collision checks: robot-robot contacts in the crowds,
    # robot-obstacle contacts where there are obstacles.
    if scenario in ("circle_crossing_16", "swarm_64"):
        assert events["robot"] > 0
    if scenario not in ("circle_crossing_16", "swarm_1024"):
        assert events["obstacle"] > 0


@pytest.mark.parametrize("min_pairs", [0, 10**9])
def test_cast_rays_culled_matches_all_pairs_on_a_crowd(
    min_pairs: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Random crowd of discs and segments, including origins inside discs and on segments,
    with the k-d trees (``min_pairs = 0``) and with the all-pairs candidates."""
    monkeypatch.setattr(geometry, "INDEX_MIN_PAIRS", min_pairs)
    rng = np.random.default_rng(5)
    n, num_beams = 300, 90
    origins = rng.uniform(0.0, 30.0, (n, 2))
    headings = rng.uniform(-np.pi, np.pi, n)
    centers = np.concatenate([origins, rng.uniform(0.0, 30.0, (60, 2))])
    radii = np.concatenate([np.full(n, 0.2), rng.uniform(0.1, 1.5, 60)])
    seg_a = rng.uniform(0.0, 30.0, (80, 2))
    seg_b = seg_a + rng.uniform(-3.0, 3.0, (80, 2))
    seg_a[0] = origins[1]  # robot 1 sits on a segment's end point
    centers[n] = origins[2]  # robot 2 inside an obstacle disc
    # robots at the edge of the walls' reach: exactly max_range from the wall, inside the
    # 0.1 % margin of envs.lidar._near_walls, just beyond it, and at a wall's corner region
    origins[3:7] = [[4.0, 15.0], [30.0 - 4.003, 12.0], [15.0, 4.005], [3.999, 26.0]]
    angles = 2.0 * np.pi * np.arange(num_beams) / num_beams
    directions = beam_directions(headings, angles)
    exclude = np.zeros((n, len(radii)), dtype=bool)
    exclude[np.arange(n), np.arange(n)] = True
    args = (origins, headings, directions, 4.0, centers, radii, seg_a, seg_b)
    culled = cast_rays(*args, own_disc=np.arange(n), arena_size=(30.0, 30.0))
    brute = cast_rays_all_pairs(*args, exclude, (30.0, 30.0))
    assert np.array_equal(culled, brute)
    assert np.all(culled[1] == 0.0) and np.all(culled[2] == 0.0)
    assert (culled < 4.0).mean() > 0.1  # plenty of returns


@pytest.mark.parametrize("count", [0, 1, 2, 40, 300])
def test_nearest_other_distances_tree_equals_all_pairs(count: int) -> None:
    rng = np.random.default_rng(count)
    points = rng.uniform(0.0, 20.0, (count, 2))
    if count > 2:
        points[1] = points[0]  # two robots on one spot: distance 0 for both
    d = np.linalg.norm(points[:, None] - points[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    expected = d.min(axis=1) if count > 1 else np.full(count, np.inf)
    got = geometry.nearest_other_distances(points)
    assert np.array_equal(got, expected)
    if count > 2:
        assert got[0] == got[1] == 0.0


@pytest.mark.parametrize("seed", range(6))
def test_signed_distance_culled_equals_all_shapes(seed: int) -> None:
    """The clearance to the obstacles from each point's candidate shapes only: the floats of
    every (point, shape) pair, for points far away, near, on and inside discs and boxes."""
    rng = np.random.default_rng(seed)
    count = 5 + 4 * seed
    centers, radii = rng.uniform(0.0, 40.0, (count, 2)), rng.uniform(0.1, 2.0, count)
    circles = [((x, y), r) for (x, y), r in zip(centers, radii, strict=True)]
    boxes = [
        box_vertices(rng.uniform(0.0, 40.0, 2), rng.uniform(0.2, 3.0, 2), rng.uniform(0.0, np.pi))
        for _ in range(3 + 5 * seed)
    ]
    shapes = ObstacleGeometry.build(circles, boxes)
    points = [rng.uniform(-10.0, 50.0, (2000, 2))]
    points += [np.array([c for c, _ in circles])]  # disc centres
    points += [np.array([(c[0] + r, c[1]) for c, r in circles])]  # on the circles
    points += [np.concatenate(boxes), np.array([b.mean(axis=0) for b in boxes])]  # corners, centres
    points += [np.array([0.5 * (b[0] + b[1]) for b in boxes])]  # on the edges
    points = np.concatenate(points)
    assert len(points) * (len(circles) + len(boxes)) >= geometry.INDEX_MIN_PAIRS  # culled
    got = shapes.signed_distance(points)
    assert np.array_equal(got, signed_distance_all_shapes(shapes, points))
    assert (got < 0.0).sum() > len(boxes) and (got == 0.0).sum() >= len(circles)
