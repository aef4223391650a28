"""The stock RL Zoo CLI, run in subprocesses: the import hook, the commands exactly as written, the defaults, the fallback."""

import csv
import importlib.resources
import json
import os
import re
import shutil
import subprocess
import sys
import tarfile
import zipfile
from pathlib import Path

import numpy as np
import optuna
import pytest
import rl_zoo3
import yaml
import zoo_probe

from sb3_d4td3.experiments.runs import COLUMNS, FILENAME
from sb3_d4td3.zoo import (
    convert_d4td3_params,
    default_config,
    default_vec_env_type,
    is_own_env,
    sample_d4pg_params,
    sample_d4td3_params,
    subproc_for_several,
)

ROOT = Path(__file__).resolve().parents[1]
L2M = "L2MWalkAround-v0"
ZOO = Path(sys.executable).parent / "rl_zoo3"  # the venv's console script: the command as a user types it
PACKAGE_YML = importlib.resources.files("sb3_d4td3") / "hyperparams"
ZOO_YML = Path(rl_zoo3.__file__).parent / "hyperparams"
# Small nets and buffers on top of the package's yml: the paper's entry, scaled down to a few hundred steps.
# The callbacks are the yml's TestEpisodeCallback (here every 50 updates) and zoo_probe's record of the vec env.
TINY = {
    "n_envs": "2",
    "learning_starts": "100",
    "buffer_size": "2000",
    "batch_size": "32",
    "gradient_steps": "1",
    "policy_kwargs": "dict(net_arch=[32, 32])",
    "callback": "[{'sb3_d4td3.experiments.TestEpisodeCallback': {'every_updates': 50}}, 'zoo_probe.VecEnvProbe']",
}


def params(overrides: dict[str, str]) -> list[str]:
    """``-params key:value ...`` for ``rl_zoo3 train``."""
    return ["-params", *(f"{key}:{value}" for key, value in overrides.items())]


def evaluated(overrides: dict[str, str]) -> dict:
    """The values the zoo makes of ``-params`` (it ``eval()``s each one)."""
    return {key: eval(value) for key, value in overrides.items()}


def run(args: list[str], cwd: Path, no_hook: bool = False, timeout: int = 300) -> subprocess.CompletedProcess:
    """Run ``python <args>`` with the venv's interpreter; fail with its output if it fails."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    if no_hook:
        env["SB3_D4TD3_NO_HOOK"] = "1"
    result = subprocess.run([sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert result.returncode == 0, f"{args} failed ({result.returncode}):\n{result.stdout[-3000:]}\n{result.stderr[-5000:]}"
    return result


def run_zoo(args: list[str], cwd: Path, timeout: int = 300) -> tuple[str, int]:
    """Run ``rl_zoo3 <args>`` (the console script, no wrapper process); return its stdout and its process id.

    ``tests/`` is on ``PYTHONPATH`` so that ``-params callback:[...'zoo_probe.VecEnvProbe']`` imports.
    """
    python_path = os.pathsep.join(filter(None, [str(ROOT / "tests"), os.environ.get("PYTHONPATH")]))
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "PYTHONPATH": python_path}
    pipes = {"stdout": subprocess.PIPE, "stderr": subprocess.PIPE, "text": True}
    with subprocess.Popen([str(ZOO), *args], cwd=cwd, env=env, **pipes) as proc:
        try:
            stdout, stderr = proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            raise
    assert proc.returncode == 0, f"rl_zoo3 {args} failed ({proc.returncode}):\n{stdout[-3000:]}\n{stderr[-5000:]}"
    return stdout, proc.pid


def probe(code: str, no_hook: bool = False, cwd: Path = ROOT) -> dict | list:
    """Run ``code`` (which prints one JSON value last) in a fresh interpreter and return that value."""
    return json.loads(run(["-c", code], cwd, no_hook).stdout.strip().splitlines()[-1])


def load_yml(path: Path) -> dict:
    """A yml the zoo wrote (``config.yml``, ``args.yml``: OrderedDicts, hence the unsafe loader) as a dict."""
    return dict(yaml.load(path.read_text(), Loader=yaml.UnsafeLoader))


def package_entry(algo: str) -> dict:
    """The package's ``L2MWalkAround-v0`` entry for ``algo``."""
    return yaml.safe_load((PACKAGE_YML / f"{algo}.yml").read_text())[L2M]


def check_l2m_run(run_dir: Path, stdout: str, pid: int, algo: str, overrides: dict[str, str]) -> dict:
    """What every plain ``rl_zoo3 train --algo <algo> --env L2MWalkAround-v0`` must have done; returns its config.

    The hyperparameters are the package yml's entry, with only the ``-params`` changed; the run used
    ``--vec-env subproc``, i.e. ``SafeSubprocVecEnv`` with one live worker process per env, none of them the
    main process; its Experiment-1 CSV exists.
    """
    assert f"Loading hyperparameters from: {PACKAGE_YML / f'{algo}.yml'}" in stdout
    config = load_yml(run_dir / L2M / "config.yml")
    assert config == {**package_entry(algo), **evaluated(overrides)}
    args = load_yml(run_dir / L2M / "args.yml")
    assert args["conf_file"] is None and args["vec_env"] == "subproc"  # what the run used, not the parser's None
    vec_env = json.loads((run_dir / zoo_probe.FILENAME).read_text())
    n_envs = int(overrides["n_envs"])
    assert vec_env["class"] == "SafeSubprocVecEnv" and vec_env["num_envs"] == n_envs and vec_env["main_pid"] == pid
    assert len(set(vec_env["worker_pids"])) == n_envs and pid not in vec_env["worker_pids"]
    assert sorted(p.name for p in run_dir.glob("*.monitor.csv")) == [f"{i}.monitor.csv" for i in range(n_envs)]
    assert (run_dir / f"{L2M}.zip").stat().st_size > 1000 and (run_dir / FILENAME).is_file()
    return config


def test_hook_costs_nothing_at_start():
    state = probe(
        "import json, sys; print(json.dumps({'modules': sorted(sys.modules),"
        " 'finders': [type(f).__name__ for f in sys.meta_path]}))"
    )
    assert "sb3_d4td3_hook" in state["modules"] and "_HookFinder" in state["finders"]
    heavy = {"torch", "numpy", "gymnasium", "rl_zoo3", "sb3_d4td3", "stable_baselines3", "typing"}
    assert heavy.isdisjoint(state["modules"])


def test_gymnasium_knows_the_env_without_import():
    code = "import json, sys, gymnasium as gym; print(json.dumps({'ids': [k for k in gym.registry if 'L2M' in k],"
    code += " 'torch': 'torch' in sys.modules}))"
    assert probe(code) == {"ids": [L2M], "torch": False}
    assert probe(code, no_hook=True)["ids"] == []  # it is the hook that registers it


def test_zoo_modules_are_patched_on_import():
    code = (
        "import json, rl_zoo3.exp_manager as em, rl_zoo3.hyperparams_opt as ho, rl_zoo3.utils as u;"
        "print(json.dumps({'algos': [k for k in u.ALGOS if k.startswith('d4')], 'classes': [u.ALGOS[k].__name__ for k in"
        " ('d4td3', 'd4pg')], 'samplers': [k for k in ho.HYPERPARAMS_SAMPLER if k.startswith('d4')],"
        " 'converters': [k for k in ho.HYPERPARAMS_CONVERTER if k.startswith('d4')],"
        " 'vec_env': [em.SubprocVecEnv.__name__, u.SubprocVecEnv.__name__],"
        " 'buffer': em.NStepPrioritizedReplayBuffer.__name__}))"
    )
    assert probe(code) == {
        "algos": ["d4td3", "d4pg"],
        "classes": ["D4TD3", "D4PG"],
        "samplers": ["d4td3", "d4pg"],
        "converters": ["d4td3", "d4pg"],
        "vec_env": ["SafeSubprocVecEnv", "SafeSubprocVecEnv"],
        "buffer": "NStepPrioritizedReplayBuffer",
    }


@pytest.mark.slow
def test_stock_cli_lists_the_algorithms_and_the_vec_env_default():
    """Under the console script and under ``python -m rl_zoo3.train`` (whose __main__ the hook never sees loading)."""
    note = "(default: subproc for sb3-d4td3's envs, else dummy)"
    help_text = run_zoo(["train", "--help"], ROOT)[0]
    assert "ppo_lstm,d4td3,d4pg}" in help_text and note in " ".join(help_text.split())
    assert note in " ".join(run(["-m", "rl_zoo3.train", "--help"], ROOT).stdout.split())
    unhooked = run(["-m", "rl_zoo3.train", "--help"], ROOT, no_hook=True).stdout
    assert "d4td3" not in unhooked and "default: subproc" not in unhooked


def test_own_envs_and_default_files():
    assert is_own_env(L2M) and not is_own_env("Pendulum-v1") and not is_own_env("NoSuchEnv-v0")
    assert [default_vec_env_type(env_id) for env_id in (L2M, "Pendulum-v1")] == ["subproc", "dummy"]
    for algo in ("d4td3", "d4pg", "td3", "tqc"):
        assert default_config(algo, L2M) == str(PACKAGE_YML / f"{algo}.yml")
    assert default_config("d4pg", "Pendulum-v1") == str(PACKAGE_YML / "d4pg.yml")  # no zoo yml for our algorithms
    # the zoo's algorithms on the zoo's envs, and algorithms the package has no yml for, keep the zoo's file
    assert default_config("td3", "Pendulum-v1") is None and default_config("tqc", "Pendulum-v1") is None
    assert default_config("sac", L2M) is None
    tqc_entries = yaml.safe_load((PACKAGE_YML / "tqc.yml").read_text())
    assert list(tqc_entries) == [L2M]
    one = subproc_for_several([lambda: __import__("gymnasium").make("Pendulum-v1")])
    assert type(one).__name__ == "DummyVecEnv"  # one env (evaluation, test episodes) stays in the main process
    one.close()


def test_defaults_and_explicit_flags_reach_the_experiment_manager(tmp_path):
    """The real ``rl_zoo3.train`` parser and ``ExperimentManager``, stopped before any env or model is built."""
    custom = tmp_path / "custom.yml"
    custom.write_text(f"{L2M}:\n  n_timesteps: 10\n  policy: 'MlpPolicy'\n")
    cases = [
        ("d4td3", L2M, []),
        ("d4td3", L2M, ["--vec-env", "dummy"]),
        ("d4td3", L2M, ["--vec-env", "subproc"]),
        ("d4td3", L2M, ["--conf-file", str(custom)]),
        ("d4pg", L2M, []),
        ("td3", L2M, []),
        ("tqc", L2M, ["-params", "n_envs:3"]),
        ("d4pg", "Pendulum-v1", []),
        ("td3", "Pendulum-v1", []),
        ("tqc", "Pendulum-v1", []),
        ("td3", "Pendulum-v1", ["--vec-env", "subproc"]),
    ]
    code = f"""
import json, sys
import rl_zoo3.train
from rl_zoo3.exp_manager import ExperimentManager

class Stop(Exception):
    pass

def setup_experiment(self):
    raise Stop(json.dumps([self.config, self.vec_env_class.__name__, self.args.vec_env]))

ExperimentManager.setup_experiment = setup_experiment
seen = []
for algo, env_id, extra in {cases!r}:
    sys.argv = ["rl_zoo3", "--algo", algo, "--env", env_id, "--seed", "0", *extra]
    try:
        rl_zoo3.train.train()
    except Stop as stop:
        seen.append(json.loads(str(stop)))
print(json.dumps(seen))
"""
    ours = {algo: str(PACKAGE_YML / f"{algo}.yml") for algo in ("d4td3", "d4pg", "td3", "tqc")}
    default = "subproc_for_several"  # SafeSubprocVecEnv workers for several envs (see test_own_envs_and_default_files)
    assert probe(code, cwd=tmp_path) == [
        [ours["d4td3"], default, "subproc"],
        [ours["d4td3"], "DummyVecEnv", "dummy"],
        [ours["d4td3"], "SafeSubprocVecEnv", "subproc"],  # explicit: the zoo's meaning, every env in a worker
        [str(custom), default, "subproc"],
        [ours["d4pg"], default, "subproc"],
        [ours["td3"], default, "subproc"],
        [ours["tqc"], default, "subproc"],
        [ours["d4pg"], "DummyVecEnv", "dummy"],
        [str(ZOO_YML / "td3.yml"), "DummyVecEnv", "dummy"],  # the stock zoo runs, untouched
        [str(ZOO_YML / "tqc.yml"), "DummyVecEnv", "dummy"],
        [str(ZOO_YML / "td3.yml"), "SafeSubprocVecEnv", "subproc"],
    ]


@pytest.fixture(scope="module")
def l2m_logs(tmp_path_factory) -> Path:
    """``rl_zoo3 train --algo d4td3 --env L2MWalkAround-v0``, as written, in an empty folder; 400 steps on 2 envs."""
    cwd = tmp_path_factory.mktemp("zoo")
    stdout, pid = run_zoo(["train", "--algo", "d4td3", "--env", L2M, "-n", "400", *params(TINY)], cwd)
    (cwd / "train_stdout.txt").write_text(stdout)
    (cwd / "train_pid.txt").write_text(str(pid))
    return cwd


@pytest.mark.slow
@pytest.mark.smoke
def test_train_as_written_d4td3(l2m_logs):
    run_dir = l2m_logs / "logs" / "d4td3" / f"{L2M}_1"
    stdout, pid = (l2m_logs / "train_stdout.txt").read_text(), int((l2m_logs / "train_pid.txt").read_text())
    config = check_l2m_run(run_dir, stdout, pid, "d4td3", TINY)
    # the paper's D4TD3, as the yml has it
    assert config["n_quantiles"] == 101 and config["n_steps"] == 5 and config["prioritized_replay"] is True
    assert config["replay_buffer_kwargs"] == "dict(alpha=0.6, beta0=0.4)" and config["twin_reduction"] == "lower_mean"
    assert config["env_kwargs"] == {"max_episode_steps": 1000} and config["n_timesteps"] == 2211000
    # bf16 where the CPU multiplies it natively: parity with fp32 at half the CPU time per update (learning_l2m2d_bf16.md)
    assert config["precision"] == "auto"


@pytest.mark.slow
def test_train_writes_the_experiment1_csv(l2m_logs):
    with open(l2m_logs / "logs" / "d4td3" / f"{L2M}_1" / FILENAME, newline="") as file:
        rows = list(csv.reader(file))
    assert tuple(rows[0]) == COLUMNS
    updates = [int(row[0]) for row in rows[1:]]
    # 400 steps on 2 envs, training from step 100 with 1 update per vec step: 150 updates, a test every 50
    assert updates == [0, 50, 100, 150]
    assert all(1 <= int(row[2]) <= 1000 for row in rows[1:])  # episode lengths within the training limit


@pytest.mark.slow
def test_enjoy_loads_what_train_saved(l2m_logs):
    out = run_zoo(["enjoy", "--algo", "d4td3", "--env", L2M, "-f", "logs", "-n", "1000", "--no-render"], l2m_logs)[0]
    assert f"Loading logs/d4td3/{L2M}_1/{L2M}.zip" in out and "Episode Reward" in out
    lengths = [int(line.split()[-1]) for line in out.splitlines() if line.startswith("Episode Length")]
    assert lengths and all(1 <= n <= 1000 for n in lengths)


@pytest.mark.slow
def test_record_video(l2m_logs):
    render = "import gymnasium as gym; e = gym.make('L2MWalkAround-v0', render_mode='rgb_array'); e.reset(seed=0); e.render()"
    if subprocess.run([sys.executable, "-c", render], capture_output=True, timeout=120).returncode != 0:
        pytest.skip("no OpenGL for offscreen rendering (MUJOCO_GL=egl/osmesa)")
    args = ["-m", "rl_zoo3.record_video", "--algo", "d4td3", "--env", L2M, "-f", "logs", "-n", "20", "-o", "videos"]
    run(args, l2m_logs)
    assert list((l2m_logs / "videos").glob("*.mp4"))


@pytest.mark.slow
def test_experiment2_table_on_two_episodes(l2m_logs):
    args = ["-m", "sb3_d4td3.experiments", "evaluate", "-f", "logs", "--env", L2M, "-n", "2", "--max-steps", "2500"]
    result = run(args, l2m_logs)
    assert "| algorithm | runs | episodes | reward mean | reward std | steps mean | steps std |" in result.stdout
    assert "| d4td3 | 1 | 2 |" in result.stdout
    assert "episodes" in result.stderr  # the progress bar
    summary = json.loads((l2m_logs / "logs" / f"evaluation_{L2M}.json").read_text())
    steps = summary["results"]["d4td3"]["steps"]
    assert len(steps) == 1 and len(steps[0]) == 2 and all(1 <= s <= 2500 for s in steps[0])
    assert (l2m_logs / "logs" / f"evaluation_{L2M}.md").read_text() in result.stdout


# What makes each algorithm's run its own: keys of its yml entry that the others do not share.
OWN_KEYS = {
    "d4pg": {"n_critics": 1, "policy_delay": 1, "n_quantiles": 101, "prioritized_replay": True},
    "td3": {"noise_type": "normal", "noise_std": 0.2, "policy_delay": 2, "target_noise_clip": 0.5},
    "tqc": {"top_quantiles_to_drop_per_net": 2, "ent_coef": "auto"},
}


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["d4pg", "td3", "tqc"])
def test_train_as_written_peers(algo, tmp_path):
    """``rl_zoo3 train --algo <algo> --env L2MWalkAround-v0`` in an empty folder: the package yml, subprocess workers."""
    overrides = {**TINY, "callback": TINY["callback"].replace("50", "500")}  # the yml's test frequency
    if algo == "tqc":
        del overrides["policy_kwargs"]  # keeps the yml's nets, quantiles and critics: 100 updates take a second
    stdout, pid = run_zoo(["train", "--algo", algo, "--env", L2M, "-n", "300", *params(overrides)], tmp_path)
    run_dir = tmp_path / "logs" / algo / f"{L2M}_1"
    config = check_l2m_run(run_dir, stdout, pid, algo, overrides)
    assert OWN_KEYS[algo].items() <= config.items()
    if algo == "tqc":
        assert config["policy_kwargs"] == "dict(net_arch=[512, 512, 256], n_quantiles=25, n_critics=2)"
    with open(run_dir / FILENAME, newline="") as file:
        assert [int(row["updates"]) for row in csv.DictReader(file)] == [0]  # 100 updates: only the first test


@pytest.mark.slow
def test_explicit_conf_file_and_vec_env_win(tmp_path):
    """``--conf-file`` replaces the package yml and ``--vec-env dummy`` keeps every env in the main process."""
    custom = tmp_path / "conf" / "mine.yml"
    custom.parent.mkdir()
    entry = {
        "n_envs": 2,
        "n_timesteps": 1000,
        "policy": "MlpPolicy",
        "policy_kwargs": "dict(net_arch=[16])",
        "learning_starts": 100,
        "buffer_size": 500,
        "batch_size": 16,
        "n_quantiles": 5,
        "learning_rate": 0.00123,
    }
    custom.write_text(yaml.safe_dump({L2M: entry}))
    work = tmp_path / "work"
    work.mkdir()
    overrides = {"callback": "['zoo_probe.VecEnvProbe']"}
    args = ["train", "--algo", "d4pg", "--env", L2M, "--conf-file", str(custom), "--vec-env", "dummy", "-n", "200"]
    stdout, pid = run_zoo([*args, *params(overrides)], work)
    assert f"Loading hyperparameters from: {custom}" in stdout
    run_dir = work / "logs" / "d4pg" / f"{L2M}_1"
    assert load_yml(run_dir / L2M / "config.yml") == {**entry, **evaluated(overrides)}
    assert load_yml(run_dir / L2M / "args.yml")["vec_env"] == "dummy"
    vec_env = json.loads((run_dir / zoo_probe.FILENAME).read_text())
    assert vec_env == {"class": "DummyVecEnv", "num_envs": 2, "main_pid": pid, "worker_pids": []}


@pytest.mark.slow
def test_make_train_uses_the_package_yml(tmp_path, capsys):
    """``python -m sb3_d4td3.train`` (``make train``) from an empty folder, scaled down."""
    overrides = {key: TINY[key] for key in ("n_envs", "learning_starts", "buffer_size", "batch_size", "policy_kwargs")}
    result = run(["-m", "sb3_d4td3.train", "-n", "300", *params(overrides)], tmp_path)
    assert f"Loading hyperparameters from: {PACKAGE_YML / 'd4td3.yml'}" in result.stdout
    assert "--conf-file" not in result.stdout  # the command it prints is the plain one
    assert f"Model saved to logs/d4td3/{L2M}_1/{L2M}.zip" in result.stdout
    assert (tmp_path / "logs" / "d4td3" / f"{L2M}_1" / f"{L2M}.zip").is_file()
    assert load_yml(tmp_path / "logs" / "d4td3" / f"{L2M}_1" / L2M / "args.yml")["vec_env"] == "subproc"
    from sb3_d4td3.train import main

    with pytest.raises(SystemExit):
        main(["--conf-file", str(tmp_path / "missing.yml")])
    assert "missing.yml not found" in capsys.readouterr().err


@pytest.mark.slow
def test_optimize_pendulum_two_trials(tmp_path):
    args = ["-m", "rl_zoo3.train", "--algo", "d4td3", "--env", "Pendulum-v1", "-optimize"]  # the package's d4td3.yml
    args += ["--n-trials", "2", "-n", "300", "--n-evaluations", "1", "--eval-episodes", "1", "--sampler", "random"]
    args += ["--pruner", "none", "--no-optim-plots", "--seed", "0", "-f", "logs", "-params", "learning_starts:200"]
    args += ["--optimization-log-path", "trials"]
    result = run(args, tmp_path)
    assert f"Loading hyperparameters from: {PACKAGE_YML / 'd4td3.yml'}" in result.stdout
    assert "Number of finished trials:  2" in result.stdout
    report = next((tmp_path / "logs" / "d4td3").glob("report_Pendulum-v1_2-trials-300-random-none_*.csv"))
    with open(report, newline="") as file:
        trials = list(csv.DictReader(file))
    assert [t["state"] for t in trials] == ["COMPLETE", "COMPLETE"]
    for number, trial in enumerate(trials):
        # the value Optuna ranked is the mean return of the trial's own evaluation, as the zoo's log recorded it
        evaluations = np.load(tmp_path / "trials" / f"trial_{number}" / "evaluations.npz")
        assert float(trial["value"]) == pytest.approx(float(evaluations["results"][-1].mean()))
        assert (tmp_path / "trials" / f"trial_{number}" / "best_model.zip").is_file()
    assert trials[0]["params_learning_rate"] != trials[1]["params_learning_rate"]  # two sampled configurations


@pytest.mark.parametrize(("sampler", "td3_parts"), [(sample_d4td3_params, True), (sample_d4pg_params, False)])
def test_samplers_build_valid_models_and_match_their_converter(sampler, td3_parts):
    from sb3_d4td3 import D4TD3

    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    for _ in range(5):
        trial = study.ask()
        kwargs = sampler(trial, 1, 1, {})
        assert convert_d4td3_params(trial.params) == kwargs  # what `--trial-id` reloads is what was trained
        assert ("policy_delay" in kwargs) == td3_parts and kwargs["action_noise"] is None
        model = D4TD3("MlpPolicy", "Pendulum-v1", buffer_size=1000, **kwargs)
        assert (
            model.replay_buffer.n_steps == kwargs["n_steps"]
            and model.replay_buffer.alpha == kwargs["replay_buffer_kwargs"]["alpha"]
        )
        study.tell(trial, 0.0)


@pytest.mark.slow
def test_fallback_without_the_hook(tmp_path):
    tiny = ["learning_starts:100", "buffer_size:1000", "batch_size:32", "policy_kwargs:dict(net_arch=[32])"]
    tiny.append("replay_buffer_class:'NStepPrioritizedReplayBuffer'")  # a name the patch puts in the zoo's eval namespace
    train = ["-m", "sb3_d4td3.zoo", "train", "--algo", "d4pg", "--env", "Pendulum-v1"]
    result = run([*train, "-n", "250", "--eval-freq", "-1", "-f", "logs", "-params", *tiny], tmp_path, no_hook=True)
    assert f"Loading hyperparameters from: {PACKAGE_YML / 'd4pg.yml'}" in result.stdout
    run_dir = tmp_path / "logs" / "d4pg" / "Pendulum-v1_1"
    assert (run_dir / "Pendulum-v1.zip").is_file()
    config = load_yml(run_dir / "Pendulum-v1" / "config.yml")
    assert config["replay_buffer_class"] == "NStepPrioritizedReplayBuffer"
    enjoy = ["-m", "sb3_d4td3.zoo", "enjoy", "--algo", "d4pg", "--env", "Pendulum-v1", "-f", "logs", "-n", "210"]
    assert "Episode Reward" in run([*enjoy, "--no-render"], tmp_path, no_hook=True).stdout
    # the fallback's train command has the same defaults on L2M (stopped before any env is built)
    code = (
        "import json, rl_zoo3.exp_manager as em, sb3_d4td3.zoo as zoo\n"
        "def stop(self):\n    print(json.dumps([self.config, self.vec_env_class.__name__]))\n    raise SystemExit(0)\n"
        "em.ExperimentManager.setup_experiment = stop\n"
        f"zoo.main(['train', '--algo', 'd4td3', '--env', '{L2M}'])"
    )
    assert probe(code, no_hook=True, cwd=tmp_path) == [str(PACKAGE_YML / "d4td3.yml"), "subproc_for_several"]
    bad = subprocess.run([sys.executable, "-m", "sb3_d4td3.zoo", "fly"], capture_output=True, text=True, timeout=60)
    assert bad.returncode != 0 and "train|enjoy|record_video" in bad.stderr


def stage_source(tmp_path: Path, ignore: tuple[str, ...] = ("__pycache__", "*.so")) -> Path:
    """What the package is built from (the build files, a stand-in README, ``sb3_d4td3/`` without ``ignore``), copied
    into ``tmp_path / "src"``: a build there leaves the checkout alone."""
    src = tmp_path / "src"
    src.mkdir()
    for name in ["setup.py", "setup.cfg", "pyproject.toml", "MANIFEST.in", "sb3_d4td3_hook.py", "sb3_d4td3_hook.pth"]:
        shutil.copy(ROOT / name, src / name)
    (src / "README.md").write_text("sb3-d4td3\n")
    shutil.copytree(ROOT / "sb3_d4td3", src / "sb3_d4td3", ignore=shutil.ignore_patterns(*ignore))
    return src


def test_sdist_ships_every_kernel_source_and_header(tmp_path):
    """An install from the sdist compiles the same kernels: each ``csrc`` file and each header it includes is in it."""
    src = stage_source(tmp_path)
    run(["setup.py", "-q", "sdist", "-d", str(tmp_path / "dist")], src)
    with tarfile.open(next((tmp_path / "dist").glob("sb3_d4td3-*.tar.gz"))) as archive:
        shipped = {name.split("/", 1)[1] for name in archive.getnames() if "/" in name}
    sources = sorted(ROOT.glob("sb3_d4td3/**/csrc/*.c"))
    assert len(sources) >= 4
    for source in sources:
        headers = re.findall(r'^#include "([^"]+)"', source.read_text(), flags=re.MULTILINE)
        needed = [source, *(source.parent / header for header in headers)]
        assert {str(path.relative_to(ROOT)) for path in needed} <= shipped, source.name


@pytest.mark.slow
def test_wheel_installs_the_hook(tmp_path):
    """A regular wheel ships the hook at the root of site-packages and it works there (the venv's install is editable)."""
    src = stage_source(tmp_path, ignore=("__pycache__",))
    pip = ["-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--quiet", "-w", str(tmp_path / "dist"), str(src)]
    run(pip, tmp_path)
    wheel = next((tmp_path / "dist").glob("sb3_d4td3-*.whl"))
    with zipfile.ZipFile(wheel) as archive:
        files = set(archive.namelist())
    assert {"sb3_d4td3_hook.pth", "sb3_d4td3_hook.py", "sb3_d4td3/zoo.py"} <= files
    assert {f"sb3_d4td3/hyperparams/{algo}.yml" for algo in ("d4td3", "d4pg", "td3", "tqc")} <= files  # package_data
    # a throwaway venv whose site-packages holds the wheel; the project's venv only lends its other packages
    run(["-m", "venv", "--without-pip", str(tmp_path / "venv")], tmp_path)
    site = next((tmp_path / "venv" / "lib").glob("python3*/site-packages"))
    run(["-m", "pip", "install", "--no-deps", "--quiet", "--target", str(site), str(wheel)], tmp_path)
    lent = next(p for p in sys.path if p.endswith("site-packages") and Path(p, "rl_zoo3").is_dir())
    (site / "zz_project_venv.pth").write_text(lent + "\n")  # a plain path line: the editable install's .pth stays unread
    code = (
        "import json, sys; hooked = 'sb3_d4td3_hook' in sys.modules; import gymnasium, rl_zoo3.utils, sb3_d4td3;"
        "import sb3_d4td3.zoo as zoo; print(json.dumps([hooked, sb3_d4td3.__file__, 'L2MWalkAround-v0' in gymnasium.registry,"
        " 'd4td3' in rl_zoo3.utils.ALGOS, zoo.default_config('d4td3', 'L2MWalkAround-v0')]))"
    )
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    python = str(tmp_path / "venv" / "bin" / "python")
    out = subprocess.run([python, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    hooked, package_file, env_registered, algo_registered, config = json.loads(out.stdout.strip().splitlines()[-1])
    assert hooked and package_file.startswith(str(site)) and env_registered and algo_registered
    assert config == str(site / "sb3_d4td3" / "hyperparams" / "d4td3.yml")  # the wheel's own yml, not the repository's
