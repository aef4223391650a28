"""Tables and curves of the learning comparison, from the finished runs of ``benchmarks.learning_runs``.

Run from the repository root: ``python -m benchmarks.learning_report``. It writes ``learning_<suite>.{json,md}``,
``learning_mujoco.png`` (evaluation return vs steps) and, for L2M, Experiment 2's table (50 fixed-seed episodes
per run) and Experiment 1's curves (``learning_l2m.png``) under ``benchmarks/results/``. Unfinished runs are
listed, not used.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import numpy as np

from benchmarks.common import RESULTS, write_results
from benchmarks.learning_config import SEEDS, SUITES, run_dir

# the paper's claim (its title and abstract: the combination learns best); its Table 2 figures are not in
# ../shared/reference, so only the ordering is compared
PAPER_ORDER = "d4td3 first, ahead of d4pg and td3 (after about 1e6 updates)"


def load(suite: str) -> tuple[list[dict], list[str]]:
    """Finished results of a suite, and the names of the runs that are not finished (with their state)."""
    done, pending = [], []
    spec = SUITES[suite]
    for env_id in spec.envs:
        for algo in spec.algos:
            for seed in SEEDS:
                folder = run_dir(suite, algo, env_id, seed)
                if (folder / "result.json").is_file():
                    done.append(json.loads((folder / "result.json").read_text()))
                else:
                    state = "failed" if (folder / "error.txt").is_file() else "not finished"
                    pending.append(f"{algo} {env_id} seed {seed} ({state})")
    return done, pending


def _footer(pending: list[str]) -> str:
    """The runs not finished yet, and how the runs shared the machine."""
    text = "\nNot finished yet: " + "; ".join(pending) + ".\n" if pending else ""
    return text + "\nTwo runs at a time, one per core, torch 1 thread each; wall-clock includes evaluations.\n"


def mujoco_report(results: list[dict], pending: list[str]) -> dict:
    """Final evaluation (mean of 10 episodes at the last step) per run; mean +- std over seeds; the curves."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    spec = SUITES["mujoco"]
    rows, summary = [], {}
    fig, axes = plt.subplots(1, len(spec.envs), figsize=(6 * len(spec.envs), 4), squeeze=False)
    for ax, env_id in zip(axes[0], spec.envs, strict=True):
        for algo in spec.algos:
            runs = [r for r in results if r["env_id"] == env_id and r["algo"] == algo]
            if not runs:
                continue
            steps = np.array(runs[0]["evals"]["timesteps"])
            curves = np.array([np.mean(r["evals"]["results"], axis=1) for r in runs])  # (seeds, evals)
            final = curves[:, -1]
            wall = np.mean([r["wall_s"] for r in runs]) / 60
            summary[f"{env_id}/{algo}"] = {
                "seeds": [r["seed"] for r in runs],
                "final_mean": float(final.mean()),
                "final_std": float(final.std()),
                "final_per_seed": final.tolist(),
                "mean_over_evals": float(curves.mean()),
                "wall_min_per_run": float(wall),
                "timesteps": steps.tolist(),
                "curve_mean": curves.mean(axis=0).tolist(),
                "curve_std": curves.std(axis=0).tolist(),
            }
            spread = f" ± {final.std():.0f}" if len(runs) > 1 else " (1 seed)"
            rows.append(f"| {env_id} | {algo} | {len(runs)} | {final.mean():.0f}{spread} | {curves.mean():.0f} | {wall:.0f} |")
            mean, std = curves.mean(axis=0), curves.std(axis=0)
            ax.plot(steps, mean, label=f"{algo} ({len(runs)} seed{'s' if len(runs) > 1 else ''})")
            ax.fill_between(steps, mean - std, mean + std, alpha=0.2)
        ax.set(title=env_id, xlabel="environment steps", ylabel="evaluation return (10 episodes)")
        ax.grid(alpha=0.3)
        if ax.lines:
            ax.legend()
    fig.tight_layout()
    RESULTS.mkdir(parents=True, exist_ok=True)
    fig.savefig(RESULTS / "learning_mujoco.png", dpi=110)
    plt.close(fig)
    table = (
        f"# Learning comparison: MuJoCo, {spec.n_timesteps // 1000}k steps, net [256, 256]\n\n"
        f"Deterministic evaluation every {spec.eval_freq} steps on {spec.eval_episodes} episodes; final = the last "
        "evaluation, mean ± std over seeds (std across seeds, not episodes). Curves: `learning_mujoco.png`.\n\n"
        "| env | algorithm | seeds | final return | mean over evaluations | wall-clock min/run |\n"
        "|---|---|---:|---:|---:|---:|\n" + "\n".join(rows) + "\n"
    )
    table += _footer(pending)
    write_results("learning_mujoco", {"summary": summary, "pending": pending, "runs": results}, table)
    return summary


def l2m_report(results: list[dict], pending: list[str]) -> dict:
    """Experiment 2's table from each run's final fixed-seed episodes; Experiment 1's curves from the CSVs."""
    from sb3_d4td3.experiments.evaluate import format_table
    from sb3_d4td3.experiments.plot import plot_learning_curves

    spec = SUITES["l2m"]
    env_id = spec.envs[0]
    per_algo = {}
    for algo in spec.algos:
        runs = [r for r in results if r["algo"] == algo]
        if runs:
            per_algo[algo] = {
                "runs": [f"seed {r['seed']}" for r in runs],
                "rewards": np.array([r["final_episodes"]["rewards"] for r in runs]),
                "steps": np.array([r["final_episodes"]["steps"] for r in runs]),
                "wall_min_per_run": float(np.mean([r["wall_s"] for r in runs]) / 60),
            }
    first = results[0]
    table = (
        f"# Learning comparison: {env_id}, the paper's configuration cut to {first['n_updates']} updates\n\n"
        f"{first['n_timesteps']} environment steps (22 envs, 10 updates per 22 steps, nets [512, 512, 256]); the paper "
        "trained for about 1e6 updates. Experiment 1's curves (a test episode every 500 updates): "
        "`learning_l2m.png`.\n\n## Experiment 2\n\n"
        + format_table(per_algo, env_id, len(first["final_episodes"]["rewards"]), first["final_episodes"]["max_steps"], 0)
    )
    table += "\nPer run (seed): its mean over the 50 episodes; across seeds: mean ± std of those run means.\n\n"
    table += "| algorithm | run means | across seeds | median episode | lowest episode | wall-clock min/run |\n"
    table += "|---|---|---:|---:|---:|---:|\n"
    for algo, r in per_algo.items():
        means = r["rewards"].mean(axis=1)
        per_seed = ", ".join(f"{seed}: {m:.2f}" for seed, m in zip(r["runs"], means, strict=True))
        table += f"| {algo} | {per_seed} | {means.mean():.2f} ± {means.std():.2f} | {np.median(r['rewards']):.2f} "
        table += f"| {r['rewards'].min():.2f} | {r['wall_min_per_run']:.0f} |\n"
    order = sorted(per_algo, key=lambda a: -per_algo[a]["rewards"].mean())
    table += f"\nOrdering by mean reward here: {' > '.join(order)}. The paper: {PAPER_ORDER}.\n"
    table += _footer(pending)
    with tempfile.TemporaryDirectory() as staged:  # the finished runs only (a run in progress would cut the band)
        for r in results:
            (Path(staged) / r["algo"]).mkdir(exist_ok=True)
            run = run_dir("l2m", r["algo"], env_id, r["seed"])
            (Path(staged) / r["algo"] / run.name).symlink_to(run.resolve(), target_is_directory=True)
        plot_learning_curves(staged, env_id, list(per_algo), RESULTS / "learning_l2m.png", "updates", "reward", 1)
    summary = {a: {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in r.items()} for a, r in per_algo.items()}
    write_results("learning_l2m", {"experiment2": summary, "pending": pending, "runs": results}, table)
    return summary


def main() -> None:
    """Write every suite's report that has at least one finished run."""
    for suite, report in (("mujoco", mujoco_report), ("l2m", l2m_report)):
        results, pending = load(suite)
        if results:
            report(results, pending)
        else:
            print(f"{suite}: no finished run yet")


if __name__ == "__main__":
    main()
