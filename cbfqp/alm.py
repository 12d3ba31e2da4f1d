r"""The paper's augmented-Lagrangian solver (eqs. 9-11) on the NONLINEAR CBF condition.

Per robot, with the world model's prediction ``h_next(a)`` (on the current grid) and the current
barrier ``h`` (metres), over the considered cells ``ij``::

    C_ij(a)  = min(h_next_ij(a) - h_ij + alpha h_ij, 0)          (<= 0, 0 iff the cell is safe)
    D_up(a)  = -gamma ||min(a_max - a, 0)||,   D_low(a) = -gamma ||min(a - a_min, 0)||
    L(a) = ||W (a - a_nom)||^2 - (sum_ij lam_ij C_ij + lam_1 D_up + lam_2 D_low)
           + sigma / 2 (sum_ij C_ij^2 + D_up^2 + D_low^2)
    outer update:  lam <- lam - sigma C  (each multiplier with its constraint),  sigma <- rho sigma

Sign convention for the dynamics terms. The paper writes them as ``+lam gamma ||C_dyn||`` inside
``-( ... )`` and updates ``lam_1 <- lam_1 - sigma gamma ||C_up||``; read literally, a positive
``lam_1`` would *reward* leaving the box. We write each dynamics constraint as the non-positive
value ``D = -gamma ||C_dyn||`` (zero iff the bound holds), exactly like ``C_ij``; then every term
is a penalty and every update is the same ``lam <- lam - sigma * constraint``. This is the
convention of :func:`cbfqp.safety_filter.augmented_lagrangian0` as well.

Inner optimiser (the paper leaves it open): ``inner_steps`` projected Gauss-Newton steps on
``L`` using the model Jacobian ``J_ij = d h_next_ij / d a``. With the violated cells
``A = {ij : C_ij < 0}``::

    grad = 2 W^2 (a - a_nom) + sum_A (sigma C_ij - lam_ij) J_ij
    H    = 2 W^2 + sigma sum_A J_ij J_ij^T                          (2 x 2, positive definite)
    a   <- Proj_box(a - t H_F^{-1} grad_F)

where ``F`` are the free variables (two-metric projection, Bertsekas 1982: a variable at a
bound whose gradient points out of the box is held fixed, so that the projected step is a
descent direction even though ``H`` couples ``v`` and ``w``). Kinks: ``L`` is not smooth where a
cell's ``C_ij`` reaches 0, and the iterates end on such kinks; a step that would cross a kink
(``|C_ij| <= 1e-7`` m and ``J_ij . step < 0``) is replaced by the Newton step along that cell's
tangent, so an iterate on a constraint slides along it instead of stalling (zero at a vertex).
The step length ``t`` is the exact minimiser of ``L`` along the step with *linearised* margins (a
convex piecewise quadratic in ``t``: bisection on its derivative, no model call), then halved
until the true ``L`` decreases; a robot whose step does not decrease ``L`` within
``max_backtracks`` halvings keeps its action. Iterates are projected onto the action box, so
``D_up = D_low = 0`` along them (the dynamics terms matter for ``r_c``, where a nominal action
outside the box is penalised). The start point is the nominal action; with ``outer_steps = 0``
the nominal is returned unchanged (the paper's "fixed steps of refinement" with zero steps).

Defaults (:class:`ALMSettings`): ``lam_0 = 1`` for every multiplier and ``sigma_0 = 1``
(FilterConfig.alm_lambda0 / alm_sigma0, the values that define ``r_c``), ``rho = 4``,
``sigma_max = 1e8``, ``gamma = 1`` (actions are O(1) in SI units), ``inner_steps = 3``.
Stopping: the paper's fixed number of outer refinement steps (``tol=None``), or a convergence
tolerance: a robot is frozen (up to ``outer_steps``) once its worst violation
``max_ij max(0, -(h_next_ij - (1 - alpha) h_ij))`` is ``<= tol`` (m) AND its last outer iteration
moved the action by ``<= step_tol`` (so a feasible point reached by an overshooting step is not
mistaken for the optimum). At a nominal action that is already safe the solver stops at once
(no iterations, nominal returned).

Reward feedback (paper IV-B): :func:`cbf_reward` returns ``r_c = -L(a_nom)`` with the initial
multipliers and penalty. ``L(a_nom) >= 0`` with equality iff every considered cell is safe and
the nominal is in the box, so ``r_c <= 0``: more violation means a lower reward.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from cbfqp.actions import ActionBounds
from cbfqp.config import FilterConfig
from cbfqp.world_model import BarrierPrediction, WorldModel

_KINK_TOL = 1e-7  # m: a cell this close to C_ij = 0 is "at its kink" (see _slide_along_kinks)
_FAR = 1e30  # m: margin of padding slots (finite, so that 0 * margin stays 0)

__all__ = [
    "ALMResult",
    "ALMSettings",
    "cbf_reward",
    "condition_margin",
    "nonlinear_violation",
    "solve_alm",
]


@dataclass(frozen=True)
class ALMSettings:
    """Parameters of :func:`solve_alm` (module docstring); SI units, margins in metres."""

    alpha: float = 0.3
    bounds: ActionBounds = field(default_factory=ActionBounds)
    action_weights: tuple[float, float] = (1.0, 1.0)
    lambda0: float = 1.0
    sigma0: float = 1.0
    rho: float = 4.0
    sigma_max: float = 1e8
    gamma: float = 1.0
    outer_steps: int = 20
    inner_steps: int = 3
    max_backtracks: int = 4
    tol: float | None = 1e-4
    step_tol: float = 1e-6

    def __post_init__(self) -> None:
        if not self.rho > 1.0:
            raise ValueError(f"ALMSettings: rho must be > 1, got {self.rho}")
        if self.outer_steps < 0 or self.inner_steps < 1 or self.max_backtracks < 0:
            raise ValueError("ALMSettings: need outer_steps >= 0, inner_steps >= 1")
        if self.lambda0 < 0 or self.sigma0 <= 0 or self.gamma <= 0:
            raise ValueError("ALMSettings: need lambda0 >= 0, sigma0 > 0, gamma > 0")

    @classmethod
    def from_config(cls, config: FilterConfig, **overrides: object) -> ALMSettings:
        """Settings sharing alpha, bounds, weights, lambda0, sigma0 and gamma with ``config``."""
        base = {
            "alpha": config.alpha,
            "bounds": config.bounds,
            "action_weights": config.action_weights,
            "lambda0": config.alm_lambda0,
            "sigma0": config.alm_sigma0,
            "gamma": config.alm_gamma,
        }
        return cls(**(base | overrides))  # type: ignore[arg-type]


@dataclass(frozen=True)
class ALMResult:
    """Output of :func:`solve_alm` for a batch of ``N`` robots."""

    action: np.ndarray  # [N, 2] refined action (m/s, rad/s), in the box unless outer_steps == 0
    iterations: np.ndarray  # [N] outer iterations used
    violation: np.ndarray  # [N] m, worst nonlinear violation at `action` (0 = all cells safe)
    converged: np.ndarray  # [N] bool, violation <= tol (always False when tol is None)
    lagrangian: np.ndarray  # [N] final value of L with the final multipliers
    time_s: float  # wall time of the whole solve, model calls included
    model_calls: int  # number of world_model.predict calls


def condition_margin(prediction: BarrierPrediction, alpha: float) -> np.ndarray:
    """``h_next - (1 - alpha) h`` [N, H, W] (m): >= 0 where the cell's condition holds."""
    return prediction.h_next - (1.0 - alpha) * prediction.h


def nonlinear_violation(prediction: BarrierPrediction, alpha: float) -> np.ndarray:
    """Worst violation per robot ``[N]`` (m): ``max(0, max over considered of -margin)``."""
    margin = np.where(prediction.considered, condition_margin(prediction, alpha), np.inf)
    worst = margin.reshape(margin.shape[0], -1).min(axis=1, initial=np.inf)
    return np.maximum(-worst, 0.0)


def _dynamics(action: np.ndarray, bounds: ActionBounds, gamma: float) -> tuple[np.ndarray, ...]:
    """``D_up, D_low`` [N] (<= 0): ``-gamma ||min(a_max - a, 0)||`` and the lower analogue."""
    up = -gamma * np.linalg.norm(np.minimum(bounds.high - action, 0.0), axis=1)
    low = -gamma * np.linalg.norm(np.minimum(action - bounds.low, 0.0), axis=1)
    return up, low


def _lagrangian(
    c: np.ndarray,
    action: np.ndarray,
    nominal: np.ndarray,
    lam: np.ndarray,
    lam_dyn: np.ndarray,
    sigma: np.ndarray,
    settings: ALMSettings,
) -> np.ndarray:
    """``L`` [N] for cell constraints ``c`` [N, P] (<= 0) at ``action`` [N, 2]."""
    w2 = np.square(np.asarray(settings.action_weights))
    up, low = _dynamics(action, settings.bounds, settings.gamma)
    linear = (lam * c).sum(axis=1) + lam_dyn[:, 0] * up + lam_dyn[:, 1] * low
    quadratic = (c * c).sum(axis=1) + up**2 + low**2
    return ((action - nominal) ** 2 * w2).sum(axis=1) - linear + 0.5 * sigma * quadratic


def _cell_constraints(prediction: BarrierPrediction, alpha: float) -> np.ndarray:
    """``C_ij`` [N, H*W]: ``min(margin, 0)`` on considered cells, 0 elsewhere."""
    c = np.where(prediction.considered, np.minimum(condition_margin(prediction, alpha), 0.0), 0.0)
    return c.reshape(c.shape[0], -1)


def _slide_along_kinks(
    step: np.ndarray,
    grad: np.ndarray,
    hess: np.ndarray,
    margin: np.ndarray,
    jac: np.ndarray,
    free: np.ndarray,
) -> np.ndarray:
    """Replace a step that would cross a cell's kink (``|margin| <= KINK_TOL``, ``J . d < 0``).

    The step is taken instead along the tangent ``tau`` of the most-crossed such cell, with the
    Newton length ``-(grad . tau) / (tau' H tau)``; zero when it still crosses another kink (a
    vertex of the constraints) or a fixed variable would move.
    """
    slope = np.einsum("npk,nk->np", jac, step)
    at_kink = np.abs(margin) <= _KINK_TOL
    crossing = at_kink & (slope < 0.0)
    slide = crossing.any(axis=1)
    if not slide.any():
        return step
    norm = np.maximum(np.linalg.norm(jac, axis=2), 1e-12)
    worst = np.argmin(np.where(crossing, slope / norm, np.inf), axis=1)
    j = jac[np.arange(step.shape[0]), worst]  # [N, 2]
    tau = np.stack([-j[:, 1], j[:, 0]], axis=1) / norm[np.arange(step.shape[0]), worst][:, None]
    curvature = np.maximum(np.einsum("nk,nkl,nl->n", tau, hess, tau), 1e-12)
    tangent = -((grad * tau).sum(axis=1) / curvature)[:, None] * tau
    blocked = (at_kink & (np.einsum("npk,nk->np", jac, tangent) < -1e-12)).any(axis=1)
    blocked |= (~free & (np.abs(tangent) > 0.0)).any(axis=1)
    tangent = np.where(blocked[:, None], 0.0, tangent)
    return np.where(slide[:, None], tangent, step)


def _linearised_line_search(
    action: np.ndarray,
    step: np.ndarray,
    nominal: np.ndarray,
    margin: np.ndarray,
    jac: np.ndarray,
    lam: np.ndarray,
    sigma: np.ndarray,
    settings: ALMSettings,
    bisections: int = 40,
) -> np.ndarray:
    """Step length ``t`` [N] in [0, 1] minimising ``L`` along ``step`` with linearised margins.

    ``L(a + t d)`` with ``margin + t J d`` is a convex piecewise quadratic in ``t`` (``lam >= 0``),
    so its minimiser is the zero of the monotone derivative, found by bisection (no model call).
    """
    w2 = np.square(np.asarray(settings.action_weights))
    slope = np.einsum("npk,nk->np", jac, step)  # d margin / dt
    offset = action - nominal

    def derivative(t: np.ndarray) -> np.ndarray:
        u = margin + t[:, None] * slope
        cells = np.where(u < 0.0, (sigma[:, None] * u - lam) * slope, 0.0).sum(axis=1)
        return 2.0 * ((offset + t[:, None] * step) * step * w2).sum(axis=1) + cells

    lo, hi = np.zeros(action.shape[0]), np.ones(action.shape[0])
    whole = derivative(hi) <= 0.0
    for _ in range(bisections):
        mid = 0.5 * (lo + hi)
        negative = derivative(mid) <= 0.0
        lo, hi = np.where(negative, mid, lo), np.where(negative, hi, mid)
    return np.where(whole, 1.0, hi)


def cbf_reward(
    prediction: BarrierPrediction, nominal: np.ndarray, config: FilterConfig
) -> np.ndarray:
    """CBF reward ``r_c = -L(a_nom)`` [N] of paper IV-B (``<= 0``; 0 iff the nominal is safe).

    ``prediction`` is the world model's prediction at the (box-projected) nominal action;
    ``nominal`` [N, 2] is the raw nominal action, whose box violation enters the dynamics terms.
    Multipliers ``config.alm_lambda0``, penalty ``config.alm_sigma0``, ``gamma = config.alm_gamma``.
    """
    settings = ALMSettings.from_config(config)
    nominal = np.asarray(nominal, dtype=np.float64).reshape(-1, 2)
    n = nominal.shape[0]
    c = _cell_constraints(prediction, settings.alpha)
    lam = np.full(c.shape, settings.lambda0)
    lam_dyn = np.full((n, 2), settings.lambda0)
    sigma = np.full(n, settings.sigma0)
    return -_lagrangian(c, nominal, nominal, lam, lam_dyn, sigma, settings)


class _Cells:
    """Per-robot gather of the considered cells into a padded ``[N, P]`` layout.

    The considered set is taken from the first prediction (for the quasi-static model it does
    not depend on the action). Padding slots read margin ``_FAR`` and Jacobian 0: never active.
    """

    def __init__(self, considered: np.ndarray) -> None:
        flat = considered.reshape(considered.shape[0], -1)
        counts = flat.sum(axis=1)
        width = max(int(counts.max(initial=0)), 1)
        order = np.argsort(~flat, axis=1, kind="stable")[:, :width]
        self.rows = np.arange(flat.shape[0])[:, None]
        self.index = order
        self.valid = np.arange(width)[None, :] < counts[:, None]

    def margin(self, prediction: BarrierPrediction, alpha: float) -> np.ndarray:
        m = condition_margin(prediction, alpha).reshape(self.rows.shape[0], -1)
        return np.where(self.valid, m[self.rows, self.index], _FAR)

    def jacobian(self, prediction: BarrierPrediction) -> np.ndarray:
        if prediction.jacobian is None:
            raise ValueError("solve_alm needs a world model that returns the Jacobian")
        jac = prediction.jacobian.reshape(self.rows.shape[0], -1, 2)[self.rows, self.index]
        return np.where(self.valid[..., None], jac, 0.0)


def solve_alm(
    world_model: WorldModel,
    prepared: object,
    nominal: np.ndarray,
    settings: ALMSettings | None = None,
) -> ALMResult:
    """Refine the nominal actions ``[N, 2]`` by the augmented Lagrangian (module docstring).

    ``prepared`` is ``world_model.prepare(costmap, velocity, barrier)`` for the same batch; the
    model must return the Jacobian when asked (``predict(..., jacobian=True)``).
    """
    start = time.perf_counter()
    s = settings if settings is not None else ALMSettings()
    nominal = np.asarray(nominal, dtype=np.float64).reshape(-1, 2)
    n = nominal.shape[0]
    low, high = s.bounds.low, s.bounds.high
    w2 = np.square(np.asarray(s.action_weights))
    calls = 0

    def predict(action: np.ndarray, jacobian: bool) -> BarrierPrediction:
        nonlocal calls
        calls += 1
        return world_model.predict(prepared, action, jacobian=jacobian)

    def lagrangian(margin: np.ndarray, action: np.ndarray) -> np.ndarray:
        return _lagrangian(np.minimum(margin, 0.0), action, nominal, lam, lam_dyn, sigma, s)

    lam_dyn = np.full((n, 2), s.lambda0)
    sigma = np.full(n, s.sigma0)
    iterations = np.zeros(n, dtype=np.int64)
    action = nominal.copy() if s.outer_steps == 0 else np.clip(nominal, low, high)
    pred = predict(action, s.outer_steps > 0)
    cells = _Cells(pred.considered)
    margin = cells.margin(pred, s.alpha)
    lam = np.where(cells.valid, s.lambda0, 0.0)
    active_robots = np.ones(n, dtype=bool)
    moved = np.zeros(n)  # a safe start (the projected nominal) is optimal: stop at once
    for _ in range(s.outer_steps):
        if s.tol is not None:
            done = (_violation(margin) <= s.tol) & (moved <= s.step_tol)
            active_robots &= ~done
            if not active_robots.any():
                break
        iterations += active_robots
        previous = action
        for _ in range(s.inner_steps):
            jac = cells.jacobian(pred)
            c = np.minimum(margin, 0.0)
            # strictly violated cells only; cells at their kink are handled by the sliding step
            violated = margin < -_KINK_TOL
            coef = np.where(violated, sigma[:, None] * c - lam, 0.0)  # [N, P]
            grad = 2.0 * w2 * (action - nominal) + np.einsum("np,npk->nk", coef, jac)
            weight = np.where(violated, sigma[:, None], 0.0)
            hess = np.einsum("np,npk,npl->nkl", weight, jac, jac) + np.diag(2.0 * w2)
            # two-metric projection: a variable at a bound whose gradient pushes it out is
            # fixed (its row and column replaced by the identity); Newton on the others
            fixed = ((action <= low) & (grad > 0.0)) | ((action >= high) & (grad < 0.0))
            free = ~fixed
            hess = hess * (free[:, :, None] & free[:, None, :]) + np.eye(2) * fixed[:, None, :]
            step = -np.linalg.solve(hess, np.where(free, grad, 0.0)[..., None])[..., 0]
            step = _slide_along_kinks(step, grad, hess, margin, jac, free)
            value = lagrangian(margin, action)
            t = _linearised_line_search(action, step, nominal, margin, jac, lam, sigma, s)
            accepted = np.zeros(n, dtype=bool)
            trial_action = action
            for _ in range(s.max_backtracks + 1):
                todo = active_robots & ~accepted & (t > 0.0)
                if not todo.any():
                    break
                trial = np.where(todo[:, None], np.clip(action + t[:, None] * step, low, high),
                                 trial_action)  # fmt: skip
                better = lagrangian(cells.margin(predict(trial, False), s.alpha), trial) < value
                newly = todo & better
                accepted |= newly
                trial_action = np.where(accepted[:, None], trial, trial_action)
                t = np.where(newly, t, 0.5 * t)
            if not accepted.any():
                break
            action = np.where(accepted[:, None], trial_action, action)
            pred = predict(action, True)
            margin = cells.margin(pred, s.alpha)
        moved = np.abs(action - previous).max(axis=1)
        # multiplier and penalty updates (eq. 11), only for robots still iterating
        c = np.minimum(margin, 0.0)
        up, down = _dynamics(action, s.bounds, s.gamma)
        mask = active_robots[:, None]
        lam = np.where(mask, lam - sigma[:, None] * c, lam)
        lam_dyn = np.where(mask, lam_dyn - sigma[:, None] * np.stack([up, down], axis=1), lam_dyn)
        sigma = np.where(active_robots, np.minimum(s.rho * sigma, s.sigma_max), sigma)
    violation = _violation(margin)
    converged = np.zeros(n, bool) if s.tol is None else violation <= s.tol
    return ALMResult(action, iterations, violation, converged, lagrangian(margin, action),
                     time.perf_counter() - start, calls)  # fmt: skip


def _violation(margin: np.ndarray) -> np.ndarray:
    """Worst violation per robot (m) from gathered margins ``[N, P]``."""
    return np.maximum(-margin.min(axis=1, initial=_FAR), 0.0)
