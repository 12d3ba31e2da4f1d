"""The README's figures from the committed results, into ``docs/img/`` (``cbfqp figures``).

Each figure is regenerated from files in the repository (no training):

* ``barrier.png``: the paper's Fig. 3 (left), the costmap CBF ``h`` over one recorded
  ``dense_4`` map at rest and at 1 m/s (:func:`cbfqp.plot_barrier`);
* ``training_curves.png``: the paper's Fig. 3 (right), from ``results/table1/*/*/seed*/
  episodes.csv`` (:func:`models.experiments.table1.plot_training_curves`);
* ``trajectories_<method>.png``: the paper's Fig. 4, one ``dense_4`` round (seed
  :data:`TRAJECTORY_SEED`) of the shipped joint policy and of each other trained policy under
  ``results/table1`` of :data:`TRAJECTORY_METHODS` (its ``seed0`` run), same seed for all;
* ``joint_empty_8.gif``: one ``empty_8`` round of the shipped joint policy through its filter;
* ``crowd_16.gif``: the shipped joint policy through its filter in ``circle_crossing_16``
  (go-to-goal through the filter deadlocks there: a GIF of robots that wait);
* ``joint_doorway_4.gif``: one ``doorway_4`` round of the shipped joint policy through its
  filter (four robots crossing a wall through one 1 m door);
* ``solvers.png``: solve time per QP backend, from ``docs/bench/solvers.json`` (the JSON of
  ``cbfqp bench solvers --json docs/bench/solvers.json``).

GIFs keep every :data:`GIF_STRIDE`-th simulation step at :data:`GIF_PIXELS_PER_METRE`, so
each stays small; they play at real time.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from models.cli_util import PositiveFloat

__all__ = ["FIGURES", "FiguresConfig", "main", "make_figures"]

FIGURES = (
    "barrier.png",
    "training_curves.png",
    "trajectories_td3-joint+cbf.png",
    "joint_empty_8.gif",
    "crowd_16.gif",
    "joint_doorway_4.gif",
    "solvers.png",
)
"""The files :func:`make_figures` always writes (plus one trajectory plot per trained
baseline found)."""
TRAJECTORY_SEED = 0
"""Evaluation seed of the trajectory plots (the same round for every method)."""
TRAJECTORY_METHODS = ("fdmca", "mnds", "rl", "rl_cbf_refine")
"""Trained methods plotted beside the joint policy when ``results/table1/<method>/train_4/
seed0/policy.pt`` exists."""
GIF_STRIDE = 2
"""Simulation steps per GIF frame."""
GIF_PIXELS_PER_METRE = 24.0
"""GIF scale, pixels per metre."""


def _episode(
    built: Any, scenario: str, seed: int, env_kwargs: dict, *, frames: list | None = None
) -> Any:
    """Run one round of a built method; returns the env's core after it (and fills
    ``frames``, rendered at :data:`GIF_PIXELS_PER_METRE`)."""
    from models.experiments.evaluation import make_env, run_episode

    env = make_env(scenario, built.env_wrapper, **(built.env_kwargs | env_kwargs))
    try:
        run_episode(env, built.policy, seed, frames=frames, pixels_per_metre=GIF_PIXELS_PER_METRE)
        return env.unwrapped.core
    finally:
        env.close()


def _gif(built: Any, scenario: str, seed: int, env_kwargs: dict, path: Path) -> Path:
    from envs.render import save_episode

    frames: list[np.ndarray] = []
    _episode(built, scenario, seed, env_kwargs, frames=frames)
    return save_episode(frames[::GIF_STRIDE], path, fps=10.0 / GIF_STRIDE)


def _barrier(path: Path) -> Path:
    import cbfqp
    from envs import MultiRobotNavGymEnv

    env = MultiRobotNavGymEnv("dense_4")
    obs, _ = env.reset(seed=0)
    env.close()
    cbfqp.plot_barrier(obs["costmap"][0, -1], velocities=[(0.0, 0.0), (1.0, 0.0)], path=path)
    return path


def _solvers(bench_json: Path, path: Path) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from envs.files import atomic_path

    bench = json.loads(bench_json.read_text())
    backends = bench["backends"]
    names = sorted(backends, key=lambda n: backends[n]["solve_us"]["median"])
    figure = Figure(figsize=(8, 3.4), layout="constrained")
    FigureCanvasAgg(figure)
    ax = figure.subplots()
    data = [backends[n].get("solve_us_each") or [backends[n]["solve_us"]["median"]] for n in names]
    ax.boxplot(data, showfliers=False)
    ax.set_xticks(range(1, len(names) + 1), names, rotation=30)
    ax.set_yscale("log")
    ax.set_ylabel("solve time per QP (µs)")
    meta = bench["meta"]
    scenes = ", ".join(meta["scenarios"])
    ax.set_title(f"QP backends on {meta['qps']} recorded filter QPs ({scenes})")
    with atomic_path(path) as tmp:
        figure.savefig(tmp, format="png", dpi=90)
    return path


def make_figures(
    out: Path = Path("docs/img"),
    results: Path = Path("results/table1"),
    bench_json: Path = Path("docs/bench/solvers.json"),
    time_limit_s: float | None = None,
) -> list[Path]:
    """Write the figures (module docstring) into ``out``; returns their paths.
    ``time_limit_s`` shortens the recorded episodes (s; None: each scenario's own limit).

    Raises:
        FileNotFoundError: ``bench_json`` is missing (run the solvers bench with ``--json``).
    """
    from envs.render import plot_core
    from models.experiments.methods import build_method, policy_method
    from models.experiments.table1 import METHOD_NAMES, plot_training_curves, training_curves

    if not bench_json.exists():
        raise FileNotFoundError(f"{bench_json} is missing: cbfqp bench solvers --json {bench_json}")
    out.mkdir(parents=True, exist_ok=True)
    env_kwargs = {} if time_limit_s is None else {"time_limit_s": float(time_limit_s)}
    written = [_barrier(out / "barrier.png")]
    curves = training_curves(results, METHOD_NAMES, "train_4", (0, 1, 2))
    curve_path = plot_training_curves(curves, out / "training_curves.png")
    if curve_path is None:
        raise FileNotFoundError(f"no episodes.csv under {results}/<method>/train_4/seed*/")
    written.append(curve_path)
    joint = build_method("td3-joint+cbf")
    trajectories = [joint]
    for method in TRAJECTORY_METHODS:
        policy = results / method / "train_4" / "seed0" / "policy.pt"
        if policy.exists():
            trajectories.append(policy_method(policy))
    for built in trajectories:
        core = _episode(built, "dense_4", TRAJECTORY_SEED, env_kwargs)
        path = out / f"trajectories_{built.name}.png"
        title = f"{built.name}, dense_4, seed {TRAJECTORY_SEED}"
        written.append(plot_core(core, path, title=title))
    written.append(_gif(joint, "empty_8", 0, env_kwargs, out / "joint_empty_8.gif"))
    written.append(_gif(joint, "circle_crossing_16", 0, env_kwargs, out / "crowd_16.gif"))
    written.append(_gif(joint, "doorway_4", 0, env_kwargs, out / "joint_doorway_4.gif"))
    written.append(_solvers(bench_json, out / "solvers.png"))
    return written


@dataclass
class FiguresConfig:
    """The README's figures from the committed results, into docs/img/ (no training)."""

    out: Path = Path("docs/img")
    """figure folder"""
    results: Path = Path("results/table1")
    """the Table I runs (their episodes.csv and policy.pt)"""
    bench_json: Path = Path("docs/bench/solvers.json")
    """the JSON of cbfqp bench solvers"""
    time_limit_s: PositiveFloat | None = None
    """shorter episodes (smoke runs only)"""


def main(argv: Sequence[str] | None = None, prog: str = "cbfqp figures") -> int:
    """``cbfqp figures``: parse the folders, write the figures, print their paths and sizes."""
    from models.cli_util import fail, parse

    args = parse(FiguresConfig, argv, prog)
    try:
        paths = make_figures(args.out, args.results, args.bench_json, args.time_limit_s)
    except FileNotFoundError as exc:
        fail(prog, exc)
    for path in paths:
        print(f"{path} ({path.stat().st_size / 1024:.0f} kB)")
    return 0
