"""Quasi-static world model: unicycle arc, prediction, analytic Jacobian vs finite differences."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cbfqp import (
    BarrierPrediction,
    CostmapBarrier,
    FilterConfig,
    QuasiStaticModel,
    WorldModel,
    kernels,
)
from cbfqp.barrier import required_next
from cbfqp.config import Barrier, Condition
from cbfqp.safety_filter import SafetyFilter
from cbfqp.world_model import (
    _TAYLOR_PHI,
    AnalyticJacobianModel,
    CellWorldModel,
    FinitePredictionsModel,
    _arc_scalar,
    floor_cells,
    unicycle_arc,
)

BAR = CostmapBarrier()
MODEL = QuasiStaticModel()


def random_batch(seed: int, n: int = 3, density: float = 0.03) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    costmap = (rng.random((n, 4, 64, 64)) < density).astype(np.float32)
    velocity = np.column_stack([rng.uniform(0, 1, n), rng.uniform(-1.5, 1.5, n)])
    return costmap, velocity


def test_protocol_and_shapes() -> None:
    assert isinstance(MODEL, WorldModel)
    costmap, velocity = random_batch(0)
    pred = MODEL.predict(MODEL.prepare(costmap, velocity, BAR), np.array([[0.5, 0.2]] * 3))
    assert isinstance(pred, BarrierPrediction)
    assert pred.h.shape == pred.h_next.shape == pred.considered.shape == (3, 64, 64)
    assert pred.jacobian is not None and pred.jacobian.shape == (3, 64, 64, 2)
    np.testing.assert_allclose(pred.h, BAR.values(costmap[:, -1], velocity))
    assert not np.any(pred.considered & (costmap[:, -1] == 0))
    assert np.all(pred.h_next[costmap[:, -1] == 0] == 2.0)


@pytest.mark.parametrize("w", [0.0, 1e-7, -3e-5, 2e-4, 0.05, -0.09, 0.11, 1.0, -1.5])
def test_arc_matches_closed_form_and_its_derivatives(w: float) -> None:
    dt, v = 0.1, 0.7
    px, py, phi, px_v, py_v, px_w, py_w = (float(a) for a in unicycle_arc(v, w, dt))
    if abs(w) > 1e-3:
        assert px == pytest.approx(v * np.sin(w * dt) / w, abs=1e-15)
        assert py == pytest.approx(v * (1 - np.cos(w * dt)) / w, abs=1e-15)
    else:
        assert px == pytest.approx(v * dt, rel=1e-6) and abs(py) < 1e-6
    assert phi == pytest.approx(w * dt)
    e = 1e-6
    for dv, dw, ex, ey in [(e, 0, px_v, py_v), (0, e, px_w, py_w)]:
        plus = unicycle_arc(v + dv, w + dw, dt)
        minus = unicycle_arc(v - dv, w - dw, dt)
        assert (plus[0] - minus[0]) / (2 * e) == pytest.approx(ex, abs=1e-8)
        assert (plus[1] - minus[1]) / (2 * e) == pytest.approx(ey, abs=1e-8)


def test_arc_is_continuous_across_the_taylor_switch() -> None:
    w = np.array([0.1 - 1e-12, 0.1 + 1e-12])  # phi straddles the switch at 1e-2
    out = unicycle_arc(np.ones(2), w, 0.1)
    for a in out:
        assert abs(a[1] - a[0]) < 1e-12  # the true change over 2e-12 rad/s is below 3e-13


@pytest.mark.parametrize("seed", range(4))
def test_jacobian_matches_central_differences(seed: int) -> None:
    costmap, velocity = random_batch(seed, n=4, density=0.05)
    prepared = MODEL.prepare(costmap, velocity, BAR)
    rng = np.random.default_rng(100 + seed)
    actions = [
        np.column_stack([rng.uniform(0, 1, 4), rng.uniform(-1.5, 1.5, 4)]),
        np.column_stack([rng.uniform(0, 1, 4), np.zeros(4)]),
        np.column_stack([rng.uniform(0, 1, 4), np.array([1e-9, -1e-7, 5e-5, -2e-4])]),
    ]
    e = 1e-6
    for a in actions:
        f, jac = MODEL.barrier_next(prepared, a)
        for k in range(2):
            step = np.zeros(2)
            step[k] = e
            fd = (
                MODEL.barrier_next(prepared, a + step, jacobian=False)[0]
                - MODEL.barrier_next(prepared, a - step, jacobian=False)[0]
            ) / (2 * e)
            np.testing.assert_allclose(jac[:, k], fd, atol=1e-7)
        dense = MODEL.predict(prepared, a)
        flat = dense.jacobian.reshape(4, -1, 2)[prepared.robot, prepared.cell]
        np.testing.assert_array_equal(flat, jac)
        np.testing.assert_allclose(
            dense.h_next.reshape(4, -1)[prepared.robot, prepared.cell], np.minimum(f, 2.0)
        )


def test_prediction_is_geometric_motion() -> None:
    costmap = np.zeros((1, 4, 64, 64), np.float32)
    costmap[0, -1, 21, 31] = 1  # centre (1.05, 0.05)
    prepared = MODEL.prepare(costmap, np.zeros((1, 2)), BAR)
    pred = MODEL.predict(prepared, np.array([[1.0, 0.0]]))
    x, y = 1.05 - 0.1, 0.05
    r = np.hypot(x, y)
    assert pred.h_next[0, 21, 31] == pytest.approx(r - 0.3 * x / r - BAR.config.barrier.r_min)
    assert pred.h_next[0, 21, 31] < pred.h[0, 21, 31]  # moving towards lowers h


def test_degenerate_cell_has_no_nan() -> None:
    # the robot lands exactly on an obstacle point: d' = 0
    costmap = np.zeros((1, 1, 64, 64), np.float32)
    costmap[0, 0, 31, 31] = 1  # centre (0.05, 0.05)
    prepared = MODEL.prepare(costmap, np.zeros((1, 2)), CostmapBarrier(FilterConfig()))
    prepared = dataclasses.replace(prepared, y=np.zeros(1), x=np.full(1, 0.05))
    model = QuasiStaticModel(dt=0.1)
    f, jac = model.barrier_next(prepared, np.array([[0.5, 0.0]]))
    assert np.all(np.isfinite(f)) and np.all(np.isfinite(jac))
    assert f[0] == pytest.approx(-FilterConfig().barrier.r_min, abs=1e-6)


def test_considered_is_an_exact_superset_of_violable_cells() -> None:
    costmap, velocity = random_batch(7, n=2, density=0.08)
    prepared = MODEL.prepare(costmap, velocity, BAR)
    occupied = costmap[:, -1] > 0.5
    grid = np.stack(np.meshgrid(np.linspace(0, 1, 11), np.linspace(-1.5, 1.5, 13)), -1)
    for a in grid.reshape(-1, 2):
        pred = MODEL.predict(prepared, np.tile(a, (2, 1)), jacobian=False)
        fails = pred.h_next - required_next(pred.h, BAR.config) < 0
        fails &= BAR.r > BAR.config.barrier.robot_radius  # cells inside the robot are left out
        assert not np.any(fails & ~pred.considered)
        assert not np.any(fails & ~occupied)


def test_stopping_moves_no_obstacle_closer() -> None:
    costmap, velocity = random_batch(3, n=3, density=0.05)
    prepared = MODEL.prepare(costmap, velocity, BAR)
    occupied = costmap[:, -1] > 0.5
    for w in (-1.5, 0.0, 0.7):
        a = np.tile([0.0, w], (3, 1))
        f, _ = MODEL.barrier_next(prepared, a)
        r = BAR.r.reshape(-1)[prepared.cell]
        np.testing.assert_allclose(
            f, r - BAR.config.barrier.r_min, atol=1e-12
        )  # |d'| = |d|, no v term
        pred = MODEL.predict(prepared, a, jacobian=False)
        ahead = (BAR.x[None] * velocity[:, 0, None, None] >= 0) & occupied
        assert np.all(pred.h_next[ahead] >= pred.h[ahead] - 1e-12)
    # from rest with every h >= 0, stopping satisfies every condition
    rest = np.zeros((3, 2))
    prep0 = MODEL.prepare(costmap, rest, BAR)
    pred0 = MODEL.predict(prep0, np.tile([0.0, 1.0], (3, 1)), jacobian=False)
    safe_now = pred0.h >= 0
    assert np.all((pred0.h_next - 0.7 * pred0.h)[safe_now] >= -1e-12)


def test_compiled_robot_constants_match_the_numpy_arc() -> None:
    rng = np.random.default_rng(5)
    action = np.column_stack([rng.uniform(0, 1, 40), rng.uniform(-1.5, 1.5, 40)])
    action[:5, 1] = [0.0, 1e-9, -1e-3, 0.099, 0.101]  # both sides of the Taylor switch
    px, py, phi, px_v, py_v, px_w, py_w = unicycle_arc(action[:, 0], action[:, 1], 0.1)
    cs, sn = np.cos(phi), np.sin(phi)
    expected = np.column_stack([
        cs, sn, cs * px + sn * py, cs * py - sn * px, action[:, 0] * 0.3,
        -(cs * px_v + sn * py_v), sn * px_v - cs * py_v,
        cs * px_w + sn * py_w, cs * py_w - sn * px_w,
    ])  # fmt: skip
    np.testing.assert_allclose(
        kernels.robot_constants(action, 0.1, 0.3, _TAYLOR_PHI), expected, rtol=0, atol=1e-15
    )
    one_by_one = np.vstack(
        [kernels.robot_constants(a[None], 0.1, 0.3, _TAYLOR_PHI) for a in action]
    )
    np.testing.assert_array_equal(
        one_by_one, kernels.robot_constants(action, 0.1, 0.3, _TAYLOR_PHI)
    )
    arc = np.array(unicycle_arc(action[:, 0], action[:, 1], 0.1)).T
    np.testing.assert_allclose([_arc_scalar(v, w, 0.1) for v, w in action], arc, atol=1e-16)


def test_cell_prediction_matches_the_dense_one() -> None:
    from cbfqp.world_model import cells_from_dense

    costmap, velocity = random_batch(9, n=5, density=0.04)
    costmap[2] = 0  # a robot with no obstacle at all
    action = np.column_stack([np.linspace(0, 1, 5), np.linspace(-1.5, 1.5, 5)])
    no_floor = CostmapBarrier(FilterConfig(condition=Condition(distance_floor="off")))
    prepared = MODEL.prepare(costmap, velocity, no_floor)
    cells = MODEL.predict_cells(prepared, action)
    dense = cells_from_dense(MODEL.predict(prepared, action))
    for name in ("robot", "cell", "h", "h_next", "jacobian"):
        np.testing.assert_array_equal(getattr(cells, name), getattr(dense, name))
    assert not np.any(cells.robot == 2)
    # with the distance floor: per robot its barrier rows, then its floor rows, the dense
    # prediction of the t_h = 0 barrier on the floor cells (costmap frames differ, so every
    # occupied cell counts as moving)
    with_floor = MODEL.predict_cells(MODEL.prepare(costmap, velocity, BAR), action)
    floor = floor_cells(costmap, BAR, MODEL.dt)
    assert floor is not None and floor.robot.size > 0
    barrier_rows = rows_of_barrier(cells.robot, floor.robot)
    np.testing.assert_array_equal(with_floor.robot, np.sort(np.r_[cells.robot, floor.robot]))
    for name in ("robot", "cell", "h", "h_next", "jacobian"):
        got = getattr(with_floor, name)[barrier_rows]
        np.testing.assert_array_equal(got, getattr(cells, name))
    np.testing.assert_array_equal(with_floor.cell[~barrier_rows], floor.cell)
    bar0 = CostmapBarrier(
        FilterConfig(barrier=Barrier(t_h=0.0), condition=Condition(distance_floor="off"))
    )
    dense0 = MODEL.predict(MODEL.prepare(costmap, velocity, bar0), action)
    flat = floor.robot * 64 * 64 + floor.cell
    rest = ~barrier_rows
    np.testing.assert_allclose(with_floor.h[rest], dense0.h.ravel()[flat], atol=1e-12)
    np.testing.assert_allclose(with_floor.h_next[rest], dense0.h_next.ravel()[flat], atol=1e-12)
    np.testing.assert_allclose(
        with_floor.jacobian[rest], dense0.jacobian.reshape(-1, 2)[flat], atol=1e-12
    )


def rows_of_barrier(barrier_robot: np.ndarray, floor_robot: np.ndarray) -> np.ndarray:
    """Bool mask of the barrier rows in the documented row order: per robot (both inputs
    sorted), its barrier rows, then its floor rows."""
    robot = np.r_[barrier_robot, floor_robot]
    kind = np.r_[np.zeros(barrier_robot.size), np.ones(floor_robot.size)]
    return kind[np.argsort(robot, kind="stable")] == 0


def test_only_the_model_itself_promises_finite_predictions() -> None:
    """The filter skips its non-finite checks for ``finite_predictions``; a subclass may predict
    NaN, so it must opt in itself."""

    class Subclass(QuasiStaticModel):
        pass

    class Declared(QuasiStaticModel):
        finite_predictions = True

    assert QuasiStaticModel.finite_predictions is True
    assert Subclass.finite_predictions is False and Declared.finite_predictions is True


class _Dense:
    """The quasi-static model through the bare protocol; records each ``predict``'s
    ``jacobian`` argument. ``analytic_jacobian`` set per instance when given."""

    def __init__(self, analytic: bool | None = None) -> None:
        self.inner, self.asked = QuasiStaticModel(), []
        if analytic is not None:
            self.analytic_jacobian = analytic

    def prepare(self, costmap: np.ndarray, velocity: np.ndarray, barrier: CostmapBarrier) -> object:
        return self.inner.prepare(costmap, velocity, barrier)

    def predict(self, prepared: object, action: np.ndarray, *, jacobian: bool = True) -> object:
        self.asked.append(jacobian)
        return self.inner.predict(prepared, action, jacobian=jacobian)


def test_capabilities_are_declared_by_protocols() -> None:
    assert isinstance(MODEL, CellWorldModel)
    assert isinstance(MODEL, AnalyticJacobianModel) and MODEL.analytic_jacobian
    assert isinstance(MODEL, FinitePredictionsModel) and MODEL.finite_predictions
    bare = _Dense()
    assert isinstance(bare, WorldModel) and not isinstance(bare, CellWorldModel)
    assert not isinstance(bare, AnalyticJacobianModel | FinitePredictionsModel)


@pytest.mark.parametrize("analytic", [None, False, True])
def test_the_filter_asks_for_the_jacobian_first_only_when_declared_cheap(
    analytic: bool | None,
) -> None:
    costmap = np.zeros((1, 4, 64, 64), np.float32)
    costmap[:, -1, 27, 24:40] = 1.0  # a wall 0.45 m ahead: the nominal action needs a QP
    model = _Dense(analytic)
    SafetyFilter(world_model=model)({"costmap": costmap, "velocity": np.zeros((1, 2))}, [[1, 0]])
    assert model.asked[0] is bool(analytic)
    assert True in model.asked  # the QP's linearisation
