"""The critic-bias benchmark: its oracle (the discounted return that followed each state) and its carried entries."""

import json

import numpy as np

from benchmarks import critic_bias
from benchmarks.critic_bias import GAMMA, HORIZON, discounted_returns


def test_discounted_returns_match_the_direct_sums():
    rewards = np.random.default_rng(0).normal(size=37)
    brute = [sum(GAMMA**i * r for i, r in enumerate(rewards[t:])) for t in range(len(rewards))]
    np.testing.assert_allclose(discounted_returns(rewards, GAMMA), brute, rtol=1e-12)


def test_the_horizon_is_the_first_step_whose_discount_is_below_one_percent():
    assert GAMMA**HORIZON < 0.01 <= GAMMA ** (HORIZON - 1)


def test_a_run_without_its_model_keeps_its_committed_entry_only_while_it_is_the_same_run(tmp_path, monkeypatch):
    runs = [{"suite": "ablation", "algo": "d4pg-twin", "seed": 2, "final_eval": 311.25, "relative_bias_target": -0.01}]
    data = {"machine": {"date": "2026-12-17 04:58:52 UTC"}, "runs": runs}
    (tmp_path / "critic_bias.json").write_text(json.dumps(data))
    monkeypatch.setattr(critic_bias, "RESULTS", tmp_path)
    earlier = critic_bias.earlier_entries()
    key = ("ablation", "d4pg-twin", 2)
    assert critic_bias.carried(earlier, key, 311.25) == {**runs[0], "measured": "2026-12-17 04:58:52 UTC"}
    assert critic_bias.carried(earlier, key, 1090.0) is None  # the run was redone: its old bias is not its own
    assert critic_bias.carried(earlier, ("ablation", "d4pg-twin", 1), 311.25) is None


def test_without_a_committed_measurement_nothing_is_carried(tmp_path, monkeypatch):
    monkeypatch.setattr(critic_bias, "RESULTS", tmp_path)
    assert critic_bias.earlier_entries() == {}
