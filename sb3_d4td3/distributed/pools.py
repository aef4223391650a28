"""Sampler pools: N samplers behind one interface, as Ray actors (``"ray"``) or local processes (``"local"``).

A pool runs ``collect`` calls asynchronously, hands back finished chunks, broadcasts actor weights, and restarts
a sampler that dies (``max_restarts`` times): its in-flight chunks are reported as dropped, nothing else is lost.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import traceback
import warnings
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing.connection import wait
from typing import Any

import cloudpickle

from sb3_d4td3.common.ray_utils import actor_options, init_ray
from sb3_d4td3.distributed.sampler import Chunk, Sampler, SamplerSpec


class SamplerError(RuntimeError):
    """A sampler died more often than ``max_restarts`` allows (or could not start).

    :param sampler: index of the sampler
    :param message: what happened
    """

    def __init__(self, sampler: int, message: str):
        super().__init__(f"sampler {sampler} {message}")
        self.sampler = sampler


@dataclass
class Event:
    """A finished ``collect`` call: a chunk, or ``dropped`` transitions lost with a dead sampler."""

    sampler: int
    chunk: Chunk | None = None
    dropped: int = 0


class SamplerPool:
    """Interface shared by both backends.

    :param spec_fn: ``spec_fn(i)`` builds sampler i's :class:`SamplerSpec`
    :param n_samplers: number of samplers
    :param max_restarts: restarts allowed per sampler before training stops with :class:`SamplerError`
    """

    def __init__(self, spec_fn: Callable[[int], SamplerSpec], n_samplers: int, max_restarts: int):
        self.spec_fn, self.n_samplers, self.max_restarts = spec_fn, n_samplers, max_restarts
        self.restarts = [0] * n_samplers
        self.in_flight = [0] * n_samplers  # collect calls not answered yet
        self._weights: tuple[Any, int] | None = None

    def _count_death(self, i: int, why: str) -> None:
        self.restarts[i] += 1
        if self.restarts[i] > self.max_restarts:
            raise SamplerError(i, f"died {self.restarts[i]} times (max_restarts={self.max_restarts}); last: {why}")

    def available(self, i: int) -> bool:
        """Whether sampler i takes new calls (not while it is being restarted)."""
        return True

    def submit(self, i: int, n_steps: int, random_actions: bool, n_transitions: int) -> None:
        raise NotImplementedError

    def broadcast(self, actor_state: dict[str, Any], version: int) -> None:
        raise NotImplementedError

    def poll(self, timeout: float) -> list[Event]:
        raise NotImplementedError

    def pid(self, i: int) -> int:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError


class _RaySampler(Sampler):
    def _seed(self, seed: int | None) -> int | None:
        import ray

        with warnings.catch_warnings():  # Ray's property warns about an API it uses itself
            warnings.simplefilter("ignore", DeprecationWarning)
            restarted = ray.get_runtime_context().was_current_actor_reconstructed
        # A restarted actor must not replay the episodes of its first life: fresh entropy.
        return None if restarted else seed


class RaySamplerPool(SamplerPool):
    """Samplers as Ray actors, restarted by Ray (``max_restarts``); placed by ``actor_options`` (SPREAD by default).

    :param num_cpus: CPUs reserved per sampler (None: Ray's default, 1 to be placed and 0 while running, so more
        samplers than CPUs can run)
    :param address: Ray cluster address (None: local instance or the running session)
    :param ray_init_kwargs: extra ``ray.init`` arguments
    :param extra_options: extra Ray actor options
    :param startup_timeout: seconds to wait for every sampler to be placed and built
    """

    def __init__(
        self,
        spec_fn: Callable[[int], SamplerSpec],
        n_samplers: int,
        max_restarts: int,
        num_cpus: float | None = None,
        address: str | None = None,
        ray_init_kwargs: dict[str, Any] | None = None,
        extra_options: dict[str, Any] | None = None,
        startup_timeout: float = 300.0,
    ):
        super().__init__(spec_fn, n_samplers, max_restarts)
        self.ray = ray = init_ray(address, ray_init_kwargs)
        cpus = ray.cluster_resources().get("CPU", 0)
        if num_cpus and n_samplers * num_cpus > cpus:
            warnings.warn(f"{n_samplers} samplers of num_cpus={num_cpus} need more than the cluster's {cpus} CPUs: some wait")
        remote_cls = ray.remote(_RaySampler).options(**actor_options(num_cpus, max_restarts, extra_options))
        self.actors = [remote_cls.remote(spec_fn(i), i) for i in range(n_samplers)]
        refs = [actor.ready.remote() for actor in self.actors]
        _, pending = ray.wait(refs, num_returns=len(refs), timeout=startup_timeout)
        self._pids = []
        for i, ref in enumerate(refs):
            if ref in pending:
                self.close()
                raise SamplerError(i, f"was not ready after {startup_timeout} s; cluster resources {ray.cluster_resources()}")
            try:
                self._pids.append(ray.get(ref))
            except ray.exceptions.RayError as error:
                self.close()
                raise SamplerError(i, f"could not start: {error}") from error
        self._calls: dict[Any, tuple[int, int, int]] = {}  # ref -> (sampler, generation, transitions)
        self._generation = [0] * n_samplers
        self._probes: dict[Any, tuple[int, str]] = {}  # ready() calls to samplers that failed -> (sampler, why)
        self._acks: list[Any] = []

    def available(self, i: int) -> bool:
        return all(j != i for j, _ in self._probes.values())

    def submit(self, i: int, n_steps: int, random_actions: bool, n_transitions: int) -> None:
        ref = self.actors[i].collect.remote(n_steps, random_actions)
        self._calls[ref] = (i, self._generation[i], n_transitions)
        self.in_flight[i] += 1

    def broadcast(self, actor_state: dict[str, Any], version: int) -> None:
        self._weights = (self.ray.put(actor_state), version)  # one copy in the object store for all samplers
        self._acks += [actor.set_weights.remote(*self._weights) for actor in self.actors]

    def _failed(self, i: int, error: Exception) -> None:
        """A call of sampler i's current life failed: drop its other calls, then ask it for its pid."""
        self._generation[i] += 1
        if isinstance(error, self.ray.exceptions.RayTaskError):  # the env raised: restart the actor
            self.ray.kill(self.actors[i], no_restart=False)
        self._probes[self.actors[i].ready.remote()] = (i, repr(error)[:2000])

    def _probed(self, ref: Any) -> None:
        """A new pid means Ray restarted sampler i (a death, counted); ActorDiedError means no restarts are left."""
        ray = self.ray
        i, why = self._probes.pop(ref)
        try:
            pid = ray.get(ref)
        except ray.exceptions.ActorDiedError as error:
            self.restarts[i] += 1
            raise SamplerError(i, f"died {self.restarts[i]} times (max_restarts={self.max_restarts}); last: {why}") from error
        except ray.exceptions.RayError:  # unavailable for now (restarting, network): ask again
            self._probes[self.actors[i].ready.remote()] = (i, why)
            return
        if pid != self._pids[i]:
            self._pids[i] = pid
            self._count_death(i, why)
        if self._weights is not None:
            self._acks.append(self.actors[i].set_weights.remote(*self._weights))

    def poll(self, timeout: float) -> list[Event]:
        ray = self.ray
        if self._acks:  # collect set_weights answers (errors show up again in collect calls)
            done, self._acks = ray.wait(self._acks, num_returns=len(self._acks), timeout=0)
            for ref in done:
                with contextlib.suppress(ray.exceptions.RayError):
                    ray.get(ref)
        refs = [*self._calls, *self._probes]
        if not refs:
            return []
        ready, _ = ray.wait(refs, num_returns=1, timeout=timeout)
        if ready:
            ready, _ = ray.wait(refs, num_returns=len(refs), timeout=0)
        events = []
        for ref in ready:
            if ref in self._probes:
                self._probed(ref)
                continue
            i, generation, n_transitions = self._calls.pop(ref)
            self.in_flight[i] -= 1
            try:
                chunk = ray.get(ref)
            except ray.exceptions.RayError as error:
                events.append(Event(i, dropped=n_transitions))
                if generation == self._generation[i]:  # first failure of this life
                    self._failed(i, error)
                continue
            if generation != self._generation[i]:  # answered by a previous life: dropped
                events.append(Event(i, dropped=n_transitions))
            else:
                events.append(Event(i, chunk=chunk))
        return events

    def pid(self, i: int) -> int:
        return self._pids[i]

    def close(self) -> None:
        for actor in self.actors:
            self.ray.kill(actor, no_restart=True)
        self.actors = []


def _local_main(conn: Any, spec_bytes: bytes, index: int) -> None:
    """Body of a local sampler process: answers ``collect``, applies ``weights``, stops on ``close``."""
    try:
        sampler = Sampler(cloudpickle.loads(spec_bytes), index)
        conn.send(("ready", os.getpid()))
        while True:
            command, *args = conn.recv()
            if command == "collect":
                conn.send(("chunk", sampler.collect(*args)))
            elif command == "weights":
                sampler.set_weights(*args)
            elif command == "close":
                sampler.close()
                return
    except (EOFError, KeyboardInterrupt):
        return
    except Exception:
        try:
            conn.send(("error", traceback.format_exc()))
        finally:
            os._exit(1)


class LocalSamplerPool(SamplerPool):
    """Samplers as processes on this machine (``forkserver``), restarted here; no Ray needed.

    :param start_method: multiprocessing start method (default: forkserver where available, else spawn)
    :param startup_timeout: seconds to wait for every sampler to build its envs and policy
    """

    def __init__(
        self,
        spec_fn: Callable[[int], SamplerSpec],
        n_samplers: int,
        max_restarts: int,
        start_method: str | None = None,
        startup_timeout: float = 300.0,
    ):
        super().__init__(spec_fn, n_samplers, max_restarts)
        if start_method is None:
            start_method = "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"
        self._ctx = mp.get_context(start_method)
        self._procs: list[Any] = [None] * n_samplers
        self._conns: list[Any] = [None] * n_samplers
        self._pending: list[deque[int]] = [deque() for _ in range(n_samplers)]
        self._pids = [0] * n_samplers
        self._events: list[Event] = []
        for i in range(n_samplers):
            self._start(i, spec_fn(i))
        for i in range(n_samplers):
            if not self._conns[i].poll(startup_timeout):
                self.close()
                raise SamplerError(i, f"was not ready after {startup_timeout} s")
            message = self._recv(i)
            if message is None or message[0] != "ready":
                self.close()
                raise SamplerError(i, f"could not start: {message[1] if message else 'the process died'}")
            self._pids[i] = message[1]

    def _start(self, i: int, spec: SamplerSpec) -> None:
        parent, child = self._ctx.Pipe()
        process = self._ctx.Process(target=_local_main, args=(child, cloudpickle.dumps(spec), i), daemon=True)
        process.start()
        child.close()
        self._procs[i], self._conns[i] = process, parent

    def _recv(self, i: int) -> tuple | None:
        try:
            return self._conns[i].recv()
        except (EOFError, OSError):
            return None

    def _died(self, i: int, why: str) -> None:
        """Drop sampler i's in-flight chunks, then start it again (fresh seed) with the latest weights."""
        self._events.append(Event(i, dropped=sum(self._pending[i])))
        self._pending[i].clear()
        self.in_flight[i] = 0
        self._conns[i].close()
        self._procs[i].kill()
        self._procs[i].join(timeout=5)
        self._count_death(i, why)
        spec = self.spec_fn(i)
        spec.seed = None
        self._start(i, spec)
        if self._weights is not None:
            self._send(i, ("weights", *self._weights))

    def _send(self, i: int, message: tuple) -> None:
        try:
            self._conns[i].send(message)
        except (OSError, ValueError):
            self._died(i, f"its pipe broke (exit code {self._procs[i].exitcode})")

    def submit(self, i: int, n_steps: int, random_actions: bool, n_transitions: int) -> None:
        self._pending[i].append(n_transitions)
        self.in_flight[i] += 1
        self._send(i, ("collect", n_steps, random_actions))

    def broadcast(self, actor_state: dict[str, Any], version: int) -> None:
        self._weights = (actor_state, version)
        for i in range(self.n_samplers):
            self._send(i, ("weights", actor_state, version))

    def poll(self, timeout: float) -> list[Event]:
        if not self._events:
            for conn in wait(self._conns, timeout):
                i = self._conns.index(conn)
                message = self._recv(i)
                if message is None or message[0] == "error":
                    how = message[1] if message else f"the process exited (code {self._procs[i].exitcode})"
                    self._died(i, how[-2000:])
                elif message[0] == "chunk":
                    self._pending[i].popleft()
                    self.in_flight[i] -= 1
                    self._events.append(Event(i, chunk=message[1]))
                elif message[0] == "ready":  # a restarted sampler
                    self._pids[i] = message[1]
        events, self._events = self._events, []
        return events

    def pid(self, i: int) -> int:
        return self._pids[i]

    def close(self) -> None:
        for _i, conn in enumerate(self._conns):
            if conn is not None:
                with contextlib.suppress(OSError, ValueError):
                    conn.send(("close",))
        for process in self._procs:
            if process is not None:
                process.join(timeout=5)
                if process.is_alive():
                    process.kill()
        for conn in self._conns:
            if conn is not None:
                conn.close()
