"""``learn_async``: the paper's asynchronous sampler/learner split for D4TD3 and D4PG (and any SB3 off-policy model
with an ``actor``, such as TD3).

``n_samplers`` samplers, each with its own envs and its own CPU copy of the actor, act with exploration noise and
send chunks of transitions to the learner's replay buffer (new transitions get the largest priority through the
buffer's ``add``). The learner trains continuously, broadcasts the actor weights every ``weight_sync_interval``
updates, and keeps ``updates / transitions`` at ``replay_ratio``: it waits for data, or the samplers wait for it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
from stable_baselines3.common.type_aliases import TrainFrequencyUnit
from stable_baselines3.common.vec_env import VecNormalize, unwrap_vec_wrapper

from sb3_d4td3.common.checks import check_int, check_positive
from sb3_d4td3.distributed.learner import AsyncTrainer, cpu_actor_state
from sb3_d4td3.distributed.local_pool import LocalSamplerPool
from sb3_d4td3.distributed.pools import SamplerPool
from sb3_d4td3.distributed.ray_pool import RaySamplerPool
from sb3_d4td3.distributed.sampler import MonitoredEnvFn, SamplerSpec

BACKENDS = ("ray", "local")


def default_replay_ratio(model: Any) -> float:
    """The ratio ``learn()`` would give: ``gradient_steps`` per ``train_freq`` steps of ``n_envs`` envs."""
    if model.train_freq.unit != TrainFrequencyUnit.STEP:
        raise ValueError("replay_ratio must be given when train_freq counts episodes")
    steps = model.train_freq.frequency * model.n_envs
    gradient_steps = steps if model.gradient_steps < 0 else model.gradient_steps
    return gradient_steps / steps


def _env_fn(model: Any, env: str | Callable[[], gym.Env] | None) -> MonitoredEnvFn:
    if env is None:
        spec = model.env.get_attr("spec", [0])[0] if model.env is not None else None
        if spec is None:
            raise ValueError("env must be given (an env id or a function returning an env): the model's env has no spec")
        return MonitoredEnvFn(spec.id, {"max_episode_steps": spec.max_episode_steps, **spec.kwargs})
    if not (isinstance(env, str) or callable(env)):
        raise ValueError(f"env must be an env id, a function returning an env, or None; got {env!r}")
    return MonitoredEnvFn(env)


def learn_async(
    model: Any,
    total_timesteps: int,
    env: str | Callable[[], gym.Env] | None = None,
    n_samplers: int = 4,
    backend: str = "ray",
    weight_sync_interval: int = 500,
    replay_ratio: float | None = None,
    chunk_steps: int = 64,
    max_steps_ahead: int | None = None,
    max_restarts: int = 3,
    callback: Any = None,
    log_interval: int | None = 4,
    tb_log_name: str = "async",
    reset_num_timesteps: bool = True,
    progress_bar: bool = False,
    seed: int | None = None,
    address: str | None = None,
    ray_init_kwargs: dict[str, Any] | None = None,
    num_cpus: float | None = None,
    actor_options: dict[str, Any] | None = None,
    startup_timeout: float = 300.0,
) -> Any:
    """Train ``model`` with ``n_samplers`` asynchronous samplers; the same callbacks, logger, progress bar and
    ``save``/``load`` as ``model.learn``. Logs ``async/sampler_steps_per_s``, ``async/updates_per_s``,
    ``async/weight_version``, ``async/sampler_<i>_version``, ``async/dropped_transitions``, ``async/sampler_restarts``.

    :param model: an SB3 off-policy model with an actor (D4TD3, D4PG, TD3); each sampler runs ``model.n_envs`` envs
    :param total_timesteps: env transitions to collect, over all samplers (as in ``learn``)
    :param env: env id or env function for the samplers (None: the model env's id and kwargs)
    :param n_samplers: number of samplers
    :param backend: ``"ray"`` (Ray actors, on a cluster with ``address``) or ``"local"`` (processes, no Ray)
    :param weight_sync_interval: updates between two broadcasts of the actor weights (the paper: 500)
    :param replay_ratio: gradient updates per transition (None: what ``learn`` does, ``gradient_steps`` per
        ``train_freq * n_envs`` transitions)
    :param chunk_steps: steps per env in one chunk sent by a sampler
    :param max_steps_ahead: transitions the samplers may collect beyond ``updates / replay_ratio``
        (None: two chunks per sampler; at least one chunk)
    :param max_restarts: restarts per sampler (env crash, killed process, lost node) before training stops
    :param callback: SB3 callback(s), called once per inserted row of ``n_envs`` transitions
    :param log_interval: dump the logs every this many episodes (None: never)
    :param tb_log_name: tensorboard run name
    :param reset_num_timesteps: as in ``learn``
    :param progress_bar: show a progress bar (tqdm and rich)
    :param seed: base seed of the samplers (sampler i's env j gets ``seed + i * n_envs + j``); None: the model's
    :param address: Ray cluster address (``"auto"``, ``"HOST:PORT"``); None: the running session or a local one
    :param ray_init_kwargs: extra arguments for ``ray.init``
    :param num_cpus: CPUs each Ray sampler reserves (None: Ray's default, which lets samplers outnumber CPUs)
    :param actor_options: extra Ray actor options (``resources``, ``scheduling_strategy``, ``runtime_env``, ...)
    :param startup_timeout: seconds to wait for all samplers to start
    :return: the trained model
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    total_timesteps = check_int("total_timesteps", total_timesteps, 1, integral_floats=True)
    n_samplers = check_int("n_samplers", n_samplers, 1, integral_floats=True)
    weight_sync_interval = check_int("weight_sync_interval", weight_sync_interval, 1, integral_floats=True)
    chunk_steps = check_int("chunk_steps", chunk_steps, 1, integral_floats=True)
    max_restarts = check_int("max_restarts", max_restarts, 0, integral_floats=True)
    if getattr(model, "replay_buffer", None) is None or not hasattr(model, "actor"):
        raise ValueError("model must be an off-policy model with an actor and a replay buffer (D4TD3, D4PG, TD3)")
    if model.env is not None and unwrap_vec_wrapper(model.env, VecNormalize) is not None:
        raise ValueError("model's env must not use VecNormalize: the samplers do not share its statistics")
    if model.replay_buffer.n_envs != model.n_envs:
        raise ValueError(f"the replay buffer has n_envs={model.replay_buffer.n_envs}, the model {model.n_envs}")
    replay_ratio = default_replay_ratio(model) if replay_ratio is None else replay_ratio
    replay_ratio = check_positive("replay_ratio", replay_ratio, "updates per transition")
    chunk = chunk_steps * model.n_envs
    max_steps_ahead = 2 * n_samplers * chunk if max_steps_ahead is None else max_steps_ahead
    max_steps_ahead = check_int("max_steps_ahead", max_steps_ahead, chunk, integral_floats=True)
    env_fn = _env_fn(model, env)
    seed = model.seed if seed is None else seed

    total_timesteps, callback = model._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)
    callback.on_training_start(locals(), globals())
    policy_kwargs = model.policy._get_constructor_parameters()
    initial_actor_state = cpu_actor_state(model)

    def spec_fn(i: int) -> SamplerSpec:
        return SamplerSpec(
            env_fns=[env_fn] * model.n_envs,
            policy_class=type(model.policy),
            policy_kwargs=policy_kwargs,
            actor_state=initial_actor_state,
            action_noise=model.action_noise,
            seed=None if seed is None else seed + i * model.n_envs,
            precision=getattr(model, "precision", None),  # D4TD3's; SB3's TD3 has none
        )

    pool: SamplerPool
    if backend == "ray":
        pool = RaySamplerPool(
            spec_fn, n_samplers, max_restarts, num_cpus, address, ray_init_kwargs, actor_options, startup_timeout
        )
    else:
        pool = LocalSamplerPool(spec_fn, n_samplers, max_restarts, startup_timeout=startup_timeout)
    trainer = AsyncTrainer(model, pool, chunk_steps, weight_sync_interval, replay_ratio, max_steps_ahead)
    try:
        trainer.run(total_timesteps, callback, log_interval)
    finally:
        pool.close()
    callback.on_training_end()
    return model
