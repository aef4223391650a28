"""The critic-bias benchmark's oracle: the discounted return that followed each state."""

import numpy as np

from benchmarks.critic_bias import GAMMA, HORIZON, discounted_returns


def test_discounted_returns_match_the_direct_sums():
    rewards = np.random.default_rng(0).normal(size=37)
    brute = [sum(GAMMA**i * r for i, r in enumerate(rewards[t:])) for t in range(len(rewards))]
    np.testing.assert_allclose(discounted_returns(rewards, GAMMA), brute, rtol=1e-12)


def test_the_horizon_is_the_first_step_whose_discount_is_below_one_percent():
    assert GAMMA**HORIZON < 0.01 <= GAMMA ** (HORIZON - 1)
