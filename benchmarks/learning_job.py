"""One run of the learning comparison: train with atomic checkpoints, evaluate, write ``result.json``."""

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
from benchmarks.learning_config import SUITES, Suite, build_model, load_hyperparams, make_env
from sb3_d4td3.common.safe_io import atomic_save

CHECKPOINT, OLD, TMP = "checkpoint", "checkpoint.old", "checkpoint.tmp"


def latest_checkpoint(folder: Path) -> Path | None:
    """The newest complete checkpoint (a crash between the two renames of a save leaves ``checkpoint.old``)."""
    for name in (CHECKPOINT, OLD):
        if (folder / name / "state.json").is_file():
            return folder / name
    return None


def _write_json(path: Path, data: dict) -> None:
    text = json.dumps(data, indent=1) + "\n"
    atomic_save(path, "json", lambda target: Path(target).write_text(text))


def _next_multiple(steps: int, freq: int) -> int:
    """The first multiple of ``freq`` after ``steps``."""
    return (steps // freq + 1) * freq


class RunCallback(BaseCallback):
    """Deterministic evaluations every ``suite.eval_freq`` steps and checkpoints every ``suite.checkpoint_freq``.

    :param folder: the run's folder
    :param suite: the suite (frequencies, episodes)
    :param seed: the run's seed (evaluation ``k`` resets its env with ``1000 * seed + k``)
    :param state: the run's state, restored from the checkpoint (updated in place)
    :param eval_env: a VecEnv of one env for evaluations (None without evaluations)
    """

    def __init__(self, folder: Path, suite: Suite, seed: int, state: dict, eval_env: Any = None) -> None:
        super().__init__()
        self.folder, self.suite, self.seed, self.state, self.eval_env = folder, suite, seed, state, eval_env
        done = state["timesteps"]
        self.next_eval = _next_multiple(done, suite.eval_freq) if suite.eval_freq else None
        self.next_checkpoint = _next_multiple(done, suite.checkpoint_freq)
        self._wall, self._cpu = time.time(), time.process_time()

    def _on_step(self) -> bool:
        steps = self.num_timesteps
        if self.next_eval is not None and steps >= self.next_eval:
            self.evaluate(steps)
            self.next_eval = _next_multiple(steps, self.suite.eval_freq)
        if steps >= self.next_checkpoint:
            self.save_checkpoint(steps)
            self.next_checkpoint = _next_multiple(steps, self.suite.checkpoint_freq)
        return True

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
        tmp, current, old = self.folder / TMP, self.folder / CHECKPOINT, self.folder / OLD
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir()
        self.model.save(tmp / "model.zip")
        self.model.save_replay_buffer(tmp / "replay_buffer.pkl")
        _write_json(tmp / "state.json", self.state)
        if current.exists():
            shutil.rmtree(old, ignore_errors=True)
            current.rename(old)
        tmp.rename(current)
        shutil.rmtree(old, ignore_errors=True)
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


def run_job(name: str, algo: str, env_id: str, seed: int, folder: Path) -> dict:
    """Train one (algo, env, seed) of suite ``name`` to its budget, resuming from ``folder``'s checkpoint.

    :return: the result written to ``folder / "result.json"``
    """
    import torch as th
    from stable_baselines3.common.env_util import make_vec_env

    from sb3_d4td3.experiments import TestEpisodeCallback
    from sb3_d4td3.zoo import register_all

    th.set_num_threads(1)
    register_all()
    from rl_zoo3.utils import ALGOS

    suite = SUITES[name]
    entry = load_hyperparams(algo, env_id)
    env = make_env(entry, env_id, seed)
    checkpoint = latest_checkpoint(folder)
    if checkpoint is None:
        for stale in ("test_episodes.csv", "evaluations.npz"):
            (folder / stale).unlink(missing_ok=True)
        state = {"timesteps": 0, "wall_s": 0.0, "cpu_s": 0.0, "resumes": 0}
        state["evals"] = {"timesteps": [], "results": [], "ep_lengths": []}
        model, state["hyperparams"] = build_model(algo, entry, suite, seed, env)
    else:
        state = json.loads((checkpoint / "state.json").read_text())
        state["resumes"] += 1
        model = ALGOS[algo].load(checkpoint / "model.zip", env=env, device="cpu")
        model.load_replay_buffer(checkpoint / "replay_buffer.pkl")
        model.set_random_seed(seed + state["timesteps"])  # the lost episode's env state cannot be restored
        _truncate_tests(folder / "test_episodes.csv", state["timesteps"])
    eval_env = make_vec_env(env_id, n_envs=1) if suite.eval_freq else None
    run = RunCallback(folder, suite, seed, state, eval_env)
    callbacks: list[BaseCallback] = []
    if suite.test_every_updates:
        env_kwargs = entry.get("env_kwargs") or {}
        test = TestEpisodeCallback(suite.test_every_updates, env_id=env_id, env_kwargs=env_kwargs, log_dir=str(folder))
        callbacks.append(test)
    model.learn(suite.n_timesteps - state["timesteps"], callback=CallbackList([*callbacks, run]), reset_num_timesteps=False)
    run.clock()
    state["timesteps"] = int(model.num_timesteps)
    model.save(folder / f"{env_id}.zip")  # the zoo's name: rl_zoo3 enjoy -f benchmarks/results/learning/<suite>
    result = {"suite": name, "algo": algo, "env_id": env_id, "seed": seed, "n_timesteps": suite.n_timesteps}
    result.update({"n_updates": int(model._n_updates), **state, "machine": machine_info()})
    if suite.final_episodes:
        from sb3_d4td3.experiments.evaluate import evaluate_run

        rewards, lengths = evaluate_run(algo, folder, env_id, suite.final_episodes, suite.final_max_steps, seed=0)
        result["final_episodes"] = {"rewards": rewards.tolist(), "steps": lengths.tolist(), "max_steps": suite.final_max_steps}
    _write_json(folder / "result.json", result)
    shutil.rmtree(folder / CHECKPOINT, ignore_errors=True)  # the replay buffer is large; result.json is what stays
    env.close()
    return result
