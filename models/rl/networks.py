"""Actor and twin critic for the robots: stacked costmaps (or raw scans), goal and velocity in,
``(v, w)`` out.

Two observation trunks, picked by :attr:`NetConfig.inputs`, under the same heads (fully
connected ``hidden`` widths, tanh on the actor's output; the twin critic computes the trunk ONCE
for both heads, unless :attr:`NetConfig.shared_critic_trunk` is off, and embeds the action to
``embed``):

* ``"costmap"`` (:class:`CostmapTrunk`, the default), after the lab's model-free TD3 for this
  family of policies (costmap trunk with 4, 8, 16, 32 channels; goal and velocity each
  embedded to 32; fully connected 256 -> 256 -> 64 -> 2), shrunk for the CPU: the trunk is
  2-D by default, the K frames of the stack are its input channels (``conv = "3d"`` gives the
  lab's 3-D convolutions over the frames, several times slower per update; the figures are in
  ``docs/training.md``); the binary ``64 x 64`` maps are max-pooled by ``pool``
  before they reach the network, by :func:`pool_costmap` in numpy when the robot acts and
  when a transition is stored (an occupied cell stays occupied in the coarser map; the replay
  memory holds the small maps), then three stride-2 convolutions bring them to ``32 x 4 x 4``
  (at ``pool = 2``);
* ``"scan"`` (:class:`ScanTrunk`), after Long et al., "Towards optimally decentralized
  multi-robot collision avoidance via deep reinforcement learning" (ICRA 2018): the last K raw
  lidar scans as the input channels of two stride-2 1-D convolutions over the beams (32
  filters of width 5, 32 of width 3, no padding), a fully connected layer of 256, then the
  scaled goal and velocity appended unembedded.

Inputs (one robot per row, float32, from :func:`network_inputs`): ``costmap [B, K, 64 / pool,
64 / pool]`` in {0, 1} (from :func:`pool_costmap`) or ``scan [B, K, beams]`` in [0, 1] (ranges
divided by ``max_range``), ``goal [B, 2]`` (robot frame, m; divided by ``goal_scale``),
``velocity [B, 2]`` (m/s, rad/s; divided by the box's largest magnitudes). The actor's output
is the normalised action in ``[-1, 1]^2`` (:func:`models.rl.td3.scale_action` maps it to the
box). The env that feeds a network must stack K = ``frames`` observations (and, for scans,
have ``beams`` beams of ``max_range``): :func:`env_options` gives those core options.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch
from torch import nn

from cbfqp.specs import (
    Choice,
    Instance,
    Int,
    Interval,
    IntTuple,
    Real,
    RealTuple,
    Spec,
    validate_fields,
)

Obs = dict[str, torch.Tensor]


@dataclass(frozen=True)
class NetConfig:
    """Shape of the actor and critic networks (see the module docstring)."""

    inputs: Literal["costmap", "scan"] = "costmap"
    """observation trunk: stacked binary costmaps (2-D conv) or raw lidar scans (1-D conv)"""
    frames: int = 4
    """K, costmap frames or scans in the stack (the env's ``history``)"""
    grid: int = 64
    """cells per side of the costmap"""
    pool: int = 2
    """max-pool factor applied to the binary maps before the first convolution"""
    channels: tuple[int, ...] = (8, 16, 32)
    """output channels of the convolutions (the input has K channels, or 1 with ``conv = "3d"``)"""
    conv: Literal["2d", "3d"] = "2d"
    """costmap trunk: 2-D convolutions with the K frames as input channels, or 3-D ones over
    (frames, rows, cols) as in the lab's network (stride 1 over the frames, 2 over the map)"""
    embed: int = 32
    """width of the goal, velocity and (critic) action embeddings"""
    hidden: tuple[int, ...] = (256, 256, 64)
    """widths of the fully connected layers before the output"""
    shared_critic_trunk: bool = True
    """the twin critic's two heads read one trunk (False: each has its own, as in TD3's paper)"""
    goal_scale: float = 5.0
    """m; the goal vector is divided by this"""
    velocity_scale: tuple[float, float] = (1.0, 1.5)
    """m/s, rad/s; the velocity is divided by these"""
    beams: int = 360
    """scan inputs: lidar beams per scan (the env's ``num_beams``)"""
    max_range: float = 4.0
    """scan inputs: m, the lidar range (the env's ``max_range``); the ranges are divided by it"""
    scan_channels: tuple[int, ...] = (32, 32)
    """scan inputs: output channels of the stride-2 1-D convolutions (the input has K)"""
    scan_kernels: tuple[int, ...] = (5, 3)
    """scan inputs: kernel widths (beams) of those convolutions, one per layer, no padding"""
    scan_hidden: int = 256
    """scan inputs: width of the fully connected layer after the convolutions"""

    def __post_init__(self) -> None:
        """Check every field by ``_NET_SPECS`` (:mod:`cbfqp.specs`; lists given for the tuple
        fields become tuples, ints for the float fields floats), then the shapes.

        Raises:
            ValueError: a field of the wrong type or out of range (the message names it,
                ``NetConfig.<field> must be ..., got ...``): the sizes must be integers >= 1
                (``channels`` non-empty, ``grid / pool`` divisible by ``2 ** len(channels)``
                for costmap inputs), the scales and ``max_range`` finite and > 0
                (``goal_scale = 0`` would give NaN actions).
        """
        validate_fields(self, _NET_SPECS)
        side, halvings = self.grid // self.pool, 2 ** len(self.channels)
        if self.inputs == "costmap" and (self.grid % self.pool or side % halvings):
            raise ValueError(
                f"NetConfig: grid {self.grid} must be divisible by pool {self.pool}, and the "
                f"pooled side {side} by 2 ** len(channels) = {halvings}"
            )
        if len(self.scan_channels) != len(self.scan_kernels):
            raise ValueError(
                f"NetConfig.scan_channels {self.scan_channels} and scan_kernels "
                f"{self.scan_kernels} must have one entry per layer"
            )


_SIZE = Int(Interval(1))
_SIZES = IntTuple(Interval(1))
_SCALE = Interval(0.0, low_open=True)
_NET_SPECS: Mapping[str, Spec] = {
    "inputs": Choice(("costmap", "scan")),
    "frames": _SIZE,
    "grid": _SIZE,
    "pool": _SIZE,
    "channels": IntTuple(Interval(1), min_length=1),
    "conv": Choice(("2d", "3d")),
    "embed": _SIZE,
    "hidden": _SIZES,
    "shared_critic_trunk": Instance(bool),
    "goal_scale": Real(Interval(0.0, low_open=True, unit="m")),
    "velocity_scale": RealTuple(_SCALE, length=2),
    "beams": _SIZE,
    "max_range": Real(Interval(0.0, low_open=True, unit="m")),
    "scan_channels": _SIZES,
    "scan_kernels": _SIZES,
    "scan_hidden": _SIZE,
}
"""The check of each :class:`NetConfig` field (the sizes integers >= 1, the scales > 0)."""


def env_options(net: NetConfig) -> dict[str, Any]:
    """The core options (:data:`envs.core.CORE_OPTIONS`, keyword arguments of
    :class:`envs.MultiRobotNavGymEnv`) an env needs to feed ``net``: ``history`` = ``frames``,
    and for scan inputs ``num_beams`` and ``max_range``."""
    options: dict[str, Any] = {"history": net.frames}
    if net.inputs == "scan":
        options |= {"num_beams": net.beams, "max_range": net.max_range}
    return options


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


def network_inputs(obs: Mapping[str, np.ndarray], net: NetConfig) -> dict[str, np.ndarray]:
    """The inputs of a team observation ``[N, ...]`` (``docs/conventions.md``): for costmap
    inputs ``costmap`` thresholded at 0.5 and pooled (:func:`pool_costmap`, bool), for scan
    inputs ``scan [N, K, beams]`` float32 divided by ``max_range``; goal and velocity as float32.

    Raises:
        ValueError: the observation does not stack ``frames`` maps or scans (or has another
            number of beams): the env was not made with :func:`env_options`.
    """
    stack = np.asarray(obs[net.inputs])
    scan = net.inputs == "scan"
    expected = (net.frames, net.beams) if scan else (net.frames,)
    if stack.shape[1 : 1 + len(expected)] != expected:
        dims = ", ".join(map(str, expected)) + ("" if scan else ", H, W")
        raise ValueError(
            f"the network takes {net.inputs} [N, {dims}], got {list(stack.shape)}: make the env "
            f"with {env_options(net)}"
        )
    if scan:
        features = {"scan": stack.astype(np.float32) / np.float32(net.max_range)}
    else:
        features = {"costmap": pool_costmap(stack > 0.5, net.pool)}
    return features | {
        "goal": np.asarray(obs["goal"], dtype=np.float32),
        "velocity": np.asarray(obs["velocity"], dtype=np.float32),
    }


def to_tensors(arrays: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
    """float32 tensors of a dict of arrays (network inputs or a replay batch)."""
    return {k: torch.as_tensor(np.asarray(v, dtype=np.float32)) for k, v in arrays.items()}


class CostmapTrunk(nn.Module):
    """``[B, K, G / pool, G / pool]`` binary maps -> ``[B, features]``, the goal and velocity
    embeddings appended. With ``conv = "2d"`` the K frames are the input channels of stride-2
    2-D convolutions; with ``"3d"`` the stack is one input channel of 3-D convolutions (kernel
    3, padding 1, stride 1 over the K frames and 2 over the map), so the frame axis is kept to
    the flatten (each kernel mixes neighbouring frames) and the features are K times as many."""

    def __init__(self, config: NetConfig) -> None:
        super().__init__()
        three_d = config.conv == "3d"
        layers: list[nn.Module] = [nn.Unflatten(1, (1, config.frames))] if three_d else []
        channels = (1 if three_d else config.frames, *config.channels)
        for c_in, c_out in itertools.pairwise(channels):
            conv = (
                nn.Conv3d(c_in, c_out, 3, stride=(1, 2, 2), padding=1)
                if three_d
                else nn.Conv2d(c_in, c_out, 3, stride=2, padding=1)
            )
            layers += [conv, nn.ReLU()]
        layers.append(nn.Flatten())
        self.maps = nn.Sequential(*layers)
        side = config.grid // config.pool // 2 ** len(config.channels)
        depth = config.frames if three_d else 1
        self.goal = nn.Sequential(nn.Linear(2, config.embed), nn.ReLU())
        self.velocity = nn.Sequential(nn.Linear(2, config.embed), nn.ReLU())
        self.features = config.channels[-1] * depth * side * side + 2 * config.embed
        self.register_buffer("goal_scale", torch.tensor(config.goal_scale))
        self.register_buffer("velocity_scale", torch.tensor(config.velocity_scale))

    def forward(self, obs: Obs) -> torch.Tensor:
        maps = self.maps(obs["costmap"])
        goal = self.goal(obs["goal"] / self.goal_scale)
        velocity = self.velocity(obs["velocity"] / self.velocity_scale)
        return torch.cat([maps, goal, velocity], dim=-1)


class ScanTrunk(nn.Module):
    """``[B, K, beams]`` normalised scans -> ``[B, features]``: stride-2 1-D convolutions over
    the beams (the K scans are the input channels), a fully connected layer of
    ``scan_hidden``, then the scaled goal and velocity appended as they are (Long et al.)."""

    def __init__(self, config: NetConfig) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        channels, length = config.frames, config.beams
        for c_out, kernel in zip(config.scan_channels, config.scan_kernels, strict=True):
            layers += [nn.Conv1d(channels, c_out, kernel, stride=2), nn.ReLU()]
            channels, length = c_out, (length - kernel) // 2 + 1
        if length < 1:
            raise ValueError(f"{config.beams} beams are too few for kernels {config.scan_kernels}")
        layers += [nn.Flatten(), nn.Linear(channels * length, config.scan_hidden), nn.ReLU()]
        self.scans = nn.Sequential(*layers)
        self.features = config.scan_hidden + 4
        self.register_buffer("goal_scale", torch.tensor(config.goal_scale))
        self.register_buffer("velocity_scale", torch.tensor(config.velocity_scale))

    def forward(self, obs: Obs) -> torch.Tensor:
        scans = self.scans(obs["scan"])
        goal = obs["goal"] / self.goal_scale
        velocity = obs["velocity"] / self.velocity_scale
        return torch.cat([scans, goal, velocity], dim=-1)


def make_trunk(config: NetConfig) -> CostmapTrunk | ScanTrunk:
    """The observation trunk of ``config.inputs``."""
    return ScanTrunk(config) if config.inputs == "scan" else CostmapTrunk(config)


def _head(inputs: int, hidden: tuple[int, ...], outputs: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for width in hidden:
        layers += [nn.Linear(inputs, width), nn.ReLU()]
        inputs = width
    layers.append(nn.Linear(inputs, outputs))
    return nn.Sequential(*layers)


class Actor(nn.Module):
    """``obs -> [B, 2]`` normalised action in ``[-1, 1]``: the tanh of :meth:`pre_activation`."""

    def __init__(self, config: NetConfig) -> None:
        super().__init__()
        self.trunk = make_trunk(config)
        self.head = _head(self.trunk.features, config.hidden, 2)

    def pre_activation(self, obs: Obs) -> torch.Tensor:
        """``[B, 2]``, the head's output before the tanh (unbounded)."""
        return self.head(self.trunk(obs))

    def forward(self, obs: Obs) -> torch.Tensor:
        return torch.tanh(self.pre_activation(obs))


class TwinCritic(nn.Module):
    """``(obs, action [B, 2]) -> (q1 [B], q2 [B])``: two heads over one shared trunk, or over
    a trunk each (``trunk`` and ``trunk2``) when ``config.shared_critic_trunk`` is off."""

    def __init__(self, config: NetConfig) -> None:
        super().__init__()
        self.trunk = make_trunk(config)
        self.trunk2 = None if config.shared_critic_trunk else make_trunk(config)
        self.action1 = nn.Sequential(nn.Linear(2, config.embed), nn.ReLU())
        self.action2 = nn.Sequential(nn.Linear(2, config.embed), nn.ReLU())
        self.q1 = _head(self.trunk.features + config.embed, config.hidden, 1)
        self.q2 = _head(self.trunk.features + config.embed, config.hidden, 1)

    def first_q(self, obs: Obs, action: torch.Tensor) -> torch.Tensor:
        """``q1 [B]`` alone, the same numbers as ``forward(obs, action)[0]`` (what the actor
        step of :class:`models.rl.td3.TD3` needs)."""
        return self.q1(torch.cat([self.trunk(obs), self.action1(action)], dim=-1)).squeeze(-1)

    def forward(self, obs: Obs, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        features = self.trunk(obs)
        features2 = features if self.trunk2 is None else self.trunk2(obs)
        q1 = self.q1(torch.cat([features, self.action1(action)], dim=-1))
        q2 = self.q2(torch.cat([features2, self.action2(action)], dim=-1))
        return q1.squeeze(-1), q2.squeeze(-1)
