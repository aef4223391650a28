"""D4TD3 with its distributional parts off is SB3's TD3: the peer's own update as the oracle.

With ``distributional=False`` (one value per critic), 1-step returns, uniform replay and the actor on critic 1,
D4TD3's update is TD3's: twin critics regressed on r + gamma (1 - d) min_k Q'_k(s', clip(pi'(s') + clip(eps))),
the actor on -Q_1(s, pi(s)) every ``policy_delay`` updates, then the Polyak step of both targets. Both models start
from the same weights (SB3's ``Linear`` stacks copied into D4TD3's batched layers), get the same batches and the
same target-policy noise (one draw of the global generator per update in both), and must end with the same
weights: what TD3's parts compute here is what SB3 computes, so a difference between the two on a task (the Hopper
ablation) is not in how the parts are implemented.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest
import torch as th
from stable_baselines3 import TD3
from stable_baselines3.common.logger import configure
from stable_baselines3.common.type_aliases import ReplayBufferSamples

from sb3_d4td3 import D4TD3

BATCH, NET_ARCH = 32, [16, 16]  # 32 noise values: both draw them with the same vectorised normal sampler


class FixedBatches:
    """Hands out a fixed sequence of batches, the same for every model that gets a copy."""

    def __init__(self, obs_dim: int, act_dim: int, n: int, seed: int = 0) -> None:
        gen = th.Generator().manual_seed(seed)
        self.batches = [
            ReplayBufferSamples(
                observations=th.randn(BATCH, obs_dim, generator=gen),
                actions=th.rand(BATCH, act_dim, generator=gen) * 2 - 1,
                next_observations=th.randn(BATCH, obs_dim, generator=gen),
                dones=(th.rand(BATCH, 1, generator=gen) < 0.2).float(),
                rewards=th.randn(BATCH, 1, generator=gen),
                discounts=None,
            )
            for _ in range(n)
        ]
        self.calls = 0

    def sample(self, batch_size: int, env=None) -> ReplayBufferSamples:
        assert batch_size == BATCH
        self.calls += 1
        return self.batches[self.calls - 1]


def linear_stack(critic: th.nn.Module, index: int) -> list[th.nn.Linear]:
    return [m for m in getattr(critic, f"qf{index}") if isinstance(m, th.nn.Linear)]


def paired_tensors(sb3_critic: th.nn.Module, critic: th.nn.Module, obs_dim: int) -> Iterator[tuple[th.Tensor, th.Tensor]]:
    """(D4TD3's tensor, SB3's as D4TD3 lays it out) for every weight and bias: SB3's per-critic ``Linear`` stacks
    (weights (out, in) over [obs, action]) against D4TD3's batched layers."""
    for k in range(2):
        first, *rest = linear_stack(sb3_critic, k)
        yield critic.layers[0].weight[k], first.weight[:, :obs_dim].T
        yield critic.action_layer.weight[k], first.weight[:, obs_dim:].T
        yield critic.layers[0].bias[k, 0], first.bias
        for layer, linear in zip(critic.layers[1:], rest, strict=True):
            yield layer.weight[k], linear.weight.T
            yield layer.bias[k, 0], linear.bias


@th.no_grad()
def copy_sb3_critic(sb3_critic: th.nn.Module, critic: th.nn.Module, obs_dim: int) -> None:
    for ours, theirs in paired_tensors(sb3_critic, critic, obs_dim):
        ours.copy_(theirs)


def assert_same_critic(sb3_critic: th.nn.Module, critic: th.nn.Module, obs_dim: int) -> None:
    for ours, theirs in paired_tensors(sb3_critic, critic, obs_dim):
        th.testing.assert_close(ours, theirs, rtol=1e-5, atol=1e-6)


def make_pair(**td3_kwargs) -> tuple[TD3, D4TD3]:
    common = {"learning_rate": 1e-2, "batch_size": BATCH, "learning_starts": 0, "tau": 0.1, "gamma": 0.9, "seed": 0}
    common.update(policy_kwargs={"net_arch": NET_ARCH}, **td3_kwargs)
    td3 = TD3("MlpPolicy", "Pendulum-v1", **common)
    d4td3 = D4TD3(
        "MlpPolicy",
        "Pendulum-v1",
        distributional=False,
        n_quantiles=None,
        n_steps=1,
        prioritized_replay=False,
        actor_critic="first",
        **common,
    )
    obs_dim = td3.observation_space.shape[0]
    # same start: D4TD3's actor is SB3's Actor (same layout); its critics are batched
    d4td3.actor.load_state_dict(td3.actor.state_dict())
    d4td3.actor_target.load_state_dict(td3.actor_target.state_dict())
    copy_sb3_critic(td3.critic, d4td3.critic, obs_dim)
    copy_sb3_critic(td3.critic_target, d4td3.critic_target, obs_dim)
    for model in (td3, d4td3):
        model.set_logger(configure(None, []))
    return td3, d4td3


@pytest.mark.parametrize(
    "td3_kwargs",
    [
        {},  # TD3's defaults: policy_delay=2, target_policy_noise=0.2, target_noise_clip=0.5
        {"policy_delay": 3, "target_policy_noise": 0.5, "target_noise_clip": 0.1},  # the clip binds often
    ],
)
def test_d4td3_without_distributions_updates_as_sb3_td3(td3_kwargs):
    td3, d4td3 = make_pair(**td3_kwargs)
    obs_dim, act_dim = td3.observation_space.shape[0], td3.action_space.shape[0]
    steps = 6
    for model in (td3, d4td3):
        model.replay_buffer = FixedBatches(obs_dim, act_dim, steps)  # type: ignore[assignment]
    before = [p.detach().clone() for p in d4td3.actor.parameters()]
    for _ in range(steps // 2):  # three calls of 2 steps: with policy_delay=3 the delay counts across calls
        th.manual_seed(1)
        td3.train(gradient_steps=2, batch_size=BATCH)
        th.manual_seed(1)
        d4td3.train(gradient_steps=2, batch_size=BATCH)
    assert td3._n_updates == d4td3._n_updates == steps
    assert any(not th.equal(a, b) for a, b in zip(before, d4td3.actor.parameters(), strict=True))  # the actor trained
    for name in ("actor", "actor_target"):
        for p, q in zip(getattr(td3, name).parameters(), getattr(d4td3, name).parameters(), strict=True):
            th.testing.assert_close(q, p, rtol=1e-5, atol=1e-6)
    assert_same_critic(td3.critic, d4td3.critic, obs_dim)
    assert_same_critic(td3.critic_target, d4td3.critic_target, obs_dim)


def test_the_peer_comparison_sees_a_changed_part():
    """The same comparison with D4TD3's target noise unclipped fails: the test can tell the parts apart."""
    td3, d4td3 = make_pair(target_policy_noise=0.5, target_noise_clip=0.1)
    d4td3.target_noise_clip = 10.0
    obs_dim, act_dim = td3.observation_space.shape[0], td3.action_space.shape[0]
    for model in (td3, d4td3):
        model.replay_buffer = FixedBatches(obs_dim, act_dim, 2)  # type: ignore[assignment]
        th.manual_seed(1)
        model.train(gradient_steps=2, batch_size=BATCH)
    with pytest.raises(AssertionError):
        assert_same_critic(td3.critic, d4td3.critic, obs_dim)
