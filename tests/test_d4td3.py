"""D4TD3 and D4PG: batched critics, learning on Pendulum, save/load, argument checks, SB3 features, priorities."""

import itertools
import os

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.buffers import NStepReplayBuffer, ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import configure
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise
from stable_baselines3.common.torch_layers import FlattenExtractor
from torch import nn

from sb3_d4td3 import D4PG, D4TD3, NStepPrioritizedReplayBuffer
from sb3_d4td3.d4td3.policies import QuantileCriticEnsemble

# Pendulum hyperparameters shared by the learning tests (reusable in hyperparams/*.yml): 8000 steps; all 10 seeds
# tried reach about -135 with both algorithms (D4PG at 5000-7000 steps, or with n_steps=5, still failed some seeds).
PENDULUM_STEPS = 8000
PENDULUM = {
    "learning_starts": 1000,
    "batch_size": 128,
    "gamma": 0.98,
    "n_steps": 3,
    "n_quantiles": 25,
    "policy_kwargs": {"net_arch": [64, 64]},
}
SMALL = {
    "learning_starts": 50,
    "batch_size": 32,
    "buffer_size": 2000,
    "n_quantiles": 11,
    "policy_kwargs": {"net_arch": [16, 16]},
}


@pytest.mark.parametrize(("n_critics", "net_arch"), [(1, [16, 8]), (3, [16, 8]), (2, [])])
def test_batched_critics_equal_separate_linear_stacks(n_critics, net_arch):
    th.manual_seed(0)
    obs_space, act_space = spaces.Box(-1, 1, (5,)), spaces.Box(-1, 1, (3,))
    features = FlattenExtractor(obs_space)
    ensemble = QuantileCriticEnsemble(obs_space, act_space, net_arch, features, 5, nn.ReLU, True, n_critics, 7)
    sizes = [8, *net_arch, 7]
    separate = []
    for k in range(n_critics):  # nn.Linear stacks on cat([obs, action]) with the ensemble's weights
        linears = [nn.Linear(i, o) for i, o in itertools.pairwise(sizes)]
        with th.no_grad():
            linears[0].weight.copy_(th.cat([ensemble.layers[0].weight[k], ensemble.action_weight[k]]).T)
            for linear, layer in zip(linears, ensemble.layers, strict=True):
                if linear is not linears[0]:
                    linear.weight.copy_(layer.weight[k].T)
                linear.bias.copy_(layer.bias[k, 0])
        modules = [m for linear in linears for m in (linear, nn.ReLU())][:-1]
        separate.append(nn.Sequential(*modules))

    def reference(obs, actions):
        return th.stack([net(th.cat([obs, actions], dim=1)) for net in separate], dim=1)

    obs, actions = th.randn(10, 5), th.randn(10, 3, requires_grad=True)
    out, expected = ensemble(obs, actions), reference(obs, actions)
    assert out.shape == (10, n_critics, 7)
    th.testing.assert_close(out, expected)
    # gradients: weights, biases and the actions (the actor's gradient path)
    probe = th.randn_like(out)
    grads = th.autograd.grad((out * probe).sum(), [actions, *ensemble.parameters()])
    ref = th.autograd.grad((expected * probe).sum(), [actions, *[p for net in separate for p in net.parameters()]])
    th.testing.assert_close(grads[0], ref[0])
    grad = dict(zip([n for n, _ in ensemble.named_parameters()], grads[1:], strict=True))
    n_params = 2 * (len(sizes) - 1)
    for k in range(n_critics):
        ref_k = ref[1 + n_params * k : 1 + n_params * (k + 1)]
        th.testing.assert_close(th.cat([grad["layers.0.weight"][k], grad["action_layer.weight"][k]]), ref_k[0].T)
        for i in range(len(sizes) - 1):
            if i > 0:
                th.testing.assert_close(grad[f"layers.{i}.weight"][k], ref_k[2 * i].T)
            th.testing.assert_close(grad[f"layers.{i}.bias"][k, 0], ref_k[2 * i + 1])
    # the first critic alone (TD3's actor_critic="first"), and Q = mean over quantiles from the averaged last layer
    th.testing.assert_close(ensemble(obs, actions, n_members=1)[:, 0], expected[:, 0])
    th.testing.assert_close(ensemble.q_values(obs, actions), expected.mean(dim=2))
    th.testing.assert_close(ensemble.q_values(obs, actions, n_members=1), expected[:, :1].mean(dim=2))
    (grad_q,) = th.autograd.grad(ensemble.q_values(obs, actions).min(dim=1).values.sum(), actions)
    (grad_ref,) = th.autograd.grad(reference(obs, actions).mean(dim=2).min(dim=1).values.sum(), actions)
    th.testing.assert_close(grad_q, grad_ref)


def _evaluate(model, n_episodes=10):
    env = Monitor(gym.make("Pendulum-v1"))
    env.reset(seed=123)
    mean, _ = evaluate_policy(model, env, n_eval_episodes=n_episodes, deterministic=True)
    return mean


@pytest.mark.slow
@pytest.mark.parametrize(("algo", "precision"), [(D4TD3, "fp32"), (D4PG, "fp32"), (D4TD3, "bf16"), (D4PG, "bf16")])
def test_learns_pendulum(algo, precision):
    """Seed 0 of each; ``benchmarks/results/bf16_parity.md`` has 3 seeds of each in both precisions on every path."""
    model = algo("MlpPolicy", "Pendulum-v1", seed=0, precision=precision, **PENDULUM)
    model.learn(PENDULUM_STEPS)
    assert _evaluate(model) >= -400


def _small_model(algo=D4TD3, **kwargs):
    return algo("MlpPolicy", "Pendulum-v1", seed=1, **{**SMALL, **kwargs})


def test_defaults_are_the_papers_d4td3_and_d4pg():
    model = D4TD3("MlpPolicy", "Pendulum-v1", buffer_size=1000)
    assert isinstance(model.replay_buffer, NStepPrioritizedReplayBuffer)
    assert model.replay_buffer.n_steps == 5 and model.replay_buffer.gamma == model.gamma
    assert (model.critic.n_critics, model.critic.n_quantiles, model.policy_delay) == (2, 101, 2)
    assert (model.target_policy_noise, model.target_noise_clip, model.twin_reduction) == (0.2, 0.5, "lower_mean")
    assert isinstance(model.action_noise, NormalActionNoise) and model.action_noise._sigma[0] == 0.1
    d4pg = D4PG("MlpPolicy", "Pendulum-v1", buffer_size=1000)
    assert (d4pg.critic.n_critics, d4pg.policy_delay, d4pg.target_policy_noise) == (1, 1, 0.0)
    assert isinstance(d4pg.replay_buffer, NStepPrioritizedReplayBuffer) and d4pg.critic.n_quantiles == 101


def test_replay_buffer_choice_and_n_steps_plumbing(recwarn):
    assert type(_small_model(prioritized_replay=False, n_steps=1).replay_buffer) is ReplayBuffer
    model = _small_model(prioritized_replay=False, n_steps=3)
    assert type(model.replay_buffer) is NStepReplayBuffer and model.replay_buffer.n_steps == 3
    model = _small_model(n_steps=4, gamma=0.9)
    assert model.replay_buffer.n_steps == 4 and model.replay_buffer.gamma == 0.9
    model = _small_model(replay_buffer_class=NStepReplayBuffer, replay_buffer_kwargs={"n_steps": 2})
    assert model.replay_buffer.n_steps == model.n_steps == 2
    assert not [w for w in recwarn if "n_steps" in str(w.message)]  # SB3's "n_steps is ignored" does not apply
    with pytest.warns(UserWarning, match="n_steps"):  # a non n-step buffer really ignores it
        _small_model(replay_buffer_class=ReplayBuffer, n_steps=3)


def test_exploration_noise_options():
    assert _small_model(exploration_noise=0.0).action_noise is None
    assert _small_model(exploration_noise=0.3).action_noise._sigma[0] == 0.3
    noise = OrnsteinUhlenbeckActionNoise(np.zeros(1), np.ones(1))
    assert _small_model(action_noise=noise).action_noise is noise


BAD_ARGUMENTS = [
    ("n_steps", {"n_steps": 0}),
    ("n_quantiles", {"n_quantiles": 0}),
    ("n_quantiles", {"n_quantiles": 2.5}),
    ("n_quantiles", {"distributional": False, "n_quantiles": 5}),
    ("n_critics", {"n_critics": 0}),
    ("n_critics", {"policy_kwargs": {"n_critics": 0}}),
    ("twin_reduction", {"twin_reduction": "mean"}),
    ("actor_critic", {"actor_critic": "second"}),
    ("buffer_size", {"buffer_size": 0}),
    ("batch_size", {"batch_size": 0}),
    ("policy_delay", {"policy_delay": 0}),
    ("tau", {"tau": -0.1}),
    ("tau", {"tau": float("nan")}),
    ("tau", {"tau": 1.5}),
    ("target_policy_noise", {"target_policy_noise": -0.1}),
    ("target_noise_clip", {"target_noise_clip": -1.0}),
    ("exploration_noise", {"exploration_noise": -0.1}),
    ("priority_epsilon", {"priority_epsilon": 0.0}),
    ("top_quantiles_to_drop_per_net", {"twin_reduction": "truncate", "n_quantiles": 5, "top_quantiles_to_drop_per_net": 5}),
    ("top_quantiles_to_drop_per_net", {"twin_reduction": "truncate", "top_quantiles_to_drop_per_net": -1}),
    ("alpha", {"replay_buffer_kwargs": {"alpha": 1.5}}),
    ("beta0", {"replay_buffer_kwargs": {"beta0": 0.0}}),
]


@pytest.mark.parametrize(("name", "kwargs"), BAD_ARGUMENTS, ids=[f"{n}-{i}" for i, (n, _) in enumerate(BAD_ARGUMENTS)])
def test_bad_arguments_raise_value_error_naming_them(name, kwargs):
    with pytest.raises(ValueError, match=name):
        D4TD3("MlpPolicy", "Pendulum-v1", **{"buffer_size": 1000, **kwargs})


def test_save_load_round_trip_identical_predictions_and_buffer(tmp_path):
    model = _small_model(n_critics=3, n_steps=3)
    model.learn(150)
    model.save(tmp_path / "model")
    model.save_replay_buffer(tmp_path / "buffer")
    assert sorted(os.listdir(tmp_path)) == ["buffer.pkl", "model.zip"]  # atomic writes leave no temporary file

    loaded = D4TD3.load(tmp_path / "model", env=model.get_env())
    loaded.load_replay_buffer(tmp_path / "buffer")
    assert (loaded.critic.n_critics, loaded.critic.n_quantiles, loaded.n_steps) == (3, 11, 3)
    obs = np.random.default_rng(0).uniform(-1, 1, (20, 3)).astype(np.float32)
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])
    for a, b in zip(model.policy.state_dict().values(), loaded.policy.state_dict().values(), strict=True):
        assert th.equal(a, b)
    old, new = model.replay_buffer, loaded.replay_buffer
    assert type(new) is type(old) and (new.pos, new.full, new.n_steps, new.beta) == (old.pos, old.full, old.n_steps, old.beta)
    for field in ("observations", "next_observations", "actions", "rewards", "dones", "timeouts"):
        np.testing.assert_array_equal(getattr(new, field), getattr(old, field))
    n = old.n_valid_slots()
    np.testing.assert_array_equal(new.sum_tree[np.arange(n)], old.sum_tree[np.arange(n)])
    loaded.learn(60, reset_num_timesteps=False)  # and training goes on
    assert loaded.num_timesteps == 210


def test_failed_save_keeps_the_previous_file(tmp_path, monkeypatch):
    model = _small_model()
    path = tmp_path / "model.zip"
    model.save(path)
    before = path.read_bytes()

    def broken_save(self, target, *args, **kwargs):
        with open(target, "wb") as f:
            f.write(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(BaseAlgorithm, "save", broken_save)
    with pytest.raises(OSError, match="disk full"):
        model.save(path)
    assert path.read_bytes() == before and os.listdir(tmp_path) == ["model.zip"]


def test_gradient_steps_minus_one_two_envs_logger_keys_and_callbacks(tmp_path):
    env = make_vec_env("Pendulum-v1", n_envs=2, seed=0)
    model = D4TD3("MlpPolicy", env, gradient_steps=-1, seed=0, **SMALL)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    calls = []

    class Count(BaseCallback):
        def _on_step(self):
            calls.append(self.num_timesteps)
            return True

    model.learn(400, callback=Count(), log_interval=1, progress_bar=True)
    assert model.num_timesteps == 400 and calls[-1] == 400 and len(calls) == 200
    # gradient_steps=-1: one gradient step per environment step collected after learning_starts
    assert model._n_updates == 400 - 50
    header = (tmp_path / "progress.csv").read_text().splitlines()[0].split(",")
    for key in ("train/critic_loss", "train/actor_loss", "train/priority_mean", "train/beta", "train/n_updates"):
        assert key in header
    model.set_env(make_vec_env("Pendulum-v1", n_envs=2, seed=1))
    model.learn(100, reset_num_timesteps=False)
    assert model.num_timesteps == 500


@pytest.mark.parametrize(
    "kwargs",
    [
        {"twin_reduction": "quantile_min", "actor_critic": "first"},
        {"twin_reduction": "truncate", "top_quantiles_to_drop_per_net": 2},
        {"distributional": False, "n_quantiles": None, "n_steps": 1, "prioritized_replay": False},  # TD3-like
        {"policy_kwargs": {"net_arch": {"pi": [8], "qf": [16, 8]}, "n_quantiles": 5}},
    ],
)
def test_configurations_train(kwargs):
    model = _small_model(**kwargs)
    model.learn(120)
    assert model._n_updates == 70 and np.isfinite(model.logger.name_to_value["train/critic_loss"])


def test_priorities_are_updated_and_weights_used():
    model = _small_model(learning_starts=10_000)
    model.learn(200)  # fills the buffer, no gradient step
    buffer = model.replay_buffer
    n = buffer.n_valid_slots()
    leaves_before = buffer.sum_tree[np.arange(n)].copy()
    assert np.all(leaves_before == leaves_before[0])  # every new transition has the max priority
    sampled, updates = [], []
    sample, update = buffer.sample, buffer.update_priorities
    buffer.sample = lambda *args, **kwargs: sampled.append(sample(*args, **kwargs)) or sampled[-1]
    buffer.update_priorities = lambda indices, priorities: updates.append((indices, priorities)) or update(indices, priorities)
    model.train(gradient_steps=3, batch_size=32)
    assert len(updates) == 3
    for data, (indices, priorities) in zip(sampled, updates, strict=True):
        assert indices is data.indices and priorities.shape == (32,) and np.all(priorities > 0)
    indices, priorities = updates[-1]
    last = dict(zip(indices, priorities, strict=True))
    leaves = buffer.sum_tree[np.array(list(last))]
    np.testing.assert_allclose(leaves, np.array(list(last.values())) ** buffer.alpha, rtol=1e-5)
    assert model.logger.name_to_value["train/priority_mean"] > 0

    # importance weights scale the critic loss: all-zero weights leave a fresh critic untouched
    fresh = _small_model(learning_starts=10_000, policy_delay=100)
    fresh.learn(200)
    sample = fresh.replay_buffer.sample
    fresh.replay_buffer.sample = lambda *args, **kwargs: sample(*args, **kwargs)._replace(
        weights=th.zeros(kwargs.get("batch_size", args[0]), 1)
    )
    before = [p.clone() for p in fresh.critic.parameters()]
    fresh.train(gradient_steps=1, batch_size=32)
    assert fresh.logger.name_to_value["train/critic_loss"] == 0.0
    assert all(th.equal(a, b) for a, b in zip(before, fresh.critic.parameters(), strict=True))
    fresh.replay_buffer.sample = sample
    fresh.train(gradient_steps=1, batch_size=32)
    assert not all(th.equal(a, b) for a, b in zip(before, fresh.critic.parameters(), strict=True))


def test_critic_parameters_start_with_the_features_extractor_and_old_state_dicts_load():
    th.manual_seed(0)
    obs_space, act_space = spaces.Box(-1, 1, (5,)), spaces.Box(-1, 1, (3,))
    ensemble = QuantileCriticEnsemble(obs_space, act_space, [8], nn.Flatten(), 5, n_critics=2, n_quantiles=4)
    names = [name for name, _ in ensemble.named_parameters()]
    assert names == ["layers.0.weight", "layers.0.bias", "layers.1.weight", "layers.1.bias", "action_layer.weight"]
    features = FlattenExtractor(obs_space)
    features.register_parameter("scale", nn.Parameter(th.ones(1)))  # an extractor with parameters: they come first
    with_features = QuantileCriticEnsemble(obs_space, act_space, [8], features, 5, n_critics=2, n_quantiles=4)
    assert next(iter(with_features.named_parameters()))[0] == "features_extractor.scale"
    old = ensemble.state_dict()  # the layout before W_a moved into action_layer
    old["action_weight"] = old.pop("action_layer.weight")
    fresh = QuantileCriticEnsemble(obs_space, act_space, [8], nn.Flatten(), 5, n_critics=2, n_quantiles=4)
    fresh.load_state_dict(old)
    obs, actions = th.randn(6, 5), th.randn(6, 3)
    th.testing.assert_close(fresh(obs, actions), ensemble(obs, actions))
