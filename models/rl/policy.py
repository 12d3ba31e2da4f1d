"""A TD3-trained navigation policy (:mod:`models.rl.train`) behind the policy protocol.

The file is the ``policy.pt`` a training run writes: the actor's weights, its
:class:`models.rl.networks.NetConfig` and the run's method and config. :meth:`TD3Policy.act`
turns a team observation into the network's inputs (:func:`models.rl.networks.network_inputs`:
pooled binary costmaps or normalised raw scans, as the config says; goal, velocity), runs the
actor and maps its ``[-1, 1]`` output onto the action box. It is deterministic (no exploration
noise). The env it acts in must stack the observations its network takes
(:attr:`TD3Policy.env_options`: ``history`` 4 for the costmap methods' default, 3 for
``fdmca``, 10 for ``mnds``). Whether a safety filter runs at evaluation is the method's
business (``method``: ``rl``, ``fdmca``, ``mnds`` none, ``rl_cbf_*`` the CBF filter).

The file (format ``cbfqp-td3-policy``, version :data:`POLICY_VERSION`) is read with
``torch.load(weights_only=True)``, so no pickled object in it can run code; it carries the
SHA-256 of its weights and metadata, and every field is checked (:meth:`TD3Policy.load`). An
unknown ``method`` is refused, never taken for an unfiltered one.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from dataclasses import asdict
from pathlib import Path
from typing import Any, Self

import numpy as np
import torch

from cbfqp.actions import ActionBounds
from envs.files import atomic_path
from models.checkpoint import (
    CheckpointError,
    check_checksum,
    check_dataclass_fields,
    check_finite,
    check_header,
    read_torch,
    tree_checksum,
)
from models.rl.networks import Actor, NetConfig, env_options, network_inputs, to_tensors
from models.rl.td3 import scale_action

POLICY_FORMAT = "cbfqp-td3-policy"
#: 2: adds ``checksum`` and validates every field (1 had no checksum; such files are refused).
POLICY_VERSION = 2
INFO_FIELDS = ("method", "episodes", "config")
"""The provenance a policy keeps with its weights (:attr:`TD3Policy.info`)."""
_REQUIRED = ("format", "version", "net", "actor", "method", "checksum")


def net_config(fields: Any) -> NetConfig:
    """The :class:`NetConfig` of a file's ``net`` mapping (a file of an older ``NetConfig`` lacks
    the newer fields, which take their defaults; lists become tuples).

    Raises:
        ValueError: not a mapping of ``NetConfig`` fields, or a field of the wrong type or out of
            range (:meth:`NetConfig.__post_init__`).
    """
    check_dataclass_fields(fields, NetConfig, "net")
    return NetConfig(**fields)


def check_info(info: Mapping[str, Any], net: NetConfig) -> dict[str, Any]:
    """A copy of ``info`` after checking every field against ``net``.

    ``method`` (optional here, then :attr:`TD3Policy.method` reads ``"rl"``; required in a file)
    must be a training method of :data:`models.rl.train.METHODS` whose fixed net fields
    (:data:`models.rl.train.METHOD_NETS`) ``net`` has; ``episodes`` an int >= 0; ``config``
    the run's :class:`models.rl.train.TrainConfig` as plain JSON data
    (:func:`models.checkpoint.check_dataclass_fields`) with the same ``method`` and ``net``.

    Raises:
        ValueError: an unknown field, or the first field that is wrong (the message names it).
    """
    from models.rl.train import METHOD_NETS, METHODS, TrainConfig

    unknown = sorted(set(info) - set(INFO_FIELDS))
    if unknown:
        raise ValueError(f"unknown field(s) {unknown}; a TD3 policy keeps {list(INFO_FIELDS)}")
    method = info.get("method", "rl")
    if not (isinstance(method, str) and method in METHODS):
        raise ValueError(
            f"unknown training method {method!r}: the policy's safety layer cannot be known "
            f"(methods: {', '.join(METHODS)})"
        )
    for name, value in METHOD_NETS[method].items() if "method" in info else ():
        if getattr(net, name) != value:
            raise ValueError(
                f"method {method!r} takes net.{name} = {value!r}, the policy's net has "
                f"{getattr(net, name)!r}"
            )
    episodes = info.get("episodes", 0)
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 0:
        raise ValueError(f"episodes must be an integer >= 0, got {episodes!r}")
    if "config" in info:
        config = info["config"]
        if not isinstance(config, Mapping):
            raise ValueError(
                f"config must be a mapping (the run's TrainConfig), got {type(config).__name__}"
            )
        try:
            json.dumps(config)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"config is not plain JSON data: {exc}") from None
        check_dataclass_fields(config, TrainConfig, "config")
        if config.get("method", method) != method:
            raise ValueError(f"config.method {config['method']!r} is not the method {method!r}")
        if "net" in config and net_config(config["net"]) != net:
            raise ValueError(f"config.net {config['net']} is not the policy's net {asdict(net)}")
    return dict(info)


class TD3Policy:
    """The deterministic actor of a TD3 run.

    Args:
        actor: the trained actor network.
        net: its shape (also fixes the inputs: costmaps and their pooling, or scans).
        info: provenance kept with the weights (``method``, ``episodes``, ``config``; checked by
            :func:`check_info`).

    Raises:
        ValueError: ``info`` has an unknown field or a wrong one (an unknown ``method``, say).
    """

    def __init__(self, actor: Actor, net: NetConfig, info: Mapping[str, Any] | None = None):
        self.actor = actor
        self.net = net
        self.info = check_info(info or {}, net)
        bounds = ActionBounds()
        self._low, self._high = bounds.low, bounds.high

    @property
    def method(self) -> str:
        """The training method (``rl``, ``rl_cbf_refine``, ``rl_cbf_joint``, ``fdmca``,
        ``mnds``)."""
        return str(self.info.get("method", "rl"))

    @property
    def env_options(self) -> dict[str, Any]:
        """The core options the env must be made with for this policy (keyword arguments of
        :class:`envs.MultiRobotNavGymEnv`, e.g. ``{"history": 10}``)."""
        return env_options(self.net)

    def act(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        """Actions ``[N, 2]`` (m/s, rad/s) of a team observation; raises ``ValueError`` when the
        observation does not stack what the network takes (see :attr:`env_options`)."""
        with torch.no_grad():
            normalised = self.actor(to_tensors(network_inputs(obs, self.net))).double().numpy()
        return scale_action(normalised, self._low, self._high)

    def reset(self, env: Any) -> None:
        """Nothing to reset: the actor has no memory beyond the stacked observation."""

    def save(self, path: str | os.PathLike) -> Path:
        """Write the policy file atomically (:func:`envs.files.atomic_path`): a ``torch.save``
        dict of ``format``, ``version``, ``net`` (the :class:`NetConfig` as a dict), ``actor``
        (its state dict), the :attr:`info` fields (``method`` always) and ``checksum``, the
        SHA-256 of all the others (:func:`models.checkpoint.tree_checksum`). Returns the path.

        Raises:
            ValueError: the info with its ``method`` (``"rl"`` when none was given) does not
                fit the net (:func:`check_info`), so :meth:`load` would refuse the file; nothing
                is written.
        """
        info = check_info({**self.info, "method": self.method}, self.net)
        blob = {
            "format": POLICY_FORMAT, "version": POLICY_VERSION, "net": asdict(self.net),
            "actor": self.actor.state_dict(), **info,
        }  # fmt: skip
        blob["checksum"] = tree_checksum(blob)
        with atomic_path(path) as tmp:
            torch.save(blob, tmp)
        return Path(path)

    @classmethod
    def load(cls, path: str | os.PathLike) -> Self:
        """Read a ``policy.pt`` written by :meth:`save`, without unpickling code
        (``torch.load(weights_only=True)``).

        Raises:
            CheckpointError: (a ``ValueError``; one line naming the file) no file at ``path``;
                not a readable torch file (truncated, garbage); a pickled object in any field;
                not a TD3 policy, or one of another version (version 1 had no checksum); a
                missing or unknown field; a checksum mismatch (corrupted weights or metadata);
                a non-finite weight; a ``net`` field of the wrong type or out of range
                (``goal_scale = 0``); weights whose names, shapes or dtypes do not fit the net,
                or input scales that disagree with it; an unknown or inconsistent ``method``,
                ``episodes`` or ``config`` (:func:`check_info`).
        """
        path = Path(path)
        blob = read_torch(path, "TD3 policy")
        check_header(
            path, blob, POLICY_FORMAT, POLICY_VERSION,
            f"cbfqp TD3 policy (format {POLICY_FORMAT!r})",
            "train it again (`cbfqp train`): version 1 had no checksum",
        )  # fmt: skip
        fields = (*_REQUIRED, *INFO_FIELDS)
        missing = [k for k in _REQUIRED if k not in blob]
        unknown = sorted(str(k) for k in blob if k not in fields)
        if missing or unknown:
            raise CheckpointError(f"{path}: missing field(s) {missing}, unknown field(s) {unknown}")
        body = {k: v for k, v in blob.items() if k != "checksum"}
        check_checksum(path, blob["checksum"], body, "the weights or the metadata")
        state = blob["actor"]
        if not (
            isinstance(state, dict)
            and all(isinstance(k, str) and isinstance(t, torch.Tensor) for k, t in state.items())
        ):
            raise CheckpointError(f"{path}: actor is not a dict of named tensors")
        check_finite(path, state)
        try:
            net = net_config(blob["net"])
            actor = Actor(net)
        except ValueError as exc:
            raise CheckpointError(f"{path}: {exc}") from None
        expected = actor.state_dict()
        if state.keys() != expected.keys():
            raise CheckpointError(
                f"{path}: the actor's tensors do not fit its net: missing "
                f"{sorted(expected.keys() - state.keys())}, unexpected "
                f"{sorted(state.keys() - expected.keys())}"
            )
        for name, tensor in state.items():
            want = expected[name]
            if tensor.dtype != want.dtype or tensor.shape != want.shape:
                raise CheckpointError(
                    f"{path}: tensor {name!r} is {tensor.dtype} {list(tensor.shape)}, the net "
                    f"takes {want.dtype} {list(want.shape)}"
                )
        for name, buffer in actor.named_buffers():  # the input scales: also in the net config
            if not torch.equal(state[name], buffer):
                raise CheckpointError(
                    f"{path}: {name} = {state[name].tolist()} disagrees with the net config "
                    f"({buffer.tolist()})"
                )
        actor.load_state_dict(state)
        try:
            return cls(actor, net, {k: blob[k] for k in INFO_FIELDS if k in blob})
        except ValueError as exc:
            raise CheckpointError(f"{path}: {exc}") from None
