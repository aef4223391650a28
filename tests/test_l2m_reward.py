"""Footstep detection and L2M2019 rewards, driven with hand-made foot forces (no simulator)."""

import numpy as np
import pytest

from sb3_d4td3.envs.l2m.reward import BODY_WEIGHT, CONTACT_THRESHOLD, REWARD_TERMS, FootstepReward

UP, AIR = 0.6 * BODY_WEIGHT, 0.0  # upward ground force on a foot: standing, in the air


def _run(rew, feet, act_sq=0.5, v=(1.0, 0.2), v_tgt=(1.2, 0.0), **flags):
    out = []
    for k, forces in enumerate(feet):
        last = k == len(feet) - 1
        out.append(rew.step(forces, act_sq, np.array(v), np.array(v_tgt), **(flags if last else {})))
    return out


def test_contact_threshold_is_five_percent_body_weight():
    assert pytest.approx(36.8556462295) == CONTACT_THRESHOLD
    rew = FootstepReward()
    rew.reset()
    _run(rew, [(AIR, UP)])
    ((_, _, new),) = _run(rew, [(CONTACT_THRESHOLD - 1e-6, UP)])
    assert not new  # 36.86 N is not yet contact
    ((_, _, new),) = _run(rew, [(CONTACT_THRESHOLD + 1e-6, UP)])
    assert new


def test_rising_edges_of_either_foot_are_footsteps():
    rew = FootstepReward()
    rew.reset()
    feet = [(UP, UP), (AIR, UP), (AIR, UP), (UP, UP), (UP, UP), (UP, AIR), (UP, UP), (AIR, AIR), (UP, UP)]
    news = [new for _, _, new in _run(rew, feet)]
    # both flags start True, so standing still is no step; lifting is no step; landing is
    assert news == [False, False, False, True, False, False, True, False, True]
    assert rew.n_footsteps == 3


@pytest.mark.parametrize(("reward_round", "w_vel"), [(1, 1.0), (2, 3.0)])
def test_footstep_payment(reward_round, w_vel):
    rew = FootstepReward(reward_round=reward_round)
    rew.reset()
    act_sq, v, v_tgt = 0.7, np.array([1.0, 0.2]), np.array([1.3, -0.1])
    feet = [(AIR, UP)] * 4 + [(UP, UP)]
    results = _run(rew, feet, act_sq, v, v_tgt)
    for reward, terms, new in results[:-1]:
        assert not new and reward == pytest.approx(0.1) and terms["footstep_duration"] == 0.0
    reward, terms, new = results[-1]
    n, dt = 5, 0.01
    expected = {
        "footstep_duration": 10 * n * dt,
        "footstep_velocity": -w_vel * np.linalg.norm((v - v_tgt) * dt * n),
        "footstep_effort": -act_sq * dt * n,
    }
    assert new
    for k, value in expected.items():
        assert terms[k] == pytest.approx(value)
    assert reward == pytest.approx(0.1 + sum(expected.values())) == pytest.approx(sum(terms.values()))
    assert set(terms) == set(REWARD_TERMS)
    # the sums restart after a footstep
    _run(rew, [(AIR, UP), (AIR, UP)])
    ((_, terms, _),) = _run(rew, [(UP, UP)])
    assert terms["footstep_duration"] == pytest.approx(10 * 3 * dt)


def test_target_bonus_round_2_at_most_twice_and_never_in_round_1():
    rew = FootstepReward(reward_round=2)
    rew.reset()
    paid = [
        rew.step((UP, UP), 0.0, np.zeros(2), np.zeros(2), target_reached=hit)[1]["target_bonus"] for hit in (0, 1, 0, 1, 1, 1)
    ]
    assert paid == [0, 500, 0, 500, 0, 0]
    rew.reset()
    assert rew.step((UP, UP), 0.0, np.zeros(2), np.zeros(2), target_reached=True)[1]["target_bonus"] == 500  # per episode
    r1 = FootstepReward(reward_round=1)
    r1.reset()
    assert r1.step((UP, UP), 0.0, np.zeros(2), np.zeros(2), target_reached=True)[1]["target_bonus"] == 0


def _with_footsteps(rew, n):
    rew.reset()
    for _ in range(n):
        _run(rew, [(AIR, UP), (UP, UP)])
    assert rew.n_footsteps == n


def test_round_2_time_limit_pays_the_partial_step_after_more_than_5_footsteps():
    rew = FootstepReward(reward_round=2)
    _with_footsteps(rew, 6)
    ((_, terms, new),) = _run(rew, [(UP, UP)], act_sq=1.0, v=(1.0, 0.0), v_tgt=(1.0, 0.0), time_limit=True)
    assert not new  # the pending single step is paid anyway
    assert terms["footstep_duration"] == pytest.approx(0.1) and terms["footstep_effort"] == pytest.approx(-0.01)
    assert terms["footstep_velocity"] == pytest.approx(0.0) and terms["time_limit_bonus"] == 0.0
    _with_footsteps(rew, 5)
    ((_, terms, _),) = _run(rew, [(UP, UP)], time_limit=True)
    assert terms["footstep_duration"] == 0.0  # 5 footsteps are not enough
    _with_footsteps(rew, 6)
    ((_, terms, _),) = _run(rew, [(UP, UP)], time_limit=True, fallen=True)
    assert terms["footstep_duration"] == 0.0  # not when fallen


def test_round_1_time_limit_bonus_without_a_footstep_on_the_last_step():
    rew = FootstepReward(reward_round=1)
    rew.reset()
    ((_, terms, new),) = _run(rew, [(AIR, UP)] * 3, time_limit=True)[-1:]
    assert not new and terms["time_limit_bonus"] == pytest.approx(10 + 10 * 0.03)  # the original crashed here
    rew.reset()
    _run(rew, [(AIR, UP)])
    ((_, terms, new),) = _run(rew, [(UP, UP)], time_limit=True)
    assert new and terms["time_limit_bonus"] == pytest.approx(10 + 10 * 0.02)  # the original's case: that step's dt
    rew.reset()
    ((_, terms, _),) = _run(rew, [(UP, UP)], time_limit=True, fallen=True)
    assert terms["time_limit_bonus"] == 0.0


def test_bad_round():
    with pytest.raises(ValueError, match="reward_round"):
        FootstepReward(reward_round=3)
