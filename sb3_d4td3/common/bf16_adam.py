"""Adam steps of float32 master weights from bfloat16 gradients, for :class:`~sb3_d4td3.common.precision.Bfloat16Shadows`.

The update rule and the state are ``torch.optim.Adam``'s (``step``, ``exp_avg``, ``exp_avg_sq`` of every parameter, in
the optimizer's own ``state``), so that the optimizer saves, loads and goes on as ever, and a model saved in one
precision trains on in the other. Only the gradient comes from elsewhere: the bfloat16 shadow that the forward pass
used, whose value then becomes the new weight rounded to bfloat16 (parameters without a shadow, the float32 output
layers, step from their own gradient: one call steps the whole network, without torch's per-step overhead). On the
CPU the compiled kernels ``csrc/adam_bf16.c`` do all of it in one pass over the memory; elsewhere, or without them
(:mod:`sb3_d4td3.common.native`), :func:`torch_adam_step` does the same in PyTorch.
"""

from __future__ import annotations

import ctypes
from collections.abc import Sequence
from pathlib import Path

import torch as th

from sb3_d4td3.common.native import load_library

ABI = 1  #: the version of the kernels' argument lists: csrc/adam_bf16.c's adam_bf16_abi()
_NATIVE: list = []  # [the compiled kernel's function or None], loaded on first use


def _native_kernels() -> tuple | None:
    """(``adam_bf16_step``, ``adam_f32_step``) of the compiled library, or None (:mod:`sb3_d4td3.common.native`)."""
    if not _NATIVE:
        lib = load_library(Path(__file__).parent, "_adam_bf16", ABI)
        kernels = None if lib is None else (lib.adam_bf16_step, lib.adam_f32_step)
        if kernels is not None:
            ptr, flt, int_ = ctypes.c_void_p, ctypes.c_float, ctypes.c_int
            hyper: list[type] = [*[flt] * 5, int_, int_, flt, flt]
            kernels[0].argtypes = [*[ptr] * 5, ctypes.c_long, *hyper]
            kernels[1].argtypes = [*[ptr] * 4, ctypes.c_long, *hyper]
            for kernel in kernels:
                kernel.restype = None
        _NATIVE.append(kernels)
    return _NATIVE[0]


def supports(optimizer: th.optim.Optimizer) -> bool:
    """Whether :func:`adam_step` can take this optimizer's step: Adam or AdamW (a subclass of Adam), without
    ``amsgrad``, ``differentiable`` or ``capturable`` in any parameter group."""
    if not isinstance(optimizer, th.optim.Adam):
        return False
    return not any(group.get(key) for group in optimizer.param_groups for key in ("amsgrad", "differentiable", "capturable"))


def _state(optimizer: th.optim.Optimizer, group: dict, master: th.Tensor) -> dict:
    """The optimizer's state of ``master``, created as ``torch.optim.Adam`` creates it on its first step."""
    state = optimizer.state[master]
    if not state:
        dtype = th.float64 if th.get_default_dtype() == th.float64 else th.float32
        device = master.device if group.get("fused") else None
        state["step"] = th.zeros((), dtype=dtype, device=device)
        state["exp_avg"] = th.zeros_like(master, memory_format=th.preserve_format)
        state["exp_avg_sq"] = th.zeros_like(master, memory_format=th.preserve_format)
    return state


def adam_step(optimizer: th.optim.Optimizer, params: Sequence[tuple[th.Tensor, th.Tensor | None]]) -> None:
    """One Adam step of each parameter that has a gradient: on its bfloat16 shadow, which then gets the new weights
    rounded (``shadow = bfloat16(param)``), or, for a parameter without shadow (None), its own float32 ``.grad``.

    :param optimizer: the Adam or AdamW optimizer that owns the parameters (:func:`supports`)
    :param params: (float32 parameter, its bfloat16 shadow or None) pairs
    """
    groups = {id(param): group for group in optimizer.param_groups for param in group["params"]}
    kernels = _native_kernels()
    for param, shadow in params:
        grad = param.grad if shadow is None else shadow.grad
        if grad is None:
            continue
        group = groups[id(param)]
        state = _state(optimizer, group, param)
        state["step"] += 1
        step = float(state["step"])
        beta1, beta2 = (float(beta) for beta in group["betas"])
        lr, weight_decay, eps = float(group["lr"]), float(group["weight_decay"]), float(group["eps"])
        decoupled = bool(group.get("decoupled_weight_decay", isinstance(optimizer, th.optim.AdamW)))
        maximize = bool(group["maximize"])
        step_size = lr / (1 - beta1**step)
        bias_correction2_sqrt = (1 - beta2**step) ** 0.5  # as torch (not math.sqrt: pow may differ by an ulp)
        hyper = (lr, beta1, beta2, eps, weight_decay, decoupled, maximize, step_size, bias_correction2_sqrt)
        tensors = [param, grad, state["exp_avg"], state["exp_avg_sq"]] + ([] if shadow is None else [shadow])
        grad_dtype = th.float32 if shadow is None else th.bfloat16
        on_cpu = param.device.type == "cpu" and param.dtype == th.float32 and grad.dtype == grad_dtype
        if kernels is not None and on_cpu and all(t.is_contiguous() for t in tensors):
            bf16_kernel, f32_kernel = kernels
            kernel = f32_kernel if shadow is None else bf16_kernel
            kernel(*(t.data_ptr() for t in tensors), param.numel(), *hyper)
        else:
            with th.no_grad():
                torch_adam_step(param, grad, state["exp_avg"], state["exp_avg_sq"], shadow, *hyper)


def torch_adam_step(
    param: th.Tensor,
    grad: th.Tensor,
    exp_avg: th.Tensor,
    exp_avg_sq: th.Tensor,
    shadow: th.Tensor | None,
    lr: float,
    beta1: float,
    beta2: float,
    eps: float,
    weight_decay: float,
    decoupled: bool,
    maximize: bool,
    step_size: float,
    bias_correction2_sqrt: float,
) -> None:
    """The kernel's update in PyTorch (``torch.optim.Adam``'s single-tensor code, operation by operation).

    :param param: float32 weights, updated in place
    :param grad: their gradient (any float dtype)
    :param exp_avg: first moment m, updated in place
    :param exp_avg_sq: second moment v, updated in place
    :param shadow: the weights' copy, set to the new weights (None: none)
    :param step_size: lr / (1 - beta1^t)
    :param bias_correction2_sqrt: sqrt(1 - beta2^t)
    """
    g = -grad.float() if maximize else grad.float()
    if weight_decay != 0:
        if decoupled:
            param.mul_(1 - lr * weight_decay)  # AdamW: p = p (1 - lr lambda)
        else:
            g = g.add(param, alpha=weight_decay)  # Adam's L2 term: g = g + lambda p
    exp_avg.lerp_(g, 1 - beta1)  # m = beta1 m + (1 - beta1) g
    exp_avg_sq.mul_(beta2).addcmul_(g, g, value=1 - beta2)  # v = beta2 v + (1 - beta2) g^2
    denom = exp_avg_sq.sqrt().div_(bias_correction2_sqrt).add_(eps)  # sqrt(v_hat) + eps, v_hat = v / (1 - beta2^t)
    param.addcdiv_(exp_avg, denom, value=-step_size)  # p = p - lr m_hat / (sqrt(v_hat) + eps)
    if shadow is not None:
        shadow.copy_(param)
