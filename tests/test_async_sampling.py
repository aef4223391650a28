"""Asynchronous sampling: n-step sums across interleaved samplers, weight versions, the replay-ratio bound,
learning Pendulum-v1, faults (killed samplers restart, crashing envs exhaust restarts), both backends."""

import importlib.util
import os
import signal
import sys
import time

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import TD3
from stable_baselines3.common.buffers import NStepReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import configure
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_d4td3.common.buffers import NStepPrioritizedReplayBuffer
from sb3_d4td3.distributed import SamplerError, learn_async

GAMMA, N_STEPS, CHUNK = 0.9, 5, 8
# Only the Ray backend needs Ray; the local backend's tests run without it.
NEEDS_RAY = pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="needs Ray")
RAY = pytest.param("ray", marks=NEEDS_RAY)


@pytest.fixture(scope="module")
def ray_session():
    # Single-node Ray: its processes talk over 127.0.0.1 only (Ray otherwise picks the machine's own address).
    os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    import ray

    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # workers cannot import this module
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


@pytest.fixture
def backend(request):
    """The parametrized backend; ``"ray"`` starts the module's Ray session first."""
    if request.param == "ray":
        request.getfixturevalue("ray_session")
    return request.param


class CountingEnv(gym.Env):
    """Observation ``[uid, g, t, end]``: the env's id (its first seed), its step count g, the episode step t and
    the episode's last step: 5 (terminated) when ``uid + episode`` is even, else 9 (truncated by the time limit).

    The reward of step g is g. With ``fail_at`` the env raises at that step count (a crashing env).
    """

    def __init__(self, fail_at: int | None = None):
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (4,), np.float32)
        self.action_space = gym.spaces.Box(-1, 1, (1,), np.float32)
        self.uid, self.g, self.t, self.episode, self.fail_at = None, 0, 0, -1, fail_at

    def _obs(self):
        return np.array([self.uid, self.g, self.t, self.end], np.float32)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        if self.uid is None:
            self.uid = seed
        self.t, self.episode = 0, self.episode + 1
        self.end = 5 if (self.uid + self.episode) % 2 == 0 else 9
        return self._obs(), {}

    def step(self, action):
        if self.fail_at is not None and self.g >= self.fail_at:
            raise RuntimeError("env crashed")
        reward = float(self.g)
        self.g, self.t = self.g + 1, self.t + 1
        terminated = self.t == self.end == 5
        return self._obs(), reward, terminated, self.t == self.end == 9, {}


class Recorder(BaseCallback):
    """Keeps the trainer (for its stats). With ``kill``: kills that sampler once ``kill_at`` transitions are in,
    then slows the learner down (the samplers wait for it) until the restarted sampler delivers a chunk."""

    def __init__(self, kill: int | None = None, kill_at: int = 0):
        super().__init__()
        self.kill, self.kill_at, self.trainer, self.killed_after = kill, kill_at, None, None
        self.restarted_after: int | None = None

    def back(self) -> bool:
        """True once the pool has seen the killed sampler restart and its new life has delivered a chunk (a chunk
        finished before the kill can still arrive after it, so a chunk alone proves nothing)."""
        if self.trainer.pool.restarts[self.kill] == 0:
            return False
        if self.restarted_after is None:
            self.restarted_after = len(self.trainer.stats.chunks)
        return any(chunk[0] == self.kill for chunk in self.trainer.stats.chunks[self.restarted_after :])

    def _on_step(self) -> bool:
        self.trainer = self.locals["trainer"]
        if self.kill is not None and self.killed_after is None and self.num_timesteps >= self.kill_at:
            os.kill(self.trainer.pool.pid(self.kill), signal.SIGKILL)
            self.killed_after = len(self.trainer.stats.chunks)
        elif self.killed_after is not None and not self.back():
            time.sleep(0.05)  # hold the learner back, so the restarted sampler delivers before the run ends
        return True


def counting_model(n_envs: int = 1, buffer_class: type = NStepReplayBuffer, **kwargs) -> TD3:
    env = DummyVecEnv([CountingEnv] * n_envs)
    buffer_kwargs = {"n_steps": N_STEPS, "gamma": GAMMA}
    defaults = {"learning_starts": 10_000, "policy_kwargs": {"net_arch": [4]}, "gamma": GAMMA, "batch_size": 8, "seed": 1}
    return TD3(
        "MlpPolicy", env, replay_buffer_class=buffer_class, replay_buffer_kwargs=buffer_kwargs, **{**defaults, **kwargs}
    )


@pytest.mark.slow
@pytest.mark.parametrize(
    ("backend", "buffer_class"),
    [("local", NStepReplayBuffer), pytest.param("ray", NStepPrioritizedReplayBuffer, marks=NEEDS_RAY)],
    indirect=["backend"],
)
def test_n_step_sums_stay_within_each_sampler_env(backend, buffer_class):
    model = counting_model(n_envs=2, buffer_class=buffer_class)
    learn_async(model, 480, env=CountingEnv, n_samplers=3, backend=backend, chunk_steps=CHUNK, replay_ratio=0.01)
    buffer = model.replay_buffer
    assert buffer.size() * 2 == model.num_timesteps == 480
    samples = buffer.sample(2000)
    obs, next_obs = samples.observations.numpy(), samples.next_observations.numpy()
    uids = set(obs[:, 0].astype(int))
    assert uids == {1 + i for i in range(6)}  # sampler i, env j has seed 1 + 2 i + j
    n_used = np.round(np.log(samples.discounts.numpy()[:, 0]) / np.log(GAMMA)).astype(int)
    returns, dones = samples.rewards.numpy()[:, 0], samples.dones.numpy()[:, 0]
    for (uid, g, t, end), (next_uid, next_g, _, _), steps, ret, done in zip(
        obs.astype(int), next_obs.astype(int), n_used, returns, dones, strict=True
    ):
        assert next_uid == uid  # never a window across samplers or envs
        # the window stops after n steps, at the episode's end, or at the end of the sampler's chunk
        assert steps == min(N_STEPS, end - t, CHUNK - g % CHUNK), (uid, g, t, end)
        assert next_g == g + steps
        assert ret == pytest.approx(sum(GAMMA**k * (g + k) for k in range(steps)), rel=1e-5)
        assert bool(done) == (end == 5 and t + steps == 5)  # terminations only, never truncations or cuts


def test_weight_versions_and_replay_ratio_bound():
    model = counting_model(learning_starts=64)
    recorder = Recorder()
    interval, ratio = 25, 0.5
    learn_async(
        model, 800, env=CountingEnv, n_samplers=2, backend="local", chunk_steps=16, replay_ratio=ratio,
        weight_sync_interval=interval, max_steps_ahead=64, callback=recorder,
    )  # fmt: skip
    stats = recorder.trainer.stats
    assert stats.updates == model._n_updates == int(ratio * (800 - 64))
    assert stats.broadcasts == [(interval * k, k) for k in range(1, stats.updates // interval + 1)]
    last = {0: 0, 1: 0}
    for sampler, version, updates, inserted in stats.chunks:
        assert last[sampler] <= version <= updates // interval  # acts with a broadcast version, never goes back
        last[sampler] = version
        # the learner never runs ahead of the data, the samplers at most max_steps_ahead ahead of the learner
        assert ratio * (inserted - 64 - 64) <= updates <= max(0, ratio * (inserted - 64))
    assert min(last.values()) >= stats.updates // interval - 3  # the samplers follow the broadcasts


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["local", RAY], indirect=True)
def test_killed_sampler_restarts_and_training_goes_on(backend):
    model = counting_model(learning_starts=100)
    recorder = Recorder(kill=0, kill_at=200)
    kwargs = {"n_samplers": 2, "backend": backend, "chunk_steps": 16, "replay_ratio": 0.1, "callback": recorder}
    learn_async(model, 1280, env=CountingEnv, **kwargs)
    stats = recorder.trainer.stats
    assert stats.restarts == [1, 0]
    assert stats.dropped > 0 and stats.dropped % 16 == 0
    assert model.num_timesteps == stats.inserted == 1280 and model.replay_buffer.size() == 1280  # nothing held was lost
    assert recorder.back()  # the restarted sampler delivers again


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["local", RAY], indirect=True)
def test_restarts_run_out_names_the_sampler(backend):
    model = counting_model()

    def env_fn():
        return CountingEnv(fail_at=40)

    with pytest.raises(SamplerError, match=r"sampler \d died 2 times \(max_restarts=1\)") as error:
        learn_async(model, 2000, env=env_fn, n_samplers=2, backend=backend, chunk_steps=16, max_restarts=1)
    assert error.value.sampler in (0, 1)


def test_callback_stops_training_and_the_last_row_is_cut():
    class Stop(BaseCallback):
        def _on_step(self) -> bool:
            return self.num_timesteps < 100

    model = counting_model()
    kwargs = {"n_samplers": 2, "backend": "local", "chunk_steps": 16, "replay_ratio": 0.01, "callback": Stop()}
    learn_async(model, 10_000, env=CountingEnv, **kwargs)
    buffer = model.replay_buffer
    assert model.num_timesteps == buffer.size() == 100
    assert buffer.timeouts[99, 0] or buffer.dones[99, 0]  # a later run's rows will not extend its n-step windows


@pytest.mark.slow
@pytest.mark.parametrize("backend", [RAY], indirect=True)
def test_d4td3_learns_pendulum_asynchronously(backend):
    from sb3_d4td3 import D4TD3

    model = D4TD3(
        "MlpPolicy", "Pendulum-v1", learning_starts=1000, batch_size=128, n_quantiles=25,
        policy_kwargs={"net_arch": [64, 64]}, seed=1,
    )  # fmt: skip
    untrained = evaluate_seeded(model)
    model.learn_async(6000, n_samplers=2, backend=backend, weight_sync_interval=200, log_interval=None)
    assert model.num_timesteps == 6000 and model._n_updates == 5000
    # which sampler's chunk arrives first varies from run to run, so the learned policy does too; the evaluation
    # itself is fixed (a fresh env, seeded), and the bar is far above the untrained policy's (about -1200)
    trained = evaluate_seeded(model)
    assert trained >= -400 and trained > untrained + 500


def evaluate_seeded(model, n_episodes: int = 10) -> float:
    env = Monitor(gym.make("Pendulum-v1"))
    env.reset(seed=123)
    return evaluate_policy(model, env, n_eval_episodes=n_episodes, deterministic=True)[0]


def test_d4pg_callbacks_logs_progress_bar_checkpoints(tmp_path):
    from sb3_d4td3 import D4PG

    kwargs = {"learning_starts": 100, "batch_size": 32, "n_quantiles": 5, "policy_kwargs": {"net_arch": [8]}}
    model = D4PG("MlpPolicy", "Pendulum-v1", **kwargs)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    checkpoints = CheckpointCallback(save_freq=200, save_path=str(tmp_path), save_replay_buffer=True)
    learn_async(model, 600, n_samplers=2, backend="local", chunk_steps=50, weight_sync_interval=100, log_interval=1,
                callback=checkpoints, progress_bar=True)  # fmt: skip
    assert model.num_timesteps == 600 and model._n_updates == 500
    columns = (tmp_path / "progress.csv").read_text().splitlines()[0].split(",")
    for key in ("async/sampler_steps_per_s", "async/updates_per_s", "async/sampler_1_version", "rollout/ep_rew_mean"):
        assert key in columns
    assert all((tmp_path / f"rl_model_{steps}_steps.zip").exists() for steps in (200, 400, 600))
    buffer_model = D4PG.load(tmp_path / "rl_model_600_steps.zip")
    buffer_model.load_replay_buffer(tmp_path / "rl_model_replay_buffer_600_steps.pkl")
    assert buffer_model.replay_buffer.size() == 600
    model.save(tmp_path / "final.zip")
    loaded = D4PG.load(tmp_path / "final.zip")
    obs = np.random.default_rng(0).normal(size=(5, 3)).astype(np.float32)
    assert np.array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])


def test_bad_arguments():
    model = counting_model()
    for kwargs, name in [
        ({"backend": "mpi"}, "backend"),
        ({"n_samplers": 0}, "n_samplers"),
        ({"weight_sync_interval": 0}, "weight_sync_interval"),
        ({"replay_ratio": -1.0}, "replay_ratio"),
        ({"replay_ratio": float("nan")}, "replay_ratio"),
        ({"chunk_steps": 0}, "chunk_steps"),
        ({"chunk_steps": 8, "max_steps_ahead": 4}, "max_steps_ahead"),
        ({"max_restarts": -1}, "max_restarts"),
        ({"env": 3}, "env"),
    ]:
        with pytest.raises(ValueError, match=name):
            learn_async(model, 100, **{"env": CountingEnv, **kwargs})
    with pytest.raises(ValueError, match="total_timesteps"):
        learn_async(model, 0, env=CountingEnv)
