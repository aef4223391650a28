"""The learning comparison's runner: a run cut off after a checkpoint resumes and ends like an uncut one."""

import csv
import json
import os
import subprocess
import sys

import pytest

from benchmarks import learning_job, learning_runs
from benchmarks.learning_config import Suite, build_model, load_hyperparams, make_env

SUITE = Suite(
    envs=("Pendulum-v1",),
    algos=("td3",),
    n_timesteps=1500,
    checkpoint_freq=500,
    overrides={"net_arch": [32, 32]},
    eval_freq=250,
    eval_episodes=2,
    test_every_updates=200,
)


def crash_after(steps):
    """A save_checkpoint that raises once the checkpoint at ``steps`` is written (a run killed there)."""
    original = learning_job.RunCallback.save_checkpoint

    def save(self, at):
        original(self, at)
        if at == steps and self.state["resumes"] == 0:
            raise KeyboardInterrupt

    return save


def test_a_resumed_run_ends_like_an_uncut_one(tmp_path, monkeypatch):
    monkeypatch.setitem(learning_job.SUITES, "tiny", SUITE)
    whole = learning_job.run_job("tiny", "td3", "Pendulum-v1", 0, tmp_path / "whole")
    cut = tmp_path / "cut"
    with monkeypatch.context() as patch:
        patch.setattr(learning_job.RunCallback, "save_checkpoint", crash_after(1000))
        with pytest.raises(KeyboardInterrupt):
            learning_job.run_job("tiny", "td3", "Pendulum-v1", 0, cut)
    assert (cut / "checkpoint" / "replay_buffer.pkl").is_file() and not (cut / "result.json").exists()
    resumed = learning_job.run_job("tiny", "td3", "Pendulum-v1", 0, cut)
    assert resumed["resumes"] == 1 and resumed["timesteps"] == whole["timesteps"] == 1500
    assert resumed["n_updates"] == whole["n_updates"] == 500  # Pendulum's yml: learning_starts 1000
    assert resumed["evals"]["timesteps"] == whole["evals"]["timesteps"] == list(range(250, 1501, 250))
    # before the cut the runs are the same run; the resumed part restarts its env
    assert resumed["evals"]["results"][:4] == whole["evals"]["results"][:4]
    with open(cut / "test_episodes.csv", newline="") as file:
        updates = [int(row["updates"]) for row in csv.DictReader(file)]
    assert updates == [0, 200, 400]  # no test played twice
    assert not (cut / "checkpoint").exists() and (cut / "Pendulum-v1.zip").is_file()
    assert json.loads((cut / "result.json").read_text())["wall_s"] > 0


def test_a_stale_lock_is_taken_over_and_a_live_one_is_not(tmp_path):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    (tmp_path / "lock").write_text(dead.stdout.strip())
    assert learning_runs._claim(tmp_path)  # its owner has exited
    assert (tmp_path / "lock").read_text() == str(os.getpid())
    assert not learning_runs._claim(tmp_path)  # now held by this (live) process


def test_models_follow_the_yml_and_the_suite():
    entry = load_hyperparams("d4td3", "Pendulum-v1")
    env = make_env(entry, "Pendulum-v1", 0)
    model, kwargs = build_model("d4td3", entry, SUITE, 0, env)
    assert entry == load_hyperparams("d4td3", "Pendulum-v1")  # the entry is not modified
    assert model.policy.net_arch == [32, 32] and model.n_steps == 3 and model.n_quantiles == 25  # overrides + yml
    assert model.buffer_size == SUITE.n_timesteps and "replay_buffer_kwargs" in kwargs
    with pytest.raises(ValueError, match="env_id"):
        load_hyperparams("d4td3", "CartPole-v1")
