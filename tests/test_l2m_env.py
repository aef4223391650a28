"""L2MWalkAround-v0: API checks, seeding, layout, reward wiring, time limits, errors and rendering."""

import warnings
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import sb3_d4td3  # noqa: F401  (registers the env)
from sb3_d4td3.envs.l2m import COMPACT_OBS_NAMES, OBS_NAMES, dict_to_obs, obs_index, obs_to_dict
from sb3_d4td3.envs.l2m.env import INIT_POSE_FIELDS, L2MWalkAroundEnv
from sb3_d4td3.envs.l2m.model import BODY_WEIGHT, muscle_fiber_state
from sb3_d4td3.envs.l2m.target_field import rotation

DATA = Path(__file__).parent / "data" / "l2m_reference_obs.npz"


@pytest.fixture(autouse=True)
def _in_tmp_dir(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo appends its warnings to ./MUJOCO_LOG.TXT


def _hold_pose(env, xy=None):
    """Teleport the walker back to the reset posture (at ``xy``) so it neither falls nor moves."""
    d, m = env.data, env.model
    key = env._key
    d.qpos[:] = m.key_qpos[key]
    d.qvel[:] = 0.0
    if xy is not None:
        d.qpos[0], d.qpos[2] = xy[0], -xy[1]  # pelvis_tx, pelvis_tz (right = -y)
    mujoco.mj_forward(m, d)


def test_names_and_spaces():
    assert len(OBS_NAMES) == 339 == len(set(OBS_NAMES))
    assert len(COMPACT_OBS_NAMES) == 101 == len(set(COMPACT_OBS_NAMES))
    assert (
        OBS_NAMES[242] == "pelvis.height"
        and OBS_NAMES[263] == "r_leg.HAB.l"
        and OBS_NAMES[296] == "l_leg.ground_reaction_forces.left"
    )
    assert obs_index("r_leg.joint.knee") == 256 and obs_index("v_tgt.fwd", compact=True) == 97
    with pytest.raises(ValueError, match="name"):
        obs_index("nope")
    env = L2MWalkAroundEnv()
    assert env.action_space == gym.spaces.Box(0.0, 1.0, (22,), np.float32)
    assert env.observation_space.shape == (339,)
    assert L2MWalkAroundEnv(observation_mode="compact").observation_space.shape == (101,)
    assert isinstance(L2MWalkAroundEnv(obs_as_dict=True).observation_space, gym.spaces.Dict)


@pytest.mark.parametrize(
    "kwargs",
    [
        {},
        {"observation_mode": "compact"},
        {"difficulty": 0},
        {"obs_as_dict": True},
        {"model": "2D"},
        {"dynamics": "osim"},
        {"model": "2D", "dynamics": "osim", "observation_mode": "compact"},
    ],
)
def test_gymnasium_check_env(kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the checker's warnings are failures, except: the observation is unbounded
        warnings.filterwarnings("ignore", message=".*observation space (minimum|maximum) value is (-)?infinity")
        gym_check_env(L2MWalkAroundEnv(**kwargs), skip_render_check=True)


@pytest.mark.parametrize("mode", ["full", "compact"])
def test_sb3_check_env(mode):
    sb3_check_env(L2MWalkAroundEnv(observation_mode=mode), warn=False)


def _rollout(env, seed, n, action_seed=0):
    rng = np.random.default_rng(action_seed)
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for _ in range(n - 1):
        obs, _, term, trunc, _ = env.step(rng.uniform(0, 1, 22))
        if term or trunc:
            obs, _ = env.reset()
        out.append(obs)
    return np.array(out)


@pytest.mark.smoke
def test_same_seed_same_observations_and_seed_zero():
    a, b = _rollout(L2MWalkAroundEnv(), 0, 200), _rollout(L2MWalkAroundEnv(), 0, 200)
    np.testing.assert_array_equal(a, b)
    c = _rollout(L2MWalkAroundEnv(), 1, 1)
    assert not np.allclose(a[0, :242], c[0, :242])  # seed 0 is a seed, unlike the original
    state = np.random.get_state()
    _rollout(L2MWalkAroundEnv(), 2, 50)
    assert np.array_equal(state[1], np.random.get_state()[1])  # the global RNG is untouched


def test_random_steps_finite():
    env = gym.make("L2MWalkAround-v0", max_episode_steps=1000)
    rng = np.random.default_rng(1)
    obs, _ = env.reset(seed=1)
    bad, episodes = 0, 0
    for _ in range(20_000):
        obs, reward, term, trunc, _ = env.step(rng.uniform(-0.2, 1.2, 22))
        bad += not (np.isfinite(obs).all() and np.isfinite(reward))
        if term or trunc:
            episodes += 1
            obs, _ = env.reset()
    assert bad == 0 and episodes > 5


@pytest.mark.smoke
def test_reset_observation_against_the_original():
    """Body part of the reset obs vs the original's (same pose). GRF and muscle f depend on the contact and
    muscle models, so they get loose checks; l depends only on the path geometry (tight-ish)."""
    ref = np.load(DATA)["const005_obs0"]
    obs, _ = L2MWalkAroundEnv().reset(seed=1)
    body = slice(242, 339)
    kinematic = [
        i for i in range(242, 339) if ".ground_reaction" not in OBS_NAMES[i] and not OBS_NAMES[i].endswith((".f", ".l"))
    ]
    np.testing.assert_allclose(obs[kinematic], ref[kinematic], atol=1e-6)  # height 0.94, angles and speeds 0
    lengths = [i for i in range(242, 339) if OBS_NAMES[i].endswith(".l")]
    np.testing.assert_allclose(obs[lengths], ref[lengths], rtol=0.05)
    forces = [i for i in range(242, 339) if OBS_NAMES[i].endswith(".f")]
    np.testing.assert_allclose(obs[forces], ref[forces], atol=0.03)  # about 0.05 activation at rest length
    up_r, up_l = obs[obs_index("r_leg.ground_reaction_forces.up")], obs[obs_index("l_leg.ground_reaction_forces.up")]
    assert 0.5 * ref[253] < up_r < 1.5 * ref[253] and up_r == pytest.approx(up_l)  # 0.68 BW each, +-50% (model)
    np.testing.assert_allclose(obs[body][9:53], obs[body][53:97], atol=1e-6)  # symmetric legs


def test_observation_matches_mujoco_quantities():
    """GRF vs a brute-force loop over contacts (mj_contactForce); muscles vs the model's own fibre state."""
    env = L2MWalkAroundEnv(dynamics="mujoco")  # MuJoCo's own contacts and actuators
    env.reset(seed=4)
    rng = np.random.default_rng(4)
    for _ in range(8):
        obs, *_ = env.step(rng.uniform(0, 1, 22))
    m, d = env.model, env.data
    force, wrench = np.zeros((2, 3)), np.zeros(6)
    for i in range(d.ncon):
        mujoco.mj_contactForce(m, d, i, wrench)
        world = wrench[:3] @ d.contact.frame[i].reshape(3, 3)  # force of geom1 (floor) on geom2
        g2 = d.contact.geom[i][1]
        force[0 if m.body(m.geom_bodyid[g2]).name == "foot_r" else 1] += world
    yaw = d.qpos[5]
    local = force[:, :2] @ rotation(yaw)  # R(-yaw) f: (fwd, left)
    expected = [local[0, 0], -local[0, 1], force[0, 2], local[1, 0], local[1, 1], force[1, 2]]
    got = [
        obs[obs_index(f"{leg}.ground_reaction_forces.{k}")]
        for leg, lat in (("r_leg", "right"), ("l_leg", "left"))
        for k in ("fwd", lat, "up")
    ]
    np.testing.assert_allclose(got, np.array(expected) / BODY_WEIGHT, atol=1e-5)
    f, length, v = muscle_fiber_state(m, d)
    for q, values in (("f", f), ("l", length), ("v", v)):
        idx = [
            obs_index(f"{leg}.{mus}.{q}")
            for leg in ("r_leg", "l_leg")
            for mus in ("HAB", "HAD", "HFL", "GLU", "HAM", "RF", "VAS", "BFSH", "GAS", "SOL", "TA")
        ]
        np.testing.assert_allclose(obs[idx], values, rtol=1e-5, atol=1e-5)


def test_dict_and_compact_forms():
    full, comp, dic = L2MWalkAroundEnv(), L2MWalkAroundEnv(observation_mode="compact"), L2MWalkAroundEnv(obs_as_dict=True)
    a = np.full(22, 0.3)
    for obs_pair in (
        (full.reset(seed=5)[0], comp.reset(seed=5)[0], dic.reset(seed=5)[0]),
        tuple(e.step(a)[0] for e in (full, comp, dic)),
    ):
        f, c, d = obs_pair
        assert set(d) == {"v_tgt_field", "pelvis", "r_leg", "l_leg"} and d["v_tgt_field"].shape == (2, 11, 11)
        assert set(d["r_leg"]) == {
            "ground_reaction_forces",
            "joint",
            "d_joint",
            "HAB",
            "HAD",
            "HFL",
            "GLU",
            "HAM",
            "RF",
            "VAS",
            "BFSH",
            "GAS",
            "SOL",
            "TA",
        }
        np.testing.assert_allclose(dict_to_obs(d), f, rtol=1e-6, atol=1e-6)
        np.testing.assert_array_equal(dict_to_obs(obs_to_dict(f)), f)
        np.testing.assert_array_equal(c[:97], f[242:])
        np.testing.assert_array_equal(c[97:99], [f[60], f[181]])  # the field at the pelvis
        np.testing.assert_allclose(c[99:], c[97:99] - f[[245, 246]], atol=1e-6)


def test_init_pose():
    pose = np.array([0.8, -0.1, 0.9, 0.1, 0.05, 0.2, -0.3, 0.1, -0.05, -0.1, -0.2, -0.1])
    env = L2MWalkAroundEnv()
    obs, _ = env.reset(seed=0, options={"init_pose": pose})
    assert obs[obs_index("pelvis.height")] == pytest.approx(0.9)
    assert obs[obs_index("pelvis.pitch")] == pytest.approx(0.1)
    assert obs[obs_index("pelvis.vel.fwd")] == pytest.approx(0.8) and obs[obs_index("pelvis.vel.left")] == pytest.approx(0.1)
    joints = [obs_index(f"{leg}.joint.{j}") for leg in ("r_leg", "l_leg") for j in ("hip_abd", "hip", "knee", "ankle")]
    np.testing.assert_allclose(obs[joints], pose[4:], atol=1e-6)
    eq = env.data.efc_type == mujoco.mjtConstraint.mjCNSTR_EQUALITY
    assert eq.sum() == 4 and np.abs(env.data.efc_pos[eq]).max() < 1e-4  # knee translations follow the angle
    assert L2MWalkAroundEnv(init_pose=pose).reset(seed=0)[0][obs_index("pelvis.pitch")] == pytest.approx(0.1)
    assert len(INIT_POSE_FIELDS) == 12


@pytest.mark.parametrize(("reward_round", "weight"), [(None, 1.0), (2, 3.0)])
def test_footstep_reward_wiring(reward_round, weight):
    """Lift the walker, drop it back: the landing is a footstep paid 0.1 + 10 dt - w |D| - E (round 1: w = 1, round 2:
    w = 3; difficulty 0 defaults to round 1), all from the raw simulator state and the constant field (1.4, 0) m/s."""
    env = L2MWalkAroundEnv(difficulty=0, reward_round=reward_round, dynamics="mujoco")  # activations: data.act
    env.reset(seed=2)
    m, d = env.model, env.data
    vx, vz = m.joint("pelvis_tx").dofadr[0], m.joint("pelvis_tz").dofadr[0]
    a = np.full(22, 0.2)
    del_t, effort, del_v = 0.0, 0.0, np.zeros(2)
    for k in range(6):
        _hold_pose(env)
        if k < 4:
            d.qpos[1] = 1.2  # feet in the air
            mujoco.mj_forward(m, d)
        _, reward, term, _, info = env.step(a)
        del_t += 0.01
        effort += float(np.sum(d.act**2)) * 0.01  # all 22 activations
        del_v += (np.array([d.qvel[vx], -d.qvel[vz]]) - [1.4, 0.0]) * 0.01  # global (x fwd, y left): y = -tz
        assert not term
        if info["new_footstep"]:
            break
    assert info["new_footstep"] and info["footsteps"] == 1 and k == 4
    assert reward == pytest.approx(0.1 + 10 * del_t - weight * np.linalg.norm(del_v) - effort)
    assert info["reward_footstep_velocity"] == pytest.approx(-weight * np.linalg.norm(del_v))


def test_heading_frame_by_hand():
    """Yaw pi/2 (facing world +y, the walker's original left) moving along world +x at 1 m/s: in the heading frame
    the pelvis moves right (fwd 0, left -1) and the constant target field (1.4, 0) points right too."""
    env = L2MWalkAroundEnv(difficulty=0)
    env.reset(seed=0)
    m, d = env.model, env.data
    _hold_pose(env)
    d.qpos[m.joint("pelvis_rotation").qposadr[0]] = np.pi / 2
    d.qvel[m.joint("pelvis_tx").dofadr[0]] = 1.0
    d.qvel[m.joint("pelvis_ty").dofadr[0]] = 0.25
    mujoco.mj_forward(m, d)
    body = np.zeros(97)
    env._reader.read(d, body)
    field, v_tgt = env.field.local_field(env._reader.position, env._reader.yaw)
    named = dict(zip(OBS_NAMES[242:], body, strict=True))
    assert named["pelvis.vel.fwd"] == pytest.approx(0.0, abs=1e-12) and named["pelvis.vel.left"] == pytest.approx(-1.0)
    assert named["pelvis.vel.up"] == pytest.approx(0.25)
    np.testing.assert_allclose(v_tgt, [1.4, 0.0])  # the world frame's target velocity
    np.testing.assert_allclose(field[0], 0.0, atol=1e-12)  # fwd component everywhere
    np.testing.assert_allclose(field[1], -1.4)  # left component: the target lies to the walker's right


def test_scripted_target_reach_pays_once_per_target_at_most_twice():
    env = L2MWalkAroundEnv(difficulty=3)
    env.reset(seed=3)
    a = np.zeros(22)
    bonuses, sinks = [], []
    for _ in range(3):
        sink = env.field.p_sink.copy()
        sinks.append(sink)
        paid = 0.0
        for _ in range(int(env.field.dwell / 0.01) + 20):
            _hold_pose(env, sink)
            _, reward, term, _, info = env.step(a)
            assert not term
            paid += info["reward_target_bonus"]
            assert reward == pytest.approx(
                sum(v for k, v in info.items() if k.startswith("reward_") and k != "reward_footstep")
            )
        bonuses.append(paid)
    assert bonuses == [500.0, 500.0, 0.0] and info["targets_reached"] == 2
    assert 5 <= np.linalg.norm(sinks[1] - sinks[0]) <= 7
    np.testing.assert_array_equal(sinks[2], sinks[1])  # no third sink


@pytest.mark.parametrize(
    ("difficulty", "reward_round", "bonus"),
    [(2, None, 10.0 + 10 * 0.03), (3, None, 0.0), (3, 1, 10.0 + 10 * 0.03), (2, 2, 0.0)],
)
def test_time_limit_payment(difficulty, reward_round, bonus):
    """Round 1 pays 10 + 10 dt at the limit; round 2 needs > 5 footsteps; an explicit round overrides the default."""
    env = L2MWalkAroundEnv(difficulty=difficulty, reward_round=reward_round, time_limit=3)
    assert env.reward_round == (reward_round or (2 if difficulty == 3 else 1))
    env.reset(seed=0)
    for k in range(3):
        _hold_pose(env)
        _, _, term, trunc, info = env.step(np.zeros(22))
        assert trunc == (k == 2) and not term
    # round 1: 10 + 10 dt with no footstep on the last step (the original crashed); round 2: needs > 5 footsteps
    assert info["reward_time_limit_bonus"] == pytest.approx(bonus)
    assert info["reward_footstep"] == 0.0


def test_registration_and_max_episode_steps_override():
    env = gym.make("L2MWalkAround-v0")
    assert env.spec.max_episode_steps == 2500 and env.unwrapped.time_limit == 2500
    assert isinstance(env.unwrapped, L2MWalkAroundEnv) and env.unwrapped.model.nu == 22 and env.unwrapped.data is not None
    env = gym.make("sb3_d4td3:L2MWalkAround-v0", max_episode_steps=1000)
    assert env.spec.max_episode_steps == 1000 and env.unwrapped.time_limit == 1000
    assert gym.make("L2MWalkAround-v0", difficulty=2).unwrapped.time_limit == 1000
    env = gym.make("L2MWalkAround-v0", difficulty=1, max_episode_steps=4)
    env.reset(seed=0)
    for _ in range(4):
        _hold_pose(env.unwrapped)
        _, _, _, trunc, info = env.step(np.zeros(22, np.float32))
    assert trunc and info["reward_time_limit_bonus"] == pytest.approx(10.4)


@pytest.mark.parametrize("dynamics", ["osim", "mujoco"])
def test_actions_are_clipped_and_checked(dynamics):
    env = L2MWalkAroundEnv(dynamics=dynamics)
    env.reset(seed=0)
    env.step(np.r_[np.full(11, 2.0), np.full(11, -1.0)])
    # the excitations held: MuJoCo's ctrl, or the osim muscles' input (their ctrl holds tendon forces)
    held = env.data.ctrl if dynamics == "mujoco" else env._excitation
    np.testing.assert_array_equal(held, np.r_[np.ones(11), np.zeros(11)])
    for bad in (np.zeros(21), np.zeros((1, 22)), np.r_[np.nan, np.zeros(21)], np.r_[np.inf, np.zeros(21)]):
        with pytest.raises(ValueError, match="action"):
            env.step(bad)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"difficulty": 7}, "difficulty"),
        ({"difficulty": "3"}, "difficulty"),
        ({"observation_mode": "pixels"}, "observation_mode"),
        ({"reward_round": 3}, "reward_round"),
        ({"time_limit": 0}, "time_limit"),
        ({"obs_as_dict": True, "observation_mode": "compact"}, "obs_as_dict"),
        ({"render_mode": "ascii"}, "render_mode"),
        ({"init_pose": [0.0] * 11}, "init_pose"),
        ({"width": 0}, "width"),
        ({"model": "planar"}, r"model must be one of \('3D', '2D'\)"),
        ({"model": None}, "model"),
        ({"dynamics": "opensim"}, r"dynamics must be one of \('mujoco', 'osim'\)"),
    ],
)
def test_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        L2MWalkAroundEnv(**kwargs)


def test_bad_reset_options():
    env = L2MWalkAroundEnv()
    with pytest.raises(ValueError, match="options"):
        env.reset(options={"pose": None})
    with pytest.raises(ValueError, match="init_pose"):
        env.reset(options={"init_pose": [np.nan] * 12})


def test_divergence_ends_the_episode():
    env = L2MWalkAroundEnv()
    env.reset(seed=0)
    env.data.qvel[6] = 1e12  # beyond MuJoCo's bound: it resets the state and warns
    _, _, term, _, info = env.step(np.zeros(22))
    assert term and info.get("physics_unstable")


def _blowup_episode(env: L2MWalkAroundEnv, ankle_damping: float | None) -> list[tuple]:
    """Replay the state recorded where a training run's ankle blew up (exact limit damping 1314 / s, b dt = 3.3)."""
    rec = np.load(Path(__file__).parent / "data" / "l2m_ankle_limit_blowup.npz")
    env.reset(seed=0)
    if ankle_damping is not None:
        for side in "rl":
            env.model.jnt_solref[env.model.joint(f"ankle_angle_{side}").id, 1] = -ankle_damping
    env.data.qpos[:], env.data.qvel[:], env.data.act[:], env.data.time = rec["qpos"], rec["qvel"], rec["act"], rec["time"]
    mujoco.mj_forward(env.model, env.data)
    steps = []
    for ctrl in rec["ctrl"]:
        _, reward, term, _, info = env.step(ctrl)
        steps.append((float(np.abs(env.data.qvel).max()), reward, term, info.get("physics_unstable", False)))
        if term:
            break
    return steps


def test_ankle_limit_stays_stable():
    steps = _blowup_episode(L2MWalkAroundEnv(dynamics="mujoco"), None)  # recorded on the MuJoCo dynamics
    assert len(steps) == 13 and max(s[0] for s in steps) < 20.0 and not any(s[3] for s in steps)


def test_velocity_guard_ends_a_blowup():
    # The uncapped damping reproduces the blow-up; the guard ends it on its first step past MAX_QVEL, paying 0.
    steps = _blowup_episode(L2MWalkAroundEnv(dynamics="mujoco"), 1313.97)
    *before, last = steps
    assert last[2] and last[3] and last[1] == 0.0 and last[0] > 500.0
    assert all(s[0] < 1000.0 and not s[3] for s in before)


def test_rgb_array_rendering():
    env = L2MWalkAroundEnv(render_mode="rgb_array", width=160, height=120)
    env.reset(seed=0)
    try:
        frame = env.render()
    except RuntimeError as err:
        pytest.skip(f"no OpenGL here: {err}")
    assert frame.shape == (120, 160, 3) and frame.dtype == np.uint8 and frame.std() > 0
    env.step(np.zeros(22))
    assert env.render().shape == (120, 160, 3)
    env.close()
    with pytest.warns(UserWarning, match="render_mode"):
        assert L2MWalkAroundEnv().render() is None


def test_env_speed_gives_no_ratio_without_the_original(tmp_path, monkeypatch):
    """``benchmarks/env_speed.py`` measures the original in the same run or not at all: without it, no ratio."""
    from benchmarks import env_speed

    monkeypatch.setattr(env_speed, "ORIGINAL_PYTHON", tmp_path / "missing" / "python")
    monkeypatch.setattr(env_speed, "OSIM_RL_SOURCE", tmp_path / "missing")
    sbs = env_speed.side_by_side(1, quick=True)
    assert sbs["random_3d"]["ours_steps_per_cpu_s"] > 0 and "ratio" not in sbs["random_3d"]
    assert "not installed" in sbs["reflex_2d"]["skipped"]
    table = env_speed.side_by_side_table(sbs)
    assert "no ratio is given" in table and "x** |" not in table
