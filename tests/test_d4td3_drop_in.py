"""D4TD3 as a drop-in for TD3: TD3's argument values, every policy type, Dict (and nested Dict) observations."""

import os

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import TD3
from stable_baselines3.common.buffers import DictReplayBuffer
from stable_baselines3.common.envs import BitFlippingEnv, FakeImageEnv
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.torch_layers import CombinedExtractor, NatureCNN

from sb3_d4td3 import D4PG, D4TD3
from sb3_d4td3.common.dict_buffers import DictNStepPrioritizedReplayBuffer, DictNStepReplayBuffer
from sb3_d4td3.common.nested_dict import FlattenNestedDict, flatten_dict_obs, flatten_dict_space

SMALL = {"learning_starts": 50, "batch_size": 32, "buffer_size": 2000, "n_quantiles": 11, "policy_kwargs": {"net_arch": [16]}}


def _copies(module: th.nn.Module) -> list[th.Tensor]:
    return [p.detach().clone() for p in module.parameters()]


def _equal(a: list[th.Tensor], module: th.nn.Module) -> bool:
    return all(th.equal(x, y) for x, y in zip(a, module.parameters(), strict=True))


def test_buffer_smaller_than_batch_samples_stored_transitions_with_replacement():
    model = D4TD3("MlpPolicy", "Pendulum-v1", **{**SMALL, "buffer_size": 20, "batch_size": 64, "learning_starts": 30}, seed=0)
    buffer, batches = model.replay_buffer, []
    sample = buffer.sample
    buffer.sample = lambda *args, **kwargs: batches.append(sample(*args, **kwargs)) or batches[-1]
    model.learn(100)
    assert model._n_updates == 70 and len(batches) == 70  # one 64-transition batch per step from 20 stored ones
    for batch in batches:
        assert batch.observations.shape == (64, 3) and batch.indices.max() < 20
        assert len(set(batch.indices.tolist())) < 64  # drawn with replacement
    # the last batch holds the stored transitions it names
    np.testing.assert_array_equal(batches[-1].observations.numpy(), buffer.observations[batches[-1].indices, 0])


@pytest.mark.parametrize("tau", [0.0, 1.0])
def test_tau_zero_freezes_targets_and_one_copies_the_online_networks(tau):
    model = D4TD3("MlpPolicy", "Pendulum-v1", **SMALL, tau=tau, policy_delay=1, seed=0)
    critic, actor = _copies(model.critic), _copies(model.actor)
    critic_target, actor_target = _copies(model.critic_target), _copies(model.actor_target)
    model.learn(100)
    assert not _equal(critic, model.critic) and not _equal(actor, model.actor)  # the online networks learned
    if tau == 0:  # theta' <- 0 theta + 1 theta'
        assert _equal(critic_target, model.critic_target) and _equal(actor_target, model.actor_target)
    else:  # theta' <- theta after the last (actor and target) update
        assert _equal(_copies(model.critic), model.critic_target) and _equal(_copies(model.actor), model.actor_target)


@pytest.mark.parametrize("share_features_extractor", [False, True])
def test_cnn_policy_features_as_td3(share_features_extractor):
    env = FakeImageEnv(screen_height=36, screen_width=36, n_channels=1, discrete=False)
    kwargs = {"buffer_size": 200, "learning_starts": 40, "batch_size": 16, "seed": 0}
    policy_kwargs = {"net_arch": [8], "share_features_extractor": share_features_extractor}
    peer = TD3("CnnPolicy", env, policy_kwargs=policy_kwargs, **kwargs)
    # policy_delay larger than the number of updates: only critic losses, whose gradient must not reach a shared CNN
    model = D4TD3("CnnPolicy", env, policy_kwargs=policy_kwargs, n_quantiles=5, policy_delay=1000, **kwargs)
    critic, actor = model.critic, model.actor
    assert isinstance(critic.features_extractor, NatureCNN) and isinstance(actor.features_extractor, NatureCNN)
    assert critic.features_dim == critic.features_extractor.features_dim == peer.critic.features_extractor.features_dim
    sharing = critic.features_extractor is actor.features_extractor
    assert sharing == (peer.critic.features_extractor is peer.actor.features_extractor) == share_features_extractor
    extractor_before, actor_extractor_before = _copies(critic.features_extractor), _copies(actor.features_extractor)
    model.learn(80)
    assert model._n_updates == 40 and np.isfinite(model.logger.name_to_value["train/critic_loss"])
    assert _equal(actor_extractor_before, actor.features_extractor)  # no actor update
    assert _equal(extractor_before, critic.features_extractor) == share_features_extractor
    # images are divided by 255 before the CNN (normalize_images=True)
    obs = th.as_tensor(model.replay_buffer.observations[:5, 0])
    assert obs.dtype == th.uint8
    th.testing.assert_close(critic.extract_features(obs, critic.features_extractor), critic.features_extractor(obs / 255.0))


@pytest.mark.parametrize(
    ("kwargs", "expected"),
    [
        ({}, DictNStepPrioritizedReplayBuffer),
        ({"prioritized_replay": False, "n_steps": 3}, DictNStepReplayBuffer),
        ({"prioritized_replay": False, "n_steps": 1}, DictReplayBuffer),
    ],
)
def test_dict_observations_get_the_dict_variant_of_each_buffer(kwargs, expected):
    model = D4TD3("MultiInputPolicy", BitFlippingEnv(n_bits=4, continuous=True), **{**SMALL, "gamma": 0.9, **kwargs})
    assert type(model.replay_buffer) is expected and isinstance(model.actor.features_extractor, CombinedExtractor)
    if expected is not DictReplayBuffer:
        assert model.replay_buffer.n_steps == model.n_steps and model.replay_buffer.gamma == 0.9
    model.learn(100)
    assert model._n_updates == 50 and np.isfinite(model.logger.name_to_value["train/critic_loss"])


def l2m_dict_env() -> gym.Env:
    pytest.importorskip("sb3_d4td3.envs.l2m.env")
    return gym.make("L2MWalkAround-v0", obs_as_dict=True)


def test_multi_input_policy_learns_saves_and_loads_on_l2m_nested_dict_observations(tmp_path):
    env = l2m_dict_env()
    model = D4TD3("MultiInputPolicy", env, **{**SMALL, "buffer_size": 500, "learning_starts": 100}, seed=0)
    # SB3 refuses nested Dict spaces and scalar leaves: D4TD3 flattens them (and so the buffer and policy see flat ones)
    assert model.observation_space == flatten_dict_space(env.observation_space)
    assert isinstance(model.get_env().envs[0].env, FlattenNestedDict)
    assert isinstance(model.replay_buffer, DictNStepPrioritizedReplayBuffer) and model.replay_buffer.n_steps == 5
    model.learn(300)
    assert model._n_updates == 200
    leaves = model.replay_buffer.sum_tree[np.arange(model.replay_buffer.n_valid_slots())]
    assert len(np.unique(leaves)) > 1  # priorities were updated from the TD errors
    model.save(tmp_path / "model")
    loaded = D4TD3.load(tmp_path / "model", env=l2m_dict_env())
    for a, b in zip(model.policy.state_dict().values(), loaded.policy.state_dict().values(), strict=True):
        assert th.equal(a, b)
    vec_obs = model.get_env().reset()
    expected = model.predict(vec_obs, deterministic=True)[0]
    np.testing.assert_array_equal(loaded.predict(vec_obs, deterministic=True)[0], expected)
    raw, _ = l2m_dict_env().reset(seed=3)  # the env's own nested dict: predict flattens it as the wrapper does
    actions = loaded.predict(raw, deterministic=True)[0]
    assert actions.shape == env.action_space.shape
    np.testing.assert_array_equal(actions, model.predict(flatten_dict_obs(raw), deterministic=True)[0])
    loaded.learn(50, reset_num_timesteps=False)
    assert loaded.num_timesteps == 350


def test_policy_kwargs_are_kept_as_given_so_load_with_them_works(tmp_path):
    model = D4TD3("MlpPolicy", "Pendulum-v1", buffer_size=100, n_critics=3, n_quantiles=7, policy_kwargs={"net_arch": [8]})
    assert model.policy_kwargs == {"net_arch": [8]} and (model.critic.n_critics, model.critic.n_quantiles) == (3, 7)
    model.save(tmp_path / "model")
    loaded = D4TD3.load(tmp_path / "model", policy_kwargs={"net_arch": [8]}, device="cpu")  # SB3's check passes
    assert (loaded.critic.n_critics, loaded.critic.n_quantiles) == (3, 7)
    with pytest.raises(ValueError, match="policy kwargs"):  # and still refuses other values
        D4TD3.load(tmp_path / "model", policy_kwargs={"net_arch": [16]})
    model = D4TD3("MlpPolicy", "Pendulum-v1", buffer_size=100, policy_kwargs={"n_critics": 1, "n_quantiles": 3})
    assert (model.critic.n_critics, model.critic.n_quantiles, model.n_critics) == (1, 3, 1)  # policy_kwargs win


def test_optimize_memory_usage_with_the_default_prioritized_n_step_buffer():
    kwargs = {**SMALL, "optimize_memory_usage": True}
    model = D4TD3("MlpPolicy", "Pendulum-v1", **kwargs, replay_buffer_kwargs={"handle_timeout_termination": False})
    assert model.replay_buffer.optimize_memory_usage and not hasattr(model.replay_buffer, "next_observations")
    model.learn(120)
    assert model._n_updates == 70 and np.isfinite(model.logger.name_to_value["train/critic_loss"])
    with pytest.raises(ValueError, match="optimize_memory_usage"):  # SB3's rule: not with timeout handling
        D4TD3("MlpPolicy", "Pendulum-v1", **kwargs)


def test_tensorboard_runs_are_named_after_the_algorithm(tmp_path):
    pytest.importorskip("tensorboard")
    for algo in (D4TD3, D4PG):
        model = algo("MlpPolicy", Monitor(gym.make("Pendulum-v1")), **SMALL, tensorboard_log=str(tmp_path))
        model.learn(60)
        model.learn(60, reset_num_timesteps=False)  # continues the same run
    assert sorted(os.listdir(tmp_path)) == ["D4PG_1", "D4TD3_1"]


def test_load_with_an_env_id_fails_as_sb3_fails(tmp_path):
    """SB3's ``load`` takes an env, not an id; the error must be SB3's own ValueError, not an AttributeError of ours."""
    errors = []
    for algo in (TD3, D4TD3):
        algo("MlpPolicy", "Pendulum-v1", buffer_size=100).save(tmp_path / f"{algo.__name__}.zip")
        with pytest.raises(ValueError) as error:
            algo.load(tmp_path / f"{algo.__name__}.zip", env="Pendulum-v1")
        errors.append(str(error.value))
    assert errors[0] == errors[1]
