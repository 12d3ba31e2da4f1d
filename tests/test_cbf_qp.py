"""QP assembly: rows are the linearised condition, exact pruning keeps the solution."""

from __future__ import annotations

import numpy as np
import pytest
import qpsolvers
import scipy.sparse as sp

from cbfqp import CostmapBarrier, FilterConfig, QuasiStaticModel
from cbfqp.barrier import required_next
from cbfqp.qp import build_qp

CFG = FilterConfig()
BAR = CostmapBarrier(CFG)
MODEL = QuasiStaticModel()


def problem_for(seed: int, n: int = 4):
    rng = np.random.default_rng(seed)
    costmap = (rng.random((n, 4, 64, 64)) < rng.uniform(0.01, 0.08)).astype(np.float32)
    velocity = np.column_stack([rng.uniform(0, 1, n), rng.uniform(-1.5, 1.5, n)])
    nominal = np.column_stack([rng.uniform(0, 1, n), rng.uniform(-1.5, 1.5, n)])
    pred = MODEL.predict(MODEL.prepare(costmap, velocity, BAR), nominal)
    return pred, nominal


def solve(qp, solver: str) -> np.ndarray:
    dense = solver == "daqp"
    P = qp.P.toarray() if dense else qp.P
    G = (qp.G.toarray() if dense else qp.G) if qp.num_rows else None
    x = qpsolvers.solve_qp(
        P, qp.q, G, qp.h if qp.num_rows else None, lb=qp.lb, ub=qp.ub, solver=solver
    )
    assert x is not None
    return x


def test_structure_and_objective() -> None:
    pred, nominal = problem_for(0)
    qp = build_qp(pred, 0, nominal[0], CFG, prune=False)
    assert isinstance(qp.G, sp.csc_matrix) and qp.G.shape == (qp.num_rows, 3)
    assert qp.G.nnz == 3 * qp.num_rows
    np.testing.assert_array_equal(qp.G.toarray()[:, 2], -1.0)
    assert np.all(np.linalg.eigvalsh(qp.P.toarray()) > 0)
    np.testing.assert_array_equal(qp.cells, np.flatnonzero(pred.considered[0]))
    np.testing.assert_array_equal(qp.lb, [0.0, -1.5, 0.0])
    # 1/2 x'Px + q'x + ||W a_nom||^2 = ||W (a - a_nom)||^2 + rho eps + mu eps^2
    x = np.array([0.3, -0.4, 0.2])
    weights = np.asarray(CFG.objective.action_weights)
    expected = np.sum((weights * (x[:2] - nominal[0])) ** 2) + 1e3 * 0.2 + 1.0 * 0.04
    assert qp.objective(x) + np.sum((weights * nominal[0]) ** 2) == pytest.approx(expected)


def test_rows_are_the_linearised_condition() -> None:
    pred, nominal = problem_for(1)
    a_lin = np.array([0.4, 0.3])
    qp = build_qp(pred, 1, nominal[1], CFG, a_lin=a_lin, prune=False)
    a, eps = np.array([0.9, -0.2]), 0.05
    cells = qp.cells
    hn = pred.h_next[1].ravel()[cells]
    jac = pred.jacobian[1].reshape(-1, 2)[cells]
    h = pred.h[1].ravel()[cells]
    lhs = hn + jac @ (a - a_lin) - required_next(h, CFG) + eps  # >= 0  <=>  row holds
    np.testing.assert_allclose(qp.h - qp.G @ np.array([*a, eps]), lhs, atol=1e-12)


def test_pruned_rows_hold_on_every_box_corner() -> None:
    """Exactly the rows that hold at every corner of the box (so everywhere in it, with
    ``eps = 0``) are pruned."""
    pred, nominal = problem_for(2)
    full = build_qp(pred, 0, nominal[0], CFG, prune=False)
    pruned = build_qp(pred, 0, nominal[0], CFG, prune=True)
    g, b = full.G.toarray()[:, :2], full.h
    drop = ~np.isin(full.cells, pruned.cells)
    assert 0 < drop.sum() < len(b)
    corners = np.array([[v, w] for v in (0.0, 1.0) for w in (-1.5, 1.5)])
    assert np.all((corners @ g[drop].T) <= b[drop] + 1e-12)
    assert np.all(np.any(corners @ g[~drop].T > b[~drop], axis=0))


@pytest.mark.parametrize("seed", range(12))
@pytest.mark.parametrize("solver", ["daqp", "clarabel"])
def test_pruning_keeps_the_solution(seed: int, solver: str) -> None:
    pred, nominal = problem_for(seed)
    for robot in range(4):
        full = build_qp(pred, robot, nominal[robot], CFG, prune=False)
        pruned = build_qp(pred, robot, nominal[robot], CFG, prune=True)
        assert pruned.num_rows <= full.num_rows
        assert set(pruned.cells) <= set(full.cells)
        x_full, x_pruned = solve(full, solver), solve(pruned, solver)
        tol = 1e-9 if solver == "daqp" else 5e-5  # clarabel: interior-point accuracy
        np.testing.assert_allclose(x_pruned, x_full, atol=tol)


def test_missing_jacobian_is_rejected() -> None:
    pred, nominal = problem_for(3)
    from dataclasses import replace

    with pytest.raises(ValueError, match="jacobian"):
        build_qp(replace(pred, jacobian=None), 0, nominal[0], CFG)
