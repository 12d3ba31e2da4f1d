"""Scenarios as data: TOML files describing the arena, obstacles, robots and task.

A scenario file (see ``envs/scenarios/*.toml``) has these fields; units are SI, positions are in
the world frame (x east, y north, metres), the arena spans ``[0, w] x [0, h]`` with walls on its
border:

- ``name`` (str), ``description`` (str, optional)
- ``num_robots`` (int, 1 to :data:`MAX_ROBOTS`), ``robot_radius`` (m, optional, default 0.2)
- ``arena_size = [w, h]`` (m)
- ``time_limit_s`` (s): the episode is truncated when the time reaches it
- ``goal_tolerance_m`` (m, default 0.2): a robot has arrived when the distance from its centre to
  its goal is at most this
- ``[[obstacles]]``: ``type = "circle"`` with ``center = [x, y]``, ``radius``;
  ``type = "polygon"`` with convex ``vertices = [[x, y], ...]`` (either orientation, stored CCW);
  ``type = "box"`` with ``center``, ``size = [sx, sy]`` and optional ``angle`` (rad, CCW)
- ``[random_obstacles]`` (optional): obstacles drawn anew at every reset, after the fixed ones
  and before the starts and goals (see :func:`envs.sampling.sample_obstacles`):

  - ``count = [min, max]`` (integers >= 0, inclusive; or one integer): how many, uniform;
  - ``types`` (default ``["circle", "box"]``): the shapes, each obstacle's drawn uniformly;
  - ``radius_range = [min, max]`` (m, default ``[0.2, 0.6]``): circle radius, uniform;
  - ``side_range = [min, max]`` (m, default ``[0.3, 1.2]``): each side of a box, drawn
    independently, uniform; the box angle is uniform in [0, pi);
  - ``clearance`` (m, default 0.3): least surface gap to the walls, to the fixed obstacles and
    between random obstacles;
  - ``max_tries`` (default 1000): candidate positions per obstacle.

  A random obstacle also keeps ``robot_radius + sampling.obstacle_clearance`` from the starts and
  goals known before it is drawn (``mode = "fixed"`` points, points given to the reset); the
  starts and goals drawn after it keep the usual clearances from it. Not available with
  ``mode = "circle"``. Checked on loading: the largest circle and box fit in the empty arena
  with the clearance.
- ``[random_wall]`` (optional): a wall across the whole arena with doors, drawn anew at every
  reset, after the fixed obstacles and before ``[random_obstacles]`` (see
  :func:`envs.sampling.sample_wall`); every key is optional:

  - ``probability`` (default 1.0): the chance that an episode has the wall;
  - ``orientations`` (default ``["horizontal", "vertical"]``): a horizontal wall runs along x
    (from the west wall to the east wall), a vertical one along y; drawn uniformly;
  - ``position_range = [min, max]`` (fractions of the arena side across the wall, default
    ``[0.3, 0.7]``): where its centre line lies, uniform;
  - ``thickness_range = [min, max]`` (m, default ``[0.2, 0.2]``): uniform; a thick wall's
    door is a corridor as long as the wall is thick;
  - ``doors = [min, max]`` (integers >= 1, or one integer; default 1): how many, uniform; the
    wall is cut into as many equal sections, one door in each;
  - ``door_width_range = [min, max]`` (m, default ``[1.0, 1.0]``): each door's width, uniform;
    its centre is uniform over the section, keeping :data:`DOOR_POST_M` of wall at both ends.

  Random obstacles keep ``robot_radius + sampling.obstacle_clearance`` from each door's centre
  and from the points 0.5 m in front of and behind it, so they never close a door. Only with
  ``mode = "random"``. Checked on loading: a door fits its section, and the thickest wall leaves
  at least :data:`WALL_ROOM_M` on both sides.
- ``[sampling]``: where the robots start and go. ``obstacle_clearance`` and ``wall_clearance``
  (gap between the robot's edge and the obstacle / wall, m, default 0.3 each) apply to every
  mode. The modes:

  - ``mode = "random"`` (the default; rejection sampling) with ``min_start_separation``,
    ``min_goal_separation`` (centre-to-centre, m), ``min_start_goal_distance`` (m) and
    ``max_tries`` (candidates per robot); optionally ``start_regions`` and ``goal_regions``,
    two lists of as many rectangles ``[[x_min, y_min], [x_max, y_max]]`` (m): robot ``i`` draws
    its start in ``start_regions[i % R]`` and its goal in ``goal_regions[i % R]`` (e.g. one
    group crossing a wall through a door, or two groups swapping ends of a corridor);
  - ``mode = "circle"`` (robots evenly spaced on a circle, each goal diametrically opposite)
    with ``radius`` (m), optional ``center`` (default the arena centre) and ``random_rotation``
    (bool: rotate the layout by a random angle);
  - ``mode = "fixed"`` with ``starts = [[x, y], ...]`` and ``goals = [[x, y], ...]`` (m, one
    per robot) and optionally ``headings = [rad, ...]`` (one per robot; then leave ``heading``
    out). Checked on loading: one entry per robot, every start and goal at least
    ``robot_radius + wall_clearance`` from the walls and ``robot_radius + obstacle_clearance``
    from the obstacles, starts more than ``2 * robot_radius`` apart (centre to centre, so no
    two robots touch). Nothing random is drawn except the headings with ``heading = "random"``.

  ``heading`` is ``"random"`` (uniform in [-pi, pi), drawn from the reset generator; the
  default) or ``"goal"`` (initial heading towards the goal).
- ``[reward]``: overrides of :class:`envs.reward.RewardConfig`.

A scenario file is written and edited by people, so it carries no checksum or version (a
checksum would have to be recomputed after every hand edit, and would then prove nothing): it
is parsed as TOML only (no code runs), and every field is validated on loading, unknown keys
included; a problem raises a ``ValueError`` that names the field.
"""

from __future__ import annotations

import copy
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from envs.geometry import (
    ObstacleGeometry,
    box_vertices,
    is_convex_ccw,
    polygon_area,
    wall_distance,
)
from envs.reward import RewardConfig

_TOP_KEYS = {
    "name",
    "description",
    "num_robots",
    "robot_radius",
    "arena_size",
    "time_limit_s",
    "goal_tolerance_m",
    "obstacles",
    "random_obstacles",
    "random_wall",
    "sampling",
    "reward",
}
_SAMPLING_DEFAULTS: dict[str, Any] = {
    "mode": "random",
    "heading": "random",
    "min_start_separation": 1.0,
    "min_goal_separation": 1.0,
    "min_start_goal_distance": 3.0,
    "obstacle_clearance": 0.3,
    "wall_clearance": 0.3,
    "max_tries": 20000,
    "radius": 4.0,
    "center": None,
    "random_rotation": True,
    "starts": None,
    "goals": None,
    "headings": None,
    "start_regions": None,
    "goal_regions": None,
}
_FIXED_KEYS = ("starts", "goals", "headings")
_REGION_KEYS = ("start_regions", "goal_regions")
MAX_ROBOTS = 1024
"""The most robots a scenario may have: those of ``swarm_1024``, the largest scene measured
(``docs/scale.md``: a step in about 27 ms of CPU with the filter, a reset in 0.2 s, a frame in
0.2-0.4 s).
An episode of it runs up to 4,800 steps; far more robots would make one take hours."""
RANDOM_OBSTACLE_TYPES = ("circle", "box")
_RANDOM_OBSTACLE_DEFAULTS: dict[str, Any] = {
    "types": list(RANDOM_OBSTACLE_TYPES),
    "radius_range": [0.2, 0.6],
    "side_range": [0.3, 1.2],
    "clearance": 0.3,
    "max_tries": 1000,
}

WALL_ORIENTATIONS = ("horizontal", "vertical")
_RANDOM_WALL_DEFAULTS: dict[str, Any] = {
    "probability": 1.0,
    "orientations": list(WALL_ORIENTATIONS),
    "position_range": [0.3, 0.7],
    "thickness_range": [0.2, 0.2],
    "doors": 1,
    "door_width_range": [1.0, 1.0],
}
DOOR_POST_M = 0.3
"""m, the least wall kept between a door and the end of its section."""
WALL_ROOM_M = 1.0
"""m, the least room that the thickest random wall leaves on each side (to the arena wall)."""


@dataclass(frozen=True)
class CircleObstacle:
    """Static disc: ``center`` (x, y) in m (world frame) and ``radius`` in m."""

    center: tuple[float, float]
    radius: float


@dataclass(frozen=True)
class PolygonObstacle:
    """Static convex polygon: ``vertices`` ((x, y), ...) in m, world frame, counter-clockwise."""

    vertices: tuple[tuple[float, float], ...]


Obstacle = CircleObstacle | PolygonObstacle


@dataclass(frozen=True)
class RandomObstacleConfig:
    """Obstacles drawn at every reset (the ``[random_obstacles]`` table, module docstring).

    Attributes:
        count: (min, max) number of obstacles, inclusive, uniform.
        types: the shapes to draw from ("circle", "box"), uniformly.
        radius_range: (min, max) circle radius, m, uniform.
        side_range: (min, max) box side, m; each side drawn independently, uniform.
        clearance: least surface gap (m) to the walls, the fixed and the other random obstacles.
        max_tries: candidate positions per obstacle (drawn in batches of 64, so rounded up to
            a multiple of 64).
    """

    count: tuple[int, int]
    types: tuple[str, ...]
    radius_range: tuple[float, float]
    side_range: tuple[float, float]
    clearance: float
    max_tries: int


@dataclass(frozen=True)
class RandomWallConfig:
    """A wall with doors drawn at every reset (the ``[random_wall]`` table, module docstring).

    Attributes:
        probability: chance in [0, 1] that an episode has the wall.
        orientations: "horizontal" (runs along x) and/or "vertical" (along y), drawn uniformly.
        position_range: (min, max) of the centre line, fractions in (0, 1) of the arena side
            across the wall, uniform.
        thickness_range: (min, max) wall thickness, m, uniform.
        doors: (min, max) doors per wall, inclusive, uniform; one per equal section.
        door_width_range: (min, max) door width, m, uniform.
    """

    probability: float
    orientations: tuple[str, ...]
    position_range: tuple[float, float]
    thickness_range: tuple[float, float]
    doors: tuple[int, int]
    door_width_range: tuple[float, float]


Region = tuple[tuple[float, float], tuple[float, float]]
"""An axis-aligned rectangle ``((x_min, y_min), (x_max, y_max))`` (world frame, m)."""


@dataclass(frozen=True)
class SamplingConfig:
    """How starts and goals are drawn (see the module docstring for each field).

    ``heading`` is ``"random"``, ``"goal"`` or ``"fixed"`` (the file gives ``headings``).
    ``starts``, ``goals`` ((x, y) per robot, m) and ``headings`` (rad per robot) are set only in
    ``mode = "fixed"`` (``headings`` only when given).
    """

    mode: str
    heading: str
    min_start_separation: float
    min_goal_separation: float
    min_start_goal_distance: float
    obstacle_clearance: float
    wall_clearance: float
    max_tries: int
    radius: float
    center: tuple[float, float] | None
    random_rotation: bool
    starts: tuple[tuple[float, float], ...] | None = None
    goals: tuple[tuple[float, float], ...] | None = None
    headings: tuple[float, ...] | None = None
    # mode "random" only: ((x_min, y_min), (x_max, y_max)) rectangles (m); robot i draws its
    # start in start_regions[i % R] and its goal in goal_regions[i % R] (None: the whole arena)
    start_regions: tuple[Region, ...] | None = None
    goal_regions: tuple[Region, ...] | None = None


@dataclass(frozen=True)
class Scenario:
    """A validated scenario. Build it with :func:`load_scenario`."""

    name: str
    description: str
    num_robots: int
    robot_radius: float
    arena_size: tuple[float, float]
    time_limit_s: float
    goal_tolerance_m: float
    obstacles: tuple[Obstacle, ...]
    random_obstacles: RandomObstacleConfig | None
    random_wall: RandomWallConfig | None
    sampling: SamplingConfig
    reward: RewardConfig
    raw: dict[str, Any] = field(repr=False, compare=False)

    @cached_property
    def geometry(self) -> ObstacleGeometry:
        """The fixed obstacles (``obstacles``) as arrays for distance queries.

        An episode's obstacles, random ones included, are ``NavCore.obstacles`` and
        ``NavCore.geometry`` (drawn by :func:`envs.sampling.sample_episode`).
        """
        return obstacle_geometry(self.obstacles)

    @property
    def max_steps(self) -> int:
        """Number of 0.1 s steps in the time limit."""
        return round(self.time_limit_s / 0.1)


def obstacle_geometry(obstacles: tuple[Obstacle, ...]) -> ObstacleGeometry:
    """Circles and polygons as one :class:`ObstacleGeometry` (circles, then polygons, in order)."""
    circles = [(o.center, o.radius) for o in obstacles if isinstance(o, CircleObstacle)]
    polys = [np.array(o.vertices) for o in obstacles if isinstance(o, PolygonObstacle)]
    return ObstacleGeometry.build(circles, polys)


def available_scenarios() -> list[str]:
    """Names of the built-in scenarios (files in ``envs/scenarios``)."""
    folder = resources.files("envs") / "scenarios"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def load_scenario(name_or_path: str | Path | Scenario, /, **overrides: Any) -> Scenario:
    """Load a built-in scenario by name, a user TOML file by path, or re-validate a Scenario.

    ``overrides`` replace top-level fields (``num_robots=8``, ``time_limit_s=30.0``); a mapping
    given for ``sampling`` or ``reward`` is merged into the file's table. ``None`` values are
    ignored.

    Raises:
        ValueError: unknown name (the message lists the available ones), unreadable file, or an
            invalid field (the message names the field and the problem).
    """
    if isinstance(name_or_path, Scenario):
        raw, source = copy.deepcopy(name_or_path.raw), name_or_path.name
    else:
        raw, source = _read(name_or_path)
    for key, value in overrides.items():
        if value is None:
            continue
        if key not in _TOP_KEYS:
            raise ValueError(
                f"scenario override {key!r}: unknown field; valid fields: {sorted(_TOP_KEYS)}"
            )
        if isinstance(value, RewardConfig):
            value = {f: getattr(value, f) for f in RewardConfig.__dataclass_fields__}
        if isinstance(value, Mapping) and isinstance(raw.get(key), Mapping):
            raw[key] = {**raw[key], **value}
        else:
            raw[key] = value
    try:
        return _validate(raw)
    except ValueError as exc:
        raise ValueError(f"scenario {source}: {exc}") from None


def _read(name_or_path: str | Path) -> tuple[dict[str, Any], str]:
    text = str(name_or_path)
    is_path = isinstance(name_or_path, Path) or text.endswith(".toml") or "/" in text
    if is_path:
        path = Path(name_or_path)
        if path.is_dir():
            raise ValueError(f"scenario file {path} is a directory")
        if not path.is_file():
            raise ValueError(f"scenario file {path} does not exist")
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise ValueError(f"scenario file {path}: cannot be read: {exc}") from None
        source = str(path)
    else:
        names = available_scenarios()
        if text not in names:
            raise ValueError(f"unknown scenario {text!r}; available: {', '.join(names)}")
        data = (resources.files("envs") / "scenarios" / f"{text}.toml").read_bytes()
        source = repr(text)
    try:
        return tomllib.loads(data.decode()), source
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"scenario {source}: not valid TOML: {exc}") from None


def _number(raw: Mapping[str, Any], key: str, where: str, *, positive: bool = True) -> float:
    if key not in raw:
        raise ValueError(f"field {where}{key!r}: missing")
    value = raw[key]
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"field {where}{key!r}: expected a finite number, got {value!r}")
    if positive and value <= 0:
        raise ValueError(f"field {where}{key!r}: must be > 0, got {value!r}")
    if not positive and value < 0:
        raise ValueError(f"field {where}{key!r}: must be >= 0, got {value!r}")
    return float(value)


def _point(value: Any, where: str) -> tuple[float, float]:
    ok = isinstance(value, list | tuple) and len(value) == 2
    ok = ok and all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
    if not ok or not all(math.isfinite(v) for v in value):
        raise ValueError(f"field {where}: expected [x, y] (two finite numbers), got {value!r}")
    return float(value[0]), float(value[1])


def _validate(raw: dict[str, Any]) -> Scenario:
    unknown = sorted(set(raw) - _TOP_KEYS)
    if unknown:
        raise ValueError(f"unknown field(s) {unknown}; valid fields: {sorted(_TOP_KEYS)}")
    for key in ("name", "num_robots", "arena_size", "time_limit_s"):
        if key not in raw:
            raise ValueError(f"field {key!r}: missing")
    name = raw["name"]
    if not isinstance(name, str) or not name:
        raise ValueError(f"field 'name': expected a non-empty string, got {name!r}")
    description = raw.get("description", "")
    if not isinstance(description, str):
        raise ValueError(f"field 'description': expected a string, got {description!r}")
    num = raw["num_robots"]
    if isinstance(num, bool) or not isinstance(num, int) or not 1 <= num <= MAX_ROBOTS:
        raise ValueError(
            f"field 'num_robots': expected an integer from 1 to {MAX_ROBOTS}, got {num!r}"
        )
    radius = _number({"robot_radius": 0.2, **raw}, "robot_radius", "")
    arena = _point(raw["arena_size"], "'arena_size'")
    if min(arena) <= 0:
        raise ValueError(f"field 'arena_size': both sides must be > 0, got {list(arena)}")
    time_limit = _number(raw, "time_limit_s", "")
    tolerance = _number({"goal_tolerance_m": 0.2, **raw}, "goal_tolerance_m", "")

    obstacles_raw = raw.get("obstacles", [])
    if not isinstance(obstacles_raw, list):
        raise ValueError("field 'obstacles': expected an array of tables")
    obstacles = tuple(_obstacle(o, k, arena) for k, o in enumerate(obstacles_raw))

    sampling_raw = raw.get("sampling", {})
    if not isinstance(sampling_raw, Mapping):
        raise ValueError("field 'sampling': expected a table")
    sampling = _sampling(sampling_raw, arena, num, radius, obstacle_geometry(obstacles))

    random_obstacles = None
    if "random_obstacles" in raw:
        random_obstacles = _random_obstacles(raw["random_obstacles"], arena)
        if sampling.mode == "circle":
            raise ValueError(
                "field 'random_obstacles': not available with sampling.mode = 'circle' (the "
                "circle layout is drawn after the obstacles and could land on one)"
            )

    random_wall = None
    if "random_wall" in raw:
        random_wall = _random_wall(raw["random_wall"], arena)
        if sampling.mode != "random":
            raise ValueError(
                f"field 'random_wall': only available with sampling.mode = 'random', not "
                f"{sampling.mode!r} (the wall could land on a fixed or circle position)"
            )

    reward_raw = raw.get("reward", {})
    if not isinstance(reward_raw, Mapping):
        raise ValueError("field 'reward': expected a table")
    reward = RewardConfig().updated(reward_raw)

    return Scenario(
        name=name,
        description=description,
        num_robots=num,
        robot_radius=radius,
        arena_size=arena,
        time_limit_s=time_limit,
        goal_tolerance_m=tolerance,
        obstacles=obstacles,
        random_obstacles=random_obstacles,
        random_wall=random_wall,
        sampling=sampling,
        reward=reward,
        raw=copy.deepcopy(raw),
    )


def _obstacle(raw: Any, k: int, arena: tuple[float, float]) -> Obstacle:
    where = f"obstacles[{k}]."
    if not isinstance(raw, Mapping):
        raise ValueError(f"field 'obstacles[{k}]': expected a table, got {raw!r}")
    kind = raw.get("type")
    allowed = {"circle": {"center", "radius"}, "polygon": {"vertices"}, "box": {"center", "size"}}
    if kind not in allowed:
        raise ValueError(f"field {where}'type': expected one of {sorted(allowed)}, got {kind!r}")
    optional = {"angle"} if kind == "box" else set()
    unknown = sorted(set(raw) - allowed[kind] - optional - {"type"})
    if unknown:
        raise ValueError(f"field {where[:-1]}: unknown key(s) {unknown} for type {kind!r}")
    for key in allowed[kind]:
        if key not in raw:
            raise ValueError(f"field {where}{key!r}: missing")
    w, h = arena
    if kind == "circle":
        center = _point(raw["center"], f"{where}'center'")
        r = _number(raw, "radius", where)
        lo = min(center[0] - r, center[1] - r)
        if lo < 0 or center[0] + r > w or center[1] + r > h:
            raise ValueError(f"field {where[:-1]}: circle at {center} r={r} is outside the arena")
        return CircleObstacle(center, r)
    if kind == "box":
        cx, cy = _point(raw["center"], f"{where}'center'")
        sx, sy = _point(raw["size"], f"{where}'size'")
        if sx <= 0 or sy <= 0:
            raise ValueError(f"field {where}'size': must be > 0, got {[sx, sy]}")
        angle = raw.get("angle", 0.0)
        if (
            isinstance(angle, bool)
            or not isinstance(angle, int | float)
            or not math.isfinite(angle)
        ):
            raise ValueError(f"field {where}'angle': expected a finite number, got {angle!r}")
        verts = box_vertices((cx, cy), (sx, sy), angle)
    else:
        vertices = raw["vertices"]
        if not isinstance(vertices, list) or len(vertices) < 3:
            raise ValueError(f"field {where}'vertices': expected >= 3 points, got {vertices!r}")
        verts = np.array([_point(v, f"{where}'vertices'[{i}]") for i, v in enumerate(vertices)])
        if polygon_area(verts) < 0:
            verts = verts[::-1].copy()
        if not is_convex_ccw(verts):
            raise ValueError(f"field {where}'vertices': polygon must be convex and non-degenerate")
    if np.any(verts < -1e-9) or np.any(verts[:, 0] > w + 1e-9) or np.any(verts[:, 1] > h + 1e-9):
        raise ValueError(f"field {where[:-1]}: {kind} is outside the arena [0, {w}] x [0, {h}]")
    return PolygonObstacle(tuple((float(x), float(y)) for x, y in verts))


def _value_range(raw: Mapping[str, Any], key: str, where: str) -> tuple[float, float]:
    """A ``[min, max]`` pair (m) of finite numbers with ``0 < min <= max``."""
    value = raw[key]
    ok = isinstance(value, list) and len(value) == 2
    ok = ok and all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
    if not ok or not all(math.isfinite(v) for v in value) or not 0 < value[0] <= value[1]:
        raise ValueError(
            f"field '{where}{key}': expected [min, max] (m), finite with 0 < min <= max, "
            f"got {value!r}"
        )
    return float(value[0]), float(value[1])


def _random_obstacles(raw: Any, arena: tuple[float, float]) -> RandomObstacleConfig:
    """Validated ``[random_obstacles]`` table."""
    where = "random_obstacles."
    if not isinstance(raw, Mapping):
        raise ValueError(f"field 'random_obstacles': expected a table, got {raw!r}")
    valid = {"count", *_RANDOM_OBSTACLE_DEFAULTS}
    unknown = sorted(set(raw) - valid)
    if unknown:
        raise ValueError(
            f"field 'random_obstacles': unknown key(s) {unknown}; valid keys: {sorted(valid)}"
        )
    if "count" not in raw:
        raise ValueError("field 'random_obstacles.count': missing")
    merged = {**_RANDOM_OBSTACLE_DEFAULTS, **raw}
    bounds = _int_range(merged, "count", where, 0)
    types = _distinct_names(merged, "types", where, RANDOM_OBSTACLE_TYPES)
    radius_range = _value_range(merged, "radius_range", where)
    side_range = _value_range(merged, "side_range", where)
    clearance = merged["clearance"]
    if (
        isinstance(clearance, bool)
        or not isinstance(clearance, int | float)
        or not math.isfinite(clearance)
        or clearance < 0
    ):
        raise ValueError(
            f"field 'random_obstacles.clearance': expected a finite number >= 0 (m), "
            f"got {clearance!r}"
        )
    tries = merged["max_tries"]
    if isinstance(tries, bool) or not isinstance(tries, int) or tries < 1:
        raise ValueError(
            f"field 'random_obstacles.max_tries': expected an integer >= 1, got {tries!r}"
        )
    room = min(arena)
    if "circle" in types and 2.0 * (radius_range[1] + clearance) > room:
        raise ValueError(
            f"field 'random_obstacles.radius_range': a circle of radius {radius_range[1]} m with "
            f"clearance {clearance} m does not fit in the arena {list(arena)}"
        )
    if "box" in types and math.sqrt(2.0) * side_range[1] + 2.0 * clearance > room:
        raise ValueError(
            f"field 'random_obstacles.side_range': a turned box of side {side_range[1]} m with "
            f"clearance {clearance} m does not fit in the arena {list(arena)}"
        )
    return RandomObstacleConfig(
        count=bounds,
        types=tuple(types),
        radius_range=radius_range,
        side_range=side_range,
        clearance=float(clearance),
        max_tries=tries,
    )


def _int_range(merged: Mapping[str, Any], key: str, where: str, least: int) -> tuple[int, int]:
    """``[min, max]`` (or one integer) of integers ``least <= min <= max``."""
    value = merged[key]
    bounds = value if isinstance(value, list) else [value, value]
    is_int = [isinstance(v, int) and not isinstance(v, bool) for v in bounds]
    if len(bounds) != 2 or not all(is_int) or not least <= bounds[0] <= bounds[1]:
        raise ValueError(
            f"field '{where}{key}': expected an integer >= {least} or [min, max] with integers "
            f"{least} <= min <= max, got {value!r}"
        )
    return bounds[0], bounds[1]


def _distinct_names(
    merged: Mapping[str, Any], key: str, where: str, allowed: tuple[str, ...]
) -> list[str]:
    """A non-empty list of distinct names out of ``allowed``."""
    names = merged[key]
    known = isinstance(names, list) and all(n in allowed for n in names)
    if not known or not names or len(set(names)) != len(names):
        raise ValueError(
            f"field '{where}{key}': expected distinct names out of {list(allowed)}, at least "
            f"one, got {names!r}"
        )
    return names


def _random_wall(raw: Any, arena: tuple[float, float]) -> RandomWallConfig:
    """Validated ``[random_wall]`` table."""
    where = "random_wall."
    if not isinstance(raw, Mapping):
        raise ValueError(f"field 'random_wall': expected a table, got {raw!r}")
    unknown = sorted(set(raw) - set(_RANDOM_WALL_DEFAULTS))
    if unknown:
        raise ValueError(
            f"field 'random_wall': unknown key(s) {unknown}; valid keys: "
            f"{sorted(_RANDOM_WALL_DEFAULTS)}"
        )
    merged = {**_RANDOM_WALL_DEFAULTS, **raw}
    probability = merged["probability"]
    if (
        isinstance(probability, bool)
        or not isinstance(probability, int | float)
        or not 0.0 <= probability <= 1.0
    ):
        raise ValueError(
            f"field 'random_wall.probability': expected a number in [0, 1], got {probability!r}"
        )
    orientations = _distinct_names(merged, "orientations", where, WALL_ORIENTATIONS)
    position = _value_range(merged, "position_range", where)
    if position[1] >= 1.0:
        raise ValueError(
            f"field 'random_wall.position_range': expected fractions of the arena side in "
            f"(0, 1), got {merged['position_range']!r}"
        )
    thickness = _value_range(merged, "thickness_range", where)
    doors = _int_range(merged, "doors", where, 1)
    width = _value_range(merged, "door_width_range", where)
    for orientation in orientations:
        length, across = arena if orientation == "horizontal" else arena[::-1]
        room = min(position[0], 1.0 - position[1]) * across - thickness[1] / 2.0
        if room < WALL_ROOM_M:
            raise ValueError(
                f"field 'random_wall.thickness_range': a {orientation} wall {thickness[1]} m "
                f"thick within position_range {list(position)} leaves {room:.2f} m to the arena "
                f"wall, less than {WALL_ROOM_M} m"
            )
        section = length / doors[1]
        if width[1] + 2.0 * DOOR_POST_M > section:
            raise ValueError(
                f"field 'random_wall.door_width_range': a {width[1]} m door with "
                f"{DOOR_POST_M} m of wall at both ends does not fit the {section:.2f} m "
                f"section of a {orientation} wall with {doors[1]} doors"
            )
    return RandomWallConfig(
        probability=float(probability),
        orientations=tuple(orientations),
        position_range=position,
        thickness_range=thickness,
        doors=doors,
        door_width_range=width,
    )


@dataclass(frozen=True)
class _Scene:
    """What a fixed start or goal must fit in: the arena, the robots and the obstacles."""

    arena: tuple[float, float]  # (width, height), m
    num_robots: int
    robot_radius: float  # m
    geometry: ObstacleGeometry  # the scenario's fixed obstacles


def _sampling(
    raw: Mapping[str, Any],
    arena: tuple[float, float],
    num_robots: int,
    robot_radius: float,
    geometry: ObstacleGeometry,
) -> SamplingConfig:
    """The validated ``[sampling]`` table ``raw`` (defaults filled in) of a scenario."""
    merged, values = _sampling_values(raw)
    center = values.pop("center")
    heading = merged["heading"]
    fixed: dict[str, Any] = dict.fromkeys(_FIXED_KEYS)
    if merged["mode"] == "fixed":
        scene = _Scene(arena, num_robots, robot_radius, geometry)
        fixed, heading = _fixed_sampling(raw, merged, values, scene)
    else:
        given = [k for k in _FIXED_KEYS if merged[k] is not None]
        if given:
            raise ValueError(
                f"field 'sampling.{given[0]}': only allowed with mode = 'fixed' "
                f"(mode is {merged['mode']!r})"
            )
    regions = _regions(merged, arena, robot_radius + values["wall_clearance"])
    return SamplingConfig(
        mode=merged["mode"],
        heading=heading,
        max_tries=merged["max_tries"],
        center=center,
        random_rotation=merged["random_rotation"],
        **values,
        **fixed,
        **regions,
    )


def _regions(
    merged: Mapping[str, Any], arena: tuple[float, float], margin: float
) -> dict[str, tuple[Region, ...] | None]:
    """The checked ``start_regions`` and ``goal_regions`` of ``merged`` (both or neither; mode
    "random" only; as many of each, every one a rectangle ``[[x_min, y_min], [x_max, y_max]]``
    that keeps room for a robot inside the walls, ``margin`` = robot radius + wall clearance)."""
    given = [k for k in _REGION_KEYS if merged[k] is not None]
    if not given:
        return dict.fromkeys(_REGION_KEYS)
    if merged["mode"] != "random":
        raise ValueError(
            f"field 'sampling.{given[0]}': only allowed with mode = 'random' "
            f"(mode is {merged['mode']!r})"
        )
    if len(given) == 1:
        other = next(k for k in _REGION_KEYS if k not in given)
        raise ValueError(f"field 'sampling.{other}': missing (required with 'sampling.{given[0]}')")
    out: dict[str, tuple[Region, ...] | None] = {}
    for key in _REGION_KEYS:
        value = merged[key]
        where = f"'sampling.{key}'"
        if not isinstance(value, list) or not value:
            raise ValueError(
                f"field {where}: expected a non-empty list of rectangles, got {value!r}"
            )
        regions = []
        for i, region in enumerate(value):
            if not isinstance(region, list) or len(region) != 2:
                raise ValueError(
                    f"field {where}[{i}]: expected [[x_min, y_min], [x_max, y_max]], got {region!r}"
                )
            low, high = (_point(p, f"{where}[{i}]") for p in region)
            if not (low[0] < high[0] and low[1] < high[1]):
                raise ValueError(
                    f"field {where}[{i}]: expected x_min < x_max and y_min < y_max, got "
                    f"{[list(low), list(high)]}"
                )
            if not (max(low[0], margin) < min(high[0], arena[0] - margin)
                    and max(low[1], margin) < min(high[1], arena[1] - margin)):  # fmt: skip
                raise ValueError(
                    f"field {where}[{i}]: {[list(low), list(high)]} leaves no room for a robot "
                    f"inside the walls of [0, {arena[0]}] x [0, {arena[1]}] (robot_radius + "
                    f"sampling.wall_clearance = {margin:.3f} m from them)"
                )
            regions.append((low, high))
        out[key] = tuple(regions)
    if len(out["start_regions"]) != len(out["goal_regions"]):  # type: ignore[arg-type]
        raise ValueError(
            "field 'sampling.goal_regions': expected as many rectangles as "
            f"'sampling.start_regions' ({len(out['start_regions'])}), got "  # type: ignore[arg-type]
            f"{len(out['goal_regions'])}"  # type: ignore[arg-type]
        )
    return out


def _sampling_values(raw: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """``raw`` merged with the defaults, its keys, mode, heading, max_tries and
    random_rotation checked; and its checked numbers (m) and ``center`` (a point or None)."""
    unknown = sorted(set(raw) - set(_SAMPLING_DEFAULTS))
    if unknown:
        raise ValueError(
            f"field 'sampling': unknown key(s) {unknown}; valid keys: {sorted(_SAMPLING_DEFAULTS)}"
        )
    merged = {**_SAMPLING_DEFAULTS, **raw}
    if merged["mode"] not in ("random", "circle", "fixed"):
        raise ValueError(
            f"field 'sampling.mode': expected 'random', 'circle' or 'fixed', got {merged['mode']!r}"
        )
    if merged["heading"] not in ("random", "goal"):
        raise ValueError(
            f"field 'sampling.heading': expected 'random' or 'goal', got {merged['heading']!r}"
        )
    values = {}
    for key in (
        "min_start_separation",
        "min_goal_separation",
        "min_start_goal_distance",
        "obstacle_clearance",
        "wall_clearance",
    ):
        values[key] = _number(merged, key, "sampling.", positive=False)
    values["radius"] = _number(merged, "radius", "sampling.")
    tries = merged["max_tries"]
    if isinstance(tries, bool) or not isinstance(tries, int) or tries < 1:
        raise ValueError(f"field 'sampling.max_tries': expected an integer >= 1, got {tries!r}")
    center = merged["center"]
    if center is not None:
        center = _point(center, "'sampling.center'")
    if not isinstance(merged["random_rotation"], bool):
        raise ValueError(
            "field 'sampling.random_rotation': expected true/false, "
            f"got {merged['random_rotation']!r}"
        )
    return merged, values | {"center": center}


def _fixed_sampling(
    raw: Mapping[str, Any], merged: dict[str, Any], values: dict[str, Any], scene: _Scene
) -> tuple[dict[str, Any], str]:
    """Mode "fixed": the checked starts, goals and (optional) headings of ``merged``, and the
    heading rule ("fixed" when headings are given, else ``merged["heading"]``)."""
    fixed: dict[str, Any] = dict.fromkeys(_FIXED_KEYS)
    heading = merged["heading"]
    for key in ("starts", "goals"):
        if merged[key] is None:
            raise ValueError(f"field 'sampling.{key}': missing (required with mode = 'fixed')")
        fixed[key] = _placements(
            merged[key], key, scene, values["wall_clearance"], values["obstacle_clearance"]
        )
    _check_start_gaps(fixed["starts"], scene.robot_radius)
    if merged["headings"] is not None:
        if raw.get("heading") is not None:
            raise ValueError(
                "field 'sampling.heading': leave it out when 'sampling.headings' is given"
            )
        fixed["headings"] = _headings(merged["headings"], scene.num_robots)
        heading = "fixed"
    return fixed, heading


def _placements(
    value: Any,
    key: str,
    scene: _Scene,
    wall_clearance: float,
    obstacle_clearance: float,
) -> tuple[tuple[float, float], ...]:
    """Validated fixed ``sampling.starts`` / ``sampling.goals``: one free point per robot."""
    arena, num_robots, robot_radius = scene.arena, scene.num_robots, scene.robot_radius
    where = f"'sampling.{key}'"
    if not isinstance(value, list) or len(value) != num_robots:
        count = len(value) if isinstance(value, list) else value
        raise ValueError(
            f"field {where}: expected {num_robots} points [x, y] (one per robot, num_robots = "
            f"{num_robots}), got {count!r}"
        )
    points = tuple(_point(v, f"{where}[{i}]") for i, v in enumerate(value))
    array = np.array(points)
    walls = wall_distance(array, arena)
    obstacles = scene.geometry.signed_distance(array)
    for i, p in enumerate(points):
        need = robot_radius + wall_clearance
        if walls[i] < need:
            raise ValueError(
                f"field {where}[{i}]: {list(p)} is {walls[i]:.3f} m from the arena walls "
                f"(negative: outside [0, {arena[0]}] x [0, {arena[1]}]); needs >= {need:.3f} m "
                "(robot_radius + sampling.wall_clearance)"
            )
        need = robot_radius + obstacle_clearance
        if obstacles[i] < need:
            raise ValueError(
                f"field {where}[{i}]: {list(p)} is {obstacles[i]:.3f} m from the nearest obstacle "
                f"(negative: inside it); needs >= {need:.3f} m "
                "(robot_radius + sampling.obstacle_clearance)"
            )
    return points


def _check_start_gaps(starts: tuple[tuple[float, float], ...], robot_radius: float) -> None:
    """Fixed starts must leave every pair of robot discs apart (centre gap > 2 radii)."""
    array = np.array(starts)
    gaps = np.linalg.norm(array[:, None] - array[None], axis=-1)
    gaps[np.diag_indices(len(array))] = np.inf
    i, j = np.unravel_index(np.argmin(gaps), gaps.shape)
    if gaps[i, j] <= 2.0 * robot_radius:
        i, j = sorted((int(i), int(j)))
        raise ValueError(
            f"field 'sampling.starts': robots {i} and {j} start {gaps[i, j]:.3f} m apart "
            f"(centre to centre); robots of robot_radius {robot_radius} m need more than "
            f"{2.0 * robot_radius:.3f} m"
        )


def _headings(value: Any, num_robots: int) -> tuple[float, ...]:
    """Validated fixed ``sampling.headings``: one finite angle (rad) per robot."""
    ok = isinstance(value, list) and len(value) == num_robots
    ok = ok and all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
    if not ok or not all(math.isfinite(v) for v in value):
        raise ValueError(
            f"field 'sampling.headings': expected {num_robots} finite numbers (rad, one per "
            f"robot, num_robots = {num_robots}), got {value!r}"
        )
    return tuple(float(v) for v in value)
