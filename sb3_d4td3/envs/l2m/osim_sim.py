"""One env step of the ``"osim"`` dynamics: MuJoCo's rigid bodies driven by the original's muscles, contact, limits.

Each physics step: the forces of the current state (tendon forces from the fibre state as actuator inputs, the
Hunt-Crossley wrenches on the feet, the limit torques) are set; ``mj_step2`` integrates the bodies; the muscles
advance their activation and fibre length over the same step; ``mj_step1`` computes the new positions, velocities
and path lengths, from which the next forces follow. After a step ``data`` is computed to the velocity stage and
holds the forces of that state (MuJoCo's accelerations and constraint forces are those of the last physics step).

The classes here and in :mod:`.osim_dynamics` / :mod:`.osim_contact` are the reference; :meth:`OsimSimulator.step`
runs by default in a compiled C kernel (:mod:`.osim_kernel`, ``csrc/osim_kernel.c``: the same expressions in the
same order, one call per env step, ~15x faster), and in NumPy where it is not built (``backend="numpy"`` forces it).

Approximations kept (each measured; ``benchmarks/results/reflex_walk.md``, ``rollout_comparison.md``):

- the forces are explicit between 0.25 ms physics steps (see ``model.OSIM_TIMESTEP``): one step from each of the
  original's walk states misses its joint rates by 0.022 rad/s RMS (0.011 at 0.125 ms, at half the speed; 0.007 at
  0.0625 ms), mostly a lag of half a physics step in the hips and knees; the reflex walk's joint RMS against the
  original over its first 50 / 100 steps is 0.16 / 0.38 deg (0.125 ms: 0.06 / 0.07; 0.0625 ms: 0.04 / 0.04);
- fibre length takes one exponential-Euler step per physics step, activation a midpoint step (the reference's
  activations are matched to 2e-4);
- MuJoCo's muscle paths (fixed quadriceps insertions with a wrap, conditional points always on) are corrected to the
  original's by tables over hip flexion and knee angle at zero hip adduction (exact in the planar model; applied
  moment arms within 0.16 mm; the tables' 2.5 deg hip steps keep iliopsoas, whose conditional point drops out above
  45 deg of hip flexion, within 0.015 mm of the original's length over the walk).

The knee translations are the original's ``SimmSpline`` functions of the knee angle exactly (:class:`KneeCoupling`:
MuJoCo's coupling polynomial is set to the spline's cubic piece at the current angle before every physics step, and
the coupling is as stiff as MuJoCo allows, see ``model.load_model``). The quartic fits they replace were within
0.21 mm but 2 mm/rad in slope, which moved the stance foot's contact points by ~5 mm/s RMS and the regularised friction
(0.8 F / (0.1 m/s)) with them: the foot's fore-aft force at the original's walk states was off by 0.016 BW RMS (now
0), and the reflex walk fell at step 166.
"""

from __future__ import annotations

import time
import warnings

import mujoco
import numpy as np

from sb3_d4td3.envs.l2m import model as l2m_model
from sb3_d4td3.envs.l2m import osim_kernel
from sb3_d4td3.envs.l2m.osim_contact import CoordinateLimits, HuntCrossleyContact
from sb3_d4td3.envs.l2m.osim_dynamics import ThelenMuscles
from sb3_d4td3.envs.l2m.splines import SimmSpline

#: the reset activation (osim-rl sets every muscle to 0.05 before ``equilibrateMuscles``)
RESET_ACTIVATION = 0.05
#: fibre-length steps per physics step (0.25 ms fibre steps: 0.5 ms ones double the fibre force error under fast
#: activation; 0.125 ms change nothing the benchmarks see)
MUSCLE_SUBSTEPS = 1
PATH_CORRECTIONS = l2m_model.OSIM_TABLES
#: ``"c"``: the compiled kernel (:mod:`.osim_kernel`), ``"numpy"``: the classes here, ``"auto"``: the kernel if built
BACKENDS = ("auto", "c", "numpy")
_warned_no_kernel = False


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


class OsimSimulator:
    """Steps ``data`` by 0.01 s under the original's force laws.

    :param model: a model from ``load_model(..., dynamics="osim")`` (actuators are force inputs on the muscle paths)
    :param data: its data
    :param params: :func:`~sb3_d4td3.envs.l2m.model.load_params`
    :param n_substeps: physics steps per env step
    :param muscle_substeps: fibre-length integration steps per physics step
    :param backend: one of :data:`BACKENDS`: ``"c"`` runs :meth:`step` in the compiled kernel (same equations and
        order of updates as the NumPy classes, which stay the reference; an error if it is not built), ``"numpy"``
        in those classes, ``"auto"`` (default) the kernel if built, else NumPy with a warning. The kernel reads the
        state (``muscles.a``, ``muscles.lce``, ``data``) at each step but the parameters (of ``muscles``,
        ``contact``, ``limits``, ``paths``) once, here: build a new simulator after changing them
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        params: dict,
        n_substeps: int,
        muscle_substeps: int = MUSCLE_SUBSTEPS,
        backend: str = "auto",
    ) -> None:
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
        self.model, self.data, self.n_substeps = model, data, n_substeps
        self.muscle_substeps = muscle_substeps
        by_name = {m["name"]: m for m in params["muscles"]}
        self.muscles = ThelenMuscles([by_name[model.actuator(i).name] for i in range(model.nu)])
        self.contact = HuntCrossleyContact(model, params["contact"])
        self.limits = CoordinateLimits(model, params["coordinate_limit_forces"])
        self.h = model.opt.timestep
        self.knee = KneeCoupling(model, params["joints"])
        with np.load(PATH_CORRECTIONS) as table:
            self.paths = PathCorrection(model, dict(table))
        self._lmt, self._vmt = np.zeros(model.nu), np.zeros(model.nu)
        #: seconds spent per part since the last :meth:`reset_timers` (when ``profile`` is set)
        self.profile = False
        self.timers = dict.fromkeys(("physics", "muscles", "contact"), 0.0)
        self._kernel = self._load_kernel(backend)
        #: ``"c"`` or ``"numpy"``: what :meth:`step` runs
        self.backend = "numpy" if self._kernel is None else "c"
        self._timer_sums = np.zeros(3)

    def _load_kernel(self, backend: str) -> osim_kernel.OsimKernel | None:
        global _warned_no_kernel
        if backend == "numpy":
            return None
        if backend == "c" and not osim_kernel.available():
            raise RuntimeError(f"backend='c': {osim_kernel.REASON}")
        if not osim_kernel.available():
            if not _warned_no_kernel:
                warnings.warn(f"osim dynamics: stepping in NumPy, ~15x slower: {osim_kernel.REASON}", stacklevel=3)
                _warned_no_kernel = True
            return None
        return osim_kernel.OsimKernel(self)

    def reset(self) -> None:
        """Put the knees on their splines, equilibrate the fibres at the current pose (after ``mj_forward``) and set
        the forces of that state."""
        self.knee.place(self.model, self.data)
        mujoco.mj_forward(self.model, self.data)
        self.muscles.equilibrate(self.paths.paths(self.data)[0], RESET_ACTIVATION)
        self._forces()

    def reset_forces(self) -> None:
        """Recompute the forces of the current state, after editing ``data`` (then :meth:`KneeCoupling.place` and
        ``mj_forward``) or the muscles."""
        self.knee.update(self.model, self.data)
        self._forces()

    def _forces(self) -> None:
        self._muscle_forces()
        self.contact.apply(self.data)
        self.limits.apply(self.model, self.data)  # sets qfrc_applied's limited dofs; the knee moments add to it
        self.paths.apply(self.data, -self.data.ctrl)

    def _muscle_forces(self) -> None:
        self._lmt, self._vmt = self.paths.paths(self.data)
        np.negative(self.muscles.update(self._lmt), out=self.data.ctrl)  # a tendon pulls: negative along its length

    def step(self, excitation: np.ndarray) -> None:
        """Hold ``excitation`` (22, in [0, 1]) for ``n_substeps`` physics steps."""
        if self._kernel is not None:
            return self._step_kernel(self._kernel, excitation)
        if self.profile:
            return self._step_profiled(excitation)
        m, d = self.model, self.data
        for _ in range(self.n_substeps):
            lmt, vmt = self._lmt, self._vmt
            mujoco.mj_step2(m, d)
            self._advance_muscles(excitation, lmt, vmt)
            self.knee.update(m, d)
            mujoco.mj_step1(m, d)
            self._forces()

    def _step_kernel(self, kernel: osim_kernel.OsimKernel, excitation: np.ndarray) -> None:
        """:meth:`step` in C: the state goes in and comes back as new arrays (as the NumPy path's are new)."""
        mus, nu = self.muscles, self.model.nu
        state = np.empty(6 * nu + 2 * len(self.paths.rows))
        rows = state[: 6 * nu].reshape(6, nu)
        rows[0], rows[1], rows[2], rows[3], rows[4], rows[5] = mus.a, mus.lce, mus.fse, mus.cos_phi, self._lmt, self._vmt
        state[6 * nu :] = self.paths.moments.ravel()
        timers = self._timer_sums if self.profile else None
        if timers is not None:
            timers[:] = 0.0
        kernel.step(state, excitation, self.n_substeps, self.muscle_substeps, self.h, timers)
        mus.a, mus.lce, mus.fse, mus.cos_phi, self._lmt, self._vmt = rows
        mus._lmt = self._lmt
        self.paths.moments = state[6 * nu :].reshape(2, -1)
        if timers is not None:
            for key, t in zip(("physics", "muscles", "contact"), timers.tolist(), strict=True):
                self.timers[key] += t

    def _advance_muscles(self, excitation: np.ndarray, lmt: np.ndarray, vmt: np.ndarray) -> None:
        n = self.muscle_substeps
        h = self.h / n
        self.muscles.advance(excitation, lmt, vmt, h)
        for k in range(1, n):
            lmt_k = lmt + (k * h) * vmt
            self.muscles.update(lmt_k)
            self.muscles.advance(excitation, lmt_k, vmt, h)

    def _step_profiled(self, excitation: np.ndarray) -> None:
        m, d, t = self.model, self.data, self.timers
        clock = time.perf_counter
        for _ in range(self.n_substeps):
            t0 = clock()
            lmt, vmt = self._lmt, self._vmt
            mujoco.mj_step2(m, d)
            t1 = clock()
            self._advance_muscles(excitation, lmt, vmt)
            self.knee.update(m, d)
            t2 = clock()
            mujoco.mj_step1(m, d)
            t3 = clock()
            self._muscle_forces()
            t4 = clock()
            self.contact.apply(d)
            self.limits.apply(m, d)
            self.paths.apply(d, -d.ctrl)
            t5 = clock()
            t["physics"] += (t1 - t0) + (t3 - t2)
            t["muscles"] += (t2 - t1) + (t4 - t3)
            t["contact"] += t5 - t4
