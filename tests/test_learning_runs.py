"""The learning comparison's runner: a run cut off after a checkpoint resumes and ends like an uncut one."""

import csv
import json
import os
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from benchmarks import learning_config, learning_job, learning_runs
from benchmarks.learning_config import ROOT, SUITES, Suite, build_model, checkpoint_dir, load_hyperparams, make_env
from sb3_d4td3.common.precision import native_bf16

SUITE = Suite(
    envs=("Pendulum-v1",),
    algos=("td3",),
    n_timesteps=1500,
    checkpoint_freq=250,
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


def test_checkpoints_live_outside_the_work_tree(tmp_path, monkeypatch):
    monkeypatch.delenv(learning_config.CHECKPOINTS_VAR, raising=False)
    default = checkpoint_dir("l2m2d", "d4td3", "L2MWalkAround-v0", 0)
    assert default == Path("~/.cache/sb3_d4td3/learning/l2m2d/d4td3/L2MWalkAround-v0_1").expanduser()
    assert ROOT not in default.parents
    monkeypatch.setenv(learning_config.CHECKPOINTS_VAR, str(tmp_path))
    assert checkpoint_dir("ablation", "d4td3-no_delay", "Hopper-v5", 2) == tmp_path / "ablation/d4td3-no_delay/Hopper-v5_3"


@pytest.fixture
def torch_threads():
    """Restores torch's thread count after a test that runs a job with more threads."""
    import torch as th

    before = th.get_num_threads()
    yield
    th.set_num_threads(before)


@pytest.mark.parametrize("legacy", [False, True], ids=["checkpoint_outside", "legacy_in_tree_checkpoint"])
def test_a_resumed_run_ends_like_an_uncut_one(tmp_path, monkeypatch, legacy, torch_threads):
    monkeypatch.setitem(learning_job.SUITES, "tiny", SUITE)
    monkeypatch.setenv(learning_config.CHECKPOINTS_VAR, str(tmp_path / "cache"))
    whole = learning_job.run_job("tiny", "td3", "Pendulum-v1", 0, tmp_path / "whole", tmp_path / "cache" / "whole")
    cut = tmp_path / "cut"
    cache = checkpoint_dir("tiny", "td3", "Pendulum-v1", 0)  # the default: outside the run's folder
    with monkeypatch.context() as patch:
        # past learning_starts (1000), where a checkpoint written before its rollout's update would lose that update
        patch.setattr(learning_job.RunCallback, "save_checkpoint", crash_after(1250))
        with pytest.raises(KeyboardInterrupt):
            learning_job.run_job("tiny", "td3", "Pendulum-v1", 0, cut)
    assert (cache / "checkpoint" / "replay_buffer.pkl").is_file() and not (cut / "result.json").exists()
    assert not (cut / "checkpoint").exists() and (cut / "test_episodes.csv").is_file()  # results stay in the folder
    if legacy:  # a run cut by the earlier runner: its checkpoint in the run's folder
        (cache / "checkpoint").rename(cut / "checkpoint")
        shutil.rmtree(tmp_path / "cache" / "tiny")
    import torch as th
    from stable_baselines3 import TD3

    seen, train = set(), TD3.train

    def counted_train(self, *args, **kwargs):
        seen.add(th.get_num_threads())
        return train(self, *args, **kwargs)

    with monkeypatch.context() as patch:  # resumed alone on the machine: every core (--threads 2)
        patch.setattr(TD3, "train", counted_train)
        resumed = learning_job.run_job("tiny", "td3", "Pendulum-v1", 0, cut, threads=2)
    assert seen == {2} and resumed["threads"] == [1, 2] and whole["threads"] == [1]
    assert resumed["resumes"] == 1 and resumed["timesteps"] == whole["timesteps"] == 1500
    assert resumed["n_updates"] == whole["n_updates"] == 500  # Pendulum's yml: learning_starts 1000
    assert resumed["precision"] == whole["precision"] == "fp32"  # SB3's TD3: no precision argument, fp32
    assert resumed["evals"]["timesteps"] == whole["evals"]["timesteps"] == list(range(250, 1501, 250))
    # before the cut the runs are the same run; the resumed part restarts its env
    assert resumed["evals"]["results"][:5] == whole["evals"]["results"][:5]
    with open(cut / "test_episodes.csv", newline="") as file:
        updates = [int(row["updates"]) for row in csv.DictReader(file)]
    assert updates == [0, 200, 400]  # no test played twice
    assert not (cut / "checkpoint").exists() and not (cache / "checkpoint").exists()
    assert (cut / "Pendulum-v1.zip").is_file() and json.loads((cut / "result.json").read_text())["wall_s"] > 0
    if legacy:
        return
    # a suite that keeps its checkpoint goes on from it when its budget is raised (l2m_long, toward 1M updates)
    assert learning_runs.finished("tiny", cut)
    monkeypatch.setitem(learning_job.SUITES, "tiny", replace(SUITE, keep_checkpoint=True))
    kept = learning_job.run_job("tiny", "td3", "Pendulum-v1", 0, tmp_path / "kept")
    assert kept["n_updates"] == whole["n_updates"] and (cache / "checkpoint").is_dir()
    monkeypatch.setitem(learning_job.SUITES, "tiny", replace(SUITE, keep_checkpoint=True, n_timesteps=1750))
    assert not learning_runs.finished("tiny", tmp_path / "kept")
    longer = learning_job.run_job("tiny", "td3", "Pendulum-v1", 0, tmp_path / "kept")
    assert longer["n_updates"] == 750 and longer["resumes"] == 1 and longer["evals"]["timesteps"][-1] == 1750
    # the earlier budget's result (its Experiment 2, its cost) is kept in the longer run's milestones
    assert [(m["n_timesteps"], m["n_updates"], m["cpu_s"]) for m in longer["milestones"]] == [
        (kept["n_timesteps"], kept["n_updates"], kept["cpu_s"])
    ]


def test_a_run_short_of_min_updates_is_made_again_beside_the_old_one(tmp_path, monkeypatch):
    monkeypatch.setitem(learning_job.SUITES, "tiny", replace(SUITE, min_updates=500))
    monkeypatch.setenv(learning_config.CHECKPOINTS_VAR, str(tmp_path / "cache"))
    monkeypatch.setattr(learning_runs, "run_dir", lambda *job: tmp_path / "runs" / "_".join(map(str, job)))
    folder, cache = tmp_path / "runs" / "tiny_td3_Pendulum-v1_0", checkpoint_dir("tiny", "td3", "Pendulum-v1", 0)
    learning_runs.worker(["tiny"], [0])
    made = json.loads((folder / "result.json").read_text())
    assert made["n_updates"] == 500 and learning_runs.finished("tiny", folder)
    (folder / "result.json").write_text(json.dumps({**made, "n_updates": 490}))  # as l2m2d's resumed runs: 99,990
    assert not learning_runs.finished("tiny", folder)
    with monkeypatch.context() as patch:
        patch.setattr(learning_job.RunCallback, "save_checkpoint", crash_after(1250))
        with pytest.raises(KeyboardInterrupt):
            learning_runs.worker(["tiny"], [0])
    # cut: the old run is untouched, the redo's results and checkpoint are beside the checkpoints
    assert json.loads((folder / "result.json").read_text())["n_updates"] == 490
    assert (cache / "redo" / "test_episodes.csv").is_file() and (cache / "checkpoint" / "state.json").is_file()
    learning_runs.worker(["tiny"], [0])  # resumes the redo and swaps it in
    redone = json.loads((folder / "result.json").read_text())
    assert (
        redone["n_updates"] == 500
        and redone["resumes"] == 1
        and redone["evals"]["results"][:5] == made["evals"]["results"][:5]
    )
    assert not (cache / "redo").exists() and not (cache / "checkpoint").exists()
    assert sorted(p.name for p in folder.parent.iterdir()) == [folder.name]  # no old folder left
    assert (folder / "Pendulum-v1.zip").is_file() and not (folder / "lock").exists()


@pytest.mark.parametrize("option", ["--workers", "--threads"])
def test_worker_and_thread_counts_below_one_are_refused(option, capsys):
    with pytest.raises(SystemExit):
        learning_runs.main(["--suites", "l2m2d", option, "0"])
    assert f"{option} must be >= 1, got 0" in capsys.readouterr().err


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


def test_the_planar_suite_builds_the_papers_configuration_on_the_2d_walker():
    suite = SUITES["l2m2d"]
    assert suite.n_timesteps == 11_000 + 100_000 // 10 * 22 and suite.seeds == (0, 1, 2)
    assert suite.env_kwargs == {"model": "2D", "dynamics": learning_config.L2M_DYNAMICS} and suite.final_episodes == 50
    assert suite.test_every_updates == 500 and suite.final_max_steps == 2500 and suite.min_updates == 100_000
    entry = load_hyperparams("d4td3", "L2MWalkAround-v0")
    env = make_env(entry, "L2MWalkAround-v0", 0, suite)
    try:
        assert env.num_envs == 22 and env.envs[0].unwrapped.model_variant == "2D"
        assert env.envs[0].spec.max_episode_steps == 1000  # training episodes cut at 1000 steps
        model, _ = build_model("d4td3", entry, suite, 0, env)
        assert model.policy.net_arch == [512, 512, 256] and model.gradient_steps == 10 and model.learning_starts == 11_000
        assert model.buffer_size == suite.n_timesteps
        # the yml trains L2M in "auto" (bf16 where native); l2m2d's runs were made in fp32 and the suite pins it (SB3's
        # TD3: no argument)
        assert entry["precision"] == "auto" and model.precision == "fp32"
        td3, td3_kwargs = build_model("td3", load_hyperparams("td3", "L2MWalkAround-v0"), suite, 0, env)
        assert "precision" not in td3_kwargs and type(td3).__name__ == "TD3"
        model, _ = build_model("d4td3", entry, SUITES["l2m_long"], 0, env)  # "auto": bf16 only where native
        native = "bf16" if native_bf16("cpu") else "fp32"
        assert model.precision == "auto" and model.policy.precision == native
        # l2m3d takes each yml's: D4TD3 "auto", D4PG fp32 (its bf16 parity is not established at its defaults)
        d4pg, _ = build_model("d4pg", load_hyperparams("d4pg", "L2MWalkAround-v0"), SUITES["l2m3d"], 0, env)
        assert d4pg.precision == d4pg.policy.precision == "fp32"
        assert build_model("d4td3", entry, SUITES["l2m3d"], 0, env)[0].precision == "auto"
    finally:
        env.close()
    long = SUITES["l2m_long"]
    assert long.n_timesteps == 11_000 + 500_000 * 22 // 10 and long.seeds == (0,) and long.keep_checkpoint
    assert long.min_updates == 300_000
    assert long.algos == ("d4td3",) and long.env_kwargs["model"] == "3D"
    assert learning_runs.jobs(["l2m_long"], [0, 1, 2]) == [("l2m_long", "d4td3", "L2MWalkAround-v0", 0)]


def test_the_ablation_variants_and_bf16_pass_their_kwargs():
    ablation = SUITES["ablation"]
    expected = {
        "d4td3-no_delay": ("policy_delay", 1),
        "d4td3-no_target_noise": ("target_policy_noise", 0.0),
        "d4td3-first_critic": ("actor_critic", "first"),
        "d4td3-no_per": ("prioritized_replay", False),
        "d4td3-1step": ("n_steps", 1),
        "d4pg-twin": ("n_critics", 2),
        "d4pg-delay": ("policy_delay", 2),
        "d4pg-target_noise": ("target_policy_noise", 0.2),
    }
    assert set(ablation.algos) == set(expected) and len({ablation.base_algo(a) for a in ablation.algos}) == 2
    tiny = replace(ablation, envs=("Pendulum-v1",), n_timesteps=2000)
    env = make_env(load_hyperparams("d4td3", "Pendulum-v1"), "Pendulum-v1", 0)
    for label, (key, value) in expected.items():
        base = ablation.base_algo(label)
        model, kwargs = build_model(label, load_hyperparams(base, "Pendulum-v1"), tiny, 0, env)
        assert type(model).__name__ == base.upper() and getattr(model, key) == value, label
        assert model.policy.net_arch == [256, 256]
    assert model.target_noise_clip == 0.5  # d4pg-target_noise
    model, _ = build_model("d4td3-no_per", load_hyperparams("d4td3", "Pendulum-v1"), tiny, 0, env)
    assert not hasattr(model.replay_buffer, "update_priorities")  # alpha and beta0 dropped with prioritized replay
    bf16 = SUITES["mujoco_bf16"]
    model, kwargs = build_model("d4td3-bf16", load_hyperparams("d4td3", "Pendulum-v1"), bf16, 0, env)
    assert model.precision == "bf16" and kwargs["precision"] == "'bf16'" and bf16.envs == ("Hopper-v5",)
    env.close()
    # the existing suites are built as before
    assert SUITES["mujoco"].model_kwargs("d4td3") == {"net_arch": [256, 256]}
    # the l2m suite stays on the dynamics of its first runs; the issue-15 suites and l2m2d's bf16 twin on the default
    assert SUITES["l2m"].env_kwargs == {"dynamics": "mujoco"}
    assert SUITES["l2m2d"].env_kwargs["dynamics"] == SUITES["l2m_long"].env_kwargs["dynamics"] == "osim"
    assert SUITES["l2m2d_bf16"].env_kwargs == SUITES["l2m2d"].env_kwargs


def test_budgets_run_in_order_and_a_lost_checkpoint_goes_on_from_the_tree_with_a_fresh_buffer(tmp_path, monkeypatch):
    """A suite with ``budgets`` (l2m3d: D4TD3 on past the comparison's budget): the worker writes each budget's result,
    the later one keeping the earlier in its milestones; the run's folder holds the latest model without its buffer,
    and when the checkpoint is lost the run goes on from that model, refilling a fresh buffer for learning_starts
    steps before its updates go on (the oracle: the update count)."""
    import torch as th
    from stable_baselines3 import TD3

    suite = replace(SUITE, keep_checkpoint=True, budgets={"td3": (1750,)}, eval_freq=0)
    monkeypatch.setitem(learning_job.SUITES, "tiny", suite)
    monkeypatch.setitem(learning_runs.SUITES, "tiny", suite)
    monkeypatch.setenv(learning_config.CHECKPOINTS_VAR, str(tmp_path / "cache"))
    monkeypatch.setattr(learning_runs, "run_dir", lambda *job: tmp_path / "runs" / "_".join(map(str, job)))
    folder, cache = tmp_path / "runs" / "tiny_td3_Pendulum-v1_0", checkpoint_dir("tiny", "td3", "Pendulum-v1", 0)
    assert suite.budgets_of("td3") == (1500, 1750)
    learning_runs.worker(["tiny"], [0])
    result = json.loads((folder / "result.json").read_text())
    assert (result["n_timesteps"], result["n_updates"]) == (1750, 750) and learning_runs.finished("tiny", folder, 1750)
    assert [(m["n_timesteps"], m["n_updates"]) for m in result["milestones"]] == [(1500, 500)]
    latest = json.loads((folder / "latest" / "state.json").read_text())
    assert latest["timesteps"] == 1750 and (folder / "latest" / "model.zip").stat().st_size > 0
    saved = TD3.load(folder / "latest" / "model.zip", device="cpu")
    assert saved.num_timesteps == 1750 and not (folder / "latest" / "replay_buffer.pkl").exists()
    # the machine is lost: no checkpoint, only the tree; a larger budget goes on from the latest model
    shutil.rmtree(cache)
    more = replace(suite, budgets={"td3": (1750, 3000)})
    monkeypatch.setitem(learning_job.SUITES, "tiny", more)
    monkeypatch.setitem(learning_runs.SUITES, "tiny", more)
    before = th.get_num_threads()
    learning_runs.worker(["tiny"], [0])
    th.set_num_threads(before)
    resumed = json.loads((folder / "result.json").read_text())
    # 1250 steps more: the first 1000 (learning_starts) refill the buffer, the last 250 update (one per step)
    assert resumed["fresh_buffers"] == [1750] and resumed["n_updates"] == 750 + 250 and resumed["timesteps"] == 3000
    assert [m["n_timesteps"] for m in resumed["milestones"]] == [1500, 1750]
