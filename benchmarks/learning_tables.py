"""What the learning reports share: the finished runs of a suite, their footer (the machine and versions of the runs),
evaluation curves and rows, Experiment 1's smoothed test curves, and tables written with their machine.

The reports themselves: :mod:`benchmarks.learning_report` (the comparisons) and :mod:`benchmarks.learning_parity`
(bf16 against fp32). Figures go to ``benchmarks.common.RESULTS`` (read at each call, so that tests can move it).
"""

from __future__ import annotations

import json
from collections.abc import Callable

import numpy as np

from benchmarks import common
from benchmarks.learning_config import SUITES, run_dir

#: the footer of a report: the machine that wrote it, beside the runs' own (:func:`runs_machine`)
REPORT_LABEL = "Report written on"
#: the L2M curves: each run's test episodes (one per 500 updates) as a trailing mean of this many, so that trends show
CURVE_SMOOTHING = 10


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


def footer(pending: list[str], results: list[dict], references: list[dict] | None = None) -> str:
    """The runs not finished yet, how the runs shared the machine, and the machine and versions they ran on.

    :param references: another suite's runs that the report compares with: their machines are named too
    """
    text = "\nNot finished yet: " + "; ".join(pending) + ".\n" if pending else ""
    results = [*results, *(references or [])]
    # runs from before the count ran in one thread
    threads = runs_by(results, lambda r: " and ".join(map(str, r.get("threads", [1]))) + " thread(s)")
    if set(threads) <= {"1 thread(s)"}:
        text += "\nTwo runs at a time, one per core, torch 1 thread each; wall-clock includes evaluations.\n"
    else:  # a run alone on the machine took every core: its wall-clock is not comparable with one core's
        text += f"\nAt most two runs at a time; torch threads per run: {describe_groups(threads)}; wall-clock "
        text += "includes evaluations.\n"
    return text + runs_machine(results)


def runs_machine(results: list[dict]) -> str:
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
    text = (
        f"\nRuns made on: {values(lambda m: m.get('cpu'))}, {values(lambda m: m.get('cores'))} cores; {versions}; "
        f"{dates[0]} to {dates[-1]}.\n"
    )
    by_cpu = runs_by([r for r in results if r.get("machine")], run_cpu)
    if len(by_cpu) > 1:  # a table's wall-clock then averages machines of different speeds: say which run ran where
        text += f"Per machine: {describe_groups(by_cpu)}.\n"
    return text


def run_cpu(result: dict) -> str:
    """The CPU a run was made on, from its ``machine`` ("?" where it has none)."""
    return str((result.get("machine") or {}).get("cpu", "?"))


def runs_by(results: list[dict], key: Callable[[dict], str]) -> dict[str, list[str]]:
    """Each value of ``key`` among the runs, with the runs that have it (``"<algo> seed <seed>"``, in order)."""
    groups: dict[str, list[str]] = {}
    for r in results:
        groups.setdefault(key(r), []).append(f"{r['algo']} seed {r['seed']}")
    return groups


def describe_groups(groups: dict[str, list[str]]) -> str:
    """``"a: td3 seed 0, td3 seed 1; b: d4td3 seed 0"`` for :func:`runs_by`'s groups, sorted by value."""
    return "; ".join(f"{value}: {', '.join(runs)}" for value, runs in sorted(groups.items()))


def eval_curves(runs: list[dict]) -> tuple[np.ndarray, np.ndarray]:
    """Evaluation steps and the per-seed curves (mean over each evaluation's episodes), shape (seeds, evals)."""
    return np.array(runs[0]["evals"]["timesteps"]), np.array([np.mean(r["evals"]["results"], axis=1) for r in runs])


def plot_evals(
    name: str,
    title: str,
    curves: dict[str, tuple[np.ndarray, np.ndarray]],
    band: str | None = None,
    panels: dict[str, list[str]] | None = None,
) -> None:
    """Mean ± std of each label's seeds (``band``: that label's min-max instead, each other seed its own line).

    :param panels: subplot title -> the labels it shows, side by side under ``title`` (default: one plot of all); a
        mean curve keeps its label's colour in every panel
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = panels or {title: list(curves)}
    palette = plt.get_cmap("tab10" if len(curves) <= 10 else "tab20").colors
    colours = {label: palette[i % len(palette)] for i, label in enumerate(curves)}
    fig, axes = plt.subplots(1, len(panels), figsize=(8 * len(panels) ** 0.75, 4.5), sharey=True, squeeze=False)
    for ax, (panel, labels) in zip(axes[0], panels.items(), strict=True):
        for label in labels:
            steps, values = curves[label]
            if label == band:
                ax.fill_between(steps, values.min(axis=0), values.max(axis=0), alpha=0.25, label=f"{label} min-max")
            elif band is not None:
                for i, curve in enumerate(values):
                    ax.plot(steps, curve, label=f"{label} (run {i + 1})")
            else:
                mean, std = values.mean(axis=0), values.std(axis=0)
                ax.plot(steps, mean, color=colours[label], label=f"{label} ({len(values)} seeds)")
                ax.fill_between(steps, mean - std, mean + std, alpha=0.15, color=colours[label])
        ax.set(title=panel, xlabel="environment steps")
        ax.grid(alpha=0.3)
        if ax.lines or ax.collections:
            ax.legend(fontsize=7)
    axes[0][0].set(ylabel="evaluation return (10 episodes)")
    if len(panels) > 1:
        fig.suptitle(title)
    fig.tight_layout()
    common.RESULTS.mkdir(parents=True, exist_ok=True)
    fig.savefig(common.RESULTS / f"{name}.png", dpi=110)
    plt.close(fig)


def per_machine(runs: list[dict], value: Callable[[dict], float | None], digits: int = 0) -> str:
    """A table cell: the mean of ``value`` over the runs that have one ("-" where none has); where those ran on
    several CPUs, each CPU's mean ("AMD EPYC: 130; Intel(R) Xeon(R) Processor: 90"): a cost averaged over machines of
    different speeds describes neither."""
    by_cpu: dict[str, list[float]] = {}
    for r in runs:
        if (v := value(r)) is not None:
            by_cpu.setdefault(run_cpu(r), []).append(v)
    if len(by_cpu) <= 1:
        values = next(iter(by_cpu.values()), [])
        return f"{np.mean(values):.{digits}f}" if values else "-"
    return "; ".join(f"{cpu}: {np.mean(values):.{digits}f}" for cpu, values in sorted(by_cpu.items()))


def wall_minutes(run: dict) -> float:
    """A run's wall-clock minutes while its process lived (evaluations and pauses included)."""
    return run["wall_s"] / 60


def cpu_minutes(runs: list[dict]) -> tuple[float | None, str]:
    """CPU minutes per run, the mean over the runs that recorded them (None where none did, as runs older than the
    count), and its table cell (:func:`per_machine`): a run paused or sharing its core costs wall-clock time, not
    CPU."""
    cpu_s = [r["cpu_s"] for r in runs if "cpu_s" in r]
    cpu = float(np.mean(cpu_s) / 60) if cpu_s else None
    return cpu, per_machine(runs, lambda r: r["cpu_s"] / 60 if "cpu_s" in r else None)


def eval_row(label: str, runs: list[dict], values: np.ndarray) -> tuple[str, dict]:
    """A table row (label, seeds, final return, mean over evaluations, wall-clock and CPU minutes per run) and its
    summary."""
    final, wall = values[:, -1], np.mean([r["wall_s"] for r in runs]) / 60
    cpu, cpu_cell = cpu_minutes(runs)
    spread = f" ± {final.std():.0f}" if len(runs) > 1 else " (1 seed)"
    wall_cell = per_machine(runs, wall_minutes)
    row = f"| {label} | {len(runs)} | {final.mean():.0f}{spread} | {values.mean():.0f} | {wall_cell} | {cpu_cell} |"
    summary = {"seeds": [r["seed"] for r in runs], "final_mean": float(final.mean()), "final_std": float(final.std())}
    summary.update(final_per_seed=final.tolist(), mean_over_evals=float(values.mean()), wall_min_per_run=float(wall))
    summary.update(cpu_min_per_run=cpu)
    return row, summary


def write_table(
    name: str,
    heading: str,
    columns: tuple[str, ...],
    rows: list[str],
    tail: str,
    summary: dict,
    results: list,
    pending: list,
    references: list | None = None,
) -> None:
    """``<name>.{md,json}``: the heading, a table of ``rows`` under ``columns`` (text left, numbers right), ``tail``,
    the machine and the runs not finished (``references``: as :func:`footer`)."""
    aligns = "|".join("---" if c == "run" or c.startswith("per seed") else "---:" for c in columns)
    table = heading + f"| {' | '.join(columns)} |\n|{aligns}|\n" + "\n".join(rows) + "\n\n" + tail
    write_report(name, table, summary, results, pending, references)


def write_report(name: str, table: str, summary: dict, results: list, pending: list, references: list | None = None) -> None:
    """``<name>.{md,json}``: ``table`` with the :func:`footer` (``references``: as there); the JSON holds ``summary``,
    ``pending`` and the suite's runs."""
    text = table + footer(pending, results, references)
    common.write_results(name, {"summary": summary, "pending": pending, "runs": results}, text, label=REPORT_LABEL)
