"""Critic bias on Hopper-v5: each saved run's Q(s, pi(s)) against the discounted return that actually followed.

Run from the repository root: ``python -m benchmarks.critic_bias`` (seconds per run). It needs the runs' saved models,
which git does not keep (``*.zip`` is ignored): it runs on the machine that made the runs. A run whose model is not
on this machine keeps the entry measured where it was (from the committed JSON), as long as its final evaluation is
still the same run's.

The Hopper question of issue 15: D4TD3 stays near 300 where D4PG leaves it. TD3's parts make the critic pessimistic
on purpose (clipped double Q, target smoothing); this measures by how much. For every finished run of the suites
below, the final model plays 10 deterministic episodes (episode ``i`` reset with seed ``i``); at each state s_t:

- Q_k(s_t, pi(s_t)), the mean over quantiles of critic k, for every critic;
- the target's value, min_k Q_k (the lower-mean critic, what ``twin_reduction="lower_mean"`` bootstraps from);
- G_t = sum_{i >= t} gamma^(i - t) r_i, the discounted return that followed (the oracle).

A truncated episode lacks the return after its time limit, so its last :data:`HORIZON` states are left out
(gamma^HORIZON < 1 %). Bias = mean over states of (Q - G), relative: over mean G. Underestimation (negative) is
TD3's design; the question is whether it is large where a run stays at the plateau and small where it escapes.
"""

from __future__ import annotations

import json
import math

import gymnasium as gym
import numpy as np
import torch as th

from benchmarks.common import RESULTS, machine_info, write_results
from benchmarks.learning_config import SUITES, run_dir

#: the suites whose Hopper runs keep their final models: the ablation, and bf16 D4TD3 (the full algorithm)
BIAS_SUITES = ("ablation", "mujoco_bf16")
ENV_ID, EPISODES = "Hopper-v5", 10
GAMMA = 0.99
#: states this close to a truncation are left out: gamma^HORIZON < 0.01
HORIZON = math.ceil(math.log(0.01) / math.log(GAMMA))


def discounted_returns(rewards: np.ndarray, gamma: float) -> np.ndarray:
    """G_t = r_t + gamma G_{t+1}, G_T = r_T: the discounted return from every step of one episode.

    :param rewards: the episode's rewards, shape (T,)
    :param gamma: discount factor
    """
    returns = np.empty(len(rewards))
    following = 0.0
    for t in range(len(rewards) - 1, -1, -1):
        following = rewards[t] + gamma * following
        returns[t] = following
    return returns


@th.no_grad()
def play(model, seed: int) -> tuple[np.ndarray, np.ndarray, float]:
    """One deterministic episode: each kept state's Q_k (shape (states, n_critics)), its G_t, and the episode return.

    :param model: a D4TD3 or D4PG model
    :param seed: the episode's reset seed
    """
    env = gym.make(ENV_ID)
    obs, _ = env.reset(seed=seed)
    q_values, rewards, truncated, terminated = [], [], False, False
    while not (terminated or truncated):
        obs_tensor = th.as_tensor(obs, dtype=th.float32)[None]
        scaled_action = model.actor(obs_tensor)  # in [-1, 1], what the critic takes
        q_values.append(model.critic.q_values(obs_tensor, scaled_action)[0].float().numpy())
        action = model.policy.unscale_action(scaled_action[0].numpy())
        obs, reward, terminated, truncated, _ = env.step(action)
        rewards.append(float(reward))
    env.close()
    kept = max(len(rewards) - (HORIZON if truncated and not terminated else 0), 0)
    returns = discounted_returns(np.array(rewards), model.gamma)
    return np.array(q_values)[:kept], returns[:kept], float(sum(rewards))


def run_bias(model) -> dict:
    """Bias of critic 1 and of the target's value (min over critics) over :data:`EPISODES` episodes."""
    q_values, returns, episode_returns = [], [], []
    for seed in range(EPISODES):
        q, g, total = play(model, seed)
        q_values.append(q), returns.append(g), episode_returns.append(total)
    q, g = np.concatenate(q_values), np.concatenate(returns)
    mean_return = float(g.mean())
    bias_critic1, bias_target = float((q[:, 0] - g).mean()), float((q.min(axis=1) - g).mean())
    return {
        "states": len(g),
        "episode_return": float(np.mean(episode_returns)),
        "mean_discounted_return": mean_return,
        "bias_critic1": bias_critic1,
        "bias_target": bias_target,
        "relative_bias_critic1": bias_critic1 / mean_return,
        "relative_bias_target": bias_target / mean_return,
    }


def earlier_entries() -> dict[tuple[str, str, int], dict]:
    """The committed measurement's entries, by (suite, algo, seed), each with the date it was measured on.

    Git keeps no models: a run made on another machine is measured there, and its entry is carried from then.
    """
    path = RESULTS / "critic_bias.json"
    if not path.is_file():
        return {}
    data = json.loads(path.read_text())
    return {(e["suite"], e["algo"], e["seed"]): {"measured": data["machine"]["date"], **e} for e in data["runs"]}


def carried(earlier: dict[tuple[str, str, int], dict], key: tuple[str, str, int], final_eval: float) -> dict | None:
    """Run ``key``'s earlier entry, if it is this run's: an earlier run under the same name, since redone, ends at
    another final evaluation.

    :param earlier: :func:`earlier_entries`
    :param final_eval: the run's final evaluation now
    """
    entry = earlier.get(key)
    return entry if entry is not None and math.isclose(entry["final_eval"], final_eval) else None


def table_row(entry: dict) -> str:
    """One entry's row of the markdown table."""
    return (
        f"| {entry['algo']} | {entry['seed']} | {entry['n_critics']} | {entry['final_eval']:.0f} "
        f"| {entry['episode_return']:.0f} | {entry['mean_discounted_return']:.1f} "
        f"| {100 * entry['relative_bias_critic1']:+.0f} % | {100 * entry['relative_bias_target']:+.0f} % "
        f"| {entry['measured'][:10]} |"
    )


def main() -> None:
    from rl_zoo3.utils import ALGOS

    from sb3_d4td3.zoo import register_all

    th.set_num_threads(1)
    register_all()
    earlier, results, missing, today = earlier_entries(), [], [], machine_info()["date"]
    for suite_name in BIAS_SUITES:
        suite = SUITES[suite_name]
        for algo in suite.algos:
            for seed in suite.seeds:
                folder = run_dir(suite_name, algo, ENV_ID, seed)
                if not (folder / "result.json").is_file():
                    continue
                result = json.loads((folder / "result.json").read_text())
                final_eval = float(np.mean(result["evals"]["results"][-1]))
                if not (folder / f"{ENV_ID}.zip").is_file():
                    entry = carried(earlier, (suite_name, algo, seed), final_eval)
                    if entry is None:
                        missing.append(f"{algo} seed {seed}")
                    else:
                        results.append(entry)
                    continue
                model = ALGOS[suite.base_algo(algo)].load(folder / f"{ENV_ID}.zip", device="cpu")
                assert model.gamma == GAMMA, f"{folder}: gamma {model.gamma}, HORIZON assumes {GAMMA}"
                entry = {"suite": suite_name, "algo": algo, "seed": seed, "n_critics": model.critic.n_critics}
                entry.update(run_bias(model), final_eval=final_eval, measured=today)
                results.append(entry)
                print(table_row(entry), flush=True)
    table = (
        f"# Critic bias on {ENV_ID}: Q(s, pi(s)) against the discounted return that followed\n\n"
        f"Final models of the ablation and bf16 D4TD3 (`mujoco_bf16`: the full algorithm) runs, {EPISODES} "
        f"deterministic episodes each (seeds 0-{EPISODES - 1}); the last {HORIZON} states of a truncated episode left "
        "out. Bias: mean over states of Q - G, over the mean G; target: the minimum over critics (the value the "
        "critics bootstrap from). Final eval: the run's last evaluation (mean of 10 episodes). Measured: the day its "
        "model was played, on the machine that made the run (git keeps no models; a row made earlier is carried).\n\n"
        "| run | seed | critics | final eval | return here | mean G | bias, critic 1 | bias, target | measured |\n"
        "|---|---:|---:|---:|---:|---:|---:|---:|---|\n" + "\n".join(table_row(entry) for entry in results) + "\n"
    )
    if missing:
        table += "\nNot measured (the run's model is not on this machine): " + ", ".join(missing) + ".\n"
    # the question: twin critics (clipped double Q) against one critic
    groups = {}
    for entry in results:
        groups.setdefault(entry["n_critics"], []).append(entry["relative_bias_target"])
    table += "\nMedian bias of the target, by number of critics: " + "; ".join(
        f"{n}: {100 * np.median(biases):+.0f} % over {len(biases)} runs" for n, biases in sorted(groups.items())
    )
    table += ".\n"
    data = {"env_id": ENV_ID, "episodes": EPISODES, "horizon": HORIZON, "runs": results, "not_measured": missing}
    write_results("critic_bias", data, table)


if __name__ == "__main__":
    main()
