"""Target velocity field: profile, frames, interpolation, seeding, targets, and the original's fields."""

from pathlib import Path

import numpy as np
import pytest

from sb3_d4td3.envs.l2m.target_field import (
    LOCAL_GRID,
    MAP_N,
    MAP_SPACING,
    TargetField,
    bilinear,
    map_nodes,
    rotation,
    sink_velocity,
)

DATA = Path(__file__).parent / "data" / "l2m_reference_obs.npz"  # excerpt of the reference rollouts


def test_magnitude_profile_and_direction():
    p_sink, d_sink, phi0 = np.array([1.0, 2.0]), 6.0, 0.7
    angles = np.linspace(0, 2 * np.pi, 13)
    for d in (0.3, 0.999, 1.001, 1.5, 4.0, 6.95, 7.05, 15.0):
        pts = p_sink + d * np.c_[np.cos(angles), np.sin(angles)]
        v = sink_velocity(pts, p_sink, d_sink, phi0)
        if d > d_sink + 1:
            expected = 1.8
        elif d > 1:
            expected = 1.3 + 0.5 * np.sin(phi0 + 2 * np.pi * d / d_sink)
        else:
            expected = d * (1.3 + 0.5 * np.sin(phi0 + 2 * np.pi / d_sink))
        np.testing.assert_allclose(np.linalg.norm(v, axis=1), expected, rtol=1e-12)
        toward = (p_sink - pts) / d
        np.testing.assert_allclose(v / np.linalg.norm(v, axis=1, keepdims=True), toward, atol=1e-12)
    assert np.all(sink_velocity(p_sink[None], p_sink, d_sink, phi0) == 0)


def test_bilinear_is_exact_on_bilinear_functions_and_clamps_at_edges():
    rng = np.random.default_rng(3)
    lower = np.array([-3.0, 7.0])
    nodes = map_nodes(lower + 20.0)
    a, b, c, d = rng.normal(size=(4, 2))

    def f(p):
        return a + b * p[:, :1] + c * p[:, 1:] + d * p[:, :1] * p[:, 1:]

    values = f(nodes)
    inside = lower + rng.uniform(0, 40, size=(500, 2))
    np.testing.assert_allclose(bilinear(values, lower, inside), f(inside), atol=1e-10)
    outside = lower + rng.uniform(-30, 70, size=(500, 2))
    clamped = np.clip(outside, lower, lower + 40.0)
    np.testing.assert_allclose(bilinear(values, lower, outside), f(clamped), atol=1e-10)


def _brute_force_local_field(field: TargetField, pos, yaw):
    """Per-point loop: rotate, locate the cell, interpolate, rotate back."""
    c, s = np.cos(yaw), np.sin(yaw)
    out = np.zeros((2, 11, 11))
    grid = field.values.reshape(MAP_N, MAP_N, 2)
    for ix, lx in enumerate(range(-5, 6)):
        for iy, ly in enumerate(range(-5, 6)):
            qx = c * lx - s * ly + pos[0]
            qy = s * lx + c * ly + pos[1]
            u = min(max((qx - field.lower[0]) / MAP_SPACING, 0.0), MAP_N - 1.0)
            w = min(max((qy - field.lower[1]) / MAP_SPACING, 0.0), MAP_N - 1.0)
            i, j = min(int(u), MAP_N - 2), min(int(w), MAP_N - 2)
            tu, tw = u - i, w - j
            v = (
                grid[i, j] * (1 - tu) * (1 - tw)
                + grid[i + 1, j] * tu * (1 - tw)
                + grid[i, j + 1] * (1 - tu) * tw
                + grid[i + 1, j + 1] * tu * tw
            )
            out[0, ix, iy] = c * v[0] + s * v[1]
            out[1, ix, iy] = -s * v[0] + c * v[1]
    return out


@pytest.mark.parametrize("difficulty", [0, 1, 2, 3])
def test_vectorised_field_matches_per_point_loop(difficulty):
    field = TargetField(difficulty)
    rng = np.random.default_rng(difficulty)
    field.reset(rng)
    for _ in range(5):
        pos, yaw = rng.uniform(-25, 25, size=2), rng.uniform(-np.pi, np.pi)
        local, v_pelvis = field.local_field(pos, yaw)
        np.testing.assert_allclose(local, _brute_force_local_field(field, pos, yaw), atol=1e-12)
        np.testing.assert_allclose(v_pelvis, field.velocity(pos[None])[0], atol=1e-12)
        np.testing.assert_allclose(rotation(yaw).T @ v_pelvis, local[:, 5, 5], atol=1e-12)
    if difficulty == 0:
        np.testing.assert_allclose(local[:, 5, 5], rotation(yaw).T @ [1.4, 0.0], atol=1e-12)


def test_local_grid_is_one_metre_x_outer():
    assert LOCAL_GRID.shape == (121, 2)
    np.testing.assert_array_equal(LOCAL_GRID[:3], [[-5, -5], [-5, -4], [-5, -3]])
    np.testing.assert_array_equal(LOCAL_GRID[-1], [5, 5])


@pytest.mark.parametrize("rollout", ["const005", "rand_rs0"])
def test_matches_the_original_fields(rollout):
    """The original drew r, dtheta, phi0, dwell from the global RNG after seed(1); replay them."""
    z = np.load(DATA)
    legacy = np.random.RandomState(1)  # a private legacy stream, not the global one
    field = TargetField(3)
    field.reset(legacy)
    np.testing.assert_allclose(field.p_sink, z[f"{rollout}_p_sink"], rtol=1e-12)
    assert field.dwell == pytest.approx(float(z[f"{rollout}_t0_target"]), rel=1e-12)
    for pose, expected in zip(z[f"{rollout}_pose"], z[f"{rollout}_field"], strict=True):
        local, _ = field.local_field(pose[:2], pose[2])  # pose: pelvis (tx, -tz) and rotation (yaw)
        np.testing.assert_allclose(local.ravel(), expected, atol=1e-9)


def test_seeding_uses_only_the_given_generator():
    state = np.random.get_state()
    sinks = []
    for seed in (0, 0, 1):
        field = TargetField(3)
        field.reset(np.random.default_rng(seed))
        sinks.append((field.p_sink.copy(), field.phi0, field.dwell))
    after = np.random.get_state()
    assert state[0] == after[0] and np.array_equal(state[1], after[1]) and state[2:] == after[2:]
    np.testing.assert_array_equal(sinks[0][0], sinks[1][0])
    assert sinks[0][1:] == sinks[1][1:]
    assert not np.allclose(sinks[0][0], sinks[2][0])


class _Recorder:
    def __init__(self):
        self.calls = []
        self.rng = np.random.default_rng(0)

    def uniform(self, low, high):
        self.calls.append((low, high))
        return self.rng.uniform(low, high)


@pytest.mark.parametrize(("difficulty", "dtheta"), [(1, (0.0, 0.0)), (2, (-np.pi / 2, np.pi / 2)), (3, (-np.pi, np.pi))])
def test_draw_order_and_ranges(difficulty, dtheta):
    rec = _Recorder()
    field = TargetField(difficulty)
    field.reset(rec)
    assert rec.calls == [(5.0, 7.0), dtheta, (-np.pi, np.pi), (2.0, 4.0)]
    assert 5.0 <= np.linalg.norm(field.p_sink) <= 7.0 and 2.0 <= field.dwell <= 4.0
    if difficulty == 1:
        assert field.p_sink[1] == 0.0 and field.p_sink[0] > 0  # straight ahead


def _stay(field, pos, rng, steps):
    return [field.update(pos, rng) for _ in range(steps)]


def test_target_reached_after_dwell_then_new_sink_recentred():
    rng = np.random.default_rng(5)
    field = TargetField(3)
    field.reset(rng)
    first, dwell = field.p_sink.copy(), field.dwell
    pos = first + np.array([0.2, 0.1])  # within 0.3 m
    n_needed = int(np.floor(dwell / field.dt + 1e-9)) + 1  # the timer must exceed the dwell time
    flags = _stay(field, pos, rng, n_needed - 1)
    assert not any(flags)
    assert field.update(pos, rng)
    assert field.targets_reached == 1
    assert 5.0 <= np.linalg.norm(field.p_sink - first) <= 7.0  # placed from the previous sink
    np.testing.assert_allclose(field.lower, pos - 20.0)  # map re-centred on the agent
    assert field.d_sink == pytest.approx(np.linalg.norm(field.p_sink - pos))
    assert field.t_target == 0.0


def test_leaving_resets_the_timer_and_at_most_two_targets():
    rng = np.random.default_rng(6)
    field = TargetField(3)
    field.reset(rng)
    near, far = field.p_sink.copy(), field.p_sink + np.array([0.31, 0.0])
    steps = int(field.dwell / field.dt) - 2
    assert not any(_stay(field, near, rng, steps))
    field.update(far, rng)
    assert field.t_target == 0.0
    assert not any(_stay(field, near, rng, steps))  # the timer restarted
    reached = []
    for _ in range(3):
        target = field.p_sink.copy()
        reached.append(sum(_stay(field, target, rng, 500)))
    assert reached == [1, 1, 0] and field.targets_reached == 2


def test_unlimited_targets_below_difficulty_3_and_none_at_0():
    rng = np.random.default_rng(7)
    field = TargetField(2)
    field.reset(rng)
    for _ in range(4):
        assert sum(_stay(field, field.p_sink.copy(), rng, 500)) >= 1
    assert field.targets_reached >= 4
    const = TargetField(0)
    const.reset(rng)
    assert not any(_stay(const, np.zeros(2), rng, 500))


def test_bad_difficulty():
    with pytest.raises(ValueError, match="difficulty"):
        TargetField(7)
