"""Gymnasium API: the whole team as one agent (leading robot axis N in every array)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar

import gymnasium
import numpy as np
from gymnasium import spaces

from envs.core import CORE_OPTIONS, V_MAX, V_MIN, W_MAX, W_MIN, NavCore
from envs.reward import REWARD_TERMS
from envs.scenario import Scenario, load_scenario

RESET_OPTIONS = frozenset({"starts", "headings", "goals"})


def build_core(scenario: Scenario | str | Path, overrides: dict[str, Any]) -> NavCore:
    """A NavCore from a scenario and mixed keyword overrides.

    Keys in :data:`envs.core.CORE_OPTIONS` (``lidar_noise_std``, ``num_beams``, ``max_range``,
    ``history``, ``grid_size``, ``resolution``, ``reward``) configure the core; every other key
    overrides a scenario field (``num_robots``, ``time_limit_s``, ``sampling``, ...).
    """
    core_kwargs = {k: v for k, v in overrides.items() if k in CORE_OPTIONS}
    scenario_kwargs = {k: v for k, v in overrides.items() if k not in CORE_OPTIONS}
    return NavCore(load_scenario(scenario, **scenario_kwargs), **core_kwargs)


def robot_observation_space(core: NavCore) -> spaces.Dict:
    """Observation space of one robot (float32 boxes, see :meth:`NavCore.observe`)."""
    k, b, g = core.history, core.num_beams, core.grid_size
    reach = float(np.hypot(*core.scenario.arena_size))
    f32 = np.float32
    return spaces.Dict(
        {
            "costmap": spaces.Box(0.0, 1.0, (k, g, g), f32),
            "velocity": spaces.Box(np.array([V_MIN, W_MIN], f32), np.array([V_MAX, W_MAX], f32)),
            "goal": spaces.Box(-reach, reach, (2,), f32),
            "scan": spaces.Box(0.0, core.max_range, (k, b), f32),
        }
    )


def robot_action_space() -> spaces.Box:
    """Action space of one robot: (v m/s, w rad/s) physical bounds."""
    return spaces.Box(np.array([V_MIN, W_MIN], np.float32), np.array([V_MAX, W_MAX], np.float32))


def parse_reset_options(options: dict[str, Any] | None) -> dict[str, Any]:
    """Reset options used by the core: ``starts`` [N, 2], ``headings`` [N], ``goals`` [N, 2].

    Other keys are ignored (Gymnasium / PettingZoo convention).
    """
    return {k: v for k, v in (options or {}).items() if k in RESET_OPTIONS}


class CoreEnvMixin:
    """What both APIs share: the :class:`NavCore`, the render mode and its frames."""

    metadata: ClassVar[dict[str, Any]]

    def _init_core(
        self,
        scenario: Scenario | str | Path,
        render_mode: str | None,
        render_kwargs: dict[str, Any] | None,
        overrides: dict[str, Any],
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self.render_kwargs = dict(render_kwargs or {})
        self.core = build_core(scenario, overrides)

    def render(self) -> np.ndarray | None:
        """An RGB frame [H, W, 3] uint8 when ``render_mode == "rgb_array"``, else None."""
        if self.render_mode != "rgb_array":
            return None
        from envs.render import render_frame

        return render_frame(self.core, **self.render_kwargs)


class MultiRobotNavGymEnv(CoreEnvMixin, gymnasium.Env):
    """Team navigation env: observation Dict with leading robot axis, action Box (N, 2).

    Reward: the sum of the robots' rewards (float). ``terminated`` when every robot has arrived
    or collided; ``truncated`` at the scenario time limit. ``info`` keys (arrays [N] unless
    noted): ``robot_reward``, ``reward_terms`` (dict: progress, arrival, collision, proximity ->
    [N]), ``arrived``, ``collided``, ``collision_kind`` (list of "", "robot", "obstacle",
    "wall"), ``done_time_s`` (+inf while not done), ``path_length_m``, ``min_clearance_m``,
    ``time_s`` (float), ``clipped_actions`` (int, this step), ``clipped_actions_total``.

    Args:
        scenario: built-in name, TOML path or :class:`Scenario`.
        render_mode: None or "rgb_array" (frames from ``envs.render.render_frame``).
        render_kwargs: keyword arguments for ``render_frame`` (``show_lidar`` ...).
        **overrides: core options and scenario-field overrides (see :func:`build_core`).
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        scenario: Scenario | str | Path = "sparse_4",
        render_mode: str | None = None,
        render_kwargs: dict[str, Any] | None = None,
        **overrides: Any,
    ) -> None:
        self._init_core(scenario, render_mode, render_kwargs, overrides)
        n = self.core.num_robots
        per_robot = robot_observation_space(self.core)
        self.observation_space = spaces.Dict(
            {
                key: spaces.Box(
                    np.broadcast_to(box.low, (n, *box.shape)).copy(),
                    np.broadcast_to(box.high, (n, *box.shape)).copy(),
                    dtype=np.float32,
                )
                for key, box in per_robot.spaces.items()
            }
        )
        act = robot_action_space()
        self.action_space = spaces.Box(
            np.tile(act.low, (n, 1)), np.tile(act.high, (n, 1)), dtype=np.float32
        )

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Reset; ``options`` may give ``starts``, ``headings``, ``goals`` (world frame)."""
        super().reset(seed=seed)
        self.core.reset(self.np_random, **parse_reset_options(options))
        info = self.core.info()
        n = self.core.num_robots
        info["robot_reward"] = np.zeros(n)
        info["reward_terms"] = {k: np.zeros(n) for k in REWARD_TERMS}
        return self.core.observe(), info

    def step(
        self, action: np.ndarray
    ) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        """Advance all robots by dt = 0.1 s with ``action`` [N, 2] = (v, w) physical units."""
        result = self.core.step(action)
        info = self.core.info(result.clipped)
        info["robot_reward"] = result.rewards
        info["reward_terms"] = result.reward_terms
        reward = float(result.rewards.sum())
        return self.core.observe(), reward, result.terminated, result.truncated, info
