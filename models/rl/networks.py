"""Actor and twin critic for the robots: stacked costmaps, goal and velocity in, ``(v, w)`` out.

Layout after the lab's model-free TD3 for this family of policies (costmap trunk with 4, 8, 16,
32 channels; goal and velocity each embedded to 32; fully connected 256 -> 256 -> 64 -> 2 with
tanh; critics of the same shape with the action embedded to 32), shrunk for the CPU:

* the trunk is 2-D, the K frames of the stack are its input channels (a 3-D trunk over the
  frames costs about ten times more per update);
* the binary ``64 x 64`` maps are max-pooled by ``pool`` before they reach the network, by
  :func:`pool_costmap` in numpy when the robot acts and when a transition is stored (an
  occupied cell stays occupied in the coarser map; the replay memory holds the small maps),
  then three stride-2 convolutions bring them to ``32 x 4 x 4`` (at ``pool = 2``);
* the twin critic computes the trunk ONCE for both heads.

Inputs (one robot per row, float32): ``costmap [B, K, 64 / pool, 64 / pool]`` in {0, 1} (from
:func:`pool_costmap`), ``goal [B, 2]``
(robot frame, m; divided by ``goal_scale``), ``velocity [B, 2]`` (m/s, rad/s; divided by the
box's largest magnitudes). The actor's output is the normalised action in ``[-1, 1]^2``
(:func:`models.rl.td3.scale_action` maps it to the box).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

Obs = dict[str, torch.Tensor]


@dataclass(frozen=True)
class NetConfig:
    """Shape of the actor and critic networks (see the module docstring)."""

    frames: int = 4
    """K, costmap frames in the stack"""
    grid: int = 64
    """cells per side of the costmap"""
    pool: int = 2
    """max-pool factor applied to the binary maps before the first convolution"""
    channels: tuple[int, ...] = (8, 16, 32)
    """output channels of the stride-2 convolutions (the input has K channels)"""
    embed: int = 32
    """width of the goal, velocity and (critic) action embeddings"""
    hidden: tuple[int, ...] = (256, 256, 64)
    """widths of the fully connected layers before the output"""
    goal_scale: float = 5.0
    """m; the goal vector is divided by this"""
    velocity_scale: tuple[float, float] = (1.0, 1.5)
    """m/s, rad/s; the velocity is divided by these"""


def pool_costmap(costmap: np.ndarray, pool: int) -> np.ndarray:
    """Max-pool binary maps ``[..., G, G]`` by ``pool`` (``G`` divisible by it) -> ``[..., G /
    pool, G / pool]`` of the same dtype: a coarse cell is 1 if any of its fine cells is."""
    if pool == 1:
        return costmap
    *lead, rows, cols = costmap.shape
    if rows % pool or cols % pool:
        raise ValueError(f"costmap {rows} x {cols} cannot be pooled by {pool}")
    blocks = costmap.reshape(*lead, rows // pool, pool, cols // pool, pool)
    return blocks.max(axis=(-3, -1))


def network_inputs(obs: dict[str, np.ndarray], net: NetConfig) -> dict[str, np.ndarray]:
    """The inputs of a team observation ``[N, ...]`` (``docs/conventions.md``): costmaps
    thresholded at 0.5 and pooled (:func:`pool_costmap`), goal and velocity as float32."""
    return {
        "costmap": pool_costmap(np.asarray(obs["costmap"]) > 0.5, net.pool),
        "goal": np.asarray(obs["goal"], dtype=np.float32),
        "velocity": np.asarray(obs["velocity"], dtype=np.float32),
    }


def to_tensors(arrays: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
    """float32 tensors of a dict of arrays (network inputs or a replay batch)."""
    return {k: torch.as_tensor(np.asarray(v, dtype=np.float32)) for k, v in arrays.items()}


class CostmapTrunk(nn.Module):
    """``[B, K, G / pool, G / pool]`` binary maps -> ``[B, features]``, the goal and velocity
    embeddings appended."""

    def __init__(self, config: NetConfig) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        channels = (config.frames, *config.channels)
        for c_in, c_out in itertools.pairwise(channels):
            layers += [nn.Conv2d(c_in, c_out, 3, stride=2, padding=1), nn.ReLU()]
        layers.append(nn.Flatten())
        self.maps = nn.Sequential(*layers)
        side = config.grid // config.pool // 2 ** len(config.channels)
        self.goal = nn.Sequential(nn.Linear(2, config.embed), nn.ReLU())
        self.velocity = nn.Sequential(nn.Linear(2, config.embed), nn.ReLU())
        self.features = config.channels[-1] * side * side + 2 * config.embed
        self.register_buffer("goal_scale", torch.tensor(config.goal_scale))
        self.register_buffer("velocity_scale", torch.tensor(config.velocity_scale))

    def forward(self, obs: Obs) -> torch.Tensor:
        maps = self.maps(obs["costmap"])
        goal = self.goal(obs["goal"] / self.goal_scale)
        velocity = self.velocity(obs["velocity"] / self.velocity_scale)
        return torch.cat([maps, goal, velocity], dim=-1)


def _head(inputs: int, hidden: tuple[int, ...], outputs: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for width in hidden:
        layers += [nn.Linear(inputs, width), nn.ReLU()]
        inputs = width
    layers.append(nn.Linear(inputs, outputs))
    return nn.Sequential(*layers)


class Actor(nn.Module):
    """``obs -> [B, 2]`` normalised action in ``[-1, 1]`` (tanh)."""

    def __init__(self, config: NetConfig) -> None:
        super().__init__()
        self.trunk = CostmapTrunk(config)
        self.head = _head(self.trunk.features, config.hidden, 2)

    def forward(self, obs: Obs) -> torch.Tensor:
        return torch.tanh(self.head(self.trunk(obs)))


class TwinCritic(nn.Module):
    """``(obs, action [B, 2]) -> (q1 [B], q2 [B])`` with one shared trunk and two heads."""

    def __init__(self, config: NetConfig) -> None:
        super().__init__()
        self.trunk = CostmapTrunk(config)
        self.action1 = nn.Sequential(nn.Linear(2, config.embed), nn.ReLU())
        self.action2 = nn.Sequential(nn.Linear(2, config.embed), nn.ReLU())
        self.q1 = _head(self.trunk.features + config.embed, config.hidden, 1)
        self.q2 = _head(self.trunk.features + config.embed, config.hidden, 1)

    def forward(self, obs: Obs, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        features = self.trunk(obs)
        q1 = self.q1(torch.cat([features, self.action1(action)], dim=-1))
        q2 = self.q2(torch.cat([features, self.action2(action)], dim=-1))
        return q1.squeeze(-1), q2.squeeze(-1)
