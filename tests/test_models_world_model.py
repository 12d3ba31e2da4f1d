"""Deep world model: network, barrier, Jacobians, protocol, checkpoints (fast, 1 torch thread)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from cbfqp.barrier import CostmapBarrier
from cbfqp.world_model import (
    BarrierPrediction,
    CellWorldModel,
    QuasiStaticModel,
    WorldModel,
    floor_cells,
)
from models.world.geometry import smooth_barrier_torch
from models.world.world_model import (
    CHECKPOINT_FORMAT,
    ActionFreeWorldModel,
    ActionInputWorldModel,
    CheckpointError,
    DeepWorldModel,
    NetConfig,
    WorldNet,
    load_checkpoint,
    save_checkpoint,
)

torch.set_num_threads(1)
N = 3


@pytest.fixture
def batch() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    costmap = (rng.random((N, 4, 64, 64)) < 0.03).astype(np.float32)
    velocity = rng.uniform([0, -1], [1, 1], (N, 2)).astype(np.float32)
    action = np.stack([rng.uniform(0.1, 1, N), rng.uniform(-1.5, 1.5, N)], axis=1)
    action[0, 1] = 0.0  # straight-line branch of the arc
    return costmap, velocity, action


def _model(variant: str, dtype: torch.dtype = torch.float32, **kw: object) -> DeepWorldModel:
    torch.manual_seed(0)
    return DeepWorldModel(WorldNet(NetConfig(variant=variant)).to(dtype), **kw)


def test_each_variant_has_its_class() -> None:
    net_a, net_b = (WorldNet(NetConfig(variant=v)) for v in ("a", "b"))
    a, b = DeepWorldModel(net_a, resample=True), DeepWorldModel(net_b, reference="raw")
    assert type(a) is ActionInputWorldModel and a.resample and not a.analytic_jacobian
    assert type(b) is ActionFreeWorldModel and b.reference == "raw" and b.analytic_jacobian
    assert isinstance(a, DeepWorldModel) and isinstance(b, DeepWorldModel)
    assert type(ActionFreeWorldModel(net_b)) is ActionFreeWorldModel
    with pytest.raises(ValueError, match="variant 'a'"):
        ActionFreeWorldModel(net_a)
    with pytest.raises(TypeError, match="resample"):
        DeepWorldModel(net_b, resample=True)  # variant b has no second warp


@pytest.mark.parametrize("variant", ["a", "b"])
def test_shapes_and_protocol(variant: str, batch: tuple) -> None:
    costmap, velocity, action = batch
    model = _model(variant)
    assert isinstance(model, WorldModel)
    logits, v_next = model.net(
        torch.from_numpy(costmap),
        torch.from_numpy(velocity),
        torch.from_numpy(action).float() if variant == "a" else None,
    )
    assert logits.shape == (N, 64, 64)
    assert (v_next is None) == (variant == "b")
    pred = model.predict(model.prepare(costmap, velocity, CostmapBarrier()), action)
    assert isinstance(pred, BarrierPrediction)
    for arr in (pred.h, pred.h_next, pred.considered):
        assert arr.shape == (N, 64, 64)
    assert pred.jacobian.shape == (N, 64, 64, 2)
    assert pred.considered.dtype == bool
    assert np.all(pred.h_next <= 2.0 + 1e-9) and np.all(np.isfinite(pred.jacobian))


def test_gradient_flows_to_action(batch: tuple) -> None:
    costmap, velocity, action = batch
    model = _model("a")
    a = torch.from_numpy(action).float().requires_grad_(True)
    h_next = model.h_next_torch(
        torch.from_numpy(costmap), torch.from_numpy(velocity), a, CostmapBarrier().config
    )
    h_next.sum().backward()
    assert a.grad is not None and torch.all(a.grad.abs().sum(dim=1) > 0)


@pytest.mark.parametrize(("variant", "resample"), [("a", False), ("a", True), ("b", False)])
def test_jacobian_matches_finite_differences(variant: str, resample: bool, batch: tuple) -> None:
    costmap, velocity, action = batch
    model = _model(variant, torch.float64, **({"resample": resample} if resample else {}))
    prepared = model.prepare(costmap, velocity, CostmapBarrier())
    pred = model.predict(prepared, action)
    r_max = prepared.config.barrier.r_max
    for k in range(2):
        e = np.zeros(2)
        e[k] = 1e-6
        hp = model.predict(prepared, action + e, jacobian=False).h_next
        hm = model.predict(prepared, action - e, jacobian=False).h_next
        fd = (hp - hm) / 2e-6
        # b reports the Jacobian of the uncapped barrier: compare below the cap (a: capped too)
        mask = (hp < r_max - 1e-6) & (hm < r_max - 1e-6)
        if resample:  # bilinear warps have kinks on grid alignment, hit exactly by w = 0
            mask[0] = False
        err = np.abs(fd - pred.jacobian[..., k])[mask]
        assert mask.sum() > 50
        assert np.percentile(err, 99) < 1e-5, err.max()


def test_smooth_barrier_is_costmap_barrier_on_binary_maps(batch: tuple) -> None:
    costmap, velocity, _ = batch
    barrier = CostmapBarrier()
    x, y = (torch.from_numpy(g) for g in barrier.config.barrier.grid.cell_centers())
    v = torch.from_numpy(velocity[:, 0]).double()
    occ = costmap[:, -1]
    smooth = smooth_barrier_torch(torch.from_numpy(occ).double(), x, y, v, barrier.config)
    np.testing.assert_allclose(smooth.numpy(), barrier.values(occ, velocity), atol=1e-6)
    p = np.random.default_rng(1).random(occ.shape)
    smooth = smooth_barrier_torch(torch.from_numpy(p), x, y, v, barrier.config)
    np.testing.assert_allclose(smooth.numpy(), barrier.values(p, velocity, soft=True), atol=1e-6)


def test_variant_b_with_binary_prediction_is_quasi_static(batch: tuple) -> None:
    costmap, velocity, action = batch
    barrier = CostmapBarrier()
    model = _model("b", reference="raw", p_min=0.5)
    prepared = model.prepare(costmap, velocity, barrier)
    # replace the prediction by the current map: p = 1 on its occupied cells
    prepared.cells = QuasiStaticModel().prepare(costmap, velocity, barrier)
    prepared.p_cells = np.ones(len(prepared.cells.robot))
    ours = model.predict(prepared, action)
    qs = QuasiStaticModel().predict(prepared.cells, action)
    np.testing.assert_allclose(ours.h_next, qs.h_next, atol=1e-12)
    np.testing.assert_allclose(ours.jacobian, qs.jacobian, atol=1e-12)


def test_reference_modes(batch: tuple) -> None:
    costmap, velocity, action = batch
    barrier = CostmapBarrier()
    occ = costmap[:, -1] > 0.5
    preds = {}
    for ref in ("nearest", "raw", "softmin"):
        model = _model("b", reference=ref)
        preds[ref] = model.predict(model.prepare(costmap, velocity, barrier), action)
    h_now = barrier.values(costmap[:, -1], velocity)
    np.testing.assert_allclose(preds["nearest"].h[occ], h_now[occ])  # occupied: itself
    np.testing.assert_allclose(preds["raw"].h, h_now)
    assert np.all(preds["nearest"].h <= preds["raw"].h + 1e-12)
    soft = preds["softmin"]
    assert np.all(soft.considered.sum(axis=(1, 2)) <= 1)
    assert np.all(soft.h_next.min(axis=(1, 2)) <= preds["raw"].h_next.min(axis=(1, 2)) + 1e-9)
    with pytest.raises(ValueError, match="reference"):
        _model("b", reference="bogus")


def test_nearest_reference_matches_a_distance_transform(batch: tuple) -> None:
    """Every free cell within match_radius of an occupied cell takes h of an occupied cell at
    the Euclidean-distance-transform distance; the others keep their own h."""
    from scipy import ndimage

    costmap, velocity, _ = batch
    barrier = CostmapBarrier()
    model = _model("b", reference="nearest")
    occ = costmap[:, -1] > 0.5
    free = np.random.default_rng(2).random(occ.shape) < 0.3
    free &= ~occ
    h_now = barrier.values(costmap[:, -1], velocity)
    h_ref = model._reference(h_now, occ, free, barrier.config)
    radius = model.match_radius / barrier.config.barrier.grid.resolution + 1e-6  # 0.3 m is 3 cells
    for k in range(N):
        dist = ndimage.distance_transform_edt(~occ[k])
        near = free[k] & (dist <= radius)
        np.testing.assert_array_equal(h_ref[k][~near], h_now[k][~near])
        oi, oj = np.nonzero(occ[k])
        for i, j in zip(*np.nonzero(near), strict=True):
            at_dist = np.isclose(np.hypot(oi - i, oj - j), dist[i, j])
            assert np.any(np.isclose(h_now[k][oi[at_dist], oj[at_dist]], h_ref[k][i, j]))
        assert near.sum() > 10


def test_variant_a_has_no_fast_path() -> None:
    # without predict_cells the filter adds the distance-floor rows itself (the model at t_h = 0)
    assert not isinstance(_model("a", torch.float64), CellWorldModel)


@pytest.mark.parametrize("reference", ["nearest", "raw", "softmin"])
def test_predict_cells_is_predict_on_considered_cells(reference: str, batch: tuple) -> None:
    costmap, velocity, action = batch
    model = _model("b", torch.float64, reference=reference)
    assert isinstance(model, CellWorldModel)
    prepared = model.prepare(costmap, velocity, CostmapBarrier())
    dense = model.predict(prepared, action)
    cells = model.predict_cells(prepared, action)
    robot, i, j = np.nonzero(dense.considered)
    m = robot.size  # the fast path adds the distance-floor rows (observed cells)
    floor = floor_cells(costmap, CostmapBarrier(), 0.1)
    extra = floor.robot.size
    assert cells.robot.size == m + extra
    # per robot: its considered cells, then its floor rows
    kind = np.r_[np.zeros(m), np.ones(extra)][np.argsort(np.r_[robot, floor.robot[:extra]],
                                                          kind="stable")]  # fmt: skip
    main = kind == 0
    np.testing.assert_array_equal(cells.robot[main], robot)
    np.testing.assert_array_equal(cells.cell[main], i * 64 + j)
    np.testing.assert_allclose(cells.h[main], dense.h[robot, i, j], atol=1e-12)
    np.testing.assert_allclose(cells.h_next[main], dense.h_next[robot, i, j], atol=1e-12)
    np.testing.assert_allclose(cells.jacobian[main], dense.jacobian[robot, i, j], atol=1e-12)
    np.testing.assert_array_equal(cells.cell[~main], floor.cell[:extra])
    assert m > 0


def test_checkpoint_round_trip_and_errors(tmp_path, batch: tuple) -> None:
    costmap, velocity, _ = batch
    net = _model("b").net
    path = tmp_path / "wm.pt"
    save_checkpoint(path, net, {"note": "test"})
    assert path.with_suffix(".json").exists() and not list(tmp_path.glob("*.tmp"))
    loaded, blob = load_checkpoint(path)
    assert blob["meta"]["note"] == "test"
    x, v = torch.from_numpy(costmap), torch.from_numpy(velocity)
    torch.testing.assert_close(loaded(x, v)[0], net(x, v)[0])

    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a checkpoint at all")
    with pytest.raises(CheckpointError, match="not a readable"):
        load_checkpoint(garbage)
    with pytest.raises(CheckpointError, match="not found"):
        load_checkpoint(tmp_path / "missing.pt")
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(3)}, other)
    with pytest.raises(CheckpointError, match=CHECKPOINT_FORMAT):
        load_checkpoint(other)
    blob = torch.load(path, weights_only=True)
    torch.save({**blob, "version": 999}, other)
    with pytest.raises(CheckpointError, match="version 999"):
        load_checkpoint(other)
    torch.save({**blob, "config": {**blob["config"], "channels": 4}}, other)
    with pytest.raises(CheckpointError, match="do not match"):
        load_checkpoint(other)
    with pytest.raises(CheckpointError):
        DeepWorldModel.load(garbage)


def test_shipped_checkpoint_loads_and_filters() -> None:
    from cbfqp import filter as cbf_filter
    from envs.core import NavCore

    model = DeepWorldModel.load()
    assert isinstance(model, ActionFreeWorldModel) and model.variant == "b"  # the shipped one
    core = NavCore("dense_4")
    core.reset(np.random.default_rng(3))
    for _ in range(5):
        core.step(np.tile([0.5, 0.2], (core.num_robots, 1)))
    obs = core.observe()
    nominal = np.tile([1.0, 0.0], (core.num_robots, 1))
    result = cbf_filter(obs, nominal, world_model=model)
    assert result.action.shape == (core.num_robots, 2)
    assert np.all(result.action[:, 0] >= 0) and np.all(result.action[:, 0] <= 1)
    assert np.all(np.abs(result.action[:, 1]) <= 1.5)
    ok = np.array([s in ("unchanged", "optimal") for s in result.status])
    margin = np.where(result.considered, result.margin, np.inf).min(axis=(1, 2))
    assert np.all(margin[ok] >= -1e-3)


def test_filter_fast_path_equals_the_dense_path() -> None:
    """The filter through ``predict_cells`` (+ analytic_jacobian) and through the plain
    protocol (``predict`` only) returns the same actions with the shipped model."""
    from cbfqp.safety_filter import SafetyFilter
    from envs.core import NavCore

    class DenseOnly:  # the WorldModel protocol and nothing else
        def __init__(self, model: DeepWorldModel) -> None:
            self.prepare, self.predict = model.prepare, model.predict

    model = DeepWorldModel.load()
    core = NavCore("empty_8")
    core.reset(np.random.default_rng(5))
    fast, dense = SafetyFilter(world_model=model), SafetyFilter(world_model=DenseOnly(model))
    needed_qp = 0
    for _ in range(30):
        obs = core.observe()
        nominal = np.tile([1.0, 0.3], (core.num_robots, 1))
        a, b = fast.filter(obs, nominal), dense.filter(obs, nominal)
        np.testing.assert_allclose(a.action, b.action, atol=1e-6)
        assert a.status == b.status
        needed_qp += sum(s != "unchanged" for s in a.status)
        core.step(a.action)
    assert needed_qp > 0


def test_alm_path_runs_on_the_deep_model(batch: tuple) -> None:
    from cbfqp.alm import solve_alm

    costmap, velocity, _ = batch
    model = DeepWorldModel.load()
    prepared = model.prepare(costmap, velocity, CostmapBarrier())
    nominal = np.tile([1.0, 0.0], (N, 1))
    result = solve_alm(model, prepared, nominal)
    assert result.action.shape == (N, 2) and np.all(np.isfinite(result.action))
    assert np.all(result.action >= [-1e-9, -1.5 - 1e-9]) and np.all(
        result.action <= [1 + 1e-9, 1.5 + 1e-9]
    )
