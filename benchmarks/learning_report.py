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
from benchmarks.learning_config import SUITES, run_dir

#: the footer of a report: the machine that wrote it, beside the runs' own (``_runs_machine``)
REPORT_LABEL = "Report written on"
# the paper's claim (its title and abstract: the combination learns best); its Table 2 figures are not in
# ../shared/reference, so only the ordering is compared
PAPER_ORDER = "d4td3 first, ahead of d4pg and td3 (after about 1e6 updates)"
#: the L2M curves: each run's test episodes (one per 500 updates) as a trailing mean of this many, so that trends show
CURVE_SMOOTHING = 10
# notes kept at the top of a suite's table when it is regenerated (issue 15: the l2m runs predate the new dynamics)
NOTES = {
    "l2m": (
        "> **STALE: made on the pre-closed-loop dynamics.** These runs used `L2MWalkAround-v0`'s MuJoCo "
        "muscles, soft contact and solver limits, under which the original's reflex controller falls after "
        "193 steps and misses the original's joint angles by 8.2 deg RMS over 50 steps (`reflex_walk.md`). "
        "The original's dynamics (`dynamics=\"osim\"`), under which that controller walks the original's 10 s, "
        "are the default now; the learning issue re-runs these results on them.\n\n"
    ),
}
# the bf16 parity runs predate the output layers' matmuls in bfloat16 (issue 14)
BF16_NOTE = (
    "> **STALE for the current bf16 numerics.** These runs computed the float32 output layers in plain float32; "
    '`precision="bf16"` now multiplies them in bfloat16 with float32 sums and outputs '
    "(`sb3_d4td3.common.precision.float32_matmuls`), so their weights are rounded in the product as every other "
    "layer's. The parity runs are to be made again on these numerics.\n\n"
)
NOTES.update(mujoco_bf16=BF16_NOTE, l2m_bf16=BF16_NOTE)


def load(suite: str) -> tuple[list[dict], list[str]]:
    """Finished results of a suite, and the names of the runs that are not finished (with their state)."""
    done, pending = [], []
    spec = SUITES[suite]
    for env_id in spec.envs:
        for algo in spec.algos:
            for seed in spec.seeds:
                folder = run_dir(suite, algo, env_id, seed)
                if (folder / "result.json").is_file():
                    done.append(json.loads((folder / "result.json").read_text()))
                else:
                    state = "failed" if (folder / "error.txt").is_file() else "not finished"
                    pending.append(f"{algo} {env_id} seed {seed} ({state})")
    return done, pending


def _footer(pending: list[str], results: list[dict]) -> str:
    """The runs not finished yet, how the runs shared the machine, and the machine and versions they ran on."""
    text = "\nNot finished yet: " + "; ".join(pending) + ".\n" if pending else ""
    text += "\nTwo runs at a time, one per core, torch 1 thread each; wall-clock includes evaluations.\n"
    return text + _runs_machine(results)


def _runs_machine(results: list[dict]) -> str:
    """The machine, package versions and dates of the runs themselves (from each result's ``machine``), not of the
    report: a report regenerated later on a newer install must not restate its runs' versions."""
    machines = [r["machine"] for r in results if r.get("machine")]
    if not machines:
        return ""

    def values(get) -> str:
        return " / ".join(sorted({str(get(m)) for m in machines}))

    versions = "; ".join(
        f"{name} {values(lambda m, name=name: m.get('versions', {}).get(name, '?'))}"
        for name in ("torch", "stable_baselines3", "mujoco", "sb3-d4td3")
    )
    dates = sorted(m.get("date", "?") for m in machines)
    return (
        f"\nRuns made on: {values(lambda m: m.get('cpu'))}, {values(lambda m: m.get('cores'))} cores; {versions}; "
        f"{dates[0]} to {dates[-1]}.\n"
    )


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
    table += _footer(pending, results)
    write_results("learning_mujoco", {"summary": summary, "pending": pending, "runs": results}, table, label=REPORT_LABEL)
    return summary


def l2m_report(results: list[dict], pending: list[str], suite: str = "l2m") -> dict:
    """Experiment 2's table from each run's final fixed-seed episodes; Experiment 1's curves from the CSVs.

    :param suite: an L2M suite (``l2m``, ``l2m2d``, ``l2m_long``): writes ``learning_<suite>.{md,json,png}``
    """
    from sb3_d4td3.experiments.evaluate import format_table
    from sb3_d4td3.experiments.plot import plot_learning_curves

    spec = SUITES[suite]
    env_id = spec.envs[0]
    env_note = "".join(f", {k}={v!r}" for k, v in spec.env_kwargs.items() if k != "max_episode_steps")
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
    table = NOTES.get(suite, "") + (
        f"# Learning comparison: {env_id}{env_note}, the paper's configuration cut to {first['n_updates']} updates\n\n"
        f"{first['n_timesteps']} environment steps (22 envs, 10 updates per 22 steps, nets [512, 512, 256]); the paper "
        "trained for about 1e6 updates. Experiment 1's curves (a test episode every 500 updates; each run drawn as the "
        f"trailing mean of {CURVE_SMOOTHING} tests): `learning_{suite}.png`.\n\n## Experiment 2\n\n"
        + format_table(per_algo, env_id, len(first["final_episodes"]["rewards"]), first["final_episodes"]["max_steps"], 0)
    )
    table += "\nPer run (seed): its mean over the 50 episodes; across seeds: mean ± std of those run means.\n\n"
    # CPU minutes beside the wall-clock: a run paused (or sharing its core) for a while costs wall time, not CPU
    table += "| algorithm | run means | across seeds | median episode | lowest episode | wall-clock min/run | CPU min/run |\n"
    table += "|---|---|---:|---:|---:|---:|---:|\n"
    for algo, r in per_algo.items():
        means = r["rewards"].mean(axis=1)
        per_seed = ", ".join(f"{seed}: {m:.2f}" for seed, m in zip(r["runs"], means, strict=True))
        cpu = [run["cpu_s"] for run in results if run["algo"] == algo and "cpu_s" in run]
        table += f"| {algo} | {per_seed} | {means.mean():.2f} ± {means.std():.2f} | {np.median(r['rewards']):.2f} "
        cpu_cell = f"{np.mean(cpu) / 60:.0f}" if cpu else "-"
        table += f"| {r['rewards'].min():.2f} | {r['wall_min_per_run']:.0f} | {cpu_cell} |\n"
    order = sorted(per_algo, key=lambda a: -per_algo[a]["rewards"].mean())
    table += f"\nOrdering by mean reward here: {' > '.join(order)}. The paper: {PAPER_ORDER}.\n"
    table += _footer(pending, results)
    with tempfile.TemporaryDirectory() as staged:  # the finished runs only (a run in progress would cut the band)
        for r in results:
            (Path(staged) / r["algo"]).mkdir(exist_ok=True)
            run = run_dir(suite, r["algo"], env_id, r["seed"])
            (Path(staged) / r["algo"] / run.name).symlink_to(run.resolve(), target_is_directory=True)
        png = RESULTS / f"learning_{suite}.png"
        plot_learning_curves(staged, env_id, list(per_algo), png, "updates", "reward", CURVE_SMOOTHING)
    summary = {a: {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in r.items()} for a, r in per_algo.items()}
    write_results(
        f"learning_{suite}", {"experiment2": summary, "pending": pending, "runs": results}, table, label=REPORT_LABEL
    )
    return summary


def _curves(runs: list[dict]) -> tuple[np.ndarray, np.ndarray]:
    """Evaluation steps and the per-seed curves (mean over each evaluation's episodes), shape (seeds, evals)."""
    return np.array(runs[0]["evals"]["timesteps"]), np.array([np.mean(r["evals"]["results"], axis=1) for r in runs])


def _plot(name: str, title: str, curves: dict[str, tuple[np.ndarray, np.ndarray]], band: str | None = None) -> None:
    """Mean ± std of each label's seeds (``band``: that label's min-max instead, each other seed its own line)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5))
    for label, (steps, values) in curves.items():
        if label == band:
            ax.fill_between(steps, values.min(axis=0), values.max(axis=0), alpha=0.25, label=f"{label} min-max")
        elif band is not None:
            for i, curve in enumerate(values):
                ax.plot(steps, curve, label=f"{label} (run {i + 1})")
        else:
            ax.plot(steps, values.mean(axis=0), label=f"{label} ({len(values)} seeds)")
            ax.fill_between(
                steps, values.mean(axis=0) - values.std(axis=0), values.mean(axis=0) + values.std(axis=0), alpha=0.15
            )
    ax.set(title=title, xlabel="environment steps", ylabel="evaluation return (10 episodes)")
    ax.grid(alpha=0.3)
    if ax.lines or ax.collections:
        ax.legend(fontsize=7)
    fig.tight_layout()
    RESULTS.mkdir(parents=True, exist_ok=True)
    fig.savefig(RESULTS / f"{name}.png", dpi=110)
    plt.close(fig)


def _row(label: str, runs: list[dict], values: np.ndarray) -> tuple[str, dict]:
    final, wall = values[:, -1], np.mean([r["wall_s"] for r in runs]) / 60
    spread = f" ± {final.std():.0f}" if len(runs) > 1 else " (1 seed)"
    row = f"| {label} | {len(runs)} | {final.mean():.0f}{spread} | {values.mean():.0f} | {wall:.0f} |"
    summary = {"seeds": [r["seed"] for r in runs], "final_mean": float(final.mean()), "final_std": float(final.std())}
    summary.update(final_per_seed=final.tolist(), mean_over_evals=float(values.mean()), wall_min_per_run=float(wall))
    return row, summary


def ablation_report(results: list[dict], pending: list[str]) -> dict:
    """Final and mean evaluation of each variant; the mujoco suite's full d4td3 and d4pg (if finished) as references."""
    spec = SUITES["ablation"]
    env_id = spec.envs[0]
    references = [r for r in load("mujoco")[0] if r["env_id"] == env_id and r["algo"] in ("d4td3", "d4pg")]
    rows, summary, curves = [], {}, {}
    for label in ("d4td3", *spec.algos, "d4pg"):
        runs = [r for r in (references if label in ("d4td3", "d4pg") else results) if r["algo"] == label]
        if not runs:
            continue
        curves[label] = _curves(runs)
        name = f"{label} (mujoco suite, reference)" if label in ("d4td3", "d4pg") else label
        change = ", ".join(f"{k}={v!r}" for k, v in spec.variants.get(label, ("", {}))[1].items()) or "none"
        row, summary[label] = _row(name, runs, curves[label][1])
        rows.append(row.replace(f"| {name} |", f"| {name} | {change} |", 1))
    _plot("learning_ablation", f"{env_id}: D4TD3 minus one part, D4PG plus one of TD3's", curves)
    table = (
        f"# Ablation: {env_id}, {spec.n_timesteps // 1000}k steps, net [256, 256]\n\n"
        "D4TD3 with one part removed at a time, D4PG with one of TD3's parts added at a time (each algorithm's yml "
        f"otherwise). Deterministic evaluation every {spec.eval_freq} steps on {spec.eval_episodes} episodes; final = "
        "the last evaluation, mean ± std over seeds. Curves: `learning_ablation.png`.\n\n"
        "| variant | change | seeds | final return | mean over evaluations | wall-clock min/run |\n"
        "|---|---|---:|---:|---:|---:|\n" + "\n".join(rows) + "\n"
    )
    table += _footer(pending, results)
    write_results("learning_ablation", {"summary": summary, "pending": pending, "runs": results}, table, label=REPORT_LABEL)
    return summary


def _write_table(
    name: str, heading: str, columns: tuple[str, ...], rows: list[str], tail: str, summary: dict, results: list, pending: list
) -> None:
    """``<name>.{md,json}``: the heading, a table of ``rows`` under ``columns`` (text left, numbers right), ``tail``,
    the machine and the runs not finished."""
    aligns = "|".join("---" if c in ("run", "per seed: reward / steps") else "---:" for c in columns)
    table = heading + f"| {' | '.join(columns)} |\n|{aligns}|\n" + "\n".join(rows) + "\n\n" + tail
    table += _footer(pending, results)
    write_results(name, {"summary": summary, "pending": pending, "runs": results}, table, label=REPORT_LABEL)


def bf16_report(results: list[dict], pending: list[str]) -> dict:
    """bf16 D4TD3's curves against the min-max band of the mujoco suite's fp32 D4TD3 seeds (issue 14's parity)."""
    spec = SUITES["mujoco_bf16"]
    env_id = spec.envs[0]
    fp32 = [r for r in load("mujoco")[0] if r["env_id"] == env_id and r["algo"] == "d4td3"]
    label = spec.algos[0]
    runs = [r for r in results if r["algo"] == label]
    steps, bf16 = _curves(runs)
    rows, summary, curves = [], {}, {}
    if fp32:
        curves["d4td3 fp32"] = _curves(fp32)
        row, summary["d4td3 fp32"] = _row("d4td3 fp32 (mujoco suite)", fp32, curves["d4td3 fp32"][1])
        rows.append(row)
    curves[f"{label}"] = (steps, bf16)
    row, summary[label] = _row(label, runs, bf16)
    rows.append(row)
    parity = "no fp32 runs of the mujoco suite finished yet: no band to compare with.\n"
    if fp32:
        fp_steps, fp = curves["d4td3 fp32"]
        low, high = fp.min(axis=0), fp.max(axis=0)
        common = [i for i, t in enumerate(fp_steps) if t in set(steps.tolist())]
        index = [steps.tolist().index(fp_steps[i]) for i in common]
        inside = (bf16[:, index] >= low[common]) & (bf16[:, index] <= high[common])  # (bf16 seeds, evals)
        summary["band"] = {"timesteps": fp_steps.tolist(), "fp32_min": low.tolist(), "fp32_max": high.tolist()}
        summary["inside"] = {"per_seed": inside.mean(axis=1).tolist(), "all": float(inside.mean())}
        summary["final_inside"] = bool(np.all(inside[:, -1])) if inside.size else False
        per_seed = ", ".join(f"seed {r['seed']}: {f:.0%}" for r, f in zip(runs, inside.mean(axis=1), strict=True))
        parity = (
            f"bf16 evaluations inside the fp32 seeds' min-max band: {inside.mean():.0%} ({per_seed}); final "
            f"evaluations all inside: {'yes' if summary['final_inside'] else 'no'}. fp32 band at the end: "
            f"{low[-1]:.0f} to {high[-1]:.0f}; bf16 finals: {', '.join(f'{v:.0f}' for v in bf16[:, -1])}.\n"
        )
    _plot("learning_bf16", f"{env_id}: D4TD3 bf16 against fp32's seeds", curves, band="d4td3 fp32" if fp32 else None)
    table = NOTES["mujoco_bf16"] + (
        f"# bf16 parity: D4TD3 on {env_id}, {spec.n_timesteps // 1000}k steps, net [256, 256]\n\n"
        '`precision="bf16"` against the mujoco suite\'s fp32 D4TD3 (same seeds, yml and evaluations: every '
        f"{spec.eval_freq} steps on {spec.eval_episodes} episodes). Curves: `learning_bf16.png` (fp32: min-max band of "
        "its seeds; bf16: one line per seed).\n\n"
    )
    columns = ("run", "seeds", "final return", "mean over evaluations", "wall-clock min/run")
    _write_table("learning_bf16", table, columns, rows, parity, summary, results, pending)
    return summary


def l2m_bf16_report(results: list[dict], pending: list[str]) -> dict:
    """bf16 D4TD3 on the scaled L2M run against the l2m suite's fp32 D4TD3 seeds (issue 14's parity): Experiment 2's
    run means against the fp32 seeds' min-max, Experiment 1's curves side by side."""
    from sb3_d4td3.experiments.plot import plot_learning_curves

    spec = SUITES["l2m_bf16"]
    env_id, label = spec.envs[0], spec.algos[0]
    groups = {"d4td3-fp32": ("l2m", [r for r in load("l2m")[0] if r["algo"] == "d4td3"]), label: ("l2m_bf16", results)}
    summary: dict = {}
    rows = []
    for name, (_, runs) in groups.items():
        if not runs:
            continue
        rewards = np.array([np.mean(r["final_episodes"]["rewards"]) for r in runs])
        steps = np.array([np.mean(r["final_episodes"]["steps"]) for r in runs])
        wall = float(np.mean([r["wall_s"] for r in runs]) / 60)
        summary[name] = {"seeds": [r["seed"] for r in runs], "reward_run_means": rewards.tolist()}
        summary[name].update(steps_run_means=steps.tolist(), wall_min_per_run=wall)
        per_seed = ", ".join(f"seed {r['seed']}: {m:.2f} / {n:.0f}" for r, m, n in zip(runs, rewards, steps, strict=True))
        rows.append(
            f"| {name} | {len(runs)} | {rewards.mean():.2f} ± {rewards.std():.2f} | {steps.mean():.1f} ± {steps.std():.1f} "
            f"| {per_seed} | {wall:.0f} |"
        )
    parity = "The fp32 runs of the l2m suite or the bf16 runs are missing: no comparison yet.\n"
    if "d4td3-fp32" in summary and label in summary:
        fp, bf = summary["d4td3-fp32"], summary[label]
        inside = {
            key: [bool(min(fp[key]) <= v <= max(fp[key])) for v in bf[key]] for key in ("reward_run_means", "steps_run_means")
        }
        summary["inside"] = inside
        parity = (
            "bf16 run means inside the fp32 seeds' min-max: reward "
            f"{sum(inside['reward_run_means'])} of {len(bf['seeds'])} (fp32 {min(fp['reward_run_means']):.2f} to "
            f"{max(fp['reward_run_means']):.2f}), steps {sum(inside['steps_run_means'])} of {len(bf['seeds'])} "
            f"(fp32 {min(fp['steps_run_means']):.1f} to {max(fp['steps_run_means']):.1f}).\n"
        )
    with tempfile.TemporaryDirectory() as staged:  # both suites' finished runs under one folder, one label each
        for name, (suite, runs) in groups.items():
            for r in runs:
                (Path(staged) / name).mkdir(exist_ok=True)
                run = run_dir(suite, r["algo"], env_id, r["seed"])
                (Path(staged) / name / run.name).symlink_to(run.resolve(), target_is_directory=True)
        labels = [name for name, (_, runs) in groups.items() if runs]
        plot_learning_curves(staged, env_id, labels, RESULTS / "learning_l2m_bf16.png", "updates", "reward", 1)
    table = NOTES["l2m_bf16"] + (
        f"# bf16 parity: D4TD3 on {env_id}, the l2m suite's scaled run ({results[0]['n_updates']} updates)\n\n"
        '`precision="bf16"` against the l2m suite\'s fp32 D4TD3 (same yml, seeds and budget: 22 envs, nets [512, 512, '
        "256], 10 updates per 22 steps; both on `dynamics='mujoco'`, the l2m suite's). Experiment 2: 50 fixed-seed "
        "episodes of at most 2500 steps per run; Experiment "
        "1's curves: `learning_l2m_bf16.png`.\n\n"
    )
    columns = ("run", "seeds", "reward (mean ± std of run means)", "steps", "per seed: reward / steps", "wall-clock min/run")
    _write_table("learning_l2m_bf16", table, columns, rows, parity, summary, results, pending)
    return summary


REPORTS = {
    "mujoco": mujoco_report,
    "l2m": l2m_report,
    "l2m2d": lambda results, pending: l2m_report(results, pending, "l2m2d"),
    "l2m_long": lambda results, pending: l2m_report(results, pending, "l2m_long"),
    "ablation": ablation_report,
    "mujoco_bf16": bf16_report,
    "l2m_bf16": l2m_bf16_report,
}


def main() -> None:
    """Write every suite's report that has at least one finished run."""
    for suite, report in REPORTS.items():
        results, pending = load(suite)
        if results:
            report(results, pending)
        else:
            print(f"{suite}: no finished run yet")


if __name__ == "__main__":
    main()
