"""How far from their goals the timed-out robots of an unfiltered policy end, per scene: the
quartiles of the final centre-to-goal distance (m), and how many ended within the lab code's
0.5 m goal tolerance (ours is 0.2 m) or within 1 m.

    python results/table1_alike/timeout_distance.py POLICY.pt [SCENE ...]

Seeds 0..19 (the evaluation protocol) of each scene (default sparse_4 dense_4 empty_8), the
policy behind the layer it was trained with; prints one JSON line per scene.
"""

import json
import sys

import numpy as np
import torch

from models.experiments.evaluation import make_env, run_episode
from models.experiments.methods import policy_method

SEEDS = range(20)


def main() -> None:
    torch.set_num_threads(1)
    path, scenes = sys.argv[1], sys.argv[2:] or ["sparse_4", "dense_4", "empty_8"]
    method = policy_method(path)
    for scene in scenes:
        distances = []
        for seed in SEEDS:
            env = make_env(scene, method.env_wrapper, **method.env_kwargs)
            outcome = run_episode(env, method.policy, seed)
            core = env.unwrapped.core
            left = np.linalg.norm(core.positions - core.goals, axis=1)
            distances += [float(left[r.robot]) for r in outcome.robots if r.timeout]
            env.close()
        d = np.asarray(distances)
        quartiles = np.percentile(d, [25, 50, 75]).round(2).tolist() if len(d) else None
        print(json.dumps({
            "policy": path, "scene": scene, "timeouts": len(d), "distance_m_quartiles": quartiles,
            "within_0.5_m": int(np.sum(d <= 0.5)), "within_1_m": int(np.sum(d <= 1.0)),
        }))  # fmt: skip


if __name__ == "__main__":
    main()
