"""Environment wrappers that pass every robot's action through a safety layer.

The layer is any :class:`cbfqp.safety_layer.SafetyLayer` (keyword ``layer``); by default the
costmap CBF filter ``SafetyFilter(config, world_model, solver)``. Both wrappers keep the last
observation, filter the policy's nominal actions with it before the wrapped env steps (the env
receives exactly ``info["cbf_action"]``), and report in ``info``:

* ``cbf_interventions``: bool, whether the layer changed the robot's action this step
  (status != ``"unchanged"``; a mere box projection is not counted),
* ``cbf_interventions_total``: int, the running count since the last reset,
* ``cbf_status``: the layer's status, ``cbf_r_c``: the safety reward ``r_c`` (dimensionless,
  <= 0),
* ``cbf_slack`` (m, >= 0), ``cbf_nominal_action`` and ``cbf_action`` (v m/s, w rad/s).

:class:`SafetyFilterWrapper` (Gymnasium) gives arrays with a leading robot axis ``N`` (and
``cbf_status`` a list); :class:`SafetyFilterParallelWrapper` (PettingZoo) gives the same keys
per agent, as Python scalars (the actions as ``[2]`` arrays). ``cbf_reward_weight`` (default
0) adds ``weight * r_c`` to the reward, the paper's reward feedback ``r = r_g + r_c`` (IV-B)
with weight 1.

Nothing here imports the simulator: any env whose observations follow ``docs/conventions.md``
works (Gymnasium: dict ``costmap [N, K, H, W]``, ``velocity [N, 2]``, ...; action ``[N, 2]``).
This is the one module of ``cbfqp`` that imports gymnasium and pettingzoo (the ``sim``
dependencies); ``import cbfqp`` does not load it.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from pettingzoo.utils import BaseParallelWrapper

from cbfqp.config import FilterConfig
from cbfqp.safety_filter import SafetyFilter
from cbfqp.safety_layer import SafetyLayer, SafetyLayerResult
from cbfqp.world_model import WorldModel


def _make_layer(
    layer: SafetyLayer | None,
    config: FilterConfig | None,
    world_model: WorldModel | None,
    solver: str | None,
) -> SafetyLayer:
    """``layer``, or the CBF filter built from the other keywords (not both)."""
    if layer is None:
        return SafetyFilter(config, world_model, solver)
    if config is not None or world_model is not None or solver is not None:
        raise ValueError("give either layer or config / world_model / solver, not both")
    return layer


def _info(result: SafetyLayerResult, totals: np.ndarray, sent: np.ndarray) -> dict[str, Any]:
    """The ``cbf_*`` info keys (module docstring); ``sent`` is what the env receives."""
    return {
        "cbf_interventions": np.asarray(result.intervened, dtype=bool),
        "cbf_interventions_total": totals.copy(),
        "cbf_status": list(result.status),
        "cbf_r_c": result.r_c.copy(),
        "cbf_slack": result.slack.copy(),
        "cbf_nominal_action": result.nominal.copy(),
        "cbf_action": sent.copy(),
    }


def _item(value: Any) -> Any:
    """A numpy scalar as the Python scalar (for PettingZoo's per-agent infos); else as is."""
    return value.item() if isinstance(value, np.generic) else value


class SafetyFilterWrapper(gymnasium.Wrapper):
    """Gymnasium wrapper for a team env (action ``[N, 2]``, observations with leading N).

    Args:
        env: the team env (e.g. ``envs.MultiRobotNavGymEnv``).
        layer: the safety layer; by default ``SafetyFilter(config, world_model, solver)``
            (see :class:`cbfqp.SafetyFilter`). Giving both ``layer`` and one of the three
            raises ``ValueError``.
        config, world_model, solver: passed to the default :class:`cbfqp.SafetyFilter`.
        cbf_reward_weight: the reward gets ``cbf_reward_weight * sum(r_c)`` added
            (dimensionless weight; ``r_c <= 0``, so a positive weight penalises).

    Attributes:
        layer: the safety layer in use.
        last_result: the layer's result of the last step (None before the first step).
    """

    def __init__(
        self,
        env: gymnasium.Env,
        layer: SafetyLayer | None = None,
        *,
        config: FilterConfig | None = None,
        world_model: WorldModel | None = None,
        solver: str | None = None,
        cbf_reward_weight: float = 0.0,
    ) -> None:
        super().__init__(env)
        self.layer = _make_layer(layer, config, world_model, solver)
        self.cbf_reward_weight = float(cbf_reward_weight)
        self.last_result: SafetyLayerResult | None = None
        self._obs: dict[str, np.ndarray] | None = None
        self._totals = np.zeros(0, dtype=np.int64)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Reset the env; ``info["cbf_interventions_total"]`` is int64 zeros ``[N]``."""
        obs, info = self.env.reset(seed=seed, options=options)
        self._obs = obs
        self._totals = np.zeros(np.asarray(obs["velocity"]).shape[0], dtype=np.int64)
        self.last_result = None
        info["cbf_interventions_total"] = self._totals.copy()
        return obs, info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        """Filter ``action [N, 2]`` (m/s, rad/s) with the last observation, then step the env
        with the safe actions (cast to the dtype of a Box action space); ``RuntimeError`` before
        :meth:`reset`. Adds the ``cbf_*`` keys (module docstring) to ``info``."""
        if self._obs is None:
            raise RuntimeError("SafetyFilterWrapper.step called before reset")
        result = self.layer.filter(self._obs, action)
        self._totals += np.asarray(result.intervened, dtype=np.int64)
        safe = result.action
        if isinstance(self.action_space, gymnasium.spaces.Box):
            safe = safe.astype(self.action_space.dtype)
        extra = _info(result, self._totals, safe)  # before the env can touch ``safe``
        obs, reward, terminated, truncated, info = self.env.step(safe)
        self._obs = obs
        self.last_result = result
        info.update(extra)
        if self.cbf_reward_weight:
            reward = float(reward) + self.cbf_reward_weight * float(result.r_c.sum())
        return obs, reward, terminated, truncated, info


class SafetyFilterParallelWrapper(BaseParallelWrapper):
    """PettingZoo ``ParallelEnv`` wrapper: filters every acting agent's action in one batch
    (the agents' ``costmap`` and ``velocity`` stacked in the order of the actions dict).

    Args as :class:`SafetyFilterWrapper`; ``cbf_reward_weight * r_c`` is added per agent.
    """

    def __init__(
        self,
        env: Any,
        layer: SafetyLayer | None = None,
        *,
        config: FilterConfig | None = None,
        world_model: WorldModel | None = None,
        solver: str | None = None,
        cbf_reward_weight: float = 0.0,
    ) -> None:
        super().__init__(env)
        self.layer = _make_layer(layer, config, world_model, solver)
        self.cbf_reward_weight = float(cbf_reward_weight)
        self.last_result: SafetyLayerResult | None = None
        self._obs: dict[Any, dict[str, np.ndarray]] = {}
        self._totals: dict[Any, int] = {}

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[Any, Any], dict[Any, dict[str, Any]]]:
        """Reset the env; each agent's ``info["cbf_interventions_total"]`` is 0."""
        obs, infos = self.env.reset(seed=seed, options=options)
        self._obs = dict(obs)
        self._totals = dict.fromkeys(obs, 0)
        self.last_result = None
        for info in infos.values():
            info["cbf_interventions_total"] = 0
        return obs, infos

    def step(self, actions: dict[Any, Any]) -> tuple[dict, dict, dict, dict, dict]:
        """Filter the agents' actions ``[2]`` (m/s, rad/s) in one batch, then step the env with
        the safe ones (float32); ``RuntimeError`` for an agent without an observation. Adds the
        ``cbf_*`` keys (module docstring; scalars as Python scalars) to each agent's info."""
        agents = [a for a in actions if a in self._obs]
        if len(agents) != len(actions):
            missing = sorted(str(a) for a in actions if a not in self._obs)
            raise RuntimeError(f"no observation for agent(s) {missing}; call reset first")
        safe_actions = dict(actions)
        per_agent: dict[Any, dict[str, Any]] = {}
        if agents:
            keys = ("costmap", "velocity")
            batch = {k: np.stack([np.asarray(self._obs[a][k]) for a in agents]) for k in keys}
            nominal = np.stack([np.asarray(actions[a], dtype=np.float64) for a in agents])
            result = self.layer.filter(batch, nominal)
            self.last_result = result
            sent = np.asarray(result.action, dtype=np.float32)
            for k, agent in enumerate(agents):
                self._totals[agent] = self._totals.get(agent, 0) + int(result.intervened[k])
                safe_actions[agent] = sent[k]
            batch_info = _info(result, np.array([self._totals[a] for a in agents]), sent)
            for k, agent in enumerate(agents):
                per_agent[agent] = {key: _item(values[k]) for key, values in batch_info.items()}
        obs, rewards, terminations, truncations, infos = self.env.step(safe_actions)
        self._obs.update(obs)
        for agent, extra in per_agent.items():
            infos.setdefault(agent, {}).update(extra)
            if self.cbf_reward_weight and agent in rewards:
                rewards[agent] = float(rewards[agent]) + self.cbf_reward_weight * extra["cbf_r_c"]
        return obs, rewards, terminations, truncations, infos
