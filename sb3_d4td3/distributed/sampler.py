"""A sampler: its own envs, its own CPU copy of the actor network, exploration noise; returns chunks of transitions.

The same class runs inside a Ray actor (``backend="ray"``) or a local process (``backend="local"``).
"""

from __future__ import annotations

import pickle
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from sb3_d4td3.common.workers import limit_threads


@dataclass
class SamplerSpec:
    """Everything a sampler needs to rebuild itself (picklable with cloudpickle, so also after a restart).

    :param env_fns: one function per env of the sampler (each wraps its env in a ``Monitor``)
    :param policy_class: the model's policy class
    :param policy_kwargs: its constructor parameters (``policy._get_constructor_parameters()``)
    :param actor_state: initial actor weights (CPU tensors), version 0
    :param action_noise: exploration noise (copied; vectorized here for several envs)
    :param seed: seed of the sampler's envs (``seed + j`` for env j), noise and random warm-up actions
    :param precision: the model's ``precision``: ``"auto"`` is chosen again for the sampler's CPU, which need not
        be the learner's device (None: ``policy_kwargs``'s)
    """

    env_fns: list[Callable[[], gym.Env]]
    policy_class: type
    policy_kwargs: dict[str, Any]
    actor_state: dict[str, Any]
    action_noise: Any = None
    seed: int | None = None
    precision: str | None = None


@dataclass
class Chunk:
    """``chunk_steps`` consecutive steps (the chunk length) of one sampler's ``n_envs`` envs, rows in time order.

    Arrays have shape ``(chunk_steps, n_envs, ...)``; ``actions`` are scaled to [-1, 1] as SB3 stores them, ``next_obs``
    holds the terminal observation where an episode ended, ``infos`` lose their ``terminal_observation``.
    """

    sampler: int
    version: int
    obs: np.ndarray
    next_obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    dones: np.ndarray
    infos: list[list[dict[str, Any]]]
    seconds: float

    @property
    def n_transitions(self) -> int:
        return int(self.dones.size)


class Sampler:
    """Steps its envs with its copy of the actor plus exploration noise, as SB3's ``collect_rollouts`` would.

    :param spec: how to build the envs, the policy and the noise
    :param index: this sampler's index (reported in every chunk)
    """

    def __init__(self, spec: SamplerSpec, index: int):
        from stable_baselines3.common.noise import VectorizedActionNoise
        from stable_baselines3.common.utils import set_random_seed
        from stable_baselines3.common.vec_env import DummyVecEnv

        from sb3_d4td3.common.precision import resolve_precision

        limit_threads()  # now that the imports above have loaded torch
        self.index = index
        seed = self._seed(spec.seed)
        if seed is not None:
            set_random_seed(seed)
        self.env = DummyVecEnv(spec.env_fns)
        self.env.seed(seed)
        self.env.action_space.seed(seed)
        policy_kwargs = spec.policy_kwargs
        if spec.precision is not None:
            policy_kwargs = {**policy_kwargs, "precision": resolve_precision(spec.precision, "cpu")}
        self.policy = spec.policy_class(**policy_kwargs).to("cpu")
        self.policy.set_training_mode(False)
        self.version = -1
        self.set_weights(spec.actor_state, 0)
        noise = pickle.loads(pickle.dumps(spec.action_noise))  # own copy, own state
        if noise is not None and self.env.num_envs > 1 and not isinstance(noise, VectorizedActionNoise):
            noise = VectorizedActionNoise(noise, self.env.num_envs)
        self.action_noise = noise
        self.last_obs = self.env.reset()

    def _seed(self, seed: int | None) -> int | None:
        """The seed to use (a restarted Ray actor overrides this to draw a fresh one)."""
        return seed

    def ready(self) -> int:
        """Answer once built, with the process id (a new one tells the pool that the sampler was restarted)."""
        import os

        return os.getpid()

    def set_weights(self, actor_state: dict[str, Any], version: int) -> None:
        """Load new actor weights (CPU tensors) and remember their version."""
        if version > self.version:
            self.policy.actor.load_state_dict(actor_state)
            self.version = version

    def collect(self, chunk_steps: int, random_actions: bool = False) -> Chunk:
        """Step all envs ``chunk_steps`` times and return the transitions.

        :param chunk_steps: the chunk length, in steps per env
        :param random_actions: uniform random actions (SB3's warm-up before ``learning_starts``)
        """
        start = time.perf_counter()
        env, policy, n_envs = self.env, self.policy, self.env.num_envs
        box = isinstance(env.action_space, gym.spaces.Box)
        rows: list[tuple[Any, ...]] = []
        for _ in range(chunk_steps):
            if random_actions:
                unscaled = np.array([env.action_space.sample() for _ in range(n_envs)])
            else:
                unscaled, _ = policy.predict(self.last_obs, deterministic=False)
            if box:
                scaled = policy.scale_action(unscaled)
                if self.action_noise is not None:
                    scaled = np.clip(scaled + self.action_noise(), -1, 1)
                buffer_action, action = scaled, policy.unscale_action(scaled)
            else:
                buffer_action = action = unscaled
            new_obs, rewards, dones, infos = env.step(action)
            next_obs = np.array(new_obs, copy=True)
            for i, done in enumerate(dones):
                if done:
                    terminal = infos[i].pop("terminal_observation", None)
                    if terminal is not None:
                        next_obs[i] = terminal
                    if self.action_noise is not None:
                        self.action_noise.reset(**({"indices": [i]} if n_envs > 1 else {}))
            rows.append((self.last_obs, next_obs, buffer_action, rewards, dones, list(infos)))
            self.last_obs = new_obs
        columns = list(zip(*rows, strict=True))  # obs, next_obs, actions, rewards, dones, infos; one item per step
        return Chunk(
            sampler=self.index,
            version=self.version,
            obs=np.stack(columns[0]),
            next_obs=np.stack(columns[1]),
            actions=np.stack(columns[2]).astype(np.float32),
            rewards=np.stack(columns[3]).astype(np.float32),
            dones=np.stack(columns[4]),
            infos=list(columns[5]),
            seconds=time.perf_counter() - start,
        )

    def close(self) -> None:
        self.env.close()


class MonitoredEnvFn:
    """Picklable env factory: ``gym.make(env_id)`` (or ``env_fn()``) in a ``Monitor`` for episode statistics.

    :param env: an env id, a ``gymnasium.envs.registration.EnvSpec`` or a function returning an env
    :param env_kwargs: keyword arguments for ``gym.make``
    """

    def __init__(self, env: str | Any | Callable[[], gym.Env], env_kwargs: dict[str, Any] | None = None):
        self.env, self.env_kwargs = env, dict(env_kwargs or {})

    def __call__(self) -> gym.Env:
        from stable_baselines3.common.env_util import is_wrapped
        from stable_baselines3.common.monitor import Monitor

        env = self.env() if callable(self.env) else gym.make(self.env, **self.env_kwargs)
        return env if is_wrapped(env, Monitor) else Monitor(env)
