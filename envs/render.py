"""Rendering of the multi-robot simulator: fast RGB frames, episode videos and trajectory plots.

Frames are drawn with PIL's ``ImageDraw`` (a few milliseconds for a handful of robots; the
figures for 256 robots are in ``docs/scale.md``), never with matplotlib: the coordinates are
computed for all robots at once in numpy and every robot costs a fixed number of drawing calls
(one polyline for all its lidar rays, or for the outline of its scan in a swarm, one point list
for all the return dots of the frame), so the time grows with the pixels drawn rather than with
Python loops over beams.
matplotlib (headless ``Agg`` canvas, no pyplot state) is used only for the publication-style
trajectory figure of :func:`plot_trajectories` (the paper's Fig. 4).

World coordinates are metres, x east and y north; images have row 0 at the top, so the world's
y axis is flipped when drawing. The arena ``[0, width] x [0, height]`` is surrounded by a margin
of :data:`MARGIN_M` metres.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image, ImageDraw

from envs.files import atomic_path

__all__ = ["plot_core", "plot_trajectories", "render_frame", "robot_colour", "save_episode"]

MARGIN_M = 0.3
"""Blank border drawn around the arena, metres."""

_PALETTE = (
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (214, 39, 40),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (23, 190, 207),
    (188, 189, 34),
    (127, 127, 127),
)
_BACKGROUND = (255, 255, 255)
_ARENA_FILL = (248, 248, 248)
_WALL = (40, 40, 40)
_OBSTACLE = (110, 110, 110)
_LIDAR_RAY = (255, 190, 190)
_LIDAR_HIT = (220, 30, 30)
#: Beams in a frame up to which ``lidar_style="auto"`` draws rays (16 robots of 360 beams).
RAYS_MAX_BEAMS = 16 * 360
_COLLISION = (0, 0, 0)


def robot_colour(index: int) -> tuple[int, int, int]:
    """RGB colour (0-255) of robot ``index``, shared by frames and trajectory plots."""
    return _PALETTE[index % len(_PALETTE)]


def _is_circle(obstacle: Any) -> bool:
    return hasattr(obstacle, "radius") and hasattr(obstacle, "center")


class _Canvas:
    """World (m) -> pixel transform for an arena of ``arena_size`` (width, height) metres."""

    def __init__(self, arena_size: Sequence[float], pixels_per_metre: float) -> None:
        self.ppm = float(pixels_per_metre)
        width_m, height_m = float(arena_size[0]), float(arena_size[1])
        # Even pixel sizes keep every video codec (yuv420p) happy without resampling.
        self.width = 2 * int(np.ceil((width_m + 2 * MARGIN_M) * self.ppm / 2))
        self.height = 2 * int(np.ceil((height_m + 2 * MARGIN_M) * self.ppm / 2))
        self.height_m = height_m

    def px(self, points: np.ndarray) -> np.ndarray:
        """Pixel coordinates (column, row) of world points ``[..., 2]`` (m)."""
        points = np.asarray(points, dtype=float)
        col = (points[..., 0] + MARGIN_M) * self.ppm
        row = (self.height_m + MARGIN_M - points[..., 1]) * self.ppm
        return np.stack([col, row], axis=-1)

    def circle_box(self, center: Sequence[float], radius: float) -> list[float]:
        col, row = self.px(np.asarray(center, dtype=float))
        r = radius * self.ppm
        return [col - r, row - r, col + r, row + r]


def render_frame(
    core: Any,
    *,
    show_lidar: bool = False,
    show_trajectories: bool = True,
    pixels_per_metre: float = 50.0,
    lidar_style: str = "auto",
) -> np.ndarray:
    """Draw the current state of a ``NavCore`` as an RGB image.

    Draws the arena and its walls, the episode's obstacles (circles and polygons), each robot as a
    coloured disc of the robot radius with a black heading line, its goal as a circle outline of
    the same colour, optionally the lidar rays of the current scan (from
    ``core.last_scan_points``; beams with a return, range below the sensor's ``core.max_range``,
    end in a red dot) and the trajectories so far
    (``core.position_history``). Collided robots get a black cross; arrived robots are drawn
    lighter.

    Args:
        core: the simulator core (``envs.core.NavCore`` or any object with the same state
            attributes: ``scenario.arena_size``, ``obstacles`` (the current episode's, random
            ones included), ``positions``, ``headings``, ``goals``, ``radius``, ``arrived``,
            ``collided`` and, as used, ``last_scan_points``, ``last_scan_ranges``,
            ``max_range`` (m), ``position_history``).
        show_lidar: draw the lidar rays of the current scan.
        show_trajectories: draw each robot's path so far.
        pixels_per_metre: image scale, pixels per metre.
        lidar_style: ``"rays"``, every beam as a line from the robot to its end point;
            ``"outline"``, each robot's scan as the closed line through the end points of its
            beams, in the ray colour (the edge of what the lidar sees); ``"auto"`` (default),
            rays up to :data:`RAYS_MAX_BEAMS` beams in the frame, outlines above (the rays of a
            swarm are millions of pixels, and overlap into one pink sheet). ``ValueError``
            otherwise. The return dots are drawn in both styles.

    Returns:
        ``uint8`` array ``[H, W, 3]``; H and W are even.
    """
    canvas = _Canvas(core.scenario.arena_size, pixels_per_metre)
    image = Image.new("RGB", (canvas.width, canvas.height), _BACKGROUND)
    draw = ImageDraw.Draw(image)
    _draw_arena(draw, canvas, core)
    positions = np.asarray(core.positions, dtype=float)
    line_width = max(1, int(canvas.ppm / 25))
    if lidar_style not in ("auto", "rays", "outline"):
        raise ValueError(f"lidar_style must be 'auto', 'rays' or 'outline', got {lidar_style!r}")
    if show_lidar:
        if lidar_style == "auto":
            beams = np.shape(core.last_scan_ranges)
            lidar_style = "rays" if beams[0] * beams[1] <= RAYS_MAX_BEAMS else "outline"
        _draw_lidar(draw, canvas, core, positions, outline=lidar_style == "outline")
    if show_trajectories:
        _draw_trajectories(draw, canvas, np.asarray(core.position_history, dtype=float), line_width)
    _draw_robots(draw, canvas, core, positions, line_width)
    return np.asarray(image, dtype=np.uint8)


def _draw_arena(draw: ImageDraw.ImageDraw, canvas: _Canvas, core: Any) -> None:
    """The arena floor and its walls, then the episode's obstacles (circles and polygons)."""
    ppm = canvas.ppm
    width_m, height_m = core.scenario.arena_size
    corners = canvas.px(np.array([[0.0, height_m], [width_m, 0.0]]))
    draw.rectangle(
        [*corners[0], *corners[1]], fill=_ARENA_FILL, outline=_WALL, width=max(2, int(ppm / 20))
    )
    for obstacle in core.obstacles:
        if _is_circle(obstacle):
            draw.ellipse(canvas.circle_box(obstacle.center, obstacle.radius), fill=_OBSTACLE)
        else:
            vertices = canvas.px(np.asarray(obstacle.vertices, dtype=float))
            draw.polygon([tuple(v) for v in vertices], fill=_OBSTACLE)


def _draw_trajectories(
    draw: ImageDraw.ImageDraw, canvas: _Canvas, history: np.ndarray, line_width: int
) -> None:
    """Each robot's path so far, ``history [T+1, N, 2]`` (world frame, m), in its colour."""
    if history.shape[0] > 1:
        pixels = canvas.px(history)
        # A robot that stands still (done, or stopped by a filter) adds no new points.
        moved = np.concatenate(
            [np.ones((1, history.shape[1]), bool), np.any(np.diff(history, axis=0), -1)]
        )
        for n in range(history.shape[1]):
            path = pixels[moved[:, n], n]
            if len(path) > 1:
                draw.line(path.ravel().tolist(), fill=robot_colour(n), width=line_width)


def _draw_robots(
    draw: ImageDraw.ImageDraw, canvas: _Canvas, core: Any, positions: np.ndarray, line_width: int
) -> None:
    """Each robot at ``positions [N, 2]`` (m): its goal outline, its disc (lighter once
    arrived), a black heading line and, once collided, a cross."""
    headings = np.asarray(core.headings, dtype=float)
    goals = np.asarray(core.goals, dtype=float)
    radius = float(core.radius)
    arrived = np.asarray(core.arrived, dtype=bool)
    collided = np.asarray(core.collided, dtype=bool)
    # Every robot's pixel geometry at once (column, row): disc and goal boxes, heading tips.
    r_px = radius * canvas.ppm
    centres = canvas.px(positions)
    goal_px = canvas.px(goals)
    tips = canvas.px(positions + radius * np.stack([np.cos(headings), np.sin(headings)], -1))
    half = np.array([-r_px, -r_px, r_px, r_px])
    disc_boxes = (np.tile(centres, 2) + half).tolist()
    goal_boxes = (np.tile(goal_px, 2) + half).tolist()
    heading_lines = np.concatenate([centres, tips], axis=1).tolist()
    crosses = np.concatenate([centres - r_px, centres + r_px], axis=1)
    for n in range(positions.shape[0]):
        colour = robot_colour(n)
        draw.ellipse(goal_boxes[n], outline=colour, width=line_width + 1)
        fill = tuple(int(255 - 0.45 * (255 - c)) for c in colour) if arrived[n] else colour
        draw.ellipse(disc_boxes[n], fill=fill)
        draw.line(heading_lines[n], fill=(0, 0, 0), width=line_width + 1)
        if collided[n]:
            c0, r0, c1, r1 = crosses[n].tolist()
            draw.line([c0, r0, c1, r1], fill=_COLLISION, width=line_width + 1)
            draw.line([c0, r1, c1, r0], fill=_COLLISION, width=line_width + 1)


def _draw_lidar(
    draw: ImageDraw.ImageDraw, canvas: _Canvas, core: Any, positions: np.ndarray, *, outline: bool
) -> None:
    """The lidar rays of the current scan (or, with ``outline``, the closed line through their
    end points, one polygon outline per robot), light, and a dot at every return (range below
    ``core.max_range``; a miss reads exactly that, :mod:`envs.lidar`).

    One polyline per robot draws all its rays in one call, each ray once: origin, end of beam
    0, end of beam 1, origin, end of beam 2, end of beam 3, origin, ... (the short hops between
    the ends of two neighbouring beams are drawn too, in the same light colour). One point list
    draws all the return dots of the frame (a disc of ``ppm / 30`` px, at least 1 px, around the
    pixel of each return).
    """
    points = np.asarray(core.last_scan_points, dtype=float)
    ranges = np.asarray(core.last_scan_ranges, dtype=float)
    num_robots, num_beams = ranges.shape
    origins = canvas.px(positions)
    ends = canvas.px(points)  # [N, B, 2]
    if outline:
        outlines = ends.reshape(num_robots, -1).tolist()
        for n in range(num_robots):
            draw.polygon(outlines[n], outline=_LIDAR_RAY)
    else:
        pairs = -(-num_beams // 2)  # beams taken two by two, the last one alone when B is odd
        rays = np.empty((num_robots, pairs, 3, 2))
        rays[:, :, 0] = origins[:, None]
        rays[:, :, 1] = ends[:, 0::2]
        rays[:, : num_beams // 2, 2] = ends[:, 1::2]
        if num_beams % 2:
            rays[:, -1, 2] = origins
        rays = np.concatenate([rays.reshape(num_robots, -1, 2), origins[:, None]], axis=1)
        for n in range(num_robots):
            draw.line(rays[n].ravel().tolist(), fill=_LIDAR_RAY, width=1)
    hits = ends[ranges < float(core.max_range)]  # [P, 2]
    if len(hits):
        dot = max(1.0, canvas.ppm / 30)
        span = np.arange(-int(dot), int(dot) + 1)
        dc, dr = np.meshgrid(span, span)
        inside = dc**2 + dr**2 <= dot**2
        stencil = np.stack([dc[inside], dr[inside]], axis=-1)  # [D, 2] pixel offsets
        dots = np.floor(hits)[:, None] + stencil[None]
        draw.point(dots.reshape(-1).tolist(), fill=_LIDAR_HIT)


def save_episode(frames: Sequence[np.ndarray], path: str | os.PathLike, fps: float = 10.0) -> Path:
    """Write frames as an animated GIF (``.gif``) or an H.264 MP4 (``.mp4``), atomically.

    The file is written through :func:`envs.files.atomic_path`, so an interrupted call never
    leaves a truncated video behind. Frames are
    encoded one by one (no stacked copy of the episode in memory). GIF frames are reduced to a
    palette of at most 256 colours (exact for :func:`render_frame` output without lidar rays);
    MP4 uses imageio-ffmpeg's bundled ffmpeg, H.264 in yuv420p, odd sizes padded with white.

    Args:
        frames: ``uint8 [H, W, 3]`` images, all the same size (e.g. from :func:`render_frame`).
        path: output file; its suffix picks the format.
        fps: playback rate, frames per second (10 = real time at dt = 0.1 s).

    Returns:
        The written path.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise ValueError(f"unsupported video suffix {path.suffix!r}: use .gif or .mp4")
    if len(frames) == 0:
        raise ValueError("no frames to save")
    with atomic_path(path) as tmp:
        if suffix == ".gif":
            images = [
                Image.fromarray(np.asarray(f, dtype=np.uint8)).quantize(
                    colors=256, method=Image.Quantize.FASTOCTREE
                )
                for f in frames
            ]
            images[0].save(
                tmp,
                format="GIF",
                save_all=True,
                append_images=images[1:],
                duration=round(1000.0 / fps),
                loop=0,
            )
        else:
            import imageio.v2 as imageio

            with imageio.get_writer(
                tmp, format="FFMPEG", fps=fps, codec="libx264", macro_block_size=1
            ) as writer:
                for frame in frames:
                    frame = np.asarray(frame, dtype=np.uint8)
                    pad_h, pad_w = frame.shape[0] % 2, frame.shape[1] % 2
                    if pad_h or pad_w:
                        frame = np.pad(frame, ((0, pad_h), (0, pad_w), (0, 0)), constant_values=255)
                    writer.append_data(frame)
    return path


def plot_trajectories(
    positions: np.ndarray,
    goals: np.ndarray,
    obstacles: Sequence[Any],
    arena_size: Sequence[float],
    path: str | os.PathLike,
    *,
    title: str | None = None,
    collided: np.ndarray | None = None,
    radius: float = 0.2,
    dpi: int = 150,
) -> Path:
    """Plot robot trajectories like the paper's Fig. 4 and save the figure (PNG, PDF, SVG).

    Each robot's path is a coloured line from a start marker (square) to the end, its goal a
    circle of the same colour, obstacles grey, and the final position of a robot that collided a
    black cross. Written atomically.

    Args:
        positions: ``[T+1, N, 2]`` world positions over the episode, metres.
        goals: ``[N, 2]`` goal positions, metres.
        obstacles: scenario obstacles (``CircleObstacle`` with ``center`` and ``radius``,
            ``PolygonObstacle`` with ``vertices``), metres.
        arena_size: ``(width, height)`` of the arena, metres.
        path: output image file.
        title: figure title.
        collided: ``[N]`` bool, robots to mark with a collision cross.
        radius: robot radius (goal circles and start discs), metres.
        dpi: resolution of raster output.

    Returns:
        The written path.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    width_m, height_m = float(arena_size[0]), float(arena_size[1])
    fig = Figure(figsize=(5.0, 5.0 * height_m / max(width_m, 1e-9) + 0.3))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    _plot_arena(ax, obstacles, width_m, height_m)
    _plot_robots(ax, np.asarray(positions, dtype=float), np.asarray(goals, dtype=float), collided,
                 radius)  # fmt: skip
    ax.set_xlim(-MARGIN_M, width_m + MARGIN_M)
    ax.set_ylim(-MARGIN_M, height_m + MARGIN_M)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    if title:
        ax.set_title(title)
    fig.tight_layout()

    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format=path.suffix.lstrip(".") or "png")
    return path


def _plot_arena(ax: Any, obstacles: Sequence[Any], width_m: float, height_m: float) -> None:
    """The arena's border ``width_m x height_m`` (m) and the obstacles, on matplotlib ``ax``."""
    from matplotlib.patches import Circle, Polygon, Rectangle

    ax.add_patch(Rectangle((0.0, 0.0), width_m, height_m, fill=False, lw=2.0, ec="0.15"))
    for obstacle in obstacles:
        if _is_circle(obstacle):
            ax.add_patch(Circle(tuple(obstacle.center), obstacle.radius, fc="0.55", ec="none"))
        else:
            ax.add_patch(Polygon(np.asarray(obstacle.vertices), closed=True, fc="0.55", ec="none"))


def _plot_robots(
    ax: Any, positions: np.ndarray, goals: np.ndarray, collided: Any, radius: float
) -> None:
    """Each robot's path ``positions [T+1, N, 2]`` (m) from a start square, its goal
    ``goals [N, 2]`` (a circle of ``radius`` m and a star), and a cross at the end of the
    robots ``collided [N]`` (None: none), on matplotlib ``ax``."""
    from matplotlib.patches import Circle

    for n in range(positions.shape[1]):
        colour = np.array(robot_colour(n)) / 255.0
        ax.plot(positions[:, n, 0], positions[:, n, 1], color=colour, lw=1.6)
        ax.plot(*positions[0, n], marker="s", color=colour, ms=6)
        ax.add_patch(Circle(tuple(goals[n]), radius, fill=False, ec=colour, lw=1.8))
        ax.plot(*goals[n], marker="*", color=colour, ms=7)
        if collided is not None and bool(np.asarray(collided)[n]):
            ax.plot(*positions[-1, n], marker="x", color="k", ms=10, mew=2.5)


def plot_core(core: Any, path: str | os.PathLike, *, title: str | None = None) -> Path:
    """:func:`plot_trajectories` of the episode recorded in a ``NavCore`` so far (with that
    episode's obstacles, ``core.obstacles``)."""
    return plot_trajectories(
        core.position_history,
        core.goals,
        core.obstacles,
        core.scenario.arena_size,
        path,
        title=title,
        collided=core.collided,
        radius=float(core.radius),
    )
