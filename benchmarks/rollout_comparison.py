"""Replay the original's reference rollouts on the MuJoCo model and compare them step by step.

The actions of both reference rollouts (constant 0.05 excitation, uniform random) are replayed from the reset
keyframe, each held 0.01 s: in raw MuJoCo (the default ``dynamics="mujoco"``) and through the env with
``dynamics="osim"`` (the original's muscles, contact and limits). Writes
``benchmarks/results/rollout_comparison.{md,json,png}``: pelvis height, joint angles and foot vertical forces over
time, ours against the original.
Run: ``python -m benchmarks.rollout_comparison`` (needs ``../shared/reference/`` for the joint and force traces;
without it only the pelvis height, from ``tests/data``, is compared).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from benchmarks.common import RESULTS, write_results
from sb3_d4td3.envs.l2m import model as mjmodel
from sb3_d4td3.envs.l2m.tooling import fidelity

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = ROOT / ".." / "shared" / "reference" / "l2m2019_reference_rollouts.npz"
SUBSET = ROOT / "tests" / "data" / "l2m_reference_rollouts.npz"
ROLLOUTS = ("const005", "rand_rs0")
TRACES = ("pelvis_ty", "pelvis_tilt", "pelvis_tx", "hip_flexion_r", "knee_angle_r", "ankle_angle_r", "foot_r_fy")


def load_reference(name: str) -> dict[str, np.ndarray]:
    """Original traces of one rollout (row 0 = reset); foot force row 0 is NaN (recorded after each step)."""
    if REFERENCE.exists():
        z = np.load(REFERENCE)
        q = z[f"{name}_Q"]
        out = {joint: q[:, col] for joint, col in fidelity.Q_INDEX.items()}
        for side in "rl":
            out[f"foot_{side}_fy"] = np.r_[np.nan, z[f"{name}_foot_{side}_ground_FT"][:, 1]]
        out["action"] = z[f"{name}_action_env_order"]
        out["steps"] = len(z[f"{name}_done"])
        return out
    z = np.load(SUBSET)
    return {"pelvis_ty": z[f"{name}_pelvis_ty"], "action": z[f"{name}_action"], "steps": int(z[f"{name}_steps"])}


def replay_osim(actions: np.ndarray, n_steps: int) -> dict[str, np.ndarray]:
    """:func:`fidelity.replay`'s traces from the env with ``dynamics="osim"`` (stepping on past a fall)."""
    from sb3_d4td3.envs.l2m.env import L2MWalkAroundEnv

    env = L2MWalkAroundEnv(difficulty=3, dynamics="osim")
    env.reset(seed=1)
    m, d = env.model, env.data
    adr = {name: m.joint(name).qposadr[0] for name in fidelity.Q_INDEX}
    rows, forces, fell = [], [], 0
    for k in range(n_steps + 1):
        rows.append([d.qpos[a] for a in adr.values()])
        forces.append(-env.sim.contact.foot_force[:, 2])  # the feet's force on the ground, negative = down
        if k == n_steps:
            break
        env.step(actions[min(k, len(actions) - 1)])
        if not fell and d.qpos[adr["pelvis_ty"]] < 0.6:
            fell = k + 1
    q = np.asarray(rows)
    out = {name: q[:, j] for j, name in enumerate(fidelity.Q_INDEX)}
    out["foot_r_fy"], out["foot_l_fy"] = np.asarray(forces).T
    out["fall_step"] = np.array(fell)
    return out


def compare(model, name: str, dynamics: str = "mujoco") -> tuple[dict, dict, dict]:
    ref = load_reference(name)
    steps = ref["steps"]
    if dynamics == "osim":
        mj = replay_osim(ref["action"], steps + 40)
    else:
        mj = fidelity.replay(model, ref["action"], n_steps=steps + 40)  # a little past the original's end
    n = min(steps + 1, len(ref["pelvis_ty"]))
    summary = {
        "dynamics": dynamics,
        "original_steps": steps,
        "mujoco_fall_step": int(mj["fall_step"]),
        "fall_step_ratio": float(mj["fall_step"] / steps) if mj["fall_step"] else None,
        "pelvis_ty_max_dev_30_steps_m": float(np.abs(mj["pelvis_ty"][:31] - ref["pelvis_ty"][:31]).max()),
    }
    for key in TRACES:
        if key in ref:
            err = mj[key][:n] - ref[key][:n]
            summary[f"{key}_rms_dev"] = float(np.sqrt(np.nanmean(err**2)))
    return summary, mj, ref


DYNAMICS = ("mujoco", "osim")


def plot(results: dict, path: Path) -> None:
    """One column per rollout: the original and each dynamics' replay."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    first = {name: next(iter(by_dyn.values())) for name, by_dyn in results.items()}
    traces = [t for t in TRACES if any(t in r[2] for r in first.values())]
    fig, axes = plt.subplots(len(traces), len(results), figsize=(6 * len(results), 2.1 * len(traces)), squeeze=False)
    for c, (name, by_dyn) in enumerate(results.items()):
        ref = first[name][2]
        for r, key in enumerate(traces):
            ax = axes[r, c]
            if key in ref:
                ax.plot(0.01 * np.arange(len(ref[key])), ref[key], "k--", label="original (OpenSim)", lw=1.4)
            for dyn, (_, mj, _) in by_dyn.items():
                ax.plot(0.01 * np.arange(len(mj[key])), mj[key], label=f"ours, dynamics={dyn}", lw=1.2)
            if key == "pelvis_ty":
                ax.axhline(0.6, color="gray", lw=0.8, ls=":")
            ax.set_ylabel(key + (" (N)" if key.endswith("fy") else " (m)" if key in ("pelvis_ty", "pelvis_tx") else " (rad)"))
            ax.grid(alpha=0.3)
            if r == 0:
                ax.set_title(name)
                ax.legend(fontsize=8)
        axes[-1, c].set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main() -> None:
    model = mjmodel.load_model(dynamics="mujoco")
    results = {name: {dyn: compare(model, name, dyn) for dyn in DYNAMICS} for name in ROLLOUTS}
    rows = [
        "| rollout | dynamics | original steps | our fall step | ratio | pelvis height max dev, 30 steps (cm) | RMS dev: "
        + ", ".join(TRACES)
        + " |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, by_dyn in results.items():
        for dyn, (s, _, _) in by_dyn.items():
            rms = ", ".join(f"{s[f'{k}_rms_dev']:.3g}" for k in TRACES if f"{k}_rms_dev" in s)
            ratio = f"{s['fall_step_ratio']:.2f}" if s["fall_step_ratio"] else "-"
            rows.append(
                f"| {name} | {dyn} | {s['original_steps']} | {s['mujoco_fall_step']} | {ratio} | "
                f"{100 * s['pelvis_ty_max_dev_30_steps_m']:.2f} | {rms} |"
            )
    table = "\n".join(
        [
            "# Reference rollouts replayed on MuJoCo",
            "",
            "Actions of the original's rollouts (difficulty 3, reset(seed=1)) replayed from the `init` keyframe, "
            f'0.01 s holds: `dynamics="mujoco"` in raw MuJoCo (timestep {model.opt.timestep} s), '
            f'`dynamics="osim"` through the env (timestep {mjmodel.OSIM_TIMESTEP} s). RMS deviations over the '
            "original's length (m, rad, N). Plot: `rollout_comparison.png`.",
            "",
            *rows,
        ]
    )
    RESULTS.mkdir(parents=True, exist_ok=True)
    plot(results, RESULTS / "rollout_comparison.png")
    data = {f"{name}/{dyn}": s for name, by_dyn in results.items() for dyn, (s, _, _) in by_dyn.items()}
    data["traces"] = {
        f"{name}/{dyn}": {k: np.asarray(mj[k]).round(5).tolist() for k in TRACES if k in mj}
        for name, by_dyn in results.items()
        for dyn, (_, mj, _) in by_dyn.items()
    }
    write_results("rollout_comparison", data, table)


if __name__ == "__main__":
    main()
