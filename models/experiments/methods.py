"""Methods by name: a policy (:data:`models.policies.POLICIES`) and an optional safety layer.

:data:`SAFETY_LAYERS` names the layers that filter a policy's actions, :data:`METHODS` names
each method's (policy, safety layer) pair, and :func:`build_method` builds one. ``cbfqp evaluate
--methods`` and ``cbfqp demo --method`` read these registries, so a new policy or layer plugs in
here without touching the CLI.

A safety layer is any :class:`cbfqp.safety_layer.SafetyLayer` (``filter(obs, action)``
returning the safe actions ``[N, 2]`` in m/s and rad/s with a status and ``r_c`` per robot);
:func:`wrap_env` puts one between a policy and the team env. One layer object serves every env
of a built method, one env after the other.

Importing this module is cheap (standard library only): the CLI lists the names without
loading the simulator, torch or the world models.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from models.policies.base import Policy

__all__ = [
    "DEFAULT_METHODS",
    "METHODS",
    "SAFETY_LAYERS",
    "Method",
    "MethodSpec",
    "SafetyLayerSpec",
    "SafetyLayerWrapper",
    "build_method",
    "make_safety_layer",
    "policy_method",
    "wrap_env",
]


def _cbf(preset: str, deep: bool = False) -> Callable[[], Any]:
    """``() -> layer``: the safety layer ``preset`` of :data:`cbfqp.presets.LAYERS`, on the
    quasi-static model, or with ``deep`` the shipped deep world model in its first stage (a
    cascade's backstop keeps the quasi-static model, under which stopping never brings an
    obstacle closer: with the deep model in both stages robots crept into each other at N = 24,
    docs/design.md)."""

    def build() -> Any:
        from cbfqp.presets import build_layer

        world_model = None
        if deep:
            from models.world.world_model import DeepWorldModel

            world_model = DeepWorldModel.load()
        return build_layer(preset, world_model)

    return build


def _approach() -> Any:
    """The Nav2 Collision Monitor with ``nav2_bringup``'s one zone, the footprint approach
    (1.2 s, 0.1 s steps, 6 points; :mod:`models.safety_layers.collision_monitor`)."""
    from models.safety_layers import CollisionMonitor

    return CollisionMonitor()


def _brake() -> Any:
    """The ``safety_limiter``-style braking limiter with the node's defaults
    (:mod:`models.safety_layers.braking_limiter`)."""
    from models.safety_layers import BrakingLimiter

    return BrakingLimiter()


@dataclass(frozen=True)
class SafetyLayerSpec:
    """A registered safety layer.

    Attributes:
        build: ``() -> layer``, called once per built method.
        description: one line for the command-line help.
    """

    build: Callable[[], Any]
    description: str


SAFETY_LAYERS: dict[str, SafetyLayerSpec] = {
    "cbf": SafetyLayerSpec(_cbf("cascade"), "the CBF safety filter, quasi-static world model"),
    "cbf-deep": SafetyLayerSpec(
        _cbf("cascade", deep=True),
        "the CBF safety filter, shipped deep world model (quasi-static backstop)",
    ),
    "cbf-lean": SafetyLayerSpec(
        _cbf("lean"), "the least-intervening CBF cascade, for a policy that already avoids (ORCA)"
    ),
    "approach": SafetyLayerSpec(
        _approach, "Nav2 Collision Monitor, approach zone (nav2_bringup defaults), a baseline"
    ),
    "brake": SafetyLayerSpec(
        _brake, "braking limiter after neonavigation's safety_limiter (its defaults), a baseline"
    ),
}
"""Safety-layer name -> how to build it."""


@dataclass(frozen=True)
class MethodSpec:
    """A registered method: policy name (in ``models.policies.POLICIES``), safety-layer name
    (in :data:`SAFETY_LAYERS`) or None, and one line for the command-line help.

    A method of a shipped trained policy names its file instead (``policy_file``, relative to
    the ``models`` package; ``policy`` is then None): it is built as :func:`policy_method`
    builds a policy file. Its ``safety_layer`` is :data:`TRAINED_LAYER` for the filter it was
    trained with, a name of :data:`SAFETY_LAYERS` to run it behind that layer instead, or None
    to run it unfiltered."""

    policy: str | None
    safety_layer: str | None
    description: str
    policy_file: str | None = None


TRAINED_LAYER = "trained"
"""``MethodSpec.safety_layer`` of a policy-file method: the filter the policy was trained with."""

_JOINT_POLICY = "checkpoints/td3_rl_cbf_joint.pt"

METHODS: dict[str, MethodSpec] = {
    "goal": MethodSpec("goal", None, "go-to-goal"),
    "orca": MethodSpec("orca", None, "ORCA (privileged state)"),
    "goal+cbf": MethodSpec(
        "goal", "cbf", "go-to-goal through the safety filter (quasi-static world model)"
    ),
    "goal+cbf-deep": MethodSpec(
        "goal", "cbf-deep", "go-to-goal through the safety filter (shipped deep world model)"
    ),
    "td3-joint+cbf": MethodSpec(
        None,
        TRAINED_LAYER,
        "the shipped TD3 policy trained jointly with the filter (rl_cbf_joint, "
        "results/table1_clutter_shaped), through the filter it was trained with",
        policy_file=_JOINT_POLICY,
    ),
    "goal+approach": MethodSpec(
        "goal", "approach", "go-to-goal through the Nav2 Collision Monitor's approach zone"
    ),
    "goal+brake": MethodSpec("goal", "brake", "go-to-goal through the safety_limiter-style brake"),
    "orca+approach": MethodSpec(
        "orca", "approach", "ORCA through the Nav2 Collision Monitor's approach zone"
    ),
    "orca+brake": MethodSpec("orca", "brake", "ORCA through the safety_limiter-style brake"),
    "orca+cbf": MethodSpec(
        "orca", "cbf", "ORCA through the safety filter of goal+cbf (quasi-static world model)"
    ),
    "orca+cbf-deep": MethodSpec(
        "orca", "cbf-deep", "ORCA through the safety filter of goal+cbf-deep (deep world model)"
    ),
    "orca+cbf-lean": MethodSpec(
        "orca",
        "cbf-lean",
        "ORCA through the least-intervening CBF cascade (cbfqp.presets.lean)",
    ),
    "td3-joint": MethodSpec(
        None, None, "the shipped joint TD3 policy with no safety layer", policy_file=_JOINT_POLICY
    ),
    "td3-joint+approach": MethodSpec(
        None,
        "approach",
        "the shipped joint TD3 policy through the Nav2 Collision Monitor's approach zone",
        policy_file=_JOINT_POLICY,
    ),
    "td3-joint+brake": MethodSpec(
        None,
        "brake",
        "the shipped joint TD3 policy through the safety_limiter-style brake",
        policy_file=_JOINT_POLICY,
    ),
    "td3-joint+cbf-cascade": MethodSpec(
        None,
        "cbf",
        "the shipped joint TD3 policy through the quasi-static cascade of goal+cbf (paper stage "
        "and backstop), not the filter it was trained with",
        policy_file=_JOINT_POLICY,
    ),
    "td3-joint+cbf-lean": MethodSpec(
        None,
        "cbf-lean",
        "the shipped joint TD3 policy through the least-intervening CBF cascade (cbf-lean)",
        policy_file=_JOINT_POLICY,
    ),
    "td3-joint+cbf-deep": MethodSpec(
        None,
        "cbf-deep",
        "the shipped joint TD3 policy through the evaluated deep-model filter (cbf-deep)",
        policy_file=_JOINT_POLICY,
    ),
}
"""Method name -> (policy, safety layer); ``cbfqp evaluate --methods all`` runs them in this
order."""

DEFAULT_METHODS = ("goal", "orca", "goal+cbf", "goal+cbf-deep", "td3-joint+cbf")
"""What ``cbfqp evaluate`` runs without ``--methods``: the Table I comparison (the baselines,
the filter with both world models and the shipped joint policy). The practitioner layers and
the joint policy's other pairings are opt-in (by name, or ``--methods all``)."""


def make_safety_layer(name: str) -> Any:
    """A new safety layer of the registered name.

    Raises:
        ValueError: ``name`` is not in :data:`SAFETY_LAYERS`; the message lists the known names.
        ImportError: the layer needs a package that is not installed.
    """
    if name not in SAFETY_LAYERS:
        raise ValueError(
            f"unknown safety layer {name!r}; known safety layers: {', '.join(SAFETY_LAYERS)}"
        )
    return SAFETY_LAYERS[name].build()


def wrap_env(env: Any, layer: Any) -> Any:
    """``env`` with every team action passed through ``layer`` first
    (:class:`cbfqp.wrappers.SafetyFilterWrapper`, which adds the ``cbf_*`` info keys)."""
    from cbfqp.wrappers import SafetyFilterWrapper

    return SafetyFilterWrapper(env, layer=layer)


class SafetyLayerWrapper:
    """``env -> wrap_env(env, layer)`` for :func:`models.experiments.evaluation.evaluate`.

    Its ``repr`` names the layer, so the evaluation's resume fingerprint tells layers apart.
    """

    def __init__(self, name: str, layer: Any) -> None:
        self.name = name
        self.layer = layer

    def __call__(self, env: Any) -> Any:
        return wrap_env(env, self.layer)

    def __repr__(self) -> str:
        return f"SafetyLayerWrapper({self.name!r})"


@dataclass(frozen=True)
class Method:
    """A built method: its name, the policy, the env wrapper of its safety layer (or None),
    and the env settings its policy needs (e.g. ``{"history": 10}``; empty: the defaults)."""

    name: str
    policy: Policy
    env_wrapper: SafetyLayerWrapper | None
    env_kwargs: dict[str, Any] = field(default_factory=dict)


def build_method(name: str) -> Method:
    """The policy and safety layer of method ``name`` (:data:`METHODS`), built.

    Raises:
        ValueError: ``name`` is not in :data:`METHODS`; the message lists the known names.
        ImportError: the method needs a package that is not installed.
    """
    from models.policies import make_policy

    if name not in METHODS:
        raise ValueError(f"unknown method {name!r}; known methods: {', '.join(METHODS)}")
    spec = METHODS[name]
    if spec.policy_file is not None:
        import models

        built = policy_method(Path(models.__file__).parent / spec.policy_file)
        if spec.safety_layer != TRAINED_LAYER:
            layer = spec.safety_layer
            wrapper = None if layer is None else SafetyLayerWrapper(layer, make_safety_layer(layer))
            built = dataclasses.replace(built, env_wrapper=wrapper)
        return dataclasses.replace(built, name=name)
    assert spec.policy is not None
    wrapper = None
    if spec.safety_layer is not None:
        wrapper = SafetyLayerWrapper(spec.safety_layer, make_safety_layer(spec.safety_layer))
    return Method(name, make_policy(spec.policy), wrapper)


POLICY_LAYERS = (TRAINED_LAYER, "single", "cascade", "lean", "none")
"""``layer`` choices of :func:`policy_method` (``cbfqp evaluate --policy-layer``)."""


def policy_method(path: str | Path, layer: str = TRAINED_LAYER) -> Method:
    """The method of a trained policy file (``policy.pt`` of :mod:`models.rl.train`): the
    policy, and the safety layer it was trained with (``rl_cbf_refine``, ``rl_cbf_joint``:
    the run's ``layer``, quasi-static model; a run without that field used the single
    default filter; a run with ``world_model = "deep"`` filters with the world model learned
    alongside it, ``world_model.pt`` next to the policy file; ``rl`` runs unfiltered). Named
    after the training method.

    ``layer`` (:data:`POLICY_LAYERS`) replaces the trained layer: ``"single"``, ``"cascade"``
    or ``"lean"`` (:func:`models.rl.train.make_layer`, with the run's world model; the cascades
    keep the quasi-static backstop) or ``"none"`` (unfiltered). The method is then named
    ``<training method>+<layer>``, so its results never mix with the trained layer's.

    Raises:
        ValueError: ``layer`` is not one of :data:`POLICY_LAYERS`, or a deep-world-model run's
            ``world_model.pt`` is missing; a :class:`models.checkpoint.CheckpointError` (one
            line naming the file) when the file is not a valid TD3 policy
            (:meth:`models.rl.policy.TD3Policy.load`): among others, a ``method`` that is
            not a known training method is refused, so a policy never runs unfiltered
            because its method was misread; only ``layer = "none"`` runs a filtered method's
            policy without its filter.
    """
    from models.rl.policy import TD3Policy
    from models.rl.train import FILTERED, make_layer

    if layer not in POLICY_LAYERS:
        raise ValueError(f"unknown policy layer {layer!r}: one of {', '.join(POLICY_LAYERS)}")
    policy = TD3Policy.load(path)
    wrapper = None
    filtered = policy.method in FILTERED if layer == TRAINED_LAYER else layer != "none"
    if filtered:
        config = policy.info.get("config", {})
        kind = config.get("layer", "single") if layer == TRAINED_LAYER else layer
        world_model, name = None, f"cbf-{kind}"
        if config.get("world_model") == "deep":
            from models.world.world_model import DeepWorldModel

            world_path = Path(path).with_name("world_model.pt")
            if not world_path.exists():
                raise ValueError(
                    f"{path} was trained with the deep world model, but {world_path} (the "
                    "model learned alongside it) is missing"
                )
            world_model, name = DeepWorldModel.load(world_path), f"cbf-{kind}-deep"
        wrapper = SafetyLayerWrapper(name, make_layer(kind, world_model=world_model))
    import inspect

    from envs.core import NavCore

    # only the settings that differ from the env's defaults (so earlier results still resume)
    defaults = inspect.signature(NavCore).parameters
    env_kwargs = {k: v for k, v in policy.env_options.items() if defaults[k].default != v}
    name = policy.method if layer == TRAINED_LAYER else f"{policy.method}+{layer}"
    return Method(name, policy, wrapper, env_kwargs)
