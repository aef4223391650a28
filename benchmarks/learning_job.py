"""One run of the learning comparison: train with atomic checkpoints, evaluate, write ``result.json``.

The run's results (``result.json``, ``evaluations.npz``, ``test_episodes.csv``, monitor files, the final model) are
in its folder under ``benchmarks/results/learning/``; its checkpoints (model, replay buffer, state) are outside the
work tree, in :func:`~benchmarks.learning_config.checkpoint_dir`. A checkpoint left in the run's folder by an
earlier version of this runner is still resumed from, and removed once a new one is written.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, CallbackList

from benchmarks.common import machine_info
from benchmarks.learning_config import SUITES, Suite, build_model, checkpoint_dir, env_kwargs, load_hyperparams, make_env
from sb3_d4td3.common.safe_io import atomic_save

CHECKPOINT, OLD, TMP = "checkpoint", "checkpoint.old", "checkpoint.tmp"
#: in a run's (committed) folder: the model of its latest checkpoint without the replay buffer, and its state
LATEST = "latest"


def latest_checkpoint(*folders: Path) -> Path | None:
    """The newest complete checkpoint in the first of ``folders`` that has one (a crash between the two renames of a
    save leaves ``checkpoint.old``)."""
    for folder in folders:
        for name in (CHECKPOINT, OLD):
            if (folder / name / "state.json").is_file():
                return folder / name
    return None


def latest_model(folder: Path) -> Path | None:
    """The run folder's buffer-less copy of its latest checkpoint (``latest/``), if complete."""
    latest = folder / LATEST
    return latest if (latest / "state.json").is_file() and (latest / "model.zip").is_file() else None


def _remove_checkpoints(folder: Path) -> None:
    for name in (CHECKPOINT, OLD, TMP):
        shutil.rmtree(folder / name, ignore_errors=True)


def _write_json(path: Path, data: dict) -> None:
    text = json.dumps(data, indent=1) + "\n"
    atomic_save(path, "json", lambda target: Path(target).write_text(text))


def _next_multiple(steps: int, freq: int) -> int:
    """The first multiple of ``freq`` after ``steps``."""
    return (steps // freq + 1) * freq


class RunCallback(BaseCallback):
    """Deterministic evaluations every ``suite.eval_freq`` steps and checkpoints every ``suite.checkpoint_freq``
    (at the start of the first rollout past it).

    :param folder: the run's folder
    :param suite: the suite (frequencies, episodes)
    :param seed: the run's seed (evaluation ``k`` resets its env with ``1000 * seed + k``)
    :param state: the run's state, restored from the checkpoint (updated in place)
    :param eval_env: a VecEnv of one env for evaluations (None without evaluations)
    :param checkpoints: the folder of the run's checkpoints (default: ``folder``)
    """

    def __init__(
        self, folder: Path, suite: Suite, seed: int, state: dict, eval_env: Any = None, checkpoints: Path | None = None
    ) -> None:
        super().__init__()
        self.folder, self.suite, self.seed, self.state, self.eval_env = folder, suite, seed, state, eval_env
        self.checkpoints = folder if checkpoints is None else checkpoints
        done = state["timesteps"]
        self.next_eval = _next_multiple(done, suite.eval_freq) if suite.eval_freq else None
        self.next_checkpoint = _next_multiple(done, suite.checkpoint_freq)
        self._wall, self._cpu = time.time(), time.process_time()

    def _on_step(self) -> bool:
        steps = self.num_timesteps
        if self.next_eval is not None and steps >= self.next_eval:
            self.evaluate(steps)  # before this rollout's updates, as SB3's EvalCallback
            self.next_eval = _next_multiple(steps, self.suite.eval_freq)
        return True

    def _on_rollout_start(self) -> None:
        # here, not in _on_step: the previous rollout's updates are done, so a resumed run makes every update an
        # uncut one makes (a checkpoint written in a rollout's last step would precede that rollout's training call)
        steps = self.num_timesteps
        if steps >= self.next_checkpoint:
            self.save_checkpoint(steps)
            self.next_checkpoint = _next_multiple(steps, self.suite.checkpoint_freq)

    def evaluate(self, steps: int) -> None:
        """``eval_episodes`` deterministic episodes; append them to the state and rewrite ``evaluations.npz``."""
        from stable_baselines3.common.evaluation import evaluate_policy

        evals = self.state["evals"]
        self.eval_env.seed(1000 * self.seed + len(evals["timesteps"]))
        rewards, lengths = evaluate_policy(
            self.model, self.eval_env, self.suite.eval_episodes, deterministic=True, return_episode_rewards=True
        )
        evals["timesteps"].append(steps)
        evals["results"].append([float(r) for r in rewards])
        evals["ep_lengths"].append([int(n) for n in lengths])
        np.savez(self.folder / "evaluations.npz", **{k: np.array(v) for k, v in evals.items()})

    def clock(self) -> None:
        """Add the time since the last call to the state's ``wall_s`` and ``cpu_s``."""
        wall, cpu = time.time(), time.process_time()
        self.state["wall_s"] += wall - self._wall
        self.state["cpu_s"] += cpu - self._cpu
        self._wall, self._cpu = wall, cpu

    def save_checkpoint(self, steps: int) -> None:
        """Model, replay buffer and state into ``checkpoint.tmp``, then swapped in by renames."""
        self.clock()
        self.state["timesteps"] = steps
        tmp, current, old = self.checkpoints / TMP, self.checkpoints / CHECKPOINT, self.checkpoints / OLD
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        self.model.save(tmp / "model.zip")
        self.model.save_replay_buffer(tmp / "replay_buffer.pkl")
        _write_json(tmp / "state.json", self.state)
        if current.exists():
            shutil.rmtree(old, ignore_errors=True)
            current.rename(old)
        tmp.rename(current)
        shutil.rmtree(old, ignore_errors=True)
        if self.checkpoints.resolve() != self.folder.resolve():
            _remove_checkpoints(self.folder)  # an in-tree checkpoint of an earlier runner: superseded now
        if self.suite.keep_checkpoint:  # the model without its buffer, in the tree: committed, it outlives the machine
            latest = self.folder / LATEST
            latest.mkdir(exist_ok=True)
            atomic_save(latest / "model.zip", "zip", lambda target: self.model.save(target))
            _write_json(latest / "state.json", self.state)  # second: a state always has its model (or a newer one)
        last = f", last eval {np.mean(self.state['evals']['results'][-1]):.1f}" if self.state["evals"]["results"] else ""
        print(
            f"[{os.getpid()}] {self.folder.relative_to(self.folder.parents[2])}: {steps} steps, "
            f"{self.state['wall_s']:.0f} s{last}",
            flush=True,
        )


def _truncate_tests(path: Path, timesteps: int) -> None:
    """Drop the test episodes recorded after the checkpoint (they are played again)."""
    if not path.is_file():
        return
    with open(path, newline="") as file:
        rows = list(csv.reader(file))
    kept = [rows[0]] + [row for row in rows[1:] if int(row[3]) <= timesteps]

    def write(target: object) -> None:
        with open(target, "w", newline="") as file:  # type: ignore[arg-type]
            csv.writer(file).writerows(kept)

    atomic_save(path, "csv", write)  # a kill here must not lose the tests before the checkpoint


#: what a budget's result keeps when a kept checkpoint goes on past it (its Experiment 2 and what it cost)
MILESTONE_KEYS = ("n_timesteps", "n_updates", "precision", "wall_s", "cpu_s", "threads", "machine", "final_episodes")


def _keep_milestone(folder: Path, state: dict) -> None:
    """Before a kept checkpoint goes on past its budget, copy the finished result of that budget into the state's
    ``milestones`` (which the next ``result.json`` carries): its Experiment 2 is not lost when that file is replaced.

    :param folder: the run's results folder, holding an earlier budget's ``result.json``, if any
    :param state: the state loaded from the checkpoint
    """
    path = folder / "result.json"
    if not path.is_file():
        return
    old, milestones = json.loads(path.read_text()), state.get("milestones", [])
    if old.get("timesteps") == state["timesteps"] and all(m["n_updates"] != old["n_updates"] for m in milestones):
        state["milestones"] = [*milestones, {key: old[key] for key in MILESTONE_KEYS if key in old}]


def experiment_2(algo: str, folder: Path, env_id: str, suite: Suite) -> dict[str, Any]:
    """The run's saved model on Experiment 2's ``suite.final_episodes`` fixed-seed episodes (reset seeds 0, 1, ...).

    :return: ``{"rewards", "steps", "max_steps", "records"}``: per episode its reward, length and
        :class:`~sb3_d4td3.experiments.episodes.EpisodeRecord` (the reward by term, footsteps, distance, speed, targets)
    """
    from sb3_d4td3.experiments.evaluate import evaluate_run

    records: list = []
    rewards, lengths = evaluate_run(algo, folder, env_id, suite.final_episodes, suite.final_max_steps, 0, records=records)
    return {
        "rewards": rewards.tolist(),
        "steps": lengths.tolist(),
        "max_steps": suite.final_max_steps,
        "records": [record.to_dict() for record in records],
    }


def _write_env_args(folder: Path, env_id: str, kwargs: dict) -> None:
    """``<folder>/<env>/args.yml`` with the env kwargs, as the zoo writes it: Experiment 2 (``evaluate_run``) and
    ``rl_zoo3 enjoy`` then play the env the run trained on (``model="2D"``, the dynamics)."""
    import yaml

    from sb3_d4td3.experiments.evaluate import env_folder_name

    (folder / env_folder_name(env_id)).mkdir(parents=True, exist_ok=True)
    (folder / env_folder_name(env_id) / "args.yml").write_text(yaml.safe_dump({"env_kwargs": kwargs}))


def run_job(
    name: str,
    algo: str,
    env_id: str,
    seed: int,
    folder: Path,
    checkpoints: Path | None = None,
    threads: int = 1,
    n_timesteps: int | None = None,
) -> dict:
    """Train one (algo, env, seed) of suite ``name`` to its budget, resuming from its checkpoint; without one, from
    the run folder's buffer-less ``latest/`` model (a checkpoint lost with its machine) with a fresh replay buffer,
    filled for ``learning_starts`` steps before the updates go on (the state's ``fresh_buffers`` records where).

    :param algo: a label of the suite's ``algos`` (a zoo algorithm or a variant)
    :param folder: the run's results folder
    :param checkpoints: the run's checkpoint folder (default: :func:`~benchmarks.learning_config.checkpoint_dir`);
        a checkpoint in ``folder`` (an earlier runner's) is resumed from when this one has none
    :param n_timesteps: the budget (default: the suite's ``n_timesteps``; one of :meth:`Suite.budgets_of`)
    :param threads: torch threads (1: one run per core; a run alone on the machine may take every core); the result's
        ``threads`` lists each count the run was made with, over its resumes
    :return: the result written to ``folder / "result.json"``
    """
    import torch as th
    from stable_baselines3.common.env_util import make_vec_env

    from sb3_d4td3.experiments import TestEpisodeCallback
    from sb3_d4td3.zoo import register_all

    th.set_num_threads(threads)
    register_all()
    from rl_zoo3.utils import ALGOS

    suite = SUITES[name]
    budget = suite.n_timesteps if n_timesteps is None else n_timesteps
    base = suite.base_algo(algo)
    checkpoints = checkpoint_dir(name, algo, env_id, seed) if checkpoints is None else checkpoints
    entry = load_hyperparams(base, env_id)
    env = make_env(entry, env_id, seed, suite)
    kwargs = env_kwargs(entry, suite)
    folder.mkdir(parents=True, exist_ok=True)
    if suite.env_kwargs:
        _write_env_args(folder, env_id, kwargs)
    checkpoint = latest_checkpoint(checkpoints, folder)
    kept = latest_model(folder) if checkpoint is None and suite.keep_checkpoint else None
    fresh_buffer = kept is not None
    if fresh_buffer:
        checkpoint = kept
    if checkpoint is None:
        for stale in ("test_episodes.csv", "evaluations.npz"):
            (folder / stale).unlink(missing_ok=True)
        state = {"timesteps": 0, "wall_s": 0.0, "cpu_s": 0.0, "resumes": 0, "threads": [threads]}
        state["evals"] = {"timesteps": [], "results": [], "ep_lengths": []}
        model, state["hyperparams"] = build_model(algo, entry, suite, seed, env)
    else:
        state = json.loads((checkpoint / "state.json").read_text())
        state["resumes"] += 1
        state["threads"] = sorted({*state.get("threads", [1]), threads})  # checkpoints from before the count: 1
        model = ALGOS[base].load(checkpoint / "model.zip", env=env, device="cpu")
        if fresh_buffer:  # the buffer was lost: refill it as at the start before the updates go on
            model.learning_starts = model.num_timesteps + int(entry.get("learning_starts", 100))
            state["fresh_buffers"] = [*state.get("fresh_buffers", []), state["timesteps"]]
        else:
            model.load_replay_buffer(checkpoint / "replay_buffer.pkl")
        model.set_random_seed(seed + state["timesteps"])  # the lost episode's env state cannot be restored
        _truncate_tests(folder / "test_episodes.csv", state["timesteps"])
        _keep_milestone(folder, state)
    eval_env = make_vec_env(env_id, n_envs=1, env_kwargs=suite.env_kwargs or None) if suite.eval_freq else None
    run = RunCallback(folder, suite, seed, state, eval_env, checkpoints)
    callbacks: list[BaseCallback] = []
    if suite.test_every_updates:
        test = TestEpisodeCallback(suite.test_every_updates, env_id=env_id, env_kwargs=kwargs, log_dir=str(folder))
        callbacks.append(test)
    remaining = budget - state["timesteps"]
    if remaining > 0:
        model.learn(remaining, callback=CallbackList([*callbacks, run]), reset_num_timesteps=False)
    run.clock()
    state["timesteps"] = int(model.num_timesteps)
    if suite.keep_checkpoint:  # the end, after the last rollout's updates: a later session goes on from it with a
        run.save_checkpoint(state["timesteps"])  # larger n_timesteps
    model.save(folder / f"{env_id}.zip")  # the zoo's name: rl_zoo3 enjoy -f benchmarks/results/learning/<suite>
    result = {"suite": name, "algo": algo, "env_id": env_id, "seed": seed, "n_timesteps": budget}
    if base != algo or suite.env_kwargs or suite.model_kwargs(algo):
        result.update(base_algo=base, env_kwargs=kwargs, model_overrides=suite.model_kwargs(algo))
    # the precision the updates ran in ("auto" resolved on this machine; SB3's TD3 and TQC: fp32)
    result.update(n_updates=int(model._n_updates), precision=getattr(model.policy, "precision", "fp32"))
    result.update({**state, "machine": machine_info()})
    if suite.final_episodes:
        result["final_episodes"] = experiment_2(base, folder, env_id, suite)
    _write_json(folder / "result.json", result)
    _remove_checkpoints(folder)  # an earlier runner's, in the tree
    if not suite.keep_checkpoint:
        _remove_checkpoints(checkpoints)  # the replay buffer is large; result.json is what stays
    env.close()
    return result
