"""Vectorised planar geometry in the world frame (metres): obstacle sets and distances.

Used by scenario validation, the placement of random obstacles, start/goal sampling and the
simulator's ground-truth events (collisions, clearances). Everything here is exact analytic
geometry, independent of the lidar.

Spatial queries (:func:`pairs_within`, :func:`nearest_other_distances`,
:meth:`ObstacleGeometry.signed_distance`) are what keeps the cost per robot flat in a swarm:
from :data:`INDEX_MIN_PAIRS` candidate pairs on they use a k-d tree (scipy's ``cKDTree``) or,
for the distance to the obstacles, each shape's bounding disc to leave out the shapes that
cannot be the nearest; below it they test every pair, which is faster for a handful of robots.
Both strategies give the same pairs and bit-identical distances.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.spatial import cKDTree

INDEX_MIN_PAIRS = 2048
"""Number of (query, point) pairs from which :func:`pairs_within` and
:func:`nearest_other_distances` use a k-d tree instead of testing every pair (below it the
all-pairs numpy arithmetic costs less than building the trees), and (point, shape) pairs from
which :meth:`ObstacleGeometry.signed_distance` tests each point's candidate shapes only."""

#: Relative and absolute slack (m) on the radius of :func:`pairs_within`, so that roundoff in
#: the distances it compares never drops a pair that a caller's exact test keeps.
_REACH_SLACK = 1e-9

#: Slack (m, and relative) of the bounds by which :meth:`ObstacleGeometry.signed_distance`
#: leaves out the shapes that cannot be the nearest.
_NEAREST_SLACK = 1e-6


def point_segment_distances(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Euclidean distance from each point to each segment.

    Args:
        points: [P, 2] world-frame points (m).
        a, b: [S, 2] segment end points (m).

    Returns:
        [P, S] distances (m).
    """
    ex, ey = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]  # [S]
    qx = points[:, 0:1] - a[None, :, 0]  # [P, S]
    qy = points[:, 1:2] - a[None, :, 1]
    t = np.clip((qx * ex + qy * ey) / np.maximum(ex * ex + ey * ey, 1e-18), 0.0, 1.0)
    return np.hypot(qx - t * ex, qy - t * ey)


def segments_cross(a1: np.ndarray, b1: np.ndarray, a2: np.ndarray, b2: np.ndarray) -> np.ndarray:
    """Whether each segment ``a1 b1`` [P, 2] meets each segment ``a2 b2`` [Q, 2] (m).

    Returns:
        [P, Q] bool; touching counts as meeting, and so do collinear segments, overlapping or
        not (conservative: a caller rejecting meeting shapes never accepts an overlap).
    """

    def orientation(o: np.ndarray, d: np.ndarray, p: np.ndarray) -> np.ndarray:
        # z of (d - o) x (p - o), broadcast over the leading axes
        return (d[..., 0] - o[..., 0]) * (p[..., 1] - o[..., 1]) - (d[..., 1] - o[..., 1]) * (
            p[..., 0] - o[..., 0]
        )

    p1, q1 = a1[:, None], b1[:, None]  # [P, 1, 2]
    p2, q2 = a2[None], b2[None]  # [1, Q, 2]
    side_a2, side_b2 = orientation(p1, q1, p2), orientation(p1, q1, q2)
    side_a1, side_b1 = orientation(p2, q2, p1), orientation(p2, q2, q1)
    return (side_a2 * side_b2 <= 0.0) & (side_a1 * side_b1 <= 0.0)


def is_convex_ccw(vertices: np.ndarray) -> bool:
    """True when the closed polygon [V, 2] is strictly convex with counter-clockwise order."""
    edges = np.roll(vertices, -1, axis=0) - vertices
    nxt = np.roll(edges, -1, axis=0)
    cross = edges[:, 0] * nxt[:, 1] - edges[:, 1] * nxt[:, 0]
    return bool(np.all(cross > 1e-12))


def polygon_area(vertices: np.ndarray) -> float:
    """Signed area (m^2) of a closed polygon [V, 2]; positive for counter-clockwise order."""
    x, y = vertices[:, 0], vertices[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


@dataclass(frozen=True)
class ObstacleGeometry:
    """Static obstacles as arrays, for fast signed distances.

    Attributes:
        circle_centers: [C, 2] world-frame centres (m).
        circle_radii: [C] radii (m).
        polygons: convex counter-clockwise vertex arrays [V_k, 2] (m).
        seg_a, seg_b: [S, 2] end points of every polygon edge (m).
        poly_starts: [num_polygons] index of each polygon's first edge in ``seg_a`` / ``seg_b``.
        edge_normals: [S, 2] outward unit normals of the edges.
    """

    circle_centers: np.ndarray
    circle_radii: np.ndarray
    polygons: tuple[np.ndarray, ...]
    seg_a: np.ndarray
    seg_b: np.ndarray
    poly_starts: np.ndarray
    edge_normals: np.ndarray

    @classmethod
    def build(
        cls,
        circles: Sequence[tuple[tuple[float, float], float]],
        polygons: Sequence[np.ndarray],
    ) -> ObstacleGeometry:
        """Build from circles ``((x, y), radius)`` and convex CCW polygons ``[V, 2]``."""
        centers = np.array([c for c, _ in circles], dtype=float).reshape(-1, 2)
        radii = np.array([r for _, r in circles], dtype=float).reshape(-1)
        polys = tuple(np.asarray(p, dtype=float) for p in polygons)
        a = np.concatenate([*polys, np.zeros((0, 2))])
        b = np.concatenate([*(np.roll(p, -1, axis=0) for p in polys), np.zeros((0, 2))])
        starts = np.cumsum([0] + [len(p) for p in polys[:-1]]) if polys else np.zeros(0, int)
        e = b - a
        normals = np.stack([e[:, 1], -e[:, 0]], axis=-1)
        normals /= np.maximum(np.linalg.norm(normals, axis=-1, keepdims=True), 1e-18)
        return cls(centers, radii, polys, a, b, starts.astype(int), normals)

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance (m) from each point [P, 2] to the nearest obstacle surface.

        Negative inside an obstacle; ``+inf`` when there are no obstacles. From
        :data:`INDEX_MIN_PAIRS` (point, shape) pairs on, each point's distance is computed to
        the shapes that can be the nearest only (:meth:`_nearest_candidates`); below it to
        every shape. The floats are the same either way: each shape's distance is the same
        arithmetic on the same numbers, and the minimum is exact.
        """
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        shapes = len(self.circle_radii) + len(self.polygons)
        if shapes and len(points) * shapes >= INDEX_MIN_PAIRS:
            return self._signed_distance_culled(points)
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

    @cached_property
    def _bounding_discs(self) -> tuple[np.ndarray, np.ndarray]:
        """Discs (centres [K, 2], radii [K], m) holding each shape: the circles themselves,
        then per polygon the disc about its vertex mean through its farthest vertex."""
        if not len(self.polygons):
            return self.circle_centers, self.circle_radii
        counts = np.diff(np.append(self.poly_starts, len(self.seg_a)))
        means = np.add.reduceat(self.seg_a, self.poly_starts, axis=0) / counts[:, None]
        offset = self.seg_a - np.repeat(means, counts, axis=0)
        radii = np.maximum.reduceat(np.hypot(offset[:, 0], offset[:, 1]), self.poly_starts)
        centers = np.concatenate([self.circle_centers, means])
        return centers, np.concatenate([self.circle_radii, radii])

    def _nearest_candidates(self, points: np.ndarray) -> np.ndarray:
        """Bool [P, K] (K shapes: the circles, then the polygons): the shapes that can hold
        the nearest surface of each point, a superset. With a bounding disc ``(c_k, R_k)`` a
        shape's signed distance lies in ``[|p - c_k| - R_k, |p - c_k| + R_k]``, so a shape
        whose lower bound exceeds the least upper bound over the shapes cannot be the nearest;
        a slack of 1e-6 m (and 1e-9 relative) covers the roundoff of both sides."""
        centers, radii = self._bounding_discs
        dx = points[:, 0:1] - centers[None, :, 0]
        dy = points[:, 1:2] - centers[None, :, 1]
        d = np.sqrt(dx * dx + dy * dy)  # a bound only: cheaper than hypot, as accurate here
        upper = (d + radii[None]).min(axis=1, keepdims=True)
        return d - radii[None] <= upper + _NEAREST_SLACK * (1.0 + np.abs(upper))

    def _signed_distance_culled(self, points: np.ndarray) -> np.ndarray:
        """:meth:`signed_distance` over each point's candidate shapes only (same floats)."""
        best = np.full(len(points), np.inf)
        candidates = self._nearest_candidates(points)
        num_circles = len(self.circle_radii)
        if num_circles:
            i, k = np.nonzero(candidates[:, :num_circles])
            d = np.hypot(
                points[i, 0] - self.circle_centers[k, 0], points[i, 1] - self.circle_centers[k, 1]
            )
            np.minimum.at(best, i, d - self.circle_radii[k])
        if len(self.polygons):
            i, k = np.nonzero(candidates[:, num_circles:])
            ends = np.append(self.poly_starts[1:], len(self.seg_a))
            counts = (ends - self.poly_starts)[k]
            offsets = np.cumsum(counts) - counts  # first (point, edge) row of each pair
            rows = np.arange(counts.sum()) - np.repeat(offsets, counts)
            p = np.repeat(i, counts)  # the point and the edge of every (point, edge) row
            s = np.repeat(self.poly_starts[k], counts) + rows
            a, b = self.seg_a, self.seg_b
            # point_segment_distances and the side test of signed_distance, row by row
            ex, ey = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]  # [S]
            length2 = np.maximum(ex * ex + ey * ey, 1e-18)
            ex, ey = ex[s], ey[s]
            qx = points[p, 0] - a[s, 0]
            qy = points[p, 1] - a[s, 1]
            t = np.clip((qx * ex + qy * ey) / length2[s], 0.0, 1.0)
            dist = np.hypot(qx - t * ex, qy - t * ey)
            side = (points[p, 0] - a[s, 0]) * self.edge_normals[s, 0] + (
                points[p, 1] - a[s, 1]
            ) * self.edge_normals[s, 1]
            if len(offsets):
                inside = np.maximum.reduceat(side, offsets) < 0.0
                dk = np.minimum.reduceat(dist, offsets)
                np.minimum.at(best, i, np.where(inside, -dk, dk))
        return best


def shape_gaps(
    shape: ObstacleGeometry, centers: np.ndarray, others: ObstacleGeometry
) -> np.ndarray:
    """Surface gap (m) between one shape moved to each of ``centers`` [B, 2] and ``others``.

    ``shape`` holds a single circle or a single convex polygon in its own frame (its origin goes
    to each centre, no rotation). The gap is exact while the two are apart; where they touch or
    overlap it is <= 0 (a negative value is then not a penetration depth; ``-inf`` where edges
    cross). ``+inf`` when ``others`` is empty.

    Returns:
        [B] gaps (m).
    """
    centers = np.asarray(centers, dtype=float).reshape(-1, 2)
    count = len(centers)
    if len(shape.circle_radii):
        return others.signed_distance(centers) - shape.circle_radii[0]
    vertices = centers[:, None] + shape.polygons[0][None]  # [B, V, 2]
    gap = others.signed_distance(vertices.reshape(-1, 2)).reshape(count, -1).min(axis=1)
    if len(others.circle_radii):
        relative = others.circle_centers[None] - centers[:, None]  # [B, C, 2]
        to_circles = shape.signed_distance(relative.reshape(-1, 2)).reshape(count, -1)
        gap = np.minimum(gap, (to_circles - others.circle_radii[None]).min(axis=1))
    if len(others.seg_a):
        relative = others.seg_a[None] - centers[:, None]  # other polygons' vertices [B, S, 2]
        to_vertices = shape.signed_distance(relative.reshape(-1, 2)).reshape(count, -1)
        gap = np.minimum(gap, to_vertices.min(axis=1))
        edge_a = (centers[:, None] + shape.seg_a[None]).reshape(-1, 2)
        edge_b = (centers[:, None] + shape.seg_b[None]).reshape(-1, 2)
        cross = segments_cross(edge_a, edge_b, others.seg_a, others.seg_b)
        gap = np.where(cross.reshape(count, -1).any(axis=1), -np.inf, gap)
    return gap


def pairs_within(
    origins: np.ndarray, points: np.ndarray, reach: float
) -> tuple[np.ndarray, np.ndarray]:
    """Every (origin, point) pair closer than ``reach`` (m), and maybe a few more.

    Args:
        origins: [N, 2] query points (world frame, m).
        points: [M, 2] points (m).
        reach: culling radius (m). Pairs up to ``reach (1 + 1e-9) + 1e-9`` apart come back: a
            superset of the pairs strictly within ``reach`` whatever the roundoff, for the
            caller's exact test to decide.

    Returns:
        ``(origin_index, point_index)``, int64 arrays [P] in no particular order. From
        :data:`INDEX_MIN_PAIRS` pairs (``N M``) on, O((N + M) log(N + M) + P) work by two k-d
        trees and ``sparse_distance_matrix``; below it O(N M) numpy.
    """
    bound = reach * (1.0 + _REACH_SLACK) + _REACH_SLACK
    if len(origins) * len(points) < INDEX_MIN_PAIRS:
        dx = origins[:, 0:1] - points[None, :, 0]
        dy = origins[:, 1:2] - points[None, :, 1]
        i, j = np.nonzero(dx * dx + dy * dy <= bound * bound)
        return i.astype(np.int64), j.astype(np.int64)
    found = cKDTree(origins).sparse_distance_matrix(cKDTree(points), bound, output_type="ndarray")
    return found["i"].astype(np.int64), found["j"].astype(np.int64)


def nearest_other_distances(points: np.ndarray) -> np.ndarray:
    """Distance (m) from each point [P, 2] to the nearest other one; ``+inf`` for a lone point.

    A 2-nearest-neighbour query of a k-d tree (the first neighbour is the point itself) from
    :data:`INDEX_MIN_PAIRS` pairs (``P^2``) on, else every pair; the same floats either way.
    """
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    count = len(points)
    if count < 2:
        return np.full(count, np.inf)
    if count * count < INDEX_MIN_PAIRS:
        d = np.linalg.norm(points[:, None] - points[None], axis=-1)
        np.fill_diagonal(d, np.inf)
        return d.min(axis=1)
    return cKDTree(points).query(points, k=2)[0][:, 1]


def wall_distance(points: np.ndarray, arena_size: tuple[float, float]) -> np.ndarray:
    """Signed distance (m) from points [P, 2] to the arena border walls of [0, w] x [0, h]."""
    w, h = arena_size
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    return np.min(
        np.stack([points[:, 0], w - points[:, 0], points[:, 1], h - points[:, 1]], axis=-1),
        axis=-1,
    )


def wall_segments(arena_size: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """The four border walls as segments (a [4, 2], b [4, 2]), counter-clockwise from (0, 0)."""
    w, h = arena_size
    corners = np.array([[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]])
    return corners, np.roll(corners, -1, axis=0)


def box_vertices(
    center: tuple[float, float] | np.ndarray, size: tuple[float, float] | np.ndarray, angle: float
) -> np.ndarray:
    """Corners [4, 2] (m, counter-clockwise) of a ``size`` box at ``center`` turned by ``angle``
    (rad, CCW)."""
    c, s = math.cos(angle), math.sin(angle)
    sx, sy = size
    local = np.array([[-sx, -sy], [sx, -sy], [sx, sy], [-sx, sy]]) / 2.0
    return local @ np.array([[c, s], [-s, c]]) + np.asarray(center, dtype=float)
