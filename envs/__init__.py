"""Multi-robot navigation simulator (closed-form geometry, lidar, stacked costmaps) for cbfqp.

- :class:`MultiRobotNavEnv`: PettingZoo ``ParallelEnv``, one agent per robot.
- :class:`MultiRobotNavGymEnv`: Gymnasium env, the team as one agent; registered as
  ``"cbfqp/MultiRobotNav-v0"`` on ``import envs``.
- :class:`NavCore`: the physics + sensing core both share (``env.unwrapped.core``).
- :func:`load_scenario`, :func:`available_scenarios`: scenarios as TOML data.

Gymnasium 1.x no longer loads ``gymnasium.envs`` entry-point plugins by itself; the env becomes
available after ``import envs`` or through ``gymnasium.make("envs:cbfqp/MultiRobotNav-v0")``.
:func:`register_envs` (the declared entry point) may be called any number of times.
"""

from envs.core import NavCore, StepResult
from envs.gym_env import MultiRobotNavGymEnv
from envs.pettingzoo_env import MultiRobotNavEnv
from envs.reward import RewardConfig
from envs.scenario import (
    CircleObstacle,
    PolygonObstacle,
    Scenario,
    available_scenarios,
    load_scenario,
)

GYM_ENV_ID = "cbfqp/MultiRobotNav-v0"

__all__ = [
    "GYM_ENV_ID",
    "CircleObstacle",
    "MultiRobotNavEnv",
    "MultiRobotNavGymEnv",
    "NavCore",
    "PolygonObstacle",
    "RewardConfig",
    "Scenario",
    "StepResult",
    "available_scenarios",
    "load_scenario",
    "register_envs",
]


def register_envs() -> None:
    """Register ``"cbfqp/MultiRobotNav-v0"`` with Gymnasium (idempotent)."""
    import gymnasium

    if GYM_ENV_ID not in gymnasium.registry:
        gymnasium.register(id=GYM_ENV_ID, entry_point="envs.gym_env:MultiRobotNavGymEnv")


register_envs()
