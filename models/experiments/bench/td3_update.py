"""Time one TD3 update of the navigation networks, for the trunk variants that
``docs/training.md`` compares (the CPU levers: pooling, a trunk per critic head, 3-D convolutions).

``cbfqp bench td3-update [--batch 64] [--repeats 40] [--threads 1]`` prints, per
variant, the median wall time of :meth:`models.rl.td3.TD3.update` on a random batch of binary
maps (ms) and its ratio to the default network, all in one process so the ratios compare.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from models.cli_util import PositiveInt
from models.experiments.bench.options import BenchOptions
from models.rl.networks import Actor, NetConfig, TwinCritic
from models.rl.td3 import TD3, TD3Config

VARIANTS: dict[str, NetConfig] = {
    "default (2-D, pool 2, shared critic trunk)": NetConfig(),
    "full resolution (pool 1)": NetConfig(pool=1),
    "a trunk per critic head": NetConfig(shared_critic_trunk=False),
    "3-D, the lab's channels 4-8-16-32": NetConfig(conv="3d", channels=(4, 8, 16, 32)),
}


def update_ms(net: NetConfig, batch: int = 64, repeats: int = 40, seed: int = 0) -> float:
    """Median ms of one TD3 update (critics and, every second call, the actor) at ``batch``."""
    g = torch.Generator().manual_seed(seed)
    side = net.grid // net.pool

    def obs() -> dict[str, torch.Tensor]:
        maps = (torch.rand(batch, net.frames, side, side, generator=g) < 0.1).float()
        return {"costmap": maps, "goal": torch.randn(batch, 2, generator=g),
                "velocity": torch.randn(batch, 2, generator=g)}  # fmt: skip

    torch.manual_seed(seed)
    agent = TD3(Actor(net), TwinCritic(net), TD3Config(), seed=seed)
    args = (obs(), torch.rand(batch, 2, generator=g) * 2 - 1, torch.randn(batch, generator=g),
            obs(), torch.zeros(batch))  # fmt: skip
    for _ in range(4):  # warm-up
        agent.update(*args)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        agent.update(*args)
        times.append(time.perf_counter() - start)
    return float(np.median(times) * 1e3)


@dataclass
class Config(BenchOptions):
    """One TD3 update of each network variant."""

    batch: PositiveInt = 64
    """batch size"""
    repeats: PositiveInt = 40
    """timed updates per variant"""
    threads: PositiveInt = 1
    """torch threads"""


def run(args: Config) -> tuple[dict[str, Any], str]:
    """Measure (module docstring); returns the JSON object and its markdown table."""
    if args.quick:
        args.batch, args.repeats = min(args.batch, 4), min(args.repeats, 2)
    torch.set_num_threads(args.threads)
    variants: dict[str, dict[str, float]] = {}
    base = None
    for name, net in VARIANTS.items():
        ms = update_ms(net, args.batch, args.repeats)
        base = base or ms
        variants[name] = {"update_ms": ms, "ratio": ms / base}
    lines = [
        f"### One TD3 update (batch {args.batch}, median of {args.repeats}, "
        f"{args.threads} torch thread(s))",
        "",
        "| network | median ms | against the default |",
        "|---|---|---|",
    ]
    for name, v in variants.items():
        lines.append(f"| {name} | {v['update_ms']:.1f} | {v['ratio']:.2f}x |")
    results = {"batch": args.batch, "repeats": args.repeats, "threads": args.threads,
               "quick": bool(args.quick), "variants": variants}  # fmt: skip
    return results, "\n".join(lines)


if __name__ == "__main__":
    from models.experiments.bench.__main__ import main

    raise SystemExit(main(["td3-update", *sys.argv[1:]]))
