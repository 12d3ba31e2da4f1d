"""Torch geometry for the deep world model: ego-motion, bilinear sampling, smooth barrier.

The ego-motion is :func:`cbfqp.world_model.unicycle_arc` itself (written for numpy and torch);
the barrier's numpy twin is :mod:`cbfqp.barrier`.

Conventions (``docs/conventions.md``): robot frame x forward, y left; 64 x 64 grid, 0.1 m cells,
robot at the centre; cell (i, j) has centre ``x = (H/2 - i - 0.5) * res``,
``y = (W/2 - j - 0.5) * res``.

Ego-motion over one control period ``dt`` under the action ``a = (v, w)`` (exact unicycle arc):
``tx = v sin(w dt) / w``, ``ty = v (1 - cos(w dt)) / w``, ``theta = w dt`` (current frame).  A point
``d`` of the current frame has coordinates ``d' = R(-theta) (d - t)`` in the next frame.

Smooth barrier over occupancy ``q`` in [0, 1] (needed for gradients through a network):

    h_ij = r_max - q_ij * max(r_max - f_ij, 0),   f_ij = r_ij - v_ij t_h - r_min

the expected per-cell barrier of paper eq. 6 (capped at r_max) for a cell occupied with
probability q_ij; linear in q, so on binary maps it is exactly eq. 6 (``q = 1``: ``min(f, r_max)``,
``q = 0``: ``r_max``).  A soft-min over cells does not reduce to eq. 6 cell by cell (the filter
needs per-cell rows); it is offered as the robot-level ``reference="softmin"`` alternative.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch

from cbfqp.actions import DT
from cbfqp.grid import GridSpec
from cbfqp.world_model import unicycle_arc

if TYPE_CHECKING:
    from cbfqp.config import FilterConfig

#: Cell size of the default grid (m).
RESOLUTION = GridSpec().resolution


# --------------------------------------------------------------------------- torch (differentiable)
def ego_motion_torch(action: torch.Tensor, dt: float = DT) -> torch.Tensor:
    """Differentiable exact unicycle displacement [N, 3] = (tx, ty, theta) (m, m, rad) under
    actions ``[N, 2]`` (m/s, rad/s): :func:`cbfqp.world_model.unicycle_arc` on tensors."""
    tx, ty, theta, *_ = unicycle_arc(action[:, 0], action[:, 1], dt, xp=torch)
    return torch.stack([tx, ty, theta], dim=1)


def bilinear_sample(
    img: torch.Tensor, x: torch.Tensor, y: torch.Tensor, pad: float, resolution: float = RESOLUTION
) -> torch.Tensor:
    """Sample img [N, H, W] at robot-frame points (x, y) [N, H, W] (m), bilinear, ``pad`` outside.

    Written with gathers instead of ``grid_sample`` because torch has no forward-mode derivative
    for ``grid_sampler_2d``; this one is differentiable in (x, y) in both modes.
    """
    n, height, width = img.shape
    fi = height / 2 - x / resolution - 0.5  # continuous row index (cell centres at integers)
    fj = width / 2 - y / resolution - 0.5
    i0, j0 = torch.floor(fi).detach(), torch.floor(fj).detach()
    ai, aj = fi - i0, fj - j0
    padded = torch.nn.functional.pad(img, (1, 1, 1, 1), value=pad).reshape(n, -1)
    out = 0.0
    for di, wi in ((0, 1 - ai), (1, ai)):
        for dj, wj in ((0, 1 - aj), (1, aj)):
            ii = (i0 + di + 1).clamp(0, height + 1).long()
            jj = (j0 + dj + 1).clamp(0, width + 1).long()
            vals = padded.gather(1, (ii * (width + 2) + jj).reshape(n, -1)).reshape(ii.shape)
            out = out + wi * wj * vals
    return out


def smooth_barrier_torch(
    p: torch.Tensor, x: torch.Tensor, y: torch.Tensor, v: torch.Tensor, config: FilterConfig
) -> torch.Tensor:
    """Smooth barrier (module docstring) of occupancy probabilities p at robot-frame points (x, y)
    (m), robot speed v [N] (m/s); p / x / y broadcast to [N, H, W]; returns metres."""
    r = torch.sqrt(x**2 + y**2)
    bearing = x / r
    if config.barrier.velocity_term == "closing":
        bearing = torch.relu(bearing)
    h_occ = r - v.reshape(-1, 1, 1) * config.barrier.t_h * bearing - config.barrier.r_min
    return config.barrier.r_max - p * torch.relu(config.barrier.r_max - h_occ)
