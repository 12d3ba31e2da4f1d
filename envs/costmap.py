"""Robot-centric occupancy costmaps from lidar returns, stacked over the last K scans.

Grid (docs/conventions.md): ``H x W`` cells of ``resolution`` m, the robot at the centre (the
corner shared by 4 cells), row 0 front-most (+x), column 0 left-most (+y). A robot-frame point
``(x, y)`` (m) falls in cell ``i = floor(H/2 - x/res)``, ``j = floor(W/2 - y/res)`` when
``0 <= i < H`` and ``0 <= j < W``; cell ``(i, j)`` has its centre at
``x = (H/2 - i - 0.5) res``, ``y = (W/2 - j - 0.5) res``. A cell is 1 where a return falls in
it, else 0.

Stacking: every scan's returns are kept in the *world* frame and, at observation time, all K
scans are re-projected into the robot's *current* frame (ego-motion compensation with the
simulator's exact odometry), so a static obstacle keeps its cells across the K frames.

Rasterising and stacking are :func:`cbfqp.observation.rasterize` and
:func:`cbfqp.observation.stack_costmaps`, the code a real robot's observations go through
(:class:`cbfqp.ObservationBuilder`): one implementation, so the two cannot drift.
"""

from __future__ import annotations

import numpy as np

from cbfqp.grid import GridSpec
from cbfqp.observation import stack_costmaps


def world_to_robot(points: np.ndarray, positions: np.ndarray, headings: np.ndarray) -> np.ndarray:
    """World-frame points [N, ..., 2] to each robot's frame (x forward, y left), metres.

    ``positions`` [N, 2] (m) and ``headings`` [N] (rad) give each robot's pose.
    """
    extra = (1,) * (points.ndim - 2)
    c = np.cos(headings).reshape(-1, *extra)
    s = np.sin(headings).reshape(-1, *extra)
    rx = points[..., 0] - positions[:, 0].reshape(-1, *extra)
    ry = points[..., 1] - positions[:, 1].reshape(-1, *extra)
    return np.stack([c * rx + s * ry, -s * rx + c * ry], axis=-1)


class CostmapStack:
    """The last ``k`` scans of N robots, oldest first.

    Each frame keeps the world-frame end points of its returns only (beams with range below
    max range), with the index of the robot that measured them, so re-projection touches
    returns only. The raw ranges are kept as float32 (the dtype of the observation) in a ring
    of ``k`` slots: a new scan overwrites the oldest slot, nothing else is moved.

    Attributes:
        frames: K tuples ``(x [P], y [P], robot [P])`` of world-frame return points (m),
            oldest first.
    """

    def __init__(
        self,
        num_robots: int,
        num_beams: int,
        *,
        k: int = 4,
        height: int = 64,
        width: int = 64,
        resolution: float = 0.1,
    ) -> None:
        self.k, self.height, self.width, self.resolution = k, height, width, resolution
        self.grid = GridSpec(height, width, resolution)
        self.num_robots = num_robots
        self._ring = np.zeros((num_robots, k, num_beams), dtype=np.float32)
        self._oldest = 0  # slot of the oldest scan in the ring
        self.frames: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []

    def reset(self, returns: tuple[np.ndarray, np.ndarray, np.ndarray], ranges: np.ndarray) -> None:
        """Fill every frame with the first scan: its ``returns`` ``(x [P], y [P], robot [P])``
        (world frame, m) and its ``ranges`` [N, B] (m)."""
        self.frames = [returns] * self.k
        self._ring[:] = ranges[:, None]
        self._oldest = 0

    def push(self, returns: tuple[np.ndarray, np.ndarray, np.ndarray], ranges: np.ndarray) -> None:
        """Drop the oldest frame and append the newest scan (arguments as in :meth:`reset`)."""
        self.frames = [*self.frames[1:], returns]
        self._ring[:, self._oldest] = ranges
        self._oldest = (self._oldest + 1) % self.k

    def costmaps(self, positions: np.ndarray, headings: np.ndarray) -> np.ndarray:
        """Stacked occupancy [N, K, H, W] float32, every frame in the current robot frame."""
        x = np.concatenate([f[0] for f in self.frames])
        y = np.concatenate([f[1] for f in self.frames])
        robot = np.concatenate([f[2] for f in self.frames])
        frame = np.repeat(np.arange(self.k), [len(f[2]) for f in self.frames])
        return stack_costmaps(x, y, robot, frame, positions, headings, self.k, self.grid)

    def scans(self) -> np.ndarray:
        """Raw ranges [N, K, B] float32, oldest first (a new array)."""
        start = self._oldest
        if start == 0:
            return self._ring.copy()
        return np.concatenate([self._ring[:, start:], self._ring[:, :start]], axis=1)
