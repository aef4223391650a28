"""Experiment 2 of the paper: saved agents on the same fixed-seed episodes, summarised like its Table 2.

Every run found in the zoo's log folder (``<folder>/<algo>/<env>_<id>/<env>.zip``, one run per seed) plays
the same ``n_episodes`` episodes: episode ``i`` is reset with seed ``seed + i``, actions are deterministic
and episodes stop at ``max_steps``. Each run's env is rebuilt as the zoo's ``enjoy`` does (its saved env
kwargs, wrappers and normalization statistics), with the time limit set to ``max_steps``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from sb3_d4td3.common.checks import check_int
from sb3_d4td3.experiments.episodes import play_episode
from sb3_d4td3.experiments.runs import env_folder_name, find_runs


def _run_env_kwargs(run: Path, env_name: str, hyperparams: dict[str, Any]) -> dict[str, Any]:
    """The env kwargs a run trained with: the yml's ``env_kwargs``, overridden by ``--env-kwargs`` (args.yml)."""
    env_kwargs = dict(hyperparams.pop("env_kwargs", None) or {})
    args_path = run / env_name / "args.yml"
    if args_path.is_file():
        with open(args_path) as file:
            args = yaml.load(file, Loader=yaml.UnsafeLoader)  # written by the zoo itself
        env_kwargs.update(args.get("env_kwargs") or {})
    return env_kwargs


def evaluate_run(
    algo: str,
    run: Path,
    env_id: str,
    n_episodes: int = 50,
    max_steps: int = 2500,
    seed: int = 0,
    load_best: bool = False,
    progress: Any = None,
    records: list | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Play ``n_episodes`` fixed-seed episodes with one saved agent.

    :param algo: zoo algorithm name (``d4td3``, ``d4pg``, ``td3``, ...)
    :param run: the run's folder (``<folder>/<algo>/<env>_<id>``)
    :param env_id: Gymnasium id of the environment
    :param n_episodes: episodes to play
    :param max_steps: time limit of each episode
    :param seed: episode ``i`` is reset with seed ``seed + i``
    :param load_best: load ``best_model.zip`` (the zoo's best evaluation) instead of the final model
    :param progress: a tqdm bar to advance by one per episode (None: none)
    :param records: a list to append each episode's :class:`~sb3_d4td3.experiments.episodes.EpisodeRecord` to: its
        reward by term, footsteps, distance, speed and targets (None: none kept)
    :return: episode rewards and episode lengths, shape (n_episodes,) each
    """
    from rl_zoo3.utils import ALGOS, create_test_env, get_saved_hyperparams

    from sb3_d4td3.zoo import register_all

    register_all()
    env_name = env_folder_name(env_id)
    model_path = run / ("best_model.zip" if load_best else f"{env_name}.zip")
    if not model_path.is_file():
        raise ValueError(f"no saved model at {model_path} (train with rl_zoo3 first{'; or drop load_best' * load_best})")
    hyperparams, stats_path = get_saved_hyperparams(str(run / env_name))
    env_kwargs = _run_env_kwargs(run, env_name, hyperparams)
    env_kwargs["max_episode_steps"] = max_steps
    env = create_test_env(
        env_id, n_envs=1, stats_path=stats_path, seed=seed, should_render=False, hyperparams=hyperparams, env_kwargs=env_kwargs
    )
    custom_objects = {"learning_rate": 0.0, "lr_schedule": lambda _: 0.0}  # as enjoy: no schedule to unpickle
    model = ALGOS[algo].load(str(model_path), device="cpu", custom_objects=custom_objects)
    rewards, lengths = np.zeros(n_episodes), np.zeros(n_episodes, dtype=np.int64)
    try:
        for episode in range(n_episodes):
            rewards[episode], lengths[episode] = play_episode(model, env, seed + episode, max_steps, records)
            if progress is not None:
                progress.update(1)
    finally:
        env.close()
    return rewards, lengths


def format_table(results: dict[str, dict[str, Any]], env_id: str, n_episodes: int, max_steps: int, seed: int) -> str:
    """Markdown table like the paper's Table 2: per algorithm, reward and steps over all seeds' episodes.

    :param results: ``{algo: {"runs": [...], "rewards": (runs, episodes), "steps": (runs, episodes)}}``
    :param env_id: environment id (for the caption)
    :param n_episodes: episodes per run (for the caption)
    :param max_steps: time limit (for the caption)
    :param seed: first episode seed (for the caption)
    :return: the table, with a caption line
    """
    lines = [
        f"{env_id}: {n_episodes} episodes per run (reset seeds {seed}-{seed + n_episodes - 1}), at most {max_steps} steps,"
        " deterministic actions; mean and std over all runs' episodes.",
        "",
        "| algorithm | runs | episodes | reward mean | reward std | steps mean | steps std |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for algo, result in results.items():
        rewards, steps = np.asarray(result["rewards"]).ravel(), np.asarray(result["steps"]).ravel()
        lines.append(
            f"| {algo} | {len(result['runs'])} | {rewards.size} | {rewards.mean():.2f} | {rewards.std():.2f} "
            f"| {steps.mean():.1f} | {steps.std():.1f} |"
        )
    return "\n".join(lines) + "\n"


#: the columns of :func:`format_behaviour_table`: (title, EpisodeRecord field or ``terms.<term>``, format)
BEHAVIOUR_COLUMNS = (
    ("alive", "terms.alive", ".2f"),
    ("footstep duration", "terms.footstep_duration", ".2f"),
    ("footstep velocity", "terms.footstep_velocity", ".2f"),
    ("footstep effort", "terms.footstep_effort", ".2f"),
    ("target bonus", "terms.target_bonus", ".1f"),
    ("time-limit bonus", "terms.time_limit_bonus", ".2f"),
    ("footsteps", "footsteps", ".1f"),
    ("distance (m)", "distance", ".2f"),
    ("toward target (m)", "distance_to_target", ".2f"),
    ("speed (m/s)", "mean_speed", ".2f"),
    ("target speed (m/s)", "mean_target_speed", ".2f"),
    ("targets reached", "targets_reached", ".2f"),
)


def _value(record: dict[str, Any], key: str) -> float | None:
    if key.startswith("terms."):
        return record["terms"].get(key[len("terms.") :])
    return record.get(key)


def format_behaviour_table(rows: dict[str, list[dict[str, Any]]]) -> str:
    """Markdown table of what each agent did: per row (a run or an algorithm), the mean over its episodes of the
    reward by term, the footsteps, the distance travelled (along the path, and toward the target), the mean speed
    against the target speed, and the targets reached. Columns no episode reports are left out.

    :param rows: ``{label: [EpisodeRecord.to_dict(), ...]}``
    :return: the table (and a line on how to read it)
    """
    columns = [c for c in BEHAVIOUR_COLUMNS if any(_value(r, c[1]) is not None for rs in rows.values() for r in rs)]
    lines = [
        "Means over the episodes: the reward by term (summed over each episode), footsteps, the pelvis's distance along "
        "its path and toward the target direction, its mean speed against the target's, targets reached.",
        "",
        "| run | episodes | reward | steps | " + " | ".join(title for title, _, _ in columns) + " |",
        "|---|---:|---:|---:|" + "---:|" * len(columns),
    ]
    for label, records in rows.items():
        cells = [f"{np.mean([r['reward'] for r in records]):.2f}", f"{np.mean([r['steps'] for r in records]):.1f}"]
        for _, key, fmt in columns:
            values = [v for v in (_value(r, key) for r in records) if v is not None]
            cells.append(format(float(np.mean(values)), fmt) if values else "")
        lines.append(f"| {label} | {len(records)} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def evaluate_runs(
    folder: str | Path,
    env_id: str,
    algos: list[str] | None = None,
    n_episodes: int = 50,
    max_steps: int = 2500,
    seed: int = 0,
    load_best: bool = False,
    output: str | Path | None = None,
    progress: bool = True,
) -> tuple[str, dict[str, dict[str, Any]]]:
    """Evaluate every saved run of ``env_id`` in a zoo log folder and write the table (``.md``) and episodes (``.json``).

    :param folder: the zoo's log folder
    :param env_id: Gymnasium id of the environment
    :param algos: algorithms to evaluate (default: all with runs of ``env_id``)
    :param n_episodes: fixed-seed episodes per run (the paper: 50)
    :param max_steps: time limit of each episode (the paper: 2500)
    :param seed: first episode seed
    :param load_best: evaluate ``best_model.zip`` instead of the final model
    :param output: markdown path (default: ``<folder>/evaluation_<env>.md``); the JSON goes next to it
    :param progress: show a progress bar over all episodes
    :return: the markdown tables (Table 2, and what each run did: :func:`format_behaviour_table`) and
        ``{algo: {"runs", "rewards", "steps", "records"}}`` (records: per run, its episodes' ``EpisodeRecord`` dicts)
    """
    check_int("n_episodes", n_episodes, 1)
    check_int("max_steps", max_steps, 1)
    runs = find_runs(folder, env_id, algos)
    runs = {
        algo: [r for r in found if (r / ("best_model.zip" if load_best else f"{env_folder_name(env_id)}.zip")).is_file()]
        for algo, found in runs.items()
    }
    runs = {algo: found for algo, found in runs.items() if found}
    if not runs:
        raise ValueError(f"folder: no saved model of {env_id} in {folder}")
    from sb3_d4td3.zoo import register_all

    register_all()  # imports the zoo (and torch) before the progress bar starts
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_episodes * sum(len(found) for found in runs.values()), desc="episodes", unit="ep")
    results: dict[str, dict[str, Any]] = {}
    try:
        for algo, found in runs.items():
            rewards, steps, records = [], [], []
            for run in found:
                if bar is not None:
                    bar.set_description(f"{algo} {run.name}")
                run_records: list = []
                run_rewards, run_steps = evaluate_run(
                    algo, run, env_id, n_episodes, max_steps, seed, load_best, bar, run_records
                )
                rewards.append(run_rewards)
                steps.append(run_steps)
                records.append([record.to_dict() for record in run_records])
            results[algo] = {
                "runs": [str(run) for run in found],
                "rewards": np.stack(rewards),
                "steps": np.stack(steps),
                "records": records,
            }
    finally:
        if bar is not None:
            bar.close()
    table = format_table(results, env_id, n_episodes, max_steps, seed)
    per_run = {
        f"{algo} {Path(run).name}": rs for algo, r in results.items() for run, rs in zip(r["runs"], r["records"], strict=True)
    }
    table += "\n" + format_behaviour_table(per_run)
    output = Path(output) if output is not None else Path(folder) / f"evaluation_{env_folder_name(env_id)}.md"
    output.parent.mkdir(parents=True, exist_ok=True)
    output.write_text(table)
    episodes = {
        algo: {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in r.items()} for algo, r in results.items()
    }
    output.with_suffix(".json").write_text(
        json.dumps({"env_id": env_id, "n_episodes": n_episodes, "max_steps": max_steps, "seed": seed, "results": episodes})
    )
    return table, results
