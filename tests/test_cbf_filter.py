"""The safety filter: minimal intervention, box, rows, fallback chain, bad input, r_c."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import cbfqp
import cbfqp.solvers
from cbfqp import FilterConfig, FilterResult, QuasiStaticModel, SafetyFilter, presets
from cbfqp.config import Solve
from cbfqp.exceptions import InputError, SolverFailedError
from cbfqp.qp import build_qp
from cbfqp.safety_filter import STATUSES

CFG = FilterConfig()


def obs_for(costmap: np.ndarray, velocity) -> dict[str, np.ndarray]:
    lead = costmap.shape[:-3]
    return {
        "costmap": costmap.astype(np.float32),
        "velocity": np.asarray(velocity, np.float32),
        "goal": np.zeros((*lead, 2), np.float32),
    }


def wall_ahead(distance: float = 0.9) -> np.ndarray:
    costmap = np.zeros((4, 64, 64))
    i = int(np.floor(32 - distance / 0.1))
    costmap[-1, i, 24:40] = 1
    return costmap


def random_obs(seed: int, n: int) -> tuple[dict[str, np.ndarray], np.ndarray]:
    rng = np.random.default_rng(seed)
    costmap = (rng.random((n, 4, 64, 64)) < rng.uniform(0.0, 0.05)).astype(np.float32)
    velocity = np.column_stack([rng.uniform(0, 1, n), rng.uniform(-1.5, 1.5, n)])
    action = np.column_stack([rng.uniform(-0.2, 1.2, n), rng.uniform(-2, 2, n)])
    return obs_for(costmap, velocity), action


def check_rows(result: FilterResult, obs: dict, index: int | None = None) -> None:
    """The safe action satisfies every linearised (at the nominal action) row, up to the slack."""
    model, bar = QuasiStaticModel(), cbfqp.CostmapBarrier(CFG)
    costmap, velocity = obs["costmap"], obs["velocity"]
    if costmap.ndim == 3:
        costmap, velocity = costmap[None], velocity[None]
    nominal = np.clip(np.atleast_2d(result.nominal), CFG.bounds.low, CFG.bounds.high)
    pred = model.predict(model.prepare(costmap, velocity, bar), nominal)
    action, slack = np.atleast_2d(result.action), np.atleast_1d(result.slack)
    status = [result.status] if isinstance(result.status, str) else result.status
    for k in range(nominal.shape[0]):
        if status[k] not in ("optimal", "relaxed"):  # no QP solution (fallback, stop action)
            continue
        qp = build_qp(pred, k, nominal[k], CFG, prune=False)
        if qp.num_rows:
            assert np.max(qp.G @ np.array([*action[k], slack[k]]) - qp.h) <= 1e-6


def test_empty_map_leaves_action_unchanged() -> None:
    obs = obs_for(np.zeros((4, 64, 64)), [0.5, 0.0])
    result = cbfqp.filter(obs, np.array([1.0, 0.3]))
    assert result.status == "unchanged" and result.solver == ""
    np.testing.assert_array_equal(result.action, [1.0, 0.3])
    assert result.r_c == 0.0 and result.slack == 0.0 and not result.intervened
    assert result.h.shape == (64, 64) and not result.considered.any()


def test_safe_nominal_is_not_touched() -> None:
    obs = obs_for(wall_ahead(1.5), [0.2, 0.0])
    result = cbfqp.filter(obs, [0.2, 0.1])
    assert result.status == "unchanged"
    np.testing.assert_array_equal(result.action, [0.2, 0.1])
    assert result.considered.any() and result.margin[result.considered].min() >= 0


def test_fast_towards_a_wall_is_slowed_down() -> None:
    obs = obs_for(wall_ahead(0.9), [1.0, 0.0])
    result = cbfqp.filter(obs, [1.0, 0.0])
    assert result.status == "optimal" and result.solver == "daqp"
    assert 0.0 <= result.action[0] < 1.0
    assert result.active.any() and result.duals.max() > 0
    assert result.active[result.duals > 0].all()
    assert result.r_c < 0 and result.objective > 0
    assert result.num_rows > 0 and result.primal_residual < 1e-8
    check_rows(result, obs)


def test_inside_r_min_is_relaxed_and_finite() -> None:
    costmap = np.zeros((4, 64, 64))
    costmap[-1, 29, 31] = 1  # 0.25 m from the centre: outside the robot, inside r_min
    # the paper's condition asks h < 0 to grow, which no action can: relaxed
    result = cbfqp.filter(obs_for(costmap, [0.0, 0.0]), [0.5, 0.0], config=presets.paper())
    assert result.status == "relaxed" and result.slack > 0
    assert np.all(np.isfinite(result.h_next)) and np.all(np.isfinite(result.action))
    # "do not make it worse" admits stopping, which the filter returns
    result = cbfqp.filter(obs_for(costmap, [0.0, 0.0]), [0.5, 0.0])
    assert result.status in ("optimal", "stop", "scaled")
    assert result.action[0] == pytest.approx(0.0)
    assert np.all(np.isfinite(result.h_next))


def test_ring_of_cells_around_a_robot_at_rest_stops_it() -> None:
    # a hand-made case: occupied cells 0.2-0.3 m around a robot at rest, nominal
    # (1, 0); the paper's formulation drives on, the default stops (no row is made worse)
    costmap = np.zeros((4, 64, 64))
    r = np.hypot(*cbfqp.GridSpec().cell_centers())
    costmap[-1][(r >= 0.2) & (r <= 0.3)] = 1
    obs = obs_for(costmap, [0.0, 0.0])
    assert cbfqp.filter(obs, [1.0, 0.0], config=presets.paper()).action[0] > 0.2
    result = cbfqp.filter(obs, [1.0, 0.0])
    assert result.action[0] == pytest.approx(0.0, abs=1e-9)


def test_batch_equals_single_calls() -> None:
    obs, action = random_obs(5, 6)
    batch = cbfqp.filter(obs, action)
    assert batch.action.shape == (6, 2) and len(batch.status) == 6
    assert batch.h.shape == (6, 64, 64)
    for k in range(6):
        single = cbfqp.filter({key: v[k] for key, v in obs.items()}, action[k])
        np.testing.assert_allclose(single.action, batch.action[k], atol=1e-12)
        assert single.status == batch.status[k]


def test_projection_is_flagged_and_in_box() -> None:
    result = cbfqp.filter(obs_for(np.zeros((4, 64, 64)), [0, 0]), [2.0, -3.0])
    assert result.projected and result.status == "unchanged"
    np.testing.assert_array_equal(result.action, [1.0, -1.5])
    np.testing.assert_array_equal(result.nominal, [2.0, -3.0])
    assert result.r_c < 0  # the dynamics terms of L0 see the raw nominal action


def test_r_c_is_minus_the_initial_augmented_lagrangian() -> None:
    obs = obs_for(wall_ahead(0.6), [1.0, 0.0])
    paper = presets.paper()
    result = cbfqp.filter(obs, [1.0, 0.0], config=paper)
    model, bar = QuasiStaticModel(), cbfqp.CostmapBarrier(paper)
    pred = model.predict(
        model.prepare(obs["costmap"][None], obs["velocity"][None], bar), np.array([[1.0, 0.0]])
    )
    margin = pred.h_next - 0.7 * pred.h
    c = np.minimum(margin[pred.considered], 0.0)
    expected = c.sum() - 0.5 * (c * c).sum()  # -( -lambda sum C + sigma/2 sum C^2 ), lambda=sigma=1
    assert result.r_c == pytest.approx(expected) and result.r_c < 0
    # the default adds the distance-floor rows (the wall is seen in one frame only: moving)
    assert cbfqp.filter(obs, [1.0, 0.0]).r_c < result.r_c


def test_relinearisation_does_not_hurt_the_nonlinear_margin() -> None:
    obs, action = random_obs(14, 8)
    # without the stop check, a single linearisation's QP solution is returned as it is:
    # "relaxed" where it violates the nonlinear condition, although its slack is 0
    base = cbfqp.filter(
        obs, action, config=FilterConfig(solve=Solve(relinearize_rounds=0, stop_check=False))
    )
    relin = cbfqp.filter(obs, action)  # the default: 2 rounds
    assert CFG.solve.relinearize_rounds == 2
    repaired = 0
    for k in range(8):
        solved = (
            base.status[k] in ("optimal", "relaxed") and base.slack[k] <= CFG.solve.feasibility_tol
        )
        if solved and relin.status[k] == "optimal":
            worst_base = base.margin[k][base.considered[k]].min()
            worst_relin = relin.margin[k][relin.considered[k]].min()
            assert worst_relin >= min(worst_base, 0.0) - 1e-9
            repaired += worst_base < -1e-6 and worst_relin >= -CFG.solve.feasibility_tol
    assert repaired >= 1  # the single linearisation left a violation that the rounds remove
    assert CFG.bounds.contains(relin.action).all()


def test_fallback_chain_and_stop_action(route_solves) -> None:
    obs = obs_for(wall_ahead(0.9), [1.0, 0.0])
    calls: list[str] = []

    def first_fails(name, solve):
        calls.append(name)
        if name == "daqp":
            raise SolverFailedError(name, "injected")
        return solve()

    route_solves(first_fails)
    result = SafetyFilter()(obs, [1.0, 0.4])
    second = CFG.solve.chain[1]
    assert calls[:2] == ["daqp", second] and result.solver == second
    assert result.status == "optimal"

    def all_fail(name, solve):
        raise SolverFailedError(name, "injected")

    route_solves(all_fail)
    result = SafetyFilter()(obs, [1.0, 2.0])
    assert result.status == "fallback" and result.solver == ""
    np.testing.assert_array_equal(result.action, [0.0, 1.5])
    assert np.all(np.isfinite(result.margin))


class NoJacobianModel:
    """A foreign world model that never returns a Jacobian (the filter differentiates it)."""

    def __init__(self) -> None:
        self.inner = QuasiStaticModel()

    def prepare(self, costmap, velocity, barrier):
        return self.inner.prepare(costmap, velocity, barrier)

    def predict(self, prepared, action, *, jacobian=True):
        return dataclasses.replace(
            self.inner.predict(prepared, action, jacobian=False), jacobian=None
        )


def test_any_world_model_plugs_in() -> None:
    obs, action = random_obs(3, 5)
    ref = cbfqp.filter(obs, action)
    other = cbfqp.filter(obs, action, world_model=NoJacobianModel())
    np.testing.assert_allclose(other.action, ref.action, atol=1e-5)
    assert other.status == ref.status


@pytest.mark.parametrize(
    ("obs", "action", "message"),
    [
        ({"velocity": np.zeros(2)}, np.zeros(2), "missing key 'costmap'"),
        ({"costmap": np.zeros((4, 64, 64))}, np.zeros(2), "missing key 'velocity'"),
        (
            {"costmap": np.zeros((4, 32, 32)), "velocity": np.zeros(2)},
            np.zeros(2),
            r"got \(4, 32, 32\)",
        ),
        (
            {"costmap": np.zeros((4, 64, 64)), "velocity": np.zeros(3)},
            np.zeros(2),
            r"expected \(2,\)",
        ),
        ({"costmap": np.zeros((4, 64, 64)), "velocity": np.zeros(2)}, np.zeros((1, 2)), "action"),
        (
            {"costmap": np.zeros((2, 4, 64, 64)), "velocity": np.zeros((2, 2))},
            np.zeros(2),
            r"\(2, 2\)",
        ),
        (
            {"costmap": np.full((4, 64, 64), np.nan), "velocity": np.zeros(2)},
            np.zeros(2),
            r"obs\['costmap'\] contains NaN",
        ),
        (
            {"costmap": np.zeros((4, 64, 64)), "velocity": np.zeros(2)},
            [np.inf, 0],
            "action contains NaN or inf",
        ),
        (
            {"costmap": np.zeros((4, 64, 64)), "velocity": np.array([0.0, np.nan], np.float32)},
            np.zeros(2),
            r"obs\['velocity'\] contains NaN",
        ),
        (
            {"costmap": np.zeros((4, 64, 64)), "velocity": np.zeros(2), "goal": [np.nan, 0]},
            [0, 0],
            r"obs\['goal'\] contains NaN",
        ),
        (
            {"costmap": np.zeros((4, 64, 64)), "velocity": np.array(["a", "b"])},
            np.zeros(2),
            "numeric",
        ),
        (
            {"costmap": np.zeros((4, 64, 64)), "velocity": np.zeros(2), "goal": [1, 2, 3]},
            [0, 0],
            "goal",
        ),
        ("not a dict", np.zeros(2), "dict"),
    ],
)
def test_bad_input_raises_input_error(obs, action, message: str) -> None:
    with pytest.raises(InputError, match=message):
        cbfqp.filter(obs, action)


def test_unknown_solver_lists_the_available_ones() -> None:
    with pytest.raises(ValueError, match="daqp"):
        SafetyFilter(solver="no-such-solver")
    with pytest.raises(ValueError, match="available"):
        cbfqp.filter(obs_for(np.zeros((4, 64, 64)), [0, 0]), [0, 0], solver="nope")


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    density=st.floats(0.0, 0.1),
    v=st.floats(-0.5, 1.5),
    w=st.floats(-2.5, 2.5),
    v0=st.floats(0.0, 1.0),
    rounds=st.integers(0, 1),
)
def test_property_safe_action_in_box_and_rows_hold(seed, density, v, w, v0, rounds) -> None:
    rng = np.random.default_rng(seed)
    costmap = (rng.random((4, 64, 64)) < density).astype(np.float32)
    obs = obs_for(costmap, [v0, 0.0])
    result = cbfqp.filter(obs, [v, w], config=FilterConfig(solve=Solve(relinearize_rounds=rounds)))
    assert result.status in STATUSES
    assert CFG.bounds.contains(result.action)
    assert np.all(np.isfinite(result.action)) and np.all(np.isfinite(result.margin))
    assert result.r_c <= 0.0 and result.slack >= 0.0
    nominal = np.clip([v, w], CFG.bounds.low, CFG.bounds.high)
    if result.status == "unchanged":
        np.testing.assert_array_equal(result.action, nominal)
        assert result.margin[result.considered].min(initial=0.0) >= 0.0
    if result.status == "optimal":
        assert result.slack <= CFG.solve.feasibility_tol
    if rounds == 0:
        check_rows(result, obs)


@pytest.mark.parametrize("solver", ["clarabel", "osqp", "quadprog"])
def test_backends_agree_on_the_safe_action(solver: str) -> None:
    # one QP round: the backends solve the same QP; with re-linearisation, differences at the
    # feasibility tolerance may choose different rounds
    one_round = FilterConfig(solve=Solve(relinearize_rounds=0))
    for seed in range(3):
        obs, action = random_obs(40 + seed, 8)
        ref = cbfqp.filter(obs, action, config=one_round)
        other = cbfqp.filter(obs, action, solver=solver, config=one_round)
        np.testing.assert_allclose(other.action, ref.action, atol=1e-4)
        assert other.status == ref.status
        used = {s for s in other.solver if s}
        assert used <= {solver, *CFG.solve.fallback_solvers}  # the chain may step in (OSQP)
        assert not used or solver in used


def test_failed_relinearisation_round_keeps_the_first_solution(route_solves) -> None:
    # turning fast at a near wall: the round-0 solution violates the nonlinear condition
    # (by ~6e-6 m, above feasibility_tol), so round 1 runs
    obs, nominal = obs_for(wall_ahead(0.6), [1.0, 0.0]), [1.0, 1.5]
    first = SafetyFilter(presets.paper(relinearize_rounds=0))(obs, nominal)
    assert -first.margin[first.considered].min() > CFG.solve.feasibility_tol
    calls: list[str] = []

    def only_first_call_works(name, solve):
        calls.append(name)
        if len(calls) > 1:
            raise SolverFailedError(name, "injected")
        return solve()

    route_solves(only_first_call_works)
    result = SafetyFilter(presets.paper(relinearize_rounds=1))(obs, nominal)
    # round 1 tried the whole chain; round 0's solution, kept, violates the nonlinear condition
    # by more than feasibility_tol, so it is not "optimal"
    assert result.status == "relaxed" and result.slack <= CFG.solve.feasibility_tol
    assert len(calls) == 4
    np.testing.assert_allclose(result.action, first.action)


def test_relinearisation_stops_once_the_nonlinear_condition_holds(route_solves) -> None:
    obs = obs_for(wall_ahead(0.9), [1.0, 0.0])
    calls: list[str] = []

    def counting(name, solve):
        calls.append(name)
        return solve()

    route_solves(counting)
    result = SafetyFilter(FilterConfig(solve=Solve(relinearize_rounds=3)))(obs, [1.0, 0.0])
    assert result.margin[result.considered].min() >= -CFG.solve.feasibility_tol
    assert calls == ["daqp"]  # round 0 already satisfies it: no re-linearisation


class DenseOnlyModel:
    """The quasi-static model seen through the bare protocol (no predict_cells fast path)."""

    def __init__(self) -> None:
        self.inner = QuasiStaticModel()

    def prepare(self, costmap, velocity, barrier):
        return self.inner.prepare(costmap, velocity, barrier)

    def predict(self, prepared, action, *, jacobian=True):
        return self.inner.predict(prepared, action, jacobian=jacobian)


def test_dense_protocol_path_equals_the_fast_path() -> None:
    obs, action = random_obs(8, 6)
    fast = cbfqp.filter(obs, action, config=FilterConfig(solve=Solve(relinearize_rounds=1)))
    dense = cbfqp.filter(
        obs,
        action,
        config=FilterConfig(solve=Solve(relinearize_rounds=1)),
        world_model=DenseOnlyModel(),
    )
    np.testing.assert_array_equal(fast.action, dense.action)
    np.testing.assert_array_equal(fast.margin, dense.margin)
    np.testing.assert_array_equal(fast.duals, dense.duals)
    assert fast.status == dense.status
