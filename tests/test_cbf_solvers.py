"""One suite over every installed CBF-QP backend (``cbfqp.solvers.available()``).

Reference: the cvxpy formulation (independent of P, q, G; Clarabel at tolerance 1e-10).
Agreement tolerance on the action ``(v, w)``: 1e-6 for every backend. Measured maxima on these
39 problems (against the reference): daqp / quadprog / scs / osqp (polished) ~2e-9, highs 7e-8,
clarabel 5e-10, piqp 7e-9, proxqp 3e-8. The first-order backends may report ``found=False``
(OSQP: failed polish on 2 of 39 here; SCS: max_iters on 1 of 39), so for them the solution is
checked when one is found and the failure rate is bounded (MAY_FAIL).
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import scipy.sparse as sp

import cbfqp.solvers as solvers
from cbfqp.barrier import CostmapBarrier
from cbfqp.config import FilterConfig
from cbfqp.exceptions import InputError, SolverFailedError, SolverNotFoundError
from cbfqp.qp import CBFQP, build_qp
from cbfqp.solvers import (
    _qpsolvers,
    cvxpy_backend,
    daqp_backend,
    osqp_backend,
    proxqp_backend,
    solution,
)
from cbfqp.world_model import QuasiStaticModel

BACKENDS = solvers.available()
MAY_FAIL = {"osqp": 0.25, "scs": 0.1}  # max fraction of found=False on the problem set
ACTION_TOL = 1e-6
FEAS_TOL = 1e-6
CONFIG = FilterConfig()


def _qp(g: np.ndarray, b: np.ndarray, nominal: np.ndarray, config: FilterConfig = CONFIG) -> CBFQP:
    """A CBF QP from rows ``g . a - eps <= b`` with the filter's objective and bounds."""
    m = b.shape[0]
    G = sp.csc_matrix(np.hstack([g, -np.ones((m, 1))])) if m else sp.csc_matrix((0, 3))
    wv, ww = config.objective.action_weights
    P = sp.csc_matrix(np.diag([2 * wv**2, 2 * ww**2, 2 * config.objective.slack_quadratic]))
    q = np.array([-2 * wv**2 * nominal[0], -2 * ww**2 * nominal[1], config.objective.slack_weight])
    low, high = config.bounds.low, config.bounds.high
    return CBFQP(
        P, q, G, b.astype(float), np.array([*low, 0.0]),
        np.array([*high, config.objective.slack_max]),
        np.arange(m), nominal.astype(float),
    )  # fmt: skip


def _random_problem(rng: np.random.Generator, m: int) -> CBFQP:
    g = rng.normal(size=(m, 2)) * 0.3  # -J: |dh/dv| ~ dt + t_h
    b = rng.uniform(-0.1, 0.4, size=m)
    return _qp(g, b, rng.uniform([0.0, -1.5], [1.0, 1.5]))


def _costmap_problem(rng: np.random.Generator) -> CBFQP:
    """A realistic QP: random circular obstacles, quasi-static model, exact pruning."""
    height, width = CONFIG.barrier.grid.shape
    occupancy = np.zeros((1, 4, height, width), dtype=np.float32)
    for _ in range(rng.integers(1, 10)):
        centre = rng.uniform(-2.0, 2.0, 2)
        angles = np.linspace(0, 2 * np.pi, 120)
        radius = rng.uniform(0.1, 0.5)
        x = centre[0] + radius * np.cos(angles)
        y = centre[1] + radius * np.sin(angles)
        i = np.floor(height / 2 - x / 0.1).astype(int)
        j = np.floor(width / 2 - y / 0.1).astype(int)
        ok = (i >= 0) & (i < height) & (j >= 0) & (j < width) & (np.hypot(x, y) > 0.25)
        occupancy[0, -1, i[ok], j[ok]] = 1.0
    velocity = rng.uniform([0.0, -1.5], [1.0, 1.5])[None]
    nominal = rng.uniform([0.0, -1.5], [1.0, 1.5])
    model = QuasiStaticModel(CONFIG.condition.dt)
    prepared = model.prepare(occupancy, velocity, CostmapBarrier(CONFIG))
    return build_qp(model.predict(prepared, nominal[None]), 0, nominal, CONFIG)


def _problems() -> list[CBFQP]:
    rng = np.random.default_rng(20261213)
    problems = [_random_problem(rng, m) for m in (1, 2, 5, 8, 20, 64, 64, 200)]
    problems += [_costmap_problem(rng) for _ in range(30)]
    problems.append(_qp(np.zeros((0, 2)), np.zeros(0), np.array([0.5, 0.2])))  # M = 0
    return problems


PROBLEMS = _problems()
REFERENCE = [solvers.solve(p, "cvxpy") for p in PROBLEMS]


def _check_solution(problem: CBFQP, s: solvers.Solution, ref: solvers.Solution) -> None:
    x, G = s.x, problem.G.toarray()
    assert x is not None and x.shape == (3,)
    assert np.max(np.abs(x[:2] - ref.x[:2])) <= ACTION_TOL, (s.solver, x, ref.x)
    assert np.all(x >= problem.lb - FEAS_TOL) and np.all(x <= problem.ub + FEAS_TOL)
    if problem.num_rows:
        assert np.max(G @ x - problem.h) <= FEAS_TOL
    assert s.primal_residual <= FEAS_TOL
    # duals: non-negative and complementary (|z_i| * |slack_i| small relative to the scale)
    z = s.duals_G
    assert z is not None and z.shape == (problem.num_rows,)
    scale = max(1.0, float(np.max(np.abs(z), initial=0.0)))
    assert np.all(z >= -1e-6 * scale)
    if problem.num_rows:
        assert np.max(np.abs(z * (G @ x - problem.h))) <= 1e-5 * scale
    assert s.duals_box is not None and s.duals_box.shape == (3,)
    assert s.dual_residual <= 1e-4 * max(1.0, scale)
    assert np.isfinite(s.objective) and s.solve_time_s >= 0


def test_reference_solves_everything() -> None:
    assert all(r.found for r in REFERENCE)
    assert any(r.x[2] > 1e-6 for r in REFERENCE)  # the set has problems that need the slack
    assert any(p.num_rows == 0 for p in PROBLEMS)


@pytest.mark.parametrize("name", BACKENDS)
def test_agreement_feasibility_duals(name: str) -> None:
    failures = 0
    for problem, ref in zip(PROBLEMS, REFERENCE, strict=True):
        s = solvers.solve(problem, name)
        assert s.solver == name
        if not s.found:
            assert name in MAY_FAIL, (name, s.status)
            assert s.x is None and s.duals_G is None
            failures += 1
            continue
        _check_solution(problem, s, ref)
    assert failures <= MAY_FAIL.get(name, 0.0) * len(PROBLEMS)


@pytest.mark.parametrize("name", BACKENDS)
def test_infeasible_without_slack_uses_slack(name: str) -> None:
    # v <= -0.5 cannot hold with v >= 0: the slack must absorb exactly 0.5 m
    problem = _qp(np.array([[1.0, 0.0], [0.0, 1.0]]), np.array([-0.5, 2.0]), np.array([0.8, 0.0]))
    s = solvers.solve(problem, name)
    assert s.found, s.status
    np.testing.assert_allclose(s.x, [0.0, 0.0, 0.5], atol=1e-6)
    assert s.duals_G[0] > 0


@pytest.mark.parametrize("name", BACKENDS)
def test_empty_rows_returns_nominal(name: str) -> None:
    problem = _qp(np.zeros((0, 2)), np.zeros(0), np.array([0.7, -0.4]))
    s = solvers.solve(problem, name)
    assert s.found and s.duals_G.shape == (0,)
    np.testing.assert_allclose(s.x, [0.7, -0.4, 0.0], atol=1e-6)


@pytest.mark.parametrize("name", BACKENDS)
def test_warm_start_accepted(name: str) -> None:
    problem, ref = PROBLEMS[10], REFERENCE[10]
    s = solvers.solve(problem, name, warm_start=ref.x)
    assert not s.found or np.max(np.abs(s.x[:2] - ref.x[:2])) <= ACTION_TOL


@pytest.mark.parametrize("name", BACKENDS)
def test_backend_exceptions_are_wrapped(name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    class Boom(RuntimeError):
        pass

    def boom(*args: object, **kwargs: object) -> None:
        raise Boom("backend exploded")

    if name == "osqp":
        osqp_backend._WORKSPACES.clear()
        monkeypatch.setattr(osqp_backend.osqp.OSQP, "setup", boom)
    elif name == "cvxpy":
        monkeypatch.setattr(cvxpy_backend.cp.Problem, "solve", boom)
    elif name == "daqp":
        monkeypatch.setattr(daqp_backend.daqp, "solve", boom)
    elif name == "proxqp":
        stub = SimpleNamespace(proxqp=SimpleNamespace(dense=SimpleNamespace(QP=boom)))
        monkeypatch.setattr(proxqp_backend, "proxsuite", stub)
    else:
        monkeypatch.setattr(_qpsolvers.qpsolvers, "solve_problem", boom)
    with pytest.raises(SolverFailedError, match=name) as info:
        solvers.solve(PROBLEMS[3], name)
    assert isinstance(info.value.__cause__, Boom)
    osqp_backend._WORKSPACES.clear()


def test_unknown_solver_lists_available() -> None:
    with pytest.raises(SolverNotFoundError, match="daqp") as info:
        solvers.solve(PROBLEMS[0], "gurobi-please")
    assert isinstance(info.value, ValueError)
    assert info.value.available == solvers.available()


def test_malformed_problem_is_input_error() -> None:
    bad = _qp(np.ones((2, 2)), np.array([np.nan, 1.0]), np.array([0.5, 0.0]))
    with pytest.raises(InputError):
        solvers.solve(bad, "daqp")


def test_registry_contents() -> None:
    assert {"osqp", "clarabel", "cvxpy"} <= set(BACKENDS)
    assert set(solvers.SOLVERS) == set(BACKENDS)
    assert set(solvers.EXACT) >= {"daqp", "clarabel"}


@pytest.mark.parametrize("name", list(solvers.ARRAY_SOLVERS))
def test_array_path_equals_problem_path_and_reads_only(name: str) -> None:
    assert name in BACKENDS and "daqp" in solvers.ARRAY_SOLVERS
    for problem in PROBLEMS:
        arrays = solvers.checked_arrays(solution.problem_arrays(problem))
        before = [a.copy() for a in arrays]
        direct, via_problem = solvers.solve_arrays(arrays, name), solvers.solve(problem, name)
        for a, b in zip(arrays, before, strict=True):  # the backend only read its inputs
            np.testing.assert_array_equal(a, b)
        assert direct.found == via_problem.found and direct.status == via_problem.status
        if direct.found:
            np.testing.assert_array_equal(direct.x, via_problem.x)
            np.testing.assert_array_equal(direct.duals_G, via_problem.duals_G)
            assert direct.primal_residual == via_problem.primal_residual


def test_array_path_refuses_other_backends_and_bad_arrays() -> None:
    arrays = solution.problem_arrays(PROBLEMS[3])
    with pytest.raises(SolverNotFoundError, match="daqp"):
        solvers.solve_arrays(arrays, "clarabel")  # a sparse backend: through solve() only
    broken_h = arrays.h.copy()
    broken_h[0] = np.inf
    with pytest.raises(InputError, match="G and h must be finite"):
        solvers.checked_arrays(arrays._replace(h=broken_h))
    with pytest.raises(InputError, match="inconsistent shapes"):
        solvers.checked_arrays(arrays._replace(G=arrays.G[:, :2]))
    with pytest.raises(InputError, match="invalid bounds"):
        solvers.checked_arrays(arrays._replace(lb=arrays.ub + 1.0))
