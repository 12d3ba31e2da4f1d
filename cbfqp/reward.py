r"""The CBF reward ``r_c`` of paper IV-B: how far a nominal action breaks the CBF conditions.

Per robot, over its considered cells ``ij``, with the world model's prediction at the
box-projected nominal action and the raw nominal action ``a_nom`` (m/s, rad/s)::

    C_ij   = min(h_next_ij - required_ij, 0)                       (m, <= 0, 0 iff the cell holds)
    D_up   = -gamma ||min(a_max - a_nom, 0)||,   D_low = -gamma ||min(a_nom - a_min, 0)||
    L(a_nom) = -lam (sum_ij C_ij + D_up + D_low) + sigma / 2 (sum_ij C_ij^2 + D_up^2 + D_low^2)
    r_c    = -L(a_nom)

``required_ij`` is :func:`cbfqp.barrier.required_next` of the config (the filter's condition);
``lam = config.reward.lambda0`` (every multiplier), ``sigma = config.reward.sigma0`` and ``gamma =
config.reward.gamma``, all dimensionless. ``L`` is the initial value of the augmented Lagrangian
(eq. 9) of :mod:`cbfqp.alm`, whose module docstring has the sign convention of the dynamics
terms (each constraint a non-positive value, every term a penalty). ``L(a_nom) >= 0`` with
equality iff every considered cell holds and the nominal is in the box, so ``r_c <= 0``: more
violation, a lower reward; ``r = r_g + r_c`` penalises unsafe nominal actions.

Caps: ``r_c`` is finite for every finite input. Each constraint value is bounded below by
``-LAGRANGIAN_CAP`` (1e12) before it is squared, the box norms are taken with ``hypot`` (no
squared overflow) and ``L(a_nom)`` is capped at ``LAGRANGIAN_CAP``, so ``r_c >= -1e12``.
Realistic inputs are far below the caps (``|C_ij| <= r_max + r_min + v_max t_h`` plus model
error, box excess O(1)).

:func:`cbf_reward_cells` is the one implementation (a compiled loop,
:func:`cbfqp.kernels.cbf_reward`); :func:`cbf_reward_and_worst` runs it in the filter's pass of
the margins (``FilterResult.r_c``), :func:`cbf_reward` on a dense prediction.
"""

from __future__ import annotations

import numpy as np

from cbfqp import kernels
from cbfqp.barrier import required_next
from cbfqp.config import FilterConfig
from cbfqp.world_model import BarrierPrediction

__all__ = [
    "LAGRANGIAN_CAP",
    "cbf_reward",
    "cbf_reward_and_worst",
    "cbf_reward_cells",
    "condition_margin",
]

#: Cap of ``L(a_nom)`` in ``r_c`` and of each ``|constraint|`` in it (module docstring).
LAGRANGIAN_CAP = 1e12


def condition_margin(prediction: BarrierPrediction, config: FilterConfig) -> np.ndarray:
    """``h_next - required_next(h, config)`` [N, H, W] (m): >= 0 where the cell's condition
    holds (:func:`cbfqp.barrier.required_next`, the condition the filter and
    :func:`cbfqp.alm.solve_alm` use; :func:`cbfqp.presets.paper` gives the paper's
    ``(1 - alpha) h`` on every cell)."""
    return prediction.h_next - required_next(prediction.h, config)


def cbf_reward(
    prediction: BarrierPrediction, nominal: np.ndarray, config: FilterConfig
) -> np.ndarray:
    """CBF reward ``r_c = -L(a_nom)`` [N] (dimensionless, ``<= 0``, ``>= -1e12``; 0 iff the
    nominal is safe and inside the box).

    ``prediction`` is the world model's prediction at the (box-projected) nominal action;
    ``nominal`` [N, 2] (m/s, rad/s) is the raw nominal action, whose box violation enters the
    dynamics terms. :func:`cbf_reward_cells` on the considered cells of ``prediction``.
    """
    flat = np.flatnonzero(prediction.considered)
    robot = flat // (prediction.h.shape[1] * prediction.h.shape[2])
    margin = condition_margin(prediction, config).ravel()[flat]
    nominal = np.asarray(nominal, dtype=np.float64).reshape(-1, 2)
    return cbf_reward_cells(margin, robot, nominal, config)


def cbf_reward_cells(
    margin: np.ndarray, robot: np.ndarray, nominal: np.ndarray, config: FilterConfig
) -> np.ndarray:
    """CBF reward ``r_c = -L(a_nom)`` [N] (dimensionless, ``<= 0``, ``>= -1e12``) from the
    condition margins ``h_next - required_next(h)`` ``[C]`` (m, ``>= 0`` holds) of the
    considered cells of robots ``robot [C]`` (int, at the projected nominal action) and the raw
    nominal actions ``[N, 2]`` (m/s, rad/s); the formula and caps are in the module
    docstring."""
    b = config.bounds
    return kernels.cbf_reward(
        np.ascontiguousarray(margin, dtype=np.float64), np.ascontiguousarray(robot, dtype=np.int64),
        np.ascontiguousarray(nominal, dtype=np.float64).reshape(-1, 2), b.low, b.high,
        config.reward.gamma, config.reward.lambda0, config.reward.sigma0, LAGRANGIAN_CAP,
    )  # fmt: skip


def cbf_reward_and_worst(
    robot: np.ndarray,
    h: np.ndarray,
    h_next: np.ndarray,
    nominal: np.ndarray,
    config: FilterConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`cbf_reward_cells` ``[N]`` of the considered cells of robots ``robot [C]`` (int,
    sorted) with current ``h [C]`` and predicted ``h_next [C]`` (m, at the projected nominal
    action), and each robot's worst margin ``h_next - required_next(h)`` ``[N]`` (m, ``inf``
    without cells), in one compiled pass (the filter's first step). ``nominal [N, 2]`` is
    float64 (m/s, rad/s), as given."""
    b, cond, rew = config.bounds, config.condition, config.reward
    worst, r_c = kernels.worst_and_reward(
        robot, h, h_next, nominal.shape[0], cond.alpha, cond.unsafe_cells == "no_worse",
        nominal, b.low, b.high, rew.gamma, rew.lambda0, rew.sigma0,
        LAGRANGIAN_CAP,
    )  # fmt: skip
    return r_c, worst
