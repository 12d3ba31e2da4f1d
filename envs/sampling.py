"""Episode sampling: the obstacles, starts, goals and headings a reset draws from a
:class:`~envs.scenario.Scenario` (:func:`sample_episode`).

Every draw comes from the generator passed in (the env's ``np_random``), so the same seed gives
the same layout. Units are SI in the world frame (x east, y north, metres; headings in rad,
counter-clockwise from +x). Rejection sampling raises a ``RuntimeError`` that names what could
not be placed when ``max_tries`` candidates fail.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from envs.geometry import ObstacleGeometry, box_vertices, shape_gaps, wall_distance
from envs.scenario import (
    DOOR_POST_M,
    CircleObstacle,
    Obstacle,
    PolygonObstacle,
    Scenario,
    obstacle_geometry,
)

_OBSTACLE_BATCH = 64
_FIRST_CANDIDATES = 16  # start / goal candidates checked before the rest of a batch


@dataclass(frozen=True)
class EpisodeLayout:
    """What a reset draws (world frame, m): see :func:`sample_episode`.

    Attributes:
        obstacles: the fixed obstacles, then the random ones in the order drawn.
        geometry: ``obstacles`` as arrays for distance queries and ray casting.
        starts, goals: [N, 2] positions (m).
        headings: [N] start headings (rad).
    """

    obstacles: tuple[Obstacle, ...]
    geometry: ObstacleGeometry
    starts: np.ndarray
    headings: np.ndarray
    goals: np.ndarray


def sample_episode(
    scenario: Scenario,
    rng: np.random.Generator,
    *,
    starts: np.ndarray | None = None,
    headings: np.ndarray | None = None,
    goals: np.ndarray | None = None,
) -> EpisodeLayout:
    """The obstacles, starts, headings and goals of one episode, drawn from ``rng`` only.

    First the obstacles (:func:`sample_obstacles`; they keep clear of the ``mode = "fixed"``
    points and of the given ``starts`` / ``goals``), then the starts, goals and headings
    (:func:`sample_starts_goals`, clear of every obstacle of the episode). Without
    ``[random_obstacles]`` and ``[random_wall]`` nothing is drawn for the obstacles, so a seed
    keeps its layout.
    """
    sampling = scenario.sampling  # its starts / goals are None unless mode = "fixed"
    known = (
        sampling.starts if starts is None else starts,
        sampling.goals if goals is None else goals,
    )
    points = [np.asarray(p, dtype=float).reshape(-1, 2) for p in known if p is not None]
    keep_clear = np.concatenate(points) if points else None
    obstacles = sample_obstacles(scenario, rng, keep_clear=keep_clear)
    if scenario.random_obstacles is None and scenario.random_wall is None:
        geometry = scenario.geometry
    else:
        geometry = obstacle_geometry(obstacles)
    starts, headings, goals = sample_starts_goals(
        scenario, rng, starts=starts, headings=headings, goals=goals, geometry=geometry
    )
    return EpisodeLayout(obstacles, geometry, starts, headings, goals)


def sample_obstacles(
    scenario: Scenario, rng: np.random.Generator, *, keep_clear: np.ndarray | None = None
) -> tuple[Obstacle, ...]:
    """The obstacles of one episode: the fixed ones, the pieces of the ``[random_wall]``
    (:func:`sample_wall`), then those of ``[random_obstacles]``.

    Without either table the fixed obstacles are returned and nothing is drawn. The random
    obstacles are drawn from ``rng`` in this order: the count; per obstacle its type, its shape
    (radius; or both sides, then the angle in [0, pi)), then candidate centres in batches,
    uniform over the positions where the shape keeps ``clearance`` from the walls, until one
    also keeps ``clearance`` from every obstacle placed so far (fixed ones and the wall
    included) and ``robot_radius + sampling.obstacle_clearance`` from each ``keep_clear``
    point ([P, 2], m) and from the wall's door points. The shape is not redrawn, so sizes stay
    uniform over their ranges.

    Raises:
        RuntimeError: an arena too full: ``max_tries`` candidates for one obstacle did not fit
            (the message names the scenario, the obstacle and its shape). Fewer obstacles are
            never placed silently.
    """
    config = scenario.random_obstacles
    if config is None and scenario.random_wall is None:
        return scenario.obstacles
    width, height = scenario.arena_size
    robot_gap = scenario.robot_radius + scenario.sampling.obstacle_clearance
    keep_clear = np.zeros((0, 2)) if keep_clear is None else np.asarray(keep_clear, dtype=float)
    placed, geometry = list(scenario.obstacles), scenario.geometry
    if scenario.random_wall is not None:
        wall = sample_wall(scenario, rng, keep_clear=keep_clear)
        placed += wall.pieces
        keep_clear = np.concatenate([keep_clear, wall.door_points])
        geometry = obstacle_geometry(tuple(placed))
    if config is None:
        return tuple(placed)
    count = int(rng.integers(config.count[0], config.count[1] + 1))
    for k in range(count):
        kind = config.types[int(rng.integers(len(config.types)))]
        if kind == "circle":
            radius = float(rng.uniform(*config.radius_range))
            shape = ObstacleGeometry.build([((0.0, 0.0), radius)], [])
            half_extent = np.array([radius, radius])
            what = f"circle of radius {radius:.3f} m"
        else:
            sides = rng.uniform(*config.side_range, size=2)
            angle = float(rng.uniform(0.0, np.pi))
            corners = box_vertices((0.0, 0.0), sides, angle)
            shape = ObstacleGeometry.build([], [corners])
            half_extent = np.abs(corners).max(axis=0)
            what = f"box of {sides[0]:.3f} m x {sides[1]:.3f} m"
        low = half_extent + config.clearance
        high = np.array([width, height]) - half_extent - config.clearance
        center = None
        for _ in range(math.ceil(config.max_tries / _OBSTACLE_BATCH)):
            candidates = rng.uniform(low, high, size=(_OBSTACLE_BATCH, 2))
            ok = shape_gaps(shape, candidates, geometry) >= config.clearance
            if len(keep_clear):
                relative = keep_clear[None] - candidates[:, None]  # [B, P, 2]
                to_points = shape.signed_distance(relative.reshape(-1, 2))
                ok &= to_points.reshape(len(candidates), -1).min(axis=1) >= robot_gap
            hits = np.flatnonzero(ok)
            if len(hits):
                center = candidates[hits[0]]
                break
        if center is None:
            raise RuntimeError(
                f"scenario {scenario.name}: could not place random obstacle {k + 1} of {count} "
                f"(a {what}) after {config.max_tries} tries: the arena is too full; lower "
                "random_obstacles.count, the sizes or random_obstacles.clearance, or raise "
                "random_obstacles.max_tries"
            )
        if kind == "circle":
            obstacle: Obstacle = CircleObstacle((float(center[0]), float(center[1])), radius)
        else:
            vertices = box_vertices(center, sides, angle)
            obstacle = PolygonObstacle(tuple((float(x), float(y)) for x, y in vertices))
        placed.append(obstacle)
        geometry = obstacle_geometry(tuple(placed))
    return tuple(placed)


@dataclass(frozen=True)
class WallDraw:
    """The ``[random_wall]`` of one episode (world frame, m): see :func:`sample_wall`.

    Attributes:
        pieces: the wall's boxes between the doors (none without a wall this episode).
        door_points: [3 D, 2] each door's centre and the points 0.5 m in front of and behind
            it (past the wall's faces), which random obstacles keep clear of.
    """

    pieces: tuple[PolygonObstacle, ...]
    door_points: np.ndarray


_DOOR_APPROACH_M = 0.5
_WALL_TRIES = 1000


def sample_wall(
    scenario: Scenario, rng: np.random.Generator, *, keep_clear: np.ndarray | None = None
) -> WallDraw:
    """The ``[random_wall]`` of one episode (``envs.scenario`` module docstring).

    From ``rng`` in this order: whether there is a wall (one uniform draw against
    ``probability``), then its orientation, the position of its centre line, its thickness,
    the number of doors ``D``, and per section (the wall cut into ``D`` equal lengths, west to
    east or south to north) the door's width and centre, which keeps ``DOOR_POST_M`` of wall
    to the section's ends. The pieces between the doors run from arena wall to arena wall.
    A wall that comes within ``robot_radius + sampling.obstacle_clearance`` of a ``keep_clear``
    point ([P, 2], m: starts or goals given to the reset) is drawn again.

    Raises:
        RuntimeError: no wall clear of the ``keep_clear`` points in 1000 draws.
    """
    config = scenario.random_wall
    if config is None or rng.random() >= config.probability:
        return WallDraw((), np.zeros((0, 2)))
    robot_gap = scenario.robot_radius + scenario.sampling.obstacle_clearance
    keep_clear = np.zeros((0, 2)) if keep_clear is None else np.asarray(keep_clear, dtype=float)
    for _ in range(_WALL_TRIES):
        orientation = config.orientations[int(rng.integers(len(config.orientations)))]
        horizontal = orientation == "horizontal"
        length, across = scenario.arena_size if horizontal else scenario.arena_size[::-1]
        line = float(rng.uniform(*config.position_range)) * across
        thickness = float(rng.uniform(*config.thickness_range))
        doors = int(rng.integers(config.doors[0], config.doors[1] + 1))
        section = length / doors
        edges, centres = [0.0], []
        for j in range(doors):
            width = float(rng.uniform(*config.door_width_range))
            lowest = j * section + DOOR_POST_M + width / 2.0
            centre = float(rng.uniform(lowest, (j + 1) * section - DOOR_POST_M - width / 2.0))
            edges += [centre - width / 2.0, centre + width / 2.0]
            centres.append(centre)
        edges.append(length)
        axes = slice(None) if horizontal else slice(None, None, -1)  # (along, across) -> (x, y)
        pieces = []
        for start, end in zip(edges[::2], edges[1::2], strict=True):
            middle, size = np.array([(start + end) / 2.0, line]), np.array([end - start, thickness])
            vertices = box_vertices(middle[axes], size[axes], 0.0)
            pieces.append(PolygonObstacle(tuple((float(x), float(y)) for x, y in vertices)))
        offset = thickness / 2.0 + _DOOR_APPROACH_M
        door_points = np.array(
            [[c, line + d] for c in centres for d in (-offset, 0.0, offset)], dtype=float
        )[:, axes]
        clear = not len(keep_clear) or (
            obstacle_geometry(tuple(pieces)).signed_distance(keep_clear).min() >= robot_gap
        )
        if clear:
            return WallDraw(tuple(pieces), door_points)
    raise RuntimeError(
        f"scenario {scenario.name}: could not draw random_wall clear of the given starts and "
        f"goals in {_WALL_TRIES} tries"
    )


def sample_starts_goals(
    scenario: Scenario,
    rng: np.random.Generator,
    *,
    starts: np.ndarray | None = None,
    headings: np.ndarray | None = None,
    goals: np.ndarray | None = None,
    geometry: ObstacleGeometry | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Start positions [N, 2], start headings [N] (rad) and goals [N, 2] (world frame, m).

    ``geometry`` is the obstacles the drawn points keep clear of (default: the scenario's fixed
    obstacles; :func:`sample_episode` passes the episode's). ``starts``, ``headings`` and
    ``goals``, when given, are used as they are (not checked) and only the missing ones are
    drawn, with the scenario's mode:

    * ``random``: rejection sampling (raises RuntimeError when ``sampling.max_tries``
      candidates per robot do not suffice); given starts (goals) are the reference for
      ``min_start_goal_distance`` of the drawn goals (starts);
    * ``circle``: the layout; when only one of starts / goals is given, the other is its
      reflection through the circle's centre;
    * ``fixed``: the file's points.

    Headings: ``heading = "goal"`` faces each goal from its start (the given ones when given),
    ``"fixed"`` takes the file's, ``"random"`` draws them. Randomness comes only from ``rng``;
    with nothing given it is drawn in the same order as always (starts, goals, headings), so a
    seed keeps its layout.
    """
    s = scenario.sampling
    n = scenario.num_robots
    geometry = scenario.geometry if geometry is None else geometry
    starts = None if starts is None else np.array(starts, dtype=float)
    goals = None if goals is None else np.array(goals, dtype=float)
    if s.mode == "fixed":
        starts = np.array(s.starts, dtype=float) if starts is None else starts
        goals = np.array(s.goals, dtype=float) if goals is None else goals
    elif s.mode == "circle":
        center = _circle_center(scenario)
        if starts is None and goals is None:
            starts, goals = _circle_layout(scenario, geometry, rng)
        elif goals is None:
            goals = 2.0 * center - starts
        elif starts is None:
            starts = 2.0 * center - goals
    elif s.start_regions is not None:
        if starts is None:
            starts = _in_regions(scenario, geometry, rng, goals, "start")
        if goals is None:
            goals = _in_regions(scenario, geometry, rng, starts, "goal")
    else:
        if starts is None:
            starts = _rejection(scenario, geometry, rng, goals, s.min_start_separation, "start")
        if goals is None:
            goals = _rejection(scenario, geometry, rng, starts, s.min_goal_separation, "goal")
    if headings is not None:
        headings = np.array(headings, dtype=float)
    elif s.heading == "goal":
        delta = goals - starts
        headings = np.arctan2(delta[:, 1], delta[:, 0])
    elif s.heading == "fixed":
        headings = np.array(s.headings, dtype=float)
    else:
        headings = rng.uniform(-np.pi, np.pi, size=n)
    return starts, headings, goals


def _circle_center(scenario: Scenario) -> np.ndarray:
    """Centre (m) of the circle layout: ``sampling.center`` or the arena centre."""
    w, h = scenario.arena_size
    center = scenario.sampling.center
    return np.array(center if center is not None else (w / 2.0, h / 2.0))


def _circle_layout(
    scenario: Scenario, geometry: ObstacleGeometry, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    s = scenario.sampling
    n = scenario.num_robots
    center = _circle_center(scenario)
    offset = rng.uniform(0.0, 2.0 * np.pi) if s.random_rotation else 0.0
    angles = offset + 2.0 * np.pi * np.arange(n) / n
    ring = np.stack([np.cos(angles), np.sin(angles)], axis=-1) * s.radius
    starts, goals = center + ring, center - ring
    spacing = 2.0 * s.radius * math.sin(math.pi / n) if n > 1 else math.inf
    if spacing < max(2.0 * scenario.robot_radius, s.min_start_separation):
        raise RuntimeError(
            f"scenario {scenario.name}: {n} robots on a circle of radius {s.radius} m are "
            f"{spacing:.3f} m apart, less than the required "
            f"{max(2 * scenario.robot_radius, s.min_start_separation):.3f} m; "
            "enlarge sampling.radius"
        )
    margin = scenario.robot_radius + s.wall_clearance
    if np.any(wall_distance(starts, scenario.arena_size) < margin):
        raise RuntimeError(
            f"scenario {scenario.name}: the circle of radius {s.radius} m does not fit in the "
            f"arena with wall_clearance {s.wall_clearance} m"
        )
    clear = geometry.signed_distance(np.concatenate([starts, goals]))
    if np.any(clear < scenario.robot_radius + s.obstacle_clearance):
        raise RuntimeError(f"scenario {scenario.name}: a circle position lies too near an obstacle")
    return starts, goals


def _rejection(
    scenario: Scenario,
    geometry: ObstacleGeometry,
    rng: np.random.Generator,
    anchors: np.ndarray | None,
    separation: float,
    what: str,
) -> np.ndarray:
    """Draw one ``what`` point per robot; robot ``i``'s stays ``min_start_goal_distance`` from
    ``anchors[i]`` (its goal when drawing starts, its start when drawing goals) if given.

    Each robot takes the first candidate of a uniform batch of 256 that keeps clear of the
    obstacles, of the points already drawn (``separation``, centre to centre, m) and of its
    anchor, drawing batch after batch (up to ``max_tries`` candidates). What is drawn and chosen
    is that, but computed faster:

    * the batches are drawn ahead, one per robot in one call (the same numbers: the generator
      yields them in the same order), and the generator is left where drawing batch by batch
      leaves it (its state restored, then advanced by the batches used);
    * the obstacle clearance of the first 16 candidates of every batch is computed at once,
      and a batch's other 240 candidates are checked only when none of its first 16 fits;
    * the separation is checked against the points drawn so far within reach only, found in
      a grid of cells of 2/3 of the separation (:class:`_Placed`), with the same distances.
    """
    s = scenario.sampling
    n = scenario.num_robots
    r = scenario.robot_radius
    w, h = scenario.arena_size
    margin = r + s.wall_clearance
    if 2 * margin >= min(w, h):
        raise RuntimeError(f"scenario {scenario.name}: the arena is too small for a robot")
    batch = 256
    low, high = [margin, margin], [w - margin, h - margin]
    clear = r + s.obstacle_clearance
    placed = _Placed(separation, (w, h), n)
    state = rng.bit_generator.state
    drawn: list[tuple[np.ndarray, np.ndarray]] = []  # (candidates, first 16 clear) per batch
    used = 0

    def draw_ahead(count: int) -> None:
        cand = rng.uniform(low, high, size=(count, batch, 2))
        first = cand[:, :_FIRST_CANDIDATES].reshape(-1, 2)
        ok = (geometry.signed_distance(first) >= clear).reshape(count, _FIRST_CANDIDATES)
        drawn.extend(zip(cand, ok, strict=True))

    try:
        draw_ahead(n)
        for i in range(n):
            found = None
            for _ in range(math.ceil(s.max_tries / batch)):
                if used == len(drawn):
                    draw_ahead(max(n - i, 1))
                cand, first_ok = drawn[used]
                used += 1
                for k, part in enumerate((cand[:_FIRST_CANDIDATES], cand[_FIRST_CANDIDATES:])):
                    ok = first_ok if k == 0 else geometry.signed_distance(part) >= clear
                    if i:
                        ok = ok & placed.apart(part)
                    if anchors is not None:
                        ok &= np.linalg.norm(part - anchors[i], axis=1) >= s.min_start_goal_distance
                    hits = np.flatnonzero(ok)
                    if len(hits):
                        found = part[hits[0]]
                        break
                if found is not None:
                    break
            if found is None:
                raise RuntimeError(
                    f"scenario {scenario.name}: could not place the {what} of robot {i} after "
                    f"{s.max_tries} tries; relax sampling.min_{what}_separation, "
                    "sampling.obstacle_clearance or sampling.min_start_goal_distance, "
                    "or use fewer robots"
                )
            placed.add(found)
    finally:  # leave the generator where drawing only the batches used would have left it
        rng.bit_generator.state = state
        rng.uniform(low, high, size=(used, batch, 2))
    return placed.points


def _in_regions(
    scenario: Scenario,
    geometry: ObstacleGeometry,
    rng: np.random.Generator,
    anchors: np.ndarray | None,
    what: str,
) -> np.ndarray:
    """Mode "random" with regions: robot ``i``'s ``what`` point ("start" or "goal") is the
    first of uniform batches of 256 candidates in its rectangle (``sampling.start_regions`` or
    ``goal_regions``, entry ``i % R``, within ``robot_radius + wall_clearance`` of the walls)
    that keeps the obstacle clearance, the separation (``min_start_separation`` or
    ``min_goal_separation``) from the points drawn before it and ``min_start_goal_distance``
    from ``anchors[i]`` if given; RuntimeError after ``max_tries`` candidates."""
    s = scenario.sampling
    regions = s.start_regions if what == "start" else s.goal_regions
    assert regions is not None
    separation = s.min_start_separation if what == "start" else s.min_goal_separation
    w, h = scenario.arena_size
    margin = scenario.robot_radius + s.wall_clearance
    clear = scenario.robot_radius + s.obstacle_clearance
    batch = 256
    points = np.zeros((scenario.num_robots, 2))
    for i in range(scenario.num_robots):
        (x0, y0), (x1, y1) = regions[i % len(regions)]
        low = [max(x0, margin), max(y0, margin)]
        high = [min(x1, w - margin), min(y1, h - margin)]
        found = None
        for _ in range(math.ceil(s.max_tries / batch)):
            cand = rng.uniform(low, high, size=(batch, 2))
            ok = geometry.signed_distance(cand) >= clear
            if i:
                gaps = np.linalg.norm(cand[:, None] - points[None, :i], axis=-1)
                ok &= (gaps >= separation).all(axis=1)
            if anchors is not None:
                ok &= np.linalg.norm(cand - anchors[i], axis=1) >= s.min_start_goal_distance
            hits = np.flatnonzero(ok)
            if len(hits):
                found = cand[hits[0]]
                break
        if found is None:
            raise RuntimeError(
                f"scenario {scenario.name}: could not place the {what} of robot {i} in "
                f"sampling.{what}_regions[{i % len(regions)}] after {s.max_tries} tries; widen "
                f"the region, or relax sampling.min_{what}_separation, "
                "sampling.obstacle_clearance or sampling.min_start_goal_distance"
            )
        points[i] = found
    return points


class _Placed:
    """The points placed so far (``points`` [N, 2], m; the first ``count`` rows used) and
    whether candidates keep ``separation`` (m, centre to centre) from all of them.

    A point is in the cell ``floor(p / cell)`` of a grid with ``cell = separation / 1.5``: a
    cell's diagonal is below the separation, so a cell holds at most one placed point, and
    every placed point closer than the separation to a candidate lies in the 5 x 5 cells
    around the candidate's (2 cells = 1.33 separations each way). Those are the points whose
    distance :meth:`apart` computes, as ``np.linalg.norm`` of the same differences as over all
    points; the others are farther than the separation. Without a positive separation, or for a
    grid of more than 2^22 cells, every placed point is checked.
    """

    _REACH = 2  # cells each way

    def __init__(self, separation: float, arena_size: tuple[float, float], capacity: int) -> None:
        self.separation = separation
        self.points = np.zeros((capacity, 2))
        self.count = 0
        self.grid: np.ndarray | None = None
        if separation > 0.0:
            self.cell = separation / 1.5
            shape = [int(side // self.cell) + 1 + 2 * self._REACH for side in arena_size]
            if shape[0] * shape[1] <= 2**22:
                self.grid = np.full(shape, -1, dtype=np.int64)  # index of the point, or -1
                reach = np.arange(-self._REACH, self._REACH + 1)
                self._dx, self._dy = (a.reshape(1, -1) for a in np.meshgrid(reach, reach))

    def _cells(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cells = np.floor(points / self.cell).astype(np.int64) + self._REACH
        return cells[:, 0], cells[:, 1]

    def apart(self, candidates: np.ndarray) -> np.ndarray:
        """Bool [C]: the candidates [C, 2] at least ``separation`` from every placed point."""
        if self.grid is None:
            gap = np.linalg.norm(candidates[:, None] - self.points[None, : self.count], axis=-1)
            return np.all(gap >= self.separation, axis=1)
        cx, cy = self._cells(candidates)
        near = self.grid[cx[:, None] + self._dx, cy[:, None] + self._dy]  # [C, 25]
        gap = np.linalg.norm(candidates[:, None] - self.points[np.maximum(near, 0)], axis=-1)
        return np.all((gap >= self.separation) | (near < 0), axis=1)

    def add(self, point: np.ndarray) -> None:
        """Place ``point`` [2] (m)."""
        self.points[self.count] = point
        if self.grid is not None:
            cx, cy = self._cells(point[None])
            if self.grid[cx[0], cy[0]] >= 0:  # two points in a cell: check all pairs from now
                self.grid = None
            else:
                self.grid[cx[0], cy[0]] = self.count
        self.count += 1
