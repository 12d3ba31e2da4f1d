"""The dense ``[N, H, W]`` outputs of :class:`FilterResult`: computed on first read, with the
values of an eager computation (random batches, fallback robots, non-finite predictions)."""

from __future__ import annotations

import dataclasses
import pickle
from typing import Any

import numpy as np
import pytest

from cbfqp import (
    CostmapBarrier,
    FilterConfig,
    FilterResult,
    QuasiStaticModel,
    SafetyFilter,
    presets,
)
from cbfqp.barrier import required_next
from cbfqp.config import Barrier, Condition, Solve
from cbfqp.exceptions import SolverFailedError
from cbfqp.world_model import BarrierPrediction

CFG = FilterConfig()
DENSE = ("h", "h_next", "margin", "considered", "active", "duals")
FIELDS = (
    "action", "nominal", "projected", "velocity_clipped", "contact", "status", "slack", *DENSE,
    "objective", "r_c", "solver", "solve_time_s", "iterations", "primal_residual",
    "dual_residual", "num_rows", "filter_time_s",
)  # fmt: skip


def random_batch(seed: int, n: int) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """``n`` robots on random maps (velocities and nominal actions partly outside the box)."""
    rng = np.random.default_rng(seed)
    costmap = (rng.random((n, 4, 64, 64)) < rng.uniform(0.01, 0.05)).astype(np.float32)
    costmap[:, :3] *= rng.random((n, 3, 64, 64)) < 0.5  # some cells are "moving"
    velocity = np.column_stack([rng.uniform(-0.5, 1.5, n), rng.uniform(-2, 2, n)])
    action = np.column_stack([rng.uniform(-0.2, 1.2, n), rng.uniform(-2, 2, n)])
    return {"costmap": costmap, "velocity": velocity.astype(np.float32)}, action


def wall_pair() -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Two robots driving at a wall 0.45 m ahead: both need a QP."""
    costmap = np.zeros((2, 4, 64, 64), np.float32)
    costmap[:, -1, 27, 20:44] = 1.0
    velocity = np.array([[1.0, 0.0], [1.0, 0.0]], np.float32)
    return {"costmap": costmap, "velocity": velocity}, np.array([[1.0, 0.0], [1.0, 0.0]])


class CountingModel(QuasiStaticModel):
    """The quasi-static model, counting its dense predictions."""

    def __init__(self) -> None:
        super().__init__(CFG.condition.dt)
        self.dense_calls = 0

    def predict(self, prepared: Any, action: np.ndarray, *, jacobian: bool = True) -> Any:
        self.dense_calls += 1
        return super().predict(prepared, action, jacobian=jacobian)


class OffNominalNaN(QuasiStaticModel):
    """NaN in ``h_next`` of robot 0 wherever its ``v < 0.9`` (fast path and dense alike)."""

    def __init__(self) -> None:
        super().__init__(CFG.condition.dt)

    def predict(self, prepared: Any, action: np.ndarray, *, jacobian: bool = True) -> Any:
        pred = super().predict(prepared, action, jacobian=jacobian)
        if action[0, 0] >= 0.9:
            return pred
        h_next = pred.h_next.copy()
        h_next[0] = np.nan
        return dataclasses.replace(pred, h_next=h_next)

    def predict_cells(self, prepared: Any, action: np.ndarray, *, jacobian: bool = True) -> Any:
        cells = super().predict_cells(prepared, action, jacobian=jacobian)
        if action[0, 0] >= 0.9:
            return cells
        return dataclasses.replace(cells, h_next=np.where(cells.robot == 0, np.nan, cells.h_next))


class DenseOnly:
    """A model with ``prepare`` / ``predict`` only, NaN in ``h_next`` of robot 0 off nominal."""

    def __init__(self) -> None:
        self.inner = OffNominalNaN()

    def prepare(self, costmap: np.ndarray, velocity: np.ndarray, barrier: CostmapBarrier) -> Any:
        return self.inner.prepare(costmap, velocity, barrier)

    def predict(
        self, prepared: Any, action: np.ndarray, *, jacobian: bool = True
    ) -> BarrierPrediction:
        return self.inner.predict(prepared, action, jacobian=jacobian)


def eager(
    result: FilterResult, obs: dict[str, np.ndarray], model: Any, config: FilterConfig = CFG
) -> dict[str, np.ndarray]:
    """``h``, ``h_next``, ``margin`` and ``considered`` computed from their definitions: one
    dense prediction at the safe action, non-finite entries read ``r_max``."""
    barrier = CostmapBarrier(config)
    velocity = np.clip(obs["velocity"], config.bounds.low, config.bounds.high)
    prepared = model.prepare(obs["costmap"], velocity.astype(np.float64), barrier)
    pred = model.predict(prepared, np.asarray(result.action), jacobian=False)
    h = np.where(np.isfinite(pred.h), pred.h, config.barrier.r_max)
    h_next = np.where(np.isfinite(pred.h_next), pred.h_next, config.barrier.r_max)
    return {"h": h, "h_next": h_next, "margin": h_next - required_next(h, config),
            "considered": pred.considered}  # fmt: skip


def read_now_and_later(
    config: FilterConfig, model: Any, obs: dict[str, np.ndarray], action: np.ndarray
) -> tuple[FilterResult, dict[str, np.ndarray], dict[str, np.ndarray]]:
    """One result whose dense fields are read at once, and those of an identical call read only
    after the filter has run on other inputs."""
    flt = SafetyFilter(config, world_model=model)
    now = flt(obs, action)
    read_now = {name: getattr(now, name) for name in DENSE}
    later = flt(obs, action)
    for seed in range(3):
        flt(*random_batch(100 + seed, 3))
    read_later = {name: getattr(later, name) for name in DENSE}
    assert later.status == now.status
    np.testing.assert_array_equal(later.action, now.action)
    return later, read_now, read_later


@pytest.mark.parametrize(
    ("config", "seed"),
    [
        (FilterConfig(solve=Solve(relinearize_rounds=0)), 0),
        (FilterConfig(), 1),
        (presets.paper(), 2),
        (FilterConfig(solve=Solve(stop_check=False, relinearize_rounds=0)), 3),
        (
            FilterConfig(
                condition=Condition(distance_floor="all"), barrier=Barrier(velocity_term="signed")
            ),
            4,
        ),
    ],
)
def test_lazy_dense_outputs_equal_eager_ones_on_random_batches(
    config: FilterConfig, seed: int
) -> None:
    obs, action = random_batch(seed, 8)
    result, now, later = read_now_and_later(
        config, QuasiStaticModel(config.condition.dt), obs, action
    )
    assert set(result.status) - {"unchanged"}  # some robots had a QP
    reference = eager(result, obs, QuasiStaticModel(config.condition.dt), config)
    for name in DENSE:
        assert now[name].shape == (8, 64, 64)
        np.testing.assert_array_equal(later[name], now[name], err_msg=name)
    for name, value in reference.items():
        np.testing.assert_array_equal(now[name], value, err_msg=name)
    unchanged = np.array([s == "unchanged" for s in result.status])
    assert now["active"][~unchanged].any() and not now["active"][unchanged].any()
    assert not now["duals"][unchanged].any() and (now["duals"] >= 0).all()


def test_lazy_dense_outputs_of_fallback_robots(route_solves: Any) -> None:
    def failing(name: str, solve: Any) -> Any:
        raise SolverFailedError(name, "forced")

    route_solves(failing)
    obs, action = random_batch(5, 8)
    result, now, later = read_now_and_later(CFG, QuasiStaticModel(CFG.condition.dt), obs, action)
    fallback = np.array([s == "fallback" for s in result.status])
    assert fallback.any() and {"unchanged", "fallback"} >= set(result.status)
    np.testing.assert_array_equal(result.action[fallback, 0], 0.0)  # the stop action
    reference = eager(result, obs, QuasiStaticModel(CFG.condition.dt))
    for name in DENSE:
        np.testing.assert_array_equal(later[name], now[name], err_msg=name)
    for name, value in reference.items():
        np.testing.assert_array_equal(now[name], value, err_msg=name)
    assert not now["active"].any() and not now["duals"].any()


@pytest.mark.parametrize("model", [OffNominalNaN(), DenseOnly()], ids=["fast_path", "dense"])
def test_nonfinite_at_the_safe_action_falls_back_and_reads_r_max(model: Any) -> None:
    # rounds 0 and no stop check: the QP solution is first predicted after the rounds
    config = FilterConfig(solve=Solve(relinearize_rounds=0, stop_check=False))
    obs, action = wall_pair()
    result, now, later = read_now_and_later(config, model, obs, action)
    assert result.status[0] == "fallback" and result.num_rows[0] == 0
    np.testing.assert_array_equal(result.action[0], [0.0, 0.0])
    alone = SafetyFilter(config)({k: v[1] for k, v in obs.items()}, action[1])
    assert result.status[1] == alone.status == "optimal"
    np.testing.assert_array_equal(result.action[1], alone.action)
    reference = eager(result, obs, model, config)
    for name in DENSE:
        np.testing.assert_array_equal(later[name], now[name], err_msg=name)
    for name, value in reference.items():
        np.testing.assert_array_equal(now[name], value, err_msg=name)
    assert np.isfinite(now["h_next"]).all() and (now["h_next"][0] == CFG.barrier.r_max).all()
    assert not now["active"][0].any() and now["active"][1].any()


def test_dense_outputs_are_predicted_on_first_read_only() -> None:
    model = CountingModel()
    flt = SafetyFilter(world_model=model)
    obs, action = wall_pair()
    result = flt(obs, action)
    assert result.status == ["optimal", "optimal"] and result.r_c.shape == (2,)
    assert model.dense_calls == 0
    assert result.margin.shape == (2, 64, 64) and model.dense_calls == 1
    for name in DENSE:
        assert getattr(result, name).shape == (2, 64, 64)
    assert model.dense_calls == 1
    single = flt({k: v[0] for k, v in obs.items()}, action[0])
    assert model.dense_calls == 1
    for name in DENSE:  # unbatched: [H, W], the values of the batch's robot 0
        np.testing.assert_array_equal(getattr(single, name), getattr(result, name)[0])
    assert model.dense_calls == 2


def test_result_fields_copies_and_pickling() -> None:
    obs, action = wall_pair()
    result = SafetyFilter()(obs, action)
    assert tuple(f.name for f in dataclasses.fields(FilterResult)) == FIELDS
    loaded = pickle.loads(pickle.dumps(result))
    moved = dataclasses.replace(result, action=np.zeros((2, 2)))
    for name in FIELDS[:-1]:
        np.testing.assert_array_equal(getattr(loaded, name), getattr(result, name))
    for name in DENSE:
        np.testing.assert_array_equal(getattr(moved, name), getattr(result, name))
    eager_fields = {f.name: getattr(result, f.name) for f in dataclasses.fields(result)}
    built = FilterResult(**eager_fields)  # the dense fields given as arrays
    assert built.h is result.h
    with pytest.raises(dataclasses.FrozenInstanceError):
        result.h = result.h_next  # type: ignore[misc]
