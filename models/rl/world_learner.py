"""The deep world model trained alongside the policy (the paper's Algorithm 1, ``p_theta``).

Every robot step of a training episode gives one sample: the stacked obstacle maps and the
velocity at ``t`` and the next scan rasterised in the robot frame at ``t`` (the target of
:class:`models.world.world_model.WorldNet`, :func:`models.world.data.next_scan_in_frame`). The
samples go into their own replay memory (a ring, maps bit-packed), and
:meth:`WorldModelLearner.update` takes one Adam step of the world model's loss
(:func:`models.world.train_world_model.losses`: weighted BCE of the next occupancy) on a uniform
batch. The network is the action-free variant ``"b"`` (:class:`models.world.world_model.
ActionFreeWorldModel`), the shipped default; the filter reads the same network object, so
every update is in the next filter call.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from models.rl.replay import Field
from models.world.train_world_model import TrainConfig as WorldTrainConfig
from models.world.train_world_model import losses
from models.world.world_model import DEFAULT_CHECKPOINT, NetConfig, WorldNet, load_checkpoint


@dataclass(frozen=True)
class WorldLearnerConfig:
    """How the world model learns alongside the policy.

    init: ``"scratch"`` (random weights, seeded) or ``"shipped"`` (the checkpoint that
    ``DeepWorldModel.load()`` reads). capacity: robot samples kept. batch_size: samples per
    update. lr: Adam learning rate. channels: base conv width of a network from scratch.
    """

    init: str = "scratch"
    capacity: int = 50_000
    batch_size: int = 32
    lr: float = 2e-3
    channels: int = 8


class WorldModelLearner:
    """The world network, its optimiser and its replay memory.

    Args:
        config: the learner's settings.
        frames: K, the maps per observation (the env's history); grid: cells per side.
        seed: seeds the initial weights (from scratch) and the batch sampling.
    """

    def __init__(self, config: WorldLearnerConfig, frames: int, grid: int, seed: int) -> None:
        if config.init not in ("scratch", "shipped"):
            raise ValueError(
                f"world model init must be 'scratch' or 'shipped', got {config.init!r}"
            )
        self.config = config
        if config.init == "shipped":
            self.net, _ = load_checkpoint(DEFAULT_CHECKPOINT)
            if self.net.config.frames != frames or self.net.config.height != grid:
                raise ValueError(
                    f"the shipped world model takes {self.net.config.frames} maps of "
                    f"{self.net.config.height} cells, the env gives {frames} of {grid}"
                )
        else:
            with torch.random.fork_rng():
                torch.manual_seed(seed)
                net_config = NetConfig(frames=frames, height=grid, width=grid,
                                       channels=config.channels)  # fmt: skip
                self.net = WorldNet(net_config)
        self.optimizer = torch.optim.Adam(self.net.parameters(), lr=config.lr)
        self.loss_config = WorldTrainConfig()
        self.fields = {
            "maps": Field((frames, grid, grid), binary=True),
            "velocity": Field((2,)),
            "target": Field((grid, grid), binary=True),
        }
        self.data = {k: f.storage(config.capacity) for k, f in self.fields.items()}
        self.added = 0
        self.rng = np.random.default_rng([seed, 7_919])
        self.updates = 0

    def __len__(self) -> int:
        return min(self.added, self.config.capacity)

    def add(self, maps: np.ndarray, velocity: np.ndarray, target: np.ndarray) -> None:
        """Store samples (a ring: the oldest are overwritten): maps ``[B, K, H, W]`` (0/1),
        velocity ``[B, 2]`` (m/s, rad/s) and the next scan in the frame at ``t``, ``[B, H, W]``
        (0/1)."""
        values = {"maps": maps, "velocity": velocity, "target": target}
        rows = (self.added + np.arange(len(velocity))) % self.config.capacity
        for name, f in self.fields.items():
            self.data[name][rows] = f.pack(values[name], f"world/{name}")
        self.added += len(velocity)

    def update(self) -> float:
        """One Adam step on a uniform batch; returns the loss (weighted BCE)."""
        if len(self) == 0:
            raise ValueError("the world model's replay memory is empty")
        rows = self.rng.integers(0, len(self), self.config.batch_size)
        tensors = {
            name: torch.from_numpy(f.unpack(self.data[name][rows]).astype(np.float32))
            for name, f in self.fields.items()
        }
        self.net.train()
        loss = losses(self.net, tensors, self.loss_config)["loss"]
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        self.net.eval()
        self.updates += 1
        return loss.item()

    def state_dict(self) -> dict[str, Any]:
        """Everything to resume: network, optimiser, counters, sampling RNG and the filled part
        of the replay memory (bit-packed)."""
        size = len(self)
        return {
            "net": {k: v.clone() for k, v in self.net.state_dict().items()},
            "optimizer": self.optimizer.state_dict(),
            "updates": self.updates,
            "added": self.added,
            "rng": self.rng.bit_generator.state,
            "data": {k: torch.from_numpy(v[:size].copy()) for k, v in self.data.items()},
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state_dict` returned (same network shape and capacity).

        Raises:
            ValueError: (or ``KeyError``, ``RuntimeError`` from torch) the state does not fit:
                another network, counters that are not integers >= 0, or replay arrays of
                other names, dtypes or shapes than ``len(self)`` samples of this learner's.
        """
        counts = {"updates": state["updates"], "added": state["added"]}
        for name, value in counts.items():
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"world.{name} must be an integer >= 0, got {value!r}")
        size = min(counts["added"], self.config.capacity)
        if not isinstance(state["data"], dict) or state["data"].keys() != self.data.keys():
            raise ValueError(f"world.data must hold the arrays {sorted(self.data)}")
        for name, values in state["data"].items():
            want = self.data[name][:size]
            ok = isinstance(values, torch.Tensor) and values.numpy().dtype == want.dtype
            if not ok or tuple(values.shape) != want.shape:
                raise ValueError(f"world.data.{name} does not hold {size} samples of {want.dtype}")
        self.net.load_state_dict(state["net"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.updates, self.added = counts["updates"], counts["added"]
        self.rng.bit_generator.state = state["rng"]
        for name, values in state["data"].items():
            self.data[name][:size] = values.numpy()
