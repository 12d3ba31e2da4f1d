"""Filters in series: the merged result, and the evaluated paper-with-backstop cascade."""

from __future__ import annotations

import numpy as np

import cbfqp
from cbfqp import CascadeFilter, FilterConfig, SafetyFilter, SafetyLayer, presets
from cbfqp.config import Barrier, Condition


def _wall_obs(distance: float, n: int = 3) -> dict[str, np.ndarray]:
    """A wall across the front at ``distance`` m for robot 0; empty maps for the others."""
    grid = FilterConfig().barrier.grid
    costmap = np.zeros((n, 4, *grid.shape), dtype=np.float32)
    row = int(grid.shape[0] / 2 - distance / grid.resolution)
    costmap[0, :, row, 20:44] = 1.0
    return {"costmap": costmap, "velocity": np.tile([0.8, 0.0], (n, 1)).astype(np.float32)}


def test_one_stage_is_that_filter():
    obs, action = _wall_obs(0.6), np.tile([1.0, 0.2], (3, 1))
    alone = SafetyFilter().filter(obs, action)
    cascaded = CascadeFilter([SafetyFilter()]).filter(obs, action)
    np.testing.assert_array_equal(alone.action, cascaded.action)
    assert alone.status == cascaded.status


def test_merged_result_is_stage_two_of_stage_one_with_stage_one_r_c():
    obs, action = _wall_obs(0.55), np.array([[1.0, 0.0], [1.0, 0.3], [0.5, -0.2]])
    cascade = presets.paper_with_backstop()
    first, second = cascade.stages
    a1 = first.filter(obs, action)
    a2 = second.filter(obs, a1.action)
    merged = cascade.filter(obs, action)
    np.testing.assert_array_equal(merged.action, a2.action)
    np.testing.assert_array_equal(merged.r_c, a1.r_c)
    np.testing.assert_array_equal(merged.nominal, action)
    for k in range(3):
        decided = a2 if a2.status[k] != "unchanged" else a1
        assert merged.status[k] == decided.status[k]
        assert merged.slack[k] == decided.slack[k]
    assert merged.status[0] != "unchanged" and merged.status[1:] == ["unchanged", "unchanged"]
    assert second.config.barrier.r_min == presets.BACKSTOP_R_MIN and first.config == presets.paper()
    np.testing.assert_array_equal(merged.h, a2.h)  # the grids are the last stage's
    assert isinstance(cascade, SafetyLayer)


def test_unbatched_input_gives_an_unbatched_result():
    obs = {k: v[0] for k, v in _wall_obs(0.5, n=1).items()}
    result = presets.paper_with_backstop().filter(obs, np.array([1.0, 0.0]))
    assert result.action.shape == (2,) and isinstance(result.status, str)
    assert isinstance(result.solver, str) and np.ndim(result.slack) == 0
    assert result.action[0] < 1.0


def test_backstop_catches_what_the_paper_formulation_lets_through():
    """Robot at rest 0.25 m from a ring of cells (inside r_min): the paper's rule asks h to
    grow, which no action does, so its relaxed QP drives on; the backstop stops the closing."""
    grid = FilterConfig().barrier.grid
    costmap = np.zeros((4, *grid.shape), dtype=np.float32)
    x, y = grid.cell_centers()
    r = np.hypot(x, y)
    costmap[:, (r > 0.25) & (r < 0.35)] = 1.0
    obs = {"costmap": costmap, "velocity": np.zeros(2, dtype=np.float32)}
    paper = cbfqp.filter(obs, np.array([1.0, 0.0]), config=presets.paper())
    cascade = presets.paper_with_backstop().filter(obs, np.array([1.0, 0.0]))
    assert cascade.action[0] <= paper.action[0]
    assert cascade.action[0] < 0.05


def test_lean_cascade_intervenes_later_and_still_stops_at_its_margin():
    lean = presets.lean()
    first, second = lean.stages
    assert first.config == presets.paper(r_min=presets.LEAN_R_MIN, t_h=0.0, alpha=1.0)
    assert second.config == FilterConfig(
        barrier=Barrier(r_min=presets.LEAN_R_MIN, t_h=0.0), condition=Condition(alpha=0.5)
    )
    nominal = np.tile([1.0, 0.0], (3, 1))
    # a wall 0.6 m ahead: the paper cascade brakes, the lean one (t_h = 0, alpha = 1) need not
    far = _wall_obs(0.6)
    assert (
        lean.filter(far, nominal).action[0, 0]
        > presets.paper_with_backstop().filter(far, nominal).action[0, 0]
    )
    # nearest wall cell centres at (0.35, +-0.05) m, outside r_min: the backstop's distance
    # floor (alpha 0.5) lets one step close at most half of that gap
    near = lean.filter(_wall_obs(0.4), nominal)
    gap = np.hypot(0.35, 0.05) - presets.LEAN_R_MIN
    step = near.action[0, 0] * 0.1  # straight ahead (w = 0)
    assert near.status[0] != "unchanged" and step > 0.0
    assert np.hypot(0.35 - step, 0.05) - presets.LEAN_R_MIN >= 0.5 * gap - 1e-9
