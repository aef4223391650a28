"""The agents shipped in ``agents/`` (``benchmarks/ship_agent.py``): they load from a fresh clone, play their committed
Experiment 2 episodes again, and ``rl_zoo3 enjoy`` plays them in the env they trained on."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
AGENTS = sorted((ROOT / "agents").glob("*/*_*/experiment2.json"))
#: the episodes played again per agent (the first of its committed 50)
REPLAYED = 3
#: how close a replayed reward must be: exact on the CPU that recorded it; another CPU's float32 kernels may round an
#: action differently in the last bit, which a walker amplifies (the three replayed episodes are short: 76 to 264 steps)
RTOL = 1e-4


def test_agents_are_shipped():
    """The planar D4TD3 at least (issue 36); each within the size a repository can carry."""
    names = {path.parent.relative_to(ROOT / "agents").as_posix() for path in AGENTS}
    assert "d4td3/L2MWalkAround-v0_1" in names
    for path in AGENTS:
        assert (path.parent / "L2MWalkAround-v0.zip").stat().st_size < 10 * 2**20


@pytest.mark.parametrize("recording", AGENTS, ids=lambda p: p.parent.name)
def test_shipped_agent_plays_its_committed_episodes_again(recording):
    from sb3_d4td3 import D4TD3
    from sb3_d4td3.experiments.evaluate import evaluate_run

    committed = json.loads(recording.read_text())
    run, algo = recording.parent, recording.parent.parent.name
    env_id = run.name.rsplit("_", 1)[0]
    model = D4TD3.load(run / f"{env_id}.zip", device="cpu")  # from Python, as a user would
    assert model.precision == model.policy.precision == "fp32"  # the same numbers on every machine
    records: list = []
    rewards, steps = evaluate_run(algo, run, env_id, REPLAYED, committed["max_steps"], 0, records=records)
    assert steps.tolist() == committed["steps"][:REPLAYED]
    np.testing.assert_allclose(rewards, committed["rewards"][:REPLAYED], rtol=RTOL)
    for got, expected in zip(records, committed["records"][:REPLAYED], strict=True):
        got = got.to_dict()
        assert got["footsteps"] == expected["footsteps"] and got["targets_reached"] == expected["targets_reached"]
        for term, value in expected["terms"].items():
            assert got["terms"][term] == pytest.approx(value, rel=RTOL, abs=1e-6), term
        assert got["distance"] == pytest.approx(expected["distance"], rel=RTOL)


@pytest.mark.parametrize("recording", AGENTS, ids=lambda p: p.parent.name)
def test_enjoy_plays_a_shipped_agent_in_its_env(recording, tmp_path):
    """``rl_zoo3 enjoy -f agents`` as written plays Experiment 2's first episode (reset seed 0, deterministic) in the
    env of ``args.yml`` (the planar model for the planar agent): the same length and reward."""
    run = recording.parent
    env_id, exp_id = run.name.rsplit("_", 1)
    committed = json.loads(recording.read_text())
    steps, reward = committed["steps"][0], committed["rewards"][0]
    command = [str(Path(sys.executable).parent / "rl_zoo3"), "enjoy", "--algo", run.parent.name, "--env", env_id]
    command += ["-f", str(ROOT / "agents"), "--exp-id", exp_id, "-n", str(steps), "--no-render"]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    result = subprocess.run(command, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    assert f"Episode Length {steps}" in result.stdout, result.stdout[-2000:]
    assert f"Episode Reward: {reward:.2f}" in result.stdout
