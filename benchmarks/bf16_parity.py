"""bf16 parity on Pendulum: D4TD3 and D4PG, fp32 and bf16, 3 seeds, under each CPU path of bfloat16 matmuls that
this machine reaches (``ONEDNN_MAX_CPU_ISA`` caps: AVX512-BF16 or AMX natively, and emulated under ``AVX2``).

Run from the repository root: ``python -m benchmarks.bf16_parity`` (2 runs at a time, one torch thread each; about
15 minutes on 2 quiet cores). Each run: the package's defaults (prioritized replay, D4TD3's or D4PG's parts)
on the learning test's Pendulum settings (``learning_rate=1e-3``, batch 128, ``net_arch=[64, 64]``, Gaussian action
noise 0.1, ``gamma=0.98``, 1000 learning starts, 3-step returns, 25 quantiles), 8000 steps, then 10 deterministic
episodes (reset seed 123 and on). A run learns Pendulum at a mean return of at least -400, the learning test's bar.
``--sweep`` adds D4PG at the package's 5-step returns and 101 quantiles (12 seeds each precision, on the CPU's own
path), where either precision is on the edge of learning in 8000 steps; ``--sweep-only`` keeps the main table's runs
and the sweep's finished ones from ``results/bf16_parity.json`` and runs the rest. Writes
``results/bf16_parity.{md,json}``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from benchmarks.common import RESULTS, write_results

ROOT = Path(__file__).resolve().parents[1]
#: the caps that reach each path (a cap above the CPU is its own path: the runs say which path ran)
CAPS = {"native": None, "emulated": "AVX2"}
ALGOS, PRECISIONS, SEEDS = ("d4td3", "d4pg"), ("fp32", "bf16"), (0, 1, 2)
STEPS, BAR = 8000, -400.0
#: the Pendulum learning test's settings (tests/test_d4td3.py: every seed tried learns in fp32 with both algorithms)
SETTINGS = {
    "learning_rate": 1e-3,
    "batch_size": 128,
    "gamma": 0.98,
    "learning_starts": 1000,
    "exploration_noise": 0.1,
    "n_steps": 3,
    "n_quantiles": 25,
}
NET_ARCH = [64, 64]


#: the sweep (``--sweep``): D4PG at the package's own 5-step returns and 101 quantiles, where it is on the edge of
#: learning in 8000 steps in either precision; runs that miss the bar are run again for twice the steps
SWEEP = {"n_steps": 5, "n_quantiles": 101}
SWEEP_SEEDS = tuple(range(12))


def run_one(algo: str, precision: str, seed: int, overrides: dict | None = None, steps: int = STEPS) -> dict:
    """One run in this process: train, then 10 deterministic episodes; its return, the path its matmuls took."""
    import gymnasium as gym
    import torch as th
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.monitor import Monitor

    from sb3_d4td3 import D4PG, D4TD3
    from sb3_d4td3.common.precision import cpu_bf16_path

    th.set_num_threads(1)
    algo_class = {"d4td3": D4TD3, "d4pg": D4PG}[algo]
    kwargs = {**SETTINGS, **(overrides or {}), "policy_kwargs": {"net_arch": NET_ARCH}}
    model = algo_class("MlpPolicy", "Pendulum-v1", seed=seed, precision=precision, device="cpu", **kwargs)
    model.learn(steps)
    env = Monitor(gym.make("Pendulum-v1"))
    env.reset(seed=123)
    mean, _ = evaluate_policy(model, env, n_eval_episodes=10, deterministic=True)
    result = {"algo": algo, "precision": precision, "seed": seed, "return": float(mean), "path": cpu_bf16_path()}
    return {**result, "steps": steps, **({"overrides": overrides} if overrides else {})}


def _spawn(cap: str | None, algo: str, precision: str, seed: int, overrides: dict | None = None, steps: int = STEPS) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("ONEDNN_MAX_CPU_ISA", "DNNL_MAX_CPU_ISA")}
    env.update(OMP_NUM_THREADS="1", **({"ONEDNN_MAX_CPU_ISA": cap} if cap else {}))
    command = [sys.executable, "-m", "benchmarks.bf16_parity", "--one", algo, precision, str(seed)]
    command += ["--overrides", json.dumps(overrides or {}), "--steps", str(steps)]
    out = subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True, check=True).stdout
    result = json.loads(out.strip().splitlines()[-1])
    print(f"{cap or 'no cap'}: {result}", flush=True)
    return {**result, "cap": cap}


def table(results: list[dict]) -> str:
    """Per path and algorithm: each precision's returns over the seeds, how many learn, and the verdict."""
    lines = [
        "| path (cap) | algorithm | fp32 returns | bf16 returns | fp32 learn | bf16 learn | parity |",
        "|---|---|---|---|---:|---:|---|",
    ]
    for label, cap in CAPS.items():
        runs = [r for r in results if r["cap"] == cap]
        if not runs:
            continue
        path = runs[0]["path"]
        for algo in ALGOS:
            by = {p: [r for r in runs if r["algo"] == algo and r["precision"] == p] for p in PRECISIONS}
            cells = [", ".join(f"{r['return']:.0f}" for r in sorted(by[p], key=lambda r: r["seed"])) for p in PRECISIONS]
            learn = [sum(r["return"] >= BAR for r in by[p]) for p in PRECISIONS]
            verdict = "yes" if learn[1] >= learn[0] else "no"
            lines.append(
                f"| {path} ({cap or label}) | {algo} | {cells[0]} | {cells[1]} | {learn[0]} of {len(by['fp32'])} "
                f"| {learn[1]} of {len(by['bf16'])} | {verdict} |"
            )
    return "\n".join(lines) + "\n"


def sweep_table(sweep: list[dict]) -> str:
    """The sweep's returns per precision and seed, at 8000 steps and (for the runs that missed) at twice that."""
    if not sweep:
        return ""
    lines = [
        f"\n## D4PG at the package's {SWEEP} (`--sweep`)\n",
        f"On the CPU's own path. Runs under {BAR:.0f} at {STEPS} steps are run again for {2 * STEPS}.\n",
        "| precision | " + " | ".join(f"seed {s}" for s in SWEEP_SEEDS) + " | learn at 8000 |",
        "|---|" + "---:|" * (len(SWEEP_SEEDS) + 1),
    ]
    for precision in PRECISIONS:
        cells = []
        for seed in SWEEP_SEEDS:
            runs = sorted((r for r in sweep if r["precision"] == precision and r["seed"] == seed), key=lambda r: r["steps"])
            cells.append(" → ".join(f"{r['return']:.0f}" + (f" ({r['steps']})" if r["steps"] != STEPS else "") for r in runs))
        learned = sum(r["return"] >= BAR for r in sweep if r["precision"] == precision and r["steps"] == STEPS)
        lines.append(f"| {precision} | " + " | ".join(cells) + f" | {learned} of {len(SWEEP_SEEDS)} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--one", nargs=3, metavar=("ALGO", "PRECISION", "SEED"), help="one run, here (internal)")
    parser.add_argument("--overrides", default="{}", help="model keyword arguments as JSON (with --one)")
    parser.add_argument("--steps", type=int, default=STEPS, help="training steps (with --one)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--sweep", action="store_true", help="also D4PG at 5-step returns and 101 quantiles, 12 seeds")
    parser.add_argument("--sweep-only", action="store_true", help="the main runs from the results file; the sweep")
    args = parser.parse_args()
    if args.one:
        algo, precision, seed = args.one
        print(json.dumps(run_one(algo, precision, int(seed), json.loads(args.overrides), args.steps)))
        return
    jobs = [(cap, a, p, s) for cap in CAPS.values() for a in ALGOS for p in PRECISIONS for s in SEEDS]
    kept: dict = json.loads((RESULTS / "bf16_parity.json").read_text()) if args.sweep_only else {}
    with ThreadPoolExecutor(args.workers) as pool:
        results = kept["runs"] if kept else list(pool.map(lambda job: _spawn(*job), jobs))
        sweep: list[dict] = []
        if args.sweep or args.sweep_only:
            done = {(r["precision"], r["seed"], r["steps"]): r for r in kept.get("sweep", [])}

            def sweep_run(precision: str, seed: int, steps: int) -> dict:
                found = done.get((precision, seed, steps))
                return found if found is not None else _spawn(None, "d4pg", precision, seed, SWEEP, steps)

            firsts = [(p, s, STEPS) for p in PRECISIONS for s in SWEEP_SEEDS]
            sweep = list(pool.map(lambda job: sweep_run(*job), firsts))
            missed = [(r["precision"], r["seed"], 2 * STEPS) for r in sweep if r["return"] < BAR]
            sweep += list(pool.map(lambda job: sweep_run(*job), missed))
    header = (
        "# bf16 parity on Pendulum-v1: D4TD3 and D4PG, fp32 against bf16, per CPU path\n\n"
        f"The package's defaults (prioritized replay; each algorithm's parts) with {SETTINGS}, "
        f"net_arch {NET_ARCH}, {STEPS} steps; return: the mean of 10 deterministic episodes (reset seed 123 on). "
        f"A run learns at a return of at least {BAR:.0f}; parity: bf16 learns on as many seeds as fp32. Paths: "
        "the CPU's own (no cap) and emulated bfloat16 (`ONEDNN_MAX_CPU_ISA=AVX2`); `benchmarks/bf16_parity.py`.\n\n"
    )
    data = {"settings": {**SETTINGS, "steps": STEPS, "bar": BAR}, "runs": results, "sweep": sweep}
    write_results("bf16_parity", data, header + table(results) + sweep_table(sweep))


if __name__ == "__main__":
    main()
