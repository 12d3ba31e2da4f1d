"""Solver tolerances, accepted exit flags and our own primal residual (``cbfqp.solvers``).

The symmetric walls: at DAQP's default ``primal_tol = 1e-6`` the slow cases returned
``|w| ~ 1.2e-3`` (one row of each mirror pair active, its twin violated by < 1e-6 m, so never
added); the exact answer is ``w = 0`` by symmetry.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest
import scipy.sparse as sp

import cbfqp.solvers as solvers
from cbfqp.barrier import CostmapBarrier
from cbfqp.config import FilterConfig
from cbfqp.qp import CBFQP, build_qp
from cbfqp.solvers import daqp_backend
from cbfqp.solvers.solution import make_solution, problem_arrays
from cbfqp.world_model import QuasiStaticModel

CONFIG = FilterConfig()


def _wall_qp(row: int, half: int, velocity: float, nominal: float) -> CBFQP:
    """QP of a wall of cells ``row`` (x = (31.5 - row) * 0.1 m), ``|y| < half * 0.1`` m,
    symmetric about the x axis, at speed ``velocity`` (m/s) and nominal ``(nominal, 0)``."""
    occupancy = np.zeros((1, 4, *CONFIG.barrier.grid.shape), dtype=np.float32)
    occupancy[0, -1, row, 32 - half : 32 + half] = 1.0
    assert np.array_equal(occupancy, occupancy[..., ::-1])  # mirror image about y = 0
    model = QuasiStaticModel(CONFIG.condition.dt)
    prepared = model.prepare(occupancy, np.array([[velocity, 0.0]]), CostmapBarrier(CONFIG))
    action = np.array([nominal, 0.0])
    return build_qp(model.predict(prepared, action[None]), 0, action, CONFIG)


WALLS = [(27, 12, 0.02, 0.1), (29, 6, 0.05, 0.05), (24, 10, 1.0, 1.0)]


@pytest.mark.parametrize(("row", "half", "velocity", "nominal"), WALLS)
def test_daqp_is_exact_on_a_symmetric_wall(
    row: int, half: int, velocity: float, nominal: float
) -> None:
    qp = _wall_qp(row, half, velocity, nominal)
    assert qp.num_rows >= 2
    sol, ref = solvers.solve(qp, "daqp"), solvers.solve(qp, "cvxpy")
    assert sol.found and sol.status == "optimal" and ref.found
    assert abs(sol.x[1]) <= 1e-9, sol.x
    assert np.max(np.abs(sol.x - ref.x)) <= 1e-9, (sol.x, ref.x)
    assert sol.primal_residual <= 1e-12 and sol.acceptable()


@pytest.mark.parametrize("name", solvers.available())
def test_every_backend_is_acceptable_and_agrees_on_the_slow_wall(name: str) -> None:
    qp = _wall_qp(*WALLS[0])
    sol, ref = solvers.solve(qp, name), solvers.solve(qp, "cvxpy")
    if name in ("osqp", "scs") and not sol.found:  # first order: may fail (test_cbf_solvers)
        return
    assert sol.acceptable(), (name, sol.status, sol.primal_residual)
    assert np.max(np.abs(sol.x[:2] - ref.x[:2])) <= 1e-6, (name, sol.x, ref.x)


def test_daqp_is_exact_on_mirror_rows_with_a_tiny_w_coefficient() -> None:
    """Rows ``0.1618 v +- 6.7e-5 w - eps <= 0.1356``; at primal_tol 1e-6 daqp gave w = -6.7e-3."""
    G = np.array([[0.161758, 6.73769e-05, -1.0], [0.161758, -6.73769e-05, -1.0]])
    wv, ww = CONFIG.objective.action_weights
    qp = CBFQP(
        P=sp.csc_matrix(np.diag([2 * wv**2, 2 * ww**2, 2 * CONFIG.objective.slack_quadratic])),
        q=np.array([-2 * wv**2, 0.0, CONFIG.objective.slack_weight]),
        G=G,
        h=np.array([0.13563, 0.13563]),
        lb=np.array([*CONFIG.bounds.low, 0.0]),
        ub=np.array([*CONFIG.bounds.high, CONFIG.objective.slack_max]),
        cells=np.arange(2),
        a_lin=np.array([1.0, 0.0]),
    )
    sol, ref = solvers.solve(qp, "daqp"), solvers.solve(qp, "cvxpy")
    assert abs(sol.x[1]) <= 1e-9 and np.max(np.abs(sol.x - ref.x)) <= 1e-9, (sol.x, ref.x)


def _fake_daqp(flag: int, x: list[float]) -> Any:
    def solve(*args: Any, **kwargs: Any) -> tuple[np.ndarray, float, int, dict[str, Any]]:
        return np.array(x), 0.0, flag, {"lam": np.zeros(len(args[3])), "iterations": 3}

    return solve


@pytest.mark.parametrize(
    ("flag", "found", "status"),
    [(1, True, "optimal"), (2, False, "soft_optimal"), (3, False, "exit_flag_3"),
     (4, False, "exit_flag_4"), (-2, False, "cycling"), (-4, False, "iteration_limit")],
)  # fmt: skip
def test_daqp_accepts_only_the_optimal_exit_flag(
    monkeypatch: pytest.MonkeyPatch, flag: int, found: bool, status: str
) -> None:
    qp = _wall_qp(*WALLS[0])
    monkeypatch.setattr(daqp_backend.daqp, "solve", _fake_daqp(flag, [0.05, 0.0, 0.0]))
    sol = solvers.solve(qp, "daqp")
    assert sol.found is found and sol.status == status
    assert (sol.x is not None) is found


def test_primal_residual_is_computed_from_x() -> None:
    qp = _wall_qp(*WALLS[0])
    arrays = problem_arrays(qp)
    exact = solvers.solve(qp, "daqp").x

    def residual_at(x: np.ndarray) -> float:
        sol = make_solution("test", arrays, x, status="solved", duals_G=None, duals_box=None,
                            iterations=1, solve_time_s=0.0)  # fmt: skip
        assert sol.found
        return sol.primal_residual

    assert residual_at(exact) <= 1e-12
    faster = exact + np.array([1e-3, 0.0, 0.0])  # the binding rows (G[:, 0] > 0) now fail
    expected = float(np.max(qp.G_dense @ faster - qp.h))
    assert expected > 1e-5
    assert residual_at(faster) == pytest.approx(expected, rel=1e-12)
    below = exact.copy()
    below[0] = qp.lb[0] - 2e-3  # 2e-3 m/s below v_min; slower only loosens the rows
    assert residual_at(below) == pytest.approx(2e-3, rel=1e-12)


@pytest.mark.parametrize(
    ("residual", "ok"), [(0.0, True), (0.5e-6, True), (2e-6, False), (float("nan"), False)]
)
def test_acceptable_compares_the_residual_with_primal_tol(residual: float, ok: bool) -> None:
    assert solvers.PRIMAL_TOL == 1e-6
    sol = dataclasses.replace(solvers.solve(_wall_qp(*WALLS[0]), "daqp"), primal_residual=residual)
    assert sol.acceptable() is ok
    assert sol.acceptable(tol=1e-9) is (residual <= 1e-9)


def test_a_solution_not_found_is_never_acceptable() -> None:
    sol = solvers.solve(_wall_qp(*WALLS[0]), "daqp")
    missing = dataclasses.replace(sol, found=False, x=None, primal_residual=float("nan"))
    assert missing.acceptable(tol=float("inf")) is False
