"""The compiled DAQP round (:mod:`cbfqp.solvers.daqp_batch`): the same solutions as
``daqp.solve`` and the same filter results as the per-robot path, bit for bit."""

from __future__ import annotations

import importlib.metadata

import daqp
import numpy as np
import pytest

from cbfqp import FilterConfig, SafetyFilter, kernels, presets
from cbfqp.solvers import daqp_backend, daqp_batch
from cbfqp.solvers.solution import PRIMAL_TOL
from tests.test_cbf_filter_outputs import FIELDS, random_batch

pytestmark = pytest.mark.skipif(
    not daqp_batch.usable(), reason="the installed DAQP's structs are not mirrored"
)

P = np.diag([2.0, 0.02, 2.0])
LB, UB = np.array([0.0, -1.5, 0.0]), np.array([1.0, 1.5, 1e3])


def test_usable_on_the_mirrored_release() -> None:
    """The release the CI installs is mirrored, so the fast path is what it tests."""
    assert importlib.metadata.version("daqp") in daqp_batch.LAYOUT_VERSIONS


def _rounds(seed: int, robots: int) -> tuple[np.ndarray, ...]:
    """Random rounds: per robot 0-40 rows ``(g_v, g_w, -1) x <= b``, some infeasible without
    the slack, the objective of a nominal action with a linear slack cost."""
    rng = np.random.default_rng(seed)
    counts = rng.integers(0, 41, robots)
    starts = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    G = np.column_stack([rng.normal(0, 0.5, starts[-1]), rng.normal(0, 0.1, starts[-1]),
                         -np.ones(starts[-1])])  # fmt: skip
    b = rng.normal(0.05, 0.2, starts[-1])
    nominal = np.column_stack([rng.uniform(0, 1, robots), rng.uniform(-1.5, 1.5, robots)])
    q = np.column_stack([-2 * nominal[:, 0], -0.02 * nominal[:, 1], np.full(robots, 1e3)])
    a_lin = nominal + rng.normal(0, 0.05, nominal.shape)
    return G, b, starts, np.ascontiguousarray(q), a_lin


@pytest.mark.parametrize("trust", [None, np.array([0.05, 0.1])])
@pytest.mark.parametrize("seed", range(4))
def test_round_equals_daqp_solve(seed: int, trust: np.ndarray | None) -> None:
    """Each robot's exit flag, iterations, ``x``, residuals and clipped duals equal those of
    ``daqp.solve`` on the same arrays (trust-region bounds as ``cbfqp.qp.trust_bounds``)."""
    from cbfqp.qp import trust_bounds
    from cbfqp.solvers.solution import ProblemArrays, make_solution

    G, b, starts, q, a_lin = _rounds(seed, 40)
    todo = np.arange(40, dtype=np.int64)
    got = daqp_batch.solve_round(P, q, G, b, starts, todo, LB, UB, a_lin, trust,
                                 PRIMAL_TOL, 1e-7)  # fmt: skip
    flags, iterations, offsets = got.status
    solved = 0
    for k in todo:
        lo, hi = starts[k], starts[k + 1]
        if hi == lo:
            assert flags[k] == daqp_batch.NO_ROWS
            continue
        lb, ub = (LB, UB) if trust is None else trust_bounds(LB, UB, a_lin[k], trust)
        arrays = ProblemArrays(P, q[k], G[lo:hi], b[lo:hi], lb, ub)
        upper, lower = kernels.daqp_bounds(lb, ub, b[lo:hi], -1e30)
        sense = np.zeros(3 + hi - lo, np.intc)
        x, _, flag, info = daqp.solve(P, q[k], G[lo:hi], upper, lower, sense,
                                      **daqp_backend.DEFAULTS)  # fmt: skip
        assert iterations[k] == info["iterations"]
        reference = daqp_backend.solve_arrays(arrays)
        if not reference.acceptable():
            assert flags[k] != 1
            continue
        assert flags[k] == flag == 1
        solved += 1
        lam = np.asarray(info["lam"])
        sol = make_solution("daqp", arrays, x, status="optimal", duals_G=lam[3:],
                            duals_box=lam[:3], iterations=0, solve_time_s=0.0)  # fmt: skip
        clipped = np.clip(x, [LB[0], LB[1], 0.0], [UB[0], UB[1], np.inf])
        assert np.array_equal(got.values[k, :3], clipped)
        assert got.values[k, 3] == sol.primal_residual and got.values[k, 4] == sol.dual_residual
        assert np.array_equal(got.duals[offsets[k] : offsets[k + 1]], np.maximum(lam[3:], 0.0))
    assert solved > 20  # the rounds do solve


def test_malformed_data_is_flagged() -> None:
    """A non-finite row is left to the per-robot path (which raises InputError naming it)."""
    G, b, starts, q, a_lin = _rounds(0, 3)
    b = b.copy()
    b[starts[1]] = np.nan
    got = daqp_batch.solve_round(P, q, G, b, starts, np.arange(3, dtype=np.int64), LB, UB,
                                 a_lin, None, PRIMAL_TOL, 1e-7)  # fmt: skip
    assert got.status[0, 1] == daqp_batch.BAD_DATA
    assert got.status[0, 0] != daqp_batch.BAD_DATA


def _pair(config: FilterConfig) -> tuple[SafetyFilter, SafetyFilter]:
    batched, per_robot = SafetyFilter(config), SafetyFilter(config)
    assert batched._daqp_batch is not None
    per_robot._daqp_batch = None
    return batched, per_robot


def _assert_same(a: object, b: object) -> None:
    for name in FIELDS:
        if name in ("solve_time_s", "filter_time_s"):
            continue
        x, y = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
        assert np.array_equal(x, y), name


CONFIGS = {
    "default": FilterConfig(),
    "no re-linearisation": FilterConfig().override(relinearize_rounds=0),
    "three rounds": FilterConfig().override(relinearize_rounds=3),
    "paper": presets.paper(),
    "no stop check, no pruning": FilterConfig().override(stop_check=False, prune=False),
}


@pytest.mark.parametrize("name", CONFIGS)
@pytest.mark.parametrize("robots", [1, 8])
def test_filter_results_equal_the_per_robot_path(name: str, robots: int) -> None:
    """Every field of the filter's result, the dense ones included, is the same with the
    compiled round as with one ``daqp.solve`` per robot (random maps, 30 calls)."""
    batched, per_robot = _pair(CONFIGS[name])
    solved = 0
    for seed in range(30):
        obs, action = random_batch(seed, robots)
        if robots == 1:
            obs, action = {k: v[0] for k, v in obs.items()}, action[0]
        a, b = batched.filter(obs, action), per_robot.filter(obs, action)
        _assert_same(a, b)
        solved += int(np.sum(np.asarray(a.solver) == "daqp"))
    assert solved >= 5


def test_daqp_failures_fall_through_the_chain(monkeypatch: pytest.MonkeyPatch) -> None:
    """Where DAQP fails (an iteration limit of 8), both paths go on to PIQP with the same
    results; the compiled round takes DAQP's settings from ``daqp_backend.DEFAULTS``."""
    limited = daqp_backend.DEFAULTS | {"iter_limit": 8}
    monkeypatch.setattr(daqp_backend, "DEFAULTS", limited)
    entry = daqp_batch._entry()
    assert entry is not None
    monkeypatch.setattr(
        daqp_batch, "_entry", lambda: (entry[0], daqp_batch._settings_buffer(limited))
    )
    batched, per_robot = _pair(FilterConfig())
    chains = set()
    for seed in range(20):
        obs, action = random_batch(100 + seed, 8)
        a, b = batched.filter(obs, action), per_robot.filter(obs, action)
        _assert_same(a, b)
        chains.update(a.solver)
    assert {"daqp", "piqp"} <= chains
