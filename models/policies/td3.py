"""A TD3-trained navigation policy (:mod:`models.rl.train`) behind the policy protocol.

The file is the ``policy.pt`` a training run writes: the actor's weights, its
:class:`models.rl.networks.NetConfig` and the run's method and config. :meth:`TD3Policy.act`
turns a team observation into the network's inputs (:func:`models.rl.train.features`: pooled
binary costmaps, goal, velocity), runs the actor and maps its ``[-1, 1]`` output onto the
action box. It is deterministic (no exploration noise). Whether a safety filter runs at
evaluation is the method's business (``method``: ``rl`` none, ``rl_cbf_*`` the CBF filter).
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
from models.rl.networks import Actor, NetConfig, network_inputs, to_tensors
from models.rl.td3 import scale_action

POLICY_FORMAT = "cbfqp-td3-policy"


class TD3Policy:
    """The deterministic actor of a TD3 run.

    Args:
        actor: the trained actor network.
        net: its shape (also fixes the costmap pooling of the inputs).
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
        """The training method (``rl``, ``rl_cbf_refine``, ``rl_cbf_joint``)."""
        return str(self.info.get("method", "rl"))

    def act(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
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
            for key in ("channels", "hidden", "velocity_scale"):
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
