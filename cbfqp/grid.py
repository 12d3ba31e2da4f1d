"""Geometry of the robot-centric costmap grid (``docs/conventions.md``, exact).

Robot frame: x forward, y left, metres. The robot sits at the grid centre (the corner shared
by four cells). Row 0 is the front-most row, column 0 the left-most (+y) column. Cell ``(i, j)``
has its centre at::

    x_i = (H / 2 - i - 0.5) * res,    y_j = (W / 2 - j - 0.5) * res

and a robot-frame point ``(x, y)`` falls in cell ``i = floor(H / 2 - x / res)``,
``j = floor(W / 2 - y / res)`` when ``0 <= i < H`` and ``0 <= j < W``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from cbfqp.specs import Int, Interval, Real, Spec, validate_fields


@dataclass(frozen=True)
class GridSpec:
    """Costmap size ``height x width`` cells of ``resolution`` metres (module docstring).

    ``height`` (cells, an integer >= 1): rows, along the robot's x axis, row 0 front-most (+x);
    ``width`` (cells, an integer >= 1): columns, along y, column 0 left-most (+y);
    ``resolution`` (m, a finite number > 0): the side of a square cell. Integers (numpy ones
    too) are stored as ``int``, the resolution as ``float``; a bool, a non-integral size such
    as 64.5, a str or a non-finite resolution raises a ``ValueError`` naming the field
    (:mod:`cbfqp.specs`), e.g. ``GridSpec.height must be an integer >= 1 cells, got 64.5``.
    """

    height: int = 64
    width: int = 64
    resolution: float = 0.1

    def __post_init__(self) -> None:
        validate_fields(self, _GRID_SPECS)

    @property
    def shape(self) -> tuple[int, int]:
        """``(height, width)`` in cells: the last two axes of a costmap."""
        return (self.height, self.width)

    def cell_x(self) -> np.ndarray:
        """Robot-frame x (m) of every row's cell centres, float64 [H]."""
        return (self.height / 2 - np.arange(self.height) - 0.5) * self.resolution

    def cell_y(self) -> np.ndarray:
        """Robot-frame y (m) of every column's cell centres, float64 [W]."""
        return (self.width / 2 - np.arange(self.width) - 0.5) * self.resolution

    def cell_centers(self) -> tuple[np.ndarray, np.ndarray]:
        """Dense robot-frame centres ``(x [H, W], y [H, W])`` in metres."""
        x, y = np.meshgrid(self.cell_x(), self.cell_y(), indexing="ij")
        return x, y

    def point_to_cell(
        self, x: np.ndarray, y: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cell indices of robot-frame points ``x``, ``y`` (m, broadcasting arrays).

        Returns ``(i, j, inside)``: int64 row and column (out of range for points off the grid)
        and bool ``inside``, which marks the points that fall in a cell of the grid."""
        i = np.floor(self.height / 2 - np.asarray(x) / self.resolution).astype(np.int64)
        j = np.floor(self.width / 2 - np.asarray(y) / self.resolution).astype(np.int64)
        inside = (i >= 0) & (i < self.height) & (j >= 0) & (j < self.width)
        return i, j, inside


_GRID_SPECS: Mapping[str, Spec] = {
    "height": Int(Interval(1, unit="cells")),
    "width": Int(Interval(1, unit="cells")),
    "resolution": Real(Interval(0.0, low_open=True, unit="m")),
}
