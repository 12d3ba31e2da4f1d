"""The paper's Fig. 3 from a results folder alone: the training curves of each learned method
(:func:`training_curves`), their plot (:func:`plot_training_curves`, PNG) and their CSV
(:func:`curves_csv`).

A method's curve, per :data:`~models.experiments.table1.config.CURVE_METRICS` column of its
seeds' ``episodes.csv``: each seed smoothed by a trailing moving average, cut to the shortest
seed's length, then the mean and sample std (``ddof = 1``; none for one seed) over the seeds,
per episode. matplotlib (Agg) is imported only to plot.
"""

from __future__ import annotations

import csv
from collections.abc import Collection, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from envs.files import atomic_path, csv_text
from models.experiments.table1.config import CURVE_METRICS, scenario_label
from models.experiments.table1.stats import moving_average, stat

__all__ = ["Curve", "curves_csv", "plot_training_curves", "training_curves"]


@dataclass
class Curve:
    """One method's training curves over seeds.

    Attributes:
        method: training method.
        seeds: the seeds with an ``episodes.csv``.
        lengths: episodes each of those seeds has reached.
        episodes: the common length plotted (the shortest seed's).
        mean: metric -> per-episode mean over seeds of the smoothed curves.
        std: metric -> per-episode sample std over seeds (None for one seed).
    """

    method: str
    seeds: list[int]
    lengths: list[int]
    episodes: int
    mean: dict[str, list[float]]
    std: dict[str, list[float] | None]


def _read_curve(path: Path) -> dict[str, list[float]]:
    """Metric -> per-episode values of an ``episodes.csv``'s :data:`CURVE_METRICS` columns."""
    with open(path, encoding="utf-8", newline="") as handle:
        rows = list(csv.DictReader(handle))
    return {metric: [float(r[metric]) for r in rows] for metric in CURVE_METRICS}


def _method_runs(
    results: Path, method: str, scenario: str, seeds: Sequence[int], leave_out: Collection[str]
) -> dict[int, dict[str, list[float]]]:
    """Seed -> curves of the method's runs with a non-empty ``episodes.csv``."""
    found = {}
    for seed in seeds:
        if f"{method}/seed{seed}" in leave_out:
            continue
        path = Path(results) / method / scenario_label(scenario) / f"seed{seed}" / "episodes.csv"
        if path.exists():
            data = _read_curve(path)
            if data["steps"]:
                found[seed] = data
    return found


def _curve(method: str, found: dict[int, dict[str, list[float]]], smooth: int) -> Curve:
    """The method's :class:`Curve` over the seeds ``found`` (at least one)."""
    lengths = [len(d["steps"]) for d in found.values()]
    common = min(lengths)
    mean: dict[str, list[float]] = {}
    std: dict[str, list[float] | None] = {}
    for metric in CURVE_METRICS:
        smoothed = [moving_average(d[metric], smooth)[:common] for d in found.values()]
        stats = [stat(column) for column in zip(*smoothed, strict=True)]
        mean[metric] = [s["mean"] for s in stats]
        std[metric] = [s["std"] for s in stats] if len(found) > 1 else None
    return Curve(method, list(found), lengths, common, mean, std)


def training_curves(
    results: Path,
    methods: Sequence[str],
    scenario: str,
    seeds: Sequence[int],
    smooth: int = 10,
    leave_out: Collection[str] = (),
) -> list[Curve]:
    """The curves of the paper's Fig. 3 from ``results/<method>/<scenario>/seed<k>/
    episodes.csv``: per method, each seed's :data:`CURVE_METRICS` smoothed by a trailing moving
    average of ``smooth`` episodes, cut to the shortest seed's length, then mean and sample std
    over the seeds. Methods without any file, and the runs named in ``leave_out``
    (``<method>/seed<k>``), are left out."""
    curves = []
    for method in methods:
        found = _method_runs(results, method, scenario, seeds, leave_out)
        if found:
            curves.append(_curve(method, found, smooth))
    return curves


def _legend(curve: Curve) -> str:
    """``method (k seeds)``, and the episodes plotted when the seeds' lengths differ."""
    label = f"{curve.method} ({len(curve.seeds)} seed{'s' if len(curve.seeds) > 1 else ''}"
    if len(set(curve.lengths)) > 1:
        label += f"; first {curve.episodes} of {max(curve.lengths)} episodes"
    return label + ")"


def plot_training_curves(curves: Sequence[Curve], path: Path, smooth: int = 10) -> Path | None:
    """Plot the paper's Fig. 3 (success rate, collision rate, steps per episode against the
    episode; one line per method with a ±std band) to ``path`` (PNG, Agg, atomically). A
    method whose seeds have different lengths is plotted over the common episodes and says so
    in the legend. Returns the path, or None when there is no curve (nothing written)."""
    if not curves:
        return None
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=(15, 4.2), layout="constrained")
    FigureCanvasAgg(figure)
    axes = figure.subplots(1, len(CURVE_METRICS))
    for k, curve in enumerate(curves):
        color = f"C{k}"
        episodes = list(range(1, curve.episodes + 1))
        label = _legend(curve)
        for ax, metric in zip(axes, CURVE_METRICS, strict=True):
            mean = curve.mean[metric]
            ax.plot(episodes, mean, color=color, label=label, linewidth=1.5)
            std = curve.std[metric]
            if std is not None:
                low = [m - s for m, s in zip(mean, std, strict=True)]
                high = [m + s for m, s in zip(mean, std, strict=True)]
                ax.fill_between(episodes, low, high, color=color, alpha=0.2, linewidth=0)
    for ax, title in zip(axes, CURVE_METRICS.values(), strict=True):
        ax.set_title(title)
        ax.set_xlabel("episode")
        ax.grid(alpha=0.3)
    for ax in axes[:2]:
        ax.set_ylim(-0.02, 1.02)
    axes[0].legend(fontsize=8, loc="best")
    figure.suptitle(f"Training curves: mean ± std over seeds, moving average of {smooth} episodes")
    with atomic_path(path) as tmp:
        figure.savefig(tmp, dpi=110, format="png")
    return Path(path)


def curves_csv(curves: Sequence[Curve]) -> str:
    """``training_curves.csv``: one row per (method, episode) with the number of seeds and
    each metric's mean and std (6 significant digits; std empty for one seed)."""
    columns = ["method", "episode", "seeds"]
    for metric in CURVE_METRICS:
        columns += [f"{metric}_mean", f"{metric}_std"]
    rows = []
    for curve in curves:
        for e in range(curve.episodes):
            row: list[Any] = [curve.method, e + 1, len(curve.seeds)]
            for metric in CURVE_METRICS:
                std = curve.std[metric]
                row += [f"{curve.mean[metric][e]:.6g}", "" if std is None else f"{std[e]:.6g}"]
            rows.append(row)
    return csv_text(rows, columns)
