"""Tables and curves of the learning comparison, from the finished runs of ``benchmarks.learning_runs``.

Run from the repository root: ``python -m benchmarks.learning_report``. It writes ``learning_<suite>.{json,md}``,
``learning_mujoco.png`` (evaluation return vs steps) and, for L2M, Experiment 2's table (50 fixed-seed episodes
per run) and Experiment 1's curves (``learning_l2m.png``) under ``benchmarks/results/``. Unfinished runs are
listed, not used.
"""

from __future__ import annotations

import csv
import tempfile
from pathlib import Path

import numpy as np

from benchmarks import common
from benchmarks.learning_config import SUITES, run_dir
from benchmarks.learning_parity import bf16_report, l2m2d_bf16_report
from benchmarks.learning_tables import (
    CURVE_SMOOTHING,
    REPORT_LABEL,
    cpu_minutes,
    describe_groups,
    eval_curves,
    eval_row,
    footer,
    load,
    per_machine,
    plot_evals,
    runs_by,
    wall_minutes,
    write_report,
)

# the paper's claim (its title and abstract: the combination learns best); its Table 2 figures are not in
# ../shared/reference, so the ordering is compared here and the figures only as issue 15 quotes them (TARGETS)
PAPER_ORDER = "d4td3 first, ahead of d4pg and td3 (after about 1e6 updates)"
# issue 15's targets for D4TD3's Experiment 2 mean steps (over its seeds): (steps, what the target says, whether it
# must be beaten (>) or reached (>=)); the paper's figures as the issue quotes them (after about 1e6 updates: D4TD3
# 2070 steps and 354.9 reward, D4PG 1448, TD3 259)
TARGETS = {
    "l2m2d": (500.0, "D4TD3 walking at least 500 steps on average", False),
    "l2m_long": (259.0, "beat the paper's TD3, 259 steps (moonshot: the paper's D4TD3, 2070 steps)", True),
    # issue 36: at 1M updates
    "l2m3d": (1448.0, "at 1M updates, reach the paper's D4PG, 1448 steps (moonshot: its D4TD3, 2070 steps)", False),
}
#: Experiment 1's test episodes in a run folder (``TestEpisodeCallback``'s CSV)
TESTS = "test_episodes.csv"
# notes kept at the top of a suite's table when it is regenerated (issue 15: the l2m runs predate the new dynamics)
NOTES = {
    "l2m": (
        "> **STALE: made on the pre-closed-loop dynamics.** These runs used `L2MWalkAround-v0`'s MuJoCo "
        "muscles, soft contact and solver limits, under which the original's reflex controller falls after "
        "193 steps and misses the original's joint angles by 8.2 deg RMS over 50 steps (`reflex_walk.md`). "
        "The original's dynamics (`dynamics=\"osim\"`), under which that controller walks the original's 10 s, "
        "are the default now; the learning issue re-runs these results on them.\n\n"
    ),
    "l2m_long": (
        "> **Replaces** the first 300k run (bf16 on an Intel Xeon with AMX, 299,990 updates, 2.7 CPU-hours: "
        "Experiment 2's mean 355.8 steps and 29.72 reward), whose checkpoint was lost with its machine; the run "
        "below was made again from the start, same seed and configuration, in fp32 on an AMD EPYC (no native "
        "bf16). With one run each, precision and machine cannot be told apart from the run-to-run spread "
        "(the planar walker's D4TD3 seeds: 500.0 to 1076.8 steps).\n\n"
        "> **Ended at 500k updates:** its checkpoint and model were lost with their machine after this result (the tree "
        "kept no model then). D4TD3 on the 3D walker goes on in the `l2m3d` suite (`learning_l2m3d.md`), made again "
        "from the start beside D4PG and TD3, with its latest model kept in the tree.\n\n"
    ),
}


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
            steps, curves = eval_curves(runs)  # curves: (seeds, evals)
            row, summary[f"{env_id}/{algo}"] = eval_row(f"{env_id} | {algo}", runs, curves)
            rows.append(row)
            mean, std = curves.mean(axis=0), curves.std(axis=0)
            summary[f"{env_id}/{algo}"].update(timesteps=steps.tolist(), curve_mean=mean.tolist(), curve_std=std.tolist())
            ax.plot(steps, mean, label=f"{algo} ({len(runs)} seed{'s' if len(runs) > 1 else ''})")
            ax.fill_between(steps, mean - std, mean + std, alpha=0.2)
        ax.set(title=env_id, xlabel="environment steps", ylabel="evaluation return (10 episodes)")
        ax.grid(alpha=0.3)
        if ax.lines:
            ax.legend()
    fig.tight_layout()
    common.RESULTS.mkdir(parents=True, exist_ok=True)
    fig.savefig(common.RESULTS / "learning_mujoco.png", dpi=110)
    plt.close(fig)
    table = (
        f"# Learning comparison: MuJoCo, {spec.n_timesteps // 1000}k steps, net [256, 256]\n\n"
        f"Deterministic evaluation every {spec.eval_freq} steps on {spec.eval_episodes} episodes; final = the last "
        "evaluation, mean ± std over seeds (std across seeds, not episodes). Curves: `learning_mujoco.png`.\n\n"
        "| env | algorithm | seeds | final return | mean over evaluations | wall-clock min/run | CPU min/run |\n"
        "|---|---|---:|---:|---:|---:|---:|\n" + "\n".join(rows) + "\n"
    )
    write_report("learning_mujoco", table, summary, results, pending)
    return summary


def milestones_table(results: list[dict]) -> str:
    """Experiment 2 at each budget a kept run was trained to (its ``milestones``, then the result itself), and what
    each cost; empty when no run went on past a budget."""
    runs = [r for r in results if r.get("milestones")]
    if not runs:
        return ""
    table = "\n## Experiment 2 at each budget\n\nThe same run, trained on from its kept checkpoint (model and replay "
    table += "buffer); CPU-hours and wall-clock hours are cumulative.\n\n"
    table += "| run | updates | precision | steps mean | steps std | reward mean | CPU h | wall-clock h | made on |\n"
    table += "|---|---:|---|---:|---:|---:|---:|---:|---|\n"
    for r in runs:
        for m in [*r["milestones"], r]:
            steps, rewards = np.array(m["final_episodes"]["steps"]), np.array(m["final_episodes"]["rewards"])
            table += f"| {r['algo']} seed {r['seed']} | {m['n_updates']} | {m['precision']} | {steps.mean():.1f} "
            table += f"| {steps.std():.1f} | {rewards.mean():.2f} | {m['cpu_s'] / 3600:.1f} | {m['wall_s'] / 3600:.1f} "
            table += f"| {m['machine']['cpu']}, {m['machine']['date'][:10]} |\n"
    return table


def behaviour_section(results: list[dict]) -> str:
    """What each run's agent does in Experiment 2 (the reward by term, footsteps, distance, speed, targets), from the
    episodes' records; runs made before records were kept say so."""
    from sb3_d4td3.experiments.evaluate import format_behaviour_table

    recorded = {
        f"{r['algo']} seed {r['seed']}": r["final_episodes"]["records"] for r in results if "records" in r["final_episodes"]
    }
    missing = [f"{r['algo']} seed {r['seed']}" for r in results if "records" not in r["final_episodes"]]
    text = "\n## What the agents do (Experiment 2)\n\n"
    if recorded:
        text += format_behaviour_table(recorded)
        text += "\nThe round-2 reward pays 0.1 per step alive; the rest is footsteps and the 500 bonus per target reached.\n"
    if missing:
        text += (
            f"{chr(10) if recorded else ''}Not recorded for {', '.join(missing)}: made before Experiment 2 kept its "
            "episodes' records (where a run's agent is shipped, `agents/<algo>/<env>_<id>/experiment2.json` has them).\n"
        )
    return text


def at_budget(result: dict, budget: int) -> dict | None:
    """A run's result at ``budget`` steps: itself, or the milestone it kept there (with the run's identity), or None
    (not there yet)."""
    if result["n_timesteps"] == budget:
        return result
    kept = [m for m in result.get("milestones", []) if m["n_timesteps"] == budget]
    if not kept:
        return None
    return {**result, **kept[0], "timesteps": budget, "milestones": []}


def l2m_report(results: list[dict], pending: list[str], suite: str = "l2m") -> dict:
    """Experiment 2's table from each run's final fixed-seed episodes; Experiment 1's curves from the CSVs. In a suite
    whose algorithms go on to larger ``budgets``, the comparison is at the suite's ``n_timesteps`` (each run's result
    or milestone there); the budgets table has every one.

    :param suite: an L2M suite (``l2m``, ``l2m2d``, ``l2m_long``, ...): writes ``learning_<suite>.{md,json,png}``
    """
    from sb3_d4td3.experiments.evaluate import format_table
    from sb3_d4td3.experiments.plot import plot_learning_curves

    spec = SUITES[suite]
    env_id = spec.envs[0]
    all_results = results
    if spec.budgets:
        results = [r for r in (at_budget(r, spec.n_timesteps) for r in results) if r is not None]
        if not results:
            print(f"{suite}: no run at the comparison's budget yet")
            return {}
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
    # 10 updates per 22-step rollout after learning starts
    updates = (first["n_timesteps"] - int(first["hyperparams"]["learning_starts"])) * 10 // 22
    # runs resumed before checkpoints moved after their rollout's updates lost one training call per resume
    short = [f"{r['algo']} seed {r['seed']} {r['n_updates']}" for r in results if r["n_updates"] < updates]
    short_note = (
        f" Fewer updates: {', '.join(short)} (each resume past learning starts lost one training call of 10 updates, "
        "before checkpoints were moved after their rollout's updates)."
        + (
            " `learning_runs` makes them again (the suite's `min_updates`), each replacing its run when done."
            if spec.min_updates
            else ""
        )
        if short
        else ""
    )
    table = NOTES.get(suite, "") + (
        f"# Learning comparison: {env_id}{env_note}, the paper's configuration cut to {updates} updates\n\n"
        f"{first['n_timesteps']} environment steps (22 envs, 10 updates per 22 steps, nets [512, 512, 256], "
        f"{precisions(results)}); the paper "
        f"trained for about 1e6 updates.{short_note} Experiment 1's curves (a test episode every 500 updates; each run "
        f"drawn as the trailing mean of {CURVE_SMOOTHING} tests): `learning_{suite}.png`.\n\n## Experiment 2\n\n"
        + format_table(per_algo, env_id, len(first["final_episodes"]["rewards"]), first["final_episodes"]["max_steps"], 0)
    )
    table += "\nPer run (seed): its mean over the 50 episodes; across seeds: mean ± std of those run means.\n\n"
    # CPU minutes beside the wall-clock: a run paused (or sharing its core) for a while costs wall time, not CPU
    table += "| algorithm | run means | across seeds | median episode | lowest episode | wall-clock min/run | CPU min/run |\n"
    table += "|---|---|---:|---:|---:|---:|---:|\n"
    for algo, r in per_algo.items():
        means = r["rewards"].mean(axis=1)
        per_seed = ", ".join(f"{seed}: {m:.2f}" for seed, m in zip(r["runs"], means, strict=True))
        table += f"| {algo} | {per_seed} | {means.mean():.2f} ± {means.std():.2f} | {np.median(r['rewards']):.2f} "
        algo_runs = [run for run in results if run["algo"] == algo]
        _, cpu_cell = cpu_minutes(algo_runs)
        table += f"| {r['rewards'].min():.2f} | {per_machine(algo_runs, wall_minutes)} | {cpu_cell} |\n"
    order = sorted(per_algo, key=lambda a: -per_algo[a]["rewards"].mean())
    table += f"\nOrdering by mean reward here: {' > '.join(order)}. The paper: {PAPER_ORDER}.\n"
    latest = [r for r in all_results if r["algo"] == "d4td3"]  # the target is on D4TD3's latest result
    if suite in TARGETS and latest:
        goal, text, strictly = TARGETS[suite]
        steps = float(np.mean([r["final_episodes"]["steps"] for r in latest]))
        met = steps > goal if strictly else steps >= goal
        updates = ", ".join(sorted({str(r["n_updates"]) for r in latest}))
        table += f"\nTarget: {text}. D4TD3 at {updates} updates: {steps:.1f} mean steps over {len(latest)} seed(s): "
        table += f"{'met' if met else 'not met'}.\n"
    table += behaviour_section(results) + milestones_table(all_results) + footer(pending, all_results)
    with tempfile.TemporaryDirectory() as staged:  # the finished runs only (a run in progress would cut the band)
        for r in results:
            run = run_dir(suite, r["algo"], env_id, r["seed"])
            # a run going on past its result (a raised budget) has test episodes after it: the result's only
            tests = Path(staged) / r["algo"] / run.name / TESTS
            tests.parent.mkdir(parents=True)
            with open(run / TESTS, newline="") as source, open(tests, "w", newline="") as target:
                header, *rows = list(csv.reader(source))
                end = r.get("timesteps", float("inf"))  # results from before it was recorded: every row
                csv.writer(target).writerows([header, *(row for row in rows if int(row[3]) <= end)])
        png = common.RESULTS / f"learning_{suite}.png"
        plot_learning_curves(staged, env_id, list(per_algo), png, "updates", "reward", CURVE_SMOOTHING)
    summary = {a: {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in r.items()} for a, r in per_algo.items()}
    common.write_results(
        f"learning_{suite}", {"experiment2": summary, "pending": pending, "runs": results}, table, label=REPORT_LABEL
    )
    return summary


def run_precision(result: dict) -> str:
    """The precision a run's updates ran in: recorded since ``"auto"``, else its ``precision`` keyword (fp32 without)."""
    return result.get("precision") or result.get("hyperparams", {}).get("precision", "'fp32'").strip("'\"")


def precisions(results: list[dict]) -> str:
    """``"fp32"``, or each precision with its runs where they differ."""
    by_precision = runs_by(results, run_precision)
    return next(iter(by_precision)) if len(by_precision) == 1 else describe_groups(by_precision)


#: a Hopper evaluation at or above this return is a hopping gait, past the ~300 plateau of standing and lunging
ESCAPE_RETURN = 1000


def ablation_report(results: list[dict], pending: list[str]) -> dict:
    """Final and mean evaluation of each variant, and how many seeds ever evaluated at :data:`ESCAPE_RETURN`; the
    mujoco suite's full d4td3, d4pg and SB3's td3 (if finished) as references."""
    spec = SUITES["ablation"]
    env_id = spec.envs[0]
    references = {"td3", "d4td3", "d4pg"}
    reference_runs = [r for r in load("mujoco")[0] if r["env_id"] == env_id and r["algo"] in references]
    rows, summary, curves = [], {}, {}
    for label in ("td3", "d4td3", *spec.algos, "d4pg"):
        runs = [r for r in (reference_runs if label in references else results) if r["algo"] == label]
        if not runs:
            continue
        curves[label] = eval_curves(runs)
        name = f"{label} (mujoco suite, reference)" if label in references else label
        change = ", ".join(f"{k}={v!r}" for k, v in spec.variants.get(label, ("", {}))[1].items()) or "none"
        row, summary[label] = eval_row(name, runs, curves[label][1])
        escaped = int((curves[label][1].max(axis=1) >= ESCAPE_RETURN).sum())
        summary[label]["seeds_escaped"] = escaped
        rows.append(row.replace(f"| {name} |", f"| {name} | {change} |", 1) + f" {escaped} of {len(runs)} |")
    panels = {
        "D4TD3 minus one part": [label for label in curves if label in ("td3", "d4td3") or label.startswith("d4td3-")],
        "D4PG plus one of TD3's parts": [label for label in curves if label == "d4pg" or label.startswith("d4pg-")],
    }
    plot_evals("learning_ablation", f"{env_id}: which of TD3's parts holds the ~300 plateau", curves, panels=panels)
    table = (
        f"# Ablation: {env_id}, {spec.n_timesteps // 1000}k steps, net [256, 256]\n\n"
        "D4TD3 with one part removed at a time, D4PG with one of TD3's parts added at a time (each algorithm's yml "
        f"otherwise). Deterministic evaluation every {spec.eval_freq} steps on {spec.eval_episodes} episodes; final = "
        "the last evaluation, mean ± std over seeds; escaped: the seeds with an evaluation at or above "
        f"{ESCAPE_RETURN} (a hopping gait, past the ~300 plateau) at any point. Curves: `learning_ablation.png`.\n\n"
        "| variant | change | seeds | final return | mean over evaluations | wall-clock min/run | CPU min/run | escaped |\n"
        "|---|---|---:|---:|---:|---:|---:|---:|\n" + "\n".join(rows) + "\n"
    )
    write_report("learning_ablation", table, summary, results, pending, reference_runs)
    return summary


REPORTS = {
    "mujoco": mujoco_report,
    "l2m": l2m_report,
    "l2m2d": lambda results, pending: l2m_report(results, pending, "l2m2d"),
    "l2m_long": lambda results, pending: l2m_report(results, pending, "l2m_long"),
    "l2m3d": lambda results, pending: l2m_report(results, pending, "l2m3d"),
    "l2m2d_agent": lambda results, pending: l2m_report(results, pending, "l2m2d_agent"),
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
