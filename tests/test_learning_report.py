"""benchmarks.learning_report: the tables' numbers, recomputed by hand from made-up finished runs."""

import json

import pytest

from benchmarks import common, learning_config, learning_report
from sb3_d4td3.experiments import plot


@pytest.fixture
def folders(tmp_path, monkeypatch):
    out, results = tmp_path / "learning", tmp_path / "results"
    monkeypatch.setattr(learning_config, "OUT", out)
    monkeypatch.setattr(learning_report, "RESULTS", results)
    monkeypatch.setattr(common, "RESULTS", results)
    return out, results


def _finish(suite: str, algo: str, env_id: str, seed: int, **fields) -> None:
    folder = learning_config.run_dir(suite, algo, env_id, seed)
    folder.mkdir(parents=True)
    result = {"suite": suite, "algo": algo, "env_id": env_id, "seed": seed, "wall_s": 600.0, **fields}
    (folder / "result.json").write_text(json.dumps(result))
    if suite == "l2m":  # Experiment 1's test episodes
        rows = ["updates,reward,steps,timesteps", "0,1.0,80,22", "500,2.0,90,12122"]
        (folder / "test_episodes.csv").write_text("\n".join(rows) + "\n")


def test_l2m_table_per_seed_and_across_seeds(folders, monkeypatch):
    env = "L2MWalkAround-v0"
    common_fields = {"n_timesteps": 55_000, "n_updates": 20_000}
    for seed, rewards in ((0, [1.0, 2.0, 3.0]), (1, [3.0, 4.0, 5.0])):
        episodes = {"rewards": rewards, "steps": [80, 90, 100], "max_steps": 2500}
        _finish("l2m", "td3", env, seed, final_episodes=episodes, **common_fields)
    episodes = {"rewards": [10.0, 10.0, 10.0], "steps": [200, 200, 200], "max_steps": 2500}
    _finish("l2m", "d4td3", env, 0, final_episodes=episodes, **common_fields)
    in_progress = learning_config.run_dir("l2m", "d4td3", env, 1)
    in_progress.mkdir(parents=True)
    (in_progress / "test_episodes.csv").write_text("updates,reward,steps,timesteps\n0,1.0,80,22\n")
    plotted = {}

    def spy(folder, env_id, *args):
        plotted.update({algo: len(runs) for algo, runs in plot.load_learning_curves(folder, env_id).items()})
        return original(folder, env_id, *args)

    original = plot.plot_learning_curves
    monkeypatch.setattr(plot, "plot_learning_curves", spy)
    learning_report.main()
    assert plotted == {"td3": 2, "d4td3": 1}  # finished runs only
    table = (folders[1] / "learning_l2m.md").read_text()
    assert "| td3 | seed 0: 2.00, seed 1: 4.00 | 3.00 ± 1.00 | 3.00 | 1.00 | 10 |" in table
    assert "| d4td3 | seed 0: 10.00 | 10.00 ± 0.00 | 10.00 | 10.00 | 10 |" in table
    assert "Ordering by mean reward here: d4td3 > td3." in table
    assert "d4pg L2MWalkAround-v0 seed 0 (not finished)" in table and (folders[1] / "learning_l2m.png").is_file()


def test_mujoco_table_final_and_mean_over_evaluations(folders):
    for seed, last in ((0, [4.0, 6.0]), (1, [8.0, 10.0])):  # final evaluations 5 and 9
        evals = {"timesteps": [5000, 10000], "results": [[1.0, 1.0], last], "ep_lengths": [[10, 10], [10, 10]]}
        _finish("mujoco", "tqc", "Hopper-v5", seed, evals=evals)
    learning_report.main()
    table = (folders[1] / "learning_mujoco.md").read_text()
    # final: 7 ± 2 over seeds; mean over evaluations: mean of (1, 5) and (1, 9) = 4
    assert "| Hopper-v5 | tqc | 2 | 7 ± 2 | 4 | 10 |" in table
    summary = json.loads((folders[1] / "learning_mujoco.json").read_text())["summary"]["Hopper-v5/tqc"]
    assert summary["final_per_seed"] == [5.0, 9.0] and summary["curve_mean"] == [1.0, 7.0]
    assert "td3 Hopper-v5 seed 0 (not finished)" in table
