"""Filter hardening: non-finite predictions, measured velocity outside the box, empty batches,
finite ``r_c`` for huge nominal actions, and occupied cells inside the robot's own disc (the
contact rule)."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest

import cbfqp
from cbfqp import CostmapBarrier, FilterConfig, FilterResult, QuasiStaticModel, SafetyFilter
from cbfqp.config import Barrier, Condition, Solve
from cbfqp.reward import cbf_reward_cells
from cbfqp.world_model import BarrierPrediction, unicycle_arc

CFG = FilterConfig()
WALL_ROW = 27  # cell centres at x = (32 - 27 - 0.5) * 0.1 = 0.45 m ahead (cbfqp.grid)
INNER = (31, 31)  # cell centre (0.05, 0.05) m: inside the 0.2 m robot disc


def wall(inner_cell: bool = False) -> np.ndarray:
    """``[4, 64, 64]`` costmap: a wall 0.45 m ahead (columns 20..43) in the last frame."""
    costmap = np.zeros((4, 64, 64), np.float32)
    costmap[-1, WALL_ROW, 20:44] = 1.0
    if inner_cell:
        costmap[-1, INNER[0], INNER[1]] = 1.0
    return costmap


def obs_for(costmap: np.ndarray, velocity: Any) -> dict[str, np.ndarray]:
    return {"costmap": costmap, "velocity": np.asarray(velocity, np.float32)}


def assert_no_nan(result: FilterResult) -> None:
    for f in dataclasses.fields(result):
        value = np.asarray(getattr(result, f.name))
        if value.dtype.kind == "f":
            assert np.isfinite(value).all(), f.name


class CorruptModel:
    """A dense-only world model (``prepare`` / ``predict``): the quasi-static model with NaN
    written into ``field`` of robot ``robot`` wherever ``when(action of that robot)`` holds."""

    def __init__(self, robot: int, field: str = "h_next", when: Any = None) -> None:
        self.inner = QuasiStaticModel(CFG.condition.dt)
        self.robot, self.field = robot, field
        self.when = when if when is not None else (lambda a: True)

    def prepare(self, costmap: np.ndarray, velocity: np.ndarray, barrier: CostmapBarrier) -> Any:
        return self.inner.prepare(costmap, velocity, barrier)

    def predict(
        self, prepared: Any, action: np.ndarray, *, jacobian: bool = True
    ) -> BarrierPrediction:
        pred = self.inner.predict(prepared, action, jacobian=jacobian)
        value = getattr(pred, self.field)
        if value is None or not self.when(action[self.robot]):
            return pred
        value = value.copy()
        value[self.robot] = np.nan
        return dataclasses.replace(pred, **{self.field: value})


class CorruptCellsModel(QuasiStaticModel):
    """The fast path (``predict_cells``) with NaN in ``h_next`` of robot ``robot``'s cells."""

    def __init__(self, robot: int) -> None:
        super().__init__(CFG.condition.dt)
        self.robot = robot

    def predict_cells(self, prepared: Any, action: np.ndarray, *, jacobian: bool = True) -> Any:
        cells = super().predict_cells(prepared, action, jacobian=jacobian)
        h_next = np.where(cells.robot == self.robot, np.nan, cells.h_next)
        return dataclasses.replace(cells, h_next=h_next)


def two_walls() -> tuple[dict[str, np.ndarray], np.ndarray]:
    costmap = np.stack([wall(), wall()])
    return obs_for(costmap, [[1.0, 0.0], [1.0, 0.0]]), np.array([[1.0, 0.0], [1.0, 0.0]])


# ---------------------------------------------------------------- 1. non-finite predictions


@pytest.mark.parametrize(
    ("model", "config"),
    [
        (CorruptModel(0), CFG),  # NaN at every action, the nominal one included
        (CorruptModel(0, "jacobian"), CFG),  # only the Jacobian of the linearisation
        (CorruptModel(0, when=lambda a: a[0] < 0.9), CFG),  # only away from the nominal
        # ... and at a QP solution seen first by the final dense prediction
        (
            CorruptModel(0, when=lambda a: a[0] < 0.9),
            FilterConfig(solve=Solve(relinearize_rounds=0, stop_check=False)),
        ),
        (CorruptCellsModel(0), CFG),  # the predict_cells fast path
    ],
    ids=["h_next", "jacobian", "off_nominal", "final_dense", "fast_path"],
)
def test_nonfinite_prediction_falls_back_for_that_robot_only(
    model: Any, config: FilterConfig
) -> None:
    obs, action = two_walls()
    result = SafetyFilter(config, world_model=model)(obs, action)
    assert result.status[0] == "fallback"
    np.testing.assert_array_equal(result.action[0], [0.0, 0.0])  # (clip(0), clip(w_nom))
    assert result.slack[0] == 0.0 and result.solver[0] == "" and result.num_rows[0] == 0
    assert not result.active[0].any() and not result.duals[0].any()
    assert_no_nan(result)
    # robot 1 is filtered as if alone with the clean model
    alone = SafetyFilter(config)(obs_for(wall(), [1.0, 0.0]), [1.0, 0.0])
    assert result.status[1] == alone.status and alone.status not in ("unchanged", "fallback")
    np.testing.assert_allclose(result.action[1], alone.action, atol=1e-9)


def test_nonfinite_dense_entries_off_the_considered_cells_are_danger() -> None:
    model = CorruptModel(0)  # NaN everywhere in h_next, but the map is empty: nothing considered
    result = SafetyFilter(world_model=model)(obs_for(np.zeros((4, 64, 64)), [0.5, 0.0]), [1, 0])
    assert result.status == "fallback"  # a model that fails is not free space
    np.testing.assert_array_equal(result.action, [0.0, 0.0])
    np.testing.assert_array_equal(result.h_next, CFG.barrier.r_max)
    assert_no_nan(result)


# ---------------------------------------------------------- 2. measured velocity off the box


@pytest.mark.parametrize("config", [CFG, FilterConfig(condition=Condition(distance_floor="off"))])
def test_measured_speed_above_v_max_is_clipped(config: FilterConfig) -> None:
    flt = SafetyFilter(config)
    at_max = flt(obs_for(wall(), [1.0, 0.0]), [1.0, 0.0])
    above = flt(obs_for(wall(), [2.0, 0.0]), [1.0, 0.0])
    assert above.velocity_clipped and not at_max.velocity_clipped
    assert above.status != "unchanged"  # unclipped, v0 = 2 loosened the condition
    np.testing.assert_array_equal(above.action, at_max.action)
    np.testing.assert_array_equal(above.h, at_max.h)


def test_negative_measured_speed_is_treated_as_rest() -> None:
    flt = SafetyFilter()
    rest = flt(obs_for(wall(), [0.0, 0.0]), [1.0, 0.0])
    backwards = flt(obs_for(wall(), [-0.5, 0.0]), [1.0, 0.0])
    assert backwards.velocity_clipped and not rest.velocity_clipped
    np.testing.assert_array_equal(backwards.action, rest.action)
    x, y = CostmapBarrier().x[WALL_ROW, 31], CostmapBarrier().y[WALL_ROW, 31]
    assert backwards.h[WALL_ROW, 31] == pytest.approx(np.hypot(x, y) - CFG.barrier.r_min)  # at rest


def test_velocity_clipped_flags_each_robot_of_a_batch() -> None:
    costmap = np.stack([wall()] * 4)
    velocity = [[0.5, 0.0], [0.5, 3.0], [1.0 + 1e-6, 0.0], [1.0, -1.5]]
    result = cbfqp.filter(obs_for(costmap, velocity), np.tile([1.0, 0.0], (4, 1)))
    np.testing.assert_array_equal(result.velocity_clipped, [False, True, True, False])


# ----------------------------------------------------------------------- 3. empty batch


def test_empty_batch_gives_an_empty_batched_result() -> None:
    obs = {"costmap": np.zeros((0, 4, 64, 64)), "velocity": np.zeros((0, 2))}
    result = cbfqp.filter(obs, np.zeros((0, 2)))
    for f in dataclasses.fields(result):
        value = getattr(result, f.name)
        if f.name == "filter_time_s":
            assert isinstance(value, float) and value >= 0.0
        else:
            assert len(value) == 0, f.name
            if isinstance(value, np.ndarray):
                assert value.shape[0] == 0, f.name
    assert result.h.shape == (0, 64, 64) and result.action.shape == (0, 2)
    assert result.intervened.shape == (0,)


# --------------------------------------------------------------------- 4. finite r_c


def test_huge_nominal_gives_a_finite_r_c() -> None:
    result = cbfqp.filter(obs_for(wall(), [1.0, 0.0]), [1e200, -1e200])
    assert np.isfinite(result.r_c) and result.r_c < 0.0
    assert result.r_c == -1e12  # the documented cap of L0
    assert CFG.bounds.contains(result.action) and result.projected
    assert_no_nan(result)


def test_huge_nominal_next_to_a_normal_one() -> None:
    costmap = np.stack([wall(), wall()])
    obs = obs_for(costmap, [[1.0, 0.0], [1.0, 0.0]])
    result = cbfqp.filter(obs, np.array([[1e200, 0.0], [0.8, 0.2]]))
    alone = cbfqp.filter(obs_for(wall(), [1.0, 0.0]), [0.8, 0.2])
    assert np.isfinite(result.r_c).all() and result.r_c[0] < result.r_c[1] < 0.0
    assert result.r_c[1] == pytest.approx(alone.r_c, rel=1e-12)
    np.testing.assert_allclose(result.action[1], alone.action, atol=1e-12)
    assert CFG.bounds.contains(result.action).all()


def test_cbf_reward_stays_finite_for_huge_margins() -> None:
    margin = np.full(64 * 64, -1e200)
    robot = np.zeros(margin.size, dtype=np.intp)
    value = cbf_reward_cells(margin, robot, np.zeros((1, 2)), CFG)
    assert value.tolist() == [-1e12]


# ------------------------------------------------------------ 5. cells inside the robot


def test_robot_radius_is_validated() -> None:
    assert CFG.barrier.robot_radius == 0.2
    for bad in (0.0, -0.1, float("nan")):
        with pytest.raises(ValueError, match=r"^Barrier\.robot_radius must be"):
            FilterConfig(barrier=Barrier(robot_radius=bad))


def _distance_after(cell: tuple[int, int], action: np.ndarray) -> tuple[float, float]:
    """(now, after one step of ``action``) robot-centre distance (m) of ``cell``'s centre."""
    x, y = CFG.barrier.grid.cell_centers()
    px, py, *_ = unicycle_arc(action[0], action[1], CFG.condition.dt)
    d = np.array([x[cell], y[cell]])
    return float(np.hypot(*d)), float(np.hypot(*(d - [float(px), float(py)])))


def test_cell_inside_the_robot_is_reported_and_may_not_come_closer() -> None:
    flt = SafetyFilter()
    touching = flt(obs_for(wall(inner_cell=True), [1.0, 0.0]), [1.0, 0.0])
    assert touching.contact and touching.status != "fallback"
    assert touching.considered[INNER] and touching.h[INNER] < 0.0
    now, after = _distance_after(INNER, touching.action)
    assert after >= now - CFG.solve.feasibility_tol  # the contact rule: no closer than it is


def test_quasi_static_model_gives_cells_inside_the_robot_a_floor_row() -> None:
    costmap = wall(inner_cell=True)[None]
    prepared = QuasiStaticModel().prepare(costmap, np.array([[1.0, 0.0]]), CostmapBarrier())
    inner = INNER[0] * 64 + INNER[1]
    assert prepared.considered[0][INNER] and prepared.considered[0, WALL_ROW].any()
    assert prepared.floor is not None and inner in prepared.floor.cell.tolist()


class DenseOnlyModel:
    """The quasi-static model through the dense protocol alone (no ``predict_cells``)."""

    def __init__(self) -> None:
        self.inner = QuasiStaticModel(CFG.condition.dt)

    def prepare(self, costmap: np.ndarray, velocity: np.ndarray, barrier: CostmapBarrier) -> Any:
        return self.inner.prepare(costmap, velocity, barrier)

    def predict(
        self, prepared: Any, action: np.ndarray, *, jacobian: bool = True
    ) -> BarrierPrediction:
        return self.inner.predict(prepared, action, jacobian=jacobian)


def test_dense_only_models_get_the_contact_rule_too() -> None:
    obs = obs_for(wall(inner_cell=True), [1.0, 0.0])
    fast = SafetyFilter()(obs, [1.0, 0.0])
    dense = SafetyFilter(world_model=DenseOnlyModel())(obs, [1.0, 0.0])
    assert dense.contact and dense.considered[INNER]
    assert dense.status == fast.status
    np.testing.assert_allclose(dense.action, fast.action, atol=1e-9)


def _fields(result: FilterResult) -> dict[str, Any]:
    """Every field of ``result`` but the wall times, the dense grids computed."""
    return {
        f.name: getattr(result, f.name)
        for f in dataclasses.fields(result)
        if f.name not in ("filter_time_s", "solve_time_s")
    }


@pytest.mark.parametrize(
    "model",
    [None, CorruptModel(1), CorruptCellsModel(1)],
    ids=["quasi_static", "dense_only_nonfinite", "fast_path_nonfinite"],
)
def test_one_filter_serves_several_threads_at_once(model: Any) -> None:
    from concurrent.futures import ThreadPoolExecutor

    flt = SafetyFilter(CFG, world_model=model)
    rng = np.random.default_rng(7)
    calls = []
    for n in (2, 5, 8, 3, 6, 4):  # batches of different sizes: per-call state of each size
        costmap = (rng.random((n, 4, 64, 64)) < 0.03).astype(np.float32)
        costmap[:, -1, WALL_ROW, 24:40] = 1.0
        velocity = np.column_stack([rng.uniform(0, 1, n), rng.uniform(-1, 1, n)])
        action = np.column_stack([rng.uniform(0, 1.2, n), rng.uniform(-1, 1, n)])
        calls.append(({"costmap": costmap, "velocity": velocity}, action))
    serial = [_fields(flt(obs, action)) for obs, action in calls]
    order = list(range(len(calls))) * 4
    with ThreadPoolExecutor(max_workers=6) as pool:
        threaded = list(pool.map(lambda i: _fields(flt(*calls[i])), order))
    for i, fields in zip(order, threaded, strict=True):
        for name, value in serial[i].items():
            np.testing.assert_array_equal(fields[name], value, err_msg=name)
