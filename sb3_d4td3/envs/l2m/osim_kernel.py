"""ctypes binding of ``csrc/osim_kernel.c``: :meth:`OsimSimulator.step <.osim_sim.OsimSimulator.step>` in one C call.

The library is built by ``setup.py`` (``pip install -e . --no-build-isolation --no-deps``, or a wheel) into this
folder. It includes no MuJoCo header: it gets ``mj_step1`` / ``mj_step2`` from the libmujoco the ``mujoco`` module
has loaded, ``mjModel`` / ``mjData`` as addresses, and the fields the forces use as pointers to the bindings' NumPy
views (stable for the ``MjData``'s lifetime), so one build runs on every supported MuJoCo version.
"""

from __future__ import annotations

import ctypes
import glob
import os
from typing import TYPE_CHECKING

import mujoco
import numpy as np

from sb3_d4td3.common.native import open_library
from sb3_d4td3.envs.l2m import osim_dynamics

if TYPE_CHECKING:
    from sb3_d4td3.envs.l2m.osim_sim import OsimSimulator

HERE = os.path.dirname(os.path.abspath(__file__))
#: the version of osim_step's arguments and of :class:`_Kernel`: ``csrc/osim_kernel.c``'s ``osim_kernel_abi()``
ABI = 1
#: rows of the muscle parameter table: :class:`~.osim_dynamics.ThelenMuscles` attributes (the C ``enum``'s order)
MUSCLE_PARAMS: tuple[str, ...] = ("fmax", "lopt", "lts", "height", "vmax_l", "tau_a", "tau_d", "kshape", "etoe")
MUSCLE_PARAMS += ("klin", "kpe_e0", "fpe_den", "af", "flen", "min_lce", "_delta")
_D, _I = ctypes.c_void_p, ctypes.c_int64  # every pointer travels as an address
#: the C ``Kernel`` struct's fields, in order: addresses (MuJoCo's), sizes, addresses (the packed parameters)
_MUJOCO_FIELDS: tuple[str, ...] = ("step1", "step2", "model", "data", "qpos", "qvel", "geom_xpos", "cvel", "subtree_com")
_MUJOCO_FIELDS += ("xipos", "actuator_length", "actuator_velocity", "ctrl", "qfrc_applied", "xfrc_applied", "dof_damping")
_SIZES = ("nu", "n_rows", "n_limits")
_PARAMETERS: tuple[str, ...] = ("muscle", "scalar", "offset", "active_lo", "active_hi", "table", "rows", "active_axis")
_PARAMETERS += ("hip_q", "knee_q", "hip_dof", "knee_dof", "base", "strides", "corner", "radius", "stiffness", "geoms")
_PARAMETERS += ("bodies", "roots", "sphere_foot", "feet", "upper", "lower", "k_up", "k_low", "damp", "width", "qadr", "dof")
#: then KneeCoupling's: model.eq_data, the sizes, and its packed arrays
_KNEE_FIELDS: tuple[tuple[str, type], ...] = (("eq_data", _D), ("n_couplings", _I), ("n_knots", _I), ("eq_stride", _I))
_KNEE_FIELDS += (("eqs", _D), ("coupling_knee_q", _D), ("knots", _D), ("pieces", _D))


class _Kernel(ctypes.Structure):
    """The C ``Kernel`` struct."""

    _fields_ = [*((f, _D) for f in _MUJOCO_FIELDS), *((f, _I) for f in _SIZES), *((f, _D) for f in _PARAMETERS), *_KNEE_FIELDS]


def _load() -> tuple[ctypes.CDLL | None, str]:
    lib, reason = open_library(HERE, "_osim_kernel", ABI)
    if lib is None:
        return None, f"the compiled kernel: {reason}"
    lib.osim_step.restype = ctypes.c_int
    lib.osim_step.argtypes = [ctypes.POINTER(_Kernel), _D, _D, _I, _I, ctypes.c_double, _D, _D]
    return lib, ""


def _libmujoco() -> ctypes.CDLL:
    """The libmujoco that the ``mujoco`` module has loaded (same file, so the same handle)."""
    folder = os.path.dirname(mujoco.__file__)
    names = ("libmujoco.so.*", "libmujoco.*.dylib", "libmujoco.dylib", "mujoco.dll")
    paths = sorted(p for n in names for p in glob.glob(os.path.join(folder, n)))
    if not paths:
        raise OSError(f"no libmujoco next to {mujoco.__file__}")
    own = [p for p in paths if mujoco.__version__ in os.path.basename(p)]
    return ctypes.CDLL((own or paths)[0])


_LIB, REASON = _load()


def available() -> bool:
    """Whether the compiled kernel is built and loads (:data:`REASON` says why not)."""
    return _LIB is not None


def _address(a: np.ndarray) -> int:
    return a.__array_interface__["data"][0]


class OsimKernel:
    """The C step of an :class:`~.osim_sim.OsimSimulator`: its parameters packed once, its data fields by address.

    :param sim: the simulator (its ``model``, ``data``, ``muscles``, ``contact``, ``limits`` and ``paths``)
    """

    def __init__(self, sim: OsimSimulator) -> None:
        if _LIB is None:
            raise RuntimeError(REASON)
        m, d, mus, con, lim, pc, knee = sim.model, sim.data, sim.muscles, sim.contact, sim.limits, sim.paths, sim.knee
        if len(con.geoms) != 6 or m.nu > 64:
            raise ValueError("the kernel is built for 2 feet x 3 spheres and at most 64 muscles")
        self._keep: list = []  # the arrays whose addresses the struct holds

        def arr(x: object, dtype: type = np.float64) -> int:
            a: np.ndarray = np.ascontiguousarray(x, dtype=dtype)
            self._keep.append(a)
            return _address(a)

        def field(a: np.ndarray) -> int:  # a binding's view into mjData / mjModel memory (used in place)
            assert a.dtype == np.float64 and a.flags.c_contiguous
            self._keep.append(a)
            return _address(a)

        lib = _libmujoco()
        (hip_q0, hip_dq, hip_n), (knee_q0, knee_dq, knee_n) = pc.grid
        dyn = osim_dynamics
        scalars = [dyn._FTOE / (dyn._E3 - 1.0), dyn._KTOE, dyn._FTOE, dyn.MIN_ACTIVATION, dyn.COS_PENNATION_MIN]
        scalars += [dyn.FV_EXTRAPOLATION, con.mu, con.v_t, con.damping]  # the C enum's order
        scalars += [hip_q0, hip_dq, hip_n, knee_q0, knee_dq, knee_n]
        k = _Kernel(
            step1=ctypes.cast(lib.mj_step1, ctypes.c_void_p).value,
            step2=ctypes.cast(lib.mj_step2, ctypes.c_void_p).value,
            model=m._address,
            data=d._address,
            **{f: field(getattr(d, f)) for f in ("qpos", "qvel", "geom_xpos", "cvel", "subtree_com", "xipos")},
            **{f: field(getattr(d, f)) for f in ("actuator_length", "actuator_velocity", "ctrl", "qfrc_applied")},
            xfrc_applied=field(d.xfrc_applied),
            dof_damping=field(m.dof_damping),
            nu=m.nu,
            n_rows=len(pc.rows),
            n_limits=len(lim.dof),
            muscle=arr([getattr(mus, p) for p in MUSCLE_PARAMS]),
            scalar=arr(scalars),
            offset=arr(pc.offset),
            active_lo=arr(pc.active_lo),
            active_hi=arr(pc.active_hi),
            table=arr(pc._flat),
            **{f: arr(getattr(pc, f), np.int64) for f in ("rows", "active_axis", "hip_q", "knee_q", "hip_dof", "knee_dof")},
            base=arr(pc._base, np.int64),
            strides=arr(pc._strides, np.int64),
            corner=arr(pc._corner, np.int64),
            radius=arr(con.radius),
            stiffness=arr(con.stiffness),
            **{f: arr(getattr(con, f), np.int64) for f in ("geoms", "bodies", "roots", "sphere_foot", "feet")},
            **{f: arr(getattr(lim, f)) for f in ("upper", "lower", "k_up", "k_low", "damp", "width")},
            qadr=arr(lim.qadr, np.int64),
            dof=arr(lim.dof, np.int64),
            eq_data=field(m.eq_data),
            n_couplings=len(knee.eqs),
            n_knots=knee.knots.shape[1],
            eq_stride=m.eq_data.shape[1],
            eqs=arr(knee.eqs, np.int64),
            coupling_knee_q=arr(knee.knee_q, np.int64),
            knots=arr(knee.knots),
            pieces=arr(knee.pieces),
        )
        self._struct, self._lib = k, lib  # the struct holds mj_step1 / mj_step2 of `lib`: keep it loaded
        self._ref = ctypes.byref(k)
        self._u = np.zeros(m.nu)  # the excitations, copied in (any shape NumPy broadcasts to (nu,), any dtype)
        self._u_address = _address(self._u)
        self._contact, self._foot_force, self._foot_force_address = con, con.foot_force, 0

    def step(
        self,
        state: np.ndarray,
        excitation: np.ndarray,
        n_substeps: int,
        muscle_substeps: int,
        h: float,
        timers: np.ndarray | None = None,
    ) -> None:
        """Run ``n_substeps`` physics steps of ``h`` seconds in place (and write the contact's ``foot_force``).

        :param state: float64 (6 nu + 2 n_rows,): activation, fibre length, fse, cos phi, path lengths and speeds,
            then the path tables' moments; read and written
        :param excitation: the excitations (nu,)
        :param n_substeps: physics steps
        :param muscle_substeps: fibre-length integration steps per physics step
        :param h: physics step (s)
        :param timers: float64 (3,) added to (physics, muscles, contact seconds), or None not to time
        """
        np.copyto(self._u, excitation)
        if self._contact.foot_force is not self._foot_force or not self._foot_force_address:  # written in place
            f = self._foot_force = self._contact.foot_force
            assert f.dtype == np.float64 and f.shape == (2, 3) and f.flags.c_contiguous and f.flags.writeable
            self._foot_force_address = _address(f)
        t = 0 if timers is None else _address(timers)
        rc = _LIB.osim_step(  # type: ignore[union-attr]
            self._ref, _address(state), self._u_address, n_substeps, muscle_substeps, h, self._foot_force_address, t
        )
        if rc == -1:
            raise IndexError("a path table index is out of range (the hip or knee angle is not finite)")
        if rc != 0:
            raise ValueError(f"muscle_substeps must be >= 1, got {muscle_substeps}")
