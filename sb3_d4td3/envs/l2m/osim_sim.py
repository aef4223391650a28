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

The knee translations are the original's ``SimmSpline`` functions of the knee angle exactly
(:class:`~.osim_paths.KneeCoupling`: MuJoCo's coupling polynomial is set to the spline's cubic piece at the current
angle before every physics step, and the coupling is as stiff as MuJoCo allows, see ``model.load_model``). The
quartic fits they replace were within 0.21 mm but 2 mm/rad in slope, which moved the stance foot's contact points by
~5 mm/s RMS and the regularised friction (0.8 F / (0.1 m/s)) with them: the foot's fore-aft force at the original's
walk states was off by 0.016 BW RMS (now 0), and the reflex walk fell at step 166.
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
from sb3_d4td3.envs.l2m.osim_paths import KneeCoupling, PathCorrection

#: the reset activation (osim-rl sets every muscle to 0.05 before ``equilibrateMuscles``)
RESET_ACTIVATION = 0.05
#: fibre-length steps per physics step (0.25 ms fibre steps: 0.5 ms ones double the fibre force error under fast
#: activation; 0.125 ms change nothing the benchmarks see)
MUSCLE_SUBSTEPS = 1
PATH_CORRECTIONS = l2m_model.OSIM_TABLES
#: ``"c"``: the compiled kernel (:mod:`.osim_kernel`), ``"numpy"``: the classes here, ``"auto"``: the kernel if built
BACKENDS = ("auto", "c", "numpy")
_warned_no_kernel = False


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
        """Recompute the forces of the current state, after editing ``data`` (then :meth:`~.osim_paths.KneeCoupling.place` and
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
