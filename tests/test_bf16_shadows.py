"""``precision="bf16"`` trains on bfloat16 shadows of the weights, stepped by a fused Adam from bfloat16 gradients.

Oracles: ``torch.optim.Adam`` (single-tensor code) on the same gradients, and the same model trained under plain
autocast, which must give the same weights bit for bit.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.envs import FakeImageEnv

from sb3_d4td3 import D4PG, D4TD3
from sb3_d4td3.common import bf16_adam, native
from sb3_d4td3.common.precision import Bfloat16Shadows

SMALL = {"learning_starts": 50, "batch_size": 32, "n_quantiles": 11, "policy_kwargs": {"net_arch": [32, 32]}, "seed": 0}
OPTIMIZERS = [
    (th.optim.Adam, {}),
    (th.optim.Adam, {"weight_decay": 0.1, "maximize": True}),
    (th.optim.AdamW, {"weight_decay": 0.1}),
    (th.optim.Adam, {"betas": (0.3, 0.99), "eps": 1e-3}),  # 1 - beta1 > 0.5: torch's lerp takes its other form
]


@pytest.mark.parametrize("use_kernel", [True, False])
@pytest.mark.parametrize(("optimizer_class", "kwargs"), OPTIMIZERS)
def test_adam_step_from_bf16_gradients_is_torch_adam(use_kernel, optimizer_class, kwargs, monkeypatch):
    """Three steps against torch's own Adam fed the same gradients cast to float32: the PyTorch path bit for bit,
    the compiled kernel within float32 rounding (torch fuses some multiply-adds; the kernel multiplies by
    1 / sqrt(bias_correction2) where torch divides); the shadow is always the
    master rounded to bfloat16, exactly."""
    if use_kernel and bf16_adam._native_kernels() is None:
        pytest.skip("the compiled kernel is not built")
    monkeypatch.setattr(bf16_adam, "_NATIVE", [bf16_adam._native_kernels() if use_kernel else None])
    gen = th.Generator().manual_seed(0)
    shapes = {"shadowed": (2, 37, 19), "float32": (2, 1, 19)}  # a hidden layer's weight, an output layer's bias
    reference = {name: th.nn.Parameter(th.randn(shape, generator=gen)) for name, shape in shapes.items()}
    params = {name: th.nn.Parameter(param.detach().clone()) for name, param in reference.items()}
    ref_opt = optimizer_class(reference.values(), lr=1e-2, foreach=False, **kwargs)
    opt = optimizer_class(params.values(), lr=1e-2, **kwargs)
    shadow = params["shadowed"].detach().to(th.bfloat16).requires_grad_(True)
    tolerance = {"rtol": 1e-6, "atol": 1e-6} if use_kernel else {"rtol": 0, "atol": 0}
    for _ in range(3):
        grads = {name: th.randn(shape, generator=gen).to(th.bfloat16) for name, shape in shapes.items()}
        for name, param in reference.items():
            param.grad = grads[name].float()
        ref_opt.step()
        shadow.grad, params["float32"].grad = grads["shadowed"], grads["float32"].float()
        bf16_adam.adam_step(opt, [(params["shadowed"], shadow), (params["float32"], None)])
        for name, param in params.items():
            th.testing.assert_close(param, reference[name], **tolerance)
            for key in ("exp_avg", "exp_avg_sq"):
                th.testing.assert_close(opt.state[param][key], ref_opt.state[reference[name]][key], **tolerance)
            assert float(opt.state[param]["step"]) == float(ref_opt.state[reference[name]]["step"])
        assert th.equal(shadow.detach(), params["shadowed"].detach().to(th.bfloat16))


def _pair(algo, monkeypatch, policy: str = "MlpPolicy", env_fn=lambda: "Pendulum-v1", **extra) -> tuple:
    """One bf16 model trained on shadows and its copy under plain autocast: same weights, buffer and optimizers."""
    monkeypatch.setattr(bf16_adam, "_NATIVE", [None])  # the PyTorch update: torch's single-tensor Adam, exactly
    net = {"net_arch": [32, 32], "optimizer_kwargs": {"foreach": False}, **extra.pop("policy_kwargs", {})}
    kwargs = {**SMALL, "policy_kwargs": net, **extra}
    shadowed = algo(policy, env_fn(), precision="bf16", **kwargs)
    shadowed.learn(60)  # fills the buffer and trains
    plain = algo(policy, env_fn(), precision="bf16", **kwargs)
    plain.learn(1)
    plain.replay_buffer = copy.deepcopy(shadowed.replay_buffer)
    plain.policy.load_state_dict(shadowed.policy.state_dict())
    for name in ("actor", "critic"):
        # a deep copy: load_state_dict would share the state tensors of the same dtype and device
        getattr(plain, name).optimizer.load_state_dict(copy.deepcopy(getattr(shadowed, name).optimizer.state_dict()))
    plain._n_updates = shadowed._n_updates
    monkeypatch.setattr(plain.policy, "online_shadows", lambda: (None, None))
    return shadowed, plain


def _train_both_and_compare(shadowed, plain) -> None:
    before = [p.detach().clone() for p in shadowed.policy.parameters()]
    for model in (shadowed, plain):
        np.random.seed(1)
        th.manual_seed(1)
        model.train(gradient_steps=6, batch_size=32)
    for (name, a), b in zip(shadowed.policy.state_dict().items(), plain.policy.state_dict().values(), strict=True):
        assert th.equal(a, b), name
    assert all(not th.equal(a, b) for a, b in zip(before, shadowed.policy.parameters(), strict=True))  # all trained


@pytest.mark.parametrize("algo", [D4TD3, D4PG])
def test_training_on_shadows_gives_autocasts_weights_bit_for_bit(algo, monkeypatch):
    shadowed, plain = _pair(algo, monkeypatch)
    actor_shadows, critic_shadows = shadowed.policy.online_shadows()
    assert actor_shadows is not None and critic_shadows is not None
    _train_both_and_compare(shadowed, plain)


def test_a_features_extractor_shared_with_the_actor_trains_as_under_autocast(monkeypatch):
    """The critics' optimizer lists the shared CNN too, but its gradient comes from the actor's loss: one shadow per
    weight (the actor's), or the critics' shadows, swapped in last, hide it from the actor and it never trains."""

    def env():
        return FakeImageEnv(screen_height=36, screen_width=36, n_channels=1, discrete=False)

    policy_kwargs = {"share_features_extractor": True, "net_arch": [16]}
    shadowed, plain = _pair(D4TD3, monkeypatch, "CnnPolicy", env, policy_kwargs=policy_kwargs, buffer_size=200)
    actor_shadows, critic_shadows = shadowed.policy.online_shadows()
    extractor = {id(p) for p in shadowed.actor.features_extractor.parameters()}
    assert extractor <= {id(m) for m in actor_shadows.masters} and not extractor & {id(m) for m in critic_shadows.masters}
    _train_both_and_compare(shadowed, plain)


def test_shadows_cover_the_hidden_layers_and_follow_loads(tmp_path):
    model = D4TD3("MlpPolicy", "Pendulum-v1", precision="bf16", **SMALL)
    model.learn(80)
    actor_shadows, critic_shadows = model.policy.online_shadows()
    for shadows, network, out in ((actor_shadows, model.actor, "mu.4."), (critic_shadows, model.critic, "layers.2.")):
        shadowed = {id(master) for master in shadows.masters}
        for name, param in network.named_parameters():
            assert (id(param) in shadowed) != name.startswith(out), name  # all but the float32 output layer
            assert param.grad is None or id(param) not in shadowed  # shadowed: the gradient lives on the shadow
    other = D4TD3("MlpPolicy", "Pendulum-v1", precision="bf16", **{**SMALL, "seed": 1})
    other.save(tmp_path / "other.zip")
    model.set_parameters(str(tmp_path / "other.zip"))  # new weights, loaded in place
    for shadows in (actor_shadows, critic_shadows):
        assert shadows.masters and shadows.shadows
        for master, shadow in zip(shadows.masters, shadows.shadows, strict=True):
            assert th.equal(shadow.detach(), master.detach().to(th.bfloat16))


@pytest.mark.parametrize(
    "policy_kwargs",
    [{"optimizer_class": th.optim.SGD}, {"optimizer_kwargs": {"amsgrad": True}}],
    ids=["sgd", "amsgrad"],
)
def test_other_optimizers_train_under_plain_autocast(policy_kwargs):
    model = D4TD3(
        "MlpPolicy", "Pendulum-v1", precision="bf16", **{**SMALL, "policy_kwargs": {"net_arch": [32, 32], **policy_kwargs}}
    )
    assert model.policy.online_shadows() == (None, None)
    before = [p.detach().clone() for p in model.critic.parameters()]
    model.learn(80)
    assert all(not th.equal(a, b) for a, b in zip(before, model.critic.parameters(), strict=True))
    with pytest.raises(ValueError, match="optimizer must be Adam or AdamW"):
        Bfloat16Shadows(model.critic, model.critic.optimizer)


def test_the_compiled_adam_kernel_is_built():
    """The locked install builds it (so the tests above exercise it): set SB3_D4TD3_PURE_PYTHON where none can be."""
    if native.pure_python():
        pytest.skip(f"{native.PURE_PYTHON_VAR} is set")
    assert bf16_adam._native_kernels() is not None
