"""The ``"osim"`` dynamics and the planar model against the original (OpenSim 4.6 recordings) and hand computation.

``tests/data/l2m_osim_reference.npz`` is a subset of ``../shared/reference``: the first 40 steps of the rand_rs0 and
const005 rollouts (difficulty 3, default pose) and the first 100 of the reflex-controller walk (planar model). The
tolerances are what the dynamics achieve (a regression guard), next to the reference's own scale in each comment.
"""

from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import sb3_d4td3  # noqa: F401  (registers the env)
from sb3_d4td3.envs.l2m import BODY_OBS_NAMES
from sb3_d4td3.envs.l2m import model as l2m_model
from sb3_d4td3.envs.l2m.env import L2MWalkAroundEnv
from sb3_d4td3.envs.l2m.tooling import fidelity
from sb3_d4td3.envs.l2m.tooling.osim_geometry import reference_path_length

DATA = np.load(Path(__file__).parent / "data" / "l2m_osim_reference.npz")
BW = 75.1646 * 9.80665
MUSCLES = ("HAB", "HAD", "HFL", "GLU", "HAM", "RF", "VAS", "BFSH", "GAS", "SOL", "TA")
F = [BODY_OBS_NAMES.index(f"{s}_leg.{m}.f") for s in "rl" for m in MUSCLES]
L, V = [i + 1 for i in F], [i + 2 for i in F]
JOINTS = [BODY_OBS_NAMES.index(f"{s}_leg.joint.{j}") for s in "rl" for j in ("hip_abd", "hip", "knee", "ankle")]
JOINTS += [BODY_OBS_NAMES.index(n) for n in ("pelvis.height", "pelvis.pitch", "pelvis.roll")]


@pytest.fixture(autouse=True)
def _in_tmp_dir(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo appends its warnings to ./MUJOCO_LOG.TXT


def _replay(name: str, n: int):
    env = L2MWalkAroundEnv(difficulty=3, dynamics="osim")
    obs, _ = env.reset(seed=1)
    body, act, foot = [obs[242:]], [], []
    for a in DATA[f"{name}_action"][:n]:
        obs, *_ = env.step(a)
        body.append(obs[242:])
        act.append(env.sim.muscles.a.copy())
        foot.append(env.sim.contact.foot_force[:, 2].copy())
    return np.array(body), np.array(act), np.array(foot)


def _rms(a, b) -> float:
    return float(np.sqrt(np.mean((a - b) ** 2)))


def test_planar_model_locks_the_five_coordinates():
    env = gym.make("L2MWalkAround-v0", model="2D", difficulty=0)
    m = env.unwrapped.model
    names = {m.joint(j).name for j in range(m.njnt)}
    assert not names & set(l2m_model.PLANAR_LOCKED) and m.nq == 13 and m.nu == 22
    assert env.action_space.shape == (22,) and env.observation_space.shape == (339,)
    env.reset(seed=0, options={"init_pose": DATA["reflex_init_pose"]})  # v_right 0.5 and hip_abd are ignored
    rng = np.random.default_rng(0)
    for _ in range(30):
        obs, *_, info = env.step(rng.uniform(0, 1, 22))
    d = dict(zip(BODY_OBS_NAMES, obs[242:], strict=True))
    assert d["pelvis.roll"] == d["pelvis.vel.left"] == d["pelvis.vel.droll"] == d["pelvis.vel.dyaw"] == 0.0
    assert d["r_leg.joint.hip_abd"] == d["l_leg.joint.hip_abd"] == 0.0 and info["pelvis_pos"][1] == 0.0
    with pytest.raises(ValueError, match=r"model must be one of \('3D', '2D'\), got '3d'"):
        L2MWalkAroundEnv(model="3d")
    with pytest.raises(ValueError, match=r"dynamics must be one of \('mujoco', 'osim'\)"):
        L2MWalkAroundEnv(dynamics="opensim")


def test_inverse_force_velocity_reproduces_the_reference_fibre_velocities():
    """v = f(f_obs - fpe(l), a, fal(l)): the original's observed (f, l, v) and activations are one algebraic relation."""
    sim = L2MWalkAroundEnv(dynamics="osim").sim
    body, a = DATA["rand_rs0_body_obs"][1:], DATA["rand_rs0_activation"]
    f, lnorm, v = body[:, F], body[:, L], body[:, V]
    # passive (k, e0) per muscle, README section 2, in the observation's muscle order (both legs)
    kpe = np.tile([5, 5, 5, 5, 5, 9, 9, 5, 5, 5, 5], 2)
    e0 = np.tile([0.6, 0.6, 0.6, 0.6, 0.8, 1, 1, 0.6, 0.6, 0.6, 0.6], 2)
    fpe = np.where(lnorm > 1, (np.exp(kpe * (lnorm - 1) / e0) - 1) / (np.exp(kpe) - 1), 0.0)
    fal = np.exp(-((lnorm - 1) ** 2) / 0.45)
    ours = 15.0 * sim.muscles.normalized_velocity(f - fpe, a, fal)
    assert np.abs(v).max() > 5 and (v > 1).any() and (v < -1).any()  # shortening and lengthening both exercised
    np.testing.assert_allclose(ours, v, atol=1e-9)


def test_reset_fibre_equilibrium_matches_the_original():
    env = L2MWalkAroundEnv(difficulty=3, dynamics="osim")
    obs, _ = env.reset(seed=1)
    ref = DATA["rand_rs0_body_obs"][0]
    np.testing.assert_allclose(obs[242:][F], ref[F], atol=2e-4)  # f 0.04-0.10
    np.testing.assert_allclose(obs[242:][L], ref[L], atol=2e-4)  # l 0.63-1.22
    np.testing.assert_allclose(obs[242:][V], 0.0, atol=1e-6)
    up = env.sim.contact.foot_force[:, 2] / BW
    np.testing.assert_allclose(up, 0.684, atol=0.003)  # README: each foot carries 0.684 BW at reset
    planar = L2MWalkAroundEnv(difficulty=0, model="2D", dynamics="osim")
    obs, _ = planar.reset(seed=0, options={"init_pose": DATA["reflex_init_pose"]})
    ref = DATA["reflex_body_obs"][0]
    np.testing.assert_allclose(obs[242:][F], ref[F], atol=2e-4)  # flexed knees: path tables (achieved 7e-5)
    np.testing.assert_allclose(obs[242:][L], ref[L], atol=3.5e-3)  # achieved 2.3e-3 (gastroc)


def test_rand_rs0_replay_tracks_the_original():
    """Random excitations from standing, step by step; the mujoco dynamics miss by the reference's own scale."""
    body, act, foot = _replay("rand_rs0", 40)
    ref = DATA["rand_rs0_body_obs"]
    np.testing.assert_allclose(act, DATA["rand_rs0_activation"], atol=3e-4)  # activations 0.05-0.95
    s = slice(1, 21)
    assert _rms(body[s][:, JOINTS], ref[s][:, JOINTS]) < 0.005  # rad; achieved 0.0033; reference spread 0.09
    assert _rms(body[s][:, F], ref[s][:, F]) < 0.01  # achieved 0.0056; spread 0.11
    assert _rms(body[s][:, L], ref[s][:, L]) < 0.003  # achieved 0.0016; spread 0.07
    assert _rms(body[s][:, V], ref[s][:, V]) < 0.12  # 1/s; achieved 0.072; spread 0.97
    assert _rms(foot[:20], -DATA["rand_rs0_foot_fy"][:20]) < 16.0  # N; achieved 10.6; spread 78
    assert _rms(body[1:41][:, JOINTS], ref[1:41][:, JOINTS]) < 0.005  # achieved 0.0034; spread 0.16


def test_const005_replay_tracks_the_original():
    body, act, foot = _replay("const005", 40)
    ref = DATA["const005_body_obs"]
    np.testing.assert_allclose(act, DATA["const005_activation"], atol=3e-4)
    np.testing.assert_allclose(body[:, JOINTS], ref[:, JOINTS], atol=1e-3)  # rad (achieved 4e-4); pelvis sinks 1.6 cm
    np.testing.assert_allclose(body[:, F], ref[:, F], atol=1e-3)  # f ~0.05-0.10 (achieved 6e-4)
    np.testing.assert_allclose(foot, -DATA["const005_foot_fy"], atol=2.5)  # N, of 330-500 (achieved 1.4)


def test_reflex_walk_actions_replayed_open_loop():
    """The reflex walk's recorded excitations on the planar model: hip, knee, ankle over the first 10 and 20 steps."""
    env = L2MWalkAroundEnv(difficulty=0, model="2D", dynamics="osim")
    obs, _ = env.reset(seed=0, options={"init_pose": DATA["reflex_init_pose"]})
    body = [obs[242:]]
    for a in DATA["reflex_action"][:20]:
        body.append(env.step(a)[0][242:])
    cols = [BODY_OBS_NAMES.index(f"{s}_leg.joint.{j}") for s in "rl" for j in ("hip", "knee", "ankle")]
    err = np.rad2deg(np.array(body)[1:, cols] - DATA["reflex_body_obs"][1:21, cols])
    assert np.sqrt(np.mean(err[:10] ** 2)) < 0.15  # deg; achieved 0.084 (the mujoco dynamics: 2.8)
    assert np.sqrt(np.mean(err**2)) < 0.5  # achieved 0.32 (mujoco: 3.2)


@pytest.mark.parametrize("side", "rl")
def test_every_limit_force_by_hand(side):
    """CoordinateLimitForce, 20 N m/deg and 0.25 N m s/deg ramped over 10 deg, at both limits of every coordinate."""
    env = L2MWalkAroundEnv(dynamics="osim")
    m, d, lim = env.model, env.data, env.sim.limits
    limits = {c["coordinate"]: c for c in l2m_model.load_params()["coordinate_limit_forces"]}
    joints = [f"{j}_{side}" for j in ("hip_flexion", "hip_adduction", "knee_angle", "ankle_angle")]
    assert set(joints) <= set(lim.names)
    # degrees beyond the limit -> smooth step value: 5 deg = half the transition (step 0.5), 15 deg = full
    for past, step in ((0.0, 0.0), (5.0, 0.5), (15.0, 1.0)):
        for joint in joints:
            for upper in (True, False):
                c = limits[joint]
                q = c["upper_limit_deg"] + past if upper else c["lower_limit_deg"] - past
                d.qpos[:] = m.qpos0
                d.qvel[:] = 0.0
                d.qpos[m.joint(joint).qposadr[0]] = np.deg2rad(q)
                d.qvel[m.joint(joint).dofadr[0]] = 2.0  # rad/s
                mujoco.mj_fwdPosition(m, d)
                mujoco.mj_fwdVelocity(m, d)
                lim.apply(m, d)
                dof = m.joint(joint).dofadr[0]
                spring = (-1.0 if upper else 1.0) * 20.0 * step * past  # N m
                assert d.qfrc_applied[dof] == pytest.approx(spring, abs=1e-9)
                assert m.dof_damping[dof] == pytest.approx(0.25 * 180 / np.pi * step, abs=1e-9)
                mujoco.mj_passive(m, d)
                assert d.qfrc_damper[dof] == pytest.approx(-0.25 * 180 / np.pi * step * 2.0, abs=1e-9)


def test_hunt_crossley_heel_by_hand():
    """Each heel sphere 1 cm deep, sinking at 0.1 m/s and sliding forward at 0.05 m/s (half the transition speed)."""
    env = L2MWalkAroundEnv(dynamics="osim")
    m, d, contact = env.model, env.data, env.sim.contact
    d.qpos[:] = m.qpos0
    d.qpos[m.joint("ankle_angle_r").qposadr[0]] = 0.3  # toes up: only the heel can touch
    d.qpos[m.joint("ankle_angle_l").qposadr[0]] = 0.3
    mujoco.mj_kinematics(m, d)
    heel = d.geom_xpos[m.geom("heel_r").id][2]
    toes = min(d.geom_xpos[m.geom(g).id][2] - 0.025 for g in ("toe1_r", "toe2_r"))
    d.qpos[m.joint("pelvis_ty").qposadr[0]] += 0.05 - 0.01 - heel  # heel 1 cm into the ground
    d.qvel[:] = 0.0
    d.qvel[m.joint("pelvis_ty").dofadr[0]] = -0.1
    d.qvel[m.joint("pelvis_tx").dofadr[0]] = 0.05
    mujoco.mj_fwdPosition(m, d)
    mujoco.mj_fwdVelocity(m, d)
    assert toes - (heel - 0.05) > 0.02  # the toe spheres' bottoms stay 2 cm above the heel's
    force = contact.apply(d)
    normal = 4 / 3 * 5e5 / 2**1.5 * np.sqrt(0.05) * 0.01**1.5 * (1 + 1.5 * 1.0 * 0.1)  # 5.27e4 x^1.5 (1 + 1.5 c xdot)
    np.testing.assert_allclose(force[0], [-0.8 * normal * 0.5, 0.0, normal], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(force[1], force[0], rtol=1e-9)  # the left heel, in the mirrored pose
    np.testing.assert_allclose(d.xfrc_applied[m.body("foot_r").id, :3], force[0])


def test_path_tables_follow_the_original_geometry():
    """rect_fem and hamstrings lengths and moment arms at poses off the tables' grid, against the original's path
    (its moving and conditional points) on the same kinematics."""
    env = L2MWalkAroundEnv(dynamics="osim")
    m, d, paths = env.model, env.data, env.sim.paths
    params = l2m_model.load_params()
    muscles = {x["name"]: x for x in params["muscles"]}
    names = ("rect_fem_r", "hamstrings_r", "vasti_r", "gastroc_r")
    ids = [m.actuator(n).id for n in names]

    def lengths(hip, knee):
        fidelity.set_pose(m, d, {"hip_flexion_r": hip, "knee_angle_r": knee}, params)  # knee slides on the splines
        mujoco.mj_fwdPosition(m, d)
        mujoco.mj_fwdVelocity(m, d)
        ours = paths.paths(d)[0][ids]
        coords = {m.joint(j).name: float(d.qpos[m.jnt_qposadr[j]]) for j in range(m.njnt)}

        def pose(body):
            return d.xpos[m.body(body).id].copy(), d.xmat[m.body(body).id].reshape(3, 3).copy()

        ref = [reference_path_length(params, muscles[n], coords, pose) for n in names]
        return ours, np.array(ref), d.ten_length[[m.tendon(n).id for n in names]].copy()

    h = 1e-6
    for hip, knee in ((0.33, -0.21), (-0.17, -0.95), (1.1, -0.5), (0.05, -0.6)):
        ours, ref, raw = lengths(hip, knee)
        assert np.abs(raw - ref).max() > 5e-3  # MuJoCo's own paths are 5-25 mm off here
        np.testing.assert_allclose(ours, ref, atol=5e-5)  # m
        for dq in ({"hip": h}, {"knee": h}):
            up, ref_up, _ = lengths(hip + dq.get("hip", 0.0), knee + dq.get("knee", 0.0))
            np.testing.assert_allclose((up - ours) / h, (ref_up - ref) / h, atol=1e-3)  # moment arms, m (30-60 mm)

    # iliopsoas in late swing, its conditional point off above 45 deg hip flexion (the 10 deg hip steps of the first
    # tables missed its length by up to 0.22 mm there); the applied hip moment arm is MuJoCo's plus the table's
    ilio, row = m.actuator("iliopsoas_r").id, int(np.flatnonzero(paths.rows == m.actuator("iliopsoas_r").id)[0])

    def body_pose(body):
        return d.xpos[m.body(body).id].copy(), d.xmat[m.body(body).id].reshape(3, 3).copy()

    for hip in (0.82, 0.93, 1.05):
        values = []
        for dq in (0.0, h):
            fidelity.set_pose(m, d, {"hip_flexion_r": hip + dq, "knee_angle_r": -1.2}, params)
            mujoco.mj_fwdPosition(m, d)
            mujoco.mj_fwdVelocity(m, d)
            coords = {m.joint(j).name: float(d.qpos[m.jnt_qposadr[j]]) for j in range(m.njnt)}
            ref = reference_path_length(params, muscles["iliopsoas_r"], coords, body_pose)
            values.append((paths.paths(d)[0][ilio], ref, d.ten_length[m.tendon("iliopsoas_r").id], paths.moments[0][row]))
        (ours, ref, raw, table), (_, ref_up, raw_up, _) = values
        assert abs(ours - ref) < 2e-5  # m
        assert abs((raw_up - raw) / h + table - (ref_up - ref) / h) < 2e-4  # m, of 43 mm


def test_knee_translations_follow_the_original_splines():
    """The knee slides stay on the original's SimmSpline translations (not MuJoCo's quartic fit) while walking, at the
    spline's slope too (the stance foot's contact velocity depends on it)."""
    from sb3_d4td3.envs.l2m.tooling.osim_geometry import knee_splines

    env = L2MWalkAroundEnv(difficulty=0, model="2D", dynamics="osim")
    env.reset(seed=0, options={"init_pose": DATA["reflex_init_pose"]})
    m, d, knee = env.model, env.data, env.sim.knee
    params = l2m_model.load_params()
    splines = []
    for e in knee.eqs:
        _, axis, side, _ = m.equality(e).name.split("_")  # knee_tx_r_coupling
        splines.append(knee_splines(params, side)[axis == "ty"])
    worst_q, worst_v = 0.0, 0.0
    for a in DATA["reflex_action"][:60]:  # knee angles of -60..5 deg, rates up to ~6 rad/s
        env.step(a)
        for k, sp in enumerate(splines):
            q, qd = d.qpos[knee.knee_q[k]], d.qvel[knee.knee_v[k]]
            slope = (sp(q + 1e-7) - sp(q - 1e-7)) / 2e-7
            worst_q = max(worst_q, abs(d.qpos[knee.slide_q[k]] - (sp(q) - sp(0.0))))
            worst_v = max(worst_v, abs(d.qvel[knee.slide_v[k]] - slope * qd))
    assert worst_q < 2e-6  # m (the quartic fit: 0.21 mm)
    assert worst_v < 2e-4  # m/s (the quartic fit's slope: ~5 mm/s RMS over the walk)


def test_runtime_imports_no_tooling():
    """What gym.make runs (both dynamics, both models) imports none of the build tooling."""
    import subprocess
    import sys

    code = (
        "import sys, numpy as np, gymnasium as gym, sb3_d4td3\n"
        "for kw in ({}, {'model': '2D', 'dynamics': 'osim'}, {'dynamics': 'osim'}):\n"
        "    env = gym.make('L2MWalkAround-v0', **kw); env.reset(seed=0); env.step(np.full(22, 0.1))\n"
        "print(sorted(m for m in sys.modules if m.startswith('sb3_d4td3.envs.l2m.tooling')))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_moment_arms_against_reference_table_and_hand_geometry():
    """At the default pose every muscle's applied moment arm (MuJoCo's path derivative plus the table's) against the
    reference JSON's table; at flexed ankles soleus and tib_ant lengths and moment arms against their path points
    rotated by hand about the ankle's pin (OpenSim frames: tibia -> ankle at (0, -0.43, 0), calcn offset by the
    subtalar location)."""
    env = L2MWalkAroundEnv(dynamics="osim")
    m, d, paths = env.model, env.data, env.sim.paths
    params = l2m_model.load_params()
    h = 1e-6

    def length(coords: dict) -> np.ndarray:
        fidelity.set_pose(m, d, coords, params)
        mujoco.mj_fwdPosition(m, d)
        mujoco.mj_fwdVelocity(m, d)
        return paths.paths(d)[0]

    def mujoco_length(coords: dict) -> np.ndarray:
        length(coords)
        return d.actuator_length.copy()

    length({})
    rows = list(paths.rows)
    for name, arms in params["validation"]["moment_arms_m"].items():
        i = m.actuator(name).id
        for joint, ref in arms.items():
            ours = -(mujoco_length({joint: h})[i] - mujoco_length({joint: -h})[i]) / (2 * h)
            if i in rows and joint.split("_")[0] in ("hip", "knee") and not joint.startswith("hip_adduction"):
                length({})
                ours -= paths.moments[0 if joint.startswith("hip") else 1][rows.index(i)]
            assert ours == pytest.approx(ref, abs=1e-4), (name, joint)  # m; 20-80 mm arms
    muscles = {x["name"]: x for x in params["muscles"]}
    ankle = np.array(params["joints"]["ankle_r"]["location_in_parent"])
    subtalar = np.array(params["joints"]["subtalar_r"]["location_in_parent"])

    def by_hand(name: str, q: float) -> float:
        c, s = np.cos(q), np.sin(q)
        rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        pts = [
            np.array(p["location"]) if p["body"] == "tibia_r" else ankle + rz @ (np.array(p["location"]) + subtalar)
            for p in muscles[name]["path"]
        ]
        return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())

    for q in (-0.3, 0.0, 0.25):
        for name in ("soleus_r", "tib_ant_r"):
            i = m.actuator(name).id
            assert length({"ankle_angle_r": q})[i] == pytest.approx(by_hand(name, q), abs=1e-9)
            ours = -(length({"ankle_angle_r": q + h})[i] - length({"ankle_angle_r": q - h})[i]) / (2 * h)
            assert ours == pytest.approx(-(by_hand(name, q + h) - by_hand(name, q - h)) / (2 * h), abs=1e-6)
