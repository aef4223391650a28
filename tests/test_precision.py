"""``precision="bf16"``: what stays float32, saving and loading across precisions, and who inherits it."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch as th

from sb3_d4td3 import D4PG, D4TD3
from sb3_d4td3.distributed.learner import cpu_actor_state
from sb3_d4td3.distributed.sampler import Sampler, SamplerSpec

SMALL = {"learning_starts": 50, "batch_size": 32, "n_quantiles": 11, "policy_kwargs": {"net_arch": [32, 32]}, "seed": 0}


@pytest.mark.parametrize("value", ["fp16", "float32", None, 16])
def test_bad_precision_names_the_argument(value):
    with pytest.raises(ValueError, match=r"precision must be one of \('fp32', 'bf16', 'auto'\)"):
        D4TD3("MlpPolicy", "Pendulum-v1", precision=value)


@pytest.fixture
def uncapped(monkeypatch):
    """No oneDNN cap: the CPU's capabilities alone (monkeypatched by the test) set the path."""
    for name in ("ONEDNN_MAX_CPU_ISA", "DNNL_MAX_CPU_ISA"):
        monkeypatch.delenv(name, raising=False)


@pytest.mark.parametrize("native", [False, True])
def test_bf16_warns_on_a_cpu_without_native_bfloat16(native, tmp_path, monkeypatch, uncapped):
    monkeypatch.setattr(th.cpu, "get_capabilities", lambda: {"amx_bf16": native, "avx512_bf16": False, "avx2": True})
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model = D4TD3("MlpPolicy", "Pendulum-v1", precision="bf16", device="cpu", **SMALL)
        D4TD3("MlpPolicy", "Pendulum-v1", precision="fp32", device="cpu", **SMALL)  # fp32: never
        model.save(tmp_path / "model.zip")
        D4TD3.load(tmp_path / "model.zip", device="cpu")  # a load in bf16 warns too
    messages = [str(w.message) for w in caught if "no native bfloat16" in str(w.message)]
    assert len(messages) == (0 if native else 2) and all('precision="fp32"' in m for m in messages)


def test_auto_is_bf16_where_native_and_chosen_again_where_the_model_is_loaded(tmp_path, monkeypatch, uncapped):
    def cpu(native: bool) -> None:
        monkeypatch.setattr(th.cpu, "get_capabilities", lambda: {"amx_bf16": False, "avx512_bf16": native})

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # "auto" never warns: it never emulates
        cpu(native=True)
        model = D4TD3("MlpPolicy", "Pendulum-v1", precision="auto", device="cpu", **SMALL)
        assert model.precision == "auto" and model.policy.precision == "bf16"
        assert model.policy.online_shadows()[0] is not None  # the bf16 machinery, not only a label
        model.save(tmp_path / "model.zip")
        cpu(native=False)
        loaded = D4TD3.load(tmp_path / "model.zip", device="cpu")
        assert loaded.precision == "auto" and loaded.policy.precision == "fp32"
        assert loaded.policy.online_shadows() == (None, None)
        fresh = D4TD3("MlpPolicy", "Pendulum-v1", precision="auto", device="cpu", **SMALL)
        assert fresh.policy.precision == "fp32"
        # a sampler chooses for its own CPU (the learner's device can be a GPU), from the bf16 learner's spec
        spec = SamplerSpec(
            env_fns=[lambda: gym.make("Pendulum-v1")],
            policy_class=type(model.policy),
            policy_kwargs=model.policy._get_constructor_parameters(),
            actor_state=cpu_actor_state(model),
            precision=model.precision,
        )
        sampler = Sampler(spec, 0)
        assert sampler.policy.precision == "fp32"
        th.testing.assert_close(sampler.policy.actor.state_dict(), model.actor.state_dict(), rtol=0, atol=0)
        sampler.env.close()
    th.testing.assert_close(loaded.policy.state_dict(), model.policy.state_dict(), rtol=0, atol=0)  # float32 masters


@pytest.mark.parametrize("algo", [D4TD3, D4PG])
def test_bf16_keeps_float32_weights_optimizer_state_and_targets(algo):
    model = algo("MlpPolicy", "Pendulum-v1", precision="bf16", **SMALL)
    model.learn(150)
    assert model.policy.precision == "bf16"
    tensors = [*model.policy.state_dict().values()]
    for optimizer in (model.actor.optimizer, model.critic.optimizer):
        tensors += [v for state in optimizer.state.values() for v in state.values() if v.is_floating_point()]
    assert tensors and {t.dtype for t in tensors} == {th.float32}
    action, _ = model.predict(np.zeros(3, dtype=np.float32), deterministic=True)
    assert action.dtype == np.float32


@pytest.mark.parametrize(("saved", "loaded"), [("bf16", "fp32"), ("fp32", "bf16")])
def test_saved_in_one_precision_loads_and_runs_in_the_other(tmp_path, saved, loaded):
    model = D4TD3("MlpPolicy", "Pendulum-v1", precision=saved, **SMALL)
    model.learn(100)
    model.save(tmp_path / "model.zip")
    observations = np.random.default_rng(0).uniform(-1, 1, (64, 3)).astype(np.float32)
    same = D4TD3.load(tmp_path / "model.zip")
    other = D4TD3.load(tmp_path / "model.zip", env=gym.make("Pendulum-v1"), precision=loaded)
    assert (same.precision, same.policy.precision) == (saved, saved)
    assert (other.precision, other.policy.precision) == (loaded, loaded)
    reference = model.predict(observations, deterministic=True)[0]
    np.testing.assert_array_equal(same.predict(observations, deterministic=True)[0], reference)
    # the same float32 weights: only bf16 rounding separates the two precisions' actions (2 units of [-2, 2])
    np.testing.assert_allclose(other.predict(observations, deterministic=True)[0], reference, atol=0.05)
    for a, b in zip(same.policy.state_dict().values(), other.policy.state_dict().values(), strict=True):
        assert th.equal(a, b)
    other.learn(60, reset_num_timesteps=False)  # and trains on


def test_samplers_build_their_policy_with_the_models_precision():
    model = D4TD3("MlpPolicy", "Pendulum-v1", precision="bf16", **SMALL)
    kwargs = model.policy._get_constructor_parameters()  # what learn_async's SamplerSpec carries
    copy = type(model.policy)(**kwargs)
    assert copy.precision == "bf16"
    copy.actor.load_state_dict(model.actor.state_dict())
    obs = th.rand(8, 3)
    th.testing.assert_close(copy._predict(obs), model.policy._predict(obs), rtol=0, atol=0)


def test_bf16_critic_outputs_keep_float32_resolution_at_large_returns():
    """Returns of a few hundred (Hopper's) must not be rounded to bfloat16's steps of 2: the output layer is float32.

    Oracle: the same critic in float32, with its hidden activations rounded to bfloat16 as autocast rounds them.
    """
    model = D4TD3("MlpPolicy", "Pendulum-v1", precision="bf16", **SMALL)
    critic = model.critic
    with th.no_grad():
        critic.layers[-1].bias.fill_(300.0)  # Q ~ 300, where bfloat16 values are 2 apart
    obs, actions = th.rand(64, 3), th.rand(64, 1) * 2 - 1
    with th.no_grad(), model.policy.autocast():
        bf16 = critic(obs, actions).float()
    with th.no_grad():
        fp32 = critic(obs, actions)
    # bf16 rounding of inputs and hidden units moves the output by ~1e-2 of the hidden signal; the output rounding
    # alone would move it by up to 1 (half a step of 2)
    np.testing.assert_allclose(bf16.numpy(), fp32.numpy(), atol=0.1)
    assert (bf16 - bf16.round(decimals=0)).abs().max() > 0.01  # not on bfloat16's grid of integers or even numbers


def test_bf16_saturated_actor_still_gets_the_float32_gradient():
    """tanh beyond ~3 is exactly 1 in bfloat16, with gradient 0: the actor's output layer and tanh run in float32.

    Oracle: the same actor's gradient in float32.
    """
    model = D4TD3("MlpPolicy", "Pendulum-v1", precision="bf16", **SMALL)
    actor = model.actor
    with th.no_grad():
        actor.mu[-2].bias.fill_(5.0)  # tanh(5) = 0.99991: saturated, as TD3's actor often is early on
    obs = th.rand(64, 3)

    def output_layer_grad(precision_context) -> th.Tensor:
        actor.zero_grad()
        with precision_context:
            actions = actor(obs)
        actions.float().sum().backward()
        return actor.mu[-2].weight.grad.clone()

    bf16 = output_layer_grad(model.policy.autocast())
    fp32 = output_layer_grad(th.autocast("cpu", enabled=False))
    assert fp32.abs().max() > 0
    th.testing.assert_close(bf16, fp32, rtol=0.05, atol=1e-3 * fp32.abs().max().item())


def test_bf16_target_copies_follow_the_targets_through_updates_and_loads(tmp_path):
    """The bfloat16 copies of the target networks hold the targets' weights rounded (output layers exactly), after
    soft updates and after a load; oracle: the targets themselves."""
    model = D4TD3("MlpPolicy", "Pendulum-v1", precision="bf16", **SMALL)
    model.learn(120)  # updates, with soft updates of the targets

    def check() -> None:
        actor_copy, critic_copy = model.policy.target_networks()
        for target, target_copy in ((model.actor_target, actor_copy), (model.critic_target, critic_copy)):
            names = dict(target_copy.named_parameters())
            dtypes = set()
            for name, param in target.named_parameters():
                dtypes.add(names[name].dtype)
                th.testing.assert_close(names[name], param.to(names[name].dtype), rtol=0, atol=0)
            assert dtypes == {th.bfloat16, th.float32}  # hidden layers bf16, output layer float32

    check()
    other = D4TD3("MlpPolicy", "Pendulum-v1", precision="bf16", **{**SMALL, "seed": 1})
    other.save(tmp_path / "other.zip")
    model.set_parameters(str(tmp_path / "other.zip"))  # new target weights, loaded in place
    check()
    fp32 = D4TD3("MlpPolicy", "Pendulum-v1", **SMALL)
    actor_target, critic_target = fp32.policy.target_networks()
    assert actor_target is fp32.actor_target and critic_target is fp32.critic_target  # fp32: the targets themselves


def test_bf16_output_layer_multiplies_with_float32_outputs_as_its_path_does(onednn_bf16_path):
    """The critics' float32 output layer under oneDNN's bf16 math mode: sums and outputs in float32 on every path;
    on AMX its weights are rounded to bfloat16 in the product, on AVX512-BF16 and where bfloat16 is emulated the
    product is plain float32. Oracles: the layer in plain float32 on the bfloat16-rounded weights, and on the exact
    ones; the path is the one oneDNN reports taking (``ONEDNN_VERBOSE``)."""
    model = D4TD3("MlpPolicy", "Pendulum-v1", precision="bf16", **SMALL)
    out = model.critic.layers[-1]
    hidden = th.rand(2, 64, out.weight.shape[1]).to(th.bfloat16).float()  # the bfloat16 activations it gets
    with th.no_grad():
        out.weight.mul_(1 + 2.0**-12)  # off bfloat16's grid
        exact = th.baddbmm(out.bias, hidden, out.weight)
        rounded = th.baddbmm(out.bias, hidden, out.weight.to(th.bfloat16).float())
        with model.policy.autocast(), th.autocast("cpu", enabled=False):
            assert th.backends.mkldnn.matmul.fp32_precision == "bf16"
            got = th.baddbmm(out.bias, hidden, out.weight)
    assert th.backends.mkldnn.matmul.fp32_precision != "bf16"  # restored
    assert got.dtype == th.float32
    oracle, other = (rounded, exact) if onednn_bf16_path == "amx" else (exact, rounded)
    th.testing.assert_close(got, oracle, rtol=1e-5, atol=1e-6)
    assert not th.allclose(got, other, rtol=1e-6, atol=0)


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_training_runs_its_backward_passes_in_the_output_layers_mode(precision, monkeypatch):
    """train's backward passes (outside the forward passes' autocast) see the same float32-matmul mode."""
    from sb3_d4td3.d4td3 import d4td3 as module

    seen = []
    original = module.optimizer_step

    def spy(*args, **kwargs):
        seen.append(th.backends.mkldnn.matmul.fp32_precision)
        return original(*args, **kwargs)

    monkeypatch.setattr(module, "optimizer_step", spy)
    model = D4TD3("MlpPolicy", "Pendulum-v1", precision=precision, **SMALL)
    before = th.backends.mkldnn.matmul.fp32_precision
    model.learn(60)
    assert seen and set(seen) == ({"bf16"} if precision == "bf16" else {before})
    assert th.backends.mkldnn.matmul.fp32_precision == before


def test_float32_matmuls_is_a_no_op_in_fp32_and_restores_after_an_error():
    from sb3_d4td3.common.precision import float32_matmuls

    before = th.backends.mkldnn.matmul.fp32_precision
    with float32_matmuls("fp32", "cpu"):
        assert th.backends.mkldnn.matmul.fp32_precision == before
    with pytest.raises(RuntimeError, match="inside"), float32_matmuls("bf16", "cpu"):
        assert th.backends.mkldnn.matmul.fp32_precision == "bf16"
        raise RuntimeError("inside")
    assert th.backends.mkldnn.matmul.fp32_precision == before


@pytest.mark.parametrize(
    ("cap", "amx", "avx512_bf16", "expected"),
    [
        (None, True, True, "amx"),
        ("AVX512_CORE_AMX", True, True, "amx"),
        ("avx10_1_512_amx", True, True, "amx"),  # an alias, in any case
        ("AVX512_CORE_FP16", True, True, "avx512_bf16"),  # below AMX: the AMX CPU's AVX512-BF16 path
        ("AVX512_CORE_BF16", True, True, "avx512_bf16"),
        ("AVX512_CORE", True, True, "emulated"),  # torch still calls bf16 supported here
        ("AVX2", True, True, "emulated"),
        (None, False, True, "avx512_bf16"),
        ("AVX512_CORE_AMX", False, True, "avx512_bf16"),  # a cap above the CPU: the CPU's own path
        ("DEFAULT", False, True, "avx512_bf16"),
        (None, False, False, "emulated"),
        ("AVX512_CORE_AMX", False, False, "emulated"),
    ],
)
def test_cpu_bf16_path_is_the_cpus_capped_by_onednns_isa(cap, amx, avx512_bf16, expected, monkeypatch, uncapped):
    from sb3_d4td3.common.precision import cpu_bf16_path, native_bf16

    monkeypatch.setattr(th.cpu, "get_capabilities", lambda: {"amx_bf16": amx, "avx512_bf16": avx512_bf16})
    if cap is not None:
        monkeypatch.setenv("ONEDNN_MAX_CPU_ISA", cap)
    assert cpu_bf16_path() == expected
    assert native_bf16("cpu") == (expected != "emulated")


def test_cpu_bf16_path_is_the_kernel_onednn_runs(onednn_bf16_path):
    """On this machine, under this process's cap (``make test-isa`` runs it under each): the predicted path is the
    one oneDNN reports running, and ``"auto"`` chooses bf16 exactly where that path is native and at parity."""
    from sb3_d4td3.common.precision import AUTO_BF16_PATHS, cpu_bf16_path

    assert cpu_bf16_path() == onednn_bf16_path
    for algo in (D4TD3, D4PG):
        model = algo("MlpPolicy", "Pendulum-v1", precision="auto", device="cpu", **SMALL)
        assert model.policy.precision == ("bf16" if onednn_bf16_path in AUTO_BF16_PATHS else "fp32")
