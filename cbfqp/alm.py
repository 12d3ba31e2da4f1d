r"""The paper's augmented-Lagrangian solver (eqs. 9-11) on the NONLINEAR CBF condition.

Per robot, with the world model's prediction ``h_next(a)`` (on the current grid) and the current
barrier ``h`` (metres), over the considered cells ``ij``::

    C_ij(a)  = min(h_next_ij(a) - required_ij, 0)                 (<= 0, 0 iff the cell is safe)
    D_up(a)  = -gamma ||min(a_max - a, 0)||,   D_low(a) = -gamma ||min(a - a_min, 0)||
    L(a) = ||W (a - a_nom)||^2 - (sum_ij lam_ij C_ij + lam_1 D_up + lam_2 D_low)
           + sigma / 2 (sum_ij C_ij^2 + D_up^2 + D_low^2)
    outer update:  lam <- lam - sigma C  (each multiplier with its constraint),  sigma <- rho sigma

where ``required_ij`` is :func:`cbfqp.barrier.required_next` of the filter's config:
``(1 - alpha) h_ij`` (paper eq. 8, ``C_ij = min(dh_ij + alpha h_ij, 0)``) for ``h_ij >= 0``, and
for a cell already inside the safe distance what ``config.condition.unsafe_cells`` asks
(``h_ij`` itself by default, the paper's ``(1 - alpha) h_ij`` with ``"paper"``): the filter's
own condition.

Sign convention for the dynamics terms. The paper writes them as ``+lam gamma ||C_dyn||`` inside
``-( ... )`` and updates ``lam_1 <- lam_1 - sigma gamma ||C_up||``; read literally, a positive
``lam_1`` would *reward* leaving the box. We write each dynamics constraint as the non-positive
value ``D = -gamma ||C_dyn||`` (zero iff the bound holds), exactly like ``C_ij``; then every term
is a penalty and every update is the same ``lam <- lam - sigma * constraint``. This is the
convention of the filter's ``r_c`` as well (:func:`cbfqp.reward.cbf_reward_cells`).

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

The problem is the filter's: :class:`ALMSettings` holds a :class:`~cbfqp.config.FilterConfig`
(default ``FilterConfig()``, as the filter's) and takes from it ``alpha``, the condition on unsafe
cells, the action box, the action weights ``W`` and the initial multipliers ``lam_0 =
reward.lambda0`` (every multiplier), penalty ``sigma_0 = reward.sigma0`` and ``gamma =
reward.gamma``
(the values that define ``r_c``); its own fields are the solver's: ``rho``, ``sigma_max``, the
step counts and the tolerances. ``solve_alm(..., settings=None)`` uses ``ALMSettings()``.
Stopping: the paper's fixed number of outer refinement steps (``tol=None``), or a convergence
tolerance: a robot is frozen (up to ``outer_steps``) once its worst violation
``max_ij max(0, -(h_next_ij - required_ij))`` is ``<= tol`` (m) AND its last outer iteration
moved the action by ``<= step_tol`` (so a feasible point reached by an overshooting step is not
mistaken for the optimum). At a nominal action that is already safe the solver stops at once
(no iterations, nominal returned).

Reward feedback (paper IV-B): the filter's ``r_c`` is ``-L(a_nom)`` with the initial multipliers
and penalty, in :mod:`cbfqp.reward` (with the caps that keep it finite).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cbfqp.actions import ActionBounds
from cbfqp.config import FilterConfig
from cbfqp.reward import LAGRANGIAN_CAP, condition_margin
from cbfqp.specs import Instance, Int, Interval, Optional, Real, Spec, validate_fields
from cbfqp.world_model import BarrierPrediction, WorldModel

_KINK_TOL = 1e-7  # m: a cell this close to C_ij = 0 is "at its kink" (see _slide_along_kinks)
_FAR = 1e30  # m: margin of padding slots (finite, so that 0 * margin stays 0)

__all__ = [
    "ALMResult",
    "ALMSettings",
    "nonlinear_violation",
    "solve_alm",
]


@dataclass(frozen=True)
class ALMSettings:
    """Parameters of :func:`solve_alm` (module docstring); SI units, margins in metres.

    ``config`` is the filter's configuration, the source of the problem (``alpha``, condition,
    box, weights, initial multipliers and penalty); the other fields tune the solver. Each
    field is checked by ``_SETTINGS_SPECS`` (:mod:`cbfqp.specs`; ints given for the float
    fields are stored as float), e.g. ``ALMSettings.rho must be a finite number > 1, got 1.0``.
    """

    config: FilterConfig = field(default_factory=FilterConfig)
    rho: float = 4.0  # penalty growth factor per outer step (> 1, dimensionless)
    sigma_max: float = 1e8  # cap of the penalty (dimensionless)
    outer_steps: int = 20  # most multiplier updates (>= 0)
    inner_steps: int = 3  # Gauss-Newton steps per outer step (>= 1)
    max_backtracks: int = 4  # halvings of a step that does not decrease L (>= 0)
    tol: float | None = 1e-4  # m, worst violation to stop at (None: always outer_steps)
    # largest |change| of v (m/s) and w (rad/s) over the last outer step to stop at
    step_tol: float = 1e-6

    def __post_init__(self) -> None:
        validate_fields(self, _SETTINGS_SPECS)

    @classmethod
    def from_config(cls, config: FilterConfig, **overrides: Any) -> ALMSettings:
        """Settings for the problem of ``config``; ``overrides`` set the solver's fields."""
        return cls(config=config, **overrides)

    @property
    def alpha(self) -> float:
        return self.config.condition.alpha

    @property
    def bounds(self) -> ActionBounds:
        return self.config.bounds

    @property
    def action_weights(self) -> tuple[float, float]:
        return self.config.objective.action_weights

    @property
    def lambda0(self) -> float:
        return self.config.reward.lambda0

    @property
    def sigma0(self) -> float:
        return self.config.reward.sigma0

    @property
    def gamma(self) -> float:
        return self.config.reward.gamma


_SETTINGS_SPECS: Mapping[str, Spec] = {
    "config": Instance(FilterConfig),
    "rho": Real(Interval(1.0, low_open=True)),
    "sigma_max": Real(Interval(0.0, low_open=True)),
    "outer_steps": Int(Interval(0)),
    "inner_steps": Int(Interval(1)),
    "max_backtracks": Int(Interval(0)),
    "tol": Optional(Real(Interval(0.0, unit="m"))),
    "step_tol": Real(Interval(0.0)),
}


@dataclass(frozen=True)
class ALMResult:
    """Output of :func:`solve_alm` for a batch of ``N`` robots."""

    action: np.ndarray  # [N, 2] refined action (m/s, rad/s), in the box unless outer_steps == 0
    iterations: np.ndarray  # [N] int64, outer iterations used
    violation: np.ndarray  # [N] m, worst nonlinear violation at `action` (>= 0; 0 = all safe)
    converged: np.ndarray  # [N] bool, violation <= tol (always False when tol is None)
    lagrangian: np.ndarray  # [N] final value of L with the final multipliers (dimensionless)
    time_s: float  # s, wall time of the whole solve, model calls included
    model_calls: int  # number of world_model.predict calls


def nonlinear_violation(prediction: BarrierPrediction, config: FilterConfig) -> np.ndarray:
    """Worst violation per robot ``[N]`` (m): ``max(0, max over considered of -margin)``
    (the margin of :func:`condition_margin`)."""
    margin = np.where(prediction.considered, condition_margin(prediction, config), np.inf)
    worst = margin.reshape(margin.shape[0], -1).min(axis=1, initial=np.inf)
    return np.maximum(-worst, 0.0)


def _box_excess(
    action: np.ndarray, bounds: ActionBounds, gamma: float
) -> tuple[np.ndarray, np.ndarray]:
    """``gamma ||min(a_max - a, 0)||`` and ``gamma ||min(a - a_min, 0)||`` [N] (>= 0) of actions
    ``[N, 2]``, each capped at :data:`cbfqp.reward.LAGRANGIAN_CAP`: ``-D_up`` and ``-D_low``."""
    out = np.minimum(np.concatenate([bounds.high - action, action - bounds.low], axis=1), 0.0)
    up = np.minimum(gamma * np.hypot(out[:, 0], out[:, 1]), LAGRANGIAN_CAP)
    low = np.minimum(gamma * np.hypot(out[:, 2], out[:, 3]), LAGRANGIAN_CAP)
    return up, low


@dataclass(frozen=True)
class _Multipliers:
    """The multipliers and penalty of the augmented Lagrangian of a batch of ``N`` robots."""

    lam: np.ndarray  # [N, P] of the cell constraints (>= 0; 0 on padding slots)
    lam_dyn: np.ndarray  # [N, 2] of the box's upper and lower excess (>= 0)
    sigma: np.ndarray  # [N] penalty (> 0)

    def updated(
        self, margin: np.ndarray, action: np.ndarray, active: np.ndarray, s: ALMSettings
    ) -> _Multipliers:
        """Eq. 11 at ``action [N, 2]`` with gathered margins ``margin [N, P]`` (m), only for the
        ``active [N]`` robots; the penalty grows by ``rho`` up to ``sigma_max``."""
        lam, lam_dyn, sigma = self.lam, self.lam_dyn, self.sigma
        c = np.minimum(margin, 0.0)
        up, down = _box_excess(action, s.bounds, s.gamma)  # -D_up, -D_low
        mask = active[:, None]
        lam = np.where(mask, lam - sigma[:, None] * c, lam)
        lam_dyn = np.where(mask, lam_dyn + sigma[:, None] * np.stack([up, down], axis=1), lam_dyn)
        sigma = np.where(active, np.minimum(s.rho * sigma, s.sigma_max), sigma)
        return _Multipliers(lam, lam_dyn, sigma)


def _lagrangian(
    c: np.ndarray,
    action: np.ndarray,
    nominal: np.ndarray,
    mult: _Multipliers,
    settings: ALMSettings,
) -> np.ndarray:
    """``L`` [N] for cell constraints ``c`` [N, P] (<= 0) at ``action`` [N, 2]."""
    lam, lam_dyn, sigma = mult.lam, mult.lam_dyn, mult.sigma
    w2 = np.square(np.asarray(settings.action_weights))
    up, low = _box_excess(action, settings.bounds, settings.gamma)  # -D_up, -D_low
    linear = (lam * c).sum(axis=1) - lam_dyn[:, 0] * up - lam_dyn[:, 1] * low
    quadratic = (c * c).sum(axis=1) + up**2 + low**2
    return ((action - nominal) ** 2 * w2).sum(axis=1) - linear + 0.5 * sigma * quadratic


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
    mult: _Multipliers,
    settings: ALMSettings,
    bisections: int = 40,
) -> np.ndarray:
    """Step length ``t`` [N] in [0, 1] minimising ``L`` along ``step`` with linearised margins.

    ``L(a + t d)`` with ``margin + t J d`` is a convex piecewise quadratic in ``t`` (``lam >= 0``),
    so its minimiser is the zero of the monotone derivative, found by bisection (no model call).
    """
    lam, sigma = mult.lam, mult.sigma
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

    def margin(self, prediction: BarrierPrediction, config: FilterConfig) -> np.ndarray:
        m = condition_margin(prediction, config).reshape(self.rows.shape[0], -1)
        return np.where(self.valid, m[self.rows, self.index], _FAR)

    def jacobian(self, prediction: BarrierPrediction) -> np.ndarray:
        if prediction.jacobian is None:
            raise ValueError("solve_alm needs a world model that returns the Jacobian")
        jac = prediction.jacobian.reshape(self.rows.shape[0], -1, 2)[self.rows, self.index]
        return np.where(self.valid[..., None], jac, 0.0)


class _Problem:
    """The fixed data of one :func:`solve_alm` call: the model and its prepared batch, the
    nominal actions ``[N, 2]`` (m/s, rad/s), the settings and the cell layout; counts the model
    calls."""

    def __init__(
        self, world_model: WorldModel, prepared: object, nominal: np.ndarray, s: ALMSettings
    ) -> None:
        self.world_model, self.prepared, self.nominal, self.s = world_model, prepared, nominal, s
        self.low, self.high = s.bounds.low, s.bounds.high
        self.w2 = np.square(np.asarray(s.action_weights))
        self.calls = 0
        self.cells: _Cells | None = None  # from the first prediction

    def predict(self, action: np.ndarray, jacobian: bool) -> BarrierPrediction:
        """The model's prediction at ``action [N, 2]`` (the first one fixes the cell layout)."""
        self.calls += 1
        pred = self.world_model.predict(self.prepared, action, jacobian=jacobian)
        if self.cells is None:
            self.cells = _Cells(pred.considered)
        return pred

    def margin(self, pred: BarrierPrediction) -> np.ndarray:
        """Gathered margins ``[N, P]`` (m) of ``pred``."""
        assert self.cells is not None
        return self.cells.margin(pred, self.s.config)

    def lagrangian(self, margin: np.ndarray, action: np.ndarray, mult: _Multipliers) -> np.ndarray:
        """``L`` [N] at ``action [N, 2]`` with gathered margins ``margin [N, P]`` (m)."""
        return _lagrangian(np.minimum(margin, 0.0), action, self.nominal, mult, self.s)


def solve_alm(
    world_model: WorldModel,
    prepared: object,
    nominal: np.ndarray,
    settings: ALMSettings | None = None,
) -> ALMResult:
    """Refine the nominal actions ``[N, 2]`` by the augmented Lagrangian (module docstring).

    ``prepared`` is ``world_model.prepare(costmap, velocity, barrier)`` for the same batch; the
    model must return the Jacobian when asked (``predict(..., jacobian=True)``). ``settings``
    None is ``ALMSettings()``: the problem of the default ``FilterConfig()``, as the filter's.
    Raises ``ValueError`` when the model returns no Jacobian and an iteration needs one.
    """
    start = time.perf_counter()
    s = settings if settings is not None else ALMSettings()
    nominal = np.asarray(nominal, dtype=np.float64).reshape(-1, 2)
    n = nominal.shape[0]
    p = _Problem(world_model, prepared, nominal, s)
    iterations = np.zeros(n, dtype=np.int64)
    action = nominal.copy() if s.outer_steps == 0 else np.clip(nominal, p.low, p.high)
    pred = p.predict(action, s.outer_steps > 0)
    margin = p.margin(pred)
    assert p.cells is not None
    mult = _Multipliers(
        np.where(p.cells.valid, s.lambda0, 0.0), np.full((n, 2), s.lambda0), np.full(n, s.sigma0)
    )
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
        action, pred, margin = _inner_steps(p, action, pred, margin, mult, active_robots)
        moved = np.abs(action - previous).max(axis=1)
        # multiplier and penalty updates (eq. 11), only for robots still iterating
        mult = mult.updated(margin, action, active_robots, s)
    violation = _violation(margin)
    converged = np.zeros(n, bool) if s.tol is None else violation <= s.tol
    return ALMResult(action, iterations, violation, converged, p.lagrangian(margin, action, mult),
                     time.perf_counter() - start, p.calls)  # fmt: skip


def _inner_steps(
    p: _Problem,
    action: np.ndarray,
    pred: BarrierPrediction,
    margin: np.ndarray,
    mult: _Multipliers,
    active: np.ndarray,
) -> tuple[np.ndarray, BarrierPrediction, np.ndarray]:
    """Up to ``inner_steps`` damped Newton steps on ``L`` with the multipliers fixed, for the
    ``active [N]`` robots, from ``action [N, 2]`` with its prediction ``pred`` and gathered
    margins ``margin [N, P]`` (m); returns the three at the last accepted step (stops early
    when no robot's step is accepted)."""
    for _ in range(p.s.inner_steps):
        assert p.cells is not None
        jac = p.cells.jacobian(pred)
        step = _newton_step(p, action, margin, jac, mult)
        value = p.lagrangian(margin, action, mult)
        t = _linearised_line_search(action, step, p.nominal, margin, jac, mult, p.s)
        accepted, trial_action = _backtrack(p, action, step, t, value, active, mult)
        if not accepted.any():
            break
        action = np.where(accepted[:, None], trial_action, action)
        pred = p.predict(action, True)
        margin = p.margin(pred)
    return action, pred, margin


def _newton_step(
    p: _Problem, action: np.ndarray, margin: np.ndarray, jac: np.ndarray, mult: _Multipliers
) -> np.ndarray:
    """The projected Newton step ``[N, 2]`` (m/s, rad/s) on ``L`` at ``action [N, 2]`` from the
    gathered margins ``[N, P]`` (m) and their Jacobian ``jac [N, P, 2]``: two-metric
    projection at the box, then :func:`_slide_along_kinks`."""
    lam, sigma, w2, low, high = mult.lam, mult.sigma, p.w2, p.low, p.high
    c = np.minimum(margin, 0.0)
    # strictly violated cells only; cells at their kink are handled by the sliding step
    violated = margin < -_KINK_TOL
    coef = np.where(violated, sigma[:, None] * c - lam, 0.0)  # [N, P]
    grad = 2.0 * w2 * (action - p.nominal) + np.einsum("np,npk->nk", coef, jac)
    weight = np.where(violated, sigma[:, None], 0.0)
    hess = np.einsum("np,npk,npl->nkl", weight, jac, jac) + np.diag(2.0 * w2)
    # two-metric projection: a variable at a bound whose gradient pushes it out is
    # fixed (its row and column replaced by the identity); Newton on the others
    fixed = ((action <= low) & (grad > 0.0)) | ((action >= high) & (grad < 0.0))
    free = ~fixed
    hess = hess * (free[:, :, None] & free[:, None, :]) + np.eye(2) * fixed[:, None, :]
    step = -np.linalg.solve(hess, np.where(free, grad, 0.0)[..., None])[..., 0]
    return _slide_along_kinks(step, grad, hess, margin, jac, free)


def _backtrack(
    p: _Problem,
    action: np.ndarray,
    step: np.ndarray,
    t: np.ndarray,
    value: np.ndarray,
    active: np.ndarray,
    mult: _Multipliers,
) -> tuple[np.ndarray, np.ndarray]:
    """Backtracking from the step lengths ``t [N]`` along ``step [N, 2]`` (halving, up to
    ``max_backtracks`` times) until ``L`` falls below ``value [N]``: which ``active`` robots
    accepted a step (bool ``[N]``) and their clipped trial actions ``[N, 2]`` (``action``
    for the others)."""
    accepted = np.zeros(action.shape[0], dtype=bool)
    trial_action = action
    for _ in range(p.s.max_backtracks + 1):
        todo = active & ~accepted & (t > 0.0)
        if not todo.any():
            break
        trial = np.where(todo[:, None], np.clip(action + t[:, None] * step, p.low, p.high),
                         trial_action)  # fmt: skip
        better = p.lagrangian(p.margin(p.predict(trial, False)), trial, mult) < value
        newly = todo & better
        accepted |= newly
        trial_action = np.where(accepted[:, None], trial, trial_action)
        t = np.where(newly, t, 0.5 * t)
    return accepted, trial_action


def _violation(margin: np.ndarray) -> np.ndarray:
    """Worst violation per robot (m) from gathered margins ``[N, P]``."""
    return np.maximum(-margin.min(axis=1, initial=_FAR), 0.0)
