"""The rounds of ``cbfqp evaluate`` as independent tasks, for worker processes or Ray tasks
(:func:`models.experiments.parallel.run_tasks`).

A :class:`Round` names a method (:class:`MethodRef`, rebuilt in the worker), a scenario and a
seed. :func:`run_round` runs it, as :func:`models.experiments.evaluation.evaluate` runs each of
its rounds, and returns the files :func:`~models.experiments.evaluation.evaluate` would have
written for it (the round's file, and the GIF and plot of a recorded round) as bytes, for the
driver to write: so a worker writes nothing, and Ray workers need no shared file system.

A round's randomness comes only from its seed (the env is reset with it, every policy and
safety layer is reset by it or holds no state across rounds), so the files are the same
whichever process runs the round, in whichever order.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from models.experiments.evaluation import (
    episode_file_text,
    episode_path,
    make_env,
    run_episode,
    save_recording,
    scenario_label,
    setup_fingerprint,
)
from models.experiments.methods import TRAINED_LAYER, Method, build_method, policy_method

__all__ = ["MethodRef", "Round", "run_round"]


@dataclass(frozen=True)
class MethodRef:
    """How a worker builds a method: a registered name (``policy_file`` None), or a trained
    policy file with the safety layer to run it behind (:func:`policy_method`)."""

    name: str
    policy_file: str | None = None
    layer: str = TRAINED_LAYER

    def build(self) -> Method:
        """The method, built as ``cbfqp evaluate`` builds it."""
        if self.policy_file is None:
            return build_method(self.name)
        return policy_method(self.policy_file, self.layer)


@dataclass(frozen=True)
class Round:
    """One round: the method, the scenario (built-in name or TOML path), the seed, and whether
    to record its GIF and trajectory plot."""

    method: MethodRef
    scenario: str
    seed: int
    record: bool = False


_SETUPS: dict[tuple[MethodRef, str], tuple[Method, Any]] = {}
"""This process's built methods and their envs, by (method, scenario): a worker builds each
setup once and runs all its rounds of that setup in the same env, as the serial loop does."""


def run_round(task: Round) -> dict[str, bytes]:
    """Run the round; return its files, by path relative to the setup's folder
    (``<out>/<method>/<scenario label>/``), in the order to write them: the GIF and plot of a
    recorded round first, the round's file (which marks the round done) last."""
    key = (task.method, task.scenario)
    if key not in _SETUPS:
        method = task.method.build()
        _SETUPS[key] = method, make_env(task.scenario, method.env_wrapper, **method.env_kwargs)
    method, env = _SETUPS[key]
    frames: list[Any] | None = [] if task.record else None
    episode = run_episode(env, method.policy, task.seed, frames=frames)
    label = scenario_label(task.scenario)
    files: dict[str, bytes] = {}
    if frames is not None:
        with tempfile.TemporaryDirectory() as tmp:
            save_recording(env.unwrapped.core, frames, Path(tmp), task.seed, method.name, label)
            files = {path.name: path.read_bytes() for path in sorted(Path(tmp).iterdir())}
    fingerprint = setup_fingerprint(
        method.name, label, method.policy, method.env_wrapper, method.env_kwargs
    )
    text = episode_file_text(fingerprint, episode)
    files[episode_path(Path(), task.seed).as_posix()] = text.encode("utf-8")
    return files
