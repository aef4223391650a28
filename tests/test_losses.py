"""Quantile Huber loss against a direct double loop, and the twin-critic reductions on hand-made tensors."""

import numpy as np
import pytest
import torch as th

from sb3_d4td3.common import native, quantile_huber
from sb3_d4td3.common.losses import (
    quantile_huber_loss,
    quantile_huber_loss_broadcast,
    quantile_midpoints,
    reduce_twin_quantiles,
)


def direct_loss(current: np.ndarray, target: np.ndarray, kappa: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-sample loss sum_k mean_ij rho_i(y_j - theta_ki) and its gradient, one element at a time (float64)."""
    batch, n_critics, n_quantiles = current.shape
    n_targets = target.shape[1]
    loss, grad = np.zeros(batch), np.zeros(current.shape)
    for b in range(batch):
        for k in range(n_critics):
            for i in range(n_quantiles):
                tau = (i + 0.5) / n_quantiles
                for j in range(n_targets):
                    u = target[b, j] - current[b, k, i]
                    weight = abs(tau - (u < 0))
                    huber = 0.5 * u * u if abs(u) <= kappa else kappa * (abs(u) - 0.5 * kappa)
                    d_huber = u if abs(u) <= kappa else kappa * np.sign(u)  # dL/du
                    loss[b] += weight * huber / (n_quantiles * n_targets)
                    grad[b, k, i] -= weight * d_huber / (n_quantiles * n_targets)  # du/dtheta = -1
    return loss, grad


def random_case(seed: int, batch: int, n_critics: int, n_quantiles: int, n_targets: int, scale: float, offset: float):
    gen = th.Generator().manual_seed(seed)
    current = th.randn(batch, n_critics, n_quantiles, generator=gen) * scale + offset
    target = th.randn(batch, n_targets, generator=gen) * scale + offset + 0.3
    # exact ties between targets, and between a target and a current quantile, and at u = +-kappa
    target[0, 1] = target[0, 0]
    current[0, 0, 0] = target[0, 2]
    current[-1, -1, -1] = target[-1, 0] + 1.0
    return current, target


CASES = [  # seed, batch, n_critics, n_quantiles, n_targets, scale, offset, kappa
    (0, 6, 2, 7, 7, 2.0, 0.0, 1.0),  # lower_mean / quantile_min sizes
    (1, 5, 2, 5, 8, 1.0, -40.0, 1.0),  # truncate-like: more targets than quantiles, far from 0
    (2, 4, 3, 6, 11, 0.2, 500.0, 1.0),  # all |u| < kappa: only the quadratic ranges
    (3, 4, 1, 9, 9, 30.0, 0.0, 1.0),  # all |u| >> kappa: only the linear ranges
    (4, 3, 2, 4, 6, 1.5, 3.0, 0.5),  # another kappa
]


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("with_weights", [False, True])
def test_quantile_huber_loss_matches_direct_formula(case, with_weights, monkeypatch):
    seed, batch, n_critics, n_quantiles, n_targets, scale, offset, kappa = case
    current, target = random_case(seed, batch, n_critics, n_quantiles, n_targets, scale, offset)
    weights = th.rand(batch, generator=th.Generator().manual_seed(seed)) if with_weights else th.ones(batch)
    expected_loss, expected_grad = direct_loss(current.double().numpy(), target.double().numpy(), kappa)

    current.requires_grad_(True)
    per_sample = quantile_huber_loss(current, target, kappa=kappa)
    assert per_sample.shape == (batch,)
    np.testing.assert_allclose(per_sample.detach().numpy(), expected_loss, rtol=2e-5, atol=1e-5)
    (per_sample * weights).mean().backward()
    weighted_grad = expected_grad * weights.numpy()[:, None, None] / batch
    np.testing.assert_allclose(current.grad.numpy(), weighted_grad, rtol=2e-5, atol=1e-6)

    # the broadcast version and the binary-search brackets (used off the CPU) agree too
    np.testing.assert_allclose(
        quantile_huber_loss_broadcast(current, target, kappa=kappa).detach().numpy(), expected_loss, rtol=2e-5, atol=1e-5
    )
    # every path of the kernel: the compiled one (when built), the NumPy merge, the binary search used off the CPU
    taus, scale_ij = quantile_midpoints(n_quantiles), n_quantiles * n_targets
    for kernel, cpu_merge in ((quantile_huber._native_kernel(), True), (None, True), (None, False)):
        monkeypatch.setattr(quantile_huber, "_NATIVE", [kernel])
        monkeypatch.setattr(quantile_huber, "_CPU_MERGE", cpu_merge)
        loss_sum, grad_sum = quantile_huber.rho_sums(current.detach(), target, taus, kappa, 1.0, True)
        np.testing.assert_allclose(loss_sum.numpy() / scale_ij, expected_loss, rtol=2e-5, atol=1e-5)
        np.testing.assert_allclose(grad_sum.numpy() / scale_ij, expected_grad, rtol=2e-5, atol=1e-6)
        loss_only, no_grad = quantile_huber.rho_sums(current.detach(), target, taus, kappa, 1.0, False)
        assert no_grad is None and th.equal(loss_only, loss_sum)


@pytest.mark.parametrize("native", [True, False], ids=["compiled", "numpy"])
@pytest.mark.parametrize("ordered", [False, True], ids=["random", "sorted"])
def test_quantile_huber_loss_full_size_matches_broadcast_and_gradient_flows_only_to_current(native, ordered, monkeypatch):
    if native and quantile_huber._native_kernel() is None:
        pytest.skip("the compiled kernel is not built (test_install checks that the locked install has it)")
    monkeypatch.setattr(quantile_huber, "_NATIVE", [quantile_huber._native_kernel() if native else None])
    current, target = random_case(7, 150, 2, 101, 101, 5.0, -200.0)  # several blocks of rows, the last one partial
    if ordered:  # trained critics' quantiles: (nearly) sorted, the compiled kernel's short walks
        current, target = current.sort(dim=2).values, target.sort(dim=1).values
    current.requires_grad_(True)
    fast = quantile_huber_loss(current, target)
    slow = quantile_huber_loss_broadcast(current.double(), target.double())
    np.testing.assert_allclose(fast.detach().numpy(), slow.detach().numpy(), rtol=1e-4)
    (grad_fast,) = th.autograd.grad(fast.sum(), current)
    (grad_slow,) = th.autograd.grad(slow.sum(), current)
    np.testing.assert_allclose(grad_fast.numpy(), grad_slow.numpy(), rtol=1e-4, atol=1e-7)
    # a target that needs a gradient goes through the broadcast path and gets one
    target.requires_grad_(True)
    (grad_target,) = th.autograd.grad(quantile_huber_loss(current, target).sum(), target)
    assert grad_target.abs().sum() > 0


def test_quantile_huber_loss_rejects_bad_shapes():
    with pytest.raises(ValueError, match="current_quantiles"):
        quantile_huber_loss(th.zeros(4, 5), th.zeros(4, 5))
    with pytest.raises(ValueError, match="target_quantiles"):
        quantile_huber_loss(th.zeros(4, 2, 5), th.zeros(3, 5))
    with pytest.raises(ValueError, match="kappa"):
        quantile_huber_loss(th.zeros(4, 2, 5), th.zeros(4, 5), kappa=0.0)
    with pytest.raises(ValueError, match="taus"):
        quantile_huber_loss(th.zeros(4, 2, 5), th.zeros(4, 5), taus=th.zeros(4))


def test_quantile_midpoints():
    np.testing.assert_allclose(quantile_midpoints(4).numpy(), [0.125, 0.375, 0.625, 0.875])


# Two samples, two critics, three quantiles. Sample 0: critic 1 has the lower mean; sample 1: critic 0 does.
Z = th.tensor(
    [
        [[1.0, 5.0, 3.0], [0.0, 2.0, 6.5]],  # means 3.0, 2.8333
        [[-1.0, 0.0, 4.0], [2.0, -3.0, 7.0]],  # means 1.0, 2.0
    ]
)


def test_twin_reduction_lower_mean_takes_the_whole_vector_of_the_lower_critic():
    expected = th.tensor([[0.0, 2.0, 6.5], [-1.0, 0.0, 4.0]])
    assert th.equal(reduce_twin_quantiles(Z, "lower_mean"), expected)


def test_twin_reduction_quantile_min_is_the_elementwise_min_of_sorted_quantiles():
    # sorted: sample 0: [1, 3, 5] and [0, 2, 6.5] -> [0, 2, 5]; sample 1: [-1, 0, 4] and [-3, 2, 7] -> [-3, 0, 4]
    expected = th.tensor([[0.0, 2.0, 5.0], [-3.0, 0.0, 4.0]])
    assert th.equal(reduce_twin_quantiles(Z, "quantile_min"), expected)


def test_twin_reduction_truncate_pools_sorts_and_drops_the_top_per_critic():
    # pooled and sorted: sample 0: [0, 1, 2, 3, 5, 6.5]; sample 1: [-3, -1, 0, 2, 4, 7]; drop 1 per critic = top 2
    expected = th.tensor([[0.0, 1.0, 2.0, 3.0], [-3.0, -1.0, 0.0, 2.0]])
    assert th.equal(reduce_twin_quantiles(Z, "truncate", n_drop_per_net=1), expected)
    assert th.equal(reduce_twin_quantiles(Z, "truncate", n_drop_per_net=0), Z.reshape(2, -1).sort(dim=1).values)


def test_twin_reductions_with_one_critic_keep_its_quantiles():
    z = Z[:, :1]
    assert th.equal(reduce_twin_quantiles(z, "lower_mean"), z[:, 0])
    assert th.equal(reduce_twin_quantiles(z, "quantile_min"), z[:, 0].sort(dim=1).values)


def test_twin_reduction_rejects_bad_options():
    with pytest.raises(ValueError, match="twin_reduction"):
        reduce_twin_quantiles(Z, "mean")
    with pytest.raises(ValueError, match="top_quantiles_to_drop_per_net"):
        reduce_twin_quantiles(Z, "truncate", n_drop_per_net=3)


def test_the_compiled_kernel_is_built():
    """The locked install builds it (so the tests above exercise it): set SB3_D4TD3_PURE_PYTHON where none can be."""
    if native.pure_python():
        pytest.skip(f"{native.PURE_PYTHON_VAR} is set")
    assert quantile_huber._native_kernel() is not None


@pytest.mark.parametrize("native_kernel", [False, True], ids=["torch", "native"])
def test_quantile_huber_loss_matches_sb3_contribs_tqc_loss(native_kernel, monkeypatch):
    """A peer's result: sb3-contrib's TQC loss is mean_{b,k,j} sum_i rho, ours mean_b sum_k mean_ij rho, so
    TQC's = ours * N / K, in value and in gradient, on TQC's own pooled and truncated target."""
    from sb3_contrib.common.utils import quantile_huber_loss as tqc_loss

    if native_kernel and quantile_huber._native_kernel() is None:
        pytest.skip("the compiled kernel is not built (test_install checks that the locked install has it)")
    monkeypatch.setattr(quantile_huber, "_NATIVE", [quantile_huber._native_kernel() if native_kernel else None])
    batch, n_critics, n_quantiles = 16, 2, 25
    current = th.randn(batch, n_critics, n_quantiles, generator=th.Generator().manual_seed(0)) * 3
    target = reduce_twin_quantiles(current.detach() + 0.5, "truncate", n_drop_per_net=2)  # (batch, 46), sorted
    ours_input, peer_input = current.clone().requires_grad_(True), current.clone().requires_grad_(True)
    ours = quantile_huber_loss(ours_input, target).mean() * n_quantiles / n_critics
    peer = tqc_loss(peer_input, target.unsqueeze(1), sum_over_quantiles=True)
    ours.backward(), peer.backward()
    th.testing.assert_close(ours, peer, rtol=1e-5, atol=0)
    th.testing.assert_close(ours_input.grad, peer_input.grad, rtol=1e-5, atol=1e-8)
