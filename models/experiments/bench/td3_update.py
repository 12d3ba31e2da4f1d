"""Time one TD3 update of the navigation networks: the trunk variants that ``docs/training.md``
compares (the CPU levers: pooling, a trunk per critic head, 3-D convolutions), then the levers
on the computation of the update itself (``docs/training.md``, "Training speed").

``cbfqp bench td3-update [--batch 64] [--repeats 40] [--threads 1] [--compile]`` prints:

* per network variant, the median wall time of :meth:`models.rl.td3.TD3.update` on a random
  batch of binary maps (ms) and its ratio to the default network;
* per lever of the update, on the default network: the median wall and process CPU time of an
  update (the mean of a critic-only and a critic-plus-actor update) and the median, over
  rounds, of its ratio to the update with every lever off. The cases run interleaved, one
  pair of updates each per round, so that a change of the machine's load hits them alike.
  The levers: each switch of :class:`models.rl.td3.UpdateSpeed` alone and all of them (the
  default), Adam fused / foreach / one tensor at a time, and three that the default leaves
  out: channels-last convolutions, bfloat16 autocast and (``--compile``, about a minute of
  compilation) ``torch.compile`` of the four networks;
* the replay sample of a batch (:meth:`models.rl.replay.ReplayBuffer.sample` and the tensors),
  and the bit-packed maps' unpacking by a lookup table (what the buffer does) against
  ``np.unpackbits`` and a cast, in microseconds, interleaved as well.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import torch

from models.cli_util import PositiveInt
from models.experiments.bench.options import BenchOptions
from models.rl.networks import Actor, NetConfig, TwinCritic, to_tensors
from models.rl.replay import Field, ReplayBuffer
from models.rl.td3 import TD3, TD3Config, UpdateSpeed
from models.rl.train import replay_obs_fields

VARIANTS: dict[str, NetConfig] = {
    "default (2-D, pool 2, shared critic trunk)": NetConfig(),
    "full resolution (pool 1)": NetConfig(pool=1),
    "a trunk per critic head": NetConfig(shared_critic_trunk=False),
    "3-D, the lab's channels 4-8-16-32": NetConfig(conv="3d", channels=(4, 8, 16, 32)),
}

_OFF = UpdateSpeed(freeze_critic=False, first_head_only=False, foreach_polyak=False)


@dataclass(frozen=True)
class Lever:
    """One way of computing the update (a row of the levers' table)."""

    speed: UpdateSpeed = field(default_factory=UpdateSpeed)
    adam: Literal["fused", "foreach", "loop"] = "fused"
    channels_last: bool = False
    bf16: bool = False
    compiled: bool = False


BASELINE = "every lever off"
LEVERS: dict[str, Lever] = {
    BASELINE: Lever(_OFF),
    "frozen critic in the actor step": Lever(UpdateSpeed(True, False, False)),
    "the first critic head alone in the actor step": Lever(UpdateSpeed(False, True, False)),
    "one foreach call for the Polyak step": Lever(UpdateSpeed(False, False, True)),
    "all three (the default)": Lever(),
    "the default, Adam foreach instead of fused": Lever(adam="foreach"),
    "the default, Adam one tensor at a time": Lever(adam="loop"),
    "the default + channels-last convolutions (left out)": Lever(channels_last=True),
    "the default + bfloat16 autocast (left out)": Lever(bf16=True),
    "the default + torch.compile of the networks (left out)": Lever(compiled=True),
}
"""The cases of the levers' table; the compiled one runs with ``--compile`` only."""


def _obs(net: NetConfig, batch: int, g: torch.Generator) -> dict[str, torch.Tensor]:
    side = net.grid // net.pool
    maps = (torch.rand(batch, net.frames, side, side, generator=g) < 0.1).float()
    return {"costmap": maps, "goal": torch.randn(batch, 2, generator=g),
            "velocity": torch.randn(batch, 2, generator=g)}  # fmt: skip


def _batch(net: NetConfig, batch: int, seed: int) -> tuple[Any, ...]:
    g = torch.Generator().manual_seed(seed)
    return (_obs(net, batch, g), torch.rand(batch, 2, generator=g) * 2 - 1,
            torch.randn(batch, generator=g), _obs(net, batch, g), torch.zeros(batch))  # fmt: skip


def update_ms(net: NetConfig, batch: int = 64, repeats: int = 40, seed: int = 0) -> float:
    """Median ms of one TD3 update (critics and, every second call, the actor) at ``batch``."""
    torch.manual_seed(seed)
    agent = TD3(Actor(net), TwinCritic(net), TD3Config(), seed=seed)
    args = _batch(net, batch, seed)
    for _ in range(4):  # warm-up
        agent.update(*args)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        agent.update(*args)
        times.append(time.perf_counter() - start)
    return float(np.median(times) * 1e3)


def _lever_agent(lever: Lever, net: NetConfig, seed: int) -> TD3:
    torch.manual_seed(seed)
    actor, critic = Actor(net), TwinCritic(net)
    if lever.channels_last:
        actor, critic = (m.to(memory_format=torch.channels_last) for m in (actor, critic))
    agent = TD3(actor, critic, TD3Config(), seed=seed, speed=lever.speed)
    if lever.adam != "fused":
        options = {"foreach": lever.adam == "foreach", "fused": False}
        agent.actor_optimizer = torch.optim.Adam(actor.parameters(), lr=1e-4, **options)
        agent.critic_optimizer = torch.optim.Adam(critic.parameters(), lr=1e-4, **options)
    if lever.compiled:
        for module in (agent.actor, agent.critic, agent.actor_target, agent.critic_target):
            module.compile()
    return agent


def lever_times(
    levers: dict[str, Lever], net: NetConfig, batch: int, repeats: int, seed: int = 0
) -> dict[str, dict[str, float]]:
    """Per lever: median wall and CPU ms of one update and the median ratio to the first
    lever, the cases interleaved (module docstring); ``warmup_s``: the first 4 updates (the
    compilation, for a compiled case)."""
    agents, inputs, warmup = {}, {}, {}
    for name, lever in levers.items():
        agents[name] = _lever_agent(lever, net, seed)
        args = _batch(net, batch, seed)
        if lever.channels_last:
            for obs in (args[0], args[3]):
                obs["costmap"] = obs["costmap"].contiguous(memory_format=torch.channels_last)
        inputs[name] = args
        start = time.perf_counter()
        for _ in range(4):
            _timed_pair(agents[name], args, lever.bf16)
        warmup[name] = time.perf_counter() - start
    wall: dict[str, list[float]] = {name: [] for name in levers}
    cpu: dict[str, list[float]] = {name: [] for name in levers}
    for _ in range(repeats):
        for name, lever in levers.items():
            w, c = _timed_pair(agents[name], inputs[name], lever.bf16)
            wall[name].append(w)
            cpu[name].append(c)
    base = np.array(wall[next(iter(levers))])
    rows = {}
    for name in levers:
        ratio = float(np.median(np.array(wall[name]) / base))
        rows[name] = {"update_ms": float(np.median(wall[name])), "ratio": ratio,
                      "cpu_ms": float(np.median(cpu[name])), "warmup_s": warmup[name]}  # fmt: skip
    return rows


def _timed_pair(agent: TD3, args: tuple[Any, ...], bf16: bool) -> tuple[float, float]:
    """Wall and CPU ms per update of two updates (one with the actor step)."""
    start, cpu = time.perf_counter(), time.process_time()
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
        agent.update(*args)
        agent.update(*args)
    return (time.perf_counter() - start) * 500, (time.process_time() - cpu) * 500


def _unpack_bits_then_cast(f: Field, stored: np.ndarray) -> np.ndarray:
    """The unpacking before the lookup table: ``np.unpackbits``, then a cast."""
    bits = np.unpackbits(stored, axis=-1, count=f.shape[-1])
    return bits.astype(f.dtype, copy=False)


def sample_times(
    net: NetConfig, batch: int, repeats: int, filled: int = 20_000, seed: int = 0
) -> dict[str, float]:
    """Median us of a replay sample of ``batch`` (and the float32 tensors), and of the unpacking
    of ``2 * batch`` packed map stacks by the lookup table and by ``np.unpackbits`` (the same
    values), on a buffer of ``filled`` random transitions; interleaved."""
    rng = np.random.default_rng(seed)
    fields = replay_obs_fields(net)
    data = {"action": Field((2,)), "reward": Field(()), "done": Field(())}
    buffer = ReplayBuffer(filled, fields, data, seed)

    def obs(n: int) -> dict[str, np.ndarray]:
        out = {k: rng.random((n, *f.shape)) < 0.1 for k, f in fields.items() if f.binary}
        return out | {k: rng.normal(size=(n, *f.shape)) for k, f in fields.items() if not f.binary}

    slots = buffer.start(obs(16))
    for _ in range(filled // 16):
        slots = buffer.add(slots, obs(16), action=rng.uniform(-1, 1, (16, 2)),
                           reward=rng.normal(size=16), done=np.zeros(16))  # fmt: skip
    name = next(k for k, f in fields.items() if f.binary)
    f, packed = fields[name], buffer._obs[name][rng.integers(0, filled, 2 * batch)]
    cases = {
        "sample_us": lambda: to_tensors(buffer.sample(batch)),
        "unpack_table_us": lambda: f.unpack(packed),
        "unpack_bits_us": lambda: _unpack_bits_then_cast(f, packed),
    }
    times: dict[str, list[float]] = {k: [] for k in cases}
    for _ in range(max(repeats, 20)):
        for key, case in cases.items():
            start = time.perf_counter()
            case()
            times[key].append((time.perf_counter() - start) * 1e6)
    return {k: float(np.median(v)) for k, v in times.items()}


@dataclass
class Config(BenchOptions):
    """One TD3 update of each network variant and with each lever of the update."""

    batch: PositiveInt = 64
    """batch size"""
    repeats: PositiveInt = 40
    """timed updates per network variant, and rounds of the levers' table"""
    threads: PositiveInt = 1
    """torch threads"""
    compile: bool = False
    """also time torch.compile of the four networks (about a minute of compilation)"""


def run(args: Config) -> tuple[dict[str, Any], str]:
    """Measure (module docstring) with denormals flushed, as training does, and switch the
    flushing off again afterwards (it is process-wide: left on, it would change the numerics
    of whatever runs next in the process); returns the JSON object and its markdown tables."""
    torch.set_flush_denormal(True)
    try:
        return _measure(args)
    finally:
        torch.set_flush_denormal(False)


def _measure(args: Config) -> tuple[dict[str, Any], str]:
    if args.quick:
        args.batch, args.repeats = min(args.batch, 4), min(args.repeats, 2)
    torch.set_num_threads(args.threads)
    variants: dict[str, dict[str, float]] = {}
    base = None
    for name, net in VARIANTS.items():
        ms = update_ms(net, args.batch, args.repeats)
        base = base or ms
        variants[name] = {"update_ms": ms, "ratio": ms / base}
    levers = {k: v for k, v in LEVERS.items() if args.compile or not v.compiled}
    lever_rows = lever_times(levers, NetConfig(), args.batch, args.repeats)
    sample = sample_times(NetConfig(), args.batch, args.repeats)
    head = f"batch {args.batch}, {args.threads} torch thread(s)"
    lines = [
        f"### One TD3 update per network ({head}, median of {args.repeats})",
        "",
        "| network | median ms | against the default |",
        "|---|---|---|",
    ]
    for name, v in variants.items():
        lines.append(f"| {name} | {v['update_ms']:.1f} | {v['ratio']:.2f}x |")
    lines += [
        "",
        f"### The levers of the update, default network ({head}, {args.repeats} interleaved "
        "rounds)",
        "",
        f"| update | median ms (wall) | median ms (CPU) | against {BASELINE} "
        "| first 4 updates, s |",
        "|---|---|---|---|---|",
    ]
    for name, v in lever_rows.items():
        lines.append(
            f"| {name} | {v['update_ms']:.2f} | {v['cpu_ms']:.2f} | {v['ratio']:.3f} | "
            f"{v['warmup_s']:.2f} |"
        )
    update_us = lever_rows["all three (the default)"]["update_ms"] * 1e3
    lines += [
        "",
        f"### The replay sample of a batch of {args.batch} (median us)",
        "",
        "| step | median us | share of a default update |",
        "|---|---|---|",
        f"| sample and tensors | {sample['sample_us']:.0f} | "
        f"{sample['sample_us'] / update_us:.1%} |",
        f"| unpack {2 * args.batch} map stacks: lookup table (the buffer's) | "
        f"{sample['unpack_table_us']:.0f} | {sample['unpack_table_us'] / update_us:.1%} |",
        f"| unpack {2 * args.batch} map stacks: np.unpackbits and a cast | "
        f"{sample['unpack_bits_us']:.0f} | {sample['unpack_bits_us'] / update_us:.1%} |",
    ]
    results = {"batch": args.batch, "repeats": args.repeats, "threads": args.threads,
               "quick": bool(args.quick), "variants": variants, "levers": lever_rows,
               "sample": sample}  # fmt: skip
    return results, "\n".join(lines)


if __name__ == "__main__":
    from models.experiments.bench.__main__ import main

    raise SystemExit(main(["td3-update", *sys.argv[1:]]))
