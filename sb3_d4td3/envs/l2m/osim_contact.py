"""The original's foot contact (Simbody ``HuntCrossleyForce``) and joint limits (OpenSim ``CoordinateLimitForce``).

Both act on MuJoCo's state between its steps: the contact as a wrench on each foot body (``xfrc_applied``), the
limits as generalised forces (``qfrc_applied``), their damping part as ``dof_damping``, which MuJoCo's implicit
integrator treats implicitly (the ankle's exact damping rate, 1300 / s, is unstable explicitly at a 2.5 ms step).
"""

from __future__ import annotations

import mujoco
import numpy as np

from sb3_d4td3.envs.l2m.model import FOOT_GEOMS


def smooth_step(s: np.ndarray) -> np.ndarray:
    """Simbody's ``Function::Step`` on [0, 1]: 10 s^3 - 15 s^4 + 6 s^5, clamped outside."""
    s = np.clip(s, 0.0, 1.0)
    return s * s * s * (10.0 + s * (-15.0 + 6.0 * s))


class HuntCrossleyContact:
    """Three spheres per foot on the ground half-space z = 0.

    Normal force per sphere: f = (4/3) E sqrt(R) x^1.5 (1 + 1.5 c xdot), x the penetration (E the effective modulus,
    simbody's stiffness^(2/3) split between the surfaces), applied at the point midway through the penetration;
    friction 0.8 f min(v / 0.1, 1) against the slip velocity there (no stiction). A sphere with f <= 0 while touching
    gives no force, nor do the foot's spheres after it (simbody returns from its loop there).

    :param model: the MuJoCo model (``foot_r`` / ``foot_l`` bodies carrying the :data:`FOOT_GEOMS` spheres)
    :param contact: the packaged parameter file's ``contact`` entry (``E_eff``, ``c``, ``friction``, ``transition_velocity``)
    """

    def __init__(self, model: mujoco.MjModel, contact: dict) -> None:
        names = [g for side in "rl" for g in FOOT_GEOMS[side]]
        self.geoms = np.array([model.geom(n).id for n in names])
        self.radius = model.geom_size[self.geoms, 0].copy()
        self.bodies = model.geom_bodyid[self.geoms].copy()
        self.feet = np.array([model.body(f"foot_{s}").id for s in "rl"])
        self.sphere_foot = np.repeat(self.feet, 3)
        self.roots = model.body_rootid[self.bodies].copy()
        self.stiffness = 4.0 / 3.0 * contact["E_eff"] * np.sqrt(self.radius)
        self.damping = 1.5 * contact["c"]
        self.mu, self.v_t = contact["friction"], contact["transition_velocity"]
        #: force of the ground on each foot (2, 3), world frame (N), of the last :meth:`apply`
        self.foot_force = np.zeros((2, 3))

    def apply(self, data: mujoco.MjData) -> np.ndarray:
        """Set the feet's ``xfrc_applied`` from the current positions and velocities; return :attr:`foot_force`."""
        centre = data.geom_xpos[self.geoms]
        x = self.radius - centre[:, 2]
        xfrc = data.xfrc_applied
        if not (x > 0.0).any():
            xfrc[self.feet] = 0.0
            self.foot_force[:] = 0.0
            return self.foot_force
        x = np.maximum(x, 0.0)
        point = centre.copy()
        point[:, 2] = -0.5 * x
        # MuJoCo's com-based velocity: (angular, linear at the tree's centre of mass)
        cvel = data.cvel[self.bodies]
        w, r = cvel[:, :3], point - data.subtree_com[self.roots]
        v = cvel[:, 3:] + np.cross(w, r)
        fn = self.stiffness * x * np.sqrt(x) * (1.0 - self.damping * v[:, 2])
        # simbody's quirk (reference README): a touching sphere pulled off faster than its spring pushes (f <= 0) ends
        # the force's loop (`if (f <= 0) return;` in HuntCrossleyForceImpl::calcForce since simbody commit e7f8d48d,
        # 2013), so it and the foot's later spheres (heel, toe1, toe2: the order of the .osim's geometry list) get no
        # force. Older sources (before that commit) clamp the normal force and keep the negative f in the friction.
        pulled = ((x > 0.0) & (fn <= 0.0)).reshape(2, 3)
        if pulled.any():
            fn = np.where(np.logical_or.accumulate(pulled, axis=1).ravel(), 0.0, fn)
        slip = np.hypot(v[:, 0], v[:, 1])
        ft = -self.mu * fn * np.minimum(slip / self.v_t, 1.0) / np.maximum(slip, 1e-12)
        force = v * ft[:, None]
        force[:, 2] = fn
        torque = np.cross(point - data.xipos[self.sphere_foot], force)
        total = self.foot_force
        total[:] = force.reshape(2, 3, 3).sum(axis=1)
        xfrc[self.feet, :3] = total
        xfrc[self.feet, 3:] = torque.reshape(2, 3, 3).sum(axis=1)
        return self.foot_force


class CoordinateLimits:
    """``CoordinateLimitForce`` on every limited coordinate the model has.

    torque = -K S((q - q_up) / w) (q - q_up) + K S((q_low - q) / w) (q_low - q) - D (S_up + S_low) qdot, with S the
    smooth step over the transition w.

    :param model: the MuJoCo model
    :param limits: the packaged parameter file's ``coordinate_limit_forces`` (degrees, N m / deg, N m s / deg)
    """

    def __init__(self, model: mujoco.MjModel, limits: list[dict]) -> None:
        rows = [lim for lim in limits if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, lim["coordinate"]) >= 0]
        joints = [model.joint(lim["coordinate"]) for lim in rows]
        self.qadr = np.array([j.qposadr[0] for j in joints])
        self.dof = np.array([j.dofadr[0] for j in joints])
        per_rad = 180.0 / np.pi

        def col(key: str, scale: float = 1.0) -> np.ndarray:
            return np.array([lim[key] * scale for lim in rows])

        self.upper, self.lower = col("upper_limit_deg", 1 / per_rad), col("lower_limit_deg", 1 / per_rad)
        self.k_up, self.k_low = col("upper_stiffness_Nm_per_deg", per_rad), col("lower_stiffness_Nm_per_deg", per_rad)
        self.damp, self.width = col("damping_Nms_per_deg", per_rad), col("transition_deg", 1 / per_rad)
        self.names = tuple(lim["coordinate"] for lim in rows)

    def torques(self, q: np.ndarray, qdot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(spring torque, damping coefficient) per limited coordinate at coordinates ``q`` and speeds ``qdot``."""
        s_up = smooth_step((q - self.upper) / self.width)
        s_low = smooth_step((self.lower - q) / self.width)
        spring = -self.k_up * s_up * (q - self.upper) + self.k_low * s_low * (self.lower - q)
        return spring, self.damp * (s_up + s_low)

    def apply(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        """Write the spring part into ``qfrc_applied`` and the damping part into ``dof_damping``."""
        spring, damping = self.torques(data.qpos[self.qadr], data.qvel[self.dof])
        data.qfrc_applied[self.dof] = spring
        model.dof_damping[self.dof] = damping
