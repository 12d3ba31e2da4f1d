"""Filter configuration: barrier parameters, QP weights, solver chain and tolerances."""

from __future__ import annotations

from dataclasses import dataclass, field

from cbfqp.actions import ActionBounds
from cbfqp.grid import GridSpec


@dataclass(frozen=True)
class FilterConfig:
    """All parameters of the costmap CBF safety filter (SI units; frozen and hashable).

    Barrier (paper eq. 6): ``h_ij = min(r_ij - v_ij * t_h - r_min, r_max)`` on occupied cells,
    ``r_max`` on free ones. ``r_min`` (m) is the minimum safe distance from the robot centre
    (robot radius 0.2 m + 0.15 m margin for the 0.1 m cells and for obstacles that move, which
    the quasi-static model does not foresee), ``r_max`` (m) the maximum considered distance,
    ``t_h`` (s) the look-ahead time of the velocity term (the paper's ``Delta t`` in eq. 6).

    Condition (paper eq. 8): ``h_next_ij(a) - h_ij >= -alpha * h_ij - eps`` with ``0 < alpha <= 1``
    and the control period ``dt`` (s) used by the world model.

    QP (``cbfqp.qp``): objective ``||W (a - a_nom)||^2 + rho * eps + mu * eps^2`` with
    ``W = diag(action_weights)`` (see "Tuned defaults" below), ``rho = slack_weight`` (linear
    exact penalty: the slack is zero whenever the linearised conditions are feasible and every
    multiplier is below ``rho``) and
    ``mu = slack_quadratic`` (small, keeps ``P`` positive definite and well conditioned; a stiff
    quadratic slack weight makes OSQP miss the exact solution). Measured on 263 random filter QPs
    (40 seeds x 8 robots, quasi-static model, against daqp at ``rho = 1e7``): the penalty was
    inexact (a positive slack although ``eps = 0`` was feasible) in 18 / 11 / 0 / 0 problems at
    ``rho = 10 / 100 / 1e3 / 1e4``, while OSQP (polished) found 263 / 263 / 240 / 227; ``1e3``
    is the smallest exact weight. ``mu = 1`` gives ``P = 2 diag(w_v^2, w_w^2, 1)``;
    ``mu = 0.1`` changed nothing but OSQP's hit rate (237 / 263 at ``rho = 1e3``). ``eps`` is
    bounded by
    ``[0, slack_max]`` (a finite cap keeps every backend's bound handling simple; any needed
    slack is below ``r_max + r_min + v_max * t_h`` plus linearisation error, far below the cap).

    Solvers: ``solver`` is tried first, then each name in ``fallback_solvers``; when every one
    fails the filter returns the documented stop action ``(clip(0, v_min, v_max), clip(w_nom))``
    with status ``"fallback"``: under the quasi-static model ``v = 0`` keeps every obstacle at its
    current distance (turning in place moves nothing for a round robot), see ``SafetyFilter``.
    daqp first because it is exact (dual active set) and fastest on these tiny QPs; then PIQP
    (proximal interior point, another algorithm family, 0 failures on 1,500 recorded QPs) and
    Clarabel (interior point, agrees to ~1e-7). OSQP is not in the chain: on the same QPs it was
    slower than both and found no solution on 1.2% of them (``python -m cbfqp.bench solvers``).

    ``prune`` drops rows that hold for every action in the box (exact, the solution does not
    change). ``relinearize_rounds`` (0-3) is the most extra rounds of adaptive re-linearisation:
    a robot whose solution still violates the nonlinear condition is re-linearised there and
    re-solved inside a trust region, keeping its round of lowest violation (``cbfqp.filter``
    module doc). The default 2 removed the obstacle collisions that 0 left on dense_4 (tuning
    seeds 100..119: 95% / 0% against 92.5% / 2.5% success / collisions) for 1.3-2.3x the filter
    time; the paper's formulation has no such rounds. ``feasibility_tol`` (m): a slack above it
    gives status ``"relaxed"``; a nominal action is kept unchanged only if every nonlinear
    condition holds with margin ``>= 0``.

    Tuned defaults (go-to-goal + filter, tuning seeds 100..119, never the evaluation seeds 0..19;
    success / collision rate per scenario sparse_4, dense_4, empty_8):

    ===============================================  ===========  ===========  ===========
    setting                                          sparse_4     dense_4      empty_8
    ===============================================  ===========  ===========  ===========
    SPEC start: r_min 0.3, weights (1, 1)            39% / 0%     13% / 1.3%   96% / 0%
    r_min 0.3, weights (1, 0.1)                      96% / 0%     83% / 0%     99% / 1.3%
    r_min 0.35, weights (1, 0.1) (default)           95% / 0%     85% / 0%     100% / 0%
    r_min 0.4, weights (1, 0.1)                      91% / 0%     68% / 0%     100% / 0%
    ===============================================  ===========  ===========  ===========

    With equal weights the cheapest repair is braking, so a robot facing an obstacle stops and
    waits for the time limit; a low weight on ``w`` makes turning cheap, so it steers around.
    ``t_h`` 0.1 / 0.5 and ``alpha`` 0.2 / 0.5 were no better at weights (1, 0.1). The figures
    come from ``models.evaluation.evaluate`` with ``SafetyFilterWrapper``.

    Reward feedback (paper IV-B): ``r_c = -L_sigma(a_nom)``, the negated initial value of the
    augmented Lagrangian (eq. 9) with multipliers ``alm_lambda0``, penalty ``alm_sigma0`` and the
    dynamics normalisation ``alm_gamma``.
    """

    r_min: float = 0.35
    r_max: float = 2.0
    t_h: float = 0.3
    alpha: float = 0.3
    dt: float = 0.1
    bounds: ActionBounds = field(default_factory=ActionBounds)
    grid: GridSpec = field(default_factory=GridSpec)
    occupancy_threshold: float = 0.5
    action_weights: tuple[float, float] = (1.0, 0.1)
    slack_weight: float = 1.0e3
    slack_quadratic: float = 1.0
    slack_max: float = 1.0e3
    solver: str = "daqp"
    fallback_solvers: tuple[str, ...] = ("piqp", "clarabel")
    prune: bool = True
    relinearize_rounds: int = 2
    feasibility_tol: float = 1.0e-6
    alm_lambda0: float = 1.0
    alm_sigma0: float = 1.0
    alm_gamma: float = 1.0

    def __post_init__(self) -> None:
        checks = [
            (self.r_min >= 0, f"r_min must be >= 0 m, got {self.r_min}"),
            (self.r_max > 0, f"r_max must be > 0 m, got {self.r_max}"),
            (self.t_h >= 0, f"t_h must be >= 0 s, got {self.t_h}"),
            (0 < self.alpha <= 1, f"alpha must be in (0, 1], got {self.alpha}"),
            (self.dt > 0, f"dt must be > 0 s, got {self.dt}"),
            (0 <= self.occupancy_threshold < 1, "occupancy_threshold must be in [0, 1)"),
            (
                len(self.action_weights) == 2 and min(self.action_weights) > 0,
                f"action_weights must be two positive numbers, got {self.action_weights}",
            ),
            (self.slack_weight > 0, f"slack_weight must be > 0, got {self.slack_weight}"),
            (self.slack_quadratic > 0, f"slack_quadratic must be > 0, got {self.slack_quadratic}"),
            (self.slack_max > 0, f"slack_max must be > 0, got {self.slack_max}"),
            (
                0 <= self.relinearize_rounds <= 3,
                f"relinearize_rounds must be in 0..3, got {self.relinearize_rounds}",
            ),
            (self.feasibility_tol >= 0, "feasibility_tol must be >= 0"),
            (
                self.alm_lambda0 >= 0 and self.alm_sigma0 > 0,
                "need alm_lambda0 >= 0, alm_sigma0 > 0",
            ),
            (isinstance(self.solver, str) and self.solver != "", "solver must be a solver name"),
        ]
        for ok, message in checks:
            if not ok:
                raise ValueError(f"FilterConfig: {message}")
        object.__setattr__(self, "fallback_solvers", tuple(self.fallback_solvers))
        object.__setattr__(self, "action_weights", tuple(float(x) for x in self.action_weights))

    @property
    def solver_chain(self) -> tuple[str, ...]:
        """``solver`` followed by the fallbacks, without duplicates."""
        return tuple(dict.fromkeys((self.solver, *self.fallback_solvers)))
