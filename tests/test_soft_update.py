"""Soft updates of targets and their copies in one pass (``common/soft_update.py``).

Oracle: SB3's ``polyak_update`` (bit for bit), and the targets cast to the copies' dtypes.
"""

from __future__ import annotations

import pytest
import torch as th
from stable_baselines3.common.utils import polyak_update

from sb3_d4td3 import D4TD3
from sb3_d4td3.common import native, soft_update

SHAPES = [(2, 37, 19), (101,), (7,), (3, 5)]  # lengths off the vector width exercise the kernels' tails


@pytest.mark.parametrize("use_kernel", [True, False])
@pytest.mark.parametrize("copy_dtype", [None, th.bfloat16, th.float32])
@pytest.mark.parametrize("tau", [0.005, 0.0, 1.0, 0.3])
def test_soft_update_is_sb3_polyak_update(use_kernel, copy_dtype, tau, monkeypatch):
    if use_kernel and soft_update._native_kernels() is None:
        pytest.skip("the compiled kernel is not built")
    monkeypatch.setattr(soft_update, "_NATIVE", [soft_update._native_kernels() if use_kernel else None])
    gen = th.Generator().manual_seed(0)
    params = [th.randn(shape, generator=gen) for shape in SHAPES]
    targets = [th.randn(shape, generator=gen) for shape in SHAPES]
    targets[-1] = th.randn(SHAPES[-1][::-1], generator=gen).t()  # not contiguous: the PyTorch path
    expected = [target.clone() for target in targets]
    polyak_update(params, expected, tau)
    copies = None if copy_dtype is None else [th.full(shape, 7.0, dtype=copy_dtype) for shape in SHAPES]
    soft_update.soft_update(params, targets, tau, copies)
    for target, want in zip(targets, expected, strict=True):
        assert th.equal(target, want)
    if copies is not None:
        for copy, want in zip(copies, expected, strict=True):
            assert th.equal(copy, want.to(copy_dtype))


def test_soft_update_rejects_unpaired_parameters():
    with pytest.raises(ValueError, match="params and target_params"):
        soft_update.soft_update([th.zeros(2)], [th.zeros(2), th.zeros(2)], 0.005)


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_training_keeps_target_copies_current(precision):
    """After soft updates the bfloat16 copies that the target passes use hold the targets' new weights (the output
    layers' in float32), and the targets are SB3's polyak average of the online networks."""
    model = D4TD3(
        "MlpPolicy",
        "Pendulum-v1",
        learning_starts=50,
        batch_size=32,
        n_quantiles=11,
        tau=0.3,
        policy_kwargs={"net_arch": [32, 32]},
        precision=precision,
        seed=0,
    )
    model.learn(60)
    before = [p.detach().clone() for p in model.critic_target.parameters()]
    model.train(gradient_steps=2, batch_size=32)  # one soft update (policy_delay=2)
    after = [p.detach().clone() for p in model.critic_target.parameters()]
    polyak_update(model.critic.parameters(), before, 0.3)
    assert all(th.equal(a, b) for a, b in zip(after, before, strict=True))
    actor_copies, critic_copies = model.policy.target_copy_parameters()
    if precision == "fp32":
        assert actor_copies is None and critic_copies is None
        return
    for target, copies in ((model.actor_target, actor_copies), (model.critic_target, critic_copies)):
        dtypes = {copy.dtype for copy in copies}
        assert dtypes == {th.bfloat16, th.float32}  # hidden layers in bfloat16, the output layer float32
        for param, copy in zip(target.parameters(), copies, strict=True):
            assert th.equal(copy, param.detach().to(copy.dtype))


def test_kernel_is_built():
    """The locked install builds it (so the tests above exercise it): set SB3_D4TD3_PURE_PYTHON where none can be."""
    if native.pure_python():
        pytest.skip(f"{native.PURE_PYTHON_VAR} is set")
    assert soft_update._native_kernels() is not None
