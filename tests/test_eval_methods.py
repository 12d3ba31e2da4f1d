"""The method and safety-layer registries: every method resolves; names fail loudly."""

from __future__ import annotations

import pytest

from cbfqp import CascadeFilter, FilterConfig, presets
from cbfqp.config import Barrier
from cbfqp.world_model import QuasiStaticModel
from cbfqp.wrappers import SafetyFilterWrapper
from models.experiments.evaluation import make_env
from models.experiments.methods import (
    METHODS,
    SAFETY_LAYERS,
    TRAINED_LAYER,
    SafetyLayerWrapper,
    build_method,
    make_safety_layer,
)
from models.policies import POLICIES


@pytest.mark.parametrize("name", list(METHODS))
def test_every_method_names_a_registered_policy_and_layer(name):
    spec = METHODS[name]
    assert spec.description
    if spec.policy_file is not None:  # a shipped trained policy, its layer or another one
        assert spec.policy is None
        assert spec.safety_layer in (None, TRAINED_LAYER, *SAFETY_LAYERS)
        return
    assert spec.policy in POLICIES
    assert spec.safety_layer is None or spec.safety_layer in SAFETY_LAYERS


def test_the_shipped_joint_policy_is_a_method_filtered_as_it_was_trained():
    from cbfqp import SafetyFilter
    from models.rl.policy import TD3Policy

    built = build_method("td3-joint+cbf")
    assert built.name == "td3-joint+cbf" and isinstance(built.policy, TD3Policy)
    assert built.policy.method == "rl_cbf_joint" and built.policy.info["episodes"] == 200
    layer = built.env_wrapper.layer
    kind = built.policy.info["config"].get("layer", "single")
    assert isinstance(layer, SafetyFilter if kind == "single" else CascadeFilter)
    env = make_env("sparse_4", built.env_wrapper, **built.env_kwargs)
    try:
        obs, _ = env.reset(seed=0)
        action = built.policy.act(obs)
        assert action.shape == (4, 2) and (abs(action) < 1.6).all()
    finally:
        env.close()


@pytest.mark.parametrize(
    ("name", "layer"),
    [
        ("td3-joint", None),
        ("td3-joint+approach", "approach"),
        ("td3-joint+brake", "brake"),
        ("td3-joint+cbf-cascade", "cbf"),
    ],
)
def test_the_shipped_joint_policy_runs_behind_another_layer_or_none(name, layer):
    from models.rl.policy import TD3Policy

    built = build_method(name)
    assert built.name == name and isinstance(built.policy, TD3Policy)
    assert built.policy.method == "rl_cbf_joint"
    if layer is None:
        assert built.env_wrapper is None
    else:
        assert repr(built.env_wrapper) == f"SafetyLayerWrapper({layer!r})"
        assert type(built.env_wrapper.layer) is type(make_safety_layer(layer))


def test_built_methods_wrap_the_env_with_their_layer():
    plain = build_method("goal")
    assert isinstance(plain.policy, POLICIES["goal"]) and plain.env_wrapper is None
    filtered = build_method("goal+cbf")
    assert isinstance(filtered.policy, POLICIES["goal"])
    assert repr(filtered.env_wrapper) == "SafetyLayerWrapper('cbf')"
    env = make_env("sparse_4", filtered.env_wrapper)
    try:
        assert isinstance(env, SafetyFilterWrapper)
        assert isinstance(env.layer, CascadeFilter)  # the paper's formulation + backstop
        assert [stage.config for stage in env.layer.stages] == [
            presets.paper(),
            FilterConfig(barrier=Barrier(r_min=presets.BACKSTOP_R_MIN)),
        ]
        assert all(isinstance(s.world_model, QuasiStaticModel) for s in env.layer.stages)
    finally:
        env.close()


def test_the_deep_layer_filters_with_the_shipped_deep_model():
    from models.world.world_model import DeepWorldModel

    layer = make_safety_layer("cbf-deep")
    assert isinstance(layer, CascadeFilter)
    first, backstop = (stage.world_model for stage in layer.stages)
    assert isinstance(first, DeepWorldModel) and isinstance(backstop, QuasiStaticModel)
    env = make_env("sparse_4", SafetyLayerWrapper("cbf-deep", layer))
    try:
        assert env.layer is layer
    finally:
        env.close()


def test_unknown_names_list_the_known_ones():
    with pytest.raises(ValueError, match="unknown method 'x'; known methods: goal, orca, goal"):
        build_method("x")
    with pytest.raises(ValueError, match="unknown safety layer 'x'; known safety layers: cbf"):
        make_safety_layer("x")


def test_the_registry_module_imports_no_simulator_and_no_torch():
    import subprocess
    import sys

    code = (
        "import sys, models.experiments.methods; "
        "loaded = {'envs', 'torch', 'cbfqp.safety_filter'} & set(sys.modules); "
        "assert not loaded, loaded"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
