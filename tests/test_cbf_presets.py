"""The named presets (cbfqp.presets): filter configs, the two cascades and the one table of
safety layers by name that training and evaluation build from."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from cbfqp import CascadeFilter, FilterConfig, QuasiStaticModel, SafetyFilter, presets
from cbfqp.config import Barrier, Condition
from cbfqp.exceptions import InputError
from cbfqp.presets import BRAKING_T_H, braking

RESULTS = Path(__file__).resolve().parents[1] / "results"


def test_paper_is_the_paper_formulation_with_overrides() -> None:
    config = presets.paper(relinearize_rounds=0)
    assert (config.barrier.velocity_term, config.condition.unsafe_cells) == ("signed", "paper")
    assert config.condition.distance_floor == "off" and config.solve.stop_check is False
    assert (
        config.solve.relinearize_rounds == 0
        and config.barrier.r_min == FilterConfig().barrier.r_min
    )
    assert not hasattr(FilterConfig, "paper")  # one home for the presets


def test_preset_overrides_go_to_their_part() -> None:
    config = presets.paper(r_min=0.3, alpha=0.5, slack_weight=50.0, alm_gamma=2.0)
    assert config.barrier.r_min == 0.3 and config.condition.alpha == 0.5
    assert config.objective.slack_weight == 50.0 and config.reward.gamma == 2.0
    assert config.barrier.velocity_term == "signed"  # the paper's rules stay
    assert presets.paper(stop_check=True).solve.stop_check is True  # a rule can be overridden
    assert presets.crowd_safe(r_min=0.3) == FilterConfig(barrier=Barrier(r_min=0.3))
    with pytest.raises(TypeError, match=r"no field\(s\) \['lambda0'\]"):
        presets.paper(lambda0=1.0)
    with pytest.raises(ValueError, match=r"^Condition\.alpha must be"):
        presets.crowd_safe(alpha=0.0)


def test_the_cascades_stage_configs() -> None:
    first, second = presets.paper_with_backstop().stages
    assert first.config == presets.paper()
    assert second.config == FilterConfig(barrier=Barrier(r_min=presets.BACKSTOP_R_MIN))
    first, second = presets.lean().stages
    assert first.config == presets.paper(r_min=presets.LEAN_R_MIN, t_h=0.0, alpha=1.0)
    assert second.config == FilterConfig(
        barrier=Barrier(r_min=presets.LEAN_R_MIN, t_h=0.0), condition=Condition(alpha=0.5)
    )


@pytest.mark.parametrize("name", ["single", "cascade", "lean"])
def test_build_layer_puts_the_world_model_in_the_first_stage(name: str) -> None:
    model = QuasiStaticModel(0.1)
    layer = presets.build_layer(name, model)
    if name == "single":
        assert isinstance(layer, SafetyFilter) and layer.world_model is model
        return
    reference = {"cascade": presets.paper_with_backstop, "lean": presets.lean}[name]()
    assert isinstance(layer, CascadeFilter)
    assert [s.config for s in layer.stages] == [s.config for s in reference.stages]
    first, backstop = layer.stages
    assert first.world_model is model
    assert type(backstop.world_model) is QuasiStaticModel and backstop.world_model is not model


def test_build_layer_takes_a_config_for_the_single_filter_only() -> None:
    config = FilterConfig(barrier=Barrier(r_min=0.4))
    assert presets.build_layer("single", config=config).config == config
    with pytest.raises(InputError, match="'cascade' has fixed stage configs"):
        presets.build_layer("cascade", config=config)
    with pytest.raises(InputError, match="unknown safety layer kind 'cbf': one of single, "):
        presets.build_layer("cbf")


def test_every_stored_layer_name_builds() -> None:
    """The layer names in committed training configs (TrainConfig.layer) are preset names."""
    stored = {
        json.loads(path.read_text()).get("layer", "single")
        for path in RESULTS.glob("**/config.json")
    }
    assert stored and stored <= set(presets.LAYERS)
    for name in stored:
        presets.build_layer(name)


def test_braking_bounds_the_speed_whatever_the_measured_speed() -> None:
    # a wall 0.7 m ahead (0.5 m clearance from a 0.2 m robot): the braking horizon allows at
    # most (r - r_min) / (dt + t_h) head-on, also when the robot already drives at 0.5 m/s
    costmap = np.zeros((4, 64, 64), np.float32)
    costmap[:, 24, 24:40] = 1.0  # cell centres 0.75 m ahead
    config = braking()
    bound = (0.75 - config.barrier.r_min) / (config.condition.dt + BRAKING_T_H)
    for v0 in (0.0, 0.5, 1.0):
        obs = {"costmap": costmap, "velocity": np.array([v0, 0.0])}
        result = SafetyFilter(config)(obs, [1.0, 0.0])
        assert result.action[0] <= bound + 0.01, v0  # the nearest cell is 0.752 m away
        crowd = SafetyFilter()(obs, [1.0, 0.0])
        if v0 == 1.0:  # the crowd-safe default lets a fast robot keep more of its speed
            assert crowd.action[0] > bound
