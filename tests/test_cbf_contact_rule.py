"""The filter never commands a contact, and "optimal" means the nonlinear condition holds.

The contact rule (:func:`cbfqp.world_model.floor_cells`): an occupied cell inside ``r_min``,
static or moving, inside the robot's own disc or not, may not come closer in the next step,
under the quasi-static model. The stop action keeps every distance, so the rule can always
be met when ``v = 0`` is in the box. Status ``"optimal"`` promises every nonlinear row within
``feasibility_tol`` (m) at the returned action, whatever the backend returned.
"""

from __future__ import annotations

import numpy as np
import pytest

import cbfqp
from cbfqp import CostmapBarrier, FilterConfig, QuasiStaticModel, SafetyFilter, presets
from cbfqp.barrier import required_next
from cbfqp.config import Solve
from cbfqp.world_model import unicycle_arc

CFG = FilterConfig()
X, Y = CFG.barrier.grid.cell_centers()
R = np.hypot(X, Y)


def random_states(seed: int, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``n`` robots among small static (in every frame) and moving (last frame only) blocks
    near the robot, many of them inside ``r_min``, with random measured velocities and nominal
    actions in the box."""
    rng = np.random.default_rng(seed)
    maps = np.zeros((n, 4, 64, 64), np.float32)
    for k in range(n):
        for _ in range(rng.integers(1, 6)):
            i, j = rng.integers(24, 40, 2)
            h, w = rng.integers(1, 4, 2)
            frames = slice(None) if rng.random() < 0.5 else slice(-1, None)
            maps[k, frames, i : i + h, j : j + w] = 1.0
    velocity = np.column_stack([rng.uniform(0, 1, n), rng.uniform(-1.5, 1.5, n)])
    nominal = np.column_stack([rng.uniform(0, 1, n), rng.uniform(-1.5, 1.5, n)])
    return maps, velocity, nominal


def distances_now_and_after(costmap: np.ndarray, action: np.ndarray) -> tuple[np.ndarray, ...]:
    """(now, after one step of ``action``) robot-centre distance (m) of each occupied cell of
    the last frame, under the quasi-static model (the obstacles stay, the robot drives the
    unicycle arc for ``dt``)."""
    occupied = costmap[-1] > CFG.barrier.occupancy_threshold
    px, py, *_ = unicycle_arc(action[0], action[1], CFG.condition.dt)
    after = np.hypot(X[occupied] - float(px), Y[occupied] - float(py))
    return R[occupied], after


def contact_rule_breaks(maps: np.ndarray, actions: np.ndarray, r_min: float) -> list[int]:
    """The robots whose ``actions`` bring an occupied cell inside ``r_min`` closer."""
    broken = []
    for k in range(maps.shape[0]):
        now, after = distances_now_and_after(maps[k], actions[k])
        close = now < r_min
        if np.any(after[close] < now[close] - CFG.solve.feasibility_tol):
            broken.append(k)
    return broken


@pytest.mark.parametrize("v0", [1.0, 0.5])
def test_static_cell_beside_the_robot_does_not_come_closer(v0: float) -> None:
    # the reproduction case: one occupied cell at (0.15, 0.15) m, 0.212 m away, in every
    # frame; driving on at (1, 0) ended 0.158 m away, inside the 0.2 m robot
    costmap = np.zeros((4, 64, 64), np.float32)
    costmap[:, 30, 30] = 1.0
    result = cbfqp.filter({"costmap": costmap, "velocity": np.array([v0, 0.0])}, [1.0, 0.0])
    assert result.status != "unchanged"
    now, after = distances_now_and_after(costmap, result.action)
    assert after[0] >= now[0] - CFG.solve.feasibility_tol


@pytest.mark.parametrize(
    ("name", "make", "r_min"),
    [
        ("default", SafetyFilter, CFG.barrier.r_min),
        ("evaluated cascade", presets.paper_with_backstop, presets.BACKSTOP_R_MIN),
        ("lean cascade", presets.lean, presets.LEAN_R_MIN),
    ],
)
@pytest.mark.parametrize("seed", [0, 1])
def test_no_cell_inside_r_min_comes_closer_on_random_states(
    name: str, make, r_min: float, seed: int
) -> None:
    maps, velocity, nominal = random_states(seed, 150)
    result = make().filter({"costmap": maps, "velocity": velocity}, nominal)
    assert contact_rule_breaks(maps, result.action, r_min) == []
    # the states do test the rule: driving on at the nominal action breaks it often
    assert len(contact_rule_breaks(maps, np.clip(nominal, 0, None), r_min)) > 20


def nonlinear_violation(config: FilterConfig, obs: dict, action: np.ndarray) -> np.ndarray:
    """Worst ``max(0, required_next(h) - h_next)`` (m) per robot over every row (barrier and
    distance floor) at ``action [N, 2]``, recomputed from the quasi-static model."""
    barrier = CostmapBarrier(config)
    velocity = np.clip(obs["velocity"], config.bounds.low, config.bounds.high)
    model = QuasiStaticModel(config.condition.dt)
    cells = model.predict_cells(model.prepare(obs["costmap"], velocity, barrier), action)
    violation = np.zeros(action.shape[0])
    np.maximum.at(violation, cells.robot, required_next(cells.h, config) - cells.h_next)
    return violation


@pytest.mark.parametrize(
    "config",
    [
        CFG,
        FilterConfig(solve=Solve(relinearize_rounds=0, stop_check=False)),
        presets.paper(),
        FilterConfig(
            solve=Solve(solver="osqp", fallback_solvers=())
        ),  # first order: inexact solutions
        FilterConfig(solve=Solve(solver="highs", fallback_solvers=(), relinearize_rounds=1)),
    ],
    ids=["default", "one-linearisation", "paper", "osqp-only", "highs-only"],
)
def test_optimal_means_the_nonlinear_condition_holds(config: FilterConfig) -> None:
    maps, velocity, nominal = random_states(3, 120)
    obs = {"costmap": maps, "velocity": velocity}
    result = SafetyFilter(config).filter(obs, nominal)
    violation = nonlinear_violation(config, obs, result.action)
    holds = ("unchanged", "optimal", "stop", "scaled")
    for k, status in enumerate(result.status):
        if status in holds:
            assert violation[k] <= config.solve.feasibility_tol + 1e-12, (k, status, violation[k])
    assert "optimal" in result.status


def test_a_violating_single_linearisation_is_reported_relaxed_not_optimal() -> None:
    # turning fast at a wall 0.6 m ahead: the QP solution of one linearisation has zero slack
    # but violates the nonlinear condition (by ~6e-6 m); without the stop check it is returned
    # as it is, and said so
    costmap = np.zeros((4, 64, 64), np.float32)
    costmap[-1, 26, 20:44] = 1.0
    obs = {"costmap": costmap, "velocity": np.array([1.0, 0.0])}
    config = presets.paper(relinearize_rounds=0)
    result = SafetyFilter(config)(obs, [1.0, 1.5])
    batch = {"costmap": costmap[None], "velocity": obs["velocity"][None]}
    violation = nonlinear_violation(config, batch, result.action[None])[0]
    assert violation > config.solve.feasibility_tol and result.slack <= config.solve.feasibility_tol
    assert result.status == "relaxed"
