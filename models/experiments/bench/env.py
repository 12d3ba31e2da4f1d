"""Simulator throughput: robot-steps per second of our env against ir-sim.

``cbfqp bench env [--quick] [--seconds S] [--scenarios ...] [--no-irsim]`` steps the
gymnasium team env (:class:`envs.MultiRobotNavGymEnv`) with full observations (lidar
and the stacked costmaps of every robot) under the go-to-goal policy, single process, for
``sparse_4``, ``dense_4`` and ``empty_8`` (an episode that ends is reset with the next seed), then
runs ir-sim (PyPI ``ir-sim``) headless on a comparable scene: 8 differential-drive robots of
radius 0.2 m with a 2-D lidar of 360 beams over 360 degrees and 4 m range each, in an empty
10 m x 10 m world, driven by ir-sim's own go-to-goal ``dash`` behaviour, dt = 0.1 s, reset when
done. One robot-step = one robot advanced by one control period, with its sensing.

``--quick`` measures 0.3 s each. ir-sim is the ``bench`` extra (``pip install -e ".[bench]"``);
without it the JSON says so. The JSON object (last line, see
:mod:`models.experiments.bench.__main__`)::

    {"sparse_4": {"robot_steps_per_s": ...}, "dense_4": {...}, "empty_8": {...},
     "irsim_empty_8": {"robot_steps_per_s": ...}, "ratio_ours_over_irsim": ...}

Timings are wall-clock on whatever else the machine is running: compare numbers from one run.
"""

from __future__ import annotations

import contextlib
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from models.cli_util import PositiveFloat
from models.experiments.bench.options import BenchOptions
from models.experiments.bench.report import markdown_table

__all__ = ["IRSIM_WORLD_YAML", "Config", "bench_irsim", "bench_ours", "run"]

IRSIM_WORLD_YAML = """\
world:
  height: 10
  width: 10
  step_time: 0.1
  sample_time: 0.1
  offset: [0, 0]
  collision_mode: 'stop'
  control_mode: 'auto'
robot:
  - number: 8
    distribution: {name: 'random', range_low: [0.5, 0.5, -3.14], range_high: [9.5, 9.5, 3.14]}
    kinematics: {name: 'diff'}
    shape: {name: 'circle', radius: 0.2}
    behavior: {name: 'dash'}
    vel_min: [0.0, -1.5]
    vel_max: [1.0, 1.5]
    goal_threshold: 0.2
    sensors:
      - name: 'lidar2d'
        range_min: 0.0
        range_max: 4.0
        angle_range: 6.283185307179586
        number: 360
        noise: False
"""
"""ir-sim world comparable to ``empty_8``: 8 diff-drive robots, 360-beam 4 m lidar, 10 x 10 m."""


def bench_ours(scenario: str, seconds: float) -> dict[str, float]:
    """Step the team env with go-to-goal actions for about ``seconds`` of wall time.

    Returns:
        ``robot_steps_per_s``, ``env_steps_per_s``, ``num_robots`` and the measured ``steps``.
    """
    import envs
    from models.policies.go_to_goal import GoToGoalPolicy

    env = envs.MultiRobotNavGymEnv(scenario)
    policy = GoToGoalPolicy()
    seed = 0
    obs, _ = env.reset(seed=seed)
    num_robots = int(obs["goal"].shape[0])
    for _ in range(5):  # warm-up: caches, first costmaps
        obs, _, terminated, truncated, _ = env.step(policy.act(obs))
    steps = 0
    start = time.perf_counter()
    while True:
        obs, _, terminated, truncated, _ = env.step(policy.act(obs))
        steps += 1
        if terminated or truncated:
            seed += 1
            obs, _ = env.reset(seed=seed)
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            break
    env.close()
    return {
        "robot_steps_per_s": steps * num_robots / elapsed,
        "env_steps_per_s": steps / elapsed,
        "num_robots": num_robots,
        "steps": steps,
    }


def bench_irsim(seconds: float) -> dict[str, Any]:
    """ir-sim, headless, on :data:`IRSIM_WORLD_YAML` for about ``seconds`` of wall time.

    ir-sim prints matplotlib-backend messages to stdout on import; they are sent to stderr so
    that the JSON stays the last line of stdout.

    Returns:
        ``robot_steps_per_s``, ``env_steps_per_s``, ``num_robots``, ``steps`` and ``version``;
        or ``{"error": ...}`` when ir-sim is not installed or fails.
    """
    try:
        with contextlib.redirect_stdout(sys.stderr):
            import irsim
    except ImportError as exc:
        return {"error": f"ir-sim not importable: {exc} (pip install -e '.[bench]')"}
    with tempfile.TemporaryDirectory() as folder:
        world = Path(folder) / "empty_8_lidar.yaml"
        world.write_text(IRSIM_WORLD_YAML, encoding="utf-8")
        with contextlib.redirect_stdout(sys.stderr):
            env = irsim.make(str(world), headless=True, log_level="ERROR", seed=0)
    num_robots = len(env.robot_list)
    with contextlib.redirect_stdout(sys.stderr):
        for _ in range(5):
            env.step()
        steps = 0
        start = time.perf_counter()
        while True:
            env.step()
            steps += 1
            if env.done():
                env.reset()
            elapsed = time.perf_counter() - start
            if elapsed >= seconds:
                break
        env.end(0)
    return {
        "robot_steps_per_s": steps * num_robots / elapsed,
        "env_steps_per_s": steps / elapsed,
        "num_robots": num_robots,
        "steps": steps,
        "version": irsim.__version__,
    }


@dataclass
class Config(BenchOptions):
    """Simulator throughput against ir-sim."""

    seconds: PositiveFloat = 5.0
    """wall time per measurement, s"""
    scenarios: list[str] = field(default_factory=lambda: ["sparse_4", "dense_4", "empty_8"])
    """scenarios to step (built-in names or TOML paths)"""
    irsim: bool = True
    """compare with ir-sim (--no-irsim: skip it)"""


def run(args: Config) -> tuple[dict[str, Any], str]:
    """Measure (module docstring); returns the JSON object and its markdown table."""
    seconds = 0.3 if args.quick else args.seconds
    results: dict[str, Any] = {}
    for scenario in args.scenarios:
        results[scenario] = bench_ours(scenario, seconds)
    if args.irsim:
        irsim_result = bench_irsim(seconds)
        results["irsim_empty_8"] = irsim_result
        if "error" not in irsim_result and "empty_8" in results:
            results["ratio_ours_over_irsim"] = (
                results["empty_8"]["robot_steps_per_s"] / irsim_result["robot_steps_per_s"]
            )
    results["meta"] = {"seconds": seconds, "quick": bool(args.quick)}
    return results, report(results)


def report(results: dict[str, Any]) -> str:
    """Markdown table: robot-steps/s per scenario, ir-sim and the ratio."""
    rows = []
    for name, r in results.items():
        if name in ("meta", "ratio_ours_over_irsim"):
            continue
        label = "ir-sim, 8 robots, empty 10 m x 10 m" if name == "irsim_empty_8" else name
        if "error" in r:
            rows.append([label, r["error"], "-", "-"])
            continue
        rows.append(
            [label, f"{r['robot_steps_per_s']:,.0f}", f"{r['env_steps_per_s']:,.0f}",
             str(r["num_robots"])]
        )  # fmt: skip
    lines = [
        f"### Simulator throughput ({results['meta']['seconds']:g} s per measurement, "
        "full observations, single process)",
        "",
        markdown_table(["scene", "robot-steps/s", "env steps/s", "robots"], rows),
    ]
    if "ratio_ours_over_irsim" in results:
        lines += ["", f"empty_8 against ir-sim: {results['ratio_ours_over_irsim']:.1f}x."]
    return "\n".join(lines)
