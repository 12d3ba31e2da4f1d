"""Time one TD3 update of the navigation networks, for the trunk variants that
``docs/training.md`` compares (the CPU levers: pooling, a trunk per critic head, 3-D convolutions).

``python -m models.rl.update_bench [--batch 64] [--repeats 40] [--threads 1]`` prints, per
variant, the median wall time of :meth:`models.rl.td3.TD3.update` on a random batch of binary
maps (ms) and its ratio to the default network, all in one process so the ratios compare.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence

import numpy as np
import torch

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


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--batch", type=int, default=64, help="batch size (default 64)")
    parser.add_argument("--repeats", type=int, default=40, help="timed updates per variant")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    args = parser.parse_args(argv)
    if min(args.batch, args.repeats, args.threads) < 1:
        parser.error("--batch, --repeats and --threads must be >= 1")
    torch.set_num_threads(args.threads)
    base = None
    for name, net in VARIANTS.items():
        ms = update_ms(net, args.batch, args.repeats)
        base = base or ms
        print(f"{name:45s} {ms:8.1f} ms  {ms / base:4.2f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
