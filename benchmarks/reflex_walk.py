"""Closed loop: the original's reflex controller (Song & Geyer) walking the planar model, ours against OpenSim's.

osim-rl's ``OsimReflexCtrl(mode='2D', dt=0.01)`` with the reference's 37 parameters (``set_control_params`` before
every ``update(obs_dict)``) drives ``L2MWalkAround-v0`` with ``model="2D"``, difficulty 0, from the reference's init
pose, for 1000 steps; the recording ``l2m2019_reflex_walk_2d.npz`` is the same loop on the original. Writes
``benchmarks/results/reflex_walk.{md,json,png}``: steps survived, distance, speed, the joint-angle RMS against the
original over the first 50, 100 and 1000 steps (over the steps both survived), and both trajectories.

The controller is the reference's own code, never a copy: install it into the benchmark environment with
``pip install --no-deps osim-rl==3.0.11`` (NumPy only). Run: ``python -m benchmarks.reflex_walk``; it skips with a
message when the controller or ``../shared/reference/`` is missing. Targets (issue 13): 1000 steps without a fall at
1.41 m/s +-10% and a joint RMS over the first 50 steps of at most 2 deg.
"""

from __future__ import annotations

import importlib
import json
import sys
import time
from pathlib import Path

import numpy as np

from benchmarks.common import RESULTS, write_results

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = ROOT / ".." / "shared" / "reference" / "l2m2019_reflex_walk_2d.npz"
CONTROLLER = "osim.control.osim_loco_reflex_song2019"
STEPS = 1000
WINDOWS = (50, 100, 1000)
#: body_obs columns (the observation from index 242 on) of the compared joints: hip, knee, ankle of each leg
JOINTS = {f"{leg}_{j}": 9 + 44 * k + 4 + i for k, leg in enumerate(("r", "l")) for i, j in enumerate(("hip", "knee", "ankle"))}
RATES = {f"{leg}_{j}": 9 + 44 * k + 8 + i for k, leg in enumerate(("r", "l")) for i, j in enumerate(("hip", "knee", "ankle"))}
TARGET_SPEED, TARGET_RMS_DEG = 1.41, 2.0


def load_controller():
    """The reference's ``OsimReflexCtrl`` class, or None when osim-rl is not installed."""
    try:
        return importlib.import_module(CONTROLLER).OsimReflexCtrl
    except ImportError:
        return None


def walk(ctrl_cls, reference: dict, steps: int = STEPS, **env_kwargs) -> dict:
    """Run the controller on our planar walker; body_obs row 0 is the reset observation (as the reference's)."""
    import gymnasium as gym

    import sb3_d4td3  # noqa: F401  (registers the env)
    from sb3_d4td3.envs.l2m import dict_to_obs

    env = gym.make("L2MWalkAround-v0", model="2D", difficulty=0, obs_as_dict=True, max_episode_steps=steps, **env_kwargs)
    ctrl = ctrl_cls(mode="2D", dt=0.01)  # the literal: the controller compares mode with `is`
    obs, info = env.reset(seed=0, options={"init_pose": reference["init_pose"]})
    body, pelvis, actions = [dict_to_obs(obs)[242:]], [], []
    fell, start = False, time.process_time()
    for _ in range(steps):
        ctrl.set_control_params(reference["params"])
        action = np.asarray(ctrl.update(obs), dtype=np.float64)
        obs, _, terminated, truncated, info = env.step(action)
        actions.append(action)
        body.append(dict_to_obs(obs)[242:])
        pelvis.append(info["pelvis_pos"])
        if terminated:
            fell = True
            break
        if truncated:
            break
    cpu = time.process_time() - start
    env.close()
    return {
        "body_obs": np.array(body),
        "pelvis_pos": np.array(pelvis),
        "action": np.array(actions),
        "fell": fell,
        "cpu_s": cpu,
    }


def summarise(run: dict, ref: dict) -> dict:
    """Steps, distance, speed (the reference's definitions) and joint RMS (deg) against the reference."""
    steps = len(run["action"])
    x = run["pelvis_pos"][:, 0]
    out = {
        "steps": steps,
        "fell": bool(run["fell"]),
        "distance_x_m": float(x[-1] - x[0]),
        "mean_speed_mps": float((x[-1] - x[0]) / (0.01 * max(steps - 1, 1))),
        "grf_up_bw_step1": {"r": float(run["body_obs"][1, 11]), "l": float(run["body_obs"][1, 55])},
        "cpu_s": float(run.get("cpu_s", 0.0)),
    }
    for n in WINDOWS:
        m = min(n, steps)
        err = run["body_obs"][1 : m + 1, list(JOINTS.values())] - ref["body_obs"][1 : m + 1, list(JOINTS.values())]
        out[f"joint_rms_deg_{n}"] = float(np.rad2deg(np.sqrt(np.mean(err**2))))
        out[f"joint_rms_deg_{n}_per_joint"] = {
            j: float(np.rad2deg(np.sqrt(np.mean(err[:, k] ** 2)))) for k, j in enumerate(JOINTS)
        }
        out[f"joint_rms_deg_{n}_over_steps"] = m
    return out


def reference_summary(ref: dict) -> dict:
    run = {"body_obs": ref["body_obs"], "pelvis_pos": ref["pelvis_pos"], "action": ref["action"], "fell": False}
    return summarise(run, ref)


def one_step_errors(ref: dict) -> dict:
    """``dynamics="osim"`` started from each of the original's recorded states and stepped once with its excitation:
    the error of the joint rates after that step (rad/s), RMS and mean over the walk. The state: pelvis and joints from
    the observation (knee translations on the original's splines), fibre lengths from the observed ``l``, activations
    integrated from the recorded excitations. Separates the model's error from the controller's amplification."""
    import mujoco

    from sb3_d4td3.envs.l2m.env import L2MWalkAroundEnv

    env = L2MWalkAroundEnv(difficulty=0, model="2D", dynamics="osim")
    env.reset(seed=0, options={"init_pose": ref["init_pose"]})
    m, d, sim = env.model, env.data, env.sim
    body, act, pelvis = ref["body_obs"], ref["action"], ref["pelvis_pos"]
    fibre = [9 + 44 * leg + 11 + 3 * i + 1 for leg in range(2) for i in range(11)]
    q = {n: (m.joint(n).qposadr[0], m.joint(n).dofadr[0]) for n in (m.joint(j).name for j in range(m.njnt))}
    activation, h = np.full(22, 0.05), sim.h / sim.muscle_substeps
    errors = []
    for k in range(len(act) - 1):
        o = body[k]
        values = {
            "pelvis_tx": (pelvis[k - 1, 0] if k else 0.0, o[3]),
            "pelvis_ty": (o[0], o[5]),
            "pelvis_tilt": (-o[1], -o[6]),
        }
        for s, b in (("r", 9), ("l", 53)):
            values |= {f"hip_flexion_{s}": (-o[b + 4], -o[b + 8]), f"knee_angle_{s}": (o[b + 5], o[b + 9])}
            values[f"ankle_angle_{s}"] = (-o[b + 6], -o[b + 10])
        d.qpos[:], d.qvel[:] = 0.0, 0.0
        for name, (pos, vel) in values.items():
            d.qpos[q[name][0]], d.qvel[q[name][1]] = pos, vel
        sim.knee.place(m, d)  # the knee translations on the original's splines
        mujoco.mj_forward(m, d)
        sim.muscles.lce, sim.muscles.a = o[fibre] * sim.muscles.lopt, activation.copy()
        sim.reset_forces()
        if k:
            after = env.step(act[k])[0][242:]
            errors.append(after[list(RATES.values())] - body[k + 1][list(RATES.values())])
        for _ in range(env.n_substeps * sim.muscle_substeps):  # the original's activations, stepped as ours
            mid = activation + 0.5 * h * sim.muscles.activation_rate(act[k], activation)
            activation = np.clip(activation + h * sim.muscles.activation_rate(act[k], mid), 0.01, 1.0)
    err = np.array(errors)
    change = np.diff(body[1 : len(err) + 2][:, list(RATES.values())], axis=0)  # the original's own rate change per step
    return {
        "original_change_rms": dict(zip(RATES, np.sqrt((change**2).mean(axis=0)).tolist(), strict=True)),
        "rms": dict(zip(RATES, np.sqrt((err**2).mean(axis=0)).tolist(), strict=True)),
        "mean": dict(zip(RATES, err.mean(axis=0).tolist(), strict=True)),
        "steps": len(err),
    }


def plot(runs: dict[str, dict], ref: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [("pelvis height (m)", 0), *((f"{j} (rad)", c) for j, c in JOINTS.items())]
    fig, axes = plt.subplots(len(panels) + 1, 1, figsize=(11, 2.0 * (len(panels) + 1)), sharex=True)
    for ax, (label, col) in zip(axes, panels, strict=False):
        ax.plot(0.01 * np.arange(len(ref["body_obs"])), ref["body_obs"][:, col], "k--", lw=1.2, label="original (OpenSim)")
        for name, run in runs.items():
            ax.plot(0.01 * np.arange(len(run["body_obs"])), run["body_obs"][:, col], lw=1.1, label=f"ours ({name})")
        ax.set_ylabel(label, fontsize=8)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    ax = axes[-1]
    ax.plot(0.01 * np.arange(1, len(ref["pelvis_pos"]) + 1), ref["pelvis_pos"][:, 0], "k--", lw=1.2)
    for run in runs.values():
        ax.plot(0.01 * np.arange(1, len(run["pelvis_pos"]) + 1), run["pelvis_pos"][:, 0], lw=1.1)
    ax.set_ylabel("pelvis x (m)", fontsize=8)
    ax.set_xlabel("time (s)")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def _row(name: str, s: dict) -> str:
    return (
        f"| {name} | {s['steps']}{' (fell)' if s['fell'] else ''} | {s['distance_x_m']:.2f} | {s['mean_speed_mps']:.3f} | "
        + " | ".join(f"{s[f'joint_rms_deg_{n}']:.2f} ({s[f'joint_rms_deg_{n}_over_steps']})" for n in WINDOWS)
        + f" | {s['grf_up_bw_step1']['r']:.3f} / {s['grf_up_bw_step1']['l']:.3f} |"
    )


def variants() -> dict[str, dict]:
    """The env configurations measured: each dynamics the env offers."""
    from sb3_d4td3.envs.l2m.env import DYNAMICS

    return {d: {"dynamics": d} for d in DYNAMICS}


def main() -> None:
    ctrl_cls = load_controller()
    if ctrl_cls is None:
        print(f"skipped: the reference controller ({CONTROLLER}) is not installed; pip install --no-deps osim-rl==3.0.11")
        return
    if not REFERENCE.exists():
        print(f"skipped: the reference recording {REFERENCE} is missing")
        return
    z = np.load(REFERENCE)
    ref = {k: z[k] for k in ("params", "init_pose", "action", "body_obs", "pelvis_pos")}
    ref_meta = json.loads(str(z["summary"]))
    runs = {name: walk(ctrl_cls, ref, **kw) for name, kw in variants().items()}
    one_step = one_step_errors(ref)
    summaries = {name: summarise(run, ref) for name, run in runs.items()}
    rows = [
        "| run | steps | distance (m) | speed (m/s) | "
        + " | ".join(f"joint RMS first {n} (deg, steps)" for n in WINDOWS)
        + " | foot load at step 1, r / l (BW) |",
        "|---|---|---|---|" + "---|" * len(WINDOWS) + "---|",
        _row("original (OpenSim 4.6, recorded)", reference_summary(ref)),
        *(_row(f"ours, dynamics={name}", s) for name, s in summaries.items()),
    ]
    per_joint = ["| run | " + " | ".join(JOINTS) + " |", "|---|" + "---|" * len(JOINTS)]
    for name, s in summaries.items():
        per_joint.append(f"| {name} | " + " | ".join(f"{v:.2f}" for v in s["joint_rms_deg_50_per_joint"].values()) + " |")
    table = "\n".join(
        [
            "# Reflex-controller walk, planar model: ours against the original",
            "",
            "osim-rl 3.0.11's `OsimReflexCtrl(mode='2D')` with `reflex_params_2D.txt`, `model=\"2D\"`, difficulty 0, the "
            "reference init pose; 1000 steps of 0.01 s. Joint RMS: hip, knee and ankle of both legs against the "
            "original's trajectory, over the first N steps (or as many as ours survived). Targets: 1000 steps without "
            f"a fall at {TARGET_SPEED} m/s +-10%, RMS over the first 50 steps <= {TARGET_RMS_DEG} deg. "
            "Plot: `reflex_walk.png`.",
            "",
            *rows,
            "",
            "Joint RMS over the first 50 steps, per joint (deg):",
            "",
            *per_joint,
            "",
            f'One step from each of the original\'s {one_step["steps"]} recorded states (`dynamics="osim"`, see '
            "`one_step_errors`): error of the joint rates after the step, rad/s (RMS / mean), beside the original's own "
            "rate change per step (RMS):",
            "",
            "| | " + " | ".join(RATES) + " |",
            "|---|" + "---|" * len(RATES),
            "| error RMS | " + " | ".join(f"{v:.3f}" for v in one_step["rms"].values()) + " |",
            "| error mean | " + " | ".join(f"{v:+.3f}" for v in one_step["mean"].values()) + " |",
            "| original's change RMS | " + " | ".join(f"{v:.3f}" for v in one_step["original_change_rms"].values()) + " |",
        ]
    )
    RESULTS.mkdir(parents=True, exist_ok=True)
    plot(runs, ref, RESULTS / "reflex_walk.png")
    data = {"reference": ref_meta, "reference_summary": reference_summary(ref), "runs": summaries, "one_step": one_step}
    data["traces"] = {
        name: {"body_obs_joints": run["body_obs"][:, list(JOINTS.values())].round(5).tolist()} for name, run in runs.items()
    }
    write_results("reflex_walk", data, table)


if __name__ == "__main__":
    sys.exit(main())
