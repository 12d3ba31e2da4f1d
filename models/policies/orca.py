"""ORCA: Optimal Reciprocal Collision Avoidance, a privileged reference policy.

:class:`ORCAPolicy` wraps the RVO2 library (``pyrvo``) and reads the ground-truth state of the
simulator (``env.unwrapped.core``: positions, velocities, goals, the episode's obstacles): it is
a privileged, centralised-information reference, not a sensor-based method.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cbfqp.specs import Int, Interval, Real, Spec, validate_fields
from envs.core import DT, V_MAX, W_MAX
from models.policies.base import JSONParameters
from models.policies.go_to_goal import unicycle_tracking

__all__ = ["PREF_VELOCITY_NOISE", "ORCAPolicy"]

#: m/s, default largest length of the symmetry-breaking perturbation of ORCA's preferred
#: velocities (:class:`ORCAPolicy`); chosen for ORCA alone on the tuning seeds 100..119
#: (docs/practitioner_layers.md, "ORCA's symmetry-breaking perturbation")
PREF_VELOCITY_NOISE = 0.3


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


@dataclass(kw_only=True)
class ORCAPolicy(JSONParameters):
    """Optimal Reciprocal Collision Avoidance (RVO2 via ``pyrvo``) for differential-drive robots.

    ``reset(env)`` builds an RVO simulator from ``env.unwrapped.core``: one agent per robot
    (radius = robot radius + ``radius_margin``), the episode's obstacles (``core.obstacles``) as
    polygons (circles circumscribed by ``circle_segments``-gons) and the four arena walls as
    slabs outside the arena. Each call copies the robots' true positions and world velocity
    vectors ``v * (cos th, sin th)`` into the simulator, sets each preferred velocity towards the
    goal with speed ``min(v_max, k_pref * distance)`` plus a random perturbation (below), runs one
    ORCA step of ``dt`` and converts the resulting holonomic velocity into ``(v, w)`` with
    :func:`unicycle_tracking` (heading error to the velocity's direction -> w; v = |vel| *
    max(cos err, 0)). Robots that arrived or collided stay in the simulator as static agents
    with zero preferred velocity.

    The perturbation is RVO2's own remedy for "deadlocks due to perfect symmetry" (its example
    programs add one to every preferred velocity): each step, every active robot's preferred
    velocity gains a vector of uniformly random direction and uniformly random length in
    ``[0, pref_velocity_noise]``. Without it, robots started on a circle (``circle_crossing``)
    meet in a ring, all facing its centre, and ORCA's answer stays exactly radial: they creep
    or stand still to the end of the episode. Its random numbers come from a generator seeded
    at each :meth:`reset` by ``seed`` and the env's reset seed (``env.unwrapped.np_random_seed``
    where the env has a non-negative one), so an episode is repeatable whatever episodes ran
    before it.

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
        pref_velocity_noise: m/s, the largest length of the random perturbation added to each
            preferred velocity (0: none, ORCA exactly as computed).
        seed: seeds the perturbation's generator, with the env's reset seed.
    """

    neighbor_dist: float = 3.0
    max_neighbors: int = 10
    time_horizon: float = 2.0
    time_horizon_obst: float = 1.0
    radius_margin: float = 0.05
    k_pref: float = 1.0
    k_w: float = 3.0
    circle_segments: int = 16
    dt: float = DT
    v_max: float = V_MAX
    w_max: float = W_MAX
    pref_velocity_noise: float = PREF_VELOCITY_NOISE
    seed: int = 0
    _rng: np.random.Generator | None = field(default=None, init=False, repr=False, compare=False)
    _core: Any = field(default=None, init=False, repr=False, compare=False)
    _sim: Any = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        validate_fields(self, _ORCA_SPECS)

    def reset(self, env: Any) -> None:
        """Rebuild the RVO simulator for the episode that ``env`` has just been reset to."""
        import pyrvo

        core = env.unwrapped.core
        self._core = core
        episode_seed = getattr(env.unwrapped, "np_random_seed", None)
        known = isinstance(episode_seed, int | np.integer) and episode_seed >= 0
        entropy = [self.seed, int(episode_seed)] if known else [self.seed]
        self._rng = np.random.default_rng(entropy)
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
        for obstacle in core.obstacles:  # this episode's, random ones included
            if hasattr(obstacle, "radius") and hasattr(obstacle, "center"):
                polygon = _circle_polygon(
                    np.asarray(obstacle.center, dtype=float),
                    float(obstacle.radius),
                    self.circle_segments,
                )
            else:
                polygon = _ccw(np.asarray(obstacle.vertices, dtype=float))
            sim.add_obstacle(polygon)
        width, height = (float(s) for s in core.scenario.arena_size)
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

    def act(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        """Actions ``float64 [N, 2]`` (m/s, rad/s) from the simulator's true state.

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
        if self.pref_velocity_noise > 0.0:
            angle = self._rng.uniform(0.0, 2.0 * np.pi, positions.shape[0])
            length = self._rng.uniform(0.0, self.pref_velocity_noise, positions.shape[0])
            pref += length[:, None] * np.stack([np.cos(angle), np.sin(angle)], axis=1)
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


def _at_least(low: float, unit: str = "", *, open_: bool = False) -> Real:
    return Real(Interval(low, low_open=open_, unit=unit))


_ORCA_SPECS: Mapping[str, Spec] = {
    "neighbor_dist": _at_least(0.0, "m"),
    "max_neighbors": Int(Interval(0)),
    "time_horizon": _at_least(0.0, "s", open_=True),
    "time_horizon_obst": _at_least(0.0, "s", open_=True),
    "radius_margin": _at_least(0.0, "m"),
    "k_pref": _at_least(0.0),
    "k_w": _at_least(0.0),
    "circle_segments": Int(Interval(3)),
    "dt": _at_least(0.0, "s", open_=True),
    "v_max": _at_least(0.0, "m/s"),
    "w_max": _at_least(0.0, "rad/s"),
    "pref_velocity_noise": _at_least(0.0, "m/s"),
    "seed": Int(Interval(0)),
}
"""The check of each :class:`ORCAPolicy` parameter (:mod:`cbfqp.specs`)."""
