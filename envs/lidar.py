"""Batched 2-D lidar: exact ray casting against circles, segments and the arena walls.

Beam ``k`` of ``B`` points at angle ``2 pi k / B`` in the robot frame (``k = 0`` straight ahead,
counter-clockwise). Ranges are in metres, measured from the robot centre; a beam with no return
within ``max_range`` reads exactly ``max_range``. Optional Gaussian noise (std in m, drawn from
the caller's generator) is added to returns only, and the result is clipped to ``[0, max_range]``.
A robot whose centre lies inside a disc or on a segment (possible only after a collision)
reads 0 on every beam.

Speed: range culling first. A spatial query (:func:`envs.geometry.pairs_within`, a k-d tree
over the disc centres and the segment midpoints once there are more than a handful) gives each
robot the shapes that can lie within ``max_range`` (a disc whose centre is within ``max_range``
plus the largest radius, a segment whose midpoint is within ``max_range`` plus the longest
half-length), so the work per robot does not grow with the number of robots and shapes. The
exact tests of the all-pairs version then run on those pairs only, with the same floating-point
operations, so the ranges are bit-identical to it (``tests/test_env_culling.py``). The border
walls are intersected for the robots within ``max_range`` of one only (the others cannot see
them). Beam directions are gathered from the flat ``[N * B]`` arrays. Every pair
within range is intersected only with the beams inside the angular window the shape subtends
(plus one beam of margin on each side), all pairs of all robots in one flat batch; the exact
intersection test decides each beam.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from envs.geometry import pairs_within


def beam_angles(num_beams: int) -> np.ndarray:
    """Beam angles [B] in the robot frame (rad): ``2 pi k / B``."""
    return 2.0 * np.pi * np.arange(num_beams) / num_beams


def beam_directions(headings: np.ndarray, angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World-frame unit beam directions ``(cos, sin)`` of ``headings + angles``, each [N, B]."""
    ch, sh = np.cos(headings)[:, None], np.sin(headings)[:, None]
    ca, sa = np.cos(angles)[None, :], np.sin(angles)[None, :]
    return ch * ca - sh * sa, sh * ca + ch * sa


def _windows(
    n_idx: np.ndarray, center: np.ndarray, half: np.ndarray, headings: np.ndarray, num_beams: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Flat (pair, robot, beam) triples for beams within ``center +- half`` (world angles)."""
    step = 2.0 * np.pi / num_beams
    rel = center - headings[n_idx]
    k0 = np.floor((rel - half) / step).astype(np.int64) - 1
    k1 = np.ceil((rel + half) / step).astype(np.int64) + 1
    counts = np.minimum(k1 - k0 + 1, num_beams)
    pair = np.repeat(np.arange(len(n_idx)), counts)
    offsets = np.cumsum(counts) - counts
    beam = (k0[pair] + np.arange(len(pair)) - offsets[pair]) % num_beams
    return pair, n_idx[pair], beam


def cast_rays(
    origins: np.ndarray,
    headings: np.ndarray,
    directions: tuple[np.ndarray, np.ndarray],
    max_range: float,
    circle_centers: np.ndarray,
    circle_radii: np.ndarray,
    seg_a: np.ndarray,
    seg_b: np.ndarray,
    *,
    own_disc: np.ndarray | None = None,
    arena_size: tuple[float, float] | None = None,
) -> np.ndarray:
    """Noise-free ranges [N, B] (m) of beams from N robots.

    Only the discs and segments within reach of a robot are tested (module docstring).

    Args:
        origins: [N, 2] beam origins (world frame, m).
        headings: [N] robot headings (rad, world frame).
        directions: ``beam_directions(headings, beam_angles(B))``.
        max_range: maximum range (m); misses read exactly this.
        circle_centers, circle_radii: [M, 2], [M] discs (m).
        seg_a, seg_b: [S, 2] segment end points (m).
        own_disc: optional [N] int; ``own_disc[n]`` is the index of robot n's own body among
            the discs, hidden from its beams (``-1``: none).
        arena_size: optional (w, h): the border walls of ``[0, w] x [0, h]``, which must contain
            every origin, are intersected analytically.
    """
    dx, dy = directions
    n, num_beams = dx.shape
    best = np.full((n, num_beams), float(max_range))
    if arena_size is not None:
        near = _near_walls(origins, max_range, arena_size)
        walls = _wall_ranges(origins[near], dx[near], dy[near], arena_size)
        best[near] = np.minimum(best[near], walls)
    beams = _Beams(origins, headings, dx, dy, max_range)
    if len(circle_radii) and n:
        _hit_circles(best, beams, circle_centers, circle_radii, own_disc)
    if len(seg_a) and n:
        _hit_segments(best, beams, seg_a, seg_b)
    return best


@dataclass(frozen=True)
class _Beams:
    """The beams of ``N`` robots, ``B`` each, as :func:`cast_rays` takes them."""

    origins: np.ndarray  # [N, 2] beam origins (world frame, m)
    headings: np.ndarray  # [N] robot headings (rad, world frame)
    dx: np.ndarray  # [N, B] world-frame unit beam directions, x
    dy: np.ndarray  # [N, B] and y
    max_range: float  # m


def _near_walls(
    origins: np.ndarray, max_range: float, arena_size: tuple[float, float]
) -> np.ndarray:
    """Bool [N]: the origins within ``max_range`` (and 0.1 % more) of a border wall. A beam
    from any other origin meets the walls beyond ``max_range`` (the range along a unit
    direction is at least the distance to the wall, and the 0.1 % is far more than the
    roundoff of the directions), so its range stays ``max_range``: the walls are intersected
    for these origins only, with the same arithmetic."""
    w, h = arena_size
    x, y = origins[:, 0], origins[:, 1]
    gap = np.minimum(np.minimum(x, w - x), np.minimum(y, h - y))
    return ~(gap > max_range * 1.001)


def _wall_ranges(
    origins: np.ndarray, dx: np.ndarray, dy: np.ndarray, arena_size: tuple[float, float]
) -> np.ndarray:
    """Ranges ``[N, B]`` (m) to the border walls of ``[0, w] x [0, h]`` (which contain every
    origin) along the unit directions ``(dx, dy)``."""
    w, h = arena_size
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_x, inv_y = 1.0 / dx, 1.0 / dy
        tx = np.where(dx > 0, (w - origins[:, 0:1]) * inv_x, -origins[:, 0:1] * inv_x)
        ty = np.where(dy > 0, (h - origins[:, 1:2]) * inv_y, -origins[:, 1:2] * inv_y)
    return np.minimum(np.abs(tx), np.abs(ty))


def _hit_circles(
    best: np.ndarray,
    beams: _Beams,
    circle_centers: np.ndarray,
    circle_radii: np.ndarray,
    own_disc: np.ndarray | None,
) -> None:
    """Lower ``best [N, B]`` (m, in place) to the first hit of each beam on the discs
    ``[M, 2]``, ``[M]`` (m) within reach (a robot inside a disc reads 0; ``own_disc`` as in
    :func:`cast_rays`)."""
    origins, max_range, num_beams = beams.origins, beams.max_range, best.shape[1]
    flat = best.reshape(-1)
    n_idx, m_idx = pairs_within(origins, circle_centers, max_range + circle_radii.max())
    if own_disc is not None:
        keep = m_idx != own_disc[n_idx]
        n_idx, m_idx = n_idx[keep], m_idx[keep]
    fx = origins[n_idx, 0] - circle_centers[m_idx, 0]  # origin minus centre, per pair
    fy = origins[n_idx, 1] - circle_centers[m_idx, 1]
    dist = np.hypot(fx, fy)
    rho = circle_radii[m_idx]
    near = dist - rho < max_range
    inside = near & (dist <= rho)
    best[n_idx[inside]] = 0.0
    keep = near & ~inside
    n_idx, fx, fy, d, rho = n_idx[keep], fx[keep], fy[keep], dist[keep], rho[keep]
    if len(n_idx):
        center = np.arctan2(-fy, -fx)
        pair, rn, beam = _windows(n_idx, center, np.arcsin(rho / d), beams.headings, num_beams)
        px, py = fx[pair], fy[pair]
        cell = rn * num_beams + beam
        ux, uy = beams.dx.reshape(-1)[cell], beams.dy.reshape(-1)[cell]
        b = ux * px + uy * py
        disc = b * b - (d[pair] ** 2 - rho[pair] ** 2)
        t = -b - np.sqrt(np.maximum(disc, 0.0))
        ok = (disc >= 0.0) & (t >= 0.0)
        np.minimum.at(flat, cell[ok], t[ok])


def _hit_segments(best: np.ndarray, beams: _Beams, seg_a: np.ndarray, seg_b: np.ndarray) -> None:
    """Lower ``best [N, B]`` (m, in place) to the first hit of each beam on the segments
    ``seg_a -> seg_b`` ``[S, 2]`` (m) within reach (a robot on a segment reads 0)."""
    origins, max_range, num_beams = beams.origins, beams.max_range, best.shape[1]
    flat = best.reshape(-1)
    edge_x, edge_y = seg_b[:, 0] - seg_a[:, 0], seg_b[:, 1] - seg_a[:, 1]  # [S]
    half = 0.5 * np.hypot(edge_x, edge_y)
    n_idx, s_idx = pairs_within(origins, 0.5 * (seg_a + seg_b), max_range + half.max())
    qax = seg_a[s_idx, 0] - origins[n_idx, 0]  # end points relative to the origin, per pair
    qay = seg_a[s_idx, 1] - origins[n_idx, 1]
    qbx = seg_b[s_idx, 0] - origins[n_idx, 0]
    qby = seg_b[s_idx, 1] - origins[n_idx, 1]
    length2 = np.maximum(edge_x * edge_x + edge_y * edge_y, 1e-18)[s_idx]
    ex, ey = edge_x[s_idx], edge_y[s_idx]
    u = np.clip(-(qax * ex + qay * ey) / length2, 0.0, 1.0)
    gap = np.hypot(qax + u * ex, qay + u * ey)  # origin-to-segment distance per pair
    on = gap < 1e-12
    best[n_idx[on]] = 0.0
    keep = (gap < max_range) & ~on
    n_idx, qax, qay, qbx, qby = n_idx[keep], qax[keep], qay[keep], qbx[keep], qby[keep]
    ex, ey = ex[keep], ey[keep]
    if len(n_idx):
        ang_a = np.arctan2(qay, qax)
        ang_b = np.arctan2(qby, qbx)
        span = (ang_b - ang_a + np.pi) % (2.0 * np.pi) - np.pi
        center = ang_a + 0.5 * span
        pair, rn, beam = _windows(n_idx, center, 0.5 * np.abs(span), beams.headings, num_beams)
        qx, qy = qax[pair], qay[pair]
        cell = rn * num_beams + beam
        ux, uy = beams.dx.reshape(-1)[cell], beams.dy.reshape(-1)[cell]
        sx, sy = ex[pair], ey[pair]
        denom = ux * sy - uy * sx
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / denom
            t = (qx * sy - qy * sx) * inv
            s = (qx * uy - qy * ux) * inv
        ok = (t >= 0.0) & (s >= 0.0) & (s <= 1.0)
        np.minimum.at(flat, cell[ok], t[ok])


def add_noise(
    ranges: np.ndarray, max_range: float, noise_std: float, rng: np.random.Generator
) -> np.ndarray:
    """Add N(0, noise_std^2) to returns (ranges < max_range), clip to [0, max_range]."""
    if noise_std <= 0.0:
        return ranges
    noise = rng.normal(0.0, noise_std, size=ranges.shape)
    hit = ranges < max_range
    return np.where(hit, np.clip(ranges + noise, 0.0, max_range), ranges)
