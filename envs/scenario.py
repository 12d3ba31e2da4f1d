"""Scenarios as data: TOML files describing the arena, obstacles, robots and task.

A scenario file (see ``envs/scenarios/*.toml``) has these fields; units are SI, positions are in
the world frame (x east, y north, metres), the arena spans ``[0, w] x [0, h]`` with walls on its
border:

- ``name`` (str), ``description`` (str, optional)
- ``num_robots`` (int >= 1), ``robot_radius`` (m, optional, default 0.2)
- ``arena_size = [w, h]`` (m)
- ``time_limit_s`` (s): the episode is truncated when the time reaches it
- ``goal_tolerance_m`` (m, default 0.2): a robot has arrived when the distance from its centre to
  its goal is at most this
- ``[[obstacles]]``: ``type = "circle"`` with ``center = [x, y]``, ``radius``;
  ``type = "polygon"`` with convex ``vertices = [[x, y], ...]`` (either orientation, stored CCW);
  ``type = "box"`` with ``center``, ``size = [sx, sy]`` and optional ``angle`` (rad, CCW)
- ``[sampling]``: ``mode = "random"`` (rejection sampling) with ``min_start_separation``,
  ``min_goal_separation`` (centre-to-centre, m), ``min_start_goal_distance`` (m),
  ``obstacle_clearance`` and ``wall_clearance`` (gap between the robot's edge and the obstacle /
  wall, m), ``max_tries``; or ``mode = "circle"`` (robots evenly spaced on a circle, each goal
  diametrically opposite) with ``radius`` (m), optional ``center`` (default the arena centre) and
  ``random_rotation`` (bool: rotate the layout by a random angle). ``heading`` is ``"random"``
  or ``"goal"`` (initial heading towards the goal).
- ``[reward]``: overrides of :class:`envs.reward.RewardConfig`.
"""

from __future__ import annotations

import copy
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from envs.geometry import ObstacleGeometry, is_convex_ccw, polygon_area, wall_distance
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
}


@dataclass(frozen=True)
class CircleObstacle:
    """Static disc: ``center`` (x, y) in m (world frame) and ``radius`` in m."""

    center: tuple[float, float]
    radius: float


@dataclass(frozen=True)
class PolygonObstacle:
    """Static convex polygon: ``vertices`` ((x, y), ...) in m, world frame, counter-clockwise."""

    vertices: tuple[tuple[float, float], ...]


@dataclass(frozen=True)
class SamplingConfig:
    """How starts and goals are drawn (see the module docstring for each field)."""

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
    obstacles: tuple[CircleObstacle | PolygonObstacle, ...]
    sampling: SamplingConfig
    reward: RewardConfig
    raw: dict[str, Any] = field(repr=False, compare=False)

    @property
    def geometry(self) -> ObstacleGeometry:
        """The static obstacles as arrays for distance queries."""
        circles = [(o.center, o.radius) for o in self.obstacles if isinstance(o, CircleObstacle)]
        polys = [np.array(o.vertices) for o in self.obstacles if isinstance(o, PolygonObstacle)]
        return ObstacleGeometry.build(circles, polys)

    @property
    def max_steps(self) -> int:
        """Number of 0.1 s steps in the time limit."""
        return round(self.time_limit_s / 0.1)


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
        if not path.is_file():
            raise ValueError(f"scenario file {path} does not exist")
        data = path.read_bytes()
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
    if isinstance(num, bool) or not isinstance(num, int) or num < 1:
        raise ValueError(f"field 'num_robots': expected an integer >= 1, got {num!r}")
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
    sampling = _sampling(sampling_raw, arena)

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
        sampling=sampling,
        reward=reward,
        raw=copy.deepcopy(raw),
    )


def _obstacle(raw: Any, k: int, arena: tuple[float, float]) -> CircleObstacle | PolygonObstacle:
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
        c, s = math.cos(angle), math.sin(angle)
        local = np.array([[-sx, -sy], [sx, -sy], [sx, sy], [-sx, sy]]) / 2.0
        verts = local @ np.array([[c, s], [-s, c]]) + np.array([cx, cy])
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


def _sampling(raw: Mapping[str, Any], arena: tuple[float, float]) -> SamplingConfig:
    unknown = sorted(set(raw) - set(_SAMPLING_DEFAULTS))
    if unknown:
        raise ValueError(
            f"field 'sampling': unknown key(s) {unknown}; valid keys: {sorted(_SAMPLING_DEFAULTS)}"
        )
    merged = {**_SAMPLING_DEFAULTS, **raw}
    if merged["mode"] not in ("random", "circle"):
        raise ValueError(
            f"field 'sampling.mode': expected 'random' or 'circle', got {merged['mode']!r}"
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
    return SamplingConfig(
        mode=merged["mode"],
        heading=merged["heading"],
        max_tries=tries,
        center=center,
        random_rotation=merged["random_rotation"],
        **values,
    )


def sample_starts_goals(
    scenario: Scenario, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Draw start positions [N, 2], start headings [N] (rad) and goals [N, 2] (world frame, m).

    Randomness comes only from ``rng``. ``random`` mode uses rejection sampling; it raises
    RuntimeError when ``sampling.max_tries`` candidates per robot do not suffice.
    """
    s = scenario.sampling
    n = scenario.num_robots
    if s.mode == "circle":
        starts, goals = _circle_layout(scenario, rng)
    else:
        geometry = scenario.geometry
        starts = _rejection(scenario, geometry, rng, None, s.min_start_separation, "start")
        goals = _rejection(scenario, geometry, rng, starts, s.min_goal_separation, "goal")
    if s.heading == "goal":
        delta = goals - starts
        headings = np.arctan2(delta[:, 1], delta[:, 0])
    else:
        headings = rng.uniform(-np.pi, np.pi, size=n)
    return starts, headings, goals


def _circle_layout(scenario: Scenario, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    s = scenario.sampling
    n = scenario.num_robots
    w, h = scenario.arena_size
    center = np.array(s.center if s.center is not None else (w / 2.0, h / 2.0))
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
    clear = scenario.geometry.signed_distance(np.concatenate([starts, goals]))
    if np.any(clear < scenario.robot_radius + s.obstacle_clearance):
        raise RuntimeError(f"scenario {scenario.name}: a circle position lies too near an obstacle")
    return starts, goals


def _rejection(
    scenario: Scenario,
    geometry: ObstacleGeometry,
    rng: np.random.Generator,
    starts: np.ndarray | None,
    separation: float,
    what: str,
) -> np.ndarray:
    s = scenario.sampling
    n = scenario.num_robots
    r = scenario.robot_radius
    w, h = scenario.arena_size
    margin = r + s.wall_clearance
    if 2 * margin >= min(w, h):
        raise RuntimeError(f"scenario {scenario.name}: the arena is too small for a robot")
    batch = 256
    chosen = np.zeros((0, 2))
    for i in range(n):
        found = None
        for _ in range(math.ceil(s.max_tries / batch)):
            cand = rng.uniform([margin, margin], [w - margin, h - margin], size=(batch, 2))
            ok = geometry.signed_distance(cand) >= r + s.obstacle_clearance
            if len(chosen):
                gap = np.linalg.norm(cand[:, None] - chosen[None], axis=-1)
                ok &= np.all(gap >= separation, axis=1)
            if starts is not None:
                ok &= np.linalg.norm(cand - starts[i], axis=1) >= s.min_start_goal_distance
            hits = np.flatnonzero(ok)
            if len(hits):
                found = cand[hits[0]]
                break
        if found is None:
            raise RuntimeError(
                f"scenario {scenario.name}: could not place the {what} of robot {i} after "
                f"{s.max_tries} tries; relax sampling.min_{what}_separation, "
                "sampling.obstacle_clearance or sampling.min_start_goal_distance, "
                "or use fewer robots"
            )
        chosen = np.vstack([chosen, found])
    return chosen
