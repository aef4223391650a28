"""Read the 97 body values of the L2M2019 observation from MuJoCo's ``MjData``, with precomputed indices.

Frames: MuJoCo x forward, y left, z up; the pelvis joints' qpos are the OpenSim coordinates (``pelvis_tz``
points right, so the global position is ``(tx, -tz)``). Muscles use the rigid-tendon model: fiber length =
(tendon length - tendon slack) / lopt, fiber velocity = tendon velocity / lopt, f = fiber force / Fmax.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from sb3_d4td3.envs.l2m.model import MUSCLES
from sb3_d4td3.envs.l2m.reward import BODY_WEIGHT

PELVIS_JOINTS = ("pelvis_tx", "pelvis_ty", "pelvis_tz", "pelvis_tilt", "pelvis_list", "pelvis_rotation")
LEG_JOINTS = ("hip_adduction", "hip_flexion", "knee_angle", "ankle_angle")  # obs order: hip_abd, hip, knee, ankle
LEG_SIGNS = (-1.0, -1.0, 1.0, -1.0)  # hip_abd = -adduction, hip = -flexion, knee = +angle, ankle = -angle
ACTUATORS = MUSCLES
#: Contact sensors (``data="force" reduce="netforce"``) of foot_r / foot_l on the floor: the foot's force on it.
GRF_SENSORS = ("ground_force_r", "ground_force_l")


def _id(model: mujoco.MjModel, kind: mujoco.mjtObj, name: str) -> int:
    i = mujoco.mj_name2id(model, kind, name)
    if i < 0:
        raise ValueError(f"the model has no {kind.name[6:].lower()} named {name!r}")
    return i


class BodyReader:
    """Fills the 97 body values; also exposes the pelvis state and the feet's ground forces.

    :param model: the gait14dof22musc MuJoCo model, with the ``GRF_SENSORS``
    :param params: :func:`~sb3_d4td3.envs.l2m.model.muscle_params` of the model (``fmax``, ``lopt``,
        ``tendon_slack_model``, ``cos_pennation``, each (22,) in action order)
    """

    def __init__(self, model: mujoco.MjModel, params: dict[str, np.ndarray]) -> None:
        self.model = model
        lopt, slack = params["lopt"], params["tendon_slack_model"]
        fiber_fmax = params["fmax"] * params["cos_pennation"]  # MuJoCo's force is along the tendon
        jnt = [_id(model, mujoco.mjtObj.mjOBJ_JOINT, n) for n in PELVIS_JOINTS]
        self.q_pelvis = model.jnt_qposadr[jnt]
        self.v_pelvis = model.jnt_dofadr[jnt]
        acts = [_id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, n) for n in ACTUATORS]
        if acts != list(range(len(ACTUATORS))) or model.nu != len(ACTUATORS):
            raise ValueError(f"the model's actuators must be the 22 muscles in action order {ACTUATORS}")
        leg_joints = [_id(model, mujoco.mjtObj.mjOBJ_JOINT, f"{j}_{s}") for s in "rl" for j in LEG_JOINTS]
        nq, nv, nu = model.nq, model.nv, model.nu
        # source vector: [qpos, qvel, actuator_force, actuator_length, actuator_velocity, 6 rotated GRF, 2 rotated v]
        o_f, o_l, o_v = nq + nv, nq + nv + nu, nq + nv + 2 * nu
        o_grf, o_vel = nq + nv + 3 * nu, nq + nv + 3 * nu + 6
        self._src = np.zeros(o_vel + 2)
        idx, scale, offset = np.zeros(97, np.intp), np.ones(97), np.zeros(97)
        qp, vp = self.q_pelvis, nq + self.v_pelvis
        # pelvis: height, pitch = -tilt, roll = list, v fwd, v left, v up, -d tilt, d list, d rotation
        idx[:9] = [qp[1], qp[3], qp[4], o_vel, o_vel + 1, vp[1], vp[3], vp[4], vp[5]]
        scale[:9] = [1, -1, 1, 1, 1, 1, -1, 1, 1]
        for leg in range(2):
            b = 9 + 44 * leg
            idx[b : b + 3] = o_grf + 3 * leg + np.arange(3)
            joints = leg_joints[4 * leg : 4 * leg + 4]
            idx[b + 3 : b + 7] = model.jnt_qposadr[joints]
            idx[b + 7 : b + 11] = nq + model.jnt_dofadr[joints]
            scale[b + 3 : b + 11] = LEG_SIGNS * 2
            m = np.arange(11) + 11 * leg
            mus = b + 11 + 3 * np.arange(11)
            idx[mus], scale[mus] = o_f + m, -1.0 / fiber_fmax[m]
            idx[mus + 1], scale[mus + 1], offset[mus + 1] = o_l + m, 1.0 / lopt[m], -slack[m] / lopt[m]
            idx[mus + 2], scale[mus + 2] = o_v + m, 1.0 / lopt[m]
        self._idx, self._scale, self._offset = idx, scale, offset
        self._slices = (
            slice(0, nq),
            slice(nq, nq + nv),
            slice(o_f, o_l),
            slice(o_l, o_v),
            slice(o_v, o_grf),
            slice(o_grf, o_vel + 2),
        )
        self._qtx, self._qtz, self._qrot = (int(self.q_pelvis[i]) for i in (0, 2, 5))
        self._vtx, self._vtz = int(self.v_pelvis[0]), int(self.v_pelvis[2])
        # the sensors give each foot's net contact force on the floor, world frame
        adr = [model.sensor_adr[_id(model, mujoco.mjtObj.mjOBJ_SENSOR, n)] for n in GRF_SENSORS]
        grf = np.concatenate([np.arange(a, a + 3) for a in adr])
        self._grf = slice(int(grf[0]), int(grf[0]) + 6) if np.array_equal(grf, grf[0] + np.arange(6)) else grf
        self.foot_up = (0.0, 0.0)  # upward ground force on the right and left foot (N)
        self.position = np.zeros(2)  # pelvis (x, y), global
        self.velocity = np.zeros(2)
        self.yaw = 0.0

    def ground_forces(self, data: mujoco.MjData) -> np.ndarray:
        """Force of the floor on each foot (2, 3), world frame (N), from the two contact sensors."""
        return -data.sensordata[self._grf].reshape(2, 3)

    def read(self, data: mujoco.MjData, out: np.ndarray) -> None:
        """Fill ``out`` (97,) with the body values of the current state (after ``mj_forward``)."""
        qpos, qvel = data.qpos, data.qvel
        x, y, vx, vy = qpos[self._qtx], -qpos[self._qtz], qvel[self._vtx], -qvel[self._vtz]
        pos, vel = self.position, self.velocity
        pos[0], pos[1], vel[0], vel[1] = x, y, vx, vy
        self.yaw = yaw = float(qpos[self._qrot])
        c, s = math.cos(yaw), math.sin(yaw)
        # the sensors give each foot's force on the floor: the floor's force on the foot is its negative
        rx, ry, rz, lx, ly, lz = data.sensordata[self._grf].tolist()
        self.foot_up = (-rz, -lz)
        src, sl = self._src, self._slices
        src[sl[0]], src[sl[1]] = qpos, qvel
        src[sl[2]], src[sl[3]], src[sl[4]] = data.actuator_force, data.actuator_length, data.actuator_velocity
        w = -1.0 / BODY_WEIGHT
        # GRF (fwd, lateral, up) / BW in the heading frame: right leg lateral = right, left leg lateral = left
        src[sl[5]] = (
            (c * rx + s * ry) * w, (s * rx - c * ry) * w, rz * w,
            (c * lx + s * ly) * w, (-s * lx + c * ly) * w, lz * w,
            c * vx + s * vy, -s * vx + c * vy,
        )  # fmt: skip
        src.take(self._idx, out=out)
        out *= self._scale
        out += self._offset
