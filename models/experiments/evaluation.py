"""Evaluation runner for the protocol of ``docs/conventions.md`` (paper section V, Table I).

A setup (policy, optionally wrapped by the safety filter, on one scenario) is run for 20 rounds
with seeds 0..19 in the gymnasium team env ``cbfqp/MultiRobotNav-v0``. Every robot of every round
is one robot-episode with an outcome:

* success: reached its goal without collision within the scenario's time limit;
* collision: touched an obstacle, a wall or another robot (``collision_kind`` says which);
* timeout: neither, when the episode was truncated at the time limit.

Rates are over robot-episodes (4 robots x 20 rounds = 80). "Done time" is, as in
``docs/conventions.md``, the mean episode duration in seconds (an episode ends when every robot has
arrived or collided, or at the time limit). Also reported: the mean arrival time of successful
robots, path lengths, the minimum clearance (surface distance to the nearest obstacle, wall or
robot) and, when the safety filter's info reports ``cbf_interventions_total``, how often it changed
the nominal action.

With ``out_dir`` every finished round is stored at once (``episodes/seed_XXXX.json``, atomically)
and a rerun with the same ``out_dir`` skips the rounds already there, so an interrupted run
resumes where it stopped. The aggregates go to ``summary.json`` and the per-robot rows to
``robots.csv``.

Per-step log (:attr:`EpisodeOutcome.steps_log`), so that a collision can be analysed without a
rerun. Entry ``t`` of every array is env step ``t`` (0-based: the step from observation ``t`` to
``t + 1``), robot axis ``N`` next; every robot is logged at every step, also once it is done
(the filter still runs for it; the env ignores its action). Keys, each present when every
step's info offers it (the ``cbf_*`` ones come from :mod:`cbfqp.wrappers`):

* ``status`` [T, N] str: the filter status (one of ``cbfqp.safety_filter.STATUSES``, e.g.
  ``"unchanged"``, ``"optimal"``, ``"relaxed"``, ``"fallback"``);
* ``slack`` [T, N]: the QP slack eps (m); ``r_c`` [T, N]: the CBF reward (<= 0);
* ``nominal``, ``action`` [T, N, 2]: the policy's nominal and the filtered action
  (v m/s, w rad/s); without a filter only ``action``, the policy's action clipped to the
  env's action space (what the env executes);
* ``intervention`` [T, N]: ``|action - nominal|``, the Euclidean norm over (v, w), which adds
  m/s and rad/s as plain numbers (so 1 reads as 1 m/s or 1 rad/s of change); it includes the
  projection of a nominal action outside the bounds;
* ``clearance_m`` [T, N]: the current surface distance (m) to the nearest obstacle, wall or
  other robot at the end of the step, from ``env.unwrapped.core.clearances()`` when the env
  has a :class:`envs.core.NavCore` (for every method, filtered or not).

Floats are rounded to :data:`LOG_DIGITS` significant digits (magnitudes below :data:`LOG_ZERO`
to 0). In the episode file the statuses are codes: ``status`` [T][N] int indexes
``status_names`` (``cbfqp.safety_filter.STATUSES`` first, in their order); NaN is ``null``.
``summary.json`` does not hold the logs (only the per-episode ``status_counts``); read them
with ``EpisodeOutcome.from_dict(json.load(f)["episode"])``.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from envs.files import csv_text, json_ready, write_text_atomic
from models.policies.base import Policy

__all__ = [
    "ENV_ID",
    "LOG_DIGITS",
    "LOG_ZERO",
    "MAX_ROUNDS",
    "EpisodeOutcome",
    "EvaluationResult",
    "RobotOutcome",
    "episode_file_text",
    "episode_outcome",
    "episode_path",
    "evaluate",
    "format_table",
    "make_env",
    "run_episode",
    "save_recording",
    "scenario_label",
    "setup_fingerprint",
    "stored_episodes",
]

ENV_ID = "cbfqp/MultiRobotNav-v0"
"""Gymnasium id of the team env (registered on ``import envs``)."""

LOG_DIGITS = 4
"""Significant digits of the floats in the per-step log."""

LOG_ZERO = 1e-9
"""Floats in the per-step log smaller than this in magnitude are stored as 0 (solver noise)."""

MAX_ROUNDS = 100_000
"""The most rounds (seeds) one :func:`evaluate` call runs: the protocol is 20, and 100,000
rounds of a 4-robot scene take a day or more. The seeds are read lazily up to this bound, so an
absurd count fails at once instead of filling the memory."""

EnvWrapper = Callable[[Any], Any]

_INFO_LOG_KEYS = {
    "cbf_status": "status",
    "cbf_slack": "slack",
    "cbf_r_c": "r_c",
    "cbf_nominal_action": "nominal",
    "cbf_action": "action",
}
"""Step-info key -> per-step log key."""


@dataclass(frozen=True)
class RobotOutcome:
    """The outcome of one robot in one round.

    Attributes:
        seed: the round's reset seed.
        robot: robot index.
        success: arrived without collision within the time limit.
        collision: collided before arriving.
        collision_kind: ``"robot"``, ``"obstacle"``, ``"wall"`` or ``""``.
        timeout: neither arrived nor collided when the episode was truncated.
        done_time_s: time of arrival or collision, s (nan on timeout; the env's ``+inf`` for
            "not done" is stored as nan).
        path_length_m: distance driven, m.
        min_clearance_m: episode minimum surface distance to the nearest obstacle, wall or
            robot, m.
        interventions: steps at which the safety filter changed this robot's action (nan when
            the env reports none).
    """

    seed: int
    robot: int
    success: bool
    collision: bool
    collision_kind: str
    timeout: bool
    done_time_s: float
    path_length_m: float
    min_clearance_m: float
    interventions: float = math.nan


@dataclass(frozen=True)
class EpisodeOutcome:
    """One round: its robots' outcomes and the episode's length.

    Attributes:
        seed: reset seed.
        duration_s: simulated episode duration, s.
        steps: env steps taken.
        truncated: ended by the time limit (rather than every robot being done).
        wall_time_s: real time the round took, s.
        robots: per-robot outcomes.
        status_counts: robot-steps per filter status (``{}`` without a filter log).
        steps_log: the per-step log (see the module docstring) or None (no loggable info, or
            a round stored before logs existed). Not compared by ``==``.
    """

    seed: int
    duration_s: float
    steps: int
    truncated: bool
    wall_time_s: float
    robots: tuple[RobotOutcome, ...]
    status_counts: dict[str, int] = field(default_factory=dict)
    steps_log: dict[str, np.ndarray] | None = field(default=None, compare=False, repr=False)

    def to_dict(self, *, include_log: bool = True) -> dict[str, Any]:
        """JSON-ready dict (nan becomes null); ``steps_log`` only with ``include_log``."""
        data = json_ready(asdict(replace(self, steps_log=None)))
        del data["steps_log"]
        if include_log and self.steps_log is not None:
            data["steps_log"] = _log_to_json(self.steps_log)
        return data

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> EpisodeOutcome:
        """Inverse of :meth:`to_dict` (also reads files without ``status_counts`` / log)."""
        robots = tuple(
            RobotOutcome(**{k: (math.nan if v is None else v) for k, v in r.items()})
            for r in data["robots"]
        )
        log = data.get("steps_log")
        return cls(
            seed=int(data["seed"]),
            duration_s=float(data["duration_s"]),
            steps=int(data["steps"]),
            truncated=bool(data["truncated"]),
            wall_time_s=float(data["wall_time_s"]),
            robots=robots,
            status_counts={k: int(v) for k, v in data.get("status_counts", {}).items()},
            steps_log=None if log is None else _log_from_json(log),
        )


def _log_to_json(log: Mapping[str, np.ndarray]) -> dict[str, Any]:
    """The per-step log as JSON-ready lists, statuses as codes into ``status_names``."""
    out: dict[str, Any] = {}
    for key, values in log.items():
        if key == "status":
            names = _status_names(values)
            code = {name: k for k, name in enumerate(names)}
            out["status_names"] = names
            out["status"] = [[code[v] for v in row] for row in np.asarray(values).tolist()]
        else:
            out[key] = json_ready(np.asarray(values).tolist())
    return out


def _log_from_json(data: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """Inverse of :func:`_log_to_json`."""
    log: dict[str, np.ndarray] = {}
    for key, values in data.items():
        if key == "status_names":
            continue
        if key == "status":
            log[key] = np.asarray(data["status_names"], dtype=str)[np.asarray(values, dtype=int)]
        else:
            log[key] = np.asarray(values, dtype=float)
    return log


def _status_names(statuses: np.ndarray) -> list[str]:
    """The filter's statuses in their order, then any other name seen, in order of appearance."""
    from cbfqp.safety_filter import STATUSES

    names = list(STATUSES)
    for value in np.asarray(statuses).ravel().tolist():
        if value not in names:
            names.append(value)
    return names


def _rounded(values: Any, digits: int = LOG_DIGITS) -> np.ndarray:
    """``values`` (floats) rounded to ``digits`` significant digits, tiny ones to 0."""
    array = np.asarray(values, dtype=float)
    array = np.where(np.abs(array) < LOG_ZERO, 0.0, array)
    flat = [float(f"{v:.{digits}g}") for v in array.ravel().tolist()]
    return np.array(flat, dtype=float).reshape(array.shape)


def _mean(values: Iterable[float]) -> float:
    array = np.asarray([v for v in values if math.isfinite(v)], dtype=float)
    return float(array.mean()) if array.size else math.nan


@dataclass
class EvaluationResult:
    """All rounds of one method on one scenario, with the Table I aggregates.

    Attributes:
        method: method name (row of the table).
        scenario: scenario name (column of the table).
        episodes: rounds in seed order.
        env_kwargs: keyword arguments the env was made with (besides the scenario).
    """

    method: str
    scenario: str
    episodes: list[EpisodeOutcome] = field(default_factory=list)
    env_kwargs: dict[str, Any] = field(default_factory=dict)

    @property
    def robots(self) -> list[RobotOutcome]:
        """Every robot-episode, in (seed, robot) order."""
        return [r for e in self.episodes for r in e.robots]

    def summary(self) -> dict[str, Any]:
        """Aggregates: rates are fractions in [0, 1] over robot-episodes, times in s, lengths in m.

        Keys: ``success_rate``, ``collision_rate``, ``timeout_rate``, ``done_time_s`` (mean episode
        duration, the "done time" of ``docs/conventions.md``), ``success_time_s`` (mean arrival time
        of successful robots), ``path_length_m`` (mean), ``mean_min_clearance_m`` (mean over
        robot-episodes of the episode minimum), ``min_clearance_m`` (smallest over all),
        ``collisions_by_kind``, ``interventions_per_robot_episode`` and ``intervention_rate``
        (interventions per robot-step; both nan without a filter), ``filter_status_counts``
        (robot-steps per filter status, summed over the rounds that have a filter log; ``{}`` when
        none has), ``num_episodes``, ``num_robot_episodes``, ``seeds``, ``wall_time_s``.
        """
        robots = self.robots
        count = len(robots)
        kinds: dict[str, int] = {}
        for r in robots:
            if r.collision:
                kind = r.collision_kind or "unknown"
                kinds[kind] = kinds.get(kind, 0) + 1
        interventions = [r.interventions for r in robots if math.isfinite(r.interventions)]
        robot_steps = sum(e.steps * len(e.robots) for e in self.episodes)
        status_counts: dict[str, int] = {}
        for e in self.episodes:
            for status, num in e.status_counts.items():
                status_counts[status] = status_counts.get(status, 0) + num
        return {
            "method": self.method,
            "scenario": self.scenario,
            "success_rate": sum(r.success for r in robots) / count if count else math.nan,
            "collision_rate": sum(r.collision for r in robots) / count if count else math.nan,
            "timeout_rate": sum(r.timeout for r in robots) / count if count else math.nan,
            "done_time_s": _mean(e.duration_s for e in self.episodes),
            "success_time_s": _mean(r.done_time_s for r in robots if r.success),
            "path_length_m": _mean(r.path_length_m for r in robots),
            "mean_min_clearance_m": _mean(r.min_clearance_m for r in robots),
            "min_clearance_m": min((r.min_clearance_m for r in robots), default=math.nan),
            "collisions_by_kind": kinds,
            "interventions_per_robot_episode": (
                sum(interventions) / count if interventions else math.nan
            ),
            "intervention_rate": (
                sum(interventions) / robot_steps if interventions and robot_steps else math.nan
            ),
            "filter_status_counts": status_counts,
            "num_episodes": len(self.episodes),
            "num_robot_episodes": count,
            "seeds": [e.seed for e in self.episodes],
            "wall_time_s": sum(e.wall_time_s for e in self.episodes),
        }

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict: summary, env kwargs and every episode (without the per-step logs)."""
        return json_ready(
            {
                "method": self.method,
                "scenario": self.scenario,
                "env_kwargs": self.env_kwargs,
                "summary": self.summary(),
                "episodes": [e.to_dict(include_log=False) for e in self.episodes],
            }
        )

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> EvaluationResult:
        """Inverse of :meth:`to_dict`."""
        return cls(
            method=data["method"],
            scenario=data["scenario"],
            episodes=[EpisodeOutcome.from_dict(e) for e in data["episodes"]],
            env_kwargs=dict(data.get("env_kwargs", {})),
        )

    def robots_csv(self) -> str:
        """Per-robot rows as CSV text (header first)."""
        columns = ["method", "scenario", *RobotOutcome.__dataclass_fields__]
        head = {"method": self.method, "scenario": self.scenario}
        return csv_text(({**head, **asdict(r)} for r in self.robots), columns)

    def save(self, out_dir: str | os.PathLike) -> None:
        """Write ``summary.json`` (summary + episodes) and ``robots.csv`` atomically."""
        out = Path(out_dir)
        write_text_atomic(out / "summary.json", json.dumps(self.to_dict(), indent=2) + "\n")
        write_text_atomic(out / "robots.csv", self.robots_csv())


def make_env(scenario: Any, env_wrapper: EnvWrapper | None = None, **env_kwargs: Any) -> Any:
    """The gymnasium team env for ``scenario`` (name, path or ``Scenario``), optionally wrapped."""
    import gymnasium

    import envs  # noqa: F401  (registers the env id)

    env = gymnasium.make(ENV_ID, scenario=scenario, disable_env_checker=True, **env_kwargs)
    return env_wrapper(env) if env_wrapper is not None else env


def run_episode(
    env: Any,
    policy: Policy,
    seed: int,
    *,
    frames: list[np.ndarray] | None = None,
    pixels_per_metre: float = 40.0,
) -> EpisodeOutcome:
    """Run one round of ``policy`` in ``env`` from ``env.reset(seed=seed)`` to its end.

    Calls ``policy.reset(env)`` after the reset and ``policy.act(obs)`` before every step. Outcomes
    are read from the final step's info (keys ``arrived``, ``collided``, ``collision_kind``,
    ``done_time_s``, ``path_length_m``, ``min_clearance_m``, ``time_s`` and, if present,
    ``cbf_interventions_total``). The per-step log (module docstring) is collected from every step's
    ``cbf_*`` info keys and the core's current clearances, where present.

    Args:
        env: a gymnasium env with the team API (actions ``[N, 2]``).
        policy: a :class:`models.policies.base.Policy` (actions ``[N, 2]``, m/s and rad/s).
        seed: reset seed.
        frames: if given, a rendered frame (``envs.render.render_frame`` of
            ``env.unwrapped.core``) is appended after the reset and after every step.
        pixels_per_metre: scale of those frames, pixels per metre.

    Returns:
        The round's outcome.
    """
    start = time.perf_counter()
    obs, info = env.reset(seed=seed)
    policy.reset(env)
    if frames is not None:
        from envs.render import render_frame

        frames.append(render_frame(env.unwrapped.core, pixels_per_metre=pixels_per_metre))
    clearances = getattr(getattr(env.unwrapped, "core", None), "clearances", None)
    records: dict[str, list[Any]] = {}
    steps = 0
    terminated = truncated = False
    while not (terminated or truncated):
        action = policy.act(obs)
        obs, _, terminated, truncated, info = env.step(action)
        steps += 1
        for info_key, log_key in _INFO_LOG_KEYS.items():
            if info_key in info:
                records.setdefault(log_key, []).append(info[info_key])
        if "cbf_action" not in info:
            records.setdefault("action", []).append(_executed(env, action))
        if callable(clearances):
            records.setdefault("clearance_m", []).append(clearances())
        if frames is not None:
            frames.append(render_frame(env.unwrapped.core, pixels_per_metre=pixels_per_metre))
    return episode_outcome(
        seed,
        info,
        steps,
        bool(truncated) and not bool(terminated),
        start,
        steps_log=_steps_log(records, steps),
    )


def _executed(env: Any, action: Any) -> np.ndarray:
    """The action an unfiltered env executes: the policy's, clipped to the action space."""
    space = env.action_space
    return np.clip(np.asarray(action, dtype=float), space.low, space.high)


def _steps_log(records: Mapping[str, list[Any]], steps: int) -> dict[str, np.ndarray] | None:
    """The per-step log from the collected values (keys seen at every step), or None."""
    full = {key: values for key, values in records.items() if len(values) == steps}
    if not full:
        return None
    log: dict[str, np.ndarray] = {}
    for key, values in full.items():
        if key == "status":
            log[key] = np.asarray(values, dtype=str)
        else:
            log[key] = _rounded(np.stack([np.asarray(v, dtype=float) for v in values]))
    if "nominal" in full and "action" in full:
        change = np.stack(full["action"]).astype(float) - np.stack(full["nominal"]).astype(float)
        log["intervention"] = _rounded(np.linalg.norm(change, axis=-1))
    return log


def episode_outcome(
    seed: int,
    info: Mapping[str, Any],
    steps: int,
    truncated: bool,
    start_time: float,
    *,
    steps_log: dict[str, np.ndarray] | None = None,
) -> EpisodeOutcome:
    """Build the round's outcome from the last step's ``info`` (see :func:`run_episode`).

    ``steps_log`` (see the module docstring) is kept with it; its ``status`` gives the
    ``status_counts``.
    """
    arrived = np.asarray(info["arrived"], dtype=bool)
    collided = np.asarray(info["collided"], dtype=bool)
    kinds = list(info["collision_kind"])
    done_time = np.asarray(info["done_time_s"], dtype=float)
    path_length = np.asarray(info["path_length_m"], dtype=float)
    clearance = np.asarray(info["min_clearance_m"], dtype=float)
    num = arrived.shape[0]
    interventions = np.full(num, math.nan)
    if "cbf_interventions_total" in info:
        interventions = np.broadcast_to(
            np.asarray(info["cbf_interventions_total"], dtype=float), (num,)
        )
    robots = tuple(
        RobotOutcome(
            seed=int(seed),
            robot=n,
            success=bool(arrived[n] and not collided[n]),
            collision=bool(collided[n]),
            collision_kind=str(kinds[n]) if collided[n] else "",
            timeout=bool(not arrived[n] and not collided[n]),
            done_time_s=float(done_time[n]) if np.isfinite(done_time[n]) else math.nan,
            path_length_m=float(path_length[n]),
            min_clearance_m=float(clearance[n]),
            interventions=float(interventions[n]),
        )
        for n in range(num)
    )
    status_counts: dict[str, int] = {}
    if steps_log is not None and "status" in steps_log:
        names, counts = np.unique(steps_log["status"], return_counts=True)
        found = dict(zip(names.tolist(), counts.tolist(), strict=True))
        status_counts = {name: found.get(name, 0) for name in _status_names(names)}
    return EpisodeOutcome(
        seed=int(seed),
        duration_s=float(info["time_s"]),
        steps=int(steps),
        truncated=truncated,
        wall_time_s=time.perf_counter() - start_time,
        robots=robots,
        status_counts=status_counts,
        steps_log=steps_log,
    )


def scenario_label(scenario: Any) -> str:
    """Short name of a scenario for tables and folders: a built-in name as is, the file stem of
    a path (``"/x/circle_12.toml"`` -> ``"circle_12"``), the ``name`` of a ``Scenario``."""
    if isinstance(scenario, str | os.PathLike):
        return Path(scenario).stem
    return str(getattr(scenario, "name", scenario))


def _settings(obj: Any) -> dict[str, Any]:
    """Public scalar attributes of a policy (its gains), for telling setups apart."""
    scalars = (bool, int, float, str)
    return {
        k: v
        for k, v in sorted(getattr(obj, "__dict__", {}).items())
        if not k.startswith("_") and isinstance(v, scalars)
    }


def setup_fingerprint(
    method: str,
    scenario: str,
    policy: Any,
    env_wrapper: EnvWrapper | None,
    env_kwargs: Mapping[str, Any],
) -> dict[str, Any]:
    """What identifies a setup: a stored round is reused only when all of it matches."""
    wrapper = (
        None if env_wrapper is None else getattr(env_wrapper, "__qualname__", repr(env_wrapper))
    )
    return {
        "method": method,
        "scenario": scenario,
        "policy": f"{type(policy).__qualname__} {json.dumps(_settings(policy))}",
        "env_wrapper": wrapper,
        "env_kwargs": repr(sorted(env_kwargs.items())),
    }


def evaluate(
    policy: Policy,
    scenario: Any,
    seeds: Iterable[int] = range(20),
    *,
    env_wrapper: EnvWrapper | None = None,
    out_dir: str | os.PathLike | None = None,
    record_gif_seed: int | None = None,
    progress: bool = True,
    method: str | None = None,
    resume: bool = True,
    on_round: Callable[[EpisodeOutcome], None] | None = None,
    **env_kwargs: Any,
) -> EvaluationResult:
    """Evaluate ``policy`` on ``scenario`` for the given rounds (protocol: seeds 0..19).

    Args:
        policy: a :class:`models.policies.base.Policy` (actions ``[N, 2]``, m/s and rad/s).
        scenario: scenario name (``"sparse_4"``), TOML path or ``Scenario``.
        seeds: reset seeds, one round each.
        env_wrapper: ``env -> env`` applied to every env made (e.g. ``SafetyFilterWrapper``).
        out_dir: results directory; enables resuming (finished rounds are skipped) and the
            ``summary.json`` / ``robots.csv`` output.
        record_gif_seed: also save ``episode_seed<seed>.gif`` and ``trajectories_seed<seed>.png``
            of this round in ``out_dir``.
        progress: show a tqdm progress bar (stderr).
        method: name of the method in tables; defaults to the policy's class name.
        resume: reuse rounds stored in ``out_dir`` by the same setup (same method name,
            scenario, policy class and scalar gains, wrapper and env kwargs); False reruns all.
            Code changes are not detected: use a fresh ``out_dir`` (or False) after editing.
        on_round: called with each round it runs (not with the stored ones), once its files
            are written.
        **env_kwargs: passed to ``gymnasium.make`` (scenario overrides, ``lidar_noise_std``...).

    Returns:
        The evaluation result (rounds in the order of ``seeds``).

    Raises:
        ValueError: more than :data:`MAX_ROUNDS` seeds, or ``record_gif_seed`` without
            ``out_dir``.
    """
    from tqdm.auto import tqdm

    seeds = [int(s) for s in itertools.islice(seeds, MAX_ROUNDS + 1)]
    if len(seeds) > MAX_ROUNDS:
        raise ValueError(f"more than {MAX_ROUNDS} seeds (rounds) in one evaluation")
    method = method or type(policy).__name__
    scenario_name = scenario_label(scenario)
    if record_gif_seed is not None and out_dir is None:
        raise ValueError("record_gif_seed needs an out_dir to write the GIF to")
    fingerprint = setup_fingerprint(method, scenario_name, policy, env_wrapper, env_kwargs)
    out = Path(out_dir) if out_dir is not None else None

    done: dict[int, EpisodeOutcome] = {}
    if out is not None and resume:
        done = stored_episodes(out, seeds, fingerprint, record_gif_seed)
    todo = [s for s in seeds if s not in done]
    bar = tqdm(
        total=len(seeds),
        initial=len(seeds) - len(todo),
        desc=f"{method} / {scenario_name}",
        disable=not progress,
        leave=False,
    )
    env = make_env(scenario, env_wrapper, **env_kwargs) if todo else None
    try:
        for seed in todo:
            frames: list[np.ndarray] | None = [] if seed == record_gif_seed else None
            episode = run_episode(env, policy, seed, frames=frames)
            if out is not None:
                _save_episode(out, seed, fingerprint, episode)
                if frames is not None:
                    save_recording(env.unwrapped.core, frames, out, seed, method, scenario_name)
            done[seed] = episode
            bar.update(1)
            if on_round is not None:
                on_round(episode)
    finally:
        bar.close()
        if env is not None:
            env.close()

    result = EvaluationResult(
        method=method,
        scenario=scenario_name,
        episodes=[done[s] for s in seeds],
        env_kwargs={k: repr(v) for k, v in env_kwargs.items()},
    )
    if out is not None:
        result.save(out)
    return result


def stored_episodes(
    out: Path, seeds: list[int], fingerprint: dict[str, Any], record_gif_seed: int | None
) -> dict[int, EpisodeOutcome]:
    """The rounds of ``seeds`` stored in ``out`` by the setup ``fingerprint``, by seed (the
    round ``record_gif_seed`` only when its GIF was written too: else it reruns)."""
    done: dict[int, EpisodeOutcome] = {}
    for seed in seeds:
        stored = _load_episode(out, seed, fingerprint)
        if stored is not None:
            done[seed] = stored
    if record_gif_seed is not None and not (out / f"episode_seed{record_gif_seed}.gif").exists():
        done.pop(record_gif_seed, None)
    return done


def _save_episode(
    out: Path, seed: int, fingerprint: dict[str, Any], episode: EpisodeOutcome
) -> None:
    """Store round ``seed`` in ``out/episodes/`` under the setup ``fingerprint``."""
    write_text_atomic(episode_path(out, seed), episode_file_text(fingerprint, episode))


def episode_file_text(fingerprint: Mapping[str, Any], episode: EpisodeOutcome) -> str:
    """The text of a round's file (:func:`episode_path`): the setup's fingerprint and the
    round with its per-step log, as one line of JSON."""
    record = {"fingerprint": dict(fingerprint), "episode": episode.to_dict()}
    return json.dumps(record, separators=(",", ":")) + "\n"


def episode_path(out: Path, seed: int) -> Path:
    """Where round ``seed`` of the setup stored in ``out`` is written."""
    return out / "episodes" / f"seed_{seed:04d}.json"


def _load_episode(out: Path, seed: int, fingerprint: Mapping[str, Any]) -> EpisodeOutcome | None:
    """A stored round of the same setup, or None (missing, unreadable or another setup)."""
    path = episode_path(out, seed)
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if record.get("fingerprint") != dict(fingerprint):
        return None
    return EpisodeOutcome.from_dict(record["episode"])


def save_recording(
    core: Any, frames: list[np.ndarray], out: Path, seed: int, method: str, scenario: str
) -> None:
    """Write round ``seed``'s GIF (``episode_seed<seed>.gif``, from ``frames``) and trajectory
    plot (``trajectories_seed<seed>.png``, from the ``NavCore`` ``core``) into ``out``."""
    from envs.render import plot_core, save_episode

    save_episode(frames, out / f"episode_seed{seed}.gif")
    plot_core(
        core, out / f"trajectories_seed{seed}.png", title=f"{method} on {scenario}, seed {seed}"
    )


def _cell(summary: Mapping[str, Any]) -> str:
    return (
        f"{100 * summary['success_rate']:.2f}% / {100 * summary['collision_rate']:.2f}% / "
        f"{summary['done_time_s']:.1f} s"
    )


def _detail_cell(summary: Mapping[str, Any]) -> str:
    interventions = summary["interventions_per_robot_episode"]
    text = f"{100 * summary['timeout_rate']:.2f}% / {summary['min_clearance_m']:.3f} m"
    if math.isfinite(interventions):
        text += f" / {interventions:.1f}"
    return text


def format_table(
    results: Mapping[str, EvaluationResult | Iterable[EvaluationResult]], *, details: bool = False
) -> str:
    """Markdown table in the style of the paper's Table I: methods x scenarios.

    Args:
        results: method name -> its results, one ``EvaluationResult`` or several (one per
            scenario; the column is read from ``result.scenario``).
        details: add a second table with timeout rate / smallest clearance (m) / filter
            interventions per robot-episode (when reported).

    Returns:
        The table(s); cells read "success / collision / done time".
    """
    rows: dict[str, dict[str, Mapping[str, Any]]] = {}
    scenarios: list[str] = []
    for name, value in results.items():
        items = [value] if isinstance(value, EvaluationResult) else list(value)
        for result in items:
            rows.setdefault(name, {})[result.scenario] = result.summary()
            if result.scenario not in scenarios:
                scenarios.append(result.scenario)

    def table(header: str, cell: Callable[[Mapping[str, Any]], str]) -> list[str]:
        lines = [
            "| method | " + " | ".join(f"{s} {header}" for s in scenarios) + " |",
            "|---|" + "---|" * len(scenarios),
        ]
        for name, by_scenario in rows.items():
            cells = [cell(by_scenario[s]) if s in by_scenario else "-" for s in scenarios]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        return lines

    lines = table("succ / coll / time", _cell)
    if details:
        lines += ["", *table("timeout / min clearance / interventions", _detail_cell)]
    return "\n".join(lines)
