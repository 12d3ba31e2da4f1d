r"""The costmap control barrier function (paper eq. 6), numpy and torch.

For cell ``(i, j)`` with centre ``d_ij = (x, y)`` in the robot frame (metres, x forward, y left)
and the robot's velocity vector ``s_v = (v, 0)`` in its own frame (unicycle: the linear velocity
points along x; ``w`` does not enter)::

    r_ij = |d_ij|,    v_ij = s_v . d_ij / r_ij = v * x / r_ij      (m/s, > 0 when closing in)
    h_ij = min(r_ij - v_ij * t_h - r_min, r_max)   if the cell is occupied
    h_ij = r_max                                   if it is free

as written in the paper (``config.barrier.velocity_term = "signed"``). Under the default
``"closing"`` the velocity term is ``v * max(x / r_ij, 0) * t_h``: a cell behind the robot gets
no bonus from its speed.

Units: metres. Sign convention: ``h >= 0`` is safe, ``h < 0`` means the obstacle in that cell
is (or, keeping the current velocity for ``t_h`` seconds, will be) closer than ``r_min``.
Moving towards an obstacle lowers ``h``; moving away raises it, except that under
``"closing"`` a cell behind a robot driving forward stays at ``min(r_ij - r_min, r_max)``.
The cap at ``r_max`` makes far obstacles look like free space.

Occupancy: a cell is occupied when its costmap value exceeds ``config.barrier.occupancy_threshold``
(hard mode, the default). ``soft=True`` blends instead, ``h = p * min(f, r_max) + (1 - p) * r_max``
with ``p`` the value clipped to [0, 1] (for learned models predicting occupancy probabilities,
where a threshold would kill the derivative); both modes agree on binary maps.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cbfqp.config import FilterConfig

if TYPE_CHECKING:
    import torch
    from matplotlib.figure import Figure


def barrier_at_points(
    x: np.ndarray,
    y: np.ndarray,
    v: np.ndarray,
    t_h: float,
    r_min: float,
    *,
    closing_only: bool = True,
) -> np.ndarray:
    """Uncapped eq. 6, ``r - v * t_h * c - r_min`` (m) with ``r = |(x, y)|`` and ``c = x / r``
    (``max(x / r, 0)`` when ``closing_only``), at robot-frame points.

    ``x``, ``y`` (m, x forward, y left; not at the origin, where ``x / r`` is NaN) and ``v``
    (m/s, forward positive) broadcast together; ``t_h`` in s, ``r_min`` in m. Returns float
    ``h`` of the broadcast shape, ``>= 0`` safe (no cap at ``r_max``, no occupancy)."""
    r = np.hypot(x, y)
    c = x / r
    if closing_only:
        c = np.maximum(c, 0.0)
    return r - v * t_h * c - r_min


def required_next(h: np.ndarray, config: FilterConfig) -> np.ndarray:
    """Lower bound (m) that the CBF condition puts on ``h_next`` of cells with barrier ``h``.

    ``h`` (m) is any array; the result has its shape. A cell's condition holds iff
    ``h_next - required_next(h) >= 0`` (the filter's ``margin``).

    ``unsafe_cells = "paper"``: ``(1 - alpha) h`` (eq. 8 with ``eps = 0``); for ``h < 0`` this
    asks ``h`` to grow by ``alpha |h|`` in one step. ``"no_worse"``: ``h - alpha max(h, 0)``, the
    same for ``h >= 0`` and "do not make it worse" (``h_next >= h``) for a cell already inside
    the safe distance, so that braking stays admissible there.
    """
    if config.condition.unsafe_cells == "paper":
        return (1.0 - config.condition.alpha) * h
    return h - config.condition.alpha * np.maximum(h, 0.0)


class CostmapBarrier:
    """Eq. 6 on a whole grid for a batch of robots; see the module docstring for the math.

    Attributes:
        config: the :class:`FilterConfig` (default ``FilterConfig()``).
        x, y: float64 ``[H, W]`` robot-frame cell centres (m; x forward, y left).
        r: float64 ``[H, W]`` range of each cell centre (m, > 0).
        cos: float64 ``[H, W]`` ``x / r``, cosine of each cell's bearing (dimensionless).
        closing_only: bool, ``config.barrier.velocity_term == "closing"``.
        velocity_factor: float64 ``[H, W]``, the factor of ``v t_h`` in eq. 6: ``max(cos, 0)``
            when ``closing_only``, else ``cos``.
        cell_table: float64 ``[H * W, 4]`` ``(x, y, r, velocity_factor)`` per flat cell index
            ``i * W + j``.
    """

    def __init__(self, config: FilterConfig | None = None) -> None:
        self.config = config if config is not None else FilterConfig()
        x, y = self.config.barrier.grid.cell_centers()
        self.x = x  # [H, W] m
        self.y = y
        self.r = np.hypot(x, y)  # [H, W] m, never 0 (the robot sits on a cell corner)
        self.cos = x / self.r  # [H, W] cosine of the bearing of each cell
        self.closing_only = self.config.barrier.velocity_term == "closing"
        # [H, W] the factor of v t_h in eq. 6: the cosine, or its closing part max(cos, 0)
        self.velocity_factor = np.maximum(self.cos, 0.0) if self.closing_only else self.cos
        # [H * W, 4] (x, y, r, velocity factor) per flat cell index i * W + j, for sparse gathers
        self.cell_table = np.stack(
            [a.ravel() for a in (x, y, self.r, self.velocity_factor)], axis=1
        )
        self._torch_cache: dict[tuple[Any, Any], tuple[torch.Tensor, torch.Tensor]] = {}

    def _check_shapes(
        self, occupancy_shape: tuple[int, ...], velocity_shape: tuple[int, ...]
    ) -> None:
        grid = self.config.barrier.grid.shape
        if tuple(occupancy_shape[-2:]) != grid:
            raise ValueError(f"occupancy must end in {grid}, got shape {tuple(occupancy_shape)}")
        if len(velocity_shape) == 0 or velocity_shape[-1] != 2:
            raise ValueError(f"velocity must end in 2 (v, w), got shape {tuple(velocity_shape)}")

    def values(
        self, occupancy: np.ndarray, velocity: np.ndarray, *, soft: bool = False
    ) -> np.ndarray:
        """Barrier ``h [..., H, W]`` (m, float64, ``>= 0`` safe, ``<= r_max``) of occupancy
        ``[..., H, W]`` (costmap values, dimensionless) and velocity ``[..., 2]`` (``v`` m/s,
        ``w`` rad/s; only ``v`` enters); the leading axes broadcast. ``ValueError`` on
        other trailing shapes."""
        occupancy = np.asarray(occupancy)
        velocity = np.asarray(velocity, dtype=np.float64)
        self._check_shapes(occupancy.shape, velocity.shape)
        c = self.config.barrier
        v = velocity[..., 0][..., None, None]
        f = np.minimum(self.r - v * c.t_h * self.velocity_factor - c.r_min, c.r_max)
        if soft:
            p = np.clip(occupancy.astype(np.float64), 0.0, 1.0)
            return p * f + (1.0 - p) * c.r_max
        return np.where(occupancy > c.occupancy_threshold, f, c.r_max)

    def values_torch(
        self, occupancy: torch.Tensor, velocity: torch.Tensor, *, soft: bool = False
    ) -> torch.Tensor:
        """Torch twin of :meth:`values` (same values; differentiable in ``velocity``, and in
        ``occupancy`` when ``soft``). Computes in the dtype of ``velocity`` (float)."""
        import torch

        self._check_shapes(tuple(occupancy.shape), tuple(velocity.shape))
        c = self.config.barrier
        key = (velocity.dtype, velocity.device)
        if key not in self._torch_cache:
            self._torch_cache[key] = (
                torch.as_tensor(self.r, dtype=velocity.dtype, device=velocity.device),
                torch.as_tensor(self.velocity_factor, dtype=velocity.dtype, device=velocity.device),
            )
        r, cos = self._torch_cache[key]
        v = velocity[..., 0][..., None, None]
        f = torch.clamp(r - v * c.t_h * cos - c.r_min, max=c.r_max)
        if soft:
            p = torch.clamp(occupancy.to(velocity.dtype), 0.0, 1.0)
            return p * f + (1.0 - p) * c.r_max
        return torch.where(occupancy > c.occupancy_threshold, f, torch.full_like(f, c.r_max))


def plot_barrier(
    costmap: np.ndarray,
    velocities: Sequence[Sequence[float]] = ((0.0, 0.0), (1.0, 0.0)),
    path: str | Path | None = None,
    *,
    config: FilterConfig | None = None,
) -> Figure:
    """The paper's Fig. 3: ``h`` over one obstacle map for several velocities, side by side.

    ``costmap`` is ``[H, W]`` or ``[K, H, W]`` (the last frame is used); ``velocities`` a list
    of ``(v, w)`` pairs (m/s, rad/s), one panel each (at least one; ``ValueError`` otherwise).
    Brighter cells are more dangerous (lower ``h``, m), as in the paper. Axes are robot-frame
    metres with forward (+x, row 0) up and the robot's left (+y, column 0) on the left.
    Saves to ``path`` when given (a pyplot-free Figure: no display needed, the session's
    backend is left alone) and returns the figure.
    """
    from matplotlib.figure import Figure

    barrier = CostmapBarrier(config)
    c = barrier.config
    occupancy = np.asarray(costmap)
    if occupancy.ndim == 3:
        occupancy = occupancy[-1]
    if not velocities:
        raise ValueError("plot_barrier needs at least one (v, w) velocity")
    half_h = c.barrier.grid.height / 2 * c.barrier.grid.resolution
    half_w = c.barrier.grid.width / 2 * c.barrier.grid.resolution
    width = 4.4 * len(velocities) + 1.0
    fig = Figure(figsize=(width, 4.0), layout="constrained")  # no pyplot: backend untouched
    axes = fig.subplots(1, len(velocities), squeeze=False)
    image = None
    for ax, vel in zip(axes[0], velocities, strict=True):
        h = barrier.values(occupancy, np.asarray(vel, dtype=np.float64))
        image = ax.imshow(
            h,
            cmap="inferno_r",
            vmin=-c.barrier.r_min - c.bounds.v_abs_max * c.barrier.t_h,
            vmax=c.barrier.r_max,
            extent=(half_w, -half_w, -half_h, half_h),
            interpolation="nearest",
        )
        ax.plot(0.0, 0.0, marker="^", color="tab:cyan", markersize=8)
        ax.set_title(f"v = {vel[0]:.2f} m/s, w = {vel[1]:.2f} rad/s")
        ax.set_xlabel("y (m, left positive)")
        ax.set_ylabel("x (m, forward)")
    fig.colorbar(image, ax=axes[0].tolist(), label="h (m), brighter = more dangerous")
    if path is not None:
        fig.savefig(path, dpi=120)
    return fig
