"""PettingZoo ParallelEnv API: one agent per robot, "robot_0", "robot_1", ..."""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv

from envs.gym_env import (
    CoreEnvMixin,
    parse_reset_options,
    robot_action_space,
    robot_observation_space,
)
from envs.reward import REWARD_TERMS
from envs.scenario import Scenario


class MultiRobotNavEnv(CoreEnvMixin, ParallelEnv):
    """Multi-robot navigation, one PettingZoo agent per robot.

    Observations per agent: ``costmap`` [K, H, W], ``velocity`` [2], ``goal`` [2], ``scan``
    [K, B] (float32; see :meth:`envs.core.NavCore.observe`). Actions: (v m/s, w rad/s). An agent
    terminates when its robot arrives or collides (it then leaves ``agents`` but its robot stays
    in the world as an obstacle); all remaining agents truncate at the scenario time limit.
    ``infos[agent]`` holds the Gymnasium env's info keys as scalars for that robot.

    Args:
        scenario: built-in name, TOML path or :class:`Scenario`.
        render_mode: None or "rgb_array".
        render_kwargs: keyword arguments for ``envs.render.render_frame``.
        **overrides: core options and scenario overrides (see :func:`envs.gym_env.build_core`).
    """

    metadata: ClassVar[dict[str, Any]] = {
        "name": "cbfqp_multi_robot_nav_v0",
        "render_modes": ["rgb_array"],
        "render_fps": 10,
        "is_parallelizable": True,
    }

    def __init__(
        self,
        scenario: Scenario | str | Path = "sparse_4",
        render_mode: str | None = None,
        render_kwargs: dict[str, Any] | None = None,
        **overrides: Any,
    ) -> None:
        self._init_core(scenario, render_mode, render_kwargs, overrides)
        self.possible_agents = [f"robot_{i}" for i in range(self.core.num_robots)]
        self.agents: list[str] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        obs_space = robot_observation_space(self.core)
        self.observation_spaces = {
            a: spaces.Dict(dict(obs_space.spaces.items())) for a in self.possible_agents
        }
        self.action_spaces = {a: robot_action_space() for a in self.possible_agents}
        self._np_random: np.random.Generator | None = None

    def observation_space(self, agent: str) -> spaces.Space:
        """Observation space of ``agent``."""
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Space:
        """Action space of ``agent``."""
        return self.action_spaces[agent]

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, dict[str, np.ndarray]], dict[str, dict[str, Any]]]:
        """Reset; ``options`` may give ``starts``, ``headings``, ``goals`` (world frame)."""
        if seed is not None or self._np_random is None:
            self._np_random, _ = seeding.np_random(seed)
        self.core.reset(self._np_random, **parse_reset_options(options))
        self.agents = list(self.possible_agents)
        zeros = np.zeros(self.core.num_robots)
        infos = self._infos(self.core.info(), zeros, dict.fromkeys(REWARD_TERMS, zeros))
        return self._observations(self.agents), infos

    def step(self, actions: dict[str, np.ndarray]) -> tuple[dict, dict, dict, dict, dict]:
        """Advance dt = 0.1 s. ``actions`` maps every live agent to (v, w).

        Raises:
            ValueError: an unknown agent, a live agent without an action, or a bad action.
        """
        unknown = sorted(set(actions) - set(self.possible_agents))
        if unknown:
            raise ValueError(f"actions for unknown agent(s) {unknown}")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"no action for live agent(s) {missing}")
        live = list(self.agents)
        batch = np.zeros((self.core.num_robots, 2))
        for agent in live:
            value = np.asarray(actions[agent], dtype=float)
            if value.shape != (2,):
                raise ValueError(
                    f"{agent}: action must have shape (2,) = (v, w), got {value.shape}"
                )
            batch[self._index[agent]] = value
        result = self.core.step(batch)
        infos = self._infos(
            self.core.info(result.clipped), result.rewards, result.reward_terms, live
        )
        rewards = {a: float(result.rewards[self._index[a]]) for a in live}
        done = ~self.core.active
        terminations = {a: bool(done[self._index[a]]) for a in live}
        truncations = {a: bool(result.truncated and not terminations[a]) for a in live}
        observations = self._observations(live)
        self.agents = [a for a in live if not (terminations[a] or truncations[a])]
        return observations, rewards, terminations, truncations, infos

    def _observations(self, agents: list[str]) -> dict[str, dict[str, np.ndarray]]:
        batch = self.core.observe()
        return {a: {k: v[self._index[a]] for k, v in batch.items()} for a in agents}

    def _infos(
        self,
        info: dict[str, Any],
        rewards: np.ndarray,
        terms: dict[str, np.ndarray],
        agents: list[str] | None = None,
    ) -> dict[str, dict[str, Any]]:
        # Every [N] array becomes a list of Python scalars once (``tolist`` gives what
        # ``_scalar`` gives for each entry), then each agent's entry indexes the lists.
        columns = {
            key: (value if key == "time_s" else _column(value)) for key, value in info.items()
        }
        robot_reward = _column(np.asarray(rewards, dtype=float))
        term_columns = {k: _column(np.asarray(v, dtype=float)) for k, v in terms.items()}
        out = {}
        for agent in self.agents if agents is None else agents:
            i = self._index[agent]
            entry = {
                key: (value if key == "time_s" else value[i]) for key, value in columns.items()
            }
            entry["robot_reward"] = robot_reward[i]
            entry["reward_terms"] = {k: v[i] for k, v in term_columns.items()}
            out[agent] = entry
        return out

    def close(self) -> None:
        """Nothing to release."""

    def state(self) -> np.ndarray:
        """Global state: per robot (x, y, heading, v, w, goal x, goal y), world frame, [N, 7]."""
        core = self.core
        return np.concatenate(
            [core.positions, core.headings[:, None], core.velocities, core.goals], axis=1
        ).astype(np.float32)


def _column(values: Any) -> list[Any]:
    """An [N] array (or sequence) as a list of Python scalars (:func:`_scalar` of each)."""
    if isinstance(values, np.ndarray) and values.dtype.kind in "biuf":
        return values.tolist()
    return [_scalar(v) for v in values]


def _scalar(value: Any) -> Any:
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    return value
