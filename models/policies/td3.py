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
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import asdict
from pathlib import Path
from typing import Any, Self

import numpy as np
import torch

from cbfqp.actions import ActionBounds
from envs.files import atomic_path
from models.rl.networks import Actor, NetConfig, env_options, network_inputs, to_tensors
from models.rl.td3 import scale_action

POLICY_FORMAT = "cbfqp-td3-policy"


class TD3Policy:
    """The deterministic actor of a TD3 run.

    Args:
        actor: the trained actor network.
        net: its shape (also fixes the inputs: costmaps and their pooling, or scans).
        info: provenance kept with the weights (``method``, ``episodes``, ``config``).
    """

    def __init__(self, actor: Actor, net: NetConfig, info: Mapping[str, Any] | None = None):
        self.actor = actor
        self.net = net
        self.info = dict(info or {})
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
        blob = {
            "format": POLICY_FORMAT, "version": 1, "net": asdict(self.net),
            "actor": self.actor.state_dict(), **self.info,
        }  # fmt: skip
        with atomic_path(path) as tmp:
            torch.save(blob, tmp)
        return Path(path)

    @classmethod
    def load(cls, path: str | os.PathLike) -> Self:
        """Read a ``policy.pt``.

        Raises:
            FileNotFoundError: no file at ``path``.
            ValueError: the file is not a TD3 policy of this format, is corrupted, or its
                weights do not fit its network config or are not finite.
        """
        try:
            blob = torch.load(path, map_location="cpu", weights_only=False)
        except FileNotFoundError:
            raise
        except Exception as exc:  # torch raises pickle, zip and EOF errors alike
            raise ValueError(f"{path} cannot be read as a cbfqp TD3 policy: {exc}") from exc
        if not isinstance(blob, dict) or blob.get("format") != POLICY_FORMAT:
            raise ValueError(f"{path} is not a cbfqp TD3 policy (format {POLICY_FORMAT!r})")
        try:
            net_fields = dict(blob["net"])
            tuples = ("channels", "hidden", "velocity_scale", "scan_channels", "scan_kernels")
            for key in tuples:  # a file of an older NetConfig lacks the scan fields
                if key in net_fields:
                    net_fields[key] = tuple(net_fields[key])
            net = NetConfig(**net_fields)
            actor = Actor(net)
            actor.load_state_dict(blob["actor"])
        except (KeyError, TypeError, RuntimeError) as exc:
            raise ValueError(f"{path}: the policy's weights do not fit its config: {exc}") from exc
        if not all(torch.isfinite(p).all() for p in actor.state_dict().values()):
            raise ValueError(f"{path}: the policy has non-finite weights")
        info = {k: v for k, v in blob.items() if k not in ("format", "version", "net", "actor")}
        return cls(actor, net, info)
