"""The original's muscle paths and knee kinematics where MuJoCo's differ, for the ``"osim"`` dynamics.

- :class:`PathCorrection`: MuJoCo's muscle paths (fixed quadriceps insertions with a wrap, conditional points always
  on) corrected to the original's lengths and moment arms by tables over hip flexion and knee angle
  (``assets/osim_path_corrections.npz``, built by ``tooling/path_corrections.py``);
- :class:`KneeCoupling`: the knee translations on the original's ``SimmSpline`` functions of the knee angle.
"""

from __future__ import annotations

import mujoco
import numpy as np

from sb3_d4td3.envs.l2m.splines import SimmSpline


class PathCorrection:
    """The original's muscle-tendon lengths from MuJoCo's paths: a constant offset, or for the muscles whose path
    differs (see ``tooling/path_corrections.py``) a table over hip flexion and knee angle, whose derivatives add hip
    and knee moments.

    :param model: the MuJoCo model (actuators in action order)
    :param table: the arrays of ``assets/osim_path_corrections.npz``
    """

    def __init__(self, model: mujoco.MjModel, table: dict) -> None:
        names = [model.actuator(i).name for i in range(model.nu)]
        offset = dict(zip(table["offset_names"].tolist(), table["offset"].tolist(), strict=True))
        self.offset = np.array([offset.get(n, 0.0) for n in names])
        corrected = table["names"].tolist()
        self.rows = np.array([i for i, n in enumerate(names) if n in corrected])
        k = [corrected.index(names[i]) for i in self.rows]
        tab = table["table"][k].astype(np.float64)  # (muscle, branch, length/d hip/d knee, hip, knee)
        _, _, n_val, n_hip, n_knee = tab.shape
        # flat, (muscle, branch, hip, knee, quantity): one take() gathers a cell's 4 corners x 3 quantities
        self._flat = np.ascontiguousarray(tab.transpose(0, 1, 3, 4, 2)).ravel()
        self._strides = (2 * n_hip * n_knee * n_val, n_hip * n_knee * n_val, n_knee * n_val, n_val)
        corner = np.array([0, self._strides[3] * 1, self._strides[2], self._strides[2] + self._strides[3]])
        self._corner = (corner[:, None] + np.arange(n_val)[None, :]).ravel()  # (4 corners x 3 quantities)
        self.active_lo, self.active_hi = table["active_range"][k].T
        self.active_axis = table["active_axis"][k]  # the coordinate switching the conditional point: 0 hip, 1 knee
        knee = [model.joint(f"knee_angle_{names[i][-1]}") for i in self.rows]
        hip = [model.joint(f"hip_flexion_{names[i][-1]}") for i in self.rows]
        self.knee_q, self.knee_dof = np.array([j.qposadr[0] for j in knee]), np.array([j.dofadr[0] for j in knee])
        self.hip_q, self.hip_dof = np.array([j.qposadr[0] for j in hip]), np.array([j.dofadr[0] for j in hip])
        self.grid = [(np.deg2rad(g[0]), np.deg2rad(g[1]), int(g[2])) for g in (table["hip_grid"], table["knee_grid"])]
        self._base = np.arange(len(self.rows)) * self._strides[0]
        self.moments = np.zeros((2, len(self.rows)))  # d correction / d (hip, knee)
        self._weights = np.zeros((len(self.rows), 4))

    def _cell(self, q: np.ndarray, axis: int) -> tuple[np.ndarray, np.ndarray]:
        q0, dq, n = self.grid[axis]
        x = np.minimum(np.maximum((q - q0) / dq, 0.0), n - 1.000001)
        i = x.astype(np.intp)
        return i, x - i

    def paths(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """Path lengths (m) and lengthening speeds (m/s) of the original, from ``data`` at the velocity stage."""
        qpos, qvel = data.qpos, data.qvel
        hip, knee = qpos[self.hip_q], qpos[self.knee_q]
        i, fi = self._cell(hip, 0)
        j, fj = self._cell(knee, 1)
        q = np.where(self.active_axis == 0, hip, knee)
        on = (q >= self.active_lo) & (q <= self.active_hi)
        st = self._strides
        start = self._base + on * st[1] + i * st[2] + j * st[3]
        c = self._flat.take(start[:, None] + self._corner).reshape(-1, 4, 3)  # (muscle, corner, quantity)
        w = self._weights  # corners (i, j), (i, j + 1), (i + 1, j), (i + 1, j + 1)
        gi, gj = 1.0 - fi, 1.0 - fj
        w[:, 0], w[:, 1], w[:, 2], w[:, 3] = gi * gj, gi * fj, fi * gj, fi * fj
        vals = (c * w[:, :, None]).sum(axis=1)
        self.moments = vals[:, 1:].T
        lmt = data.actuator_length + self.offset
        lmt[self.rows] += vals[:, 0]
        vmt = data.actuator_velocity.copy()
        vmt[self.rows] += self.moments[0] * qvel[self.hip_dof] + self.moments[1] * qvel[self.knee_dof]
        return lmt, vmt

    def apply(self, data: mujoco.MjData, tension: np.ndarray) -> None:
        """Add the corrections' hip and knee torques, -F d correction / dq, to ``qfrc_applied``."""
        f = tension[self.rows]
        np.add.at(data.qfrc_applied, self.hip_dof, -f * self.moments[0])
        np.add.at(data.qfrc_applied, self.knee_dof, -f * self.moments[1])


class KneeCoupling:
    """The knee translations as the original's CustomJoint computes them: ``SimmSpline`` functions of the knee angle.

    Each of MuJoCo's joint couplings ``knee_t[xy]_[rl]_coupling`` (slide = polynomial of the knee angle) is given the
    power-basis coefficients of the spline's piece at the current knee angle; the pieces are cubics (the linear
    extensions outside the knots), so the constraint, its Jacobian and its velocity are the spline's exactly.

    :param model: the ``"osim"`` model (its knee slides are offsets from the tibia's position at knee angle 0)
    :param joints: the packaged parameter file's ``joints`` entry (the knee's ``spatial_transform`` splines)
    """

    def __init__(self, model: mujoco.MjModel, joints: dict) -> None:
        eqs = [e for e in range(model.neq) if model.equality(e).name.endswith("_coupling")]
        splines = []
        for e in eqs:
            _, axis, side, _ = model.equality(e).name.split("_")  # knee_tx_r_coupling
            st = {t["axis_name"]: t["function"] for t in joints[f"knee_{side}"]["spatial_transform"]}
            f = st["translation1" if axis == "tx" else "translation2"]
            splines.append(SimmSpline(f["x"], f["y"]))
        self.eqs = np.array(eqs)
        self.slide_q = model.jnt_qposadr[model.eq_obj1id[self.eqs]]
        self.slide_v = model.jnt_dofadr[model.eq_obj1id[self.eqs]]
        self.knee_q = model.jnt_qposadr[model.eq_obj2id[self.eqs]]
        self.knee_v = model.jnt_dofadr[model.eq_obj2id[self.eqs]]
        n = max(len(sp.x) for sp in splines)
        self.knots = np.full((len(eqs), n), np.inf)  # padded: a piece index is the number of knots at or below q
        self.pieces = np.zeros((len(eqs), n + 1, 4))
        for k, sp in enumerate(splines):
            self.knots[k, : len(sp.x)] = sp.x
            seg = sp.segments()
            seg[:, 0] -= float(sp(0.0))  # the slides are offsets from the knee-angle-0 position
            self.pieces[k, : len(sp.x) + 1] = seg
            self.pieces[k, len(sp.x) + 1 :] = seg[-1]
        self._rows = np.arange(len(eqs))

    def _piece(self, data: mujoco.MjData) -> np.ndarray:
        q = data.qpos[self.knee_q]
        return self.pieces[self._rows, (q[:, None] >= self.knots).sum(axis=1)]

    def update(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        """Set the couplings to the spline pieces at the current knee angles (before ``mj_step1``/``mj_forward``)."""
        model.eq_data[self.eqs, :4] = self._piece(data)
        model.eq_data[self.eqs, 4] = 0.0

    def place(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        """Put the knee slides on the splines (positions and velocities) at the current knee angles and speeds."""
        c = self._piece(data)
        q = data.qpos[self.knee_q]
        data.qpos[self.slide_q] = c[:, 0] + q * (c[:, 1] + q * (c[:, 2] + q * c[:, 3]))
        data.qvel[self.slide_v] = (c[:, 1] + q * (2.0 * c[:, 2] + q * 3.0 * c[:, 3])) * data.qvel[self.knee_v]
        self.update(model, data)
