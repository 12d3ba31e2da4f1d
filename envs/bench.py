"""Simulator throughput: robot-steps per second of our env against ir-sim.

``python -m envs.bench --json`` steps the gymnasium team env with full observations (lidar
and the stacked costmaps of every robot) under the go-to-goal policy, single process, for
``sparse_4``, ``dense_4`` and ``empty_8`` (an episode that ends is reset with the next seed), then
runs ir-sim (PyPI ``ir-sim``) headless on a comparable scene: 8 differential-drive robots of
radius 0.2 m with a 2-D lidar of 360 beams over 360 degrees and 4 m range each, in an empty
10 m x 10 m world, driven by ir-sim's own go-to-goal ``dash`` behaviour, dt = 0.1 s, reset when
done. One robot-step = one robot advanced by one control period, with its sensing.

The last line printed is a JSON object::

    {"sparse_4": {"robot_steps_per_s": ...}, "dense_4": {...}, "empty_8": {...},
     "irsim_empty_8": {"robot_steps_per_s": ...}, "ratio_ours_over_irsim": ...}

Timings are wall-clock on whatever else the machine is running: compare numbers from one run.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["IRSIM_WORLD_YAML", "bench_irsim", "bench_ours", "main"]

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
    import gymnasium

    import envs  # noqa: F401  (registers the env id)
    from models.policies.baselines import GoToGoalPolicy

    env = gymnasium.make("cbfqp/MultiRobotNav-v0", scenario=scenario, disable_env_checker=True)
    policy = GoToGoalPolicy()
    seed = 0
    obs, _ = env.reset(seed=seed)
    num_robots = int(obs["goal"].shape[0])
    for _ in range(5):  # warm-up: caches, first costmaps
        obs, _, terminated, truncated, _ = env.step(policy(obs))
    steps = 0
    start = time.perf_counter()
    while True:
        obs, _, terminated, truncated, _ = env.step(policy(obs))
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
        return {"error": f"ir-sim not importable: {exc} (pip install 'cbfqp[bench]')"}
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


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark; ``--json`` ends the output with the JSON line."""
    parser = argparse.ArgumentParser(
        prog="python -m envs.bench", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--json", action="store_true", help="print the JSON summary line last")
    parser.add_argument("--quick", action="store_true", help="tiny budget (smoke test)")
    parser.add_argument("--seconds", type=float, default=5.0, help="wall time per measurement, s")
    parser.add_argument(
        "--scenarios", nargs="+", default=["sparse_4", "dense_4", "empty_8"], metavar="NAME"
    )
    parser.add_argument("--no-irsim", action="store_true", help="skip the ir-sim comparison")
    args = parser.parse_args(argv)
    seconds = 0.3 if args.quick else args.seconds

    report: dict[str, Any] = {}
    for scenario in args.scenarios:
        report[scenario] = bench_ours(scenario, seconds)
        print(f"ours {scenario}: {report[scenario]['robot_steps_per_s']:.0f} robot-steps/s")
    if not args.no_irsim:
        irsim_result = bench_irsim(seconds)
        report["irsim_empty_8"] = irsim_result
        if "error" in irsim_result:
            print(f"ir-sim: {irsim_result['error']}")
        else:
            print(f"ir-sim empty_8: {irsim_result['robot_steps_per_s']:.0f} robot-steps/s")
            if "empty_8" in report:
                report["ratio_ours_over_irsim"] = (
                    report["empty_8"]["robot_steps_per_s"] / irsim_result["robot_steps_per_s"]
                )
                print(f"ratio ours / ir-sim on empty_8: {report['ratio_ours_over_irsim']:.1f}x")
    if args.json:
        print(json.dumps(report))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
