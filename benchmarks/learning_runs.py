"""The learning comparison's runs: same seeds and budget for every algorithm, resumable from checkpoints.

Run from the repository root (2 workers: one run per core, torch 1 thread each; safe to kill and restart; a run
alone on the machine may take every core with ``--threads``)::

    python -m benchmarks.learning_runs --workers 2          # every suite, seed-major order
    python -m benchmarks.learning_runs --suites mujoco --seeds 0
    python -m benchmarks.learning_runs --suites l2m2d --workers 2   # issue 15 (also l2m_long, ablation)
    python -m benchmarks.learning_runs --suites mujoco_bf16 l2m2d_bf16 --workers 2   # bf16 parity
    python -m benchmarks.learning_report                   # tables and curves from what has finished

Each run lives in ``benchmarks/results/learning/<suite>/<algo>/<env>_<seed + 1>/`` (the RL Zoo's layout, so
``rl_zoo3 all_plots`` and ``python -m sb3_d4td3.experiments`` read it) and, once done, holds ``result.json``. Its
checkpoint (model, replay buffer, state) is outside the work tree, in
``~/.cache/sb3_d4td3/learning/<suite>/<algo>/<env>_<seed + 1>/checkpoint/`` (``$SB3_D4TD3_CHECKPOINTS`` instead of
``~/.cache/sb3_d4td3/learning``); a ``checkpoint/`` left in the run's folder by an earlier runner is resumed from.
A suite with ``keep_checkpoint`` (``l2m_long``) keeps its final checkpoint: raise its ``n_timesteps`` and the same
command goes on from it (a result.json with fewer steps than the suite's budget counts as unfinished; its result is
kept in the longer run's ``milestones``). A finished
run short of its suite's ``min_updates`` (``l2m2d``'s resumed runs made 99,990 of 100k) is made again from the start
in ``redo/`` beside its checkpoints, resumable like any run, and replaces the old run's folder once it is done.
Evaluations are in ``evaluations.npz`` (the format of SB3's ``EvalCallback``) and Experiment 1's test episodes in
``test_episodes.csv``. A resumed run restarts its environments (the episode in progress at the checkpoint is lost)
and reseeds from the step.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

from benchmarks.common import machine_info
from benchmarks.learning_config import OUT, ROOT, SEEDS, SUITES, checkpoint_dir, jobs, run_dir
from benchmarks.learning_job import latest_checkpoint, latest_model, run_job


def _claim(folder: Path) -> bool:
    """Take the run's lock (``lock`` holds the owner's pid); a lock whose process is gone is taken over."""
    folder.mkdir(parents=True, exist_ok=True)
    lock = folder / "lock"
    for _ in range(2):
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            try:
                os.kill(int(lock.read_text() or 0), 0)
                return False  # its owner is alive
            except (ProcessLookupError, ValueError):
                lock.unlink(missing_ok=True)
                continue
        os.write(fd, str(os.getpid()).encode())
        os.close(fd)
        return True
    return False


def finished(name: str, folder: Path, n_timesteps: int | None = None) -> bool:
    """Whether the run has a ``result.json`` at the budget ``n_timesteps`` (default: the suite's; a smaller one: a
    budget raised since) and with the suite's ``min_updates``."""
    path = folder / "result.json"
    if not path.is_file():
        return False
    result, suite = json.loads(path.read_text()), SUITES[name]
    budget = suite.n_timesteps if n_timesteps is None else n_timesteps
    return result.get("n_timesteps", 0) >= budget and result.get("n_updates", 0) >= suite.min_updates


def redo_folder(name: str, algo: str, env_id: str, seed: int, folder: Path) -> Path | None:
    """Where a run is made again while its old result stays in ``folder`` (``redo/`` beside its checkpoints), or
    None to run in ``folder`` itself: a run never finished, or one that goes on from its kept checkpoint."""
    checkpoints = checkpoint_dir(name, algo, env_id, seed)
    redo = checkpoints / "redo"
    if redo.is_dir():  # a redo under way: resume it there
        return redo
    if (folder / "result.json").is_file() and latest_checkpoint(checkpoints) is None and latest_model(folder) is None:
        return redo
    return None


def _swap_in(redo: Path, folder: Path) -> None:
    """Replace the old run's folder by the redone one (the old one is removed only once the new one is in)."""
    old = folder.with_name(folder.name + ".old")
    shutil.rmtree(old, ignore_errors=True)
    folder.rename(old)
    shutil.move(str(redo), str(folder))
    shutil.rmtree(old)


def worker(suites: list[str], seeds: list[int], threads: int = 1) -> None:
    """Run every unfinished, unclaimed job in order, with ``threads`` torch threads; a failed job writes
    ``error.txt`` and is not retried."""
    for name, algo, env_id, seed in jobs(suites, seeds):
        folder, budgets = run_dir(name, algo, env_id, seed), SUITES[name].budgets_of(algo)
        if finished(name, folder, budgets[-1]) or (folder / "error.txt").is_file() or not _claim(folder):
            continue
        try:
            redo = redo_folder(name, algo, env_id, seed, folder)
            print(f"[{os.getpid()}] {name} {algo} {env_id} seed {seed}: {'redo' if redo else 'start'}", flush=True)
            target = folder if redo is None else redo
            for budget in budgets:  # each budget's result is kept in the next one's milestones
                if not finished(name, target, budget):  # a redo done: only the swap is left
                    run_job(name, algo, env_id, seed, target, threads=threads, n_timesteps=budget)
            if redo is not None:
                _swap_in(redo, folder)
            print(f"[{os.getpid()}] {name} {algo} {env_id} seed {seed}: done", flush=True)
        except Exception as error:  # record and go on: one broken run must not stop the others
            (folder / "error.txt").write_text(f"{type(error).__name__}: {error}\n")
            print(f"[{os.getpid()}] {name} {algo} {env_id} seed {seed}: failed: {error!r}", flush=True)
        finally:
            (folder / "lock").unlink(missing_ok=True)


def main(argv: list[str] | None = None) -> None:
    """Command line: ``--workers N`` starts N worker processes (logs in ``benchmarks/results/learning/``)."""
    parser = argparse.ArgumentParser(prog="python -m benchmarks.learning_runs", description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--suites",
        "--suite",
        dest="suite",
        nargs="+",
        default=list(SUITES),
        choices=list(SUITES),
        help="suites (default: all)",
    )
    parser.add_argument(
        "--seeds", nargs="+", type=int, default=list(SEEDS), help="seeds (default: 0 1 2; each suite runs its own among them)"
    )
    parser.add_argument("--workers", type=int, default=1, help="worker processes (default 1: run here)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads per worker (default 1: one run per core)")
    args = parser.parse_args(argv)
    for option in ("workers", "threads"):
        if getattr(args, option) < 1:
            parser.error(f"--{option} must be >= 1, got {getattr(args, option)}")
    os.environ["OMP_NUM_THREADS"] = str(args.threads)
    if args.workers == 1:
        worker(args.suite, args.seeds, args.threads)
        return
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "machine.json").write_text(json.dumps(machine_info(), indent=1) + "\n")
    command = [sys.executable, "-m", "benchmarks.learning_runs", "--suites", *args.suite, "--seeds"]
    command += [str(seed) for seed in args.seeds] + ["--threads", str(args.threads)]
    procs = []
    for i in range(args.workers):
        log = open(OUT / f"worker{i}.log", "a")  # noqa: SIM115  (open while the worker runs)
        procs.append(subprocess.Popen(command, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT))
        time.sleep(5)  # let the first claim its job before the next looks
    sys.exit(max(proc.wait() for proc in procs))


if __name__ == "__main__":
    main()
