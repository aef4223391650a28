"""Fidelity report of the MuJoCo gait14dof22musc model against the original OpenSim model.

Writes ``benchmarks/results/model_fidelity.{md,json}``: masses, every muscle's moment arms and lengths beside the
original's (default pose and a flexed pose), reset fibre state, contact at reset and the force-penetration curve,
joint-limit torques, muscle curves, and the list of approximations. Run: ``python -m benchmarks.model_fidelity``.
"""

from __future__ import annotations

import mujoco
import numpy as np

from benchmarks.common import time_per_call, write_results
from sb3_d4td3.envs.l2m import model as mjmodel
from sb3_d4td3.envs.l2m.tooling import fidelity, thelen, tuning
from sb3_d4td3.envs.l2m.tooling.build_model import knee_polycoef
from sb3_d4td3.envs.l2m.tooling.osim_geometry import merged_foot

FLEXED = {"hip_flexion_r": 0.6, "knee_angle_r": -1.0, "ankle_angle_r": 0.2, "hip_adduction_r": 0.1}

APPROXIMATIONS = """
## Approximations (`dynamics="mujoco"`; the default, `"osim"`, replaces 1-5, 8 (paths), 9 and 10)

1. **Rigid tendons.** MuJoCo muscles have no tendon elasticity: normalised fibre length is (L_mtu - s_eff) / lopt
   with L0 = lopt. The effective slack length s_eff makes it equal, at the default pose, the Thelen equilibrium fibre
   length at activation 0.05 (elastic tendon and pennation included), i.e. the original's reset state after
   `equilibrateMuscles`. Gastrocnemius and soleus (10% tendon strain) depart most once activation rises.
2. **Pennation** (fixed-width model, up to 25 deg): the force is scaled by cos(pennation) at the reset fibre length;
   the fibre length is taken along the tendon.
3. **Force-length:** MuJoCo's piecewise-quadratic bump (lmin 0, lmax 2.08) fitted to Thelen's Gaussian
   (KshapeActive 0.45) on l in [0.4, 1.6]. **Passive:** MuJoCo's quadratic-then-linear curve (its knee at
   (1 + lmax) / 2 is shared with the active curve), fpmax fitted per passive type on l in [1, 1 + 0.75 e0].
4. **Force-velocity:** MuJoCo's (1 + v / vmax)^2 cannot follow Thelen's hyperbola (Af 0.25) nor its
   activation-scaled vmax 15 (0.25 + 0.75 a) lopt/s. MuJoCo's vmax is fitted to Thelen's curve at activation 0.5
   (6.7 lopt/s, see `tuning.muscle_vmax`); with vmax = 15 the random-action walker jumped and fell 30% early.
   Eccentric: fvmax = Flen = 1.4. Minimum activation 0.01 is not modelled (ctrl 0 decays to 0).
5. **Activation** follows the same law (tau 0.01 (0.5 + 1.5 a) up, 0.04 / (0.5 + 1.5 a) down).
6. **Conditional path points:** those active at the default pose (hamstrings P2 for knee > -32 deg, iliopsoas P3 for
   hip flexion < 45 deg, gastrocnemius P2 for knee > -45 deg) are always on; rect_fem P2 and vasti P3 (knee below
   -84 / -81 deg) are replaced by the knee wrap below.
7. **Moving path points** (rect_fem and vasti insertions, splines of knee angle): a fixed tibia point plus a femur
   cylinder (r = 2 cm, axis = knee axis, anterior side site) they wrap over in flexion; centre, radius and the two
   points fitted to the original's length and knee moment arm on -110..10 deg. Lengths at the default pose are
   5-7% long (their slack lengths absorb it).
8. **Knee translation:** slide joints knee_tx/ty slaved to the knee angle by joint equality constraints with quartic
   polynomials fitted to the splines (error below 0.5 mm); stiff (solref 0.005, impedance 0.9999), transient
   violations stay about a centimetre under bang-bang full activations.
9. **Coordinate limit forces:** stiffness as three deadband tendon springs per coordinate (one of negative
   stiffness) fitting K step(x / 10 deg) x exactly beyond 10 deg (table below); damping as a soft-penalty joint limit
   whose impedance ramps over the 10 deg transition: one-sided (only when moving into the limit) and about 13% low;
   at the ankles (light feet) capped at the stable rate 1 / timestep, 30% of the original (the exact rate diverged).
10. **Contact:** MuJoCo soft constraints used as penalties (impedance d <= 0.01): the solimp profile bends the
    static force into Hunt-Crossley's x^1.5 (table below), damping matches 1.5 c F at the reset pose,
    impratio 6 gives the original's viscous friction 0.8 F / (0.1 m/s) below the cone (elliptic, mu 0.8).
11. **Bodies:** talus, calcaneus and toes merged into one foot (parallel axis theorem), torso welded at lumbar -5 deg,
    hip rotation locked at 0 (omitted). The head has no mass. Only the six foot spheres collide, with the floor.
12. **Integration:** implicitfast, 2.5 ms (4 steps per 0.01 s action); at 5 ms the stiff rigid-tendon muscles and
    the light feet went unstable under random actions.
"""


def _pct(a: float, b: float) -> str:
    return f"{100 * (a / b - 1):+.1f}%" if b else "-"


def mass_table(model: mujoco.MjModel, params: dict) -> tuple[str, dict]:
    rows = ["| body | MuJoCo kg | original kg |", "|---|---|---|"]
    for name in mjmodel.BODIES:
        if name.startswith("foot"):
            ref = merged_foot(params, name[-1])[0]
        else:
            ref = params["bodies"][name]["mass"]
        rows.append(f"| {name} | {model.body(name).mass[0]:.4f} | {ref:.4f} |")
    total = float(model.body_subtreemass[0])
    rows.append(f"| **total** | **{total:.4f}** | **{params['total_mass']:.4f}** ({_pct(total, params['total_mass'])}) |")
    return "\n".join(rows), {"total_mass": total, "reference_total_mass": params["total_mass"]}


def moment_arm_table(model: mujoco.MjModel, params: dict) -> tuple[str, dict]:
    default = fidelity.moment_arms(model, params)
    flexed = fidelity.moment_arms(model, params, FLEXED)
    rows = [
        "| muscle | joint | MuJoCo (mm) | original (mm) | error | flexed: MuJoCo | flexed: original | error |",
        "|---|---|---|---|---|---|---|---|",
    ]
    worst = 0.0
    for muscle, joints in default.items():
        if not muscle.endswith("_r"):
            continue
        for joint, (mj, ref) in joints.items():
            fm, fr = flexed[muscle][joint]
            worst = max(worst, abs(mj / ref - 1))
            rows.append(
                f"| {muscle} | {joint} | {1e3 * mj:.1f} | {1e3 * ref:.1f} | {_pct(mj, ref)} | {1e3 * fm:.1f} | "
                f"{1e3 * fr:.1f} | {_pct(fm, fr) if abs(fr) > 0.005 else '-'} |"
            )
    left = max(abs(mj / ref - 1) for m, j in default.items() if m.endswith("_l") for mj, ref in j.values())
    note = f"\n\nLeft leg: same geometry mirrored (max error {100 * left:.1f}%). Flexed pose: {FLEXED} (rad).\n"
    return "\n".join(rows) + note, {"moment_arm_max_abs_error": max(worst, left)}


def length_table(model: mujoco.MjModel, params: dict) -> tuple[str, dict]:
    lengths = fidelity.mtu_lengths(model, params)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key(mjmodel.INIT_KEYFRAME).id)
    mujoco.mj_forward(model, data)
    f, lnorm, _ = mjmodel.muscle_fiber_state(model, data)
    p = mjmodel.muscle_params(model)
    rows = [
        "| muscle | L_mtu MuJoCo (m) | original (m) | error | slack ref / model (m) | l/lopt at reset | f/Fmax at reset |",
        "|---|---|---|---|---|---|---|",
    ]
    worst = 0.0
    for i, name in enumerate(mjmodel.ACTUATORS):
        mj, ref = lengths[name]
        worst = max(worst, abs(mj / ref - 1))
        if name.endswith("_r"):
            rows.append(
                f"| {name} | {mj:.4f} | {ref:.4f} | {_pct(mj, ref)} | {p['tendon_slack'][i]:.4f} / "
                f"{p['tendon_slack_model'][i]:.4f} | {lnorm[i]:.3f} | {f[i]:.3f} |"
            )
    note = "\n\nl and f at reset: the original's reset observation has the same l (equilibrium) and f within 0.02.\n"
    return "\n".join(rows) + note, {"mtu_length_max_abs_error": worst}


def contact_tables(model: mujoco.MjModel, params: dict) -> tuple[str, dict]:
    reset = fidelity.reset_contact(model)
    bw = mjmodel.BODY_WEIGHT
    rows = ["| foot | vertical force N | / BW | deepest penetration cm | original |", "|---|---|---|---|---|"]
    for side in "rl":
        r = reset[side]
        rows.append(
            f"| {side} | {r['force']:.1f} | {r['force'] / bw:.3f} | {100 * r['penetration']:.2f} "
            "| 504.5 N, 0.684 BW, 2.59 cm |"
        )
    curve = fidelity.static_contact_curve(model, np.array([0.0025, 0.005, 0.01, 0.015, 0.02, 0.025, 0.03, 0.035, 0.04]))
    rows += ["", "Force at rest versus penetration (MuJoCo soft constraint vs Hunt-Crossley):", ""]
    rows += ["| sphere | penetration cm | MuJoCo N | original N | error |", "|---|---|---|---|---|"]
    for kind, radius in (("heel", 0.05), ("toe", 0.025)):
        for x, fm in zip(curve[kind + "_x"], curve[kind], strict=True):
            ref = float(fidelity.hunt_crossley(params, radius, x))
            rows.append(f"| {kind} (R {radius}) | {100 * x:.2f} | {fm:.1f} | {ref:.1f} | {_pct(fm, ref)} |")
    data = {f"reset_force_{s}": reset[s]["force"] for s in "rl"}
    data |= {f"reset_penetration_{s}": reset[s]["penetration"] for s in "rl"}
    return "\n".join(rows), data


def limit_table(model: mujoco.MjModel, params: dict) -> str:
    rows = ["| past the limit (deg) | original N m | MuJoCo N m (static) |", "|---|---|---|"]
    rows += [f"| {x:.0f} | {ref:.1f} | {mj:.1f} |" for x, ref, mj in fidelity.limit_torque_table(params, model)]
    return "\n".join(rows) + "\n\nSame for every limited coordinate (hip flexion/adduction, knee, ankle; both sides).\n"


def curve_table() -> str:
    rows = ["| l/lopt | Thelen active | MuJoCo active | Thelen passive (5, 0.6) | MuJoCo passive |", "|---|---|---|---|---|"]
    from sb3_d4td3.envs.l2m.tooling.muscles_mjcf import muscle_constants

    fp = muscle_constants(fidelity.load_params()["muscles"][0])["fpmax"]
    for lnorm in (0.5, 0.7, 0.9, 1.0, 1.1, 1.2, 1.3, 1.4, 1.5, 1.6):
        rows.append(
            f"| {lnorm:.1f} | {float(thelen.active_fl(lnorm)):.3f} | "
            f"{float(thelen.mj_active_fl(np.array([lnorm]), tuning.MUSCLE_LMIN, tuning.MUSCLE_LMAX)[0]):.3f} | "
            f"{float(thelen.passive_fl(lnorm)):.3f} | {float(thelen.mj_passive_fl(lnorm, tuning.MUSCLE_LMAX, fp)):.3f} |"
        )
    vm = tuning.muscle_vmax()
    rows += ["", f"Force-velocity (shortening, a = 0.5; MuJoCo vmax {vm:.2f} lopt/s):", ""]
    rows += ["| v (lopt/s) | Thelen | MuJoCo |", "|---|---|---|"]
    scaled = 15.0 * (0.25 + 0.75 * 0.5)
    for v in (-4.0, -2.0, -1.0, -0.5, 0.0, 0.5, 1.0):
        th = float(thelen.force_velocity(v / scaled))
        rows.append(f"| {v:.1f} | {th:.3f} | {float(thelen.mj_force_velocity(v / vm, tuning.MUSCLE_FVMAX)):.3f} |")
    return "\n".join(rows)


def knee_fit_error(params: dict) -> float:
    cx, cy, (tx0, ty0) = knee_polycoef(params)
    table = np.asarray(params["validation"]["knee_translation_vs_angle_deg_tx_ty"])
    q = np.deg2rad(table[:, 0])
    ex = np.abs(np.polyval(cx[::-1], q) + tx0 - table[:, 1]).max()
    ey = np.abs(np.polyval(cy[::-1], q) + ty0 - table[:, 2]).max()
    return float(max(ex, ey))


def raw_speed(model: mujoco.MjModel) -> float:
    """Env steps (0.01 s, random excitations) per second of raw mj_step on one core."""
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    rng = np.random.default_rng(0)
    n_sub = round(0.01 / model.opt.timestep)

    def env_step():
        data.ctrl[:] = rng.uniform(0, 1, model.nu)
        for _ in range(n_sub):
            mujoco.mj_step(model, data)
        if data.qpos[1] < 0.6:
            mujoco.mj_resetDataKeyframe(model, data, 0)

    return 1.0 / time_per_call(env_step, repeats=500)


def osim_section(params: dict) -> tuple[str, dict]:
    """``dynamics="osim"``: path-corrected moment arms, the reset fibre state and the Hunt-Crossley reset contact."""
    from pathlib import Path

    from sb3_d4td3.envs.l2m.env import L2MWalkAroundEnv
    from sb3_d4td3.envs.l2m.tooling.osim_geometry import reference_path_length

    env = L2MWalkAroundEnv(dynamics="osim")
    m, d, paths = env.model, env.data, env.sim.paths
    muscles = {x["name"]: x for x in params["muscles"]}

    def lengths(coords: dict) -> tuple[np.ndarray, np.ndarray]:
        fidelity.set_pose(m, d, coords, params)
        mujoco.mj_fwdPosition(m, d)
        mujoco.mj_fwdVelocity(m, d)
        all_coords = {m.joint(j).name: float(d.qpos[m.jnt_qposadr[j]]) for j in range(m.njnt)}
        ref = np.array(
            [
                reference_path_length(params, muscles[m.actuator(i).name], all_coords, fidelity._pose_fn(m, d))
                for i in range(m.nu)
            ]
        )
        paths.paths(d)  # the tables' moments at this pose
        return d.actuator_length.copy(), ref

    rows, worst, h = ["| muscle | joint | pose | osim (mm) | original (mm) |", "|---|---|---|---|---|"], 0.0, 1e-6
    corrected = list(paths.rows)
    for pose_name, pose in (("default", {}), ("flexed", FLEXED)):
        for name, arms in params["validation"]["moment_arms_m"].items():
            i = m.actuator(name).id
            for joint in arms:
                up, ref_up = lengths({**pose, joint: pose.get(joint, 0.0) + h})
                down, ref_down = lengths({**pose, joint: pose.get(joint, 0.0) - h})
                ours, ref = -(up[i] - down[i]) / (2 * h), -(ref_up[i] - ref_down[i]) / (2 * h)
                if i in corrected and not joint.startswith(("hip_adduction", "ankle")):  # applied: MuJoCo's + the table's
                    lengths(pose)
                    ours -= paths.moments[0 if joint.startswith("hip") else 1][corrected.index(i)]
                worst = max(worst, abs(ours - ref))
                if name in ("rect_fem_r", "vasti_r", "hamstrings_r", "gastroc_r", "iliopsoas_r"):
                    rows.append(f"| {name} | {joint} | {pose_name} | {1e3 * ours:.1f} | {1e3 * ref:.1f} |")
    env.reset(seed=0)
    ref = np.load(Path(__file__).resolve().parents[1] / "tests" / "data" / "l2m_reference_rollouts.npz")
    f_err = float(np.abs(env.sim.muscles.observation()[0][:11] - ref["reset_fiber_force_r"]).max())
    l_err = float(np.abs(env.sim.muscles.observation()[1][:11] - ref["reset_fiber_length_r"]).max())
    load = env.sim.contact.foot_force[:, 2] / mjmodel.BODY_WEIGHT
    text = (
        "The default dynamics: the original's force laws computed between MuJoCo steps (`sb3_d4td3/envs/l2m/osim_*.py`, "
        "compiled in `csrc/osim_kernel.c`): compliant-tendon Thelen 2003 muscles with fibre state, Hunt-Crossley "
        "contact, coordinate limit forces, the knee translations on the original's splines; the "
        "paths MuJoCo cannot express are corrected by tables over hip flexion and knee angle "
        "(`assets/osim_path_corrections.npz`). Applied moment arms (MuJoCo's path derivative plus the table's) of "
        f"all muscles within {1e3 * worst:.2f} mm of the original's path at the default and flexed poses (rows: "
        "the corrected muscles). Reset: fibre force within "
        f"{f_err:.1e}, length within {l_err:.1e} (of lopt) of the original; each foot carries "
        f"{load[0]:.3f} / {load[1]:.3f} BW (original 0.684).\n\n" + "\n".join(rows)
    )
    data = {"osim_moment_arm_max_error_m": worst, "osim_reset_force_error": f_err, "osim_reset_length_error": l_err}
    data["osim_reset_load_bw"] = load.tolist()
    return text, data


def main() -> None:
    model, params = mjmodel.load_model(dynamics="mujoco"), fidelity.load_params()
    masses, data = mass_table(model, params)
    arms, d_arms = moment_arm_table(model, params)
    lengths, d_len = length_table(model, params)
    contact, d_contact = contact_tables(model, params)
    knee_err = knee_fit_error(params)
    speed = raw_speed(model)
    osim, d_osim = osim_section(params)
    data |= d_arms | d_len | d_contact | d_osim | {"knee_polynomial_max_error_m": knee_err, "raw_env_steps_per_s": speed}
    data["timestep"] = model.opt.timestep
    table = "\n\n".join(
        [
            "# gait14dof22musc on MuJoCo: fidelity against the OpenSim original",
            f"Model `sb3_d4td3/envs/l2m/assets/gait14dof22musc.xml` (generated by `build_model.py`), timestep "
            f"{model.opt.timestep} s; raw speed {speed:.0f} env steps (0.01 s) per second on one core. "
            f"Knee translation polynomial max error {1e3 * knee_err:.2f} mm.",
            "## Masses",
            masses,
            "## Moment arms (r = -dL/dq), right leg",
            arms,
            "## Muscle-tendon lengths at the default pose, right leg",
            lengths,
            "## Contact at the reset pose (pelvis_ty 0.94, all else 0)",
            contact,
            "## Coordinate limit torque (stiffness part), beyond the upper knee limit",
            limit_table(model, params),
            "## Muscle curves",
            curve_table(),
            APPROXIMATIONS,
            '## `dynamics="osim"`',
            osim,
        ]
    )
    write_results("model_fidelity", data, table)


if __name__ == "__main__":
    main()
