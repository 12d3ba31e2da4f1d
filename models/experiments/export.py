"""``cbfqp export POLICY.pt --onnx FILE``: a TD3 policy as an ONNX graph that runs without torch
and without this project (onnxruntime alone; :class:`cbfqp.onnx_policy.OnnxPolicy` wraps it).

The graph takes the filter's observation arrays as they are (``docs/conventions.md``, one robot
per row, float32, a dynamic batch axis ``N``):

* ``costmap [N, K, 64, 64]``: the stacked robot-centric costmaps, oldest first, cells of
  0.1 m, row 0 the front-most (+x), column 0 the left-most (+y); a cell > 0.5 is occupied (a
  costmap-input net), or ``scan [N, K, beams]``: the raw lidar ranges of the last K scans, m,
  beam 0 straight ahead, counter-clockwise (a scan-input net);
* ``velocity [N, 2]``: the current ``(v, w)``, m/s and rad/s;
* ``goal [N, 2]``: the goal in the robot frame (x forward, y left), m.

K, the grid and the beams are the policy's :class:`models.rl.networks.NetConfig` (``frames``,
``grid``, ``beams``). The graph holds the normalisation of
:func:`models.rl.networks.network_inputs` (the 0.5 threshold and the max-pool of the costmaps,
or the division of the ranges by ``max_range``; the goal and velocity scales are in the actor)
and the scaling of :func:`models.rl.td3.scale_action`, so its output ``action [N, 2]`` is in
PHYSICAL units, ``(v, w)`` in m/s and rad/s inside the action box
(:class:`cbfqp.actions.ActionBounds`), ready for ``cbfqp.filter(obs, action)``. The model's
``doc_string`` says this, and its ``metadata_props`` carry the policy's ``method``, its ``net``
config (JSON), the action box, the SHA-256 of the source policy file and the error measured
by the export check.

The export check: a seeded batch of :data:`CHECK_BATCH` observations (random costmaps or
scans, velocities in the box, goals within 5 m) goes through :meth:`TD3Policy.act` (torch) and
through the written file (onnxruntime); the largest absolute difference of the actions must be
at most :data:`TOLERANCE`, or nothing is written. Errors (a missing or bad policy file, an
unwritable output, a failed check) print one line on stderr and exit with status 2.
"""

from __future__ import annotations

import hashlib
import json
import warnings
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import onnx
import torch
import tyro
from torch import nn
from torch.nn import functional as F

from cbfqp.actions import ActionBounds
from cbfqp.onnx_policy import OUTPUT, OnnxPolicy
from envs.files import atomic_path, check_output_dir
from models.cli_util import fail, parse
from models.rl.networks import Actor, NetConfig
from models.rl.policy import TD3Policy

__all__ = [
    "CHECK_BATCH",
    "ONNX_FORMAT",
    "TOLERANCE",
    "ExportConfig",
    "ExportError",
    "check_observations",
    "export_onnx",
    "input_names",
    "main",
]

ONNX_FORMAT = "cbfqp-onnx-policy"
"""``metadata_props["format"]`` of an exported policy."""
TOLERANCE = 1e-5
"""m/s, rad/s: the largest absolute difference allowed between torch's and onnxruntime's
actions in the export check."""
CHECK_BATCH = 64
"""Observations in the export check."""
OPSET = 17
"""The ONNX opset of the graph (onnxruntime >= 1.17 runs it)."""
PROG = "cbfqp export"


class ExportError(ValueError):
    """The export check failed: onnxruntime's actions differ from torch's by more than
    :data:`TOLERANCE` (the message gives the measured error)."""


def input_names(net: NetConfig) -> tuple[str, str, str]:
    """The graph's inputs, observation keys, in order: the stack (``costmap`` or ``scan``),
    ``velocity``, ``goal``."""
    return net.inputs, "velocity", "goal"


class _ObservationToAction(nn.Module):
    """``(stack, velocity [N, 2], goal [N, 2]) -> action [N, 2]`` in m/s, rad/s: the normalisation
    of :func:`~models.rl.networks.network_inputs`, the actor, then
    :func:`~models.rl.td3.scale_action` (module docstring)."""

    def __init__(self, actor: Actor, net: NetConfig, bounds: ActionBounds) -> None:
        super().__init__()
        self.actor, self.net = actor, net
        self.register_buffer("low", torch.tensor(bounds.low, dtype=torch.float32))
        self.register_buffer("high", torch.tensor(bounds.high, dtype=torch.float32))

    def forward(
        self, stack: torch.Tensor, velocity: torch.Tensor, goal: torch.Tensor
    ) -> torch.Tensor:
        if self.net.inputs == "scan":
            features = stack / self.net.max_range
        else:
            features = (stack > 0.5).to(torch.float32)
            if self.net.pool > 1:
                features = F.max_pool2d(features, self.net.pool)
        normalised = self.actor({self.net.inputs: features, "velocity": velocity, "goal": goal})
        return self.low + (normalised + 1.0) * 0.5 * (self.high - self.low)


def check_observations(net: NetConfig, count: int, seed: int = 0) -> dict[str, np.ndarray]:
    """A seeded batch of ``count`` float32 observations for ``net`` (the keys of
    :func:`input_names`): costmaps ``[count, K, grid, grid]`` with a per-row density of 0 to
    30 % of cells in [0.3, 1] (so the 0.5 threshold matters), or scans ``[count, K, beams]``
    uniform in ``[0, max_range]`` m; velocities uniform in the action box (m/s, rad/s); goals
    uniform in ``[-5, 5]^2`` m."""
    rng = np.random.default_rng(seed)
    if net.inputs == "scan":
        stack = rng.uniform(0.0, net.max_range, (count, net.frames, net.beams))
    else:
        shape = (count, net.frames, net.grid, net.grid)
        density = rng.uniform(0.0, 0.3, (count, 1, 1, 1))
        stack = np.where(rng.random(shape) < density, rng.uniform(0.3, 1.0, shape), 0.0)
    bounds = ActionBounds()
    return {
        net.inputs: stack.astype(np.float32),
        "velocity": rng.uniform(bounds.low, bounds.high, (count, 2)).astype(np.float32),
        "goal": rng.uniform(-5.0, 5.0, (count, 2)).astype(np.float32),
    }


def _doc_string(net: NetConfig, bounds: ActionBounds) -> str:
    stack = (
        f"scan float32 [N, {net.frames}, {net.beams}]: the raw lidar ranges of the last "
        f"{net.frames} scans, m (0 to {net.max_range}), beam 0 straight ahead, counter-clockwise"
        if net.inputs == "scan"
        else f"costmap float32 [N, {net.frames}, {net.grid}, {net.grid}]: the stacked "
        "robot-centric costmaps, oldest first, 0.1 m cells, row 0 front-most (+x), column 0 "
        "left-most (+y), a cell > 0.5 occupied"
    )
    return (
        f"cbfqp TD3 policy. Inputs: {stack}; velocity float32 [N, 2]: the current (v, w), m/s "
        "and rad/s; goal float32 [N, 2]: the goal in the robot frame (x forward, y left), m "
        "(docs/conventions.md). Output: action float32 [N, 2], (v, w) in PHYSICAL units (m/s, "
        f"rad/s) in the box v in [{bounds.v_min}, {bounds.v_max}], w in [{bounds.w_min}, "
        f"{bounds.w_max}] (the normalisation and the action scaling are inside the graph)."
    )


def export_onnx(
    policy: TD3Policy, path: str | Path, source_sha256: str = "", seed: int = 0
) -> float:
    """Write ``policy`` as an ONNX graph to ``path`` (atomically) after checking it against
    torch (module docstring); returns the measured max absolute error (m/s, rad/s).

    Args:
        policy: the policy to export.
        path: the ``.onnx`` file to write (parent directories are created).
        source_sha256: hex SHA-256 of the policy file, kept in the metadata (empty: none).
        seed: seeds the check's observations.

    Raises:
        ExportError: the check failed (nothing is written).
        OSError: ``path`` cannot be written.
    """
    net, bounds = policy.net, ActionBounds()
    module = _ObservationToAction(policy.actor, net, bounds).eval()
    names = input_names(net)
    sample = check_observations(net, 2, seed)
    with atomic_path(path) as tmp:
        with warnings.catch_warnings():  # the TorchScript exporter: no onnxscript needed
            warnings.simplefilter("ignore", DeprecationWarning)
            torch.onnx.export(
                module,
                tuple(torch.from_numpy(sample[name]) for name in names),
                str(tmp),
                input_names=list(names),
                output_names=[OUTPUT],
                dynamic_axes={name: {0: "N"} for name in (*names, OUTPUT)},
                opset_version=OPSET,
                dynamo=False,
            )
        observations = check_observations(net, CHECK_BATCH, seed)
        with torch.no_grad():
            expected = policy.act(observations)
        error = float(np.max(np.abs(OnnxPolicy(tmp).act(observations) - expected)))
        if not error <= TOLERANCE:
            raise ExportError(
                f"onnxruntime's actions differ from torch's by {error:.3g} (> {TOLERANCE:g})"
            )
        model = onnx.load(str(tmp))
        model.doc_string = _doc_string(net, bounds)
        metadata = {
            "format": ONNX_FORMAT,
            "method": policy.method,
            "net": json.dumps(asdict(net)),
            "inputs": json.dumps(list(names)),
            "action_low": json.dumps(bounds.low.tolist()),
            "action_high": json.dumps(bounds.high.tolist()),
            "action_units": "physical: v m/s, w rad/s",
            "source_sha256": source_sha256,
            "max_abs_error": f"{error:.3g}",
        }
        onnx.helper.set_model_props(model, metadata)
        onnx.checker.check_model(model)
        onnx.save(model, str(tmp))
    return error


@dataclass
class ExportConfig:
    """Export a TD3 policy file as an ONNX graph (observation arrays in, physical (v, w) out)
    that runs with onnxruntime alone, checked against torch within 1e-5."""

    policy: tyro.conf.Positional[Path]
    """the policy file (policy.pt, as cbfqp train writes it)"""
    onnx: Path
    """the .onnx file to write"""


def main(argv: Sequence[str] | None = None, prog: str = PROG) -> int:
    """``cbfqp export`` (module docstring): prints the file and the measured error."""
    args = parse(ExportConfig, argv, prog)
    try:
        check_output_dir(args.onnx.parent)
        if args.onnx.is_dir():
            raise ValueError(f"{args.onnx} is a directory")
    except ValueError as exc:
        fail(prog, f"--onnx {args.onnx}: {exc}")
    try:
        policy = TD3Policy.load(args.policy)
        digest = hashlib.sha256(args.policy.read_bytes()).hexdigest()
    except (OSError, ValueError) as exc:  # CheckpointError: one line naming the file
        fail(prog, exc)
    try:
        error = export_onnx(policy, args.onnx, digest)
    except (OSError, ExportError) as exc:
        fail(prog, f"--onnx {args.onnx}: {exc}")
    print(f"{args.onnx}: max |onnxruntime - torch| = {error:.3g} over {CHECK_BATCH} observations")
    return 0
