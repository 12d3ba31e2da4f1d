"""Config, action map, grid geometry and the costmap barrier (paper eq. 6)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from cbfqp import ActionBounds, CostmapBarrier, FilterConfig, GridSpec, plot_barrier
from cbfqp.config import Barrier


def single_cell(i: int, j: int) -> np.ndarray:
    occ = np.zeros((64, 64))
    occ[i, j] = 1.0
    return occ


def test_grid_matches_contract_formula() -> None:
    g = GridSpec()
    x, y = g.cell_centers()
    assert x[0, 0] == pytest.approx(3.15) and y[0, 0] == pytest.approx(3.15)
    assert x[63, 63] == pytest.approx(-3.15) and y[63, 63] == pytest.approx(-3.15)
    assert x[31, 0] == pytest.approx(0.05) and x[32, 0] == pytest.approx(-0.05)
    i, j, inside = g.point_to_cell(x.ravel(), y.ravel())
    assert inside.all()
    np.testing.assert_array_equal(i.reshape(64, 64), np.arange(64)[:, None].repeat(64, 1))
    np.testing.assert_array_equal(j.reshape(64, 64), np.arange(64)[None, :].repeat(64, 0))
    assert not g.point_to_cell(np.array([3.3]), np.array([0.0]))[2][0]


def test_action_map_round_trip_and_ends() -> None:
    b = ActionBounds()
    np.testing.assert_allclose(b.to_physical([-1, -1]), [0.0, -1.5])
    np.testing.assert_allclose(b.to_physical([1, 1]), [1.0, 1.5])
    np.testing.assert_allclose(b.to_physical([0, 0]), [0.5, 0.0])
    np.testing.assert_allclose(b.to_physical([5, -5]), [1.0, -1.5])  # clipped
    u = np.random.default_rng(0).uniform(-1, 1, (100, 2))
    np.testing.assert_allclose(b.to_normalized(b.to_physical(u)), u, atol=1e-12)
    assert b.contains(b.to_physical(u)).all()


@pytest.mark.parametrize(
    "kwargs", [{"alpha": 0.0}, {"r_max": -1.0}, {"relinearize_rounds": 4}, {"dt": 0.0}]
)
def test_config_rejects_bad_values(kwargs: dict) -> None:
    with pytest.raises(ValueError, match=r"^(Barrier|Condition|Solve)\.\w+ must be"):
        FilterConfig().override(**kwargs)
    with pytest.raises(ValueError):
        ActionBounds(v_min=1.0, v_max=0.0)


def test_free_and_far_cells_give_r_max() -> None:
    bar = CostmapBarrier()
    assert np.all(bar.values(np.zeros((64, 64)), np.array([1.0, 0.0])) == 2.0)
    h = bar.values(single_cell(0, 0), np.array([1.0, 0.0]))  # 4.45 m away
    assert np.all(h == 2.0)


def test_obstacle_within_r_min_is_unsafe() -> None:
    h = CostmapBarrier().values(single_cell(30, 31), np.zeros(2))  # centre (0.15, 0.05)
    assert h[30, 31] == pytest.approx(np.hypot(0.15, 0.05) - FilterConfig().barrier.r_min)
    assert h[30, 31] < 0


def test_moving_towards_lowers_h_and_away_raises_it() -> None:
    bar = CostmapBarrier()
    ahead, behind = single_cell(22, 31), single_cell(42, 31)
    still = bar.values(ahead, np.zeros(2))[22, 31]
    moving = bar.values(ahead, np.array([1.0, 0.0]))[22, 31]
    assert moving < still
    x = 0.95
    assert still - moving == pytest.approx(1.0 * 0.3 * x / np.hypot(x, 0.05))
    # default: the velocity term counts only where the robot closes in; the paper's signed
    # term gives a cell behind a moving robot a bonus
    assert (
        bar.values(behind, np.array([1.0, 0.0]))[42, 31] == bar.values(behind, np.zeros(2))[42, 31]
    )
    signed = CostmapBarrier(FilterConfig(barrier=Barrier(velocity_term="signed")))
    moving_behind = signed.values(behind, np.array([1.0, 0.0]))[42, 31]
    assert moving_behind > signed.values(behind, np.zeros(2))[42, 31]
    # w does not enter (unicycle: the velocity vector is (v, 0))
    np.testing.assert_array_equal(
        bar.values(ahead, np.array([1.0, 1.0])), bar.values(ahead, np.array([1.0, -1.0]))
    )


@pytest.mark.parametrize("soft", [False, True])
def test_numpy_and_torch_agree(soft: bool) -> None:
    rng = np.random.default_rng(1)
    occ = rng.random((3, 2, 64, 64))
    if not soft:
        occ = (occ > 0.9).astype(np.float64)
    vel = rng.uniform(-1, 1, (3, 2, 2))
    bar = CostmapBarrier()
    h = bar.values(occ, vel, soft=soft)
    ht = bar.values_torch(torch.tensor(occ), torch.tensor(vel), soft=soft)
    np.testing.assert_allclose(ht.numpy(), h, rtol=0, atol=1e-12)
    h32 = bar.values_torch(
        torch.tensor(occ, dtype=torch.float32), torch.tensor(vel).float(), soft=soft
    )
    np.testing.assert_allclose(h32.numpy(), h, atol=1e-5)
    assert h.shape == (3, 2, 64, 64) and h.max() <= 2.0


def test_soft_equals_hard_on_binary_maps_and_is_differentiable() -> None:
    occ = (np.random.default_rng(2).random((64, 64)) > 0.95).astype(np.float64)
    bar = CostmapBarrier()
    np.testing.assert_array_equal(bar.values(occ, [0.5, 0]), bar.values(occ, [0.5, 0], soft=True))
    p = torch.tensor(occ, requires_grad=True)
    bar.values_torch(p, torch.tensor([0.5, 0.0], dtype=torch.float64), soft=True).sum().backward()
    assert p.grad is not None and torch.any(p.grad != 0)


def test_barrier_rejects_wrong_grid() -> None:
    with pytest.raises(ValueError, match="64, 64"):
        CostmapBarrier().values(np.zeros((32, 32)), np.zeros(2))


def test_plot_barrier_writes_figure(tmp_path) -> None:
    occ = np.zeros((4, 64, 64))
    occ[-1, 10:14, 20:40] = 1
    path = tmp_path / "fig3.png"
    fig = plot_barrier(occ, [(0.0, 0.0), (1.0, 0.0)], path)
    assert path.stat().st_size > 1000 and len(fig.axes) == 3
