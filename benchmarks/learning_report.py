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
    aligns = "|".join("---" if c == "run" or c.startswith("per seed") else "---:" for c in columns)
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
    table = (
        f"# bf16 parity: D4TD3 on {env_id}, {spec.n_timesteps // 1000}k steps, net [256, 256]\n\n"
        '`precision="bf16"` against the mujoco suite\'s fp32 D4TD3 (same seeds, yml and evaluations: every '
        f"{spec.eval_freq} steps on {spec.eval_episodes} episodes). Curves: `learning_bf16.png` (fp32: min-max band of "
        "its seeds; bf16: one line per seed).\n\n"
    )
    columns = ("run", "seeds", "final return", "mean over evaluations", "wall-clock min/run")
    _write_table("learning_bf16", table, columns, rows, parity, summary, results, pending)
    return summary


def _test_curves(suite: str, runs: list[dict], y: str, last_update: float) -> tuple[np.ndarray, np.ndarray]:
    """Each run's Experiment 1 curve (``y`` against updates, at most ``last_update``) as a trailing mean of
    :data:`CURVE_SMOOTHING` tests, on the first run's updates: the grid and ``(runs, points)``."""
    from sb3_d4td3.experiments.plot import read_curve, trailing_mean

    curves = []
    for r in runs:
        curve = read_curve(run_dir(suite, r["algo"], r["env_id"], r["seed"]) / "test_episodes.csv", "updates", y)
        curve = curve[curve[:, 0] <= last_update]
        curves.append(np.column_stack([curve[:, 0], trailing_mean(curve[:, 1], CURVE_SMOOTHING)]))
    grid = curves[0][:, 0]
    return grid, np.stack([np.interp(grid, c[:, 0], c[:, 1]) for c in curves])


def l2m2d_bf16_report(results: list[dict], pending: list[str]) -> dict:
    """bf16 D4TD3's Experiment 1 curves against the min-max band of the l2m2d suite's fp32 D4TD3 seeds over the
    same updates (issue 14's parity on L2M), each run smoothed as the l2m2d figure draws it; the CPU time per update
    of both; bf16's own Experiment 2."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    spec = SUITES["l2m2d_bf16"]
    env_id, label = spec.envs[0], spec.algos[0]
    fp32 = [r for r in load("l2m2d")[0] if r["algo"] == "d4td3"]
    last_update = max(r["n_updates"] for r in results)
    summary: dict = {"smoothing": CURVE_SMOOTHING, "last_update": last_update}
    rows, parity = [], "No fp32 D4TD3 run of the l2m2d suite has finished: no band to compare with.\n"
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    for ax, y in zip(axes, ("steps", "reward"), strict=True):
        grid, bf16 = _test_curves("l2m2d_bf16", results, y, last_update)
        summary[y] = {"updates": grid.tolist(), label: bf16.tolist()}
        for seed, curve in zip((r["seed"] for r in results), bf16, strict=True):
            ax.plot(grid, curve, label=f"{label} seed {seed}")
        if fp32:
            fp_grid, fp = _test_curves("l2m2d", fp32, y, last_update)
            fp = np.stack([np.interp(grid, fp_grid, curve) for curve in fp])  # on bf16's tests
            low, high = fp.min(axis=0), fp.max(axis=0)
            inside = (bf16 >= low) & (bf16 <= high)  # (bf16 seeds, tests)
            summary[y].update(fp32=fp.tolist(), inside_per_seed=inside.mean(axis=1).tolist())
            summary[y].update(inside_all=float(inside.mean()), final_inside=inside[:, -1].tolist())
            ax.fill_between(grid, low, high, alpha=0.25, label=f"d4td3 fp32 min-max ({len(fp32)} seeds)")
            per_seed = ", ".join(f"seed {r['seed']}: {f:.0%}" for r, f in zip(results, inside.mean(axis=1), strict=True))
            line = (
                f"- {y}: {inside.mean():.0%} of bf16's smoothed tests inside the fp32 band ({per_seed}); at "
                f"{grid[-1]:.0f} updates bf16 {', '.join(f'{v:.1f}' for v in bf16[:, -1])} against fp32 "
                f"{low[-1]:.1f} to {high[-1]:.1f} ({int(inside[:, -1].sum())} of {len(results)} inside).\n"
            )
            parity = line if parity.startswith("No fp32") else parity + line
        ax.set(xlabel="gradient updates", ylabel=f"test episode {y}", title=f"{y} (trailing mean of {CURVE_SMOOTHING} tests)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(f"{env_id} (2D, osim): D4TD3 bf16 against the l2m2d suite's fp32 seeds")
    fig.tight_layout()
    RESULTS.mkdir(parents=True, exist_ok=True)
    fig.savefig(RESULTS / "learning_l2m2d_bf16.png", dpi=110)
    plt.close(fig)
    for name, runs, suite in (("d4td3 fp32 (l2m2d suite)", fp32, "l2m2d"), (label, results, "l2m2d_bf16")):
        if not runs:
            continue
        final = {y: _test_curves(suite, runs, y, last_update)[1][:, -1] for y in ("steps", "reward")}
        cpu = [1000 * r["cpu_s"] / r["n_updates"] for r in runs if "cpu_s" in r]  # whole runs: tests, Experiment 2
        summary[name] = {"seeds": [r["seed"] for r in runs], "cpu_s_per_1k_updates": cpu}
        per_seed = ", ".join(
            f"{r['seed']}: {s:.0f} / {w:.1f}" for r, s, w in zip(runs, final["steps"], final["reward"], strict=True)
        )
        rows.append(
            f"| {name} | {len(runs)} | {final['steps'].mean():.0f} ± {final['steps'].std():.0f} | "
            f"{final['reward'].mean():.1f} ± {final['reward'].std():.1f} | {per_seed} | "
            f"{np.mean(cpu) if cpu else float('nan'):.1f} |"
        )
    bf16_steps = np.array([np.mean(r["final_episodes"]["steps"]) for r in results])
    bf16_rewards = np.array([np.mean(r["final_episodes"]["rewards"]) for r in results])
    summary[label]["experiment2"] = {"steps_run_means": bf16_steps.tolist(), "reward_run_means": bf16_rewards.tolist()}
    tail = parity + (
        f"\nbf16's Experiment 2 at {last_update} updates (50 fixed-seed episodes of at most 2500 steps): mean steps "
        f"{bf16_steps.mean():.1f} (per seed {', '.join(f'{v:.1f}' for v in bf16_steps)}), reward {bf16_rewards.mean():.2f}. "
        "fp32's Experiment 2 was made at 100k updates only, so it has no peer here.\n"
    )
    table = (
        f"# bf16 parity: D4TD3 on {env_id}, the l2m2d suite's configuration cut to {last_update} updates\n\n"
        '`precision="bf16"` (22 envs, nets [512, 512, 256], 10 updates per 22 steps, `model="2D"`, `dynamics="osim"`) '
        "against the first updates of the l2m2d suite's fp32 D4TD3 seeds (same yml, seeds and tests: one test episode "
        f"every 500 updates). Each run is the trailing mean of {CURVE_SMOOTHING} tests, as in `learning_l2m2d.png`; the "
        "values below are that mean at the last bf16 test. Curves: `learning_l2m2d_bf16.png`. CPU time per 1k updates "
        "is each whole run's (its env steps, tests and Experiment 2 included).\n\n"
    )
    columns = ("run", "seeds", "steps, last tests", "reward, last tests", "per seed: steps / reward", "CPU s per 1k updates")
    _write_table("learning_l2m2d_bf16", table, columns, rows, tail, summary, results, pending)
    return summary


REPORTS = {
    "mujoco": mujoco_report,
    "l2m": l2m_report,
    "l2m2d": lambda results, pending: l2m_report(results, pending, "l2m2d"),
    "l2m_long": lambda results, pending: l2m_report(results, pending, "l2m_long"),
    "ablation": ablation_report,
    "mujoco_bf16": bf16_report,
    "l2m2d_bf16": l2m2d_bf16_report,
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
