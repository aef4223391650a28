"""Experiment 1's figure: test-episode reward against updates, mean over seeds with a +-1 std band, per algorithm."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from sb3_d4td3.experiments.runs import COLUMNS, FILENAME, find_runs

X_COLUMNS = ("updates", "timesteps")


def read_curve(path: Path, x: str, y: str) -> np.ndarray | None:
    """``(n, 2)`` array of (x, y) rows of one run's CSV, sorted by x; None if it has no rows."""
    with open(path, newline="") as file:
        rows = list(csv.DictReader(file))
    if not rows:
        return None
    missing = {x, y} - set(rows[0])
    if missing:
        raise ValueError(f"{path} lacks the columns {sorted(missing)} (expected {COLUMNS})")
    curve = np.array([(float(row[x]), float(row[y])) for row in rows])
    return curve[np.argsort(curve[:, 0], kind="stable")]


def load_learning_curves(
    folder: str | Path, env_id: str, algos: list[str] | None = None, x: str = "updates", y: str = "reward"
) -> dict[str, list[np.ndarray]]:
    """Read every run's ``test_episodes.csv``.

    :param folder: the zoo's log folder
    :param env_id: Gymnasium id of the environment
    :param algos: algorithms to read (default: all that have runs)
    :param x: x column, ``"updates"`` or ``"timesteps"``
    :param y: y column, ``"reward"`` or ``"steps"``
    :return: ``{algo: [(n, 2) array per run]}``, runs without a CSV skipped
    """
    if x not in X_COLUMNS:
        raise ValueError(f"x must be one of {X_COLUMNS}, got {x!r}")
    if y not in ("reward", "steps"):
        raise ValueError(f"y must be 'reward' or 'steps', got {y!r}")
    curves: dict[str, list[np.ndarray]] = {}
    for algo, runs in find_runs(folder, env_id, algos).items():
        read = [read_curve(run / FILENAME, x, y) for run in runs if (run / FILENAME).is_file()]
        found = [curve for curve in read if curve is not None]
        if found:
            curves[algo] = found
    if not curves:
        raise ValueError(f"folder: no {FILENAME} of {env_id} in {folder} (train with TestEpisodeCallback)")
    return curves


def trailing_mean(y: np.ndarray, window: int) -> np.ndarray:
    """Each point's mean with the ``window - 1`` points before it (fewer at the start), so that a point only uses
    earlier tests; ``y`` itself when ``window`` is 1 or longer than ``y``.

    :param y: one run's values, in order
    :param window: number of points averaged
    """
    if window <= 1 or len(y) < window:
        return y
    head = np.cumsum(y[: window - 1]) / np.arange(1, window)
    return np.concatenate([head, np.convolve(y, np.ones(window) / window, "valid")])


def mean_band(curves: list[np.ndarray], smooth: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean and std over runs, on the x values the runs share (each run linearly interpolated onto them).

    :param curves: ``(n, 2)`` arrays of (x, y), one per run
    :param smooth: moving-average window applied to each run first (1: none)
    :return: grid, mean, std (std 0 with a single run)
    """
    if smooth < 1:
        raise ValueError(f"smooth must be an integer >= 1, got {smooth!r}")
    ys = [trailing_mean(curve[:, 1], smooth) for curve in curves]
    low, high = max(c[0, 0] for c in curves), min(c[-1, 0] for c in curves)
    grid = np.unique(np.concatenate([c[:, 0] for c in curves]))
    grid = grid[(grid >= low) & (grid <= high)]
    if len(grid) == 0:  # runs that do not overlap: fall back on the first run's points
        grid = curves[0][:, 0]
    values = np.stack([np.interp(grid, c[:, 0], y) for c, y in zip(curves, ys, strict=True)])
    return grid, values.mean(axis=0), values.std(axis=0)


def plot_learning_curves(
    folder: str | Path,
    env_id: str,
    algos: list[str] | None = None,
    output: str | Path | None = None,
    x: str = "updates",
    y: str = "reward",
    smooth: int = 1,
) -> Path:
    """Draw the learning curves of Experiment 1 into a PNG.

    :param folder: the zoo's log folder
    :param env_id: Gymnasium id of the environment
    :param algos: algorithms to draw (default: all that have test-episode CSVs)
    :param output: PNG path (default: ``<folder>/learning_curve_<env>.png``)
    :param x: x axis, ``"updates"`` or ``"timesteps"``
    :param y: y axis, ``"reward"`` or ``"steps"``
    :param smooth: moving-average window per run (1: none)
    :return: the PNG's path
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curves = load_learning_curves(folder, env_id, algos, x, y)
    output = Path(output) if output is not None else Path(folder) / f"learning_curve_{env_id.replace('/', '-')}.png"
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for algo, runs in curves.items():
        grid, mean, std = mean_band(runs, smooth)
        (line,) = ax.plot(grid, mean, label=f"{algo} ({len(runs)} seed{'s' if len(runs) > 1 else ''})")
        ax.fill_between(grid, mean - std, mean + std, color=line.get_color(), alpha=0.25, linewidth=0)
    ax.set_xlabel("gradient updates" if x == "updates" else "environment steps")
    ax.set_ylabel("test episode reward" if y == "reward" else "test episode steps")
    smoothed = f", each run a trailing mean of {smooth} tests" if smooth > 1 else ""
    ax.set_title(f"{env_id}: test episodes without exploration noise\n(mean ± std over seeds{smoothed})", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    output.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(output, dpi=120)
    plt.close(fig)
    return output
