"""Validate world models against the simulator's next observation, per scenario.

Ground truth for a transition (costmap_t, action, scan_{t+1}): the next scan's returns rasterised in
the robot frame at t (shard key ``next_current``, i.e. ``T^-1`` applied to the next observation at
the point level) are obstacle points; moved by the recorded action's exact ego-motion and taken with
the next speed, they give the true ``h_next`` on the current grid (the quasi-static formulas on the
*true* next points).  Metrics (m unless stated), over robots x steps:

- ``h_next_mae``: mean |h_next - h_next_true| over the cells truly occupied next (h_true < r_max);
  on occupied cells every model's ``h`` is the exact current barrier, so this is the ``dh`` error;
- ``min_h_err``: mean |min_ij h_next - min_ij h_next_true| (the robot-level safety value);
- ``iou``: occupancy IoU of the predicted next scan (deep: p > 0.5; quasi-static: the last frame)
  against the true one, in the current frame (unitless);
- ``infeasible``: fraction of robots for which no action of a 5 x 5 grid over the box satisfies
  every considered condition (the slack must absorb something);
- ``missed``: among robots whose true robot-level barrier drops faster than allowed at the
  recorded action (``min h_next_true < (1 - alpha) min h``), the fraction the model's conditions
  did not flag.

``python -m models.world.validate [--data DIR] [--checkpoint PT] [--checkpoint-a PT] [--json]``; the
last line printed is JSON.  ``--figure PATH`` saves bars (and ``<PATH stem>_example.png``, one
predicted map next to the truth).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from cbfqp.barrier import CostmapBarrier
from cbfqp.config import FilterConfig
from cbfqp.world_model import QuasiStaticModel, QuasiStaticPrepared, WorldModel
from envs.files import atomic_path
from models.cli_util import PositiveInt, parse
from models.world.data import load_shards


def true_h_next(
    next_current: np.ndarray, action: np.ndarray, barrier: CostmapBarrier
) -> np.ndarray:
    """True ``h_next`` [N, H, W] on the current grid from the next scan in the current frame."""
    cfg = barrier.config
    n, height, width = next_current.shape
    robot, i, j = np.nonzero(next_current > cfg.barrier.occupancy_threshold)
    prep = QuasiStaticPrepared(
        n,
        robot,
        i * width + j,
        barrier.x[i, j],
        barrier.y[i, j],
        np.zeros((n, height, width)),
        np.zeros((n, height, width), bool),
        cfg.barrier.t_h,
        cfg.barrier.r_min,
        cfg.barrier.r_max,
    )
    f, _ = QuasiStaticModel(cfg.condition.dt).barrier_next(prep, action, jacobian=False)
    out = np.full((n, height * width), cfg.barrier.r_max)
    out[robot, i * width + j] = np.minimum(f, cfg.barrier.r_max)
    return out.reshape(n, height, width)


def _action_grid(cfg: FilterConfig, k: int = 5) -> np.ndarray:
    v = np.linspace(cfg.bounds.v_min, cfg.bounds.v_max, k)
    w = np.linspace(cfg.bounds.w_min, cfg.bounds.w_max, k)
    return np.stack(np.meshgrid(v, w, indexing="ij"), axis=-1).reshape(-1, 2)


def evaluate_model(
    model: WorldModel,
    rows: dict[str, np.ndarray],
    barrier: CostmapBarrier,
    occupancy: np.ndarray | None,
    chunk: int = 256,
) -> dict[str, float]:
    """Metrics of the module docstring for one model on one scenario's rows."""
    cfg = barrier.config
    n = len(rows["action"])
    sums = {"h_next_mae": 0.0, "min_h_err": 0.0, "infeasible": 0.0}
    cells = missed = violating = 0.0
    grid = _action_grid(cfg)
    for s in range(0, n, chunk):
        sl = slice(s, min(n, s + chunk))
        costmap = rows["costmap"][sl].astype(np.float32)
        action = rows["action"][sl].astype(np.float64)
        truth = true_h_next(rows["next_current"][sl], action, barrier)
        prepared = model.prepare(costmap, rows["velocity"][sl], barrier)
        pred = model.predict(prepared, action, jacobian=False)
        relevant = truth < cfg.barrier.r_max
        sums["h_next_mae"] += float(np.abs(pred.h_next - truth)[relevant].sum())
        cells += float(relevant.sum())
        sums["min_h_err"] += float(
            np.abs(pred.h_next.min(axis=(1, 2)) - truth.min(axis=(1, 2))).sum()
        )
        feasible = np.zeros(len(action), dtype=bool)
        for a in grid:
            p = model.predict(prepared, np.repeat(a[None], len(action), 0), jacobian=False)
            margin = np.where(p.considered, p.h_next - (1 - cfg.condition.alpha) * p.h, np.inf)
            feasible |= margin.min(axis=(1, 2)) >= 0
        sums["infeasible"] += float((~feasible).sum())
        h_now = barrier.values(costmap[:, -1], rows["velocity"][sl])
        bad = truth.min(axis=(1, 2)) < (1 - cfg.condition.alpha) * h_now.min(axis=(1, 2))
        margin = np.where(pred.considered, pred.h_next - (1 - cfg.condition.alpha) * pred.h, np.inf)
        flagged = margin.min(axis=(1, 2)) < 0
        violating += float(bad.sum())
        missed += float((bad & ~flagged).sum())
    per_cell = getattr(model, "reference", "") != "softmin"  # softmin: one robot-level row
    out = {
        "h_next_mae": sums["h_next_mae"] / max(cells, 1.0) if per_cell else float("nan"),
        "min_h_err": sums["min_h_err"] / n,
        "infeasible": sums["infeasible"] / n,
        "missed": missed / violating if violating else float("nan"),
        "violating": violating / n,
        "samples": n,
    }
    if occupancy is not None:
        tgt = rows["next_current"] > 0
        out["iou"] = float((occupancy & tgt).sum() / max((occupancy | tgt).sum(), 1))
    return out


def deep_occupancy(model: Any, rows: dict[str, np.ndarray], chunk: int = 256) -> np.ndarray:
    """Predicted next occupancy (p > 0.5) [N, H, W] of a DeepWorldModel, current frame."""
    import torch

    out = []
    with torch.no_grad():
        for s in range(0, len(rows["action"]), chunk):
            maps = torch.from_numpy(rows["costmap"][s : s + chunk].astype(np.float32))
            vel = torch.from_numpy(rows["velocity"][s : s + chunk])
            act = torch.from_numpy(rows["action"][s : s + chunk]) if model.variant == "a" else None
            out.append((model.net(maps, vel, act)[0] > 0).numpy())
    return np.concatenate(out)


def validate(
    data: str | Path,
    checkpoint: str | None,
    checkpoint_a: str | None,
    per_scenario: int = 400,
    references: Sequence[str] = ("nearest",),
    seed: int = 0,
) -> dict[str, Any]:
    """Metrics per scenario and model (module docstring); ``per_scenario`` rows drawn each."""
    from models.world.world_model import DeepWorldModel

    all_rows = load_shards(data)
    barrier = CostmapBarrier()
    rng = np.random.default_rng(seed)
    models: dict[str, tuple[WorldModel, str]] = {"quasi_static": (QuasiStaticModel(), "qs")}
    for ref in references:
        models[f"deep_b_{ref}"] = (DeepWorldModel.load(checkpoint, reference=ref), "deep")
    if checkpoint_a:
        models["deep_a_nearest"] = (DeepWorldModel.load(checkpoint_a), "deep")
        models["deep_a_resample"] = (DeepWorldModel.load(checkpoint_a, resample=True), "deep")
    results: dict[str, Any] = {}
    for sid, name in enumerate(all_rows["scenario_names"]):
        idx = np.flatnonzero(all_rows["scenario"] == sid)
        idx = np.sort(rng.choice(idx, min(per_scenario, len(idx)), replace=False))
        rows = {k: v[idx] for k, v in all_rows.items() if k != "scenario_names"}
        results[str(name)] = {}
        for label, (model, kind) in models.items():
            occ = rows["costmap"][:, -1] > 0 if kind == "qs" else deep_occupancy(model, rows)
            results[str(name)][label] = evaluate_model(model, rows, barrier, occ)
    return results


def plot(results: dict[str, Any], path: str | Path) -> None:
    """Bars of h_next MAE, min-h error and IoU per scenario and model."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenarios = list(results)
    labels = list(results[scenarios[0]])
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    for ax, key in zip(axes, ("h_next_mae", "min_h_err", "iou"), strict=True):
        width = 0.8 / len(labels)
        for k, label in enumerate(labels):
            vals = [results[s][label].get(key, np.nan) for s in scenarios]
            ax.bar(np.arange(len(scenarios)) + k * width, vals, width, label=label)
        ax.set_xticks(np.arange(len(scenarios)) + 0.4 - width / 2, scenarios)
        ax.set_title(key + (" (m)" if key != "iou" else ""))
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)


def plot_example(model: Any, data: str | Path, path: str | Path, scenario: str = "empty_8") -> None:
    """Last frame, predicted next occupancy and true next scan (current frame) for the row of
    ``scenario`` whose map changes most between t and t + dt."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = load_shards(data)
    sid = [str(s) for s in rows["scenario_names"]].index(scenario)
    idx = np.flatnonzero(rows["scenario"] == sid)
    change = (rows["next_current"][idx] != rows["costmap"][idx, -1]).sum(axis=(1, 2))
    k = idx[np.argmax(change)]
    one = {key: v[k : k + 1] for key, v in rows.items() if key != "scenario_names"}
    p = deep_occupancy(model, one, chunk=1)[0]
    panels = [
        ("last frame (t)", one["costmap"][0, -1]),
        ("deep: p > 0.5 (t + dt)", p),
        ("true scan t + dt (frame t)", one["next_current"][0]),
    ]
    fig, axes = plt.subplots(1, 3, figsize=(10, 3.6))
    for ax, (title, img) in zip(axes, panels, strict=True):
        ax.imshow(img, cmap="gray_r", extent=(3.2, -3.2, -3.2, 3.2))
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)


@dataclass
class ValidateConfig:
    """Deep vs quasi-static world model, per scenario."""

    data: str = "data/world_model/val"
    """validation shards"""
    checkpoint: str | None = None
    """variant-b checkpoint (default: the shipped one)"""
    checkpoint_a: str | None = None
    """optional variant-a checkpoint"""
    per_scenario: PositiveInt = 400
    """rows per scenario"""
    references: list[Literal["nearest", "raw", "softmin"]] = field(
        default_factory=lambda: ["nearest"]
    )
    """free-now/predicted-occupied handling(s)"""
    figure: str | None = None
    """save a bar chart here (png), and one predicted map next to the truth beside it"""
    json: bool = False
    """print only the JSON line"""


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m models.world.validate`` (module docstring); returns the exit status."""
    args = parse(ValidateConfig, argv, "python -m models.world.validate")
    results = validate(
        args.data, args.checkpoint, args.checkpoint_a, args.per_scenario, args.references
    )
    if args.figure:
        from models.world.world_model import DeepWorldModel

        plot(results, args.figure)
        example = Path(args.figure).with_name(Path(args.figure).stem + "_example.png")
        plot_example(DeepWorldModel.load(args.checkpoint), args.data, example)
    if not args.json:
        keys = ("h_next_mae", "min_h_err", "iou", "infeasible", "missed")
        print(f"{'scenario':10s} {'model':18s} " + " ".join(f"{k:>10s}" for k in keys))
        for s, per in results.items():
            for label, m in per.items():
                print(f"{s:10s} {label:18s} " + " ".join(f"{m.get(k, np.nan):10.4f}" for k in keys))
    print(json.dumps(results))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
