"""Ship a finished run's agent in ``agents/``, the RL Zoo's layout, so that a fresh clone can play it untrained::

    python -m benchmarks.ship_agent --suite l2m2d_agent --algo d4td3 --seed 0 --exp-id 1
    rl_zoo3 enjoy --algo d4td3 --env L2MWalkAround-v0 -f agents --exp-id 1

Writes ``agents/<algo>/<env>_<exp-id>/``: ``<env>.zip`` (the model for playing: no replay buffer, no optimizer
state, its target networks stored as its online ones, ``precision="fp32"`` so that it plays alike on every machine),
``<env>/args.yml`` (the env kwargs it trained with: ``enjoy`` and ``record_video`` build that env) and
``<env>/config.yml`` (its hyperparameters), and ``experiment2.json``: Experiment 2 of the shipped file itself, per
episode (reward, steps, and what it did), which ``tests/test_agents.py`` plays again.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import yaml

from benchmarks.learning_config import ROOT, SUITES, env_kwargs, load_hyperparams, run_dir

AGENTS = ROOT / "agents"
#: Experiment 2 of a shipped agent (the paper's 50 fixed-seed episodes of at most 2500 steps)
EPISODES, MAX_STEPS = 50, 2500


def strip_for_playing(model) -> None:
    """What only training needs, out of the saved file: optimizer state, distinct target weights (the targets share
    the online networks' tensors, which ``torch.save`` writes once); and ``"fp32"``, the same numbers everywhere."""
    policy = model.policy
    for online, target in ((policy.actor, policy.actor_target), (policy.critic, policy.critic_target)):
        for source, copy in zip(online.parameters(), target.parameters(), strict=True):
            copy.data = source.data
    for optimizer in (policy.actor.optimizer, policy.critic.optimizer):
        optimizer.state.clear()
    model.precision = "fp32"


def ship(suite: str, algo: str, seed: int, exp_id: int) -> Path:
    """Copy the run's final model into ``agents/`` (stripped) with its args and config, and record its Experiment 2.

    :return: the agent's folder
    """
    from rl_zoo3.utils import ALGOS

    from sb3_d4td3.experiments.evaluate import evaluate_run
    from sb3_d4td3.zoo import register_all

    register_all()
    spec = SUITES[suite]
    env_id = spec.envs[0]
    run = run_dir(suite, algo, env_id, seed)
    model = ALGOS[algo].load(run / f"{env_id}.zip", device="cpu")
    strip_for_playing(model)
    folder = AGENTS / algo / f"{env_id}_{exp_id}"
    shutil.rmtree(folder, ignore_errors=True)
    (folder / env_id).mkdir(parents=True)
    model.save(folder / f"{env_id}.zip")
    entry = load_hyperparams(algo, env_id)
    # the env it trained on, with the env's own time limit (2500 steps, Experiment 2's) rather than training's 1000
    kwargs = {k: v for k, v in env_kwargs(entry, spec).items() if k != "max_episode_steps"}
    args = {"algo": algo, "env": env_id, "seed": seed, "env_kwargs": kwargs, "trained_in": f"{suite} (benchmarks/)"}
    (folder / env_id / "args.yml").write_text(yaml.safe_dump(args))
    config = {k: v for k, v in entry.items() if k not in ("env_kwargs", "callback")}
    (folder / env_id / "config.yml").write_text(yaml.safe_dump(config))
    records: list = []
    rewards, steps = evaluate_run(algo, folder, env_id, EPISODES, MAX_STEPS, 0, records=records)
    result = json.loads((run / "result.json").read_text())
    summary = {
        "suite": suite,
        "seed": seed,
        "n_updates": result["n_updates"],
        "trained_precision": result["precision"],
        "machine": result["machine"],
        "n_episodes": EPISODES,
        "max_steps": MAX_STEPS,
        "rewards": rewards.tolist(),
        "steps": steps.tolist(),
        "records": [record.to_dict() for record in records],
    }
    (folder / "experiment2.json").write_text(json.dumps(summary, indent=1) + "\n")
    size = (folder / f"{env_id}.zip").stat().st_size
    print(f"{folder}: {size / 2**20:.1f} MiB; Experiment 2: {steps.mean():.1f} steps, {rewards.mean():.2f} reward")
    return folder


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--suite", required=True, choices=list(SUITES))
    parser.add_argument("--algo", default="d4td3")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--exp-id", type=int, required=True)
    args = parser.parse_args()
    ship(args.suite, args.algo, args.seed, args.exp_id)


if __name__ == "__main__":
    main()
