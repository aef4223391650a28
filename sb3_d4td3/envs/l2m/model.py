"""Runtime access to the MuJoCo gait14dof22musc model: loading, names and per-muscle parameters.

The env imports these; nothing here needs the reference folder. ``data.ctrl[:] = action`` drives the 22 muscles
(actuators are in the competition's action order). Joint ``qpos`` values equal the original's Simbody Q (the knee
slides ``knee_t[xy]_*`` are offsets from the q = 0 knee position, slaved to the knee angle). One 0.01 s env step is
``round(0.01 / model.opt.timestep)`` calls of ``mj_step``; reset with the ``init`` keyframe. The sensors
``ground_force_r`` / ``ground_force_l`` give each foot's net force on the floor (global frame, z < 0 when loaded).
"""

from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path

import mujoco
import numpy as np

XML_PATH = Path(__file__).resolve().parent / "assets" / "gait14dof22musc.xml"
PARAMS_PATH = XML_PATH.with_name("gait14dof22musc_params.json")
#: tables of the ``"osim"`` dynamics (``tooling/path_corrections.py``): path corrections and knee couplings
OSIM_TABLES = XML_PATH.with_name("osim_path_corrections.npz")

#: Full names of the 22 muscles (actuators and their tendons) in the env's action order: right leg, then left leg.
ACTUATORS = tuple(
    f"{m}_{side}"
    for side in ("r", "l")
    for m in (
        "abd",
        "add",
        "iliopsoas",
        "glut_max",
        "hamstrings",
        "rect_fem",
        "vasti",
        "bifemsh",
        "gastroc",
        "soleus",
        "tib_ant",
    )
)
#: Competition abbreviations of the 11 muscles of a leg, same order as :data:`ACTUATORS`.
MUSCLE_ABBREVIATIONS = ("HAB", "HAD", "HFL", "GLU", "HAM", "RF", "VAS", "BFSH", "GAS", "SOL", "TA")
PELVIS_JOINTS = ("pelvis_tx", "pelvis_ty", "pelvis_tz", "pelvis_tilt", "pelvis_list", "pelvis_rotation")
#: The 8 leg joints, sided (right leg, then left leg), in the model's order: flexion before adduction.
SIDED_LEG_JOINTS = tuple(
    f"{j}_{side}" for side in ("r", "l") for j in ("hip_flexion", "hip_adduction", "knee_angle", "ankle_angle")
)
#: The 14 degrees of freedom carrying the reference's coordinate names and positive directions.
JOINTS = PELVIS_JOINTS + SIDED_LEG_JOINTS
#: Slide joints carrying the knee translation (coupled to the knee angle by equality constraints; not DOFs of their own).
KNEE_SLIDES = ("knee_tx_r", "knee_ty_r", "knee_tx_l", "knee_ty_l")
#: Contact spheres per foot; the ground plane geom is ``floor``.
FOOT_GEOMS = {"r": ("heel_r", "toe1_r", "toe2_r"), "l": ("heel_l", "toe1_l", "toe2_l")}
BODIES = ("pelvis", "torso", "femur_r", "tibia_r", "foot_r", "femur_l", "tibia_l", "foot_l")
INIT_KEYFRAME = "init"
#: Model variants: osim-rl's 3D model and its planar one (``change_model(model='2D')``).
MODELS = ("3D", "2D")
#: Coordinates the planar model locks at 0 (``gait14dof22musc_planar_20170320.osim``); removed from its MuJoCo model.
PLANAR_LOCKED = ("pelvis_list", "pelvis_rotation", "pelvis_tz", "hip_adduction_r", "hip_adduction_l")
DYNAMICS = ("mujoco", "osim")
#: Physics step of the ``"osim"`` dynamics: its forces are explicit between steps. The stiff tendons make 2.5 ms steps
#: move the joints 0.01 rad off the original in 10 ms (0.5 ms: 0.001 rad); the contact's friction, a viscous
#: 0.8 F / (0.1 m/s) while the foot sticks, needs 0.25 ms (one step from the original's walk states: ankle rates off
#: by 0.28 rad/s RMS at 0.5 ms, 0.049 at 0.25 ms, 0.045 at 0.125 ms)
OSIM_TIMESTEP = 0.00025
#: Original's total mass (kg), gravity (m/s^2) and body weight (N).
MASS = 75.1646
GRAVITY = 9.80665
BODY_WEIGHT = MASS * GRAVITY


@lru_cache(maxsize=1)
def _params_text() -> str:
    return PARAMS_PATH.read_text()


def load_params() -> dict:
    """The packaged reference numbers (OpenSim frames and units): muscles, contact, coordinate limits, geometry."""
    return json.loads(_params_text())


@lru_cache(maxsize=1)
def _model_bytes() -> bytes:
    return XML_PATH.read_bytes()


def load_model(variant: str = "3D", dynamics: str = "osim") -> mujoco.MjModel:
    """A fresh ``MjModel`` compiled from the packaged XML (compilation takes a few milliseconds).

    :param variant: ``"3D"`` or ``"2D"``: the planar model, whose :data:`PLANAR_LOCKED` joints (and their limit
        tendons) are removed, which locks them at 0 exactly (OpenSim's locked coordinates are exact too)
    :param dynamics: ``"mujoco"`` (MuJoCo muscles, contacts and limits) or ``"osim"``: the rigid bodies and the muscle
        paths only; the actuators are force inputs on the muscle paths (``ctrl`` = tendon force, N, negative pulls),
        and contacts, joint limits and the limit springs are off (:mod:`.osim_dynamics` computes them)
    """
    if variant not in MODELS:
        raise ValueError(f"model must be one of {MODELS}, got {variant!r}")
    if dynamics not in DYNAMICS:
        raise ValueError(f"dynamics must be one of {DYNAMICS}, got {dynamics!r}")
    if variant == "3D" and dynamics == "mujoco":
        return mujoco.MjModel.from_xml_string(_model_bytes().decode())
    spec = mujoco.MjSpec.from_string(_model_bytes().decode())
    full = spec.compile()
    keep = np.ones(full.nq, bool)
    locked = PLANAR_LOCKED if variant == "2D" else ()
    keep[[full.joint(name).qposadr[0] for name in locked]] = False
    keys = [(key, np.asarray(key.qpos)[keep]) for key in spec.keys]  # deleting a joint clears the keyframes' qpos
    for name in locked:
        spec.delete(spec.joint(name))
    for tendon in list(spec.tendons):
        if "_limit" in tendon.name and (dynamics == "osim" or tendon.name.split("_limit")[0] in locked):
            spec.delete(tendon)
    for key, qpos in keys:
        key.qpos = qpos
        if dynamics == "osim":
            key.act = []
    if dynamics == "osim":
        for act in spec.actuators:
            act.set_to_motor()
            act.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
            act.gear[0] = 1.0
        spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT | mujoco.mjtDisableBit.mjDSBL_LIMIT
        spec.option.timestep = OSIM_TIMESTEP
    model = spec.compile()
    if dynamics == "osim":
        # knee couplings refitted over the gait's range (tooling/path_corrections); while stepping, the simulator's
        # KneeCoupling replaces them by the original's spline pieces
        with np.load(OSIM_TABLES) as tables:
            for name, coef in zip(tables["knee_coupling_names"].tolist(), tables["knee_polycoef"], strict=True):
                e = model.equality(name).id
                model.eq_data[e, :5] = coef
                # the original's knee translations are kinematic (a CustomJoint), not a soft constraint: the stiffest
                # stable coupling (MuJoCo's smallest time constant, two steps). The MJCF's 5 ms let the loaded knee
                # lag the spline (MuJoCo's constraint has no p''(q) qdot^2 term): stance foot force 4 N low
                model.eq_solref[e] = (2.0 * model.opt.timestep, 1.0)
    return model


def muscle_params(model: mujoco.MjModel) -> dict[str, np.ndarray]:
    """Per-muscle constants in actuator (action) order, each an array of shape (22,).

    - ``fmax``: reference max isometric force (N); ``lopt``: optimal fibre length (m)
    - ``tendon_slack``: reference tendon slack length (m); ``tendon_slack_model``: the effective (rigid) slack
      length the MuJoCo muscle uses, so that normalised fibre length = (L_mtu - tendon_slack_model) / lopt
    - ``cos_pennation``: the force scale: MuJoCo's force parameter is ``fmax * cos_pennation``
    """
    out = {}
    for key in ("fmax", "lopt", "tendon_slack", "tendon_slack_model", "cos_pennation"):
        out[key] = np.array(model.numeric(f"l2m_{key}").data, dtype=float)
    return out


def muscle_fiber_state(
    model: mujoco.MjModel, data: mujoco.MjData, params: dict[str, np.ndarray] | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The original's observed fibre terms (f, l, v) per muscle, as the MuJoCo muscle model defines them.

    f = fibre force / Fmax (active + passive, along the fibre), l = fibre length / lopt, v = fibre velocity / lopt
    in 1/s (not divided by vmax, as in the original). Requires ``mj_forward``/``mj_step`` to have filled ``data``.
    """
    p = muscle_params(model) if params is None else params
    nu = len(ACTUATORS)
    length = (data.actuator_length[:nu] - p["tendon_slack_model"]) / p["lopt"]
    velocity = data.actuator_velocity[:nu] / p["lopt"]
    force = -data.actuator_force[:nu] / (p["fmax"] * p["cos_pennation"])
    return force, length, velocity
