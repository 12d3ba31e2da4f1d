"""NavCore: the one physics + sensing core behind the PettingZoo and Gymnasium APIs.

World frame: x east, y north, metres, angles CCW in radians; the arena spans
``[0, w] x [0, h]`` with walls on its border. Robots are discs (radius 0.2 m by default) driven
as unicycles: each step the commanded ``(v, w)`` (m/s, rad/s) is clipped to the bounds and the
pose integrated exactly along the arc over ``dt = 0.1 s``.

The obstacles of an episode are the scenario's fixed ones plus, with ``[random_obstacles]``,
those drawn at its reset (``NavCore.obstacles``): collisions, clearances, the lidar and the
renderer all read that set.

Ground-truth events come from exact geometry at the end of each step, never from the lidar:
a robot collides when its disc touches (distance <= 0) another robot, an obstacle or a wall; it
arrives when its centre is within ``goal_tolerance_m`` of its goal (a collision in the same step
wins). At most 0.1 m is travelled per step, far below the 0.4 m a disc would need to pass through
anything between two steps, so the end-of-step check cannot miss a contact. A robot that has
arrived or collided stops (velocity 0) and stays in the world: others see it with the lidar and
can hit it.

Collisions, clearances and the lidar are exact closed-form geometry in numpy
(:mod:`envs.geometry`, :mod:`envs.lidar`); no physics engine steps the world. pymunk is the
independent test oracle only: :func:`envs.oracle.pymunk_space` builds the same world as a pymunk
``Space``, and the tests check the ray casts and distances against its shape queries.

Range culling keeps the cost per robot flat as the swarm grows: the nearest other robot of the
clearances comes from a k-d tree (scipy's ``cKDTree``) over the robot centres, the clearance to
the obstacles is computed to the shapes that can hold the nearest surface only
(:meth:`envs.geometry.ObstacleGeometry.signed_distance`), and the lidar tests each robot against
the discs and segments within its reach only, and the walls for the robots near them only
(:func:`envs.lidar.cast_rays`); below :data:`envs.geometry.INDEX_MIN_PAIRS` pairs they test
every pair, which costs less there. Either way the floats are those of testing every pair
(``tests/test_env_culling.py``).

Per step nothing of size ``[N, K, ...]`` is copied but the observation itself: the stack keeps
the scan's returns only (:meth:`NavCore._scan_returns`) and its raw ranges in a ring
(:class:`envs.costmap.CostmapStack`), and :attr:`NavCore.last_scan_points`, every beam's end
point, is built when it is read (by the renderer, say).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from envs.costmap import CostmapStack, world_to_robot
from envs.geometry import ObstacleGeometry, nearest_other_distances, wall_distance
from envs.lidar import add_noise, beam_angles, beam_directions, cast_rays
from envs.reward import RewardConfig, compute_rewards
from envs.sampling import sample_episode
from envs.scenario import Obstacle, Scenario, load_scenario

DT = 0.1
V_MIN, V_MAX = 0.0, 1.0
W_MIN, W_MAX = -1.5, 1.5
COLLISION_KINDS = ("robot", "obstacle", "wall")
CORE_OPTIONS = frozenset(
    {"lidar_noise_std", "num_beams", "max_range", "history", "grid_size", "resolution", "reward"}
)


@dataclass(frozen=True)
class StepResult:
    """What one :meth:`NavCore.step` did (arrays [N]).

    Attributes:
        rewards: per-robot reward.
        reward_terms: ``progress``, ``arrival``, ``collision``, ``proximity`` -> [N].
        arrived_now, collided_now: bool events of this step.
        clipped: int, 1 where this robot's active command was clipped to the bounds this step.
        terminated: every robot has arrived or collided.
        truncated: the time limit was reached with some robot still active.
    """

    rewards: np.ndarray
    reward_terms: dict[str, np.ndarray]
    arrived_now: np.ndarray
    collided_now: np.ndarray
    clipped: np.ndarray
    terminated: bool
    truncated: bool


class NavCore:
    """Multi-robot navigation world.

    Args:
        scenario: a :class:`Scenario`, a built-in name or a path to a TOML file.
        lidar_noise_std: Gaussian range noise std (m), drawn from the reset generator.
        num_beams, max_range: lidar beams and range (m).
        history: number K of stacked scans / costmaps.
        grid_size, resolution: costmap side in cells and cell size (m).
        reward: :class:`RewardConfig` or a mapping of overrides of the scenario's reward.

    Attributes:
        obstacles: the obstacles of the current episode (the scenario's fixed ones, then those
            drawn for ``[random_obstacles]`` at the last :meth:`reset`; before the first reset
            the fixed ones). Collisions, clearances, the lidar and the renderer read these.
        geometry: ``obstacles`` as an :class:`ObstacleGeometry` (m, world frame).
    """

    def __init__(
        self,
        scenario: Scenario | str | Path,
        *,
        lidar_noise_std: float = 0.0,
        num_beams: int = 360,
        max_range: float = 4.0,
        history: int = 4,
        grid_size: int = 64,
        resolution: float = 0.1,
        reward: RewardConfig | Mapping[str, Any] | None = None,
    ) -> None:
        self.scenario = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
        if not np.isfinite(lidar_noise_std) or lidar_noise_std < 0:
            raise ValueError(f"lidar_noise_std must be finite and >= 0, got {lidar_noise_std!r}")
        for label, value in (
            ("num_beams", num_beams),
            ("history", history),
            ("grid_size", grid_size),
        ):
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
                raise ValueError(f"{label} must be an integer >= 1, got {value!r}")
        if not max_range > 0 or not resolution > 0:
            raise ValueError(f"max_range and resolution must be > 0, got {max_range}, {resolution}")
        self.num_robots = self.scenario.num_robots
        self.radius = self.scenario.robot_radius
        self.dt = DT
        self.lidar_noise_std = float(lidar_noise_std)
        self.num_beams, self.max_range, self.history = (
            int(num_beams),
            float(max_range),
            int(history),
        )
        self.grid_size, self.resolution = int(grid_size), float(resolution)
        self.reward_config = self.scenario.reward.updated(reward)
        self.max_steps = self.scenario.max_steps
        self.beam_angles = beam_angles(self.num_beams)
        self._arena = self.scenario.arena_size
        self._set_obstacles(self.scenario.obstacles, self.scenario.geometry)
        self._stack = CostmapStack(
            self.num_robots,
            self.num_beams,
            k=self.history,
            height=self.grid_size,
            width=self.grid_size,
            resolution=self.resolution,
        )
        self._ready = False

    # ------------------------------------------------------------------ setup
    def _set_obstacles(self, obstacles: tuple[Obstacle, ...], geometry: ObstacleGeometry) -> None:
        """Make ``obstacles`` (with their ``geometry``) the episode's; the lidar's disc list is
        the robots, then the obstacle circles, and each robot's own disc (index ``i`` for robot
        ``i``) is hidden from it."""
        n = self.num_robots
        self.obstacles = obstacles
        self.geometry = geometry
        self._own_disc = np.arange(n)
        self._circle_radii = np.concatenate([np.full(n, self.radius), geometry.circle_radii])

    def _reset_state(self, starts: np.ndarray, headings: np.ndarray, goals: np.ndarray) -> None:
        n = self.num_robots
        self.positions = np.array(starts, dtype=float).reshape(n, 2)
        self.headings = _wrap(np.array(headings, dtype=float).reshape(n))
        self.goals = np.array(goals, dtype=float).reshape(n, 2)
        self.velocities = np.zeros((n, 2))
        self.active = np.ones(n, dtype=bool)
        self.arrived = np.zeros(n, dtype=bool)
        self.collided = np.zeros(n, dtype=bool)
        self.collision_kind = [""] * n
        self.done_time_s = np.full(n, np.nan)
        self.path_length_m = np.zeros(n)
        self.time_s = 0.0
        self.step_count = 0
        self.clipped_total = np.zeros(n, dtype=np.int64)
        self._pos_hist = [self.positions.copy()]
        self._head_hist = [self.headings.copy()]

    def reset(
        self,
        rng: np.random.Generator,
        *,
        starts: np.ndarray | None = None,
        headings: np.ndarray | None = None,
        goals: np.ndarray | None = None,
    ) -> None:
        """Start an episode: draw its obstacles, starts, headings and goals from ``rng``.

        The scenario's ``[random_obstacles]`` are drawn first (they keep clear of given and
        fixed starts and goals), then the missing starts / goals away from every obstacle of the
        episode (:func:`envs.sampling.sample_episode`). ``rng`` is also the source of lidar
        noise during the episode. Explicit ``starts`` / ``goals`` ([N, 2], world frame, m) and
        ``headings`` ([N], rad) are used as given and only the missing ones are sampled (with
        ``heading = "goal"`` the robots face the given goals from the given starts).

        Raises:
            ValueError: a given array of the wrong shape or not finite.
            RuntimeError: the obstacles, starts or goals could not be placed.
        """
        n = self.num_robots
        for label, value, shape in (
            ("starts", starts, (n, 2)),
            ("headings", headings, (n,)),
            ("goals", goals, (n, 2)),
        ):
            if value is not None:
                arr = np.asarray(value, dtype=float)
                if arr.shape != shape or not np.all(np.isfinite(arr)):
                    raise ValueError(
                        f"{label}: expected finite array of shape {shape}, got {value!r}"
                    )
        self._rng = rng
        layout = sample_episode(self.scenario, rng, starts=starts, headings=headings, goals=goals)
        self._set_obstacles(layout.obstacles, layout.geometry)
        self._reset_state(layout.starts, layout.headings, layout.goals)
        self.min_clearance_m = self.clearances()
        self._ready = True
        self._scan()
        self._stack_reset()

    def _require_reset(self) -> None:
        if not self._ready:
            raise RuntimeError("NavCore.reset(rng) must be called before step() or observe()")

    # ------------------------------------------------------------------ queries
    def _clearance_parts(self) -> np.ndarray:
        """Surface distances [N, 3] to the nearest robot, obstacle and wall (m).

        The nearest other robot comes from :func:`envs.geometry.nearest_other_distances` (a k-d
        tree over the robot centres in a swarm), O(N log N) rather than all pairs.
        """
        p = self.positions
        robot = nearest_other_distances(p) - 2.0 * self.radius
        obstacle = self.geometry.signed_distance(p) - self.radius
        wall = wall_distance(p, self._arena) - self.radius
        return np.stack([robot, obstacle, wall], axis=-1)

    def clearances(self) -> np.ndarray:
        """Current surface distance [N] (m) to the nearest obstacle, wall or other robot."""
        return self._clearance_parts().min(axis=1)

    def goal_distances(self) -> np.ndarray:
        """Centre-to-goal distances [N] (m)."""
        return np.linalg.norm(self.goals - self.positions, axis=1)

    @property
    def position_history(self) -> np.ndarray:
        """Positions [T+1, N, 2] (world frame, m) from the reset to now."""
        return np.stack(self._pos_hist)

    @property
    def heading_history(self) -> np.ndarray:
        """Headings [T+1, N] (rad) from the reset to now."""
        return np.stack(self._head_hist)

    def _scan(self) -> None:
        centers = np.concatenate([self.positions, self.geometry.circle_centers])
        dx, dy = beam_directions(self.headings, self.beam_angles)
        ranges = cast_rays(
            self.positions,
            self.headings,
            (dx, dy),
            self.max_range,
            centers,
            self._circle_radii,
            self.geometry.seg_a,
            self.geometry.seg_b,
            own_disc=self._own_disc,
            arena_size=self._arena,
        )
        ranges = add_noise(ranges, self.max_range, self.lidar_noise_std, self._rng)
        self.last_scan_ranges = ranges
        self._last_hits = ranges < self.max_range
        self._beams = (self.positions, dx, dy)  # the origins and directions of the beams
        self._scan_points: np.ndarray | None = None

    @property
    def last_scan_points(self) -> np.ndarray:
        """End points [N, B, 2] (world frame, m) of every beam of the last scan, misses at
        ``max_range``; computed when first read after a scan (the costmaps need the returns
        only, :meth:`_scan_returns`)."""
        if self._scan_points is None:
            origins, dx, dy = self._beams
            self._scan_points = origins[:, None, :] + self.last_scan_ranges[..., None] * np.stack(
                [dx, dy], axis=-1
            )
        return self._scan_points

    @last_scan_points.setter
    def last_scan_points(self, points: np.ndarray) -> None:
        self._scan_points = points

    def _scan_returns(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """World-frame end points ``(x [P], y [P])`` (m) of the last scan's returns (beams
        below ``max_range``), row by row, and the robot ``[P]`` of each: the entries of
        :attr:`last_scan_points` at the returns, the same floats, without the others."""
        origins, dx, dy = self._beams
        flat = np.flatnonzero(self._last_hits)
        robot = flat // self.num_beams
        ranges = self.last_scan_ranges.reshape(-1)[flat]
        x = origins[robot, 0] + ranges * dx.reshape(-1)[flat]
        y = origins[robot, 1] + ranges * dy.reshape(-1)[flat]
        return x, y, robot

    def _stack_reset(self) -> None:
        """Fill the costmap stack with the first scan of an episode."""
        self._stack.reset(self._scan_returns(), self.last_scan_ranges)

    def _stack_push(self) -> None:
        """Push the last scan onto the costmap stack."""
        self._stack.push(self._scan_returns(), self.last_scan_ranges)

    # ------------------------------------------------------------------ dynamics
    def step(self, actions: np.ndarray) -> StepResult:
        """Advance dt = 0.1 s with commands ``actions`` [N, 2] = (v m/s, w rad/s) per robot.

        Commands are clipped to v in [0, 1], w in [-1.5, 1.5]; rows of robots that are done are
        ignored (still checked for finiteness).

        Raises:
            ValueError: wrong shape, or a NaN / infinite command (names the robot and value).
        """
        self._require_reset()
        a = self._checked_actions(actions)
        v = np.clip(a[:, 0], V_MIN, V_MAX)
        w = np.clip(a[:, 1], W_MIN, W_MAX)
        was_active = self.active.copy()
        clipped = (((v != a[:, 0]) | (w != a[:, 1])) & was_active).astype(np.int64)
        self.clipped_total += clipped
        v = np.where(was_active, v, 0.0)
        w = np.where(was_active, w, 0.0)
        prev_dist = self.goal_distances()
        self._move(v, w)
        clearance, dist, arrived_now, collided_now = self._outcomes(was_active)
        self._pos_hist.append(self.positions.copy())
        self._head_hist.append(self.headings.copy())
        self._scan()
        self._stack_push()

        rewards, terms = compute_rewards(
            self.reward_config, was_active, prev_dist, dist, arrived_now, collided_now, clearance
        )
        terminated = not self.active.any()
        truncated = (not terminated) and self.step_count >= self.max_steps
        return StepResult(rewards, terms, arrived_now, collided_now, clipped, terminated, truncated)

    def _checked_actions(self, actions: np.ndarray) -> np.ndarray:
        """``actions`` as a float array ``[N, 2]``; ValueError for another shape or a
        non-finite row (naming the robot)."""
        n = self.num_robots
        try:
            a = np.asarray(actions, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"actions must be numeric of shape ({n}, 2): {exc}") from None
        if a.shape != (n, 2):
            raise ValueError(f"actions must have shape ({n}, 2) = (robots, (v, w)), got {a.shape}")
        bad = ~np.isfinite(a).all(axis=1)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ValueError(f"robot_{i}: action {a[i].tolist()} is not finite")
        return a

    def _move(self, v: np.ndarray, w: np.ndarray) -> None:
        """Drive every robot along its exact unicycle arc for ``dt`` at ``v [N]`` (m/s) and
        ``w [N]`` (rad/s): poses, path length, velocities, step count and time."""
        th0 = self.headings
        phi = w * self.dt
        th1 = th0 + phi
        # Exact arc in the robot's frame, cancellation-free at any w: forward v dt sin(phi) / phi,
        # left v dt (1 - cos(phi)) / phi = v dt sin(phi / 2) sinc(phi / 2); then into the world.
        forward = v * self.dt * np.sinc(phi / np.pi)
        left = v * self.dt * np.sin(phi / 2.0) * np.sinc(phi / (2.0 * np.pi))
        dx = np.cos(th0) * forward - np.sin(th0) * left
        dy = np.sin(th0) * forward + np.cos(th0) * left
        self.positions = self.positions + np.stack([dx, dy], axis=-1)
        self.headings = _wrap(th1)
        self.path_length_m = self.path_length_m + v * self.dt
        self.velocities = np.stack([v, w], axis=-1)
        self.step_count += 1
        self.time_s = self.step_count * self.dt

    def _outcomes(
        self, was_active: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Collisions and arrivals of the robots ``was_active [N]`` at the new poses (their
        flags, kinds, done times, ``active``, minimum clearances updated); returns the
        clearances and goal distances ``[N]`` (m) and bool ``arrived_now``, ``collided_now``."""
        parts = self._clearance_parts()
        clearance = parts.min(axis=1)
        collided_now = was_active & (clearance <= 0.0)
        dist = self.goal_distances()
        arrived_now = was_active & ~collided_now & (dist <= self.scenario.goal_tolerance_m)
        for i in np.flatnonzero(collided_now):
            self.collision_kind[i] = COLLISION_KINDS[int(np.argmin(parts[i]))]
        self.collided |= collided_now
        self.arrived |= arrived_now
        newly_done = collided_now | arrived_now
        self.done_time_s = np.where(newly_done, self.time_s, self.done_time_s)
        self.active = was_active & ~newly_done
        self.velocities[~self.active] = 0.0
        self.min_clearance_m = np.where(
            was_active, np.minimum(self.min_clearance_m, clearance), self.min_clearance_m
        )
        return clearance, dist, arrived_now, collided_now

    # ------------------------------------------------------------------ observation
    def observe(self) -> dict[str, np.ndarray]:
        """Batched observation (new arrays), float32, leading robot axis N.

        ``costmap`` [N, K, H, W] in {0, 1} (oldest first, all in the current robot frame),
        ``velocity`` [N, 2] current (v, w), ``goal`` [N, 2] goal in the robot frame (m),
        ``scan`` [N, K, B] raw ranges (m, oldest first).
        """
        self._require_reset()
        goal = world_to_robot(self.goals[:, None, :], self.positions, self.headings)[:, 0]
        return {
            "costmap": self._stack.costmaps(self.positions, self.headings),
            "velocity": self.velocities.astype(np.float32),
            "goal": goal.astype(np.float32),
            "scan": self._stack.scans(),
        }

    def info(self, clipped: np.ndarray | None = None) -> dict[str, Any]:
        """Per-robot bookkeeping for ``info`` dicts (arrays [N]; see the Gymnasium env).

        ``done_time_s`` is ``+inf`` for robots that are not done (the core attribute keeps NaN),
        so that equal episodes compare equal.
        """
        n = self.num_robots
        return {
            "arrived": self.arrived.copy(),
            "collided": self.collided.copy(),
            "collision_kind": list(self.collision_kind),
            "done_time_s": np.where(np.isnan(self.done_time_s), np.inf, self.done_time_s),
            "path_length_m": self.path_length_m.copy(),
            "min_clearance_m": self.min_clearance_m.copy(),
            "time_s": float(self.time_s),
            "clipped_actions": np.zeros(n, np.int64) if clipped is None else clipped.copy(),
            "clipped_actions_total": self.clipped_total.copy(),
        }


def _wrap(angle: np.ndarray) -> np.ndarray:
    """Wrap angles to [-pi, pi)."""
    return (angle + np.pi) % (2.0 * np.pi) - np.pi
