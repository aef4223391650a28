"""benchmarks.learning_report (and learning_parity): the tables' numbers, recomputed by hand from made-up finished runs."""

import json

import pytest

from benchmarks import common, learning_config, learning_parity, learning_report, learning_tables
from sb3_d4td3.experiments import plot


@pytest.fixture
def folders(tmp_path, monkeypatch):
    out, results = tmp_path / "learning", tmp_path / "results"
    monkeypatch.setattr(learning_config, "OUT", out)
    monkeypatch.setattr(common, "RESULTS", results)
    return out, results


def _finish(suite: str, algo: str, env_id: str, seed: int, **fields) -> None:
    folder = learning_config.run_dir(suite, algo, env_id, seed)
    folder.mkdir(parents=True)
    result = {"suite": suite, "algo": algo, "env_id": env_id, "seed": seed, "wall_s": 600.0, **fields}
    if suite.startswith("l2m"):
        result.setdefault("hyperparams", {"learning_starts": "11000"})  # as run_job writes them: strings
    (folder / "result.json").write_text(json.dumps(result))
    if suite.startswith("l2m"):  # Experiment 1's test episodes
        rows = ["updates,reward,steps,timesteps", "0,1.0,80,22", "500,2.0,90,12122"]
        (folder / "test_episodes.csv").write_text("\n".join(rows) + "\n")


def test_l2m_table_per_seed_and_across_seeds(folders, monkeypatch):
    env = "L2MWalkAround-v0"
    common_fields = {"n_timesteps": 55_000, "n_updates": 20_000}
    for seed, rewards in ((0, [1.0, 2.0, 3.0]), (1, [3.0, 4.0, 5.0])):
        episodes = {"rewards": rewards, "steps": [80, 90, 100], "max_steps": 2500}
        _finish("l2m", "td3", env, seed, final_episodes=episodes, **common_fields)
    episodes = {"rewards": [10.0, 10.0, 10.0], "steps": [200, 200, 200], "max_steps": 2500}
    recorded = {**common_fields, "n_updates": 19_990, "precision": "bf16"}  # a resume's loss; "auto" resolved
    _finish("l2m", "d4td3", env, 0, final_episodes=episodes, **recorded)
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
    # the title's count is the suite's, (55000 - 11000 learning starts) / 22 x 10; runs short of it are named
    assert "cut to 20000 updates" in table and "Fewer updates: d4td3 seed 0 19990 (each" in table
    # each run's precision: recorded, else its keyword (SB3's TD3 has none: fp32)
    assert "nets [512, 512, 256], bf16: d4td3 seed 0; fp32: td3 seed 0, td3 seed 1);" in table
    assert table.startswith("> **STALE: made on the pre-closed-loop dynamics.**")  # kept when regenerated
    assert "d4pg L2MWalkAround-v0 seed 0 (not finished)" in table and (folders[1] / "learning_l2m.png").is_file()


def test_mujoco_table_final_and_mean_over_evaluations(folders):
    for seed, last, cpu_s in ((0, [4.0, 6.0], 300.0), (1, [8.0, 10.0], 420.0)):  # final evaluations 5 and 9
        evals = {"timesteps": [5000, 10000], "results": [[1.0, 1.0], last], "ep_lengths": [[10, 10], [10, 10]]}
        _finish("mujoco", "tqc", "Hopper-v5", seed, evals=evals, cpu_s=cpu_s)
    evals = {"timesteps": [5000, 10000], "results": [[2.0, 2.0], [3.0, 3.0]], "ep_lengths": [[10, 10], [10, 10]]}
    _finish("mujoco", "d4pg", "Hopper-v5", 0, evals=evals)  # a run from before the CPU count
    learning_report.main()
    table = (folders[1] / "learning_mujoco.md").read_text()
    # final: 7 ± 2 over seeds; mean over evaluations: mean of (1, 5) and (1, 9) = 4; wall-clock 10 min, CPU 6 min
    assert "| Hopper-v5 | tqc | 2 | 7 ± 2 | 4 | 10 | 6 |" in table
    assert "| Hopper-v5 | d4pg | 1 | 3 (1 seed) | 2 | 10 | - |" in table
    summary = json.loads((folders[1] / "learning_mujoco.json").read_text())["summary"]["Hopper-v5/tqc"]
    assert summary["final_per_seed"] == [5.0, 9.0] and summary["curve_mean"] == [1.0, 7.0]
    assert "td3 Hopper-v5 seed 0 (not finished)" in table


@pytest.mark.parametrize("suite", ["l2m2d", "l2m_long"])
def test_the_new_l2m_suites_write_the_schema_of_learning_l2m(folders, suite):
    env = "L2MWalkAround-v0"
    machine = {"cpu": "x", "cores": 2, "date": "2026-01-02 03:04:05 UTC", "versions": {"torch": "1.0", "mujoco": "0.9"}}
    fields = {
        "n_timesteps": learning_config.SUITES[suite].n_timesteps,
        "n_updates": 100_000,
        "machine": machine,
        "cpu_s": 300.0,
    }
    episodes = {"rewards": [4.0, 6.0], "steps": [500, 700], "max_steps": 2500}
    _finish(suite, "d4td3", env, 0, final_episodes=episodes, **fields)
    learning_report.main()
    table = (folders[1] / f"learning_{suite}.md").read_text()
    assert "| d4td3 | seed 0: 5.00 | 5.00 ± 0.00 | 5.00 | 4.00 | 10 | 5 |" in table
    assert "| d4td3 | 1 | 2 | 5.00 | 1.00 | 600.0 | 100.0 |" in table  # Experiment 2: steps mean 600
    assert "nets [512, 512, 256], fp32);" in table
    assert (suite == "l2m2d") == ("model='2D'" in table) and f"`learning_{suite}.png`" in table
    # 600 mean steps: over l2m2d's 500 and l2m_long's 259
    verdict = {"l2m2d": "at least 500 steps", "l2m_long": "beat the paper's TD3, 259 steps"}[suite]
    assert verdict in table and "D4TD3 at 100000 updates: 600.0 mean steps over 1 seed(s): met." in table
    # the runs' own machine and versions, not the writer's (a report regenerated later must not restate them)
    runs_line = "Runs made on: x, 2 cores; torch 1.0; stable_baselines3 ?; mujoco 0.9; sb3-d4td3 ?; 2026-01-02 03:04:05 UTC"
    assert runs_line in table and "\nReport written on: " in table and "\nMachine: " not in table
    assert "Per machine" not in table  # one machine: nothing to tell apart
    # runs redone on another machine (l2m2d's): which run ran where, as the wall-clock averages both
    redone = [{"algo": "td3", "seed": 1, "machine": {**machine, "cpu": "y"}}, {"algo": "d4td3", "seed": 0, "machine": machine}]
    text = learning_tables.runs_machine(redone)
    assert "Runs made on: x / y, 2 cores" in text and "\nPer machine: x: d4td3 seed 0; y: td3 seed 1.\n" in text
    assert "Two runs at a time, one per core, torch 1 thread each;" in table  # no count recorded: one thread
    # a run resumed alone on the machine with every core: its wall-clock is not one core's
    text = learning_tables.footer([], [*redone, {"algo": "d4td3", "seed": 2, "threads": [1, 2]}])
    assert "Two runs at a time" not in text
    assert "torch threads per run: 1 and 2 thread(s): d4td3 seed 2; 1 thread(s): td3 seed 1, d4td3 seed 0;" in text
    data = json.loads((folders[1] / f"learning_{suite}.json").read_text())
    assert set(data) == {"machine", "experiment2", "pending", "runs"}  # learning_l2m.json's keys
    assert set(data["experiment2"]["d4td3"]) == {"runs", "rewards", "steps", "wall_min_per_run"}
    assert (folders[1] / f"learning_{suite}.png").is_file() and not (folders[1] / "learning_l2m.md").exists()


def test_a_run_trained_on_past_its_budget_keeps_each_budget_and_only_its_own_tests(folders, monkeypatch):
    env, machine = "L2MWalkAround-v0", {"cpu": "x", "cores": 2, "date": "2026-01-02 03:04:05 UTC", "versions": {}}
    first = {"n_timesteps": 671_000, "n_updates": 300_000, "precision": "fp32", "wall_s": 7200.0, "cpu_s": 3600.0}
    first.update(machine=machine, final_episodes={"rewards": [1.0, 3.0], "steps": [100, 300], "max_steps": 2500})
    episodes = {"rewards": [5.0, 7.0], "steps": [400, 600], "max_steps": 2500}
    _finish("l2m_long", "d4td3", env, 0, n_timesteps=891_000, n_updates=400_000, precision="fp32", cpu_s=7200.0,
            timesteps=12_122, machine=machine, final_episodes=episodes, milestones=[first])  # fmt: skip
    with open(learning_config.run_dir("l2m_long", "d4td3", env, 0) / "test_episodes.csv", "a") as file:
        file.write("1000,3.0,95,13222\n")  # the run going on past its result: not plotted with it
    plotted = {}

    def spy(folder, env_id, *args):
        plotted.update({algo: [len(c) for c in runs] for algo, runs in plot.load_learning_curves(folder, env_id).items()})
        return original(folder, env_id, *args)

    original = plot.plot_learning_curves
    monkeypatch.setattr(plot, "plot_learning_curves", spy)
    learning_report.main()
    assert plotted == {"d4td3": [2]}
    table = (folders[1] / "learning_l2m_long.md").read_text()
    # steps 200 ± 100 and reward 2 at 300k; 500 ± 100 and 6 at 400k (the result: 600 s wall-clock)
    assert "| d4td3 seed 0 | 300000 | fp32 | 200.0 | 100.0 | 2.00 | 1.0 | 2.0 | x, 2026-01-02 |" in table
    assert "| d4td3 seed 0 | 400000 | fp32 | 500.0 | 100.0 | 6.00 | 2.0 | 0.2 | x, 2026-01-02 |" in table
    assert learning_report.milestones_table([first]) == ""  # a run never trained past its budget: no such table


def _evals(*finals):
    return {"timesteps": [5000, 10000], "results": [[1.0, 1.0], list(finals)], "ep_lengths": [[10, 10], [10, 10]]}


def test_ablation_table_per_variant_with_the_mujoco_references(folders):
    _finish("mujoco", "d4td3", "Hopper-v5", 0, evals=_evals(300.0, 300.0))
    _finish("ablation", "d4td3-no_delay", "Hopper-v5", 0, evals=_evals(100.0, 300.0))
    escaped_first = {**_evals(500.0, 700.0), "results": [[1000.0, 1200.0], [500.0, 700.0]]}  # 1100, then back to 600
    _finish("ablation", "d4td3-no_delay", "Hopper-v5", 1, evals=escaped_first)
    learning_report.main()
    table = (folders[1] / "learning_ablation.md").read_text()
    assert "| d4td3 (mujoco suite, reference) | none | 1 | 300 (1 seed) | 150 | 10 | - | 0 of 1 |" in table
    # finals 200, 600; mean over evaluations (1 + 200 + 1100 + 600) / 4; escaped: the seed that was at 1100
    assert "| d4td3-no_delay | policy_delay=1 | 2 | 400 ± 200 | 475 | 10 | - | 1 of 2 |" in table
    assert "d4pg-twin Hopper-v5 seed 0 (not finished)" in table and (folders[1] / "learning_ablation.png").is_file()
    summary = json.loads((folders[1] / "learning_ablation.json").read_text())["summary"]
    assert summary["d4td3-no_delay"]["final_per_seed"] == [200.0, 600.0] and summary["d4td3-no_delay"]["seeds_escaped"] == 1


def test_bf16_curves_against_the_fp32_seeds_band(folders):
    for seed, final in ((0, 300.0), (1, 500.0)):  # fp32 band at 10k steps: 300 to 500
        _finish("mujoco", "d4td3", "Hopper-v5", seed, evals=_evals(final, final))
    _finish("mujoco_bf16", "d4td3-bf16", "Hopper-v5", 0, evals=_evals(400.0, 400.0))  # inside
    _finish("mujoco_bf16", "d4td3-bf16", "Hopper-v5", 1, evals=_evals(600.0, 600.0))  # above the band at the end
    learning_report.main()
    table = (folders[1] / "learning_bf16.md").read_text()
    assert "| d4td3 fp32 (mujoco suite) | 2 | 400 ± 100 | 200 | 10 |" in table
    assert "| d4td3-bf16 | 2 | 500 ± 100 | 250 | 10 |" in table
    # bf16 seed 1 above the band at its final evaluation: 1 of bf16's 4 evaluations above, none below
    assert "inside the fp32 seeds' min-max band: 75% (seed 0: 100%, seed 1: 50%), 25% above it, 0% below;" in table
    assert "final evaluations all inside: no. fp32 band at the end: 300 to 500; bf16 finals: 400, 600." in table
    assert (
        "same distribution as the 2 fp32 seeds would fall inside their min-max with probability (n - 1) / (n + 1) = 33%"
        in table
    )
    summary = json.loads((folders[1] / "learning_bf16.json").read_text())["summary"]
    assert summary["band"]["fp32_min"] == [1.0, 300.0] and summary["band"]["fp32_max"] == [1.0, 500.0]
    assert (folders[1] / "learning_bf16.png").is_file() and "seed 2 (not finished)" in table


def test_suites_without_finished_runs_are_skipped(folders, capsys):
    learning_report.main()
    out = capsys.readouterr().out
    assert all(f"{suite}: no finished run yet" in out for suite in learning_config.SUITES)
    assert not folders[1].exists() or not list(folders[1].glob("learning_*"))


def _tests(folder, steps: list[float]) -> None:
    """Experiment 1's CSV: one test every 500 updates with these steps (reward = steps / 10)."""
    rows = ["updates,reward,steps,timesteps"] + [f"{500 * i},{v / 10},{v},{22 * i}" for i, v in enumerate(steps)]
    (folder / "test_episodes.csv").write_text("\n".join(rows) + "\n")


def test_l2m2d_bf16_curves_against_the_fp32_seeds_band(folders, monkeypatch):
    monkeypatch.setattr(learning_parity, "CURVE_SMOOTHING", 2)
    env, episodes = "L2MWalkAround-v0", {"rewards": [5.0, 7.0], "steps": [100, 140], "max_steps": 2500}
    fp32 = {0: [100, 100, 100, 100, 900], 1: [100, 300, 300, 300, 900]}  # fp32 runs 100k updates; tests past 1500 cut
    machine = {"cpu": "a", "cores": 2, "date": "2026-01-02 00:00:00 UTC"}
    fp32_run = {"n_timesteps": 231_000, "n_updates": 100_000, "final_episodes": episodes}
    for seed, steps in fp32.items():
        _finish("l2m2d", "d4td3", env, seed, cpu_s=2000.0, machine=machine, **fp32_run)
        _tests(learning_config.run_dir("l2m2d", "d4td3", env, seed), steps)
    # a third fp32 seed, made again on a slower machine: its CPU time per update is not averaged with the others'
    _finish("l2m2d", "d4td3", env, 2, cpu_s=5000.0, machine={**machine, "cpu": "b"}, **fp32_run)
    _tests(learning_config.run_dir("l2m2d", "d4td3", env, 2), fp32[1])
    for seed, steps in {0: [100, 200, 200, 200], 1: [100, 300, 500, 500]}.items():
        bf16_run = {"n_timesteps": 3300, "n_updates": 1500, "cpu_s": 15.0, "machine": machine}
        _finish("l2m2d_bf16", "d4td3-bf16", env, seed, final_episodes=episodes, **bf16_run)
        _tests(learning_config.run_dir("l2m2d_bf16", "d4td3-bf16", env, seed), steps)
    learning_report.main()
    # trailing means of 2 at 0, 500, 1000, 1500 updates: fp32 [100] * 4 and twice [100, 200, 300, 300] (band: between);
    # bf16 [100, 150, 200, 200] (inside 4 of 4) and [100, 200, 400, 500] (inside 2 of 4)
    table = (folders[1] / "learning_l2m2d_bf16.md").read_text()
    fp32_row = "| d4td3 fp32 (l2m2d suite) | 3 | 233 ± 94 | 23.3 ± 9.4 | 0: 100 / 10.0, 1: 300 / 30.0, 2: 300 / 30.0 |"
    assert f"{fp32_row} a: 20.0; b: 50.0 |" in table  # per 1k updates: 2000 s / 100 on a, 5000 s / 100 on b
    # the footer names the fp32 references' machines beside the bf16 runs' own
    assert "\nRuns made on: a / b, 2 cores;" in table
    assert "\nPer machine: a: d4td3-bf16 seed 0, d4td3-bf16 seed 1, d4td3 seed 0, d4td3 seed 1; b: d4td3 seed 2.\n" in table
    assert "| d4td3-bf16 | 2 | 350 ± 150 | 35.0 ± 15.0 | 0: 200 / 20.0, 1: 500 / 50.0 | 10.0 |" in table
    # bf16 [100, 200, 400, 500] against the band's top [100, 200, 300, 300]: 2 of 8 smoothed tests above it
    inside = "- steps: 75% of bf16's smoothed tests inside the fp32 band (seed 0: 100%, seed 1: 50%)"
    assert f"{inside}, 25% above it, 0% below" in table
    assert "at 1500 updates bf16 200.0, 500.0 against fp32 100.0 to 300.0 (1 of 2 inside)" in table
    assert "as the 3 fp32 seeds would fall inside their min-max with probability (n - 1) / (n + 1) = 50%" in table
    summary = json.loads((folders[1] / "learning_l2m2d_bf16.json").read_text())["summary"]
    assert summary["steps"]["fp32"] == [[100.0] * 4] + [[100.0, 200.0, 300.0, 300.0]] * 2
    assert summary["steps"]["above"] == 0.25 and summary["steps"]["below"] == 0.0
    assert summary["reward"]["final_inside"] == [True, False]
    assert summary["d4td3-bf16"]["experiment2"]["steps_run_means"] == [120.0, 120.0]
    assert (folders[1] / "learning_l2m2d_bf16.png").is_file() and "seed 2 (not finished)" in table


@pytest.mark.parametrize(("suite", "steps", "verdict"), [("l2m_long", 259, "not met"), ("l2m2d", 500, "met")])
def test_the_target_line_beats_or_reaches_the_issues_steps(folders, suite, steps, verdict):
    """l2m_long must beat the paper's TD3 (259 steps: equal is not enough); l2m2d must reach 500."""
    fields = {"n_timesteps": learning_config.SUITES[suite].n_timesteps, "n_updates": 100_000}
    episodes = {"rewards": [4.0, 6.0], "steps": [steps - 10, steps + 10], "max_steps": 2500}
    _finish(suite, "d4td3", "L2MWalkAround-v0", 0, final_episodes=episodes, **fields)
    learning_report.main()
    table = (folders[1] / f"learning_{suite}.md").read_text()
    assert f"D4TD3 at 100000 updates: {steps:.1f} mean steps over 1 seed(s): {verdict}.\n" in table


def test_a_suite_with_budgets_compares_each_run_at_the_comparison_budget():
    """l2m3d: D4TD3 goes on past 300k updates, D4PG and TD3 stop there; the comparison takes D4TD3's milestone."""
    from benchmarks.learning_report import at_budget

    milestone = {"n_timesteps": 671_000, "n_updates": 300_000, "final_episodes": {"steps": [300]}, "cpu_s": 1.0}
    d4td3 = {"algo": "d4td3", "seed": 0, "n_timesteps": 1_331_000, "n_updates": 600_000, "timesteps": 1_331_000}
    d4td3.update(final_episodes={"steps": [600]}, milestones=[milestone], cpu_s=2.0)
    compared = at_budget(d4td3, 671_000)
    assert (compared["algo"], compared["n_updates"], compared["final_episodes"]["steps"]) == ("d4td3", 300_000, [300])
    assert compared["timesteps"] == 671_000 and compared["cpu_s"] == 1.0  # its test curve and cost end there
    assert at_budget(d4td3, 1_331_000) is d4td3
    assert at_budget({**d4td3, "milestones": []}, 671_000) is None  # not at the budget (yet)
