"""One unicycle model: the simulator's integration, cbfqp's arc and the deep model's torch arc
agree, and the simulator's action box and control period are cbfqp's."""

from __future__ import annotations

import functools

import numpy as np
import pytest
import torch

from cbfqp.actions import DT, ActionBounds
from cbfqp.config import FilterConfig
from cbfqp.world_model import QuasiStaticModel, _arc_scalar, unicycle_arc
from envs import core
from envs.core import NavCore
from envs.scenario import load_scenario
from models.world.geometry import ego_motion_torch

# w = 0, around the simulator's straight-line switch (|w| < 1e-9), tiny, around cbfqp's Taylor
# switch (|w dt| = 1e-2), and the box edges (rad/s)
SPECIAL_W = [0.0, 1e-12, -1e-10, 1e-9, -1.0000001e-9, 3e-8, -1e-6, 1e-4, 0.1 - 1e-9, -0.1, 1.5]


def _actions(seed: int, count: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    bounds = ActionBounds()
    random = rng.uniform(bounds.low, bounds.high, (count, 2))
    special = np.column_stack([rng.uniform(0.0, 1.0, len(SPECIAL_W)), SPECIAL_W])
    return np.concatenate([random, special, [[0.0, 0.0], [1.0, 0.0], [0.0, 1.5]]])


@functools.cache
def _simulator() -> NavCore:
    """One robot in the empty 10 m x 10 m scene (reset before every step)."""
    scenario = load_scenario("empty_8", num_robots=1, sampling={"min_start_goal_distance": 0.5})
    return NavCore(scenario)


def _simulator_step(action: np.ndarray, heading: float) -> tuple[np.ndarray, float]:
    """One NavCore step of one robot from (5, 5) m at ``heading`` (rad): its displacement in
    its starting frame (m) and its turn (rad)."""
    start = np.array([5.0, 5.0])
    sim = _simulator()
    sim.reset(np.random.default_rng(0), starts=start[None], headings=np.array([heading]),
              goals=np.array([[9.0, 9.0]]))  # fmt: skip
    sim.step(action[None])
    moved = sim.positions[0] - start
    c, s = np.cos(heading), np.sin(heading)
    local = np.array([c * moved[0] + s * moved[1], -s * moved[0] + c * moved[1]])
    return local, float(np.angle(np.exp(1j * (sim.headings[0] - heading))))


def test_envs_constants_are_cbfqps() -> None:
    bounds = ActionBounds()
    simulator = {"v_min": core.V_MIN, "v_max": core.V_MAX, "w_min": core.W_MIN, "w_max": core.W_MAX}
    assert simulator == {name: getattr(bounds, name) for name in simulator}
    assert core.DT == DT == FilterConfig().condition.dt == QuasiStaticModel().dt


@pytest.mark.parametrize("heading", [0.0, 0.7, -2.9])
def test_simulator_step_is_cbfqps_arc(heading: float) -> None:
    actions = _actions(0, 40)
    px, py, phi, *_ = unicycle_arc(actions[:, 0], actions[:, 1], DT)
    for k, action in enumerate(actions):
        local, turn = _simulator_step(action, heading)
        np.testing.assert_allclose(local, [px[k], py[k]], rtol=0.0, atol=1e-9)
        assert turn == pytest.approx(phi[k], abs=1e-12)


@pytest.mark.parametrize("w", [1e-9, -1.0000001e-9, 3e-8])
def test_simulator_step_is_cbfqps_arc_for_tiny_w_at_any_heading(w: float) -> None:
    px, py, *_ = unicycle_arc(1.0, w, DT)
    local, _ = _simulator_step(np.array([1.0, w]), -2.9)
    np.testing.assert_allclose(local, [px, py], rtol=0.0, atol=1e-9)


def test_scalar_torch_and_numpy_arcs_agree() -> None:
    actions = _actions(1, 200)
    arc = np.array(unicycle_arc(actions[:, 0], actions[:, 1], DT)).T
    scalar = np.array([_arc_scalar(v, w, DT) for v, w in actions.tolist()])
    np.testing.assert_allclose(scalar, arc, rtol=0.0, atol=1e-16)
    motion = ego_motion_torch(torch.from_numpy(actions), DT).numpy()
    np.testing.assert_allclose(motion, arc[:, :3], rtol=0.0, atol=1e-16)


def test_torch_arc_derivatives_are_the_analytic_ones() -> None:
    actions = torch.from_numpy(_actions(2, 30))
    analytic = np.array(unicycle_arc(actions[:, 0].numpy(), actions[:, 1].numpy(), DT)).T
    jac = torch.func.vmap(torch.func.jacfwd(lambda a: ego_motion_torch(a[None], DT)[0]))(actions)
    np.testing.assert_allclose(jac[:, 0].numpy(), analytic[:, [3, 5]], atol=1e-15)  # d px
    np.testing.assert_allclose(jac[:, 1].numpy(), analytic[:, [4, 6]], atol=1e-15)  # d py


def test_bounds_arrays_are_read_only_and_rebuilt_after_pickling() -> None:
    import pickle

    bounds = ActionBounds()
    np.testing.assert_array_equal(bounds.low, [0.0, -1.5])
    assert bounds.low is bounds.low and not bounds.low.flags.writeable
    copy = pickle.loads(pickle.dumps(bounds))
    assert copy == bounds and "low" not in copy.__dict__
    assert not copy.high.flags.writeable
    with pytest.raises(ValueError, match="read-only"):
        copy.high[0] = 2.0
