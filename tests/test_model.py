"""Fidelity of the MuJoCo gait14dof22musc model against the original OpenSim model and environment."""

import json
import re
from pathlib import Path

import mujoco
import numpy as np
import pytest

from sb3_d4td3.envs.l2m import model as mjmodel
from sb3_d4td3.envs.l2m.tooling import fidelity
from sb3_d4td3.envs.l2m.tooling.build_model import DEFAULT_REFERENCE, PARAMS_PATH, XML_PATH, build_xml, knee_polycoef

DATA = Path(__file__).resolve().parent / "data" / "l2m_reference_rollouts.npz"


@pytest.fixture(scope="module")
def params():
    return fidelity.load_params()


@pytest.fixture(scope="module")
def model():
    return mjmodel.load_model(dynamics="mujoco")


@pytest.fixture(scope="module")
def rollouts():
    return np.load(DATA)


def _split_numbers(text: str) -> tuple[list[str], np.ndarray]:
    number = r"-?\d+\.?\d*(?:e[-+]?\d+)?"
    return re.split(number, text), np.array([float(x) for x in re.findall(number, text)])


def test_committed_xml_is_generator_output(params):
    """Same text, numbers equal to 1e-7 relative (the last printed digit may differ across BLAS/platforms)."""
    committed, generated = _split_numbers(XML_PATH.read_text()), _split_numbers(build_xml(params))
    assert committed[0] == generated[0], "regenerate: python -m sb3_d4td3.envs.l2m.tooling.build_model"
    np.testing.assert_allclose(committed[1], generated[1], rtol=1e-7, atol=1e-12)


@pytest.mark.skipif(not DEFAULT_REFERENCE.exists(), reason="reference folder not available")
def test_committed_params_are_extracted_from_reference():
    from sb3_d4td3.envs.l2m.tooling.reference_params import extract

    expected = extract(json.loads(DEFAULT_REFERENCE.read_text()))
    assert json.loads(PARAMS_PATH.read_text()) == json.loads(json.dumps(expected))


def test_total_mass(model, params):
    assert abs(model.body_subtreemass[0] / params["total_mass"] - 1) < 0.005
    assert abs(model.body_subtreemass[0] - 75.1646) < 0.005 * 75.1646


def test_names_order_and_dofs(model):
    assert [model.actuator(i).name for i in range(model.nu)] == list(mjmodel.ACTUATORS)
    assert [model.tendon(i).name for i in range(len(mjmodel.ACTUATORS))] == list(mjmodel.ACTUATORS)
    assert model.nu == 22 and model.na == 22
    assert np.all(model.actuator_ctrlrange == [0.0, 1.0]) and np.all(model.actuator_ctrllimited == 1)
    joints = [model.joint(i).name for i in range(model.njnt)]
    assert set(mjmodel.JOINTS) | set(mjmodel.KNEE_SLIDES) == set(joints)
    assert model.nv - len(mjmodel.KNEE_SLIDES) == 14  # knee slides are slaved to the knee angle
    assert model.neq == 4 and all(model.eq_type == mujoco.mjtEq.mjEQ_JOINT)
    for name in mjmodel.BODIES:
        assert model.body(name).id > 0
    assert model.opt.timestep in (0.001, 0.002, 0.0025, 0.005) and round(
        0.01 / model.opt.timestep
    ) * model.opt.timestep == pytest.approx(0.01)


def test_joint_positive_directions(model, params):
    """Hip flexion swings the knee forward, adduction moves the right knee left and the left knee right, knee and
    ankle follow the reference axes (positive knee angle extends, positive ankle angle dorsiflexes)."""
    data = mujoco.MjData(model)

    def pos(body, coords):
        fidelity.set_pose(model, data, coords, params)
        return data.xpos[model.body(body).id].copy()

    for side, left in (("r", -1.0), ("l", 1.0)):
        base = pos(f"tibia_{side}", {})
        assert pos(f"tibia_{side}", {f"hip_flexion_{side}": 0.3})[0] > base[0] + 0.05
        # adduction brings the knee towards the midline: +y (left) for the right leg, -y for the left leg
        assert -left * (pos(f"tibia_{side}", {f"hip_adduction_{side}": 0.3})[1] - base[1]) > 0.05
        foot = pos(f"foot_{side}", {})
        assert pos(f"foot_{side}", {f"knee_angle_{side}": -0.5})[0] < foot[0] - 0.1  # flexion: shank swings back
        toe = model.geom(f"toe1_{side}").id
        fidelity.set_pose(model, data, {f"ankle_angle_{side}": 0.3}, params)
        up = data.geom_xpos[toe][2]
        fidelity.set_pose(model, data, {}, params)
        assert up > data.geom_xpos[toe][2] + 0.02  # dorsiflexion lifts the toes


def test_only_foot_spheres_collide_with_floor(model):
    colliding = {model.geom(i).name for i in range(model.ngeom) if model.geom_contype[i] or model.geom_conaffinity[i]}
    assert colliding == {"floor", *mjmodel.FOOT_GEOMS["r"], *mjmodel.FOOT_GEOMS["l"]}
    assert np.allclose(model.geom_friction[[model.geom(n).id for n in colliding], 0], 0.8)


def test_moment_arms_at_default_pose(model, params):
    arms = fidelity.moment_arms(model, params)
    assert sum(len(v) for v in arms.values()) == 40  # 20 (muscle, joint) pairs per leg
    for muscle, joints in arms.items():
        for joint, (mj, ref) in joints.items():
            assert np.sign(mj) == np.sign(ref), (muscle, joint, mj, ref)
            assert abs(mj / ref - 1) < 0.30, (muscle, joint, mj, ref)


def test_moment_arms_in_flexed_pose(model, params):
    """Away from the default pose too (conditional and moving points active or not), within 30% of the original."""
    coords = {"hip_flexion_r": 0.6, "knee_angle_r": -1.0, "ankle_angle_r": 0.2, "hip_adduction_r": 0.1}
    arms = fidelity.moment_arms(model, params, coords)
    for muscle, joints in arms.items():
        for joint, (mj, ref) in joints.items():
            if muscle.endswith("_r") and abs(ref) > 0.01:
                assert abs(mj / ref - 1) < 0.30, (muscle, joint, mj, ref)


def test_mtu_lengths_at_default_pose(model, params):
    for name, (mj, ref) in fidelity.mtu_lengths(model, params).items():
        assert abs(mj / ref - 1) < 0.10, (name, mj, ref)


def test_muscle_params_recoverable(model):
    p = mjmodel.muscle_params(model)
    assert all(v.shape == (22,) for v in p.values())
    np.testing.assert_allclose(model.actuator_gainprm[:22, 2], p["fmax"] * p["cos_pennation"], rtol=1e-6)
    lr, rng = model.actuator_lengthrange[:22], model.actuator_gainprm[:22, :2]
    np.testing.assert_allclose((lr[:, 1] - lr[:, 0]) / (rng[:, 1] - rng[:, 0]), p["lopt"], rtol=1e-6)  # L0 = lopt
    np.testing.assert_allclose(lr[:, 0] - rng[:, 0] * p["lopt"], p["tendon_slack_model"], atol=1e-8)
    np.testing.assert_allclose(model.actuator_dynprm[:22, :2], np.tile([0.01, 0.04], (22, 1)))


def test_reset_keyframe_and_fibre_state(model, rollouts):
    key = model.key(mjmodel.INIT_KEYFRAME)
    expected = np.zeros(model.nq)
    expected[model.joint("pelvis_ty").qposadr[0]] = 0.94
    np.testing.assert_array_equal(key.qpos, expected)
    np.testing.assert_array_equal(key.act, np.full(22, 0.05))
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, key.id)
    mujoco.mj_forward(model, data)
    f, lnorm, v = mjmodel.muscle_fiber_state(model, data)
    # the original's reset observation, after equilibrateMuscles (right leg: f at 262::3, l at 263::3)
    np.testing.assert_allclose(lnorm[:11], rollouts["reset_fiber_length_r"], atol=0.01)
    np.testing.assert_allclose(f[:11], rollouts["reset_fiber_force_r"], atol=0.025)
    np.testing.assert_allclose(v, 0.0, atol=1e-9)


def test_reset_contact(model):
    contact = fidelity.reset_contact(model)
    for side in "rl":  # regression guards at what the fitted contact achieves (0.3% and 3.5%)
        assert abs(contact[side]["force"] / (0.684 * mjmodel.BODY_WEIGHT) - 1) < 0.02
        assert abs(contact[side]["penetration"] / 0.025 - 1) < 0.06


def test_limit_torques_close_to_reference(params, model):
    # within 3 N m everywhere (a zero torque misses by 9.8 N m at 3 deg past the limit) and 15% where it is large
    for x, ref, mj in fidelity.limit_torque_table(params, model):
        assert abs(mj - ref) < 3.0, (x, ref, mj)
        assert abs(ref) < 5 or abs(mj / ref - 1) < 0.15, (x, ref, mj)


def test_knee_polynomial_follows_splines(params):
    cx, cy, (tx0, ty0) = knee_polycoef(params)
    table = np.asarray(params["validation"]["knee_translation_vs_angle_deg_tx_ty"])
    q = np.deg2rad(table[:, 0])
    assert np.abs(np.polyval(cx[::-1], q) + tx0 - table[:, 1]).max() < 5e-4
    assert np.abs(np.polyval(cy[::-1], q) + ty0 - table[:, 2]).max() < 5e-4


def test_const005_falls_like_the_original(model, rollouts):
    out = fidelity.replay(model, rollouts["const005_action"], n_steps=200)
    original = int(rollouts["const005_steps"])
    # the default dynamics fall at 104 against the original's 115 (dynamics="osim": 115, tests/test_l2m_osim.py)
    assert out["fall_step"] > 0 and abs(out["fall_step"] / original - 1) < 0.15, (out["fall_step"], original)


@pytest.mark.parametrize(("name", "tolerance"), [("const005", 0.010), ("rand_rs0", 0.030)])
def test_pelvis_height_tracks_original_first_30_steps(model, rollouts, name, tolerance):
    # the original's pelvis moves 16 mm (const005) and 111 mm (rand_rs0) in these steps; ours stays within 7 and 25 mm
    out = fidelity.replay(model, rollouts[f"{name}_action"], n_steps=30)
    deviation = np.abs(out["pelvis_ty"] - rollouts[f"{name}_pelvis_ty"][:31])
    assert deviation.max() < tolerance, deviation.max()


def _rot(axis: str, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return {
        "x": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
        "y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
        "z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]),
    }[axis]


def test_joint_composition_matches_opensim_custom_joints(model, params):
    """Pelvis and hip orientations equal OpenSim's body-fixed rotation1-2-3 sequences (z, x, y in OpenSim axes),
    and the pelvis translations stay along the ground axes whatever the rotations."""
    p = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # OpenSim -> MuJoCo
    coords = {"pelvis_tilt": 0.4, "pelvis_list": -0.3, "pelvis_rotation": 0.7, "pelvis_tx": 0.2, "pelvis_tz": 0.1}
    coords |= {"hip_flexion_r": 0.5, "hip_adduction_r": 0.25, "hip_flexion_l": -0.2, "hip_adduction_l": 0.3}
    data = mujoco.MjData(model)
    fidelity.set_pose(model, data, coords, params)
    r_pelvis = _rot("z", 0.4) @ _rot("x", -0.3) @ _rot("y", 0.7)
    np.testing.assert_allclose(data.xmat[model.body("pelvis").id].reshape(3, 3), p @ r_pelvis @ p.T, atol=1e-12)
    np.testing.assert_allclose(data.xpos[model.body("pelvis").id], p @ [0.2, 0.94, 0.1], atol=1e-12)
    for side, add_axis in (("r", 1.0), ("l", -1.0)):  # left adduction axis is -x
        r_hip = _rot("z", coords[f"hip_flexion_{side}"]) @ _rot("x", add_axis * coords[f"hip_adduction_{side}"])
        np.testing.assert_allclose(
            data.xmat[model.body(f"femur_{side}").id].reshape(3, 3), p @ r_pelvis @ r_hip @ p.T, atol=1e-12
        )
