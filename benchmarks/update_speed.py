"""Time per gradient step: D4TD3 vs SB3's TD3 vs sb3-contrib's TQC, on a pre-filled buffer.

Run from the repository root: ``python -m benchmarks.update_speed`` (about 2-4 minutes on 2 quiet cores).

Every model gets the same dummy environment (obs 339, actions 22: the L2M walker's sizes), ``net_arch``, batch 256
and a buffer of random transitions. The like-for-like columns use SB3's uniform ``ReplayBuffer`` for all, so that
only the update itself is compared; "D4TD3 (paper)" adds the n-step (n=5) prioritized buffer, its sampling,
priority updates and beta annealing; "TD3-like" is D4TD3's code with the distributional critic off. TD3 and D4TD3
update the actor every 2nd step (``policy_delay=2``) and each timed call runs an even number of gradient steps;
TQC updates its actor (and entropy coefficient) every step. "bf16" columns are the same D4TD3 models with
``precision="bf16"``; "bf16 autocast" is that model without its bfloat16 weight shadows (plain autocast, which casts
every weight on every pass), to show what the shadows and their fused Adam step save; "bf16 first" is "bf16" with
TD3's actor rule (``actor_critic="first"``: the actor step runs through critic 1 only, where D4TD3's default runs
through both and takes per sample the one with the lower mean), to show what that choice costs. Algorithms are timed in
interleaved rounds; each time is the median over rounds, each ratio the median of the rounds' ratios.

GFLOP/s: the matmul FLOPs of one gradient step (counted by ``torch.utils.flop_counter``, forward and backward)
over its time, beside a bare 256x512x512 matmul in fp32 and in bf16 timed in the same run.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import gymnasium as gym
import numpy as np
import torch as th
from sb3_contrib import TQC
from stable_baselines3 import TD3
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.logger import Logger
from torch.utils.flop_counter import FlopCounterMode

from benchmarks.common import time_per_call, write_results
from sb3_d4td3 import D4TD3

OBS_DIM, ACT_DIM, BATCH = 339, 22, 256
MODEL_NAMES = [
    "TD3",
    "TQC",
    "D4TD3",
    "D4TD3 (paper)",
    "TD3-like",
    "D4TD3 bf16 autocast",
    "D4TD3 bf16",
    "D4TD3 (paper) bf16",
    "D4TD3 bf16 first",
]
# result key -> (column title, numerator, denominator)
RATIOS = {
    "ratio_d4td3_td3": ("D4TD3/TD3", "D4TD3", "TD3"),
    "ratio_d4td3_tqc": ("D4TD3/TQC", "D4TD3", "TQC"),
    "ratio_d4td3_paper_td3": ("D4TD3 (paper)/TD3", "D4TD3 (paper)", "TD3"),
    "ratio_td3like_td3": ("TD3-like/TD3", "TD3-like", "TD3"),
    "ratio_d4td3_bf16_autocast_td3": ("D4TD3 bf16 autocast/TD3", "D4TD3 bf16 autocast", "TD3"),
    "ratio_d4td3_bf16_td3": ("D4TD3 bf16/TD3", "D4TD3 bf16", "TD3"),
    "ratio_d4td3_paper_bf16_td3": ("D4TD3 (paper) bf16/TD3", "D4TD3 (paper) bf16", "TD3"),
    "ratio_d4td3_bf16_first_td3": ("D4TD3 bf16 first/TD3", "D4TD3 bf16 first", "TD3"),
}


class DummyEnv(gym.Env):
    """Random observations of the L2M walker's sizes; never terminates."""

    observation_space = gym.spaces.Box(-10.0, 10.0, (OBS_DIM,), np.float32)
    action_space = gym.spaces.Box(0.0, 1.0, (ACT_DIM,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self.observation_space.sample(), {}

    def step(self, action):
        return self.observation_space.sample(), 0.0, False, False, {}


def make_models(net_arch: list[int], device: str) -> dict:
    def common() -> dict:  # fresh dicts: SB3 writes into policy_kwargs
        policy_kwargs = {"net_arch": net_arch}
        return {"policy_kwargs": policy_kwargs, "buffer_size": 4096, "learning_starts": 0, "device": device, "seed": 0}

    autocast_only = D4TD3("MlpPolicy", DummyEnv(), n_steps=1, prioritized_replay=False, precision="bf16", **common())
    autocast_only.policy.online_shadows = lambda: (None, None)  # plain autocast: no bfloat16 weight shadows
    return {
        "TD3": TD3("MlpPolicy", DummyEnv(), replay_buffer_class=ReplayBuffer, **common()),
        "TQC": TQC("MlpPolicy", DummyEnv(), replay_buffer_class=ReplayBuffer, **common()),
        "D4TD3": D4TD3("MlpPolicy", DummyEnv(), n_steps=1, prioritized_replay=False, **common()),
        "D4TD3 (paper)": D4TD3("MlpPolicy", DummyEnv(), **common()),  # n-step 5, prioritized replay
        "D4TD3 bf16 autocast": autocast_only,
        "D4TD3 bf16": D4TD3("MlpPolicy", DummyEnv(), n_steps=1, prioritized_replay=False, precision="bf16", **common()),
        "D4TD3 (paper) bf16": D4TD3("MlpPolicy", DummyEnv(), precision="bf16", **common()),
        # TD3's actor rule: the actor step backpropagates through critic 1 only (the default: both, per sample the
        # one with the lower mean)
        "D4TD3 bf16 first": D4TD3(
            "MlpPolicy", DummyEnv(), n_steps=1, prioritized_replay=False, precision="bf16", actor_critic="first", **common()
        ),
        # the same code path with the distributional critic off: TD3 on the batched critics
        "TD3-like": D4TD3(
            "MlpPolicy",
            DummyEnv(),
            n_steps=1,
            prioritized_replay=False,
            distributional=False,
            actor_critic="first",
            **common(),
        ),
    }


def fill(model, n: int = 4096, seed: int = 0) -> None:
    """Add ``n`` random transitions (1% terminal) to the model's buffer, without a logger's output."""
    rng = np.random.default_rng(seed)
    model.set_logger(Logger(folder=None, output_formats=[]))
    buffer = model.replay_buffer
    obs = rng.uniform(-1, 1, (n + 1, 1, OBS_DIM)).astype(np.float32)
    actions = rng.uniform(-1, 1, (n, 1, ACT_DIM)).astype(np.float32)
    rewards, dones = rng.standard_normal((n, 1)), rng.random((n, 1)) < 0.01
    for i in range(n):
        buffer.add(obs[i], obs[i + 1], actions[i], rewards[i], dones[i], [{}])


def flops_per_step(model, steps: int) -> float:
    """Matmul FLOPs of one gradient step (forward and backward), averaged over ``steps`` (an even number)."""
    with FlopCounterMode(display=False) as counter:
        model.train(gradient_steps=steps, batch_size=BATCH)
    return counter.get_total_flops() / steps


def matmul_gflops(device: str, dtype: th.dtype, size: tuple[int, int, int] = (256, 512, 512)) -> float:
    """GFLOP/s of a bare (m x k) @ (k x n) matmul: the peer of the models' rates."""
    m, k, n = size
    a, b = th.randn(m, k, device=device, dtype=dtype), th.randn(k, n, device=device, dtype=dtype)

    def call() -> None:
        th.mm(a, b)
        if a.is_cuda:  # kernels are asynchronous: time their completion
            th.cuda.synchronize()

    seconds = time_per_call(call, repeats=200, warmup=20)
    return 2 * m * k * n / seconds / 1e9


#: where a gradient step's time goes: (part, aten op name fragments); parts annotated in the step come first
MATMUL_OPS = ("aten::mm", "aten::bmm", "aten::baddbmm", "aten::addmm", "aten::matmul", "aten::linear")
CAST_OPS = ("aten::to", "aten::_to_copy", "aten::copy_")
#: the model whose step :func:`step_breakdown` splits in the results
BREAKDOWN = "D4TD3 (paper) bf16"
PARTS = ("matmuls", "quantile loss", "Adam", "soft update", "buffer", "casts", "other ops", "Python and autograd")


def step_breakdown(model, steps: int) -> dict[str, float]:
    """Where ``steps`` gradient steps of ``model`` spend their time, in ms per step (torch's profiler; self times of
    the ops, each counted once): the matmuls (forward and backward), the quantile loss (its kernel, forward and
    backward), Adam, the target networks' soft update, the buffer (sampling and priority updates), casts, other ops,
    and what no op accounts for (Python, the autograd engine: the step's wall time less the ops').
    """
    from unittest import mock

    from torch.autograd.profiler import record_function
    from torch.profiler import ProfilerActivity, profile

    from sb3_d4td3.common import precision
    from sb3_d4td3.d4td3 import d4td3 as algorithm

    def labelled(label: str, fn):
        def run(*args, **kwargs):
            with record_function(f"part: {label}"):
                return fn(*args, **kwargs)

        return run

    buffer = model.replay_buffer
    patches = [
        mock.patch.object(algorithm, "quantile_huber_loss", labelled("quantile loss", algorithm.quantile_huber_loss)),
        mock.patch.object(algorithm, "soft_update", labelled("soft update", algorithm.soft_update)),
        mock.patch.object(precision, "adam_step", labelled("Adam", precision.adam_step)),
        mock.patch.object(buffer, "sample", labelled("buffer", buffer.sample)),
    ]
    if hasattr(buffer, "update_priorities"):
        patches.append(mock.patch.object(buffer, "update_priorities", labelled("buffer", buffer.update_priorities)))
    for patch in patches:
        patch.start()
    try:
        model.train(gradient_steps=steps, batch_size=BATCH)  # warm
        start = time.perf_counter()
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            model.train(gradient_steps=steps, batch_size=BATCH)
        wall = time.perf_counter() - start
    finally:
        for patch in patches:
            patch.stop()

    def part_of(event) -> str | None:  # an annotated part (or the quantile loss's backward node)
        if event.name.startswith("part: "):
            return event.name[len("part: ") :]
        return "quantile loss" if "quantile" in event.name.lower() else None

    totals = dict.fromkeys(PARTS, 0.0)
    for event in prof.events():
        parent = event.cpu_parent
        while parent is not None and part_of(parent) is None:
            parent = parent.cpu_parent
        if parent is not None:
            continue  # inside a part: counted in the part's whole time
        part = part_of(event)
        if part is not None:  # the part's whole time (its kernels are C called from Python: no op of their own)
            totals[part] += event.cpu_time_total / 1e3
        else:
            name = event.name
            part = "matmuls" if name in MATMUL_OPS else "casts" if name in CAST_OPS else "other ops"
            totals[part] += event.self_cpu_time_total / 1e3  # ms
    totals["Python and autograd"] = max(0.0, 1e3 * wall - sum(totals.values()))
    return {part: ms / steps for part, ms in totals.items()}


def round_ratios(times: dict[str, list[float]], num: str, den: str) -> list[float]:
    """Each round's ratio of model ``num``'s time to model ``den``'s (timed seconds apart in that round)."""
    return [a / b for a, b in zip(times[num], times[den], strict=True)]


def cpu_time_per_call(fn, repeats: int, warmup: int = 3) -> float:
    """As ``benchmarks.common.time_per_call``, in process CPU seconds (all threads): robust to other load."""
    return time_per_call(fn, repeats, warmup, clock=time.process_time)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--archs", default="512,512,256;256,256", help="net_arch list, ';'-separated")
    parser.add_argument("--threads", default="1,2", help="torch thread counts")
    parser.add_argument("--steps", type=int, default=16, help="gradient steps per timed call (even)")
    parser.add_argument("--rounds", type=int, default=5, help="interleaved timing rounds")
    parser.add_argument("--device", default="cpu")
    parser.add_argument(
        "--clock", choices=("wall", "cpu"), default="wall", help="wall time, or process CPU time (for a busy machine)"
    )
    parser.add_argument("--note", default="", help="said after the load average (e.g. what was paused meanwhile)")
    parser.add_argument(
        "--name", default="", help="result file name (default: update_speed, or update_speed_<device type> off the CPU)"
    )
    args = parser.parse_args()
    assert args.steps % 2 == 0, "--steps must be even (policy_delay=2)"
    archs = [[int(n) for n in arch.split(",")] for arch in args.archs.split(";")]
    threads = [int(n) for n in args.threads.split(",")] if args.device == "cpu" else [th.get_num_threads()]
    load_before = os.getloadavg()[0]
    results, rows, rate_rows, spreads, parts_rows = [], [], [], [], []
    for net_arch in archs:
        th.set_num_threads(1)
        models = make_models(net_arch, args.device)
        for model in models.values():
            fill(model)
        flops = {name: flops_per_step(model, args.steps) for name, model in models.items()}
        for n_threads in threads:
            th.set_num_threads(n_threads)
            times = {name: [] for name in models}
            for _ in range(args.rounds):
                for name, model in models.items():

                    def step(model=model):
                        model.train(gradient_steps=args.steps, batch_size=BATCH)

                    timer = time_per_call if args.clock == "wall" else cpu_time_per_call
                    times[name].append(timer(step, repeats=1, warmup=1) / args.steps)
            ms = {name: 1e3 * statistics.median(t) for name, t in times.items()}
            peers = {
                str(dtype).removeprefix("torch."): matmul_gflops(args.device, dtype) for dtype in (th.float32, th.bfloat16)
            }
            ratios_by_round = {key: round_ratios(times, num, den) for key, (_, num, den) in RATIOS.items()}
            entry = {
                "net_arch": net_arch,
                "threads": n_threads,
                "ms_per_gradient_step": ms,
                "gflop_per_gradient_step": {name: f / 1e9 for name, f in flops.items()},
                "gflops": {name: flops[name] / (1e6 * ms[name]) for name in models},
                "bare_matmul_gflops": peers,
                # each ratio: the median over rounds of the round's ratio (the two measured seconds apart)
                **{key: statistics.median(by_round) for key, by_round in ratios_by_round.items()},
                # and its lowest and highest round: how far this machine's speed moved the ratio during the run
                "ratio_range_over_rounds": {key: [min(by_round), max(by_round)] for key, by_round in ratios_by_round.items()},
            }
            entry["bf16_share_of_bare_matmul"] = entry["gflops"]["D4TD3 bf16"] / peers["bfloat16"]
            arch = "[" + ", ".join(map(str, net_arch)) + "]"
            if args.device == "cpu":
                parts = step_breakdown(models[BREAKDOWN], args.steps)
                entry["breakdown_ms"] = {BREAKDOWN: parts}
                cells = " | ".join(f"{parts[part]:.2f}" for part in PARTS)
                parts_rows.append(f"| {arch} | {n_threads} | {cells} | {sum(parts.values()):.1f} |")
            results.append(entry)
            times_cells = " | ".join(f"{ms[name]:.1f}" for name in MODEL_NAMES)
            ratios = " | ".join(f"{entry[key]:.2f}" for key in RATIOS)
            rows.append(f"| {arch} | {n_threads} | {times_cells} | {ratios} |")
            low, high = entry["ratio_range_over_rounds"]["ratio_d4td3_bf16_td3"]
            share = entry["bf16_share_of_bare_matmul"]
            spreads.append(
                f"{arch}, {n_threads} thread(s): {low:.2f} to {high:.2f} (step at {share:.0%} of the bare bf16 matmul)"
            )
            rates = " | ".join(f"{entry['gflops'][name]:.0f}" for name in MODEL_NAMES)
            rate_rows.append(f"| {arch} | {n_threads} | {rates} | {peers['float32']:.0f} | {peers['bfloat16']:.0f} |")
            print(rows[-1], rate_rows[-1], sep="\n", flush=True)
    load = (round(load_before, 2), round(os.getloadavg()[0], 2))
    names = MODEL_NAMES
    header = (
        f"# Time per gradient step (ms, {args.clock} clock), batch {BATCH}, obs {OBS_DIM}, act {ACT_DIM}, "
        f"device {args.device}\n\n"
        "Same uniform ReplayBuffer for TD3, TQC and D4TD3; D4TD3 (paper) adds the 5-step prioritized buffer; bf16: "
        '`precision="bf16"`. '
        f"Each timed call runs {args.steps} consecutive gradient steps of one model (a training loop's steady state; "
        f"the models take turns, {args.rounds} rounds, medians; a ratio is the median of the rounds' ratios). "
        "bf16 autocast: the same model without its bfloat16 weight shadows (plain autocast casts). "
        f"Load average (1 min) before / after: {load[0]} / "
        f"{load[1]}{f' ({args.note})' if args.note else ''}.\n\n"
        "TD3-like: D4TD3 with `distributional=False, n_steps=1, prioritized_replay=False, actor_critic='first'`. "
        "D4TD3 bf16 first: D4TD3 bf16 with TD3's actor rule, `actor_critic='first'` (the actor step through critic 1 "
        "only; the default goes through both).\n\n"
        f"| net_arch | threads | {' | '.join(names)} | {' | '.join(title for title, _, _ in RATIOS.values())} |\n"
        f"|---|---|{'---|' * (len(names) + len(RATIOS))}\n"
    )
    spread = "\n\nD4TD3 bf16/TD3, lowest and highest round: " + "; ".join(spreads) + "."
    rates_table = spread + (
        "\n\n## GFLOP/s (matmul FLOPs of a gradient step over its time; bare 256x512x512 matmul as the peer)\n\n"
        f"| net_arch | threads | {' | '.join(names)} | matmul fp32 | matmul bf16 |\n"
        f"|---|---|{'---|' * (len(names) + 2)}\n" + "\n".join(rate_rows)
    )
    if parts_rows:
        rates_table += (
            f"\n\n## Where a step goes: {BREAKDOWN}, ms per gradient step (torch's profiler)\n\n"
            "Matmuls forward and backward, the quantile loss (forward and backward), Adam, the soft update, the buffer "
            "(sampling, priorities), casts, other ops; Python and autograd: the step's wall time less its ops'. The "
            "profiler's own overhead makes the total larger than the timed step.\n\n"
            f"| net_arch | threads | {' | '.join(PARTS)} | total |\n|---|---|{'---|' * (len(PARTS) + 1)}\n"
            + "\n".join(parts_rows)
        )
    settings = {"batch_size": BATCH, "steps_per_call": args.steps, "rounds": args.rounds}
    settings.update(device=args.device, clock=args.clock, load_average_1min_before_after=load, note=args.note)
    name = args.name or ("update_speed" if args.device == "cpu" else f"update_speed_{th.device(args.device).type}")
    write_results(name, {"settings": settings, "results": results}, header + "\n".join(rows) + rates_table)


if __name__ == "__main__":
    main()
