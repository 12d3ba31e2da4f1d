"""Transitions for the world model, collected from the simulator (``envs.core.NavCore``).

Shard format (``np.savez_compressed``, written through :func:`envs.files.atomic_path`, so a killed
run never leaves a half shard under a shard's name).  One row per active robot and step, T rows:

============== ================ ==================================================================
key            dtype, shape     meaning
============== ================ ==================================================================
costmap        uint8 [T,K,H,W]  stacked obstacle maps at t (oldest first, current robot frame)
velocity       f32 [T, 2]       (v, w) at t (m/s, rad/s)
action         f32 [T, 2]       command applied at t (clipped to the box) = next velocity
next_costmap   uint8 [T, H, W]  last frame of the observation at t + dt (next robot frame)
next_current   uint8 [T, H, W]  scan at t + dt rasterised in the robot frame at t (target of the
                                network: obstacle motion without ego-motion)
next_velocity  f32 [T, 2]       (v, w) at t + dt
motion         f32 [T, 3]       realised ego-motion (tx, ty, theta) in the frame at t (m, m, rad)
scenario       int16 [T]        index into ``scenario_names``
behaviour      int16 [T]        index into ``BEHAVIOURS``
scenario_names str [S]          scenario names
============== ================ ==================================================================

Behaviours (one per episode, mixed by ``CollectConfig.mix``): ``goal`` (GoToGoalPolicy + noise),
``random`` (smoothly varying random commands), ``orca`` (ORCAPolicy), ``filtered`` (GoToGoal
through ``cbfqp.safety_filter`` with the quasi-static model).
``python -m models.world.data --help``.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
from tqdm import tqdm

from envs.core import V_MAX, V_MIN, W_MAX, W_MIN
from envs.files import atomic_path
from models.cli_util import NonNegativeInt, PositiveInt, parse

BEHAVIOURS = ("goal", "random", "orca", "filtered")
KEYS = (
    "costmap",
    "velocity",
    "action",
    "next_costmap",
    "next_current",
    "next_velocity",
    "motion",
    "scenario",
    "behaviour",
)


@dataclass(frozen=True)
class CollectConfig:
    """What to collect.

    scenarios: scenario names.  episodes: episodes per scenario.  max_steps: steps per episode
    (the episode also ends when every robot is done).  seed: base seed (episode e of scenario s
    uses ``seed + 1000 s + e``).  mix: probability of each behaviour in ``BEHAVIOURS`` order.
    noise: std of the Gaussian noise added to policy commands (m/s, rad/s).
    """

    scenarios: tuple[str, ...] = ("sparse_4", "dense_4", "empty_8")
    episodes: int = 20
    max_steps: int = 150
    seed: int = 0
    mix: tuple[float, ...] = (0.35, 0.2, 0.25, 0.2)
    noise: tuple[float, float] = (0.1, 0.3)


def save_shard(path: str | Path, arrays: dict[str, np.ndarray]) -> Path:
    """Write one shard atomically (:func:`envs.files.atomic_path`); returns the path."""
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez_compressed(fh, **arrays)
    return Path(path)


def load_shards(paths: Iterable[str | Path] | str | Path) -> dict[str, np.ndarray]:
    """Concatenate shards (a directory of ``*.npz`` or a list of files); scenario ids re-mapped
    onto the union of ``scenario_names``. In a directory, hidden files (the temporary files of
    a killed writer, ``.<name>.*.npz``) are skipped."""
    if isinstance(paths, str | Path) and Path(paths).is_dir():
        paths = sorted(p for p in Path(paths).glob("*.npz") if not p.name.startswith("."))
    elif isinstance(paths, str | Path):
        paths = [paths]
    names: list[str] = []
    parts: dict[str, list[np.ndarray]] = {k: [] for k in KEYS}
    for p in paths:
        with np.load(p) as z:
            local = [str(s) for s in z["scenario_names"]]
            for s in local:
                if s not in names:
                    names.append(s)
            remap = np.array([names.index(s) for s in local], dtype=np.int16)
            for k in KEYS:
                parts[k].append(remap[z[k]] if k == "scenario" else z[k])
    if not parts["costmap"]:
        raise FileNotFoundError(f"no world-model shards in {paths}")
    out = {k: np.concatenate(v) for k, v in parts.items()}
    out["scenario_names"] = np.array(names)
    return out


_ACTION_LOW = np.array([V_MIN, W_MIN])
_ACTION_HIGH = np.array([V_MAX, W_MAX])


class _RandomCommands:
    """Smoothly varying random commands: an Ornstein-Uhlenbeck walk inside the action box,
    mean-reverting to (0.5 m/s, 0 rad/s) with step std (0.15 m/s, 0.4 rad/s)."""

    def __init__(self, n: int, rng: np.random.Generator) -> None:
        self.rng = rng
        self.a = np.stack([rng.uniform(V_MIN, V_MAX, n), rng.uniform(W_MIN, W_MAX, n)], axis=1)

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        drift = 0.2 * (np.array([0.5, 0.0]) - self.a)
        self.a += drift + self.rng.normal(0, [0.15, 0.4], self.a.shape)
        self.a = np.clip(self.a, _ACTION_LOW, _ACTION_HIGH)
        return self.a.copy()


def _policy(behaviour: str, core: Any, rng: np.random.Generator) -> Any:
    """``obs -> actions [N, 2]`` (m/s, rad/s) of a behaviour in :data:`BEHAVIOURS`."""
    from models.policies.go_to_goal import GoToGoalPolicy
    from models.policies.orca import ORCAPolicy

    if behaviour == "random":
        return _RandomCommands(core.num_robots, rng)
    if behaviour == "orca":
        # the shipped world model's data were generated before ORCA's perturbation existed
        orca = ORCAPolicy(pref_velocity_noise=0.0)
        orca.reset(SimpleNamespace(unwrapped=SimpleNamespace(core=core)))
        return orca.act
    goal = GoToGoalPolicy()
    if behaviour == "goal":
        return goal.act
    import cbfqp

    return lambda obs: cbfqp.filter(obs, goal.act(obs)).action


def next_scan_in_frame(core: Any, positions: np.ndarray, headings: np.ndarray) -> np.ndarray:
    """The core's last scan rasterised in the robot frames given by ``positions [N, 2]`` (m) and
    ``headings [N]`` (rad), the poses before the step: the ``next_current`` target, uint8
    ``[N, H, W]`` (obstacle motion without the ego-motion)."""
    from cbfqp.grid import GridSpec
    from cbfqp.observation import rasterize
    from envs.costmap import world_to_robot

    points = world_to_robot(core.last_scan_points, positions, headings)
    valid = core.last_scan_ranges < core.max_range
    grid = rasterize(points, valid, GridSpec(core.grid_size, core.grid_size, core.resolution))
    return grid.astype(np.uint8)


def collect_episode(
    scenario: str,
    behaviour: str,
    seed: int,
    max_steps: int,
    noise: tuple[float, float] = (0.1, 0.3),
) -> dict[str, np.ndarray]:
    """Run one episode and return its transitions (the shard keys, without scenario ids)."""
    from envs.core import NavCore
    from envs.costmap import world_to_robot

    rng = np.random.default_rng(seed)
    core = NavCore(scenario)
    core.reset(rng)
    policy = _policy(behaviour, core, rng)
    rows: dict[str, list[np.ndarray]] = {k: [] for k in KEYS[:-2]}
    obs = core.observe()
    for _ in range(max_steps):
        active = core.active.copy()
        pos, head = core.positions.copy(), core.headings.copy()
        action = np.asarray(policy(obs), dtype=np.float64).reshape(-1, 2)
        if behaviour != "random":
            action = action + rng.normal(0, noise, action.shape)
        action = np.clip(action, _ACTION_LOW, _ACTION_HIGH)
        result = core.step(action)
        nxt = core.observe()
        next_current = next_scan_in_frame(core, pos, head)
        d = world_to_robot(core.positions[:, None, :], pos, head)[:, 0]
        dth = np.angle(np.exp(1j * (core.headings - head)))
        keep = active
        rows["costmap"].append(obs["costmap"][keep].astype(np.uint8))
        rows["velocity"].append(obs["velocity"][keep])
        rows["action"].append(action[keep].astype(np.float32))
        rows["next_costmap"].append(nxt["costmap"][keep, -1].astype(np.uint8))
        rows["next_current"].append(next_current[keep])
        rows["next_velocity"].append(nxt["velocity"][keep])
        rows["motion"].append(np.concatenate([d, dth[:, None]], axis=1)[keep].astype(np.float32))
        obs = nxt
        if result.terminated:
            break
    return {k: np.concatenate(v) for k, v in rows.items()}


def collect(config: CollectConfig, out_dir: str | Path, *, progress: bool = True) -> list[Path]:
    """Collect every (scenario, episode) of ``config`` into one shard each under ``out_dir``.

    Existing shards are kept (a killed collection resumes where it stopped).
    """
    out_dir = Path(out_dir)
    jobs = [(s, e) for s in range(len(config.scenarios)) for e in range(config.episodes)]
    paths = []
    for s, e in tqdm(jobs, desc="collect", disable=not progress):
        name = config.scenarios[s]
        path = out_dir / f"{name}_{e:03d}.npz"
        paths.append(path)
        if path.exists():
            continue
        seed = config.seed + 1000 * s + e
        rng = np.random.default_rng(seed + 7)
        b = int(rng.choice(len(BEHAVIOURS), p=np.asarray(config.mix) / np.sum(config.mix)))
        rows = collect_episode(name, BEHAVIOURS[b], seed, config.max_steps, config.noise)
        t = len(rows["velocity"])
        rows["scenario"] = np.zeros(t, dtype=np.int16)
        rows["behaviour"] = np.full(t, b, dtype=np.int16)
        rows["scenario_names"] = np.array([name])
        save_shard(path, rows)
    return paths


@dataclass
class CollectCommand:
    """Collect world-model transitions (npz shards)."""

    out: Path = Path("data/world_model")
    """output directory"""
    scenarios: list[str] = field(default_factory=lambda: list(CollectConfig.scenarios))
    """scenario names"""
    episodes: PositiveInt = CollectConfig.episodes
    """episodes per scenario"""
    max_steps: PositiveInt = CollectConfig.max_steps
    """steps per episode (it also ends when every robot is done)"""
    seed: NonNegativeInt = CollectConfig.seed
    """base seed (episode e of scenario s uses seed + 1000 s + e)"""


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m models.world.data``: collect shards into ``--out``; returns the exit status."""
    args = parse(CollectCommand, argv, "python -m models.world.data")
    cfg = CollectConfig(tuple(args.scenarios), args.episodes, args.max_steps, args.seed)
    paths = collect(cfg, args.out)
    print(f"{len(paths)} shards in {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
