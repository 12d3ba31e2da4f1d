"""Hand-written baseline policies: go-to-goal (no avoidance) and ORCA (privileged avoidance).

Both follow the policy protocol of the evaluation runner: ``policy(obs_batch) -> actions [N, 2]``
physical ``(v, w)`` in m/s and rad/s, with an optional ``reset(env)`` hook called after every
environment reset.

* :class:`GoToGoalPolicy` uses only the observation (the robot-frame goal), so it is the nominal
  controller that the safety filter is meant to make safe.
* :class:`ORCAPolicy` wraps the RVO2 library (``pyrvo``) and reads the ground-truth state of the
  simulator (``env.unwrapped.core``: positions, velocities, goals, obstacles): it is a
  privileged, centralised-information reference, not a sensor-based method.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from envs.core import V_MAX, W_MAX  # the SPEC bounds: v in [0, V_MAX], w in [-W_MAX, W_MAX]

__all__ = ["V_MAX", "W_MAX", "GoToGoalPolicy", "ORCAPolicy", "unicycle_tracking"]


def _wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Angles wrapped to [-pi, pi), radians."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


def unicycle_tracking(
    heading_error: np.ndarray,
    speed: np.ndarray,
    *,
    k_w: float,
    v_max: float = V_MAX,
    w_max: float = W_MAX,
) -> np.ndarray:
    """(v, w) that steer a unicycle onto a desired direction of travel.

    ``w = clip(k_w * err, -w_max, w_max)`` and ``v = clip(speed, 0, v_max) * max(cos err, 0)``:
    full speed when aligned, slowing with the cosine of the heading error and turning on the spot
    when the desired direction is more than 90 degrees off.

    Args:
        heading_error: ``[N]`` desired direction minus heading, radians (any range).
        speed: ``[N]`` desired speed, m/s.
        k_w: heading gain, (rad/s) per rad.
        v_max: linear velocity bound, m/s.
        w_max: angular velocity bound, rad/s.

    Returns:
        ``float32 [N, 2]`` actions ``(v, w)``.
    """
    err = _wrap_angle(heading_error)
    w = np.clip(k_w * err, -w_max, w_max)
    v = np.clip(np.asarray(speed), 0.0, v_max) * np.maximum(np.cos(err), 0.0)
    return np.stack([v, w], axis=-1).astype(np.float32)


class GoToGoalPolicy:
    """Proportional unicycle controller driving each robot straight at its goal.

    From the observation's robot-frame goal ``(gx, gy)`` (metres): heading error
    ``err = atan2(gy, gx)``, ``w = clip(k_w * err)``, ``v = clip(k_v * dist) * max(cos err, 0)``.
    It ignores obstacles and other robots.

    Args:
        k_v: distance gain, (m/s) per m; with 1.0 the robot cruises at ``v_max`` until 1 m from
            its goal, then slows down linearly.
        k_w: heading gain, (rad/s) per rad; 2.0 saturates ``w_max`` = 1.5 rad/s beyond about
            43 degrees of error and settles a heading error with a 0.5 s time constant.
        v_max: linear velocity bound, m/s.
        w_max: angular velocity bound, rad/s.
    """

    def __init__(
        self, k_v: float = 1.0, k_w: float = 2.0, v_max: float = V_MAX, w_max: float = W_MAX
    ) -> None:
        self.k_v = float(k_v)
        self.k_w = float(k_w)
        self.v_max = float(v_max)
        self.w_max = float(w_max)

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """Actions ``float32 [N, 2]`` (m/s, rad/s) from a batched observation's ``goal``."""
        goal = np.asarray(obs["goal"], dtype=float).reshape(-1, 2)
        err = np.arctan2(goal[:, 1], goal[:, 0])
        dist = np.hypot(goal[:, 0], goal[:, 1])
        return unicycle_tracking(
            err, self.k_v * dist, k_w=self.k_w, v_max=self.v_max, w_max=self.w_max
        )


def _circle_polygon(center: np.ndarray, radius: float, segments: int) -> list[tuple[float, float]]:
    """CCW polygon circumscribing a circle (it contains the whole disc), metres."""
    vertex_radius = radius / np.cos(np.pi / segments)
    angles = 2.0 * np.pi * (np.arange(segments) + 0.5) / segments
    return [
        (float(center[0] + vertex_radius * np.cos(a)), float(center[1] + vertex_radius * np.sin(a)))
        for a in angles
    ]


def _ccw(vertices: np.ndarray) -> list[tuple[float, float]]:
    """Vertices in counter-clockwise order (RVO2's convention for solid obstacles)."""
    vertices = np.asarray(vertices, dtype=float)
    x, y = vertices[:, 0], vertices[:, 1]
    signed_area = 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))
    ordered = vertices if signed_area > 0 else vertices[::-1]
    return [(float(px), float(py)) for px, py in ordered]


class ORCAPolicy:
    """Optimal Reciprocal Collision Avoidance (RVO2 via ``pyrvo``) for differential-drive robots.

    ``reset(env)`` builds an RVO simulator from ``env.unwrapped.core``: one agent per robot
    (radius = robot radius + ``radius_margin``), obstacles as polygons (circles circumscribed by
    ``circle_segments``-gons) and the four arena walls as slabs outside the arena. Each call
    copies the robots' true positions and world velocity vectors ``v * (cos th, sin th)`` into
    the simulator, sets each preferred velocity towards the goal with speed
    ``min(v_max, k_pref * distance)``, runs one ORCA step of ``dt`` and converts the resulting
    holonomic velocity into ``(v, w)`` with :func:`unicycle_tracking` (heading error to the
    velocity's direction -> w; v = |vel| * max(cos err, 0)). Robots that arrived or collided
    stay in the simulator as static agents with zero preferred velocity.

    Args:
        neighbor_dist: agents considered within this distance, m.
        max_neighbors: at most this many neighbour agents.
        time_horizon: ORCA horizon against other agents, s.
        time_horizon_obst: ORCA horizon against obstacles, s.
        radius_margin: added to the robot radius in ORCA, m (absorbs the unicycle's tracking
            error of the holonomic velocity).
        k_pref: preferred-speed gain towards the goal, (m/s) per m.
        k_w: heading gain of the velocity tracking, (rad/s) per rad.
        circle_segments: sides of the polygon replacing a circular obstacle.
        dt: ORCA time step, s (the env's control period).
        v_max: linear velocity bound (also ORCA's max speed), m/s.
        w_max: angular velocity bound, rad/s.
    """

    def __init__(
        self,
        *,
        neighbor_dist: float = 3.0,
        max_neighbors: int = 10,
        time_horizon: float = 2.0,
        time_horizon_obst: float = 1.0,
        radius_margin: float = 0.05,
        k_pref: float = 1.0,
        k_w: float = 3.0,
        circle_segments: int = 16,
        dt: float = 0.1,
        v_max: float = V_MAX,
        w_max: float = W_MAX,
    ) -> None:
        self.neighbor_dist = float(neighbor_dist)
        self.max_neighbors = int(max_neighbors)
        self.time_horizon = float(time_horizon)
        self.time_horizon_obst = float(time_horizon_obst)
        self.radius_margin = float(radius_margin)
        self.k_pref = float(k_pref)
        self.k_w = float(k_w)
        self.circle_segments = int(circle_segments)
        self.dt = float(dt)
        self.v_max = float(v_max)
        self.w_max = float(w_max)
        self._core: Any = None
        self._sim: Any = None

    def reset(self, env: Any) -> None:
        """Rebuild the RVO simulator for the episode that ``env`` has just been reset to."""
        import pyrvo

        core = env.unwrapped.core
        self._core = core
        sim = pyrvo.RVOSimulator(
            self.dt,
            self.neighbor_dist,
            self.max_neighbors,
            self.time_horizon,
            self.time_horizon_obst,
            float(core.radius) + self.radius_margin,
            self.v_max,
        )
        for position in np.asarray(core.positions, dtype=float):
            sim.add_agent((float(position[0]), float(position[1])))
        scenario = core.scenario
        for obstacle in scenario.obstacles:
            if hasattr(obstacle, "radius") and hasattr(obstacle, "center"):
                polygon = _circle_polygon(
                    np.asarray(obstacle.center, dtype=float),
                    float(obstacle.radius),
                    self.circle_segments,
                )
            else:
                polygon = _ccw(np.asarray(obstacle.vertices, dtype=float))
            sim.add_obstacle(polygon)
        width, height = (float(s) for s in scenario.arena_size)
        slab = 1.0
        walls = (
            [(-slab, -slab), (width + slab, -slab), (width + slab, 0.0), (-slab, 0.0)],
            [
                (-slab, height),
                (width + slab, height),
                (width + slab, height + slab),
                (-slab, height + slab),
            ],
            [(-slab, 0.0), (0.0, 0.0), (0.0, height), (-slab, height)],
            [(width, 0.0), (width + slab, 0.0), (width + slab, height), (width, height)],
        )
        for wall in walls:
            sim.add_obstacle(wall)
        sim.process_obstacles()
        self._sim = sim

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """Actions ``float32 [N, 2]`` (m/s, rad/s) from the simulator's true state.

        ``obs`` is not read (ORCA is privileged); :meth:`reset` must have been called.
        """
        if self._sim is None:
            raise RuntimeError("ORCAPolicy.reset(env) must be called after each env reset")
        core, sim = self._core, self._sim
        positions = np.asarray(core.positions, dtype=float)
        headings = np.asarray(core.headings, dtype=float)
        speeds = np.asarray(core.velocities, dtype=float)[:, 0]
        to_goal = np.asarray(core.goals, dtype=float) - positions
        dist = np.hypot(to_goal[:, 0], to_goal[:, 1])
        pref_speed = np.minimum(self.v_max, self.k_pref * dist)
        pref = to_goal * (pref_speed / np.maximum(dist, 1e-9))[:, None]
        pref[~np.asarray(core.active, dtype=bool)] = 0.0
        for n in range(positions.shape[0]):
            sim.set_agent_position(n, (float(positions[n, 0]), float(positions[n, 1])))
            velocity = speeds[n] * np.array([np.cos(headings[n]), np.sin(headings[n])])
            sim.set_agent_velocity(n, (float(velocity[0]), float(velocity[1])))
            sim.set_agent_pref_velocity(n, (float(pref[n, 0]), float(pref[n, 1])))
        sim.do_step()
        new = np.array([sim.get_agent_velocity(n).to_tuple() for n in range(positions.shape[0])])
        speed = np.hypot(new[:, 0], new[:, 1])
        err = np.where(speed > 1e-6, np.arctan2(new[:, 1], new[:, 0]) - headings, 0.0)
        return unicycle_tracking(err, speed, k_w=self.k_w, v_max=self.v_max, w_max=self.w_max)
