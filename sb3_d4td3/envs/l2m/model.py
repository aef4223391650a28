"""Runtime access to the MuJoCo gait14dof22musc model: loading, names and per-muscle parameters.

The env imports these; nothing here needs the reference folder. ``data.ctrl[:] = action`` drives the 22 muscles
(actuators are in the competition's action order). Joint ``qpos`` values equal the original's Simbody Q (the knee
slides ``knee_t[xy]_*`` are offsets from the q = 0 knee position, slaved to the knee angle). One 0.01 s env step is
``round(0.01 / model.opt.timestep)`` calls of ``mj_step``; reset with the ``init`` keyframe. The sensors
``ground_force_r`` / ``ground_force_l`` give each foot's net force on the floor (global frame, z < 0 when loaded).
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import mujoco
import numpy as np

XML_PATH = Path(__file__).resolve().parent / "assets" / "gait14dof22musc.xml"

#: Muscles (actuators and their tendons) in the env's action order: right leg, then left leg.
MUSCLES = tuple(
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
#: Competition abbreviations of the 11 muscles of a leg, same order as :data:`MUSCLES`.
MUSCLE_ABBREVIATIONS = ("HAB", "HAD", "HFL", "GLU", "HAM", "RF", "VAS", "BFSH", "GAS", "SOL", "TA")
#: The 14 degrees of freedom carrying the reference's coordinate names and positive directions.
PELVIS_JOINTS = ("pelvis_tx", "pelvis_ty", "pelvis_tz", "pelvis_tilt", "pelvis_list", "pelvis_rotation")
LEG_JOINTS = tuple(f"{j}_{side}" for side in ("r", "l") for j in ("hip_flexion", "hip_adduction", "knee_angle", "ankle_angle"))
JOINTS = PELVIS_JOINTS + LEG_JOINTS
#: Slide joints carrying the knee translation (coupled to the knee angle by equality constraints; not DOFs of their own).
KNEE_SLIDES = ("knee_tx_r", "knee_ty_r", "knee_tx_l", "knee_ty_l")
#: Contact spheres per foot; the ground plane geom is ``floor``.
FOOT_GEOMS = {"r": ("heel_r", "toe1_r", "toe2_r"), "l": ("heel_l", "toe1_l", "toe2_l")}
BODIES = ("pelvis", "torso", "femur_r", "tibia_r", "foot_r", "femur_l", "tibia_l", "foot_l")
INIT_KEYFRAME = "init"
#: Original's total mass (kg), gravity (m/s^2) and body weight (N).
MASS = 75.1646
GRAVITY = 9.80665
BODY_WEIGHT = MASS * GRAVITY


@lru_cache(maxsize=1)
def _model_bytes() -> bytes:
    return XML_PATH.read_bytes()


def load_model() -> mujoco.MjModel:
    """A fresh ``MjModel`` compiled from the packaged XML (compilation takes a few milliseconds)."""
    return mujoco.MjModel.from_xml_string(_model_bytes().decode())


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
    nu = len(MUSCLES)
    length = (data.actuator_length[:nu] - p["tendon_slack_model"]) / p["lopt"]
    velocity = data.actuator_velocity[:nu] / p["lopt"]
    force = -data.actuator_force[:nu] / (p["fmax"] * p["cos_pennation"])
    return force, length, velocity
