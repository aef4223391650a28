"""``SafeSubprocVecEnv``: SB3's ``SubprocVecEnv`` with one torch thread per worker and crashes that raise.

SB3's workers let an exception kill the process and the main process then blocks forever in ``recv()``
(or dies of ``EOFError`` with no hint of which env failed). Here each worker catches the exception of any
command, sends it back with its traceback and exits; the main process polls each pipe with a timeout while
checking that the worker is alive. A worker that raised, exited (``os._exit``) or was killed (SIGKILL, OOM)
raises :class:`WorkerCrashedError` naming its index, never a hang.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess
from typing import Any

import cloudpickle
import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import SubprocVecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvStepReturn

from sb3_d4td3.common.workers import describe_exit, error_report, start_worker, stop_workers, worker_context


class WorkerCrashedError(RuntimeError):
    """A ``SafeSubprocVecEnv`` worker raised, exited or was killed.

    :param worker_index: index of the failed worker (= the env index in the vec env)
    :param message: what happened
    """

    def __init__(self, worker_index: int, message: str) -> None:
        super().__init__(f"SubprocVecEnv worker {worker_index} {message}")
        self.worker_index = worker_index


def _env_worker(remote: Connection, env_fn_bytes: bytes) -> None:
    """Worker body: SB3's ``_worker`` commands, on an env unpickled here (so a failing import or constructor is
    reported); SB3's loop returns on "close" or EOF and lets any other exception reach :mod:`~sb3_d4td3.common.workers`."""
    from stable_baselines3.common.vec_env.subproc_vec_env import _worker as sb3_worker

    env_fn = cloudpickle.loads(env_fn_bytes)
    sb3_worker(remote, _NoClose(), _Wrapped(env_fn))  # type: ignore[arg-type]  # duck-typed stand-ins


class _NoClose:
    """Stand-in for the parent's end of the pipe, which :func:`~sb3_d4td3.common.workers.start_worker` has closed."""

    def close(self) -> None:
        pass


class _Wrapped:
    """Mimics SB3's ``CloudpickleWrapper`` (``.var``) around an already unpickled env fn."""

    def __init__(self, var: Callable[[], gym.Env]) -> None:
        self.var = var


class _WorkerPipe:
    """The main process's end of one worker's pipe: ``recv`` polls with a timeout and checks the worker is alive."""

    def __init__(
        self,
        conn: Connection,
        process: BaseProcess,
        index: int,
        poll_interval: float,
        timeout: float | None,
        starting: bool = False,
    ) -> None:
        self.conn, self.process, self.index = conn, process, index
        self.poll_interval, self.timeout = poll_interval, timeout
        self.starting = starting  # while True, a timeout means the worker never came up (still building its env)

    def _dead(self, what: str) -> WorkerCrashedError:
        self.process.join(timeout=1.0)
        how = describe_exit(self.process)
        return WorkerCrashedError(self.index, f"{how} {what} (its env crashed the process, or it ran out of memory)")

    def send(self, message: Any) -> None:
        try:
            self.conn.send(message)
        except (BrokenPipeError, ConnectionResetError, EOFError) as error:
            if self.conn.poll(0):  # it died after reporting an error: raise that report
                self.recv()
            raise self._dead(f"before receiving {message[0]!r}") from error

    def recv(self) -> Any:
        start = time.monotonic()
        while not self.conn.poll(self.poll_interval):
            if not self.process.is_alive():
                raise self._dead("while the main process waited for its answer")
            if self.timeout is not None and time.monotonic() - start > self.timeout:
                if self.starting:
                    what = f"was not ready after {self.timeout} s (still alive: hung while building its env?)"
                else:
                    what = f"did not answer within {self.timeout} s (still alive: hung?)"
                raise WorkerCrashedError(self.index, what)
        try:
            message = self.conn.recv()
        except (EOFError, ConnectionResetError, OSError) as error:
            raise self._dead("while the main process waited for its answer") from error
        report = error_report(message)
        if report is not None:
            crash = WorkerCrashedError(self.index, f"raised {report.error_repr}\n--- worker traceback ---\n{report.traceback}")
            raise crash from report.error
        return message

    def close(self) -> None:
        self.conn.close()


class SafeSubprocVecEnv(SubprocVecEnv):
    """``SubprocVecEnv`` whose workers run torch with one thread and whose crashes raise :class:`WorkerCrashedError`.

    A drop-in replacement (same constructor arguments first, same commands, same results); ``--vec-env subproc``
    in the RL Zoo uses it once ``sb3_d4td3`` is installed.

    :param env_fns: environment constructors, one per worker
    :param start_method: multiprocessing start method (default as SB3: ``forkserver`` where available, else ``spawn``)
    :param poll_interval: seconds between liveness checks while waiting for a worker (does not delay answers)
    :param timeout: seconds without an answer after which a live worker counts as hung (None: wait while it lives),
        once every worker has started
    :param startup_timeout: seconds a live worker may take to start and build its env (None: wait while it lives);
        apart from ``timeout``, since importing torch and building an env take far longer than a step on a busy
        machine (as the Ray VecEnv's and the samplers' ``startup_timeout``)
    """

    def __init__(
        self,
        env_fns: list[Callable[[], gym.Env]],
        start_method: str | None = None,
        poll_interval: float = 0.2,
        timeout: float | None = None,
        startup_timeout: float | None = 300.0,
    ) -> None:
        if len(env_fns) == 0:
            raise ValueError("env_fns must hold at least one environment constructor, got an empty list")
        if not poll_interval > 0:
            raise ValueError(f"poll_interval must be > 0 seconds, got {poll_interval!r}")
        for name, value in (("timeout", timeout), ("startup_timeout", startup_timeout)):
            if value is not None and not value > 0:
                raise ValueError(f"{name} must be None or > 0 seconds, got {value!r}")
        ctx = worker_context(start_method)
        self.waiting = False
        self.closed = False
        pipes, self.processes = [], []
        for index, env_fn in enumerate(env_fns):
            process, remote = start_worker(ctx, _env_worker, (cloudpickle.dumps(env_fn),), f"SafeSubprocVecEnv-worker-{index}")
            self.processes.append(process)
            pipes.append(_WorkerPipe(remote, process, index, poll_interval, startup_timeout, starting=True))
        self.remotes = tuple(pipes)
        try:
            self.remotes[0].send(("get_spaces", None))
            observation_space, action_space = self.remotes[0].recv()
            VecEnv.__init__(self, len(env_fns), observation_space, action_space)  # asks every worker its render_mode
        except WorkerCrashedError:
            self._shutdown()
            raise
        for pipe in pipes:  # every worker has answered: from now on, an answer is a step's
            pipe.timeout, pipe.starting = timeout, False

    def step_async(self, actions: np.ndarray) -> None:
        try:
            super().step_async(actions)
        except WorkerCrashedError:
            self._shutdown()
            raise

    def step_wait(self) -> VecEnvStepReturn:
        try:
            return super().step_wait()
        except WorkerCrashedError:
            self._shutdown()
            raise

    def close(self) -> None:
        """Close every worker; never raises or hangs, even after a crash."""
        if not self.closed:
            self._shutdown()

    def _shutdown(self) -> None:
        self.closed = True
        if self.waiting:  # drain pending step results, so that every worker reads "close" next
            for pipe in self.remotes:
                with contextlib.suppress(OSError, EOFError, ValueError):
                    if pipe.process.is_alive() and pipe.conn.poll(1.0):
                        pipe.conn.recv()
        self.waiting = False
        stop_workers([(pipe.process, pipe.conn) for pipe in self.remotes], ("close", None))
