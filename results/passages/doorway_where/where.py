"""Where the robots of ``doorway_4`` are when a round ends, for one policy behind the filter it
was trained with: home, west of the wall (never crossed), in the door, or east (crossed, not
home); when each robot crossed (s); how far from the door the ones left west stopped (m); and
how far from the door's axis (y = 5 m) the robots left west and the robots home started (m).

    python results/passages/doorway_where/where.py POLICY.pt [SEEDS]

Seeds 0..SEEDS-1 (default 20, the evaluation protocol's); prints one JSON line.
"""

import json
import sys

import numpy as np
import torch

from models.experiments.evaluation import make_env
from models.experiments.methods import policy_method

WALL_WEST_M, WALL_EAST_M, DOOR_Y_M, ROBOT_RADIUS_M = 4.9, 5.1, 5.0, 0.2


def main() -> None:
    torch.set_num_threads(1)
    path, seeds = sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 else 20
    method = policy_method(path)
    counts = {"home": 0, "west": 0, "door": 0, "east": 0}
    crossing_s, west_stop_m, west_start_m, home_start_m = [], [], [], []
    for seed in range(seeds):
        env = make_env("doorway_4", method.env_wrapper, **method.env_kwargs)
        obs, info = env.reset(seed=seed)
        method.policy.reset(env)
        core = env.unwrapped.core
        start_offset = np.abs(core.positions[:, 1] - DOOR_Y_M)
        crossed = [None] * core.num_robots
        steps, done = 0, False
        while not done:
            obs, _, terminated, truncated, info = env.step(method.policy.act(obs))
            steps += 1
            for i, x in enumerate(core.positions[:, 0]):
                if crossed[i] is None and x > WALL_EAST_M + ROBOT_RADIUS_M:
                    crossed[i] = steps * 0.1
            done = terminated or truncated
        for i, (x, y) in enumerate(core.positions):
            if info["arrived"][i]:
                counts["home"] += 1
                home_start_m.append(float(start_offset[i]))
            elif x < WALL_WEST_M - ROBOT_RADIUS_M:
                counts["west"] += 1
                west_stop_m.append(float(np.hypot(x - 5.0, y - DOOR_Y_M)))
                west_start_m.append(float(start_offset[i]))
            elif x <= WALL_EAST_M + ROBOT_RADIUS_M:
                counts["door"] += 1
            else:
                counts["east"] += 1
        crossing_s += [c for c in crossed if c is not None]

    def quartiles(values: list[float]) -> list[float] | None:
        return np.percentile(values, [25, 50, 75]).round(2).tolist() if values else None

    print(json.dumps({
        "policy": path, **counts, "crossed": len(crossing_s),
        "crossing_time_s_quartiles": quartiles(crossing_s),
        "west_stop_distance_to_door_m_quartiles": quartiles(west_stop_m),
        "start_offset_from_door_axis_m_median": {
            "west": float(np.median(west_start_m)) if west_start_m else None,
            "home": float(np.median(home_start_m)) if home_start_m else None,
        },
    }))  # fmt: skip


if __name__ == "__main__":
    main()
