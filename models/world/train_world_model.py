"""Train the deep world transition model (:class:`models.world.world_model.WorldNet`) on
collected shards.

Reads top to bottom (CleanRL style): config -> data -> network -> loop -> checkpoint.  The run
directory holds ``config.json``, ``log.jsonl`` (one JSON line per evaluation), ``last.pt``
(atomic; a killed run started again with the same ``--out`` resumes from it) and ``final.pt``.
Batches are drawn with ``np.random.default_rng([seed, step])``, so a resumed run sees the same
batches as an uninterrupted one.

Ship the default checkpoint (collect, then train)::

    python -m models.world.data --out data/world_model/train --seed 0
    python -m models.world.data --out data/world_model/val --episodes 3 --seed 50000
    python -m models.world.train_world_model --export models/checkpoints/world_model.pt
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from tqdm import tqdm

from envs.files import write_text_atomic
from models.cli_util import NonNegativeInt, PositiveFloat, PositiveInt, parse
from models.world.data import load_shards
from models.world.world_model import NetConfig, WorldNet, load_checkpoint, save_checkpoint


@dataclass(frozen=True)
class TrainConfig:
    """Train the deep world transition model on collected shards (every field is a
    command-line flag)."""

    data: str = "data/world_model/train"
    """directory of training shards (models.world.data)"""
    val_data: str = "data/world_model/val"
    """directory of validation shards ('' = none)"""
    out: str = "runs/world_model"
    """run directory: config, log, last.pt (resume), final.pt"""
    export: str = ""
    """also write the final model here, with a .json sidecar ('' = no)"""
    variant: Literal["a", "b"] = "b"
    """b: action-free (default); a: the action as a network input"""
    channels: PositiveInt = 8
    """base conv width of the network"""
    steps: PositiveInt = 2000
    """optimiser steps"""
    batch_size: PositiveInt = 32
    """samples per step"""
    lr: PositiveFloat = 2e-3
    """Adam learning rate"""
    pos_weight: PositiveFloat = 2.0
    """BCE weight of occupied target cells (sparse maps)"""
    velocity_weight: float = 1.0
    """weight of the next-velocity MSE (variant a), per (m/s)^2"""
    eval_every: PositiveInt = 500
    """steps between validation + checkpoint"""
    seed: NonNegativeInt = 0
    """seed of init and batch sampling"""
    threads: PositiveInt = 1
    """torch CPU threads"""


def parse_args(argv: Sequence[str] | None = None) -> TrainConfig:
    """The run settings from the command line (one flag per :class:`TrainConfig` field)."""
    return parse(TrainConfig, argv, "python -m models.world.train_world_model")


def to_tensors(data: dict[str, np.ndarray], idx: np.ndarray) -> dict[str, torch.Tensor]:
    """Float tensors of one batch: maps [B,K,H,W], velocity, action, target [B,H,W], ..."""
    return {
        "maps": torch.from_numpy(data["costmap"][idx].astype(np.float32)),
        "velocity": torch.from_numpy(data["velocity"][idx]),
        "action": torch.from_numpy(data["action"][idx]),
        "target": torch.from_numpy(data["next_current"][idx].astype(np.float32)),
        "next_velocity": torch.from_numpy(data["next_velocity"][idx]),
    }


def losses(
    net: WorldNet, batch: dict[str, torch.Tensor], cfg: TrainConfig
) -> dict[str, torch.Tensor]:
    """Weighted BCE of the next-scan occupancy (current frame) and, variant a, velocity MSE."""
    action = batch["action"] if net.config.variant == "a" else None
    logits, v_next = net(batch["maps"], batch["velocity"], action)
    weight = 1.0 + (cfg.pos_weight - 1.0) * batch["target"]
    bce = torch.nn.functional.binary_cross_entropy_with_logits(logits, batch["target"], weight)
    out = {"bce": bce, "loss": bce}
    if v_next is not None:
        out["velocity_mse"] = ((v_next - batch["next_velocity"]) ** 2).mean()
        out["loss"] = bce + cfg.velocity_weight * out["velocity_mse"]
    return out


@torch.no_grad()
def evaluate(
    net: WorldNet, data: dict[str, np.ndarray], cfg: TrainConfig, limit: int = 1024
) -> dict[str, float]:
    """Mean losses and occupancy IoU (p > 0.5) on up to ``limit`` evenly spaced samples."""
    idx = np.linspace(0, len(data["velocity"]) - 1, min(limit, len(data["velocity"]))).astype(int)
    sums: dict[str, float] = {}
    inter = union = 0.0
    for chunk in np.array_split(idx, max(1, len(idx) // 256)):
        batch = to_tensors(data, chunk)
        for k, v in losses(net, batch, cfg).items():
            sums[k] = sums.get(k, 0.0) + float(v) * len(chunk)
        action = batch["action"] if net.config.variant == "a" else None
        pred = net(batch["maps"], batch["velocity"], action)[0] > 0
        tgt = batch["target"] > 0.5
        inter += float((pred & tgt).sum())
        union += float((pred | tgt).sum())
    out = {k: v / len(idx) for k, v in sums.items()}
    out["iou"] = inter / max(union, 1.0)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m models.world.train_world_model`` (module docstring); returns the exit status."""
    cfg = parse_args(argv)
    torch.set_num_threads(cfg.threads)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out / "config.json", json.dumps(dataclasses.asdict(cfg), indent=2) + "\n")
    train = load_shards(cfg.data)
    val = load_shards(cfg.val_data) if cfg.val_data else None
    torch.manual_seed(cfg.seed)
    net, opt, sched, start = _network(cfg, train["costmap"].shape, out / "last.pt")
    metrics = _train_loop(cfg, net, opt, sched, start, train, val, out)
    # final checkpoint
    net.eval()
    meta = {
        "train_config": dataclasses.asdict(cfg),
        "metrics": metrics,
        "train_samples": len(train["velocity"]),
        "scenarios": [str(s) for s in train["scenario_names"]],
    }
    save_checkpoint(out / "final.pt", net, meta)
    if cfg.export:
        save_checkpoint(cfg.export, net, meta)
    print(json.dumps(metrics))
    return 0


def _network(
    cfg: TrainConfig, shape: tuple[int, ...], last: Path
) -> tuple[WorldNet, torch.optim.Adam, torch.optim.lr_scheduler.CosineAnnealingLR, int]:
    """The network for costmaps of ``shape`` ``[T, K, H, W]``, its Adam optimiser and cosine
    schedule, and the first step: resumed from the checkpoint ``last`` when it exists (else
    step 0), in training mode."""
    net = WorldNet(
        NetConfig(
            variant=cfg.variant, frames=shape[1], height=shape[2], width=shape[3],
            channels=cfg.channels,
        )
    )  # fmt: skip
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=cfg.steps)
    start = 0
    if last.exists():
        net, blob = load_checkpoint(last)
        opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=cfg.steps)
        opt.load_state_dict(blob["extra"]["optimizer"])
        sched.load_state_dict(blob["extra"]["scheduler"])
        start = int(blob["extra"]["step"])
        print(f"resuming {last} at step {start}")
    net.train()
    return net, opt, sched, start


def _train_loop(
    cfg: TrainConfig,
    net: WorldNet,
    opt: torch.optim.Adam,
    sched: torch.optim.lr_scheduler.CosineAnnealingLR,
    start: int,
    train: dict[str, np.ndarray],
    val: dict[str, np.ndarray] | None,
    out: Path,
) -> dict[str, float]:
    """Steps ``start .. cfg.steps - 1`` on seeded batches of ``train``; every ``eval_every``
    steps and at the last one the metrics (validation on ``val`` when given) go to
    ``out/log.jsonl`` and the resumable checkpoint ``out/last.pt``. Returns the last metrics."""
    n_train = len(train["velocity"])
    metrics: dict[str, float] = {}
    t0 = time.time()
    log = open(out / "log.jsonl", "a")  # noqa: SIM115 (kept open for the whole run)
    for step in tqdm(range(start, cfg.steps), initial=start, total=cfg.steps, desc="train"):
        idx = np.random.default_rng([cfg.seed, step]).integers(0, n_train, cfg.batch_size)
        loss = losses(net, to_tensors(train, idx), cfg)["loss"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        if (step + 1) % cfg.eval_every == 0 or step + 1 == cfg.steps:
            net.eval()
            metrics = {"step": step + 1, "train_loss": loss.item(), "wall_s": time.time() - t0}
            if val is not None:
                metrics.update({f"val_{k}": v for k, v in evaluate(net, val, cfg).items()})
            net.train()
            log.write(json.dumps(metrics) + "\n")
            log.flush()
            extra = {
                "optimizer": opt.state_dict(),
                "scheduler": sched.state_dict(),
                "step": step + 1,
            }
            save_checkpoint(out / "last.pt", net, {"metrics": metrics}, extra=extra)
    log.close()
    return metrics


if __name__ == "__main__":
    raise SystemExit(main())
