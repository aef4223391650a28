"""bf16 parity (issue 14): bf16 D4TD3's runs against the fp32 seeds of the same configuration, from the finished runs
of ``benchmarks.learning_runs`` (written by ``python -m benchmarks.learning_report``).

- ``mujoco_bf16``: Hopper-v5 at 100k steps, evaluation curves against the mujoco suite's fp32 D4TD3 seeds' min-max
  (``learning_bf16.{md,json,png}``);
- ``l2m2d_bf16``: the planar walker at 30k updates, Experiment 1's smoothed test curves against the first 30k updates
  of the l2m2d suite's fp32 D4TD3 seeds (``learning_l2m2d_bf16.{md,json,png}``).
"""

from __future__ import annotations

import numpy as np

from benchmarks import common
from benchmarks.learning_config import SUITES, run_dir
from benchmarks.learning_tables import (
    CURVE_SMOOTHING,
    eval_curves,
    eval_row,
    load,
    per_machine,
    plot_evals,
    write_table,
)


def chance_inside(n_fp32: int) -> str:
    """The yardstick for "inside the fp32 seeds' min-max": a run drawn from the same distribution as ``n_fp32``
    runs falls between their lowest and highest with probability (n - 1) / (n + 1) (each of the n + 1 ranks is
    equally likely for the new run)."""
    return (
        f"For scale: a run from the same distribution as the {n_fp32} fp32 seeds would fall inside their min-max with "
        f"probability (n - 1) / (n + 1) = {(n_fp32 - 1) / (n_fp32 + 1):.0%}.\n"
    )


def cpu_per_1k_updates(run: dict) -> float | None:
    """A run's CPU seconds per 1000 updates, over the whole run (env steps, tests, Experiment 2); None before the count."""
    return 1000 * run["cpu_s"] / run["n_updates"] if "cpu_s" in run else None


def experiment1_curves(suite: str, runs: list[dict], y: str, last_update: float) -> tuple[np.ndarray, np.ndarray]:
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


def bf16_report(results: list[dict], pending: list[str]) -> dict:
    """bf16 D4TD3's curves against the min-max band of the mujoco suite's fp32 D4TD3 seeds (issue 14's parity)."""
    spec = SUITES["mujoco_bf16"]
    env_id = spec.envs[0]
    fp32 = [r for r in load("mujoco")[0] if r["env_id"] == env_id and r["algo"] == "d4td3"]
    label = spec.algos[0]
    runs = [r for r in results if r["algo"] == label]
    steps, bf16 = eval_curves(runs)
    rows, summary, curves = [], {}, {}
    if fp32:
        curves["d4td3 fp32"] = eval_curves(fp32)
        row, summary["d4td3 fp32"] = eval_row("d4td3 fp32 (mujoco suite)", fp32, curves["d4td3 fp32"][1])
        rows.append(row)
    curves[f"{label}"] = (steps, bf16)
    row, summary[label] = eval_row(label, runs, bf16)
    rows.append(row)
    parity = "no fp32 runs of the mujoco suite finished yet: no band to compare with.\n"
    if fp32:
        fp_steps, fp = curves["d4td3 fp32"]
        low, high = fp.min(axis=0), fp.max(axis=0)
        common = [i for i, t in enumerate(fp_steps) if t in set(steps.tolist())]
        index = [steps.tolist().index(fp_steps[i]) for i in common]
        inside = (bf16[:, index] >= low[common]) & (bf16[:, index] <= high[common])  # (bf16 seeds, evals)
        above, below = float((bf16[:, index] > high[common]).mean()), float((bf16[:, index] < low[common]).mean())
        summary["band"] = {"timesteps": fp_steps.tolist(), "fp32_min": low.tolist(), "fp32_max": high.tolist()}
        summary["inside"] = {"per_seed": inside.mean(axis=1).tolist(), "all": float(inside.mean())}
        summary["inside"].update(above=above, below=below)
        summary["final_inside"] = bool(np.all(inside[:, -1])) if inside.size else False
        per_seed = ", ".join(f"seed {r['seed']}: {f:.0%}" for r, f in zip(runs, inside.mean(axis=1), strict=True))
        parity = (
            f"bf16 evaluations inside the fp32 seeds' min-max band: {inside.mean():.0%} ({per_seed}), {above:.0%} "
            f"above it, {below:.0%} below; final "
            f"evaluations all inside: {'yes' if summary['final_inside'] else 'no'}. fp32 band at the end: "
            f"{low[-1]:.0f} to {high[-1]:.0f}; bf16 finals: {', '.join(f'{v:.0f}' for v in bf16[:, -1])}.\n\n"
        ) + chance_inside(len(fp32))
    plot_evals("learning_bf16", f"{env_id}: D4TD3 bf16 against fp32's seeds", curves, band="d4td3 fp32" if fp32 else None)
    table = (
        f"# bf16 parity: D4TD3 on {env_id}, {spec.n_timesteps // 1000}k steps, net [256, 256]\n\n"
        '`precision="bf16"` against the mujoco suite\'s fp32 D4TD3 (same seeds, yml and evaluations: every '
        f"{spec.eval_freq} steps on {spec.eval_episodes} episodes). Curves: `learning_bf16.png` (fp32: min-max band of "
        "its seeds; bf16: one line per seed).\n\n"
    )
    columns = ("run", "seeds", "final return", "mean over evaluations", "wall-clock min/run", "CPU min/run")
    write_table("learning_bf16", table, columns, rows, parity, summary, results, pending, fp32)
    return summary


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
    groups = (("d4td3 fp32 (l2m2d suite)", fp32, "l2m2d"), (label, results, "l2m2d_bf16"))
    # {(group, y): (updates, (runs, tests))}, each CSV read once for the band and the table
    curves = {
        (name, y): experiment1_curves(suite, runs, y, last_update)
        for name, runs, suite in groups
        if runs
        for y in ("steps", "reward")
    }
    rows, lines = [], []
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    for ax, y in zip(axes, ("steps", "reward"), strict=True):
        grid, bf16 = curves[(label, y)]
        summary[y] = {"updates": grid.tolist(), label: bf16.tolist()}
        for seed, curve in zip((r["seed"] for r in results), bf16, strict=True):
            ax.plot(grid, curve, label=f"{label} seed {seed}")
        if fp32:
            fp_grid, fp = curves[(groups[0][0], y)]
            fp = np.stack([np.interp(grid, fp_grid, curve) for curve in fp])  # on bf16's tests
            low, high = fp.min(axis=0), fp.max(axis=0)
            inside = (bf16 >= low) & (bf16 <= high)  # (bf16 seeds, tests)
            # outside the band: better than every fp32 seed, or worse
            above, below = float((bf16 > high).mean()), float((bf16 < low).mean())
            summary[y].update(fp32=fp.tolist(), inside_per_seed=inside.mean(axis=1).tolist())
            summary[y].update(inside_all=float(inside.mean()), final_inside=inside[:, -1].tolist())
            summary[y].update(above=above, below=below)
            ax.fill_between(grid, low, high, alpha=0.25, label=f"d4td3 fp32 min-max ({len(fp32)} seeds)")
            per_seed = ", ".join(f"seed {r['seed']}: {f:.0%}" for r, f in zip(results, inside.mean(axis=1), strict=True))
            lines.append(
                f"- {y}: {inside.mean():.0%} of bf16's smoothed tests inside the fp32 band ({per_seed}), "
                f"{above:.0%} above it, {below:.0%} below; at "
                f"{grid[-1]:.0f} updates bf16 {', '.join(f'{v:.1f}' for v in bf16[:, -1])} against fp32 "
                f"{low[-1]:.1f} to {high[-1]:.1f} ({int(inside[:, -1].sum())} of {len(results)} inside).\n"
            )
        ax.set(xlabel="gradient updates", ylabel=f"test episode {y}", title=f"{y} (trailing mean of {CURVE_SMOOTHING} tests)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(f"{env_id} (2D, osim): D4TD3 bf16 against the l2m2d suite's fp32 seeds")
    fig.tight_layout()
    common.RESULTS.mkdir(parents=True, exist_ok=True)
    fig.savefig(common.RESULTS / "learning_l2m2d_bf16.png", dpi=110)
    plt.close(fig)
    for name, runs, _ in groups:
        if not runs:
            continue
        final = {y: curves[(name, y)][1][:, -1] for y in ("steps", "reward")}
        cpu = [c for c in map(cpu_per_1k_updates, runs) if c is not None]
        summary[name] = {"seeds": [r["seed"] for r in runs], "cpu_s_per_1k_updates": cpu}
        per_seed = ", ".join(
            f"{r['seed']}: {s:.0f} / {w:.1f}" for r, s, w in zip(runs, final["steps"], final["reward"], strict=True)
        )
        rows.append(
            f"| {name} | {len(runs)} | {final['steps'].mean():.0f} ± {final['steps'].std():.0f} | "
            f"{final['reward'].mean():.1f} ± {final['reward'].std():.1f} | {per_seed} | "
            f"{per_machine(runs, cpu_per_1k_updates, 1)} |"
        )
    bf16_steps = np.array([np.mean(r["final_episodes"]["steps"]) for r in results])
    bf16_rewards = np.array([np.mean(r["final_episodes"]["rewards"]) for r in results])
    summary[label]["experiment2"] = {"steps_run_means": bf16_steps.tolist(), "reward_run_means": bf16_rewards.tolist()}
    parity = "".join(lines) or "No fp32 D4TD3 run of the l2m2d suite has finished: no band to compare with.\n"
    tail = (
        parity
        + ("\n" + chance_inside(len(fp32)) if fp32 else "")
        + (
            f"\nbf16's Experiment 2 at {last_update} updates (50 fixed-seed episodes of at most 2500 steps): mean steps "
            f"{bf16_steps.mean():.1f} (per seed {', '.join(f'{v:.1f}' for v in bf16_steps)}), reward "
            f"{bf16_rewards.mean():.2f}. "
            "fp32's Experiment 2 was made at 100k updates only, so it has no peer here.\n"
        )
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
    write_table("learning_l2m2d_bf16", table, columns, rows, tail, summary, results, pending, fp32)
    return summary
