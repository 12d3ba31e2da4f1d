"""The augmented-Lagrangian solver (paper eqs. 9-11) and the CBF reward r_c (paper IV-B)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
import scipy.sparse as sp

import cbfqp
import cbfqp.solvers as solvers
from cbfqp.alm import ALMSettings, nonlinear_violation, solve_alm
from cbfqp.barrier import CostmapBarrier, required_next
from cbfqp.config import FilterConfig, Objective
from cbfqp.qp import CBFQP
from cbfqp.reward import cbf_reward, cbf_reward_and_worst, cbf_reward_cells
from cbfqp.world_model import BarrierPrediction, QuasiStaticModel

CONFIG = FilterConfig()


@dataclass(frozen=True)
class _Prepared:
    h: np.ndarray  # [N, 1, P]
    offset: np.ndarray  # [N, 1, P]
    grad: np.ndarray  # [N, 1, P, 2]
    curvature: float


class ToyModel:
    """Analytic model ``h_next = h + offset + grad . a + curvature * w^2 / 2`` on P cells."""

    def __init__(self, h, offset, grad, curvature: float = 0.0) -> None:
        self.p = _Prepared(np.asarray(h)[:, None], np.asarray(offset)[:, None],
                           np.asarray(grad)[:, None], curvature)  # fmt: skip

    def prepare(self, costmap: object, velocity: object, barrier: object) -> _Prepared:
        return self.p

    def predict(self, prepared: _Prepared, action: np.ndarray, *, jacobian: bool = True):
        a = np.asarray(action, dtype=float).reshape(-1, 2)[:, None, None, :]
        k = prepared.curvature
        h_next = (
            prepared.h + prepared.offset + (prepared.grad * a).sum(-1) + 0.5 * k * a[..., 1] ** 2
        )
        jac = None
        if jacobian:
            jac = prepared.grad + np.stack([np.zeros_like(a[..., 1]), k * a[..., 1]], -1)
            jac = np.broadcast_to(jac, prepared.grad.shape).copy()
        considered = np.ones(prepared.h.shape, dtype=bool)
        return BarrierPrediction(prepared.h, h_next, jac, considered)


def _toy(rng: np.random.Generator, n: int, p: int, curvature: float = 0.0) -> ToyModel:
    h = rng.uniform(0.05, 1.0, (n, p))
    grad = rng.normal(size=(n, p, 2)) * np.array([0.4, 0.1])
    grad[..., 0] = -np.abs(grad[..., 0])  # moving forward closes in: v = 0 is always safe
    offset = (
        -CONFIG.condition.alpha * h * rng.uniform(0.0, 0.9, (n, p))
    )  # a = 0 satisfies every cell
    return ToyModel(h, offset, grad, curvature)


def _qp_of_linear_toy(model: ToyModel, robot: int, nominal: np.ndarray) -> CBFQP:
    """The exact QP of a linear toy model (its linearisation is the model itself)."""
    p = model.p
    g = -p.grad[robot, 0]
    b = p.offset[robot, 0] + CONFIG.condition.alpha * p.h[robot, 0]
    m = b.shape[0]
    G = sp.csc_matrix(np.hstack([g, -np.ones((m, 1))]))
    w2 = np.square(CONFIG.objective.action_weights)
    P = sp.csc_matrix(np.diag([2.0 * w2[0], 2.0 * w2[1], 2.0 * CONFIG.objective.slack_quadratic]))
    q = np.array([-2 * w2[0] * nominal[0], -2 * w2[1] * nominal[1], CONFIG.objective.slack_weight])
    lb = np.array([*CONFIG.bounds.low, 0.0])
    ub = np.array([*CONFIG.bounds.high, CONFIG.objective.slack_max])
    return CBFQP(P, q, G, b, lb, ub, np.arange(m), nominal)


def test_alm_satisfies_nonlinear_condition_on_toy_model() -> None:
    rng = np.random.default_rng(0)
    model = _toy(rng, n=30, p=12, curvature=-0.3)
    nominal = rng.uniform(CONFIG.bounds.low, CONFIG.bounds.high, (30, 2))
    before = nonlinear_violation(model.predict(model.p, nominal), CONFIG)
    assert np.mean(before > 0) > 0.5
    # at action_weights (1, 0.1) this toy needs up to ~60 outer iterations (20 at (1, 1))
    settings = ALMSettings.from_config(CONFIG, tol=1e-5, outer_steps=80)
    result = solve_alm(model, model.p, nominal, settings)
    assert np.all(result.violation <= 1e-5) and np.all(result.converged)
    after = nonlinear_violation(model.predict(model.p, result.action), CONFIG)
    np.testing.assert_allclose(after, result.violation)
    assert np.all(result.action >= CONFIG.bounds.low) and np.all(
        result.action <= CONFIG.bounds.high
    )
    np.testing.assert_array_equal(result.iterations[before <= 1e-5], 0)
    np.testing.assert_array_equal(result.action[before <= 1e-5], nominal[before <= 1e-5])


def test_alm_matches_qp_on_linear_model() -> None:
    rng = np.random.default_rng(1)
    model = _toy(rng, n=20, p=8)
    nominal = rng.uniform(CONFIG.bounds.low, CONFIG.bounds.high, (20, 2))
    result = solve_alm(model, model.p, nominal, ALMSettings.from_config(CONFIG, tol=1e-8,
                                                                       outer_steps=40))  # fmt: skip
    for k in range(20):
        exact = solvers.solve(_qp_of_linear_toy(model, k, nominal[k]), "daqp")
        assert exact.found and exact.x[2] <= 1e-9
        np.testing.assert_allclose(result.action[k], exact.x[:2], atol=1e-4)


def test_fixed_number_of_refinement_steps() -> None:
    rng = np.random.default_rng(2)
    model = _toy(rng, n=6, p=5)
    nominal = np.tile([1.0, 0.0], (6, 1))
    result = solve_alm(model, model.p, nominal, ALMSettings(outer_steps=3, tol=None))
    np.testing.assert_array_equal(result.iterations, 3)
    assert not result.converged.any()


def test_zero_steps_returns_nominal() -> None:
    rng = np.random.default_rng(3)
    model = _toy(rng, n=4, p=5)
    nominal = np.array([[1.2, 0.0], [0.5, 2.0], [0.3, -0.3], [1.0, 1.0]])  # two outside the box
    result = solve_alm(model, model.p, nominal, ALMSettings(outer_steps=0))
    np.testing.assert_array_equal(result.action, nominal)
    np.testing.assert_array_equal(result.iterations, 0)


def test_cbf_reward_sign() -> None:
    rng = np.random.default_rng(4)
    model = _toy(rng, n=1, p=6)
    safe = np.array([[0.0, 0.0]])
    assert cbf_reward(model.predict(model.p, safe), safe, CONFIG)[0] == 0.0
    rewards = []
    for v in (0.4, 0.7, 1.0):  # faster towards the obstacles: more violation, lower reward
        a = np.array([[v, 0.0]])
        pred = model.predict(model.p, a)
        if nonlinear_violation(pred, CONFIG)[0] > 0:
            rewards.append(cbf_reward(pred, a, CONFIG)[0])
    assert rewards and all(r < 0 for r in rewards)
    assert all(np.diff(rewards) < 0)
    outside = np.array([[1.5, 0.0]])  # out of the box and unsafe: penalised further
    pred = model.predict(model.p, np.clip(outside, CONFIG.bounds.low, CONFIG.bounds.high))
    assert cbf_reward(pred, outside, CONFIG)[0] < rewards[-1]


def _costmap_batch(rng: np.random.Generator, n: int) -> np.ndarray:
    height, width = CONFIG.barrier.grid.shape
    costmap = np.zeros((n, 4, height, width), dtype=np.float32)
    for k in range(n):
        for _ in range(rng.integers(2, 10)):
            centre, radius = rng.uniform(-1.5, 1.5, 2), rng.uniform(0.1, 0.5)
            angles = np.linspace(0, 2 * np.pi, 120)
            x, y = centre[0] + radius * np.cos(angles), centre[1] + radius * np.sin(angles)
            i = np.floor(height / 2 - x / 0.1).astype(int)
            j = np.floor(width / 2 - y / 0.1).astype(int)
            ok = (i >= 0) & (i < height) & (j >= 0) & (j < width) & (np.hypot(x, y) > 0.35)
            costmap[k, -1, i[ok], j[ok]] = 1.0
    return costmap


def test_alm_on_quasi_static_model_and_reward_matches_filter() -> None:
    rng = np.random.default_rng(5)
    n = 40
    model = QuasiStaticModel(CONFIG.condition.dt)
    velocity = rng.uniform(CONFIG.bounds.low, CONFIG.bounds.high, (n, 2))
    nominal = rng.uniform(CONFIG.bounds.low, CONFIG.bounds.high, (n, 2))
    prepared = model.prepare(_costmap_batch(rng, n), velocity, CostmapBarrier(CONFIG))
    pred = model.predict(prepared, nominal)
    before = nonlinear_violation(pred, CONFIG)
    assert np.mean(before > 0) > 0.3
    result = solve_alm(model, prepared, nominal, ALMSettings.from_config(CONFIG, tol=1e-4))
    assert np.mean(result.converged) >= 0.95
    assert np.all(result.violation <= np.maximum(before, 1e-4))
    rc = cbf_reward(pred, nominal, CONFIG)
    assert np.all(rc[before == 0] == 0) and np.all(rc[before > 0] < 0)


def test_reward_is_minus_the_solvers_lagrangian_at_the_nominal_action() -> None:
    # two code paths: cbf_reward_cells (the filter's r_c) and solve_alm's L with zero steps
    rng = np.random.default_rng(6)
    n = 12
    model = QuasiStaticModel(CONFIG.condition.dt)
    velocity = rng.uniform(CONFIG.bounds.low, CONFIG.bounds.high, (n, 2))
    nominal = rng.uniform(CONFIG.bounds.low, CONFIG.bounds.high, (n, 2))
    prepared = model.prepare(_costmap_batch(rng, n), velocity, CostmapBarrier(CONFIG))
    rc = cbf_reward(model.predict(prepared, nominal), nominal, CONFIG)
    assert np.mean(rc < 0) > 0.3
    start = solve_alm(model, prepared, nominal, ALMSettings(outer_steps=0))
    np.testing.assert_allclose(rc, -start.lagrangian, rtol=1e-12, atol=1e-12)


def test_reward_dynamics_terms_by_hand() -> None:
    # no considered cell: only D_up, D_low of the raw nominal action (lambda = sigma = gamma = 1)
    nominal = np.array([[1.3, -1.9], [-0.2, 0.0], [0.5, 0.5]])
    up = 0.3, 0.0, 0.0  # ||min(a_max - a, 0)||
    low = 0.4, 0.2, 0.0  # ||min(a - a_min, 0)||
    expected = [-(u + lo + 0.5 * (u * u + lo * lo)) for u, lo in zip(up, low, strict=True)]
    rc = cbf_reward_cells(np.zeros(0), np.zeros(0, dtype=int), nominal, CONFIG)
    np.testing.assert_allclose(rc, expected, rtol=1e-12)


def _wall(distance: float) -> np.ndarray:
    """A wall 1.6 m wide ``distance`` m ahead, in every frame (static: no distance-floor rows)."""
    costmap = np.zeros((4, 64, 64), dtype=np.float32)
    costmap[:, int(np.floor(32 - distance / 0.1)), 24:40] = 1.0
    return costmap


@pytest.mark.parametrize(
    ("distance", "nominal"), [(0.9, (1.0, 0.3)), (0.8, (1.0, 0.3)), (0.8, (1.0, -0.4))]
)
def test_default_alm_and_default_filter_solve_the_same_problem(distance, nominal) -> None:
    # same weights, box, alpha and condition: the nonlinear ALM optimum is the filter's action
    # (up to the tolerances); with weights (1, 1), the old ALM default, the optimum differs
    costmap, velocity = _wall(distance), np.array([nominal[0], 0.0], dtype=np.float32)
    result = cbfqp.filter({"costmap": costmap, "velocity": velocity}, np.array(nominal))
    assert result.status == "optimal"
    model = QuasiStaticModel()
    prepared = model.prepare(costmap[None], velocity[None], CostmapBarrier(FilterConfig()))
    alm = solve_alm(model, prepared, np.array([nominal]))
    assert alm.converged[0]
    np.testing.assert_allclose(alm.action[0], result.action, atol=2e-3)
    equal = ALMSettings(config=FilterConfig(objective=Objective(action_weights=(1.0, 1.0))))
    other = solve_alm(model, prepared, np.array([nominal]), equal)
    assert np.abs(other.action[0] - result.action).max() > 2e-2


def test_settings_validation() -> None:
    with pytest.raises(ValueError, match="rho"):
        ALMSettings(rho=1.0)
    with pytest.raises(ValueError):
        ALMSettings(outer_steps=-1)
    with pytest.raises(ValueError, match="FilterConfig"):
        ALMSettings(config=0.3)  # type: ignore[arg-type]


def test_cbf_reward_and_worst_is_the_reward_of_the_margins() -> None:
    rng = np.random.default_rng(3)
    config = FilterConfig()
    robot = np.sort(rng.integers(0, 4, 60))
    robot = robot[robot != 2]  # robot 2 has no cell
    h, h_next = rng.uniform(-0.2, 1.0, (2, robot.size))
    nominal = rng.uniform(-2.0, 2.0, (5, 2))  # some outside the box
    r_c, worst = cbf_reward_and_worst(robot, h, h_next, nominal, config)
    margin = h_next - required_next(h, config)
    np.testing.assert_array_equal(r_c, cbf_reward_cells(margin, robot, nominal, config))
    expected = [margin[robot == k].min() if (robot == k).any() else np.inf for k in range(5)]
    np.testing.assert_array_equal(worst, expected)
    assert (r_c <= 0).all() and np.isinf(worst[2])
