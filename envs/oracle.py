"""pymunk as the independent test oracle of the simulator's numpy geometry.

The simulator computes collisions, clearances and lidar returns in closed form
(:mod:`envs.geometry`, :mod:`envs.lidar`). :func:`pymunk_space` builds the same world in pymunk,
a separate implementation of the same shapes, so that the tests can compare ray casts
(``segment_query_first``) and distances (``point_query_nearest``) against it. Nothing in the
simulator's step uses it; pymunk is a test dependency.
"""

from __future__ import annotations

from typing import Any

import pymunk

from envs.geometry import wall_segments
from envs.scenario import CircleObstacle, PolygonObstacle

__all__ = ["pymunk_space"]


def pymunk_space(core: Any) -> pymunk.Space:
    """A pymunk ``Space`` of the current state of ``core`` (an :class:`envs.core.NavCore`).

    Static segment walls on the arena border (zero thickness), static circle / polygon
    obstacles, and one kinematic body with a circle shape of the robot radius per robot at its
    current pose; robot ``i``'s shape is in shape-filter group ``i + 1``, so a query with
    ``pymunk.ShapeFilter(group=i + 1)`` ignores robot ``i`` itself. World frame, metres.
    """
    space = pymunk.Space()
    static = space.static_body
    starts, ends = wall_segments(core.scenario.arena_size)
    for a, b in zip(starts, ends, strict=True):
        space.add(pymunk.Segment(static, tuple(a), tuple(b), 0.0))
    for obstacle in core.obstacles:
        if isinstance(obstacle, CircleObstacle):
            space.add(pymunk.Circle(static, obstacle.radius, obstacle.center))
        elif isinstance(obstacle, PolygonObstacle):
            space.add(pymunk.Poly(static, list(obstacle.vertices)))
    for i, (position, heading) in enumerate(zip(core.positions, core.headings, strict=True)):
        body = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        body.position = (float(position[0]), float(position[1]))
        body.angle = float(heading)
        shape = pymunk.Circle(body, float(core.radius))
        shape.filter = pymunk.ShapeFilter(group=i + 1)
        space.add(body, shape)
    return space
