"""The stock RL Zoo CLI, run in subprocesses: the import hook, train/enjoy/record_video/-optimize, the fallback."""

import csv
import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import optuna
import pytest
import yaml

from sb3_d4td3.experiments.runs import COLUMNS, FILENAME
from sb3_d4td3.zoo import convert_d4td3_params, sample_d4pg_params, sample_d4td3_params

ROOT = Path(__file__).resolve().parents[1]
L2M = "L2MWalkAround-v0"
# small nets and buffers on top of the real yml: the paper's entry, scaled down to a few hundred steps
TINY = [
    "n_envs:2",
    "learning_starts:100",
    "buffer_size:2000",
    "batch_size:32",
    "gradient_steps:1",
    "n_quantiles:11",
    "policy_kwargs:dict(net_arch=[32, 32])",
    "callback:[{'sb3_d4td3.experiments.TestEpisodeCallback': {'every_updates': 50}}]",
]


def run(args: list[str], cwd: Path, no_hook: bool = False, timeout: int = 300) -> subprocess.CompletedProcess:
    """Run ``python <args>`` with the venv's interpreter; fail with its output if it fails."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    if no_hook:
        env["SB3_D4TD3_NO_HOOK"] = "1"
    result = subprocess.run([sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert result.returncode == 0, f"{args} failed ({result.returncode}):\n{result.stdout[-3000:]}\n{result.stderr[-5000:]}"
    return result


def probe(code: str, no_hook: bool = False) -> dict:
    """Run ``code`` (which prints one JSON object) in a fresh interpreter and return that object."""
    return json.loads(run(["-c", code], ROOT, no_hook).stdout.strip().splitlines()[-1])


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


def test_stock_cli_lists_the_algorithms():
    console_script = Path(sys.executable).with_name("rl_zoo3")  # `rl_zoo3 train --help`, through the venv's python
    args = [str(console_script), "train", "--help"] if console_script.is_file() else ["-m", "rl_zoo3.train", "--help"]
    assert "ppo_lstm,d4td3,d4pg}" in run(args, ROOT).stdout
    assert "d4td3" not in run(["-m", "rl_zoo3.train", "--help"], ROOT, no_hook=True).stdout


@pytest.fixture(scope="module")
def l2m_logs(tmp_path_factory) -> Path:
    """``rl_zoo3 train`` of d4td3 on L2MWalkAround-v0 with the paper's yml, 2 subprocess workers, 400 steps."""
    cwd = tmp_path_factory.mktemp("zoo")
    conf = str(ROOT / "hyperparams" / "d4td3.yml")
    args = ["-m", "rl_zoo3.train", "--algo", "d4td3", "--env", L2M, "--conf-file", conf, "--vec-env", "subproc"]
    result = run([*args, "-n", "400", "--eval-freq", "-1", "--seed", "0", "-f", "logs", "-params", *TINY], cwd)
    assert "Using 2 environments" in result.stdout
    return cwd


def test_train_saves_the_model_and_the_config(l2m_logs):
    run_dir = l2m_logs / "logs" / "d4td3" / f"{L2M}_1"
    assert (run_dir / f"{L2M}.zip").stat().st_size > 1000
    config = yaml.load((run_dir / L2M / "config.yml").read_text(), Loader=yaml.UnsafeLoader)
    config = dict(config)
    assert config["n_envs"] == 2 and config["n_steps"] == 5 and config["prioritized_replay"] is True
    assert config["replay_buffer_kwargs"] == "dict(alpha=0.6, beta0=0.4)"
    assert config["env_kwargs"] == {"max_episode_steps": 1000}
    # two Monitor files: one per worker
    assert sorted(p.name for p in run_dir.glob("*.monitor.csv")) == ["0.monitor.csv", "1.monitor.csv"]


def test_train_writes_the_experiment1_csv(l2m_logs):
    with open(l2m_logs / "logs" / "d4td3" / f"{L2M}_1" / FILENAME, newline="") as file:
        rows = list(csv.reader(file))
    assert tuple(rows[0]) == COLUMNS
    updates = [int(row[0]) for row in rows[1:]]
    # 400 steps on 2 envs, training from step 100 with 1 update per vec step: 150 updates, a test every 50
    assert updates == [0, 50, 100, 150]
    assert all(1 <= int(row[2]) <= 1000 for row in rows[1:])  # episode lengths within the training limit


def test_enjoy_loads_what_train_saved(l2m_logs):
    args = ["-m", "rl_zoo3.enjoy", "--algo", "d4td3", "--env", L2M, "-f", "logs", "-n", "1000", "--no-render"]
    out = run(args, l2m_logs).stdout
    assert f"Loading logs/d4td3/{L2M}_1/{L2M}.zip" in out and "Episode Reward" in out


def test_record_video(l2m_logs):
    render = "import gymnasium as gym; e = gym.make('L2MWalkAround-v0', render_mode='rgb_array'); e.reset(seed=0); e.render()"
    if subprocess.run([sys.executable, "-c", render], capture_output=True, timeout=120).returncode != 0:
        pytest.skip("no OpenGL for offscreen rendering (MUJOCO_GL=egl/osmesa)")
    args = ["-m", "rl_zoo3.record_video", "--algo", "d4td3", "--env", L2M, "-f", "logs", "-n", "20", "-o", "videos"]
    run(args, l2m_logs)
    assert list((l2m_logs / "videos").glob("*.mp4"))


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


def test_optimize_pendulum_two_trials(tmp_path):
    conf = str(ROOT / "hyperparams" / "d4td3.yml")
    args = ["-m", "rl_zoo3.train", "--algo", "d4td3", "--env", "Pendulum-v1", "--conf-file", conf, "-optimize"]
    args += ["--n-trials", "2", "-n", "300", "--n-evaluations", "1", "--eval-episodes", "1", "--sampler", "random"]
    args += ["--pruner", "none", "--no-optim-plots", "--seed", "0", "-f", "logs", "-params", "learning_starts:200"]
    result = run(args, tmp_path)
    assert "Number of finished trials:  2" in result.stdout
    report = next((tmp_path / "logs" / "d4td3").glob("report_Pendulum-v1_2-trials-300-random-none_*.csv"))
    with open(report, newline="") as file:
        trials = list(csv.DictReader(file))
    assert [t["state"] for t in trials] == ["COMPLETE", "COMPLETE"] and all(float(t["value"]) < 0 for t in trials)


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


def test_fallback_without_the_hook(tmp_path):
    conf = str(ROOT / "hyperparams" / "d4pg.yml")
    tiny = ["learning_starts:100", "buffer_size:1000", "batch_size:32", "policy_kwargs:dict(net_arch=[32])"]
    tiny.append("replay_buffer_class:'NStepPrioritizedReplayBuffer'")  # a name the patch puts in the zoo's eval namespace
    train = ["-m", "sb3_d4td3.zoo", "train", "--algo", "d4pg", "--env", "Pendulum-v1", "--conf-file", conf]
    run([*train, "-n", "250", "--eval-freq", "-1", "-f", "logs", "-params", *tiny], tmp_path, no_hook=True)
    run_dir = tmp_path / "logs" / "d4pg" / "Pendulum-v1_1"
    assert (run_dir / "Pendulum-v1.zip").is_file()
    config = yaml.load((run_dir / "Pendulum-v1" / "config.yml").read_text(), Loader=yaml.UnsafeLoader)
    assert config["replay_buffer_class"] == "NStepPrioritizedReplayBuffer"
    enjoy = ["-m", "sb3_d4td3.zoo", "enjoy", "--algo", "d4pg", "--env", "Pendulum-v1", "-f", "logs", "-n", "210"]
    assert "Episode Reward" in run([*enjoy, "--no-render"], tmp_path, no_hook=True).stdout
    bad = subprocess.run([sys.executable, "-m", "sb3_d4td3.zoo", "fly"], capture_output=True, text=True, timeout=60)
    assert bad.returncode != 0 and "train|enjoy|record_video" in bad.stderr


def test_wheel_installs_the_hook(tmp_path):
    """A regular wheel ships the hook at the root of site-packages and it works there (the venv's install is editable)."""
    src = tmp_path / "src"
    names = ["setup.py", "setup.cfg", "pyproject.toml", "MANIFEST.in", "sb3_d4td3_hook.py", "sb3_d4td3_hook.pth"]
    src.mkdir()
    for name in names:
        shutil.copy(ROOT / name, src / name)
    (src / "README.md").write_text("sb3-d4td3\n")
    shutil.copytree(ROOT / "sb3_d4td3", src / "sb3_d4td3", ignore=shutil.ignore_patterns("__pycache__"))
    pip = ["-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--quiet", "-w", str(tmp_path / "dist"), str(src)]
    run(pip, tmp_path)
    wheel = next((tmp_path / "dist").glob("sb3_d4td3-*.whl"))
    with zipfile.ZipFile(wheel) as archive:
        files = set(archive.namelist())
    assert {"sb3_d4td3_hook.pth", "sb3_d4td3_hook.py", "sb3_d4td3/zoo.py"} <= files
    # a throwaway venv whose site-packages holds the wheel; the project's venv only lends its other packages
    run(["-m", "venv", "--without-pip", str(tmp_path / "venv")], tmp_path)
    site = next((tmp_path / "venv" / "lib").glob("python3*/site-packages"))
    run(["-m", "pip", "install", "--no-deps", "--quiet", "--target", str(site), str(wheel)], tmp_path)
    lent = next(p for p in sys.path if p.endswith("site-packages") and Path(p, "rl_zoo3").is_dir())
    (site / "zz_project_venv.pth").write_text(lent + "\n")  # a plain path line: the editable install's .pth stays unread
    code = (
        "import json, sys; hooked = 'sb3_d4td3_hook' in sys.modules; import gymnasium, rl_zoo3.utils, sb3_d4td3;"
        "print(json.dumps([hooked, sb3_d4td3.__file__, 'L2MWalkAround-v0' in gymnasium.registry,"
        " 'd4td3' in rl_zoo3.utils.ALGOS]))"
    )
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    python = str(tmp_path / "venv" / "bin" / "python")
    out = subprocess.run([python, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    hooked, package_file, env_registered, algo_registered = json.loads(out.stdout.strip().splitlines()[-1])
    assert hooked and package_file.startswith(str(site)) and env_registered and algo_registered
