"""The compiled loops of :mod:`cbfqp.kernels` against the numpy expressions they replace."""

from __future__ import annotations

import numpy as np
import pytest

import cbfqp
from cbfqp import CostmapBarrier, FilterConfig, QuasiStaticModel, kernels
from cbfqp.alm import _box_excess
from cbfqp.barrier import required_next
from cbfqp.config import Condition, Objective, Solve
from cbfqp.exceptions import InputError
from cbfqp.qp import linearise, objective_vector
from cbfqp.reward import LAGRANGIAN_CAP
from cbfqp.world_model import _TAYLOR_PHI, floor_cells

RNG_SEED = 7


def _batch(seed: int, n: int, frames: int = 4, density: float = 0.06) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    costmap = (rng.random((n, frames, 64, 64)) < density).astype(np.float32)
    velocity = np.column_stack([rng.uniform(0, 1, n), rng.uniform(-1.5, 1.5, n)])
    action = np.column_stack([rng.uniform(-0.2, 1.2, n), rng.uniform(-2, 2, n)])
    return costmap, velocity, action


@pytest.mark.parametrize("distance_floor", ["moving", "all", "off"])
@pytest.mark.parametrize("unsafe_cells", ["no_worse", "paper"])
@pytest.mark.parametrize(("n", "frames"), [(1, 4), (5, 4), (3, 1)])
def test_prepare_matches_numpy(distance_floor: str, unsafe_cells: str, n: int, frames: int) -> None:
    config = FilterConfig(
        condition=Condition(distance_floor=distance_floor, unsafe_cells=unsafe_cells)
    )
    barrier = CostmapBarrier(config)
    costmap, velocity, _ = _batch(RNG_SEED + n, n, frames)
    prepared = QuasiStaticModel(config.condition.dt).prepare(costmap, velocity, barrier)
    occupied = costmap[:, -1] > config.barrier.occupancy_threshold
    robot, i, j = np.nonzero(occupied)
    np.testing.assert_array_equal(prepared.robot, robot)
    np.testing.assert_array_equal(prepared.cell, i * 64 + j)
    h = barrier.values(occupied, velocity)  # the dense eq. 6, r_max on free cells
    np.testing.assert_allclose(prepared.h, h, rtol=0, atol=1e-12)
    x, y, r, _ = barrier.cell_table[prepared.cell].T
    np.testing.assert_array_equal(prepared.x, x)
    np.testing.assert_array_equal(prepared.y, y)
    lower = (
        r
        - config.bounds.v_abs_max * (config.condition.dt + config.barrier.t_h)
        - config.barrier.r_min
    )
    considered = lower < required_next(h[robot, i, j], config)  # the robot's disc included
    np.testing.assert_array_equal(prepared.considered[robot, i, j], considered)
    assert prepared.considered.sum() == considered.sum()
    floor = floor_cells(costmap, barrier, config.condition.dt)
    rows = prepared.rows
    barrier_rows = rows.weight == 1.0
    np.testing.assert_array_equal(rows.robot[barrier_rows], robot[considered])
    np.testing.assert_array_equal(rows.cell[barrier_rows], (i * 64 + j)[considered])
    # per robot: its barrier rows, then its floor rows (the order the filter solves in)
    kind = np.where(barrier_rows, 0, 1)
    assert np.all(np.diff(rows.robot * 2 + kind) >= 0)
    if floor is None:
        assert prepared.floor is None and barrier_rows.all()
        return
    np.testing.assert_array_equal(prepared.floor.robot, floor.robot)
    np.testing.assert_array_equal(prepared.floor.cell, floor.cell)
    np.testing.assert_array_equal(prepared.floor.h, floor.h)
    np.testing.assert_array_equal(rows.cell[~barrier_rows], floor.cell)
    np.testing.assert_array_equal(rows.weight[~barrier_rows], 0.0)


@pytest.mark.parametrize(
    "dtype", [np.float32, np.float64, np.uint8, np.bool_, np.float16, ">f4", np.int16]
)
def test_prepare_takes_every_numeric_dtype(dtype: type) -> None:
    costmap, velocity, _ = _batch(3, 2)
    barrier = CostmapBarrier()
    model = QuasiStaticModel()
    want = model.prepare(costmap, velocity, barrier)
    got = model.prepare(costmap.astype(dtype), velocity, barrier)
    np.testing.assert_array_equal(got.h, want.h)
    np.testing.assert_array_equal(got.rows.cell, want.rows.cell)


@pytest.mark.parametrize("closing_only", [True, False])
def test_points_next_matches_numpy(closing_only: bool) -> None:
    rng = np.random.default_rng(RNG_SEED)
    n, p, dt, t_h, r_min = 6, 400, 0.1, 0.3, 0.3
    robot = np.sort(rng.integers(0, n, p))
    x, y = rng.uniform(-3, 3, (2, p))
    weight = (rng.random(p) < 0.8).astype(float)
    action = np.column_stack([rng.uniform(0, 1, n), rng.uniform(-1.5, 1.5, n)])
    action[0, 1] = 0.0  # the straight-line limit of the arc
    consts = kernels.robot_constants(action, dt, t_h, _TAYLOR_PHI)
    f, jac = kernels.points_next(
        robot, x, y, weight, action, dt, t_h, r_min, np.inf, 1e-9, closing_only, True, _TAYLOR_PHI
    )
    c, s, qx, qy, vth = consts.T[:5, robot]
    dx, dy = c * x + s * y - qx, c * y - s * x - qy
    rho = np.hypot(dx, dy)
    ux = dx / rho
    factor = np.maximum(ux, 0.0) if closing_only else ux
    want = rho - vth * weight * factor - r_min
    np.testing.assert_allclose(f, want, rtol=0, atol=1e-12)
    capped, _ = kernels.points_next(
        robot, x, y, weight, action, dt, t_h, r_min, 2.0, 1e-9, closing_only, False, _TAYLOR_PHI
    )
    np.testing.assert_array_equal(capped, np.minimum(f, 2.0))
    step = 1e-6  # the Jacobian against central differences of the kernel itself

    def shifted(d: np.ndarray) -> np.ndarray:
        args = (dt, t_h, r_min, np.inf, 1e-9, closing_only, False, _TAYLOR_PHI)
        return kernels.points_next(robot, x, y, weight, action + d, *args)[0]

    for k in range(2):
        d = np.zeros((n, 2))
        d[:, k] = step
        up, down = shifted(d), shifted(-d)
        smooth = np.abs(ux) > 1e-3  # away from the kink of max(u_x, 0)
        np.testing.assert_allclose(
            jac[smooth, k], ((up - down) / (2 * step))[smooth], rtol=0, atol=1e-6
        )


def test_cell_margins_and_nonfinite_flags() -> None:
    rng = np.random.default_rng(RNG_SEED)
    config = FilterConfig()
    robot = np.sort(rng.integers(0, 4, 50))
    h, h_next = rng.uniform(-0.5, 2, (2, 50))
    margin, worst = kernels.cell_margins(robot, h, h_next, 5, config.condition.alpha, True)
    np.testing.assert_array_equal(margin, h_next - required_next(h, config))
    for k in range(5):
        expect = margin[robot == k].min() if np.any(robot == k) else np.inf
        assert worst[k] == expect
    flags = np.zeros(5, dtype=bool)
    assert not kernels.flag_nonfinite(robot, h, h_next, np.zeros((0, 2)), flags)
    assert not flags.any()
    h_next[np.flatnonzero(robot == 2)[0]] = np.nan
    jac = np.zeros((50, 2))
    jac[np.flatnonzero(robot == 3)[-1], 1] = np.inf
    assert kernels.flag_nonfinite(robot, h, h_next, jac, flags)
    np.testing.assert_array_equal(flags, [False, False, True, True, False])


def test_cbf_reward_matches_numpy() -> None:
    rng = np.random.default_rng(RNG_SEED)
    config = FilterConfig()
    robot = np.sort(rng.integers(0, 6, 80))
    margin = rng.uniform(-0.3, 0.3, 80)
    margin[0] = -1e300  # capped
    nominal = rng.uniform(-2, 2, (6, 2))
    b, rew = config.bounds, config.reward
    got = kernels.cbf_reward(margin, robot, nominal, b.low, b.high, rew.gamma,
                             rew.lambda0, rew.sigma0, LAGRANGIAN_CAP)  # fmt: skip
    c = np.clip(margin, -LAGRANGIAN_CAP, 0.0)
    sum_c = np.bincount(robot, weights=c, minlength=6)
    sum_c2 = np.bincount(robot, weights=c * c, minlength=6)
    up, low = _box_excess(nominal, b, config.reward.gamma)
    lam, sigma = config.reward.lambda0, config.reward.sigma0
    value = -lam * (sum_c - up - low) + 0.5 * sigma * (sum_c2 + up**2 + low**2)
    np.testing.assert_allclose(got, -np.minimum(value, LAGRANGIAN_CAP), rtol=1e-12)
    assert np.all(np.isfinite(got)) and np.all(got <= 0.0)


def prunable(g: np.ndarray, b: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Bool ``[M]``: rows ``g [M, 2]``, ``b [M]`` (m) that hold for every action in the box
    ``[low, high]`` (``[2]`` each, m/s and rad/s) with ``eps = 0``: the pruning rule of
    :func:`cbfqp.qp.linearise`, in numpy."""
    worst = np.maximum(g * low, g * high).sum(axis=1)
    return worst <= b


@pytest.mark.parametrize("prune", [True, False])
def test_linearise_matches_numpy(prune: bool) -> None:
    rng = np.random.default_rng(RNG_SEED)
    config = FilterConfig(solve=Solve(prune=prune))
    m, n = 120, 3
    robot = np.sort(rng.integers(0, n, m))
    cell = rng.integers(0, 4096, m)
    h, h_next = rng.uniform(-0.2, 2, (2, m))
    jac = rng.normal(0, 0.5, (m, 2))
    a_lin = rng.uniform([0, -1.5], [1, 1.5], (n, 2))
    rows = linearise(robot, cell, h, h_next, jac, a_lin, config, by_robot=True)
    per_row = linearise(robot, cell, h, h_next, jac, a_lin[robot], config)
    g = -jac
    b = h_next - (jac * a_lin[robot]).sum(axis=1) - required_next(h, config)
    keep = ~prunable(g, b, config.bounds.low, config.bounds.high) if prune else np.ones(m, bool)
    for got in (rows, per_row):
        np.testing.assert_array_equal(got.robot, robot[keep])
        np.testing.assert_array_equal(got.cell, cell[keep])
        np.testing.assert_allclose(got.b, b[keep], rtol=0, atol=1e-14)
        np.testing.assert_array_equal(got.G[:, :2], g[keep])
        np.testing.assert_array_equal(got.G[:, 2], -1.0)
    one = linearise(robot, cell, h, h_next, jac, a_lin[0], config)
    b0 = h_next - jac @ a_lin[0] - required_next(h, config)
    keep0 = ~prunable(g, b0, config.bounds.low, config.bounds.high) if prune else slice(None)
    np.testing.assert_allclose(one.b, b0[keep0], rtol=0, atol=1e-14)


def test_qp_residuals_and_checks_match_numpy() -> None:
    rng = np.random.default_rng(RNG_SEED)
    P = np.diag([2.0, 0.5, 1e-3])
    q, x, zb = rng.normal(size=(3, 3))
    G = rng.normal(size=(7, 3))
    h, z = rng.normal(size=(2, 7))
    lb, ub = np.array([0.0, -1.5, 0.0]), np.array([1.0, 1.5, 1e3])
    objective, primal, dual = kernels.qp_residuals(P, q, G, h, lb, ub, x, z, zb)
    assert objective == pytest.approx(0.5 * x @ P @ x + q @ x, abs=1e-12)
    want = max(0.0, *(lb - x), *(x - ub), *(G @ x - h))
    assert primal == pytest.approx(want, abs=1e-12)
    assert dual == pytest.approx(np.abs(P @ x + q + G.T @ z + zb).max(), abs=1e-12)
    assert np.isnan(kernels.qp_residuals(P, q, G, h, lb, ub, x, np.zeros(0), np.zeros(0))[2])
    assert kernels.qp_data_error(P, q, G, h, lb, ub) == 0
    bad_q, bad_h, bad_lb = q.copy(), h.copy(), lb.copy()
    bad_q[1], bad_h[3], bad_lb[0] = np.nan, np.inf, 2.0
    assert kernels.qp_data_error(P, bad_q, G, h, lb, ub) == 1
    assert kernels.qp_data_error(P, q, G, bad_h, lb, ub) == 2
    assert kernels.qp_data_error(P, q, G, h, bad_lb, ub) == 3
    duals = np.linspace(-1.0, 2.0, 7)
    b = G @ x + np.where(np.arange(7) < 3, 0.0, 1.0)
    tight, clipped = kernels.kept_rows(G, b, tuple(x.tolist()), duals, 1e-7)
    np.testing.assert_array_equal(tight, np.arange(7) < 3)
    np.testing.assert_array_equal(clipped, np.maximum(duals, 0.0))
    assert kernels.kept_rows(G, b, tuple(x.tolist()), np.zeros(0), 1e-7)[1].shape == (0,)
    upper, lower = kernels.daqp_bounds(lb, ub, h, -1e30)
    np.testing.assert_array_equal(upper, np.concatenate([ub, h]))
    np.testing.assert_array_equal(lower, np.concatenate([lb, np.full(7, -1e30)]))


def test_filter_takes_a_big_endian_observation() -> None:
    costmap = np.zeros((4, 64, 64), ">f4")
    costmap[-1, 23, 20:44] = 1.0
    native = {"costmap": costmap.astype(np.float32), "velocity": np.array([1.0, 0.0])}
    swapped = {"costmap": costmap, "velocity": np.array([1.0, 0.0], ">f8")}
    action = np.array([1.0, 0.3])
    want = cbfqp.filter(native, action)
    got = cbfqp.filter(swapped, action.astype(">f8"))
    assert got.status == want.status == "optimal"
    np.testing.assert_array_equal(got.action, want.action)
    bad = costmap.copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(InputError, match="NaN"):
        cbfqp.filter({"costmap": bad, "velocity": np.zeros(2)}, action)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_all_finite(dtype: type) -> None:
    assert kernels.all_finite(np.zeros(0, dtype=dtype))
    info = np.finfo(dtype)
    values = np.full(1000, info.max, dtype=dtype)  # finite, and their sum would overflow
    values[::2] = info.min
    assert kernels.all_finite(values)
    for bad in (np.inf, -np.inf, np.nan):
        for at in (0, 999):
            broken = values.copy()
            broken[at] = bad
            assert not kernels.all_finite(broken)


def test_box_inputs_and_objective_match_numpy() -> None:
    rng = np.random.default_rng(RNG_SEED)
    config = FilterConfig()
    low, high = config.bounds.low, config.bounds.high
    raw = rng.uniform(-2, 2, (9, 2))
    measured = rng.uniform(-2, 2, (9, 2))
    raw[0], measured[0] = (0.5, 0.1), (0.3, -0.2)  # inside the box: unchanged, not flagged
    maps = (rng.random((9, 3, 64 * 64)) < 0.02).astype(np.float32)
    inner = np.flatnonzero(CostmapBarrier(config).r.ravel() <= config.barrier.robot_radius)
    maps[:, -1, inner] = 0.0
    maps[2, -1, inner[3]] = 1.0  # contact in the last frame
    maps[3, 0, inner[3]] = 1.0  # an earlier frame: no contact
    nonfinite, nominal, projected, velocity, clipped, contact = kernels.box_inputs(
        raw, measured, low, high, maps, inner, config.barrier.occupancy_threshold
    )
    assert nonfinite == 0
    np.testing.assert_array_equal(nominal, np.clip(raw, low, high))
    np.testing.assert_array_equal(velocity, np.clip(measured, low, high))
    np.testing.assert_array_equal(projected, (np.clip(raw, low, high) != raw).any(axis=1))
    np.testing.assert_array_equal(clipped, (np.clip(measured, low, high) != measured).any(axis=1))
    assert not projected[0] and not clipped[0] and projected[1:].any()
    np.testing.assert_array_equal(contact, np.arange(9) == 2)
    slack = rng.uniform(0, 1, 9)
    weights = np.asarray(config.objective.action_weights)
    d = (velocity - nominal) * weights
    expected = (d * d).sum(axis=1) + (
        config.objective.slack_weight + config.objective.slack_quadratic * slack
    ) * slack
    objective = kernels.weighted_objective(
        velocity,
        nominal,
        weights,
        slack,
        config.objective.slack_weight,
        config.objective.slack_quadratic,
    )
    np.testing.assert_array_equal(objective, expected)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_box_inputs_names_the_first_nonfinite_input(dtype: type) -> None:
    config = FilterConfig()
    low, high = config.bounds.low, config.bounds.high
    inner = np.flatnonzero(CostmapBarrier(config).r.ravel() <= config.barrier.robot_radius)

    def code(maps: np.ndarray, measured: np.ndarray, raw: np.ndarray) -> int:
        return kernels.box_inputs(raw, measured, low, high, maps, inner, 0.5)[0]

    maps, pair = np.zeros((3, 4, 64 * 64), dtype=dtype), np.zeros((3, 2))
    assert code(maps, pair, pair) == 0
    for bad in (np.nan, np.inf, -np.inf):
        for frame in (0, 3):  # every frame is checked, not only the last
            broken = maps.copy()
            broken[2, frame, 4095] = bad
            assert code(broken, pair, pair) == 1
        broken_pair = pair.copy()
        broken_pair[1, 1] = bad
        assert code(maps, broken_pair, pair) == 2
        assert code(maps, pair, broken_pair) == 3
        assert code(maps, broken_pair, broken_pair) == 2  # the velocity is named first
    strided = np.zeros((3, 4, 2 * 64 * 64), dtype=dtype)[:, :, ::2]  # not contiguous
    strided[0, 1, 7] = np.nan
    assert code(strided, pair, pair) == 1
    assert code(np.zeros((3, 4, 64 * 64), dtype=np.uint8), pair, pair) == 0


def test_any_at() -> None:
    flags = np.arange(6) == 4
    assert not kernels.any_at(flags, np.zeros(0, dtype=np.int64))
    assert not kernels.any_at(flags, np.array([0, 1, 5, 3]))
    assert kernels.any_at(flags, np.array([0, 4]))


def test_objective_vector_matches_numpy() -> None:
    config = FilterConfig(objective=Objective(action_weights=(1.0, 0.3), slack_weight=50.0))
    nominal = np.random.default_rng(RNG_SEED).uniform(-1, 1, (6, 2))
    expected = np.column_stack(
        [-2.0 * 1.0 * 1.0 * nominal[:, 0], -2.0 * 0.3 * 0.3 * nominal[:, 1], np.full(6, 50.0)]
    )
    np.testing.assert_array_equal(objective_vector(nominal, config), expected)
    np.testing.assert_array_equal(objective_vector(nominal[2], config), expected[2])
    assert objective_vector(nominal[2], config).shape == (3,)
