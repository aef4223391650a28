"""SafeSubprocVecEnv: same results as SB3's SubprocVecEnv, one torch thread per worker, crashes raise (never hang)."""

import inspect
import os
import signal
import sys
import time
from contextlib import contextmanager

import cloudpickle
import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import SubprocVecEnv

from sb3_d4td3.common.vec_env import SafeSubprocVecEnv, WorkerCrashedError

cloudpickle.register_pickle_by_value(sys.modules[__name__])  # workers need not import this test module


class FailingEnv(gym.Env):
    """A trivial env that fails in ``step`` number ``fail_at`` in one of three ways (or never, with mode None)."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def __init__(self, mode: str | None = None, fail_at: int = 2) -> None:
        self.mode, self.fail_at, self.n = mode, fail_at, 0

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        return np.zeros(3, np.float32), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        self.n += 1
        if self.n == self.fail_at:
            if self.mode == "raise":
                raise ValueError("boom in step")
            if self.mode == "exit":
                os._exit(3)
            if self.mode == "kill":
                os.kill(os.getpid(), signal.SIGKILL)
            if self.mode == "hang":
                time.sleep(3600)
        return np.full(3, self.n / 10, np.float32), 1.0, False, False, {}

    def torch_threads(self) -> int:
        import torch

        return torch.get_num_threads()


class BrokenInitEnv(FailingEnv):
    def __init__(self) -> None:
        raise RuntimeError("cannot build this env")


@contextmanager
def deadline(seconds: int):
    """Fail (instead of hanging the test suite) if the block takes longer than ``seconds``."""

    def on_alarm(signum, frame):
        raise TimeoutError(f"hung for more than {seconds} s")

    previous = signal.signal(signal.SIGALRM, on_alarm)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


def make_fns(modes):
    return [lambda mode=mode: FailingEnv(mode) for mode in modes]


def test_same_results_as_sb3_subproc():
    fns = [lambda: gym.make("Pendulum-v1") for _ in range(2)]
    fork = {"start_method": "fork"}  # fast start; the start method does not change the results
    rng = np.random.default_rng(0)
    actions = rng.uniform(-2, 2, size=(30, 2, 1)).astype(np.float32)
    results = []
    for cls in (SubprocVecEnv, SafeSubprocVecEnv):
        env = cls(fns, **fork)
        env.seed(123)
        trace = [env.reset()]
        for action in actions:
            obs, reward, done, _ = env.step(action)
            trace += [obs, reward, done]
        env.close()
        results.append(trace)
    for a, b in zip(*results, strict=True):
        np.testing.assert_array_equal(a, b)


def test_workers_run_torch_with_one_thread(monkeypatch):
    monkeypatch.setenv("OMP_NUM_THREADS", "2")  # what a spawned worker would otherwise inherit
    env = SafeSubprocVecEnv(make_fns([None, None]), start_method="spawn")
    try:
        assert env.env_method("torch_threads") == [1, 1]
    finally:
        env.close()


@pytest.mark.parametrize(
    ("mode", "start_method", "expected"),
    [
        ("raise", None, "raised ValueError('boom in step')"),
        ("exit", None, "exited with code 3"),
        ("kill", None, "was killed by signal 9"),
        ("kill", "fork", "was killed by signal 9"),  # forked siblings hold the pipe open: no EOF, liveness check needed
    ],
)
def test_worker_crash_raises_naming_the_worker(mode, start_method, expected):
    env = SafeSubprocVecEnv(make_fns([None, mode, None]), start_method=start_method)
    env.reset()
    actions = np.zeros((3, 1), np.float32)
    start = time.monotonic()
    with deadline(30), pytest.raises(WorkerCrashedError) as info:
        for _ in range(5):
            env.step(actions)
    assert time.monotonic() - start < 10
    assert info.value.worker_index == 1
    assert str(info.value).startswith("SubprocVecEnv worker 1 ")
    assert expected in str(info.value)
    if mode == "raise":  # the original exception, with the worker's traceback
        assert isinstance(info.value.__cause__, ValueError)
        assert ", in step\n" in str(info.value).split("--- worker traceback ---")[1]
    with deadline(30):
        env.close()  # after a crash: no error, no hang, no process left
    assert not any(process.is_alive() for process in env.processes)


@pytest.mark.slow
def test_hung_worker_times_out_naming_it():
    # the start-up has its own timeout (importing torch and building envs can take seconds on a loaded machine)
    env = SafeSubprocVecEnv(make_fns([None, "hang"]), timeout=4.0)
    env.reset()
    start = time.monotonic()
    with deadline(60), pytest.raises(WorkerCrashedError, match=r"worker 1 did not answer within 4.0 s") as info:
        for _ in range(3):
            env.step(np.zeros((2, 1), np.float32))
    assert 4.0 <= time.monotonic() - start < 30 and info.value.worker_index == 1
    with deadline(30):
        env.close()  # the hung worker is killed, not waited for
    assert not any(process.is_alive() for process in env.processes)


class SlowToBuildEnv(FailingEnv):
    def __init__(self) -> None:
        time.sleep(3600)
        super().__init__()


def test_a_worker_hung_while_building_its_env_times_out_naming_it():
    start = time.monotonic()
    with deadline(60), pytest.raises(WorkerCrashedError, match=r"worker 0 was not ready after 3.0 s") as info:
        SafeSubprocVecEnv([SlowToBuildEnv, FailingEnv], timeout=1000.0, startup_timeout=3.0)
    assert 3.0 <= time.monotonic() - start < 30 and info.value.worker_index == 0


def test_crash_while_building_the_env():
    with deadline(30), pytest.raises(WorkerCrashedError, match=r"worker 1 raised RuntimeError\('cannot build this env'\)"):
        SafeSubprocVecEnv([FailingEnv, BrokenInitEnv])


def test_bad_arguments():
    with pytest.raises(ValueError, match="env_fns"):
        SafeSubprocVecEnv([])
    with pytest.raises(ValueError, match="poll_interval"):
        SafeSubprocVecEnv(make_fns([None]), poll_interval=0)
    with pytest.raises(ValueError, match="timeout"):
        SafeSubprocVecEnv(make_fns([None]), timeout=-1)
    with pytest.raises(ValueError, match="startup_timeout must be None or > 0 seconds, got 0"):
        SafeSubprocVecEnv(make_fns([None]), startup_timeout=0)


def test_takes_subproc_vec_env_arguments():
    # SubprocVecEnv(env_fns, start_method=None): the same leading parameters, in the same order, with the same defaults
    ours, theirs = (list(inspect.signature(cls).parameters.values()) for cls in (SafeSubprocVecEnv, SubprocVecEnv))
    assert [(p.name, p.default, p.kind) for p in ours[: len(theirs)]] == [(p.name, p.default, p.kind) for p in theirs]
    env = SafeSubprocVecEnv(make_fns([None, None]), "fork")  # start_method positionally, as SubprocVecEnv takes it
    try:
        assert all(process.name.startswith("SafeSubprocVecEnv-worker") for process in env.processes)
        assert [type(process).__name__ for process in env.processes] == ["ForkProcess"] * 2
    finally:
        env.close()
    venv = make_vec_env(FailingEnv, n_envs=2, vec_env_cls=SafeSubprocVecEnv, vec_env_kwargs={"start_method": "spawn"})
    try:
        assert [type(process).__name__ for process in venv.processes] == ["SpawnProcess"] * 2
        assert np.array_equal(venv.reset(), np.zeros((2, 3), np.float32))
    finally:
        venv.close()


def test_bad_start_method_names_it_where_subproc_vec_env_also_refuses():
    with pytest.raises(ValueError):  # the peer refuses it too (in multiprocessing, without naming the argument)
        SubprocVecEnv(make_fns([None]), start_method="threads")
    with pytest.raises(ValueError, match=r"start_method must be None or one of \[.*'spawn'.*\], got 'threads'"):
        SafeSubprocVecEnv(make_fns([None]), start_method="threads")
