r"""Deep world transition model (paper III-B, Fig. 2) and its :class:`cbfqp.world_model.WorldModel`.

Network (:class:`WorldNet`, sized for a CPU): the stacked ego-motion-compensated obstacle maps
``[N, K, 64, 64]`` (oldest first, all in the current robot frame) are split into *motion* (the
``K - 1`` differences of adjacent frames) and *content* (the last frame); each goes through its
own stride-2 conv encoder (64 -> 32), the two are fused with the current velocity (and, in
variant ``"a"``, the action) by a dilated conv at 32 x 32, and a head reads out 4 logits per
2 x 2 block of cells, rearranged (depth-to-space) into occupancy logits of the next scan **in the
current frame** (obstacle motion only; a residual on the last frame is the prior "nothing
moves").  Variant ``"a"`` also predicts the next velocity.  No layer runs at 64 x 64 (cheaper
on a CPU than a full-resolution decoder; docs/design.md).

Two ways for the action to enter, each its own class (both built and compared; see the README,
the bench and docs/design.md):

- ``"a"`` (the paper's way, :class:`ActionInputWorldModel`): the action is a network input; the
  predicted map is moved into the next robot frame by the exact ego-motion affine transform ``T``,
  the smooth barrier is taken there with the predicted next velocity, and ``T^-1`` brings it back
  onto the current grid.
  ``T^-1 o T`` is composed exactly: the next-frame map sampled at the image ``d' = R(-theta)(d -
  t)`` of current cell ``d`` is that cell's own predicted occupancy, so ``h_next(d) = barrier of
  p(d) at d'``.  ``resample=True`` instead resamples twice with a bilinear warp (the literal
  reading; torch's ``grid_sample`` has no forward-mode derivative, so gathers are used): it
  blends obstacle cells with free ones and biases the robot-level minimum of ``h_next`` upwards
  even with a perfect map (docs/design.md), so it is off by default.  ``d h_next / d a`` by
  forward-mode autograd (one dual pass over the batch stacked twice, tangents e_v and e_w).
- ``"b"`` (default, :class:`ActionFreeWorldModel`): the network never sees the action and runs
  once per step in ``prepare``. Its predicted occupancy ``p`` (current frame) is a set of obstacle
  points that move rigidly with the ego-motion, so ``h_next`` and its Jacobian are the quasi-static
  model's exact analytic formulas weighted by ``p`` (smooth barrier below); the next velocity is the
  action.

Smooth barrier over probabilities: ``h = q * min(f, r_max) + (1 - q) * r_max`` with
``f = r - v t_h x / r - r_min`` (eq. 6) and the saturated occupancy ``q = min(1, p / p_sat)``.
With ``p_sat = 1`` it is ``cbfqp.barrier.CostmapBarrier.values(..., soft=True)``, the expected
barrier of a cell occupied with probability ``p``; it is linear in ``q``, hence exactly eq. 6 on
binary maps for any ``p_sat``.  The default ``p_sat = 0.5`` counts a cell predicted more likely
occupied than not as fully occupied: the plain expectation is optimistic (a cell likely occupied
reads safer than it is; docs/design.md).
As in the quasi-static model, ``jacobian`` is that of the uncapped ``g = q f + (1 - q) r_max``
(``min(g, r_max) >= (1 - alpha) h`` iff ``g >= (1 - alpha) h``).

Cells free now but predicted occupied (``docs/conventions.md``), option ``reference``:

- ``"nearest"`` (default): the condition of such a cell compares against ``h`` of the nearest
  cell occupied now within ``match_radius`` (0.3 m: an obstacle moves <= 0.1 m a step), i.e. the
  same obstacle one step earlier; a cell with no occupied cell that close (a newly seen obstacle)
  keeps ``h = r_max`` and the slack absorbs it.  The returned ``h`` is this reference barrier.
- ``"raw"``: cell by cell, ``h = r_max`` for free-now cells; the slack absorbs the jump.
- ``"softmin"``: one robot-level row, smooth minimum ``h_s = r_max - tau log(1 + sum(exp((r_max -
  h) / tau) - 1))`` of ``h`` and of ``h_next`` (``tau = 0.02`` m), placed on the cell of the
  smallest ``h_next``.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch
from scipy import ndimage
from torch import nn
from torch.autograd import forward_ad
from torch.nn import functional as F

from cbfqp.barrier import CostmapBarrier, required_next
from cbfqp.config import FilterConfig
from cbfqp.specs import Choice, Int, Interval, Spec, validate_fields
from cbfqp.world_model import (
    BarrierPrediction,
    CellPrediction,
    QuasiStaticModel,
    QuasiStaticPrepared,
    cells_from_dense,
    floor_cells,
)
from envs.files import atomic_path, write_text_atomic
from models.checkpoint import (
    CheckpointError,
    check_checksum,
    check_finite,
    check_header,
    read_torch,
    tree_checksum,
)
from models.world.geometry import bilinear_sample, ego_motion_torch, smooth_barrier_torch

#: Checkpoint header written by :func:`save_checkpoint` and checked by :func:`load_checkpoint`.
CHECKPOINT_FORMAT = "cbfqp-world-model"
#: 3: adds ``checksum``, the SHA-256 of the weights (2 had none; such files are refused).
CHECKPOINT_VERSION = 3
#: Shipped checkpoint (``DeepWorldModel.load()`` with no path).
DEFAULT_CHECKPOINT = Path(__file__).resolve().parents[1] / "checkpoints" / "world_model.pt"
REFERENCES = ("nearest", "raw", "softmin")


@dataclass(frozen=True)
class NetConfig:
    """Architecture of :class:`WorldNet`.

    variant: ``"a"`` action is a network input (+ next-velocity head), ``"b"`` action-free.
    frames: K, stacked maps per observation.  height / width: grid cells.
    channels: base conv width (encoders c, fused 2c).
    A ValueError names a field out of range: ``NetConfig.frames must be an integer >= 2, got 1``.
    """

    variant: str = "b"
    frames: int = 4
    height: int = 64
    width: int = 64
    channels: int = 8

    def __post_init__(self) -> None:
        validate_fields(self, _NET_SPECS)
        for name in ("height", "width"):
            side = getattr(self, name)
            if side % 2:
                raise ValueError(f"NetConfig.{name} must be an even integer >= 2 cells, got {side}")


_NET_SPECS: Mapping[str, Spec] = {
    "variant": Choice(("a", "b")),
    "frames": Int(Interval(2)),
    "height": Int(Interval(2, unit="cells")),
    "width": Int(Interval(2, unit="cells")),
    "channels": Int(Interval(1)),
}
"""The check of each :class:`NetConfig` field (:mod:`cbfqp.specs`); the grid's sides are even
too (the head's 2 x 2 blocks)."""


class WorldNet(nn.Module):
    """Motion / content encoders, fusion with velocity (and action), head (module docstring)."""

    def __init__(self, config: NetConfig) -> None:
        super().__init__()
        self.config = config
        c, k = config.channels, config.frames
        n_cond = 4 if config.variant == "a" else 2
        # stride-2 6 x 6 encoders: each output sees the 3 x 3 neighbourhood of its 2 x 2 block
        self.motion = nn.Sequential(nn.Conv2d(k - 1, c, 6, 2, 2), nn.ReLU())
        self.content = nn.Sequential(nn.Conv2d(1, c, 6, 2, 2), nn.ReLU())
        self.cond = nn.Linear(n_cond, 2 * c)
        self.fuse = nn.Sequential(nn.Conv2d(2 * c, 2 * c, 3, 1, 2, dilation=2), nn.ReLU())
        self.head = nn.Conv2d(2 * c, 4, 3, 1, 1)  # 4 logits per 2 x 2 block
        self.prior = nn.Parameter(torch.tensor(4.0))  # logit scale of "the last frame stays"
        self.velocity_head = (
            nn.Sequential(nn.Linear(2 * c + 4, 32), nn.ReLU(), nn.Linear(32, 2))
            if config.variant == "a"
            else None
        )

    def forward(
        self, maps: torch.Tensor, velocity: torch.Tensor, action: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """maps [N, K, H, W] in [0, 1], velocity [N, 2] (m/s, rad/s), action [N, 2] (variant a).

        Returns next-scan occupancy logits [N, H, W] in the current frame and, for variant
        ``"a"``, the next velocity [N, 2] (action + a learned correction).
        """
        if (action is None) != (self.config.variant == "b"):
            raise ValueError(
                f"variant {self.config.variant!r}: action must be given iff variant 'a'"
            )
        last = maps[:, -1:]
        diffs = maps[:, 1:] - maps[:, :-1]
        cond_in = velocity if action is None else torch.cat([velocity, action], dim=1)
        feats = torch.cat([self.motion(diffs), self.content(last)], dim=1)
        fused = self.fuse(feats + self.cond(cond_in)[:, :, None, None])
        # NCHW before depth-to-space: pixel_shuffle is slow on channels-last (docs/design.md)
        logits = F.pixel_shuffle(self.head(fused).contiguous(), 2)[:, 0]
        logits = logits + self.prior * (2.0 * last[:, 0] - 1.0)
        if self.velocity_head is None:
            return logits, None
        pooled = fused.mean(dim=(2, 3))
        return logits, action + self.velocity_head(torch.cat([pooled, cond_in], dim=1))


# --------------------------------------------------------------------------- checkpoints
def save_checkpoint(
    path: str | Path,
    net: WorldNet,
    meta: dict[str, Any] | None = None,
    extra: dict[str, Any] | None = None,
) -> None:
    """Write ``{format, version, config, state_dict, checksum, meta, extra}`` atomically.

    ``checksum`` is the SHA-256 of the weights (:func:`models.checkpoint.tree_checksum`), checked by
    :func:`load_checkpoint`. Both files go through :func:`envs.files.atomic_path`. ``meta``
    (JSON-able: training config, metrics) is also written next to it as ``<path>.json`` when
    ``extra`` is None (``extra`` holds optimiser state etc. for resuming).
    """
    path = Path(path)
    state_dict = net.state_dict()
    blob = {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        "config": asdict(net.config),
        "state_dict": state_dict,
        "checksum": tree_checksum(state_dict),
        "meta": meta or {},
        "extra": extra or {},
    }
    with atomic_path(path) as tmp:
        torch.save(blob, tmp)
    if extra is None:
        side = json.dumps({"config": asdict(net.config), **(meta or {})}, indent=2)
        write_text_atomic(path.with_suffix(".json"), side)


def _checked_state_dict(path: Path, blob: dict[Any, Any]) -> dict[str, torch.Tensor]:
    """The blob's state dict after the checksum and finiteness checks (else CheckpointError)."""
    state_dict = blob.get("state_dict")
    if not (
        isinstance(state_dict, dict)
        and all(isinstance(k, str) and isinstance(t, torch.Tensor) for k, t in state_dict.items())
    ):
        raise CheckpointError(f"{path}: state_dict is not a dict of named tensors")
    check_checksum(path, blob.get("checksum"), state_dict, "the weights")
    check_finite(path, state_dict)
    return state_dict


def load_checkpoint(path: str | Path) -> tuple[WorldNet, dict[str, Any]]:
    """Load a checkpoint written by :func:`save_checkpoint`; returns (net in eval mode, blob).

    Raises :class:`CheckpointError` with the reason for a missing, unreadable or truncated file,
    a file that is not a checkpoint, another format version, weights whose SHA-256 differs from
    the stored checksum (corrupted bytes), a non-finite weight, or weights that do not fit the
    stored config.
    """
    path = Path(path)
    blob = read_torch(path, "world-model checkpoint")
    check_header(
        path, blob, CHECKPOINT_FORMAT, CHECKPOINT_VERSION, f"{CHECKPOINT_FORMAT!r} checkpoint",
        "retrain with `python -m models.world.train_world_model`",
    )  # fmt: skip
    state_dict = _checked_state_dict(path, blob)
    try:
        net = WorldNet(NetConfig(**blob["config"]))
        net.load_state_dict(state_dict)
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise CheckpointError(
            f"{path}: weights do not match the stored network config: {exc}"
        ) from exc
    net.eval()
    return net, blob


# --------------------------------------------------------------------------- the world model
@functools.cache
def _disc_offsets(radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Integer cell offsets ``(di, dj)`` with ``di^2 + dj^2 <= radius^2`` (cells), nearest first."""
    r = int(np.floor(radius))
    di, dj = np.mgrid[-r : r + 1, -r : r + 1].reshape(2, -1)
    d2 = di * di + dj * dj
    keep = d2 <= radius * radius
    order = np.argsort(d2[keep], kind="stable")
    di, dj = di[keep][order], dj[keep][order]
    di.flags.writeable = dj.flags.writeable = False  # cached: shared by every call
    return di, dj


@dataclass
class ActionFreePrepared:
    """Action-independent state of one batch for :class:`ActionFreeWorldModel` (variant b)."""

    config: FilterConfig
    h: np.ndarray  # [N, H, W] reference barrier of every cell (m), see `reference`
    p: np.ndarray  # [N, H, W] predicted next occupancy in the current frame
    cells: QuasiStaticPrepared  # cells with p > p_min as obstacle points
    p_cells: np.ndarray  # [P] their saturated occupancy q = min(1, p / p_sat)


@dataclass
class ActionInputPrepared:
    """Action-independent state of one batch for :class:`ActionInputWorldModel` (variant a):
    the network inputs, run again for every action."""

    config: FilterConfig
    h: np.ndarray  # [N, H, W] reference barrier of every cell (m), see `reference`
    maps: torch.Tensor  # [N, K, H, W] the costmap stack
    velocity: torch.Tensor  # [N, 2] measured velocity (m/s, rad/s)


class DeepWorldModel:
    """:class:`cbfqp.world_model.WorldModel` backed by a :class:`WorldNet` (module docstring).

    The common part of the two variants; ``DeepWorldModel(net, ...)`` and
    ``DeepWorldModel.load(path, ...)`` build the class of the network's variant,
    :class:`ActionFreeWorldModel` (``"b"``) or :class:`ActionInputWorldModel` (``"a"``).

    net: trained network.  reference: ``"nearest"`` / ``"raw"`` / ``"softmin"`` (module docstring).
    match_radius: m, radius of the nearest-occupied-cell match.  p_min: cells with a predicted
    occupancy below this are treated as free.  p_sat: occupancy counted as certain (module
    docstring).  tau: m, temperature of ``"softmin"``.
    """

    #: ``NetConfig.variant`` of the networks this class runs.
    variant: ClassVar[str]
    #: Whether the Jacobian is analytic and cheap (:mod:`cbfqp.safety_filter`).
    analytic_jacobian: ClassVar[bool]

    def __new__(cls, net: WorldNet | None = None, **kwargs: Any) -> DeepWorldModel:
        if cls is DeepWorldModel:
            if net is None:
                raise TypeError("DeepWorldModel needs the network (net)")
            cls = _VARIANT_CLASSES[net.config.variant]
        return super().__new__(cls)

    def __init__(
        self,
        net: WorldNet,
        *,
        reference: str = "nearest",
        match_radius: float = 0.3,
        p_min: float = 0.05,
        p_sat: float = 0.5,
        tau: float = 0.02,
    ) -> None:
        if net.config.variant != self.variant:
            raise ValueError(
                f"{type(self).__name__} runs variant {self.variant!r} networks, got a network "
                f"of variant {net.config.variant!r} (DeepWorldModel(net) picks the class)"
            )
        if reference not in REFERENCES:
            raise ValueError(f"reference must be one of {REFERENCES}, got {reference!r}")
        self.net = net.eval()
        self.reference = reference
        self.match_radius = float(match_radius)
        self.p_min = float(p_min)
        self.p_sat = float(p_sat)
        self.tau = float(tau)

    @classmethod
    def load(cls, path: str | Path | None = None, **kwargs: Any) -> DeepWorldModel:
        """Model from a checkpoint (default: the shipped ``models/checkpoints/world_model.pt``),
        of the class of its variant; ``kwargs`` go to that class."""
        net, _ = load_checkpoint(DEFAULT_CHECKPOINT if path is None else path)
        return cls(net, **kwargs)

    # ----------------------------------------------------------------- protocol
    def prepare(
        self, costmap: np.ndarray, velocity: np.ndarray, barrier: CostmapBarrier | None = None
    ) -> ActionFreePrepared | ActionInputPrepared:
        """Network inputs or pass and the reference barrier for costmap [N, K, H, W].

        The network reads the costmap clipped into ``[0, 1]`` (what it was trained on; a value
        above 1, e.g. 1e300, is as occupied as 1, and would overflow float32 to inf and the
        network's output to NaN)."""
        barrier = barrier if barrier is not None else CostmapBarrier()
        costmap = np.clip(np.asarray(costmap, dtype=np.float64), 0.0, 1.0).astype(np.float32)
        velocity = np.asarray(velocity, dtype=np.float32).reshape(-1, 2)
        if costmap.ndim != 4 or costmap.shape[1] != self.net.config.frames:
            raise ValueError(
                f"costmap must be [N, {self.net.config.frames}, H, W], got {costmap.shape}"
            )
        occupied = costmap[:, -1] > barrier.config.barrier.occupancy_threshold
        h_now = barrier.values(costmap[:, -1], velocity)
        return self._prepare(costmap, velocity, barrier, occupied, h_now)

    def _prepare(
        self,
        costmap: np.ndarray,
        velocity: np.ndarray,
        barrier: CostmapBarrier,
        occupied: np.ndarray,
        h_now: np.ndarray,
    ) -> ActionFreePrepared | ActionInputPrepared:
        """:meth:`prepare` after the checks: ``occupied`` and ``h_now [N, H, W]`` of the last
        frame."""
        raise NotImplementedError

    def predict(
        self, prepared: Any, action: np.ndarray, *, jacobian: bool = True
    ) -> BarrierPrediction:
        """``h_next`` on the current grid and ``d h_next / d(v, w)`` for action [N, 2]."""
        action = np.asarray(action, dtype=np.float64).reshape(-1, 2)
        h_next, jac, considered = self._predict_dense(prepared, action, jacobian)
        if self.reference == "softmin":
            return self._softmin(prepared.h, h_next, jac, prepared.config)
        return BarrierPrediction(prepared.h, h_next, jac, considered)

    def _predict_dense(
        self, prepared: Any, action: np.ndarray, jacobian: bool
    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
        """Dense ``h_next [N, H, W]``, its Jacobian ``[N, H, W, 2]`` (or None) and the
        considered cells, before the ``"softmin"`` reduction."""
        raise NotImplementedError

    # ----------------------------------------------------------------- helpers
    def _reference(
        self, h_now: np.ndarray, occupied: np.ndarray, free_cells: np.ndarray, cfg: FilterConfig
    ) -> np.ndarray:
        """Reference barrier ``h`` of every cell for ``self.reference`` (module docstring).

        ``"nearest"``: the cells of ``free_cells`` (free now, possibly occupied next) take ``h``
        of the nearest cell occupied now within ``match_radius``; other cells keep ``h_now``.
        The disc of cell offsets is scanned nearest first (equally near: row-major order first).
        """
        if self.reference != "nearest":
            return h_now
        h_ref = h_now.copy()
        n, height, width = free_cells.shape
        flat = np.flatnonzero(free_cells)
        if flat.size == 0:
            return h_ref
        di, dj = _disc_offsets(self._match_radius_cells(cfg))
        pad = int(np.abs(di).max(initial=0))
        padded = np.zeros((n, height + 2 * pad, width + 2 * pad), dtype=bool)
        padded[:, pad : pad + height, pad : pad + width] = occupied
        padded = padded.ravel()
        robot, ij = np.divmod(flat, height * width)
        i, j = np.divmod(ij, width)
        wp = width + 2 * pad
        # flat index of each free cell in `padded`, plus the offsets (nearest first)
        base = robot * ((height + 2 * pad) * wp) + (i + pad) * wp + (j + pad)
        hit = padded[base[:, None] + (di * wp + dj)]  # [C, O]
        near = hit.any(axis=1)
        first = hit.argmax(axis=1)[near]
        # a hit lies inside its own map (padding is free), so the unpadded index is valid
        partner = flat[near] + di[first] * width + dj[first]
        h_ref.ravel()[flat[near]] = h_now.ravel()[partner]
        return h_ref

    def _match_radius_cells(self, cfg: FilterConfig) -> float:
        """``match_radius`` in cells; the relative 1e-9 keeps 0.3 m / 0.1 m (= 2.9999999999999996)
        at 3 cells."""
        return self.match_radius / cfg.barrier.grid.resolution * (1.0 + 1e-9)

    def _softmin(
        self, h: np.ndarray, h_next: np.ndarray, jac: np.ndarray | None, cfg: FilterConfig
    ) -> BarrierPrediction:
        """One robot-level row per robot: smooth minima of h and h_next (module docstring)."""
        n, height, width = h.shape

        def smin(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            g = (cfg.barrier.r_max - z.reshape(n, -1)) / self.tau
            top = np.maximum(g.max(axis=1, keepdims=True), 0.0)
            e = np.exp(g - top)
            total = np.exp(-top[:, 0]) + (e - np.exp(-top)).sum(axis=1)
            return cfg.barrier.r_max - self.tau * (top[:, 0] + np.log(total)), e / total[:, None]

        h_s, _ = smin(h)
        hn_s, weights = smin(h_next)
        cell = np.argmin(h_next.reshape(n, -1), axis=1)
        out_h = np.full((n, height * width), cfg.barrier.r_max)
        out_hn = np.full((n, height * width), cfg.barrier.r_max)
        considered = np.zeros((n, height * width), dtype=bool)
        rows = np.arange(n)
        out_h[rows, cell], out_hn[rows, cell] = h_s, hn_s
        considered[rows, cell] = ~(h_s >= cfg.barrier.r_max)  # NaN is considered: danger
        out_jac = None
        if jac is not None:
            out_jac = np.zeros((n, height * width, 2))
            out_jac[rows, cell] = np.einsum("nc,nck->nk", weights, jac.reshape(n, -1, 2))
            out_jac = out_jac.reshape(n, height, width, 2)
        shape = (n, height, width)
        return BarrierPrediction(
            out_h.reshape(shape), out_hn.reshape(shape), out_jac, considered.reshape(shape)
        )


class ActionFreeWorldModel(DeepWorldModel):
    """Variant ``"b"``: the network never sees the action and runs once, in ``prepare``; its
    predicted occupancy moves rigidly with the ego-motion (module docstring). Arguments as
    :class:`DeepWorldModel`."""

    variant = "b"
    analytic_jacobian = True

    def __init__(self, net: WorldNet, **kwargs: Any) -> None:
        super().__init__(net, **kwargs)
        self._qs = QuasiStaticModel()

    def _prepare(
        self,
        costmap: np.ndarray,
        velocity: np.ndarray,
        barrier: CostmapBarrier,
        occupied: np.ndarray,
        h_now: np.ndarray,
    ) -> ActionFreePrepared:
        """One network pass; the cells predicted occupied become obstacle points."""
        cfg = barrier.config
        dtype = next(self.net.parameters()).dtype
        with torch.inference_mode():
            # channels-last runs the small convolutions faster on CPU (docs/design.md)
            logits, _ = self.net(
                torch.from_numpy(costmap).to(dtype).contiguous(memory_format=torch.channels_last),
                torch.from_numpy(velocity).to(dtype),
            )
            p = torch.sigmoid(logits).numpy()
        # a non-finite output is unknown, i.e. danger: such a cell is considered with a NaN
        # occupancy, so its h_next is NaN and the filter falls back for that robot
        unknown = ~np.isfinite(p)
        predicted = (p > self.p_min) | unknown
        h_ref = self._reference(h_now, occupied, predicted & ~occupied, cfg)
        n, _, height, width = costmap.shape
        flat = np.flatnonzero(predicted)
        robot, cell = np.divmod(flat, height * width)
        x, y, r, _ = barrier.cell_table[cell].T
        q = np.minimum(p.ravel()[flat].astype(np.float64) / self.p_sat, 1.0)
        # exact action-independent bound (QuasiStaticModel docstring), weighted like g below
        bar, dt = cfg.barrier, cfg.condition.dt
        lower = q * (r - cfg.bounds.v_abs_max * (dt + bar.t_h) - bar.r_min)
        lower += (1.0 - q) * bar.r_max
        selected = np.flatnonzero(~(lower >= required_next(h_ref.ravel()[flat], cfg)))
        considered = np.zeros((n, height, width), dtype=bool)
        considered.ravel()[flat[selected]] = True
        cells = QuasiStaticPrepared(
            n, robot, cell, x, y, h_ref, considered, bar.t_h, bar.r_min, bar.r_max, selected,
            barrier.closing_only, floor_cells(costmap, barrier, dt),
        )  # fmt: skip
        if self._qs.dt != dt:
            self._qs = QuasiStaticModel(dt)
        return ActionFreePrepared(cfg, h_ref, p, cells, q)

    def _predict_dense(
        self, prepared: ActionFreePrepared, action: np.ndarray, jacobian: bool
    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
        """The quasi-static formulas on the predicted points, weighted by their occupancy."""
        cfg = prepared.config
        n, height, width = prepared.h.shape
        g, jac_cells = self._qs.barrier_next(prepared.cells, action, jacobian=jacobian)
        q, cells = prepared.p_cells, prepared.cells
        flat = cells.robot * (height * width) + cells.cell
        h_next = np.full((n, height, width), cfg.barrier.r_max)
        # uncapped smooth barrier of the moved points, then the cap
        h_next.ravel()[flat] = np.minimum(q * g + (1.0 - q) * cfg.barrier.r_max, cfg.barrier.r_max)
        jac = None
        if jac_cells is not None:
            jac = np.zeros((n, height, width, 2))
            jac.reshape(-1, 2)[flat] = q[:, None] * jac_cells
        return h_next, jac, cells.considered

    def predict_cells(
        self, prepared: ActionFreePrepared, action: np.ndarray, *, jacobian: bool = True
    ) -> CellPrediction:
        """:meth:`predict` on the considered cells only, computed on those cells alone (with
        ``"softmin"``: extracted from the dense prediction), then the distance-floor rows (the
        quasi-static model's, on the cells observed now: a
        :class:`~cbfqp.world_model.CellWorldModel` brings its own)."""
        cells = self._qs.predict_cells(prepared.cells, action, jacobian=jacobian)
        if self.reference == "softmin":
            return _with_floor_rows(
                cells_from_dense(self.predict(prepared, action, jacobian=jacobian)),
                cells,
                prepared.cells.rows.weight == 0.0,
            )
        q = prepared.p_cells[prepared.cells.selected]
        m = q.size  # the distance-floor rows follow, on cells observed now (q = 1)
        r_max = prepared.config.barrier.r_max
        h_next = cells.h_next.copy()
        # min(q f + (1 - q) r_max, r_max) = q min(f, r_max) + (1 - q) r_max for q in [0, 1]
        h_next[:m] = q * cells.h_next[:m] + (1.0 - q) * r_max
        jac = cells.jacobian
        if jac is not None:
            jac = jac.copy()
            jac[:m] *= q[:, None]
        return CellPrediction(cells.robot, cells.cell, cells.h, h_next, jac)


def _with_floor_rows(
    cells: CellPrediction, rows: CellPrediction, floor: np.ndarray
) -> CellPrediction:
    """``cells`` followed by the rows of ``rows`` flagged ``floor [R]``, sorted by robot (the
    order the filter takes; stable, so each robot keeps its barrier rows first)."""
    parts = [cells.robot, rows.robot[floor]]
    robot = np.concatenate(parts)
    order = np.argsort(robot, kind="stable")
    jac = None
    if cells.jacobian is not None and rows.jacobian is not None:
        jac = np.concatenate([cells.jacobian, rows.jacobian[floor]])[order]
    return CellPrediction(
        robot[order],
        np.concatenate([cells.cell, rows.cell[floor]])[order],
        np.concatenate([cells.h, rows.h[floor]])[order],
        np.concatenate([cells.h_next, rows.h_next[floor]])[order],
        jac,
    )


class ActionInputWorldModel(DeepWorldModel):
    """Variant ``"a"`` (the paper's): the action is a network input, so every prediction runs
    the network; the Jacobian comes from forward-mode autograd (module docstring). Arguments as
    :class:`DeepWorldModel`, and ``resample``: resample the map twice with bilinear warps
    instead of composing ``T^-1 o T`` exactly."""

    variant = "a"
    analytic_jacobian = False

    def __init__(self, net: WorldNet, *, resample: bool = False, **kwargs: Any) -> None:
        super().__init__(net, **kwargs)
        self.resample = bool(resample)
        self._grid_cache: dict[tuple[int, int], tuple[torch.Tensor, torch.Tensor]] = {}

    def _prepare(
        self,
        costmap: np.ndarray,
        velocity: np.ndarray,
        barrier: CostmapBarrier,
        occupied: np.ndarray,
        h_now: np.ndarray,
    ) -> ActionInputPrepared:
        """The reference barrier; the network runs in :meth:`predict`."""
        cfg = barrier.config
        # any free cell may fill; only those in the square around an occupied cell can match
        box = 2 * int(self._match_radius_cells(cfg)) + 1
        near = ndimage.maximum_filter(occupied, size=(1, box, box))
        h_ref = self._reference(h_now, occupied, near & ~occupied, cfg)
        return ActionInputPrepared(
            cfg, h_ref, torch.from_numpy(costmap), torch.from_numpy(velocity)
        )

    def _predict_dense(
        self, prepared: ActionInputPrepared, action: np.ndarray, jacobian: bool
    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
        """The network at ``action``; considered: the cells below ``r_max``, and the non-finite
        ones (a failed prediction is danger: the filter falls back)."""
        h_next, jac = self._h_next(prepared, action, jacobian)
        return h_next, jac, ~(h_next >= prepared.config.barrier.r_max - 1e-9)

    def _grid(self, cfg: FilterConfig) -> tuple[torch.Tensor, torch.Tensor]:
        key = cfg.barrier.grid.shape
        if key not in self._grid_cache:
            x, y = cfg.barrier.grid.cell_centers()
            self._grid_cache[key] = (torch.from_numpy(x), torch.from_numpy(y))
        return self._grid_cache[key]

    def h_next_torch(
        self, maps: torch.Tensor, velocity: torch.Tensor, action: torch.Tensor, cfg: FilterConfig
    ) -> torch.Tensor:
        """Variant a, differentiable in ``action``: ``T^-1[h(T[p], v_next)]`` on the current
        grid, [N, H, W] m (module docstring; ``self.resample`` picks the bilinear version)."""
        xs, ys = (g.to(action.dtype) for g in self._grid(cfg))
        logits, v_next = self.net(maps, velocity, action)
        p = torch.sigmoid(logits)
        motion = ego_motion_torch(action, cfg.condition.dt)
        tx, ty, th = (motion[:, k, None, None] for k in range(3))
        ct, st = torch.cos(th), torch.sin(th)
        ux, uy = xs - tx, ys - ty  # current cell d sits at d' = R(-th) (d - t) in the next frame
        xn, yn = ct * ux + st * uy, -st * ux + ct * uy
        if not self.resample:
            q = torch.clamp(p / self.p_sat, max=1.0)
            return smooth_barrier_torch(q, xn, yn, v_next[:, 0], cfg)
        # next-frame cell centre d' sits at d = R(th) d' + t in the current frame
        res = cfg.barrier.grid.resolution
        p_next_frame = bilinear_sample(p, ct * xs - st * ys + tx, st * xs + ct * ys + ty, 0.0, res)
        q = torch.clamp(p_next_frame / self.p_sat, max=1.0)
        h_next_frame = smooth_barrier_torch(q, xs, ys, v_next[:, 0], cfg)
        return bilinear_sample(h_next_frame, xn, yn, cfg.barrier.r_max, res)

    def _h_next(
        self, prepared: ActionInputPrepared, action: np.ndarray, jacobian: bool
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """``h_next`` and, by one forward-mode pass over the batch stacked twice (tangent e_v
        on the first copy, e_w on the second), its Jacobian."""
        dtype = next(self.net.parameters()).dtype
        maps = prepared.maps.to(dtype)
        vel = prepared.velocity.to(dtype)
        a = torch.from_numpy(action).to(dtype)
        cfg = prepared.config
        with torch.no_grad():
            if not jacobian:
                return self.h_next_torch(maps, vel, a, cfg).double().numpy(), None
            n = a.shape[0]
            tangent = torch.zeros(2 * n, 2, dtype=dtype)
            tangent[:n, 0] = 1.0
            tangent[n:, 1] = 1.0
            with forward_ad.dual_level():
                dual = forward_ad.make_dual(torch.cat([a, a]), tangent)
                out = self.h_next_torch(torch.cat([maps, maps]), torch.cat([vel, vel]), dual, cfg)
                primal, tan = forward_ad.unpack_dual(out)
        jac = torch.stack([tan[:n], tan[n:]], dim=-1)
        return primal[:n].double().numpy(), jac.double().numpy()


_VARIANT_CLASSES: dict[str, type[DeepWorldModel]] = {
    cls.variant: cls for cls in (ActionFreeWorldModel, ActionInputWorldModel)
}
