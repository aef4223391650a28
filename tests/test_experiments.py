"""Experiment 1 (test-episode callback, learning-curve plot) and Experiment 2 (fixed-seed evaluation table)."""

import csv
import json
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import TD3
from stable_baselines3.common.noise import NormalActionNoise

from sb3_d4td3.experiments.callback import TestEpisodeCallback
from sb3_d4td3.experiments.evaluate import evaluate_runs, format_table
from sb3_d4td3.experiments.plot import load_learning_curves, mean_band, plot_learning_curves
from sb3_d4td3.experiments.runs import COLUMNS, FILENAME, find_runs


def rollout(model, env_id: str, seed: int, max_steps: int) -> tuple[float, int]:
    """Reference: a deterministic episode written out by hand."""
    env = gym.make(env_id, max_episode_steps=max_steps)
    obs, _ = env.reset(seed=seed)
    total, steps, done = 0.0, 0, False
    while not done:
        action, _ = model.predict(obs, deterministic=True)
        obs, reward, terminated, truncated, _ = env.step(action)
        total, steps, done = total + float(reward), steps + 1, terminated or truncated
    return total, steps


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """TD3 on Pendulum with loud exploration noise, 3 updates per step, a test every 50 updates."""
    log_dir = tmp_path_factory.mktemp("exp1")
    env = gym.make("Pendulum-v1")
    noise = NormalActionNoise(np.zeros(1), np.ones(1))  # must not reach the test episodes
    kwargs = {"learning_starts": 100, "gradient_steps": 3, "policy_kwargs": {"net_arch": [64, 64]}}
    model = TD3("MlpPolicy", env, action_noise=noise, seed=0, **kwargs)
    callback = TestEpisodeCallback(every_updates=50, env_id="Pendulum-v1", log_dir=str(log_dir), seed=10)
    model.learn(160, callback=callback)
    return model, callback, log_dir


def test_callback_writes_a_test_every_k_updates(trained):
    model, callback, log_dir = trained
    with open(log_dir / FILENAME, newline="") as file:
        rows = list(csv.reader(file))
    assert tuple(rows[0]) == COLUMNS
    # step t sees 3 * (t - 101) updates: a test at step 1, then at the first step past each multiple of 50
    assert [int(row[0]) for row in rows[1:]] == [0, 51, 102, 150]
    assert [int(row[3]) for row in rows[1:]] == [1, 118, 135, 151]
    assert [int(row[2]) for row in rows[1:]] == [200] * 4  # Pendulum's 200-step episodes
    assert model._n_updates == 180 and callback.n_tests == 4  # no multiple of 50 passed in the last 30 updates


def test_continued_training_goes_on_after_the_last_test(trained, tmp_path):
    model, _, log_dir = trained
    (tmp_path / FILENAME).write_bytes((log_dir / FILENAME).read_bytes())
    model.save(tmp_path / "model")
    resumed = TD3.load(tmp_path / "model", env=gym.make("Pendulum-v1"))  # 160 steps, 180 updates, 4 tests
    callback = TestEpisodeCallback(every_updates=50, env_id="Pendulum-v1", log_dir=str(tmp_path), seed=10)
    resumed.learn(60, callback=callback, reset_num_timesteps=False)
    with open(tmp_path / FILENAME, newline="") as file:
        rows = list(csv.reader(file))[1:]
    # no second test at 180 updates: the next is the first step past 200, then past 250, 300, 350
    assert [int(row[0]) for row in rows] == [0, 51, 102, 150, 201, 252, 300, 351]
    assert callback.n_tests == 8  # seeds go on from 10 + 4


def test_test_episodes_are_deterministic_and_correct(trained):
    model, callback, _ = trained
    callback.test_env = callback._make_test_env()
    n_tests = callback.n_tests
    reward, steps = callback.play_episode()  # seeded with seed + n_tests, without exploration noise
    assert (reward, steps) == pytest.approx(rollout(model, "Pendulum-v1", 10 + n_tests, 200))
    callback.test_env.close()


def test_callback_rejects_bad_arguments():
    for bad in (0, -5, 2.5, True):
        with pytest.raises(ValueError, match="every_updates"):
            TestEpisodeCallback(every_updates=bad)
    with pytest.raises(ValueError, match="max_steps"):
        TestEpisodeCallback(max_steps=0)
    with pytest.raises(ValueError, match="env_id"):
        TestEpisodeCallback(env=gym.make("Pendulum-v1"), env_id="Pendulum-v1")


def write_curve(folder, algo, run_id, rows):
    run = folder / algo / f"Pendulum-v1_{run_id}"
    run.mkdir(parents=True)
    with open(run / FILENAME, "w", newline="") as file:
        csv.writer(file).writerows([COLUMNS, *rows])


def test_mean_band_and_plot(tmp_path):
    rng = np.random.default_rng(0)
    rewards = {algo: rng.normal(size=(3, 5)) for algo in ("d4td3", "td3")}
    for algo, values in rewards.items():
        for seed in range(3):  # runs tested at slightly different update counts: interpolated onto the shared x
            write_curve(tmp_path, algo, seed + 1, [(500 * i, values[seed, i], 100, 10 * i) for i in range(5)])
    curves = load_learning_curves(tmp_path, "Pendulum-v1")
    assert sorted(curves) == ["d4td3", "td3"] and all(len(runs) == 3 for runs in curves.values())
    grid, mean, std = mean_band(curves["td3"])
    np.testing.assert_array_equal(grid, [0, 500, 1000, 1500, 2000])
    np.testing.assert_allclose(mean, rewards["td3"].mean(axis=0))
    np.testing.assert_allclose(std, rewards["td3"].std(axis=0))
    # a run tested at other x values is interpolated linearly
    shifted = np.array([[0.0, 0.0], [1000.0, 10.0]])
    _, mean2, _ = mean_band([np.array([[0.0, 2.0], [500.0, 2.0], [1000.0, 2.0]]), shifted])
    np.testing.assert_allclose(mean2, [1.0, 3.5, 6.0])
    path = plot_learning_curves(tmp_path, "Pendulum-v1", output=tmp_path / "curve.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 10_000
    with pytest.raises(ValueError, match="algos"):
        load_learning_curves(tmp_path, "Pendulum-v1", ["sac"])
    with pytest.raises(ValueError, match="folder"):
        find_runs(tmp_path / "missing", "Pendulum-v1")


def test_plot_command_needs_no_torch(tmp_path):
    write_curve(tmp_path, "d4pg", 1, [(0, -1500.0, 200, 0), (500, -900.0, 200, 600)])
    code = (
        "import sys; from sb3_d4td3.experiments.__main__ import main;"
        f"main(['plot', '-f', {str(tmp_path)!r}, '--env', 'Pendulum-v1']); assert 'torch' not in sys.modules"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert f"Learning curves saved to {tmp_path}/learning_curve_Pendulum-v1.png" in result.stdout


def test_evaluate_runs_plays_the_same_fixed_seed_episodes(tmp_path, trained):
    model = trained[0]
    for run_id in (1, 2):  # two "seeds" holding the same agent must give the same episodes
        run = tmp_path / "td3" / f"Pendulum-v1_{run_id}"
        run.mkdir(parents=True)
        model.save(run / "Pendulum-v1.zip")
    table, results = evaluate_runs(tmp_path, "Pendulum-v1", n_episodes=3, max_steps=50, seed=7, progress=False)
    rewards, steps = results["td3"]["rewards"], results["td3"]["steps"]
    np.testing.assert_array_equal(rewards[0], rewards[1])
    assert steps.tolist() == [[50, 50, 50]] * 2 and len(set(rewards[0])) == 3  # different seeds, different episodes
    for episode in range(3):
        assert rewards[0, episode] == pytest.approx(rollout(model, "Pendulum-v1", 7 + episode, 50)[0], rel=1e-5)
    assert f"| td3 | 2 | 6 | {rewards.mean():.2f} | {rewards.std():.2f} | 50.0 | 0.0 |" in table
    assert (tmp_path / "evaluation_Pendulum-v1.md").read_text() == table
    saved = json.loads((tmp_path / "evaluation_Pendulum-v1.json").read_text())
    assert saved["results"]["td3"]["rewards"] == rewards.tolist() and saved["seed"] == 7
    with pytest.raises(ValueError, match="n_episodes"):
        evaluate_runs(tmp_path, "Pendulum-v1", n_episodes=0)
    with pytest.raises(ValueError, match="folder"):
        evaluate_runs(tmp_path, "Hopper-v5")


def test_format_table():
    results = {"d4td3": {"runs": ["a", "b"], "rewards": np.array([[1.0, 3.0], [5.0, 7.0]]), "steps": np.full((2, 2), 10)}}
    table = format_table(results, "L2MWalkAround-v0", 2, 2500, 0)
    assert "| d4td3 | 2 | 4 | 4.00 | 2.24 | 10.0 | 0.0 |" in table
    assert "2 episodes per run (reset seeds 0-1), at most 2500 steps" in table


class _Constant:
    """An agent that always takes one action (SB3's ``predict`` interface)."""

    def __init__(self, action):
        self.action = np.asarray(action, dtype=np.float32)

    def predict(self, obs, deterministic=True):
        return np.repeat(self.action[None], len(obs), axis=0), None


def test_episode_record_is_the_episode_summed_by_hand():
    """The record of a planar-walker episode against the same episode stepped by hand: its reward terms summed, the
    pelvis's path length and its displacement along each step's target direction, speeds, footsteps and targets."""
    from stable_baselines3.common.env_util import make_vec_env

    from sb3_d4td3.envs.l2m.reward import REWARD_TERMS
    from sb3_d4td3.experiments.episodes import play_episode

    kwargs = {"model": "2D", "max_episode_steps": 150}
    action = np.full(22, 0.05)
    action[[0, 3, 11]] = 0.6  # lopsided: it moves before it falls
    records: list = []
    venv = make_vec_env("L2MWalkAround-v0", n_envs=1, env_kwargs=kwargs)
    total, steps = play_episode(_Constant(action), venv, seed=3, record=records)
    venv.close()
    (record,) = records

    env = gym.make("L2MWalkAround-v0", **kwargs)
    _, info = env.reset(seed=3)
    position, done, n = np.asarray(info["pelvis_pos"][:2]), False, 0
    terms, path, along, speeds, target_speeds, reward_sum = dict.fromkeys(REWARD_TERMS, 0.0), 0.0, 0.0, [], [], 0.0
    while not done:
        _, reward, terminated, truncated, info = env.step(action.astype(np.float32))
        reward_sum, n, done = reward_sum + reward, n + 1, terminated or truncated
        for term in REWARD_TERMS:
            terms[term] += info[f"reward_{term}"]
        step = np.asarray(info["pelvis_pos"][:2]) - position
        position = position + step
        path += float(np.hypot(*step))
        direction = np.asarray(info["v_tgt"][:2]) / np.linalg.norm(info["v_tgt"][:2])
        along += float(step @ direction)
        speeds.append(np.hypot(*info["pelvis_vel"][:2]))
        target_speeds.append(np.hypot(*info["v_tgt"][:2]))
    env.close()

    assert (record.steps, steps) == (n, n) and record.reward == pytest.approx(reward_sum) == pytest.approx(total)
    for term in REWARD_TERMS:
        assert record.terms[term] == pytest.approx(terms[term], abs=1e-9), term
    assert sum(record.terms[t] for t in REWARD_TERMS) == pytest.approx(record.reward)  # the terms make the reward
    assert record.terms["alive"] == pytest.approx(0.1 * n)
    assert record.distance == pytest.approx(path) and record.distance > 0.05  # it moved
    assert record.distance_to_target == pytest.approx(along) and abs(along) <= path
    assert record.mean_speed == pytest.approx(np.mean(speeds))
    assert record.mean_target_speed == pytest.approx(np.mean(target_speeds))
    assert (record.footsteps, record.targets_reached) == (info["footsteps"], info["targets_reached"])
    as_dict = record.to_dict()
    assert json.loads(json.dumps(as_dict)) == as_dict and as_dict["terms"]["alive"] == pytest.approx(0.1 * n)


def test_format_behaviour_table_means_and_drops_unreported_columns():
    from sb3_d4td3.experiments.evaluate import format_behaviour_table

    l2m = [
        {"reward": 1.0, "steps": 10, "terms": {"alive": 1.0, "target_bonus": 0.0}, "footsteps": 2, "distance": 0.5},
        {"reward": 3.0, "steps": 30, "terms": {"alive": 3.0, "target_bonus": 0.0}, "footsteps": 4, "distance": 1.5},
    ]
    hopper = [{"reward": 5.0, "steps": 7, "terms": {"forward": 4.0}, "distance": 2.0}]
    table = format_behaviour_table({"d4td3 seed 0": l2m, "td3 seed 0": hopper})
    header = next(line for line in table.splitlines() if line.startswith("| run"))
    assert header == "| run | episodes | reward | steps | alive | target bonus | footsteps | distance (m) |"
    assert "| d4td3 seed 0 | 2 | 2.00 | 20.0 | 2.00 | 0.0 | 3.0 | 1.00 |" in table
    assert "| td3 seed 0 | 1 | 5.00 | 7.0 |  |  |  | 2.00 |" in table
