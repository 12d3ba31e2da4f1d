"""TD3 core: an update changes the networks, state round-trips, and it learns Pendulum."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from models.rl.pendulum import Actor, Args, TwinCritic, train
from models.rl.td3 import TD3, TD3Config, normalise_action, scale_action


def _agent(seed: int = 0, **config) -> TD3:
    torch.manual_seed(seed)
    return TD3(Actor(3, 1, 16), TwinCritic(3, 1, 16), TD3Config(**config), seed=seed)


def _batch(seed: int = 0, size: int = 8) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(seed)
    return (
        torch.randn(size, 3, generator=g), torch.rand(size, 1, generator=g) * 2 - 1,
        torch.randn(size, generator=g), torch.randn(size, 3, generator=g), torch.zeros(size),
    )  # fmt: skip


def _params(module: torch.nn.Module) -> list[torch.Tensor]:
    return [p.detach().clone() for p in module.parameters()]


def _changed(before: list[torch.Tensor], module: torch.nn.Module) -> bool:
    return any(not torch.equal(a, b) for a, b in zip(before, module.parameters(), strict=True))


def test_one_update_moves_the_critic_and_the_delayed_actor_and_targets():
    agent = _agent(policy_delay=2)
    critic, actor = _params(agent.critic), _params(agent.actor)
    actor_target, critic_target = _params(agent.actor_target), _params(agent.critic_target)
    metrics = agent.update(*_batch())
    assert _changed(critic, agent.critic) and not _changed(actor, agent.actor)
    assert "actor_loss" not in metrics and np.isfinite(metrics["critic_loss"])
    assert not _changed(critic_target, agent.critic_target)
    metrics = agent.update(*_batch(1))  # the delayed actor step and the Polyak targets
    assert "actor_loss" in metrics
    assert _changed(actor, agent.actor)
    assert _changed(actor_target, agent.actor_target)
    assert _changed(critic_target, agent.critic_target)


def test_state_dict_resume_gives_the_same_updates():
    a = _agent(3)
    a.update(*_batch(0))
    b = _agent(99)  # other initial weights and noise seed: all of it comes from the state
    b.load_state_dict(a.state_dict())
    for k in range(1, 4):
        assert a.update(*_batch(k)) == b.update(*_batch(k))
    for p, q in zip(a.actor.parameters(), b.actor.parameters(), strict=True):
        assert torch.equal(p, q)
    with pytest.raises(ValueError, match="config"):
        _agent(0, tau=0.5).load_state_dict(a.state_dict())
    # a state saved before a config field existed resumes at that field's default only
    old = a.state_dict()
    del old["config"]["pre_activation_weight"]
    _agent(0).load_state_dict(old)
    with pytest.raises(ValueError, match="config"):
        _agent(0, pre_activation_weight=0.1).load_state_dict(old)


def test_pre_activation_penalty_adds_exactly_its_term_to_the_actor_loss():
    weight = 0.5
    plain, penalised = _agent(4), _agent(4, pre_activation_weight=weight)
    for agent in (plain, penalised):  # critic-only step: the same for both
        agent.update(*_batch(0))
    obs = _batch(1)[0]
    expected = plain.actor.pre_activation(obs).square().sum(dim=1).mean().item()
    m_plain, m_penalised = plain.update(*_batch(1)), penalised.update(*_batch(1))
    assert m_penalised["pre_activation_sq"] == pytest.approx(expected, rel=1e-6)
    assert m_penalised["actor_loss"] - m_plain["actor_loss"] == pytest.approx(
        weight * expected, rel=1e-5
    )
    assert "pre_activation_sq" not in m_plain


class _PrefersTheLowBound(torch.nn.Module):
    """``Q = offset - 100 a``: its gradient pushes every action down, onto the box's bound."""

    def __init__(self) -> None:
        super().__init__()
        self.offset = torch.nn.Parameter(torch.zeros(()))

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, ...]:
        q = self.offset - 100.0 * action.sum(dim=1)
        return q, q


def test_pre_activation_penalty_pulls_a_saturated_actor_off_the_bound():
    moved = {}
    for weight in (0.0, 10.0):
        torch.manual_seed(5)
        agent = TD3(Actor(3, 1, 16), _PrefersTheLowBound(),
                    TD3Config(pre_activation_weight=weight))  # fmt: skip
        with torch.no_grad():
            agent.actor.net[-1].bias.fill_(-3.0)  # tanh'(-3) ~ 0.01
        obs = _batch(2)[0]
        before = agent.actor.pre_activation(obs).mean().item()
        for k in range(6):  # three actor steps
            agent.update(*_batch(2 + k))
        moved[weight] = agent.actor.pre_activation(obs).mean().item() - before
    assert moved[0.0] < 0.0 < moved[10.0]  # the critic drives it deeper, the penalty back


def test_pre_activation_penalty_needs_an_actor_that_exposes_it():
    class TanhOnly(torch.nn.Module):
        def forward(self, obs: torch.Tensor) -> torch.Tensor:
            return torch.tanh(obs[:, :1])

    with pytest.raises(ValueError, match="pre_activation"):
        TD3(TanhOnly(), TwinCritic(3, 1, 16), TD3Config(pre_activation_weight=0.1))


def test_config_rejects_out_of_range_values():
    with pytest.raises(ValueError, match="policy_delay"):
        TD3Config(policy_delay=0)
    with pytest.raises(ValueError, match="tau"):
        TD3Config(tau=0.0)
    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="pre_activation_weight"):
            TD3Config(pre_activation_weight=bad)


def test_action_scaling_maps_the_unit_box_onto_the_robot_box():
    low, high = np.array([0.0, -1.5]), np.array([1.0, 1.5])
    np.testing.assert_allclose(scale_action(np.array([-1.0, 1.0]), low, high), [0.0, 1.5])
    a = np.array([0.3, -0.7])
    np.testing.assert_allclose(scale_action(normalise_action(a, low, high), low, high), a)


def test_pendulum_short_budget_clearly_beats_a_random_policy():
    """A random policy scores about -1,200 on Pendulum-v1; 5,000 steps of TD3 must do much
    better (the full check, -250 within 20,000 steps, is ``python -m models.rl.pendulum``)."""
    result = train(Args(total_steps=5_000, learning_starts=1_000, eval_episodes=5,
                        threads=1, progress=False))  # fmt: skip
    assert result["eval_return"] > -700, result


def test_pendulum_is_repeatable_for_a_seed():
    args = Args(total_steps=400, learning_starts=200, eval_episodes=1, threads=1, progress=False)
    assert train(args) == train(args)


def _nav_agent(speed, pre_activation_weight: float = 0.0) -> TD3:
    from models.rl.networks import Actor as NavActor
    from models.rl.networks import NetConfig
    from models.rl.networks import TwinCritic as NavCritic

    net = NetConfig(grid=16, channels=(4, 8), hidden=(16, 8), embed=8)
    torch.manual_seed(7)
    config = TD3Config(pre_activation_weight=pre_activation_weight)
    return TD3(NavActor(net), NavCritic(net), config, seed=7, speed=speed)


def _nav_batch(seed: int) -> tuple:
    g = torch.Generator().manual_seed(seed)

    def obs() -> dict[str, torch.Tensor]:
        maps = (torch.rand(6, 4, 8, 8, generator=g) < 0.2).float()
        return {"costmap": maps, "goal": torch.randn(6, 2, generator=g),
                "velocity": torch.randn(6, 2, generator=g)}  # fmt: skip

    return (
        obs(),
        torch.rand(6, 2, generator=g) * 2 - 1,
        torch.randn(6, generator=g),
        obs(),
        torch.zeros(6),
    )


@pytest.mark.parametrize("pre_activation_weight", [0.0, 0.1])
def test_every_speed_switch_gives_the_same_numbers_bit_for_bit(pre_activation_weight: float):
    from models.rl.td3 import UpdateSpeed

    off = UpdateSpeed(freeze_critic=False, first_head_only=False, foreach_polyak=False)
    speeds = [UpdateSpeed(), UpdateSpeed(True, False, False), UpdateSpeed(False, True, False),
              UpdateSpeed(False, False, True)]  # fmt: skip
    runs = []
    for speed in [off, *speeds]:
        agent = _nav_agent(speed, pre_activation_weight)
        metrics = [agent.update(*_nav_batch(k)) for k in range(6)]
        runs.append((metrics, agent.state_dict(), agent))
    for metrics, state, agent in runs[1:]:
        assert metrics == runs[0][0]
        for name in ("actor", "critic", "actor_target", "critic_target"):
            for key, value in state[name].items():
                assert torch.equal(value, runs[0][1][name][key]), (agent.speed, name, key)
        assert all(p.requires_grad for p in agent.critic.parameters())  # unfrozen again
    # the pendulum's critic has no first_q: the actor step falls back to forward()[0]
    plain, fast = _agent(2), _agent(2)
    fast.speed = UpdateSpeed()
    plain.speed = off
    for k in range(4):
        assert plain.update(*_batch(k)) == fast.update(*_batch(k))
