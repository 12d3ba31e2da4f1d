"""TD3 on gymnasium's ``Pendulum-v1``: the check of the learner on a task with a known answer.

Before blaming the navigation task for a failed training run, the TD3 core
(:mod:`models.rl.td3`) and the replay memory (:mod:`models.rl.replay`) must solve Pendulum:
a mean return of at least -250 within 20,000 steps (a random policy scores about -1,200).

    python -m models.rl.pendulum --total-steps 20000 --seed 0

Prints a progress bar and, last, one JSON line with the evaluation return of the final
deterministic policy; ``--out DIR`` also writes ``returns.csv`` (episode, step, return).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from envs.files import csv_text, write_text_atomic
from models import cli_util
from models.rl.replay import Field, ReplayBuffer
from models.rl.td3 import TD3, TD3Config, scale_action


@dataclass
class Args:
    seed: int = 0
    """seeds the env, the networks, the exploration noise and the replay sampling"""
    total_steps: int = 20_000
    """environment steps (Pendulum episodes are 200 steps)"""
    learning_starts: int = 1_000
    """uniformly random actions for this many steps before the policy acts and learns"""
    batch_size: int = 128
    """transitions per TD3 update (one update per environment step)"""
    exploration_noise: float = 0.1
    """std of the Gaussian noise added to the policy's normalised action while training"""
    learning_rate: float = 1e-3
    """Adam learning rate of actor and critics"""
    hidden: int = 256
    """width of the two hidden layers of actor and critics"""
    eval_episodes: int = 10
    """episodes of the final deterministic policy that give the reported return"""
    threads: int = 2
    """torch CPU threads"""
    out: Path | None = None
    """directory for returns.csv (nothing written when None)"""
    progress: bool = True
    """show a progress bar"""


def mlp(inputs: int, outputs: int, hidden: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Linear(inputs, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
        nn.Linear(hidden, outputs),
    )  # fmt: skip


class Actor(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int, hidden: int) -> None:
        super().__init__()
        self.net = mlp(obs_dim, act_dim, hidden)

    def pre_activation(self, obs: torch.Tensor) -> torch.Tensor:
        """The output before the tanh (what ``TD3Config.pre_activation_weight`` penalises)."""
        return self.net(obs)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.pre_activation(obs))


class TwinCritic(nn.Module):
    """Two independent Q networks (no shared trunk: the observation is tiny)."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: int) -> None:
        super().__init__()
        self.q1, self.q2 = mlp(obs_dim + act_dim, 1, hidden), mlp(obs_dim + act_dim, 1, hidden)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, ...]:
        x = torch.cat([obs, action], dim=-1)
        return self.q1(x).squeeze(-1), self.q2(x).squeeze(-1)


def evaluate_policy(
    agent: TD3, seed: int, episodes: int, low: np.ndarray, high: np.ndarray
) -> float:
    """Mean return of the deterministic policy over ``episodes`` episodes (env seeds from
    ``seed`` on)."""
    env = gym.make("Pendulum-v1")
    returns = []
    for k in range(episodes):
        obs, _ = env.reset(seed=seed + k)
        total, done = 0.0, False
        while not done:
            a = agent.act(torch.as_tensor(obs, dtype=torch.float32)[None])[0]
            obs, reward, terminated, truncated, _ = env.step(scale_action(a, low, high))
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    env.close()
    return float(np.mean(returns))


def train(args: Args) -> dict:
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    env = gym.make("Pendulum-v1")
    obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
    low, high = env.action_space.low.astype(np.float64), env.action_space.high.astype(np.float64)
    config = TD3Config(
        actor_lr=args.learning_rate, critic_lr=args.learning_rate, policy_noise=0.2,
        noise_clip=0.5,
    )  # fmt: skip
    agent = TD3(Actor(obs_dim, act_dim, args.hidden), TwinCritic(obs_dim, act_dim, args.hidden),
                config, seed=args.seed)  # fmt: skip
    buffer = ReplayBuffer(
        args.total_steps, {"x": Field((obs_dim,))},
        {"action": Field((act_dim,)), "reward": Field(()), "done": Field(())}, seed=args.seed,
    )  # fmt: skip

    obs, _ = env.reset(seed=args.seed)
    env.action_space.seed(args.seed)
    slot = buffer.start({"x": obs[None]})
    episode_return, returns = 0.0, []
    for step in tqdm(range(args.total_steps), disable=not args.progress, desc="pendulum td3"):
        if step < args.learning_starts:
            action = rng.uniform(-1.0, 1.0, act_dim)
        else:
            action = agent.act(torch.as_tensor(obs, dtype=torch.float32)[None])[0]
            action = np.clip(action + rng.normal(0.0, args.exploration_noise, act_dim), -1, 1)
        next_obs, reward, terminated, truncated, _ = env.step(scale_action(action, low, high))
        slot = buffer.add(
            slot, {"x": next_obs[None]}, action=action[None], reward=np.array([reward]),
            done=np.array([float(terminated)]),
        )  # fmt: skip
        episode_return += float(reward)
        obs = next_obs
        if terminated or truncated:
            returns.append((step + 1, episode_return))
            obs, _ = env.reset()
            slot = buffer.start({"x": obs[None]})
            episode_return = 0.0
        if step >= args.learning_starts:
            batch = {k: torch.as_tensor(v) for k, v in buffer.sample(args.batch_size).items()}
            agent.update(batch["obs/x"], batch["action"], batch["reward"], batch["next_obs/x"],
                         batch["done"])  # fmt: skip
    env.close()
    result = {
        "args": {k: str(v) if isinstance(v, Path) else v for k, v in asdict(args).items()},
        "episodes": len(returns),
        "last_5_training_returns": float(np.mean([r for _, r in returns[-5:]])),
        "eval_return": evaluate_policy(agent, 10_000 + args.seed, args.eval_episodes, low, high),
    }
    if args.out is not None:
        rows = ((k, s, f"{r:.3f}") for k, (s, r) in enumerate(returns))
        text = csv_text(rows, ["episode", "step", "return"])
        write_text_atomic(Path(args.out) / "returns.csv", text)
    return result


def main(argv: list[str] | None = None) -> None:
    """``python -m models.rl.pendulum``: parse :class:`Args`, train, print one JSON line."""
    args = cli_util.parse(Args, argv, "python -m models.rl.pendulum")
    print(json.dumps(train(args)))


if __name__ == "__main__":
    main()
