"""A deep world model that fails reads as danger, never as free space.

``p > p_min`` is False for NaN, so a NaN occupancy once made a cell free: a NaN weight of the
network, or wall cells at 1e300 in a float64 costmap (inf once cast to float32), let the robot
drive on at full speed towards a wall 0.65 m ahead.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

import cbfqp
from cbfqp.world_model import unicycle_arc
from models.world.world_model import DEFAULT_CHECKPOINT, DeepWorldModel

CHECKPOINTS = {"b": DEFAULT_CHECKPOINT, "a": DEFAULT_CHECKPOINT.with_name("world_model_a.pt")}
WALL_ROW = 25  # cell centres 0.65 m ahead (cbfqp.grid)


def wall_obs(value: float, dtype: type) -> dict[str, np.ndarray]:
    costmap = np.zeros((4, 64, 64), dtype)
    costmap[:, WALL_ROW, 20:44] = value
    return {"costmap": costmap, "velocity": np.array([1.0, 0.0])}


@pytest.mark.parametrize("variant", ["b", "a"])
@pytest.mark.parametrize(("value", "dtype"), [(1e300, np.float64), (3e38, np.float32)])
def test_huge_costmap_values_are_obstacles(variant: str, value: float, dtype: type) -> None:
    model = DeepWorldModel.load(CHECKPOINTS[variant])
    huge = cbfqp.filter(wall_obs(value, dtype), [1.0, 0.0], world_model=model)
    one = cbfqp.filter(wall_obs(1.0, np.float32), [1.0, 0.0], world_model=model)
    assert huge.status == one.status != "unchanged"
    np.testing.assert_array_equal(huge.action, one.action)  # read as the binary wall
    assert huge.action[0] < 1.0


@pytest.mark.parametrize("variant", ["b", "a"])
@pytest.mark.parametrize("layer", ["head", "cond"])
def test_a_nan_weight_gives_the_fallback(variant: str, layer: str) -> None:
    model = DeepWorldModel.load(CHECKPOINTS[variant])
    weights = dict(model.net.named_parameters())
    name = next(k for k in weights if k.split(".")[-2:] == [layer, "weight"])
    with torch.no_grad():
        weights[name].view(-1)[0] = float("nan")
    result = cbfqp.filter(wall_obs(1.0, np.float32), [1.0, 0.0], world_model=model)
    assert result.status == "fallback", name
    np.testing.assert_array_equal(result.action, [0.0, 0.0])  # the documented stop action
    # an empty map too: the failed prediction is not free space
    empty = {"costmap": np.zeros((4, 64, 64), np.float32), "velocity": np.array([1.0, 0.0])}
    assert cbfqp.filter(empty, [1.0, 0.0], world_model=model).status == "fallback"


@pytest.mark.parametrize(
    ("variant", "reference"), [("b", "nearest"), ("b", "raw"), ("b", "softmin"), ("a", "nearest")]
)
def test_every_deep_model_gets_the_contact_rule(variant: str, reference: str) -> None:
    # a static cell 0.21 m away at 45 degrees ahead: driving on at (1, 0) would bring it to
    # 0.16 m, inside the 0.2 m robot; the distance floor's contact row forbids it
    model = DeepWorldModel.load(CHECKPOINTS[variant], reference=reference)
    costmap = np.zeros((4, 64, 64), np.float32)
    costmap[:, 30, 30] = 1.0
    obs = {"costmap": costmap, "velocity": np.array([1.0, 0.0])}
    result = cbfqp.filter(obs, [1.0, 0.0], world_model=model)
    px, py, *_ = unicycle_arc(result.action[0], result.action[1], 0.1)
    now = np.hypot(0.15, 0.15)
    assert np.hypot(0.15 - float(px), 0.15 - float(py)) >= now - 1e-6
