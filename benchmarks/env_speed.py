"""L2MWalkAround-v0 speed: env steps/s against raw ``mj_step``, and against the original measured in the same run.

``python -m benchmarks.env_speed`` (``--quick`` for a short smoke run). Measures, in one process:

- raw MuJoCo: ``mj_step`` of the ``dynamics="mujoco"`` model over the same 0.01 s per step, random excitations,
  reset on a fall;
- the ``dynamics="mujoco"`` env (unwrapped, and through ``gym.make`` with its wrappers) with random actions, resets
  included;
- the parts of an env step (target field, body readout);
- ``SubprocVecEnv`` throughput with 1, 2, 4 and 22 workers of the default env (bounded by the machine's cores);
- the ``dynamics="osim"`` env (the default; the original's muscles, contact and limits computed between MuJoCo steps, by the
  compiled kernel where built, else in NumPy): steps per CPU-second with its default backend and with NumPy's, the
  time per step split into MuJoCo (``mj_step`` from the same states), the forces (the rest of ``sim.step``) and the
  rest of the env step, and the step's own profile: physics (``mj_step1``/``mj_step2``), muscles (fibre and
  activation states, path lengths), contact (Hunt-Crossley, coordinate limits, path-correction torques). Against raw
  ``mj_step`` its ratio means nothing: its forces come from outside MuJoCo.

- side by side with the original (osim-rl 3.0.11 on OpenSim 4.6, in its own environment: ``make original``) on the
  same two workloads, random excitations on the 3D model with resets and the reflex walk on the planar model, in
  interleaved rounds: each one's steps per CPU-second, their ratio, each one's step split. Without the original
  installed, ours only and no ratio: no stored figure stands in for it.

Writes ``benchmarks/results/env_speed.{json,md}``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import gymnasium as gym
import mujoco
import numpy as np

import sb3_d4td3  # noqa: F401  (registers the env)
from benchmarks.common import time_per_call, write_results
from sb3_d4td3.envs.l2m.env import FALL_HEIGHT, L2MWalkAroundEnv
from sb3_d4td3.envs.l2m.model import INIT_KEYFRAME, load_params
from sb3_d4td3.envs.l2m.observation import N_BODY, N_FIELD
from sb3_d4td3.envs.l2m.osim_sim import OsimSimulator

TARGET_OVERHEAD = 1.3
TARGET_SPEEDUP = 100.0
ROOT = Path(__file__).resolve().parents[1]
#: the original env's own environment (``make original``) and osim-rl's patched source (its reflex controller)
ORIGINAL_PYTHON = ROOT / ".venv-original" / "bin" / "python"
OSIM_RL_SOURCE = ROOT / ".venv-original" / "src" / "osim-rl-3.0.11"
REFERENCE = ROOT.parent / "shared" / "reference"
#: the side-by-side workloads (benchmarks/original_speed.py says what each is) and their steps: (ours, the original)
WORKLOADS = {"random_3d": (3000, 300), "reflex_2d": (1000, 300)}
OURS_PARTS = ("physics", "muscles", "contact", "observation", "reset", "rest")


def _actions(n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(0.0, 1.0, size=(n, 22)).astype(np.float32)


def _clocks() -> tuple[float, float]:
    return time.perf_counter(), time.process_time()


def _rates(n: int, start: tuple[float, float]) -> tuple[float, float]:
    """Steps per wall-clock second and per CPU-second since ``start``."""
    wall, cpu = _clocks()
    return n / (wall - start[0]), n / (cpu - start[1])


def raw_steps_per_s(env: L2MWalkAroundEnv, actions: np.ndarray) -> tuple[float, float]:
    """Raw ``mj_step`` of the env's model, ``n_substeps`` per action, reset to the keyframe on a fall."""
    m, d, n = env.model, mujoco.MjData(env.model), env.n_substeps
    key = m.key(INIT_KEYFRAME).id
    mujoco.mj_resetDataKeyframe(m, d, key)
    start = _clocks()
    for a in actions:
        d.ctrl[:] = a
        mujoco.mj_step(m, d, n)
        if d.qpos[1] < FALL_HEIGHT:
            mujoco.mj_resetDataKeyframe(m, d, key)
    return _rates(len(actions), start)


def env_steps_per_s(env: gym.Env, actions: np.ndarray) -> tuple[float, float, int]:
    """Random-action env steps per wall and per CPU second, resets included; and the number of episodes."""
    env.reset(seed=0)
    episodes = 0
    start = _clocks()
    for a in actions:
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()
            episodes += 1
    return (*_rates(len(actions), start), episodes)


def vec_steps_per_s(n_envs: int, seconds: float) -> float:
    """Total env steps per second of a SubprocVecEnv of ``n_envs`` workers with random actions."""
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import SubprocVecEnv

    venv = make_vec_env("L2MWalkAround-v0", n_envs=n_envs, seed=0, vec_env_cls=SubprocVecEnv)
    try:
        venv.reset()
        rng = np.random.default_rng(0)
        for _ in range(10):  # warm up
            venv.step(rng.uniform(0, 1, (n_envs, 22)).astype(np.float32))
        steps, start = 0, time.perf_counter()
        while time.perf_counter() - start < seconds:
            venv.step(rng.uniform(0, 1, (n_envs, 22)).astype(np.float32))
            steps += n_envs
        return steps / (time.perf_counter() - start)
    finally:
        venv.close()


def _osim_env(backend: str = "auto") -> L2MWalkAroundEnv:
    env = L2MWalkAroundEnv(dynamics="osim")
    if backend != "auto":
        env.sim = OsimSimulator(env.model, env.data, load_params(), env.n_substeps, backend=backend)
    return env


def osim_split(n_steps: int, repeats: int, numpy_steps: int) -> dict:
    """The ``"osim"`` env: steps per CPU-second (random actions, resets included) with its default backend (the
    compiled kernel where built) and with the NumPy one, and CPU microseconds per step by part.

    Parts: ``sim_step`` (``env.sim.step``, timed around each call), ``mujoco`` (``mj_step`` x ``n_substeps`` from the
    same states on a copy of the data, forces held: MuJoCo's share of ``sim_step``), ``forces`` (the rest of
    ``sim_step``: muscles, contact, limits, path corrections, the binding), ``env_rest`` (observation, reward,
    target field, resets); then the kernel's own profile (``profiled_*``: physics, muscles, contact, its clock calls
    included) and the observation (body readout and target field).
    """
    env = _osim_env()
    actions = _actions(n_steps, seed=1)
    rates = [env_steps_per_s(env, actions)[:2] for _ in range(repeats)]
    wall, cpu = np.median(rates, axis=0).tolist()
    numpy_cpu = env_steps_per_s(_osim_env("numpy"), actions[:numpy_steps])[1]
    sim, m = env.sim, env.model
    copy, clock = mujoco.MjData(m), time.process_time
    parts = dict.fromkeys(("total", "sim_step", "mujoco"), 0.0)
    step = sim.step

    def timed_step(excitation: np.ndarray) -> None:
        t0 = clock()
        step(excitation)
        parts["sim_step"] += clock() - t0

    sim.step = timed_step  # an instance attribute, removed below
    env.reset(seed=0)
    for a in actions:
        mujoco.mj_copyData(copy, m, env.data)
        t0 = clock()
        mujoco.mj_step(m, copy, env.n_substeps)
        t1 = clock()
        _, _, term, trunc, _ = env.step(a)
        parts["mujoco"] += t1 - t0
        parts["total"] += clock() - t1
        if term or trunc:
            env.reset()
    del sim.step
    split = {k: 1e6 * v / n_steps for k, v in parts.items()}
    split["forces"] = split["sim_step"] - split["mujoco"]
    split["env_rest"] = split.pop("total") - split["sim_step"]
    env.reset(seed=0)
    sim.profile = True
    sim.timers = dict.fromkeys(sim.timers, 0.0)
    steps = 0
    for a in actions[: max(n_steps // 2, 1)]:
        _, _, term, trunc, _ = env.step(a)
        steps += 1
        if term or trunc:
            env.reset()
    sim.profile = False
    r, body, field = env.body_reader, np.empty(N_BODY), np.empty(N_FIELD)
    fibre, feet = sim.muscles.observation(), sim.contact.foot_force
    observation = time_per_call(lambda: r.read(env.data, body, fibre, feet), 2000)
    observation += time_per_call(lambda: env.field.local_field(r.position, r.yaw, out=field), 2000)
    split |= {f"profiled_{k}": 1e6 * v / steps for k, v in sim.timers.items()}
    split["observation"] = 1e6 * observation
    return {
        "backend": sim.backend,
        "steps_per_s": wall,
        "steps_per_cpu_s": cpu,
        "numpy_steps_per_cpu_s": numpy_cpu,
        "timestep": env.model.opt.timestep,
        "n_substeps": env.n_substeps,
        "muscle_substeps": sim.muscle_substeps,
        "us_per_step": split,
    }


def _ours_episode_source(workload: str):
    """Our env and a function ``action(obs, step)`` for the workload; the reset's keyword arguments."""
    if workload == "random_3d":
        env = L2MWalkAroundEnv(model="3D", difficulty=3, dynamics="osim")
        actions = np.random.default_rng(0).uniform(0.0, 1.0, (WORKLOADS[workload][0], 22))
        return env, (lambda obs, i: actions[i]), {}
    if str(OSIM_RL_SOURCE) not in sys.path:
        sys.path.append(str(OSIM_RL_SOURCE))  # osim-rl's reflex controller (NumPy only), patched as the original's
    from osim.control.osim_loco_reflex_song2019 import OsimReflexCtrl

    walk = np.load(REFERENCE / "l2m2019_reflex_walk_2d.npz")
    env = L2MWalkAroundEnv(model="2D", difficulty=0, dynamics="osim", obs_as_dict=True)
    controller, params = OsimReflexCtrl(mode="2D", dt=0.01), walk["params"]

    def action(obs, i):
        controller.set_control_params(params)
        return np.asarray(controller.update(obs), dtype=np.float64)

    return env, action, {"options": {"init_pose": walk["init_pose"]}}


def ours_workload(workload: str, n_steps: int, profile: bool = False) -> dict:
    """Our default env (``dynamics="osim"``) on a workload: steps per CPU-second, resets included; with ``profile``,
    CPU microseconds per step by part (the kernel's physics, muscles and contact, the observation, the resets, the
    rest of ``step``; the profile's clock calls included, so its rate is not the one reported)."""
    env, action, reset_kwargs = _ours_episode_source(workload)
    sim = env.sim
    totals = dict.fromkeys(("observation", "reset"), 0.0)
    observation = env._observation
    if profile:
        sim.profile, sim.timers = True, dict.fromkeys(sim.timers, 0.0)

        def timed_observation(*args, **kwargs):
            t0 = time.process_time()
            try:
                return observation(*args, **kwargs)
            finally:
                totals["observation"] += time.process_time() - t0

        env._observation = timed_observation
    obs, _ = env.reset(seed=0, **reset_kwargs)
    if profile:
        totals["observation"], sim.timers = 0.0, dict.fromkeys(sim.timers, 0.0)
    resets, start = 0, time.process_time()
    for i in range(n_steps):
        obs, _, terminated, truncated, _ = env.step(action(obs, i))
        if terminated or truncated:
            t0 = time.process_time()
            obs, _ = env.reset(seed=resets + 1, **reset_kwargs)
            totals["reset"] += time.process_time() - t0
            resets += 1
    cpu = time.process_time() - start
    result = {"workload": workload, "n_steps": n_steps, "resets": resets, "steps_per_cpu_s": n_steps / cpu}
    if profile:
        parts = {**{k: sim.timers[k] for k in ("physics", "muscles", "contact")}, **totals}
        parts["rest"] = cpu - sum(parts.values())
        result["us_per_step"] = {k: 1e6 * parts[k] / n_steps for k in OURS_PARTS}
    env.close()
    return result


def original_workload(workload: str, n_steps: int) -> dict | None:
    """The original on a workload, in its own environment (``make original``); None where it is not installed."""
    if not ORIGINAL_PYTHON.is_file():
        return None
    command = [str(ORIGINAL_PYTHON), str(ROOT / "benchmarks" / "original_speed.py"), workload, str(n_steps)]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    out = subprocess.run(command, capture_output=True, text=True, check=True, env=env).stdout
    return json.loads(out.strip().splitlines()[-1])


def side_by_side(repeats: int, quick: bool = False) -> dict:
    """Both envs on both workloads in this run, interleaved, one core each in turn: our steps per CPU-second, the
    original's, their ratio (median over ``repeats`` rounds, each round's ratio of the two measured side by side),
    and each one's step split. Without the original installed: ours only, no ratio."""
    out: dict = {}
    for workload, (n_ours, n_original) in WORKLOADS.items():
        if workload == "reflex_2d" and not OSIM_RL_SOURCE.is_dir():
            out[workload] = {"skipped": "osim-rl's reflex controller is not installed (`make original`)"}
            continue
        if quick:
            n_ours, n_original = n_ours // 10, n_original // 10
        rounds = []
        for _ in range(repeats):
            ours = ours_workload(workload, n_ours)
            original = original_workload(workload, n_original)
            rounds.append((ours, original))
        ours_rates = [r[0]["steps_per_cpu_s"] for r in rounds]
        entry: dict = {"ours_steps_per_cpu_s": float(np.median(ours_rates)), "ours_rounds": ours_rates}
        entry["ours_split_us"] = ours_workload(workload, n_ours, profile=True)["us_per_step"]
        entry["ours_resets"] = rounds[0][0]["resets"]
        if rounds[0][1] is not None:
            originals = [r[1]["steps_per_cpu_s"] for r in rounds]
            ratios = [o["steps_per_cpu_s"] / r["steps_per_cpu_s"] for o, r in rounds]
            entry.update(original_steps_per_cpu_s=float(np.median(originals)), original_rounds=originals)
            entry.update(ratio=float(np.median(ratios)), ratio_rounds=ratios, original_resets=rounds[0][1]["resets"])
            entry["original_split_us"] = rounds[0][1]["us_per_step"]
        out[workload] = entry
    return out


def side_by_side_table(sbs: dict) -> str:
    """The markdown of :func:`side_by_side`."""
    have_original = all("ratio" in e for e in sbs.values())
    skipped = {w: e["skipped"] for w, e in sbs.items() if "skipped" in e}
    sbs = {w: e for w, e in sbs.items() if w not in skipped}
    lines = [
        "\n## Side by side with the original (one core each, CPU time, the same run)\n",
        "Workloads: `random_3d`, the 3D model at difficulty 3 with uniform random excitations, reset on every fall; "
        "`reflex_2d`, osim-rl's reflex controller on the planar model from the reference walk's init pose. The "
        "original: osim-rl 3.0.11's `L2M2019Env` on OpenSim 4.6 (`make original`, its own environment; "
        "`benchmarks/original_speed.py`). Ratio: the median of the rounds' ratios.\n",
        "| workload | ours (steps/CPU-s) | the original | ratio | rounds' ratios | target |",
        "|---|---:|---:|---:|---|---:|",
    ]
    for workload, e in sbs.items():
        if have_original:
            rounds = ", ".join(f"{r:.0f}" for r in e["ratio_rounds"])
            lines.append(
                f"| {workload} | {e['ours_steps_per_cpu_s']:,.0f} | {e['original_steps_per_cpu_s']:,.1f} | "
                f"**{e['ratio']:.0f}x** | {rounds} | >= {TARGET_SPEEDUP:.0f}x |"
            )
        else:
            lines.append(f"| {workload} | {e['ours_steps_per_cpu_s']:,.0f} | not installed | none | | |")
    lines += [f"| {workload} | not run: {why} | | | | |" for workload, why in skipped.items()]
    if not have_original:
        lines.append("\nThe original is not installed here (`make original`): no ratio is given.")
    lines.append("\nCPU microseconds per step, by part (resets spread over the steps):\n")
    for workload, e in sbs.items():
        ours = ", ".join(f"{k} {v:,.0f}" for k, v in e["ours_split_us"].items())
        line = f"- `{workload}`, ours ({e['ours_resets']} resets): {ours}"
        if "original_split_us" in e:
            original = ", ".join(f"{k} {v:,.0f}" for k, v in e["original_split_us"].items())
            line += f"; the original ({e['original_resets']} resets): {original}"
        lines.append(line)
    lines.append(
        "\nThe original's integration (physics, muscles and contact in one Simbody call) is not split further; ours: "
        "the kernel's profile (its clock calls included)."
    )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short run (smoke test), 1 and 2 workers only")
    args = parser.parse_args(argv)
    n_steps, repeats = (2_000, 1) if args.quick else (10_000, 5)
    workers, seconds = ((1, 2), 1.0) if args.quick else ((1, 2, 4, 22), 5.0)

    load_before = os.getloadavg()[0]
    env = L2MWalkAroundEnv(dynamics="mujoco")
    wrapped = gym.make("L2MWalkAround-v0", dynamics="mujoco")
    actions = _actions(n_steps)
    raw, ours, made, episodes = [], [], [], 0
    for _ in range(repeats):  # interleaved, so that load changes hit every variant alike
        raw.append(raw_steps_per_s(env, actions))
        *rates, episodes = env_steps_per_s(env, actions)
        ours.append(rates)
        made.append(env_steps_per_s(wrapped, actions)[:2])
    # medians of (per wall-second, per CPU-second)
    (raw_rate, raw_cpu), (env_rate, env_cpu), (make_rate, make_cpu) = (
        np.median(x, axis=0).tolist() for x in (raw, ours, made)
    )

    env.reset(seed=0)
    r, body, field = env.body_reader, np.empty(N_BODY), np.empty(N_FIELD)
    parts_us = {
        "target_field": 1e6 * time_per_call(lambda: env.field.local_field(r.position, r.yaw, out=field), 2000),
        "body_readout": 1e6 * time_per_call(lambda: r.read(env.data, body), 2000),
        "mj_step_x_substeps": 1e6 / raw_rate,
    }
    vec = {n: vec_steps_per_s(n, seconds) for n in workers}
    osim = osim_split(200 if args.quick else 1_000, repeats=1 if args.quick else 3, numpy_steps=100 if args.quick else 300)

    sbs = side_by_side(1 if args.quick else 3, quick=args.quick)
    overhead, overhead_cpu = raw_rate / env_rate, raw_cpu / env_cpu
    load = (load_before, os.getloadavg()[0])
    data = {
        "load_average_1min_before_after": load,
        "n_steps": n_steps,
        "repeats": repeats,
        "episodes_per_run": episodes,
        "n_substeps": env.n_substeps,
        "timestep": env.model.opt.timestep,
        "raw_mj_step_steps_per_s": raw_rate,
        "env_steps_per_s": env_rate,
        "gym_make_steps_per_s": make_rate,
        "raw_mj_step_steps_per_cpu_s": raw_cpu,
        "env_steps_per_cpu_s": env_cpu,
        "gym_make_steps_per_cpu_s": make_cpu,
        "overhead_vs_raw": overhead,
        "overhead_vs_raw_cpu": overhead_cpu,
        "overhead_target": TARGET_OVERHEAD,
        "speedup_target": TARGET_SPEEDUP,
        "parts_us_per_step": parts_us,
        "subproc_vec_env_steps_per_s": {str(n): v for n, v in vec.items()},
        "osim_dynamics": osim,
        "side_by_side": sbs,
    }
    rows = [
        "| measure | steps/s (wall) | steps/CPU-s | target |",
        "|---|---|---|---|",
        f"| raw `mj_step` ({env.n_substeps} x {env.model.opt.timestep * 1e3:g} ms) | {raw_rate:,.0f} | {raw_cpu:,.0f} | |",
        f'| `L2MWalkAroundEnv(dynamics="mujoco")` (random actions, resets included) | {env_rate:,.0f} | {env_cpu:,.0f} '
        "| >= 1,500 |",
        f"| the same through `gym.make` (with its wrappers) | {make_rate:,.0f} | {make_cpu:,.0f} | |",
        f"| env time / raw `mj_step` time | {overhead:.2f}x | {overhead_cpu:.2f}x | <= {TARGET_OVERHEAD}x |",
    ]
    rows += [f"| SubprocVecEnv, {n} worker{'s' * (n > 1)} (total, default dynamics) | {v:,.0f} | | |" for n, v in vec.items()]
    rows.append(
        f"\nParts of an env step: target field {parts_us['target_field']:.1f} us, body readout "
        f"{parts_us['body_readout']:.1f} us, physics {parts_us['mj_step_x_substeps']:.1f} us."
    )
    split = osim["us_per_step"]
    measured = ("sim_step", "mujoco", "forces", "env_rest", "observation")
    rows.append(
        f'\n`dynamics="osim"`, the default ({osim["n_substeps"]} x {osim["timestep"] * 1e3:g} ms physics steps, '
        f"{osim['muscle_substeps']} fibre step(s) each; backend {osim['backend']!r}): {osim['steps_per_s']:,.0f} steps/s "
        f"wall, {osim['steps_per_cpu_s']:,.0f} steps/CPU-s (the NumPy backend: {osim['numpy_steps_per_cpu_s']:,.0f}; "
        "against the original: the side-by-side section). CPU time per step: "
        + ", ".join(f"{k} {split[k]:,.0f} us" for k in measured)
        + " (`sim_step` = `mujoco`, MuJoCo's `mj_step` from the same states, + `forces`; `env_rest`: the rest of "
        "`env.step` and the resets). The step's own profile (its clock calls included): "
        + ", ".join(f"{k.removeprefix('profiled_')} {v:,.0f} us" for k, v in split.items() if k.startswith("profiled_"))
        + "."
    )
    table = "# L2MWalkAround-v0 speed (one core per process)\n\n" + "\n".join(rows)
    table += f"\n\nMedians of {repeats} interleaved runs of {n_steps} random-action steps ({episodes} episodes each)."
    table += f" SubprocVecEnv: {seconds:g} s of random actions per configuration on {os.cpu_count()} cores."
    table += f" Load average (1 min) before / after: {load[0]:.1f} / {load[1]:.1f}."
    table += "\n" + side_by_side_table(sbs)
    write_results("env_speed_quick" if args.quick else "env_speed", data, table)


if __name__ == "__main__":
    main()
