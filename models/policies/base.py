"""The policy protocol every navigation policy follows, and JSON persistence for classical ones.

A policy drives the whole team of one env at once. Observations come as the gymnasium team env
``cbfqp/MultiRobotNav-v0`` (:class:`envs.gym_env.MultiRobotNavGymEnv`) gives them: a dict of
float32 arrays with a leading robot axis ``N`` (see :meth:`envs.core.NavCore.observe`):

* ``costmap`` ``[N, K, H, W]`` in {0, 1}: the last ``K`` lidar scans (oldest first) rasterised
  in the *current* robot frame, robot at the centre, row 0 front-most, column 0 left-most;
* ``velocity`` ``[N, 2]``: the current ``(v, w)``, m/s and rad/s;
* ``goal`` ``[N, 2]``: the goal in the robot frame (x forward, y left), m;
* ``scan`` ``[N, K, B]``: the raw lidar ranges of the last ``K`` scans (oldest first), m.

The PettingZoo env (:class:`envs.pettingzoo_env.MultiRobotNavEnv`) gives one such dict per
acting agent, without the robot axis; each key stacked over the agents (in ``env.agents``
order) gives the batch above.

Actions are physical: ``actions[n] = (v, w)`` in m/s and rad/s, inside the env's action box
(``envs.core.V_MIN..V_MAX`` x ``W_MIN..W_MAX``); conventions in ``docs/conventions.md``.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Protocol, Self, runtime_checkable

import numpy as np

from envs.files import write_text_atomic

__all__ = ["JSONParameters", "Policy"]


@runtime_checkable
class Policy(Protocol):
    """What the evaluation runner, the CLI and the safety layers need from a policy."""

    def act(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        """Actions ``float64 [N, 2]`` ``(v m/s, w rad/s)`` inside the action box, for a batched
        observation (module docstring)."""
        ...

    def reset(self, env: Any) -> None:
        """Called after every ``env.reset``; ``env`` is the (possibly wrapped) team env."""
        ...

    def save(self, path: str | os.PathLike) -> Path:
        """Write everything :meth:`load` needs to ``path`` (atomically); returns the path."""
        ...

    @classmethod
    def load(cls, path: str | os.PathLike) -> Self:
        """The policy :meth:`save` wrote: it acts exactly as the saved one."""
        ...


class JSONParameters:
    """``save`` / ``load`` for a dataclass policy whose constructor fields are all its state.

    The file is JSON: ``{"policy": <class name>, "parameters": {<init field>: <value>}}``.
    """

    def parameters(self) -> dict[str, Any]:
        """The constructor arguments that rebuild this policy (dataclass init fields)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.init}

    def save(self, path: str | os.PathLike) -> Path:
        """Write the parameters as JSON through :func:`envs.files.write_text_atomic`."""
        data = {"policy": type(self).__name__, "parameters": self.parameters()}
        return write_text_atomic(path, json.dumps(data, indent=2) + "\n")

    @classmethod
    def load(cls, path: str | os.PathLike) -> Self:
        """The policy saved at ``path``.

        Raises:
            ValueError: the file holds another policy class.
        """
        data = json.loads(Path(path).read_text(encoding="utf-8"))
        if data.get("policy") != cls.__name__:
            raise ValueError(f"{path}: holds policy {data.get('policy')!r}, not {cls.__name__!r}")
        return cls(**data["parameters"])
