"""Has a TD3 run's actor saturated at standing still? Its speed output and its critic's slope.

``python -m models.rl.saturation RUN [RUN ...] [--samples 2048]`` reads each run folder's latest
training checkpoint (``RUN/checkpoint``, checked as a resumed run checks it:
:func:`models.rl.train.load_checkpoint`), draws ``--samples`` observations from its replay
memory (seeded, ``--seed``), and reports, per run:

* ``episode``: the checkpoint's episode;
* ``v_median`` (m/s): the median speed the actor asks for, ``v = (a_v + 1) / 2`` of its
  normalised action (the unicycle box ``v`` in [0, 1] m/s);
* ``pre_activation_median``: the median of the actor's speed output before its tanh; far below
  0, the tanh is flat there;
* ``saturated``: the fraction of samples where ``1 - tanh^2 < 0.01`` on the speed, i.e. where
  the actor's speed passes less than a hundredth of the critic's gradient back;
* ``q_at_speed``: the critic's first head, averaged over the samples, at the actor's own turn
  rate and the speeds 0, 0.25, 0.5 and 1 m/s (a value that falls with speed says that moving
  is worse).

A run whose robots all time out without colliding and without arriving, with ``saturated``
near 1 and ``v_median`` 0, has collapsed into standing still: with the tanh flat, the actor
cannot leave ``v = 0`` whatever the critic learns afterwards (docs/training.md, "Why the
unfiltered learners stood still"). Output: a markdown table, then one JSON line.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import tyro

from models.cli_util import PositiveInt, fail, parse

SPEEDS = (0.0, 0.25, 0.5, 1.0)
"""Speeds (m/s) at which ``q_at_speed`` asks the critic."""
PROG = "python -m models.rl.saturation"


def saturation(run: Path, samples: int = 2048, seed: int = 0) -> dict[str, Any]:
    """The figures of the module docstring for the run folder ``run``.

    Raises:
        FileNotFoundError: ``run`` has no ``config.json`` or no checkpoint.
        models.checkpoint.CheckpointError: the checkpoint fails its checks.
    """
    import numpy as np
    import torch

    from models.rl.networks import Actor, TwinCritic, to_tensors
    from models.rl.policy import net_config
    from models.rl.td3 import TD3, TD3Config
    from models.rl.train import load_checkpoint, replay_obs_fields

    config = json.loads((run / "config.json").read_text())
    net = net_config(config["net"])
    agent = TD3(Actor(net), TwinCritic(net), TD3Config(**config["td3"]), seed=seed)
    resumed = load_checkpoint(run, agent)
    if resumed is None:
        raise FileNotFoundError(f"{run}: no checkpoint/ (a finished run keeps its last one)")
    buffer, progress = resumed
    buffer.rng = np.random.default_rng(seed)  # the draw, not the run's own replay state
    batch = to_tensors(buffer.sample(min(samples, len(buffer))))
    obs = {k: batch[f"obs/{k}"] for k in replay_obs_fields(net)}
    with torch.no_grad():
        pre = agent.actor.pre_activation(obs)
        action = torch.tanh(pre)
        speed = (action[:, 0] + 1.0) / 2.0
        q = {}
        for v in SPEEDS:
            trial = action.clone()
            trial[:, 0] = 2.0 * v - 1.0
            q[str(v)] = float(agent.critic.first_q(obs, trial).mean())
    return {
        "run": str(run),
        "episode": int(progress["episode"]),
        "v_median": float(speed.median()),
        "pre_activation_median": float(pre[:, 0].median()),
        "saturated": float((1.0 - action[:, 0] ** 2 < 0.01).float().mean()),
        "q_at_speed": q,
    }


@dataclass
class SaturationConfig:
    """Has a TD3 run's actor saturated at standing still? (module docstring)"""

    runs: tyro.conf.Positional[tuple[Path, ...]]
    """run folders (the --out of python -m models.rl.train), each with its checkpoint/"""
    samples: PositiveInt = 2048
    """observations drawn from each run's replay memory"""
    seed: int = 0
    """seeds the draw"""


def main(argv: Sequence[str] | None = None) -> int:
    """Print the table of :func:`saturation` for each run (markdown), then one JSON line."""
    args = parse(SaturationConfig, argv, PROG)
    if not args.runs:
        fail(PROG, f"expected at least one run folder (see {PROG} --help)")
    records = []
    for run in args.runs:
        try:
            records.append(saturation(run, args.samples, args.seed))
        except (FileNotFoundError, ValueError) as exc:
            fail(PROG, exc)
    header = ["run", "episode", "v median m/s", "speed pre-activation median", "saturated",
              *(f"Q at v = {v}" for v in SPEEDS)]  # fmt: skip
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for r in records:
        cells = [r["run"], str(r["episode"]), f"{r['v_median']:.3f}",
                 f"{r['pre_activation_median']:.2f}", f"{r['saturated']:.2f}",
                 *(f"{r['q_at_speed'][str(v)]:.2f}" for v in SPEEDS)]  # fmt: skip
        lines.append("| " + " | ".join(cells) + " |")
    print("\n".join(lines))
    print(json.dumps(records))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
