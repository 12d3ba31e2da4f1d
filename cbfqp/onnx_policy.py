"""Run an exported policy (``cbfqp export POLICY.pt --onnx FILE``) with numpy and onnxruntime
alone: no torch, no simulator, no application code. On a robot::

    policy = OnnxPolicy("policy.onnx")
    action = policy.act(obs)            # (v, w), m/s and rad/s
    safe = cbfqp.filter(obs, action)

``obs`` is the filter's observation (``docs/conventions.md``): ``costmap [K, 64, 64]`` (or the
policy's ``scan [K, beams]``, m), ``velocity [2]`` (m/s, rad/s) and ``goal [2]`` (robot frame,
m), or the same with a leading batch axis ``N``. The graph holds the policy's input
normalisation and its action scaling, so :meth:`OnnxPolicy.act` returns physical actions in the
action box. onnxruntime is imported when a policy is loaded (``pip install cbfqp[onnx]``).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from cbfqp.exceptions import InputError

__all__ = ["OUTPUT", "OnnxPolicy"]

OUTPUT = "action"
"""The name of an exported graph's output, ``[N, 2]`` float32 (m/s, rad/s)."""


def _onnxruntime() -> Any:
    try:
        import onnxruntime
    except ImportError:
        raise ImportError(
            "cbfqp.onnx_policy needs onnxruntime: pip install 'cbfqp[onnx]'"
        ) from None
    return onnxruntime


class OnnxPolicy:
    """An exported policy on onnxruntime's CPU provider.

    Args:
        path: the ``.onnx`` file ``cbfqp export`` wrote.

    Attributes:
        inputs: the observation keys the graph reads, each with its per-robot shape (e.g.
            ``{"costmap": (4, 64, 64), "velocity": (2,), "goal": (2,)}``).
        metadata: the model's ``metadata_props`` (``method``, ``net``, ``action_low``,
            ``action_high``, ``source_sha256``, ...; ``models.experiments.export``).

    Raises:
        ImportError: onnxruntime is not installed.
        FileNotFoundError: no file at ``path``.
        InputError: the file is not an ONNX model onnxruntime loads, or not an exported policy
            (inputs ``[N, ...]`` of fixed per-robot shapes, an output named ``action``).
    """

    def __init__(self, path: str | os.PathLike) -> None:
        path = Path(path)
        ort = _onnxruntime()
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such file")
        try:
            self._session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime's own exception classes
            raise InputError(f"{path}: not an ONNX model onnxruntime loads: {exc}") from None
        self.inputs: dict[str, tuple[int, ...]] = {}
        for arg in self._session.get_inputs():
            shape = tuple(arg.shape[1:])
            if not all(isinstance(d, int) for d in shape):
                raise InputError(f"{path}: input {arg.name!r} {arg.shape} is not [N, fixed...]")
            self.inputs[arg.name] = shape
        if [o.name for o in self._session.get_outputs()] != [OUTPUT]:
            raise InputError(f"{path}: the graph's output is not {OUTPUT!r}")
        self.metadata: dict[str, str] = dict(self._session.get_modelmeta().custom_metadata_map)

    def act(self, obs: Mapping[str, Any]) -> np.ndarray:
        """Actions of an observation: float64 ``[N, 2]`` (or ``[2]`` for one robot without the
        batch axis), ``(v, w)`` in m/s and rad/s. Keys the graph does not read are ignored.

        Raises:
            InputError: a key of :attr:`inputs` is missing, an array is not numeric, has the
                wrong shape (or another batch size than the first input), or holds NaN or inf.
        """
        feed: dict[str, np.ndarray] = {}
        expected_lead: tuple[int, ...] | None = None
        for name, shape in self.inputs.items():
            if name not in obs:
                raise InputError(f"obs has no {name!r}: the policy reads {list(self.inputs)}")
            try:
                array = np.asarray(obs[name], dtype=np.float32)
            except (TypeError, ValueError) as exc:
                raise InputError(f"obs[{name!r}] is not a numeric array: {exc}") from None
            if expected_lead is None:
                expected_lead = array.shape[: array.ndim - len(shape)]
            if array.shape != (*expected_lead, *shape) or len(expected_lead) > 1:
                want = ", ".join(["N", *map(str, shape)])
                raise InputError(
                    f"obs[{name!r}] has the wrong shape: expected [{want}] (or without N), "
                    f"got {list(array.shape)}"
                )
            if not np.isfinite(array).all():
                raise InputError(f"obs[{name!r}] holds NaN or inf")
            feed[name] = array.reshape(-1, *shape)
        (action,) = self._session.run([OUTPUT], feed)
        action = np.asarray(action, dtype=np.float64)
        return action if expected_lead else action[0]
