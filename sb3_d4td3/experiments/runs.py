"""Find runs in the RL Zoo's log folder layout: ``<folder>/<algo>/<env name>_<run id>/``."""

from __future__ import annotations

import re
from pathlib import Path

FILENAME = "test_episodes.csv"  # Experiment 1's CSV, in each run folder
COLUMNS = ("updates", "reward", "steps", "timesteps")


def env_folder_name(env_id: str) -> str:
    """The zoo's folder name for an env id (``huggingface_sb3.EnvironmentName``: "/" -> "-", "pkg:" dropped).

    :param env_id: Gymnasium id, e.g. ``"L2MWalkAround-v0"``
    :return: the name the zoo gives the env's run folders
    """
    name = env_id.replace("/", "-")
    return name.split(":", 1)[1] if ":" in name else name


def find_runs(folder: str | Path, env_id: str, algos: list[str] | None = None) -> dict[str, list[Path]]:
    """Run folders of ``env_id``, per algorithm, in run-id order (each run is one seed).

    :param folder: the zoo's log folder (``-f`` of ``rl_zoo3 train``, default ``logs``)
    :param env_id: Gymnasium id of the environment
    :param algos: algorithms to look for (default: every algorithm folder that holds a run of ``env_id``)
    :return: ``{algo: [run folder, ...]}``, only algorithms with at least one run
    :raises ValueError: if ``folder`` does not exist, or one of ``algos`` has no run of ``env_id``
    """
    root = Path(folder)
    if not root.is_dir():
        raise ValueError(f"folder must be an existing log folder, got {str(folder)!r}")
    pattern = re.compile(re.escape(env_folder_name(env_id)) + r"_(\d+)")
    names = algos if algos is not None else sorted(path.name for path in root.iterdir() if path.is_dir())
    runs: dict[str, list[Path]] = {}
    for algo in names:
        algo_dir = root / algo
        found = [p for p in algo_dir.iterdir() if p.is_dir() and pattern.fullmatch(p.name)] if algo_dir.is_dir() else []
        found.sort(key=lambda p: int(pattern.fullmatch(p.name).group(1)))  # type: ignore[union-attr]
        if found:
            runs[algo] = found
        elif algos is not None:
            raise ValueError(f"algos: no run of {env_id} for {algo!r} in {root / algo} (expected {env_id}_<id> folders)")
    return runs
