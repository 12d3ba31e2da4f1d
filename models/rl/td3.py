"""TD3 (Fujimoto, van Hoof and Meger, 2018): the learner shared by every trained policy.

Actions live in the normalised box ``[-1, 1]^d``; the caller maps them to the environment's
box (for the robots: ``v`` in m/s, ``w`` in rad/s, see :func:`scale_action`). Observations are
whatever the networks take: a tensor, or a dict of tensors (costmaps, goal, velocity).

The twin critic is ONE module, ``critic(obs, action) -> (q1, q2)`` (each ``[B]``), so that an
observation trunk can be shared by both heads (computed once per update) or kept apart (two
independent networks inside the module, as in the paper of TD3).

One :meth:`TD3.update` on a batch ``(obs, action, reward, next_obs, done)``:

1. target smoothing: ``a' = clip(pi_target(s') + clip(N(0, policy_noise), +-noise_clip), -1, 1)``;
2. ``y = r + gamma (1 - done) min(Q1_target, Q2_target)(s', a')`` (``done`` means terminated,
   not truncated: a time limit bootstraps);
3. both critics regress ``y`` (mean squared error, summed over the two heads);
4. every ``policy_delay``-th update, the actor ascends ``Q1(s, pi(s))`` and all target networks
   move by Polyak averaging with factor ``tau``.

Pre-activation penalty (``pre_activation_weight`` ``c``, 0 by default): the actor's loss gains
``c * mean_B sum_d u_d^2`` with ``u`` the actor's output *before* its tanh (``pi = tanh(u)``),
as rlkit's DDPG offers. Without it nothing bounds ``u``: an actor pushed to a bound of the box
(a speed of 0, say) drifts to ``|u| >> 1``, where ``tanh' = 1 - tanh(u)^2`` all but cancels the
critic's gradient, and it stays at the bound after the critic has changed its mind. With ``c >
0`` the actor must have a method ``pre_activation(obs) -> u`` (``forward = tanh o
pre_activation``).

Speed (:class:`UpdateSpeed`, every switch on by default): the actor step runs the critic with
its parameters frozen, so the backward pass stops at the critic's inputs instead of filling
weight gradients that the step throws away (with a shared trunk, the critic's whole trunk drops
out of that backward pass: its input is the observation, which needs no gradient); it evaluates
only the first head when the critic offers ``first_q(obs, action) -> q1`` (the second head's
output is not used); and the Polyak step moves every target tensor in one ``torch._foreach_lerp_``
call. Each switch gives the same numbers, bit for bit (tested), in less time (the figures:
``cbfqp bench td3-update``, ``docs/benchmarks.md``).

Randomness (target noise) comes from the agent's own ``torch.Generator``, saved with
:meth:`TD3.state_dict`, so a resumed run draws the same noise as an uninterrupted one.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from cbfqp.specs import Int, Interval, Real, Spec, validate_fields

Obs = torch.Tensor | dict[str, torch.Tensor]


@dataclass(frozen=True)
class TD3Config:
    """TD3 hyper-parameters. Noise scales are in normalised action units (the box is [-1, 1]).

    Each field is checked by ``_TD3_SPECS`` (:mod:`cbfqp.specs`), e.g. ``TD3Config.tau must
    be a finite number in (0, 1], got 0``."""

    gamma: float = 0.99
    """discount factor per environment step"""
    tau: float = 0.005
    """Polyak factor of the target networks (fraction of the online weights per update)"""
    actor_lr: float = 1e-4
    """Adam learning rate of the actor"""
    critic_lr: float = 1e-4
    """Adam learning rate of the twin critic"""
    policy_noise: float = 0.1
    """std of the Gaussian target-policy smoothing noise"""
    noise_clip: float = 0.15
    """the smoothing noise is clipped to +- this"""
    policy_delay: int = 2
    """the actor and the targets are updated every this many critic updates"""
    pre_activation_weight: float = 0.0
    """weight of the penalty on the actor's squared pre-tanh outputs (module docstring; 0: none)"""

    def __post_init__(self) -> None:
        validate_fields(self, _TD3_SPECS)


_POSITIVE = Interval(0.0, low_open=True)
_TD3_SPECS: Mapping[str, Spec] = {
    "gamma": Real(Interval(0.0, 1.0)),
    "tau": Real(Interval(0.0, 1.0, low_open=True)),
    "actor_lr": Real(_POSITIVE),
    "critic_lr": Real(_POSITIVE),
    "policy_noise": Real(Interval(0.0)),
    "noise_clip": Real(Interval(0.0)),
    "policy_delay": Int(Interval(1)),
    "pre_activation_weight": Real(Interval(0.0)),
}


@dataclass(frozen=True)
class UpdateSpeed:
    """How :meth:`TD3.update` computes its step (module docstring). Every switch gives the same
    numbers, bit for bit, as the switch off; they exist so that ``cbfqp bench td3-update`` can
    time each one. Not part of a checkpoint."""

    freeze_critic: bool = True
    """the actor step runs the critic with ``requires_grad`` off on its parameters (no weight
    gradients of the critic in the actor's backward pass)"""
    first_head_only: bool = True
    """the actor step evaluates the critic's first head alone, through ``critic.first_q``
    when the critic has it"""
    foreach_polyak: bool = True
    """the target networks move by one ``torch._foreach_lerp_`` over all their tensors, not
    one ``lerp_`` per tensor"""


def scale_action(normalised: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Map actions from ``[-1, 1]`` to the box ``[low, high]`` (affine, per dimension)."""
    return low + (np.asarray(normalised, dtype=np.float64) + 1.0) * 0.5 * (high - low)


def normalise_action(action: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Inverse of :func:`scale_action`: the box ``[low, high]`` to ``[-1, 1]``."""
    return 2.0 * (np.asarray(action, dtype=np.float64) - low) / (high - low) - 1.0


class TD3:
    """The TD3 learner around an ``actor(obs) -> [B, d]`` in ``[-1, 1]`` (tanh output) and a
    twin ``critic(obs, action) -> (q1 [B], q2 [B])``.

    Args:
        actor: the policy network; its target copy is made here.
        critic: the twin critic; its target copy is made here.
        config: hyper-parameters.
        seed: seeds the generator of the target smoothing noise.
        speed: how the update is computed (:class:`UpdateSpeed`; the same numbers either way).
    """

    def __init__(
        self, actor: nn.Module, critic: nn.Module, config: TD3Config, seed: int = 0,
        speed: UpdateSpeed | None = None,
    ) -> None:  # fmt: skip
        if config.pre_activation_weight > 0.0 and not hasattr(actor, "pre_activation"):
            raise ValueError(
                "TD3Config.pre_activation_weight > 0 needs an actor with a pre_activation(obs) "
                f"method (its output before the tanh); {type(actor).__name__} has none"
            )
        self.config = config
        self.speed = UpdateSpeed() if speed is None else speed
        self.actor, self.critic = actor, critic
        self.actor_target = copy.deepcopy(actor).requires_grad_(False)
        self.critic_target = copy.deepcopy(critic).requires_grad_(False)
        # fused Adam: one kernel per step, several times faster than the per-tensor loop on CPU
        self.actor_optimizer = torch.optim.Adam(actor.parameters(), lr=config.actor_lr, fused=True)
        self.critic_optimizer = torch.optim.Adam(
            critic.parameters(), lr=config.critic_lr, fused=True
        )
        self.generator = torch.Generator().manual_seed(seed)
        self.updates = 0
        # the Polyak pairs, (target, online) tensors in parameter order
        self._polyak = [
            (list(target.parameters()), list(online.parameters()))
            for online, target in ((actor, self.actor_target), (critic, self.critic_target))
        ]

    @torch.no_grad()
    def act(self, obs: Obs) -> np.ndarray:
        """Deterministic normalised actions ``[B, d]`` (float64) for a batch of observations."""
        return self.actor(obs).double().numpy()

    def update(
        self, obs: Obs, action: torch.Tensor, reward: torch.Tensor, next_obs: Obs,
        done: torch.Tensor,
    ) -> dict[str, float]:  # fmt: skip
        """One TD3 update on a batch (``action [B, d]`` normalised, ``reward``/``done [B]``).

        Returns the critic loss, the mean target value and, on actor steps, the actor loss."""
        cfg = self.config
        with torch.no_grad():
            next_action = self.actor_target(next_obs)
            noise = torch.randn(next_action.shape, generator=self.generator) * cfg.policy_noise
            noise = noise.clamp(-cfg.noise_clip, cfg.noise_clip)
            next_action = (next_action + noise).clamp(-1.0, 1.0)
            q1_next, q2_next = self.critic_target(next_obs, next_action)
            target = reward + cfg.gamma * (1.0 - done) * torch.minimum(q1_next, q2_next)
        q1, q2 = self.critic(obs, action)
        critic_loss = nn.functional.mse_loss(q1, target) + nn.functional.mse_loss(q2, target)
        self.critic_optimizer.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_optimizer.step()
        self.updates += 1
        metrics = {"critic_loss": critic_loss.item(), "target_q": target.mean().item()}
        if self.updates % cfg.policy_delay == 0:
            metrics |= self._actor_step(obs)
            self._polyak_step()
        return metrics

    def _actor_step(self, obs: Obs) -> dict[str, float]:
        """The delayed actor step: ascend ``Q1(s, pi(s))`` (less the pre-activation penalty)."""
        cfg, speed = self.config, self.speed
        first_q = getattr(self.critic, "first_q", None) if speed.first_head_only else None
        frozen = [p for p in self.critic.parameters() if p.requires_grad]
        if speed.freeze_critic:
            for p in frozen:
                p.requires_grad_(False)
        try:
            if cfg.pre_activation_weight > 0.0:
                pre = self.actor.pre_activation(obs)
                action = torch.tanh(pre)
            else:
                action = self.actor(obs)
            q1_pi = self.critic(obs, action)[0] if first_q is None else first_q(obs, action)
            actor_loss = -q1_pi.mean()
            metrics = {}
            if cfg.pre_activation_weight > 0.0:
                penalty = pre.square().sum(dim=1).mean()
                actor_loss = actor_loss + cfg.pre_activation_weight * penalty
                metrics["pre_activation_sq"] = penalty.item()
            self.actor_optimizer.zero_grad(set_to_none=True)
            actor_loss.backward()
        finally:
            if speed.freeze_critic:
                for p in frozen:
                    p.requires_grad_(True)
        self.actor_optimizer.step()
        if not speed.freeze_critic:
            self.critic.zero_grad(set_to_none=True)  # the actor step left gradients there
        metrics["actor_loss"] = actor_loss.item()
        return metrics

    @torch.no_grad()
    def _polyak_step(self) -> None:
        """Every target tensor moves ``tau`` of the way to its online tensor."""
        for targets, online in self._polyak:
            if self.speed.foreach_polyak:
                torch._foreach_lerp_(targets, online, self.config.tau)
            else:
                for p_target, p in zip(targets, online, strict=True):
                    p_target.lerp_(p, self.config.tau)

    def state_dict(self) -> dict[str, Any]:
        """Everything a resumed run needs: networks, targets, optimisers, noise generator (a deep
        copy: the optimisers' state tensors would otherwise be shared with this agent)."""
        return copy.deepcopy(
            {
                "config": asdict(self.config),
                "actor": self.actor.state_dict(),
                "critic": self.critic.state_dict(),
                "actor_target": self.actor_target.state_dict(),
                "critic_target": self.critic_target.state_dict(),
                "actor_optimizer": self.actor_optimizer.state_dict(),
                "critic_optimizer": self.critic_optimizer.state_dict(),
                "generator": self.generator.get_state(),
                "updates": self.updates,
            }
        )

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` (the networks must have the same architecture, and the
        config must be the same; a field the saved config lacks, saved before it existed, counts
        as its default)."""
        saved = {**asdict(TD3Config()), **state["config"]}
        if saved != asdict(self.config):
            raise ValueError(
                f"TD3 state was saved with config {state['config']}, not {asdict(self.config)}"
            )
        for name in ("actor", "critic", "actor_target", "critic_target"):
            getattr(self, name).load_state_dict(state[name])
        self.actor_optimizer.load_state_dict(state["actor_optimizer"])
        self.critic_optimizer.load_state_dict(state["critic_optimizer"])
        self.generator.set_state(state["generator"])
        self.updates = int(state["updates"])
