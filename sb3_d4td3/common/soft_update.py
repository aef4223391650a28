"""Soft updates of target networks that also refresh the targets' copies, in one pass over the memory.

``theta' <- tau theta + (1 - tau) theta'`` with SB3's :func:`~stable_baselines3.common.utils.polyak_update`'s roundings
(bit for bit), and, for a target with a copy (a bfloat16 :class:`~sb3_d4td3.common.precision.Bfloat16Copy` that the
forward passes use), the copy set to the new value in the same pass. SB3's two in-place operations and a refresh
read and write each target three times; the compiled kernels (``csrc/soft_update.c``) once. Elsewhere, or without
them (:mod:`sb3_d4td3.common.native`), :func:`torch_soft_update` does the same in PyTorch.
"""

from __future__ import annotations

import ctypes
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

import torch as th

from sb3_d4td3.common.native import load_library

ABI = 1  #: the version of the kernels' argument lists: csrc/soft_update.c's soft_update_abi()
_NATIVE: list = []  # [{copy dtype, or None for no copy: kernel} or None], loaded on first use


def _native_kernels() -> dict[th.dtype | None, Callable[..., None]] | None:
    """The compiled kernels by the copy's dtype (None: the target has no copy), or None
    (:mod:`sb3_d4td3.common.native`)."""
    if not _NATIVE:
        lib = load_library(Path(__file__).parent, "_soft_update", ABI)
        kernels = None
        if lib is not None:
            kernels = {None: lib.soft_update, th.bfloat16: lib.soft_update_bf16, th.float32: lib.soft_update_f32}
            for copy_dtype, kernel in kernels.items():
                pointers = [ctypes.c_void_p] * (2 if copy_dtype is None else 3)
                kernel.argtypes = [*pointers, ctypes.c_long, ctypes.c_float, ctypes.c_float]
                kernel.restype = None
        _NATIVE.append(kernels)
    return _NATIVE[0]


def soft_update(
    params: Iterable[th.Tensor],
    target_params: Iterable[th.Tensor],
    tau: float,
    copies: Sequence[th.Tensor | None] | None = None,
) -> None:
    """``target = tau * param + (1 - tau) * target`` for each pair, as SB3's ``polyak_update``; each target's copy
    (``copies``, in the targets' order; None: no copy) then holds the new value in its own dtype.

    :param params: the online network's parameters
    :param target_params: the target network's, in the same order
    :param tau: the soft update coefficient, in [0, 1]
    :param copies: a copy per target parameter (bfloat16 or float32, same shape), or None for none at all
    """
    params, target_params = list(params), list(target_params)
    if len(params) != len(target_params):
        raise ValueError(f"params and target_params differ in length: {len(params)} != {len(target_params)}")
    copies = [None] * len(params) if copies is None else list(copies)
    kernels = _native_kernels()
    with th.no_grad():
        for param, target, copy in zip(params, target_params, copies, strict=True):
            kernel = None if kernels is None else kernels.get(None if copy is None else copy.dtype)
            tensors = [param, target] + ([] if copy is None else [copy])
            native = all(t.device.type == "cpu" and t.is_contiguous() and t.shape == target.shape for t in tensors)
            if kernel is not None and native and param.dtype == target.dtype == th.float32:
                kernel(*[t.data_ptr() for t in tensors], target.numel(), tau, 1 - tau)
            else:
                torch_soft_update(param, target, tau, copy)


def torch_soft_update(param: th.Tensor, target: th.Tensor, tau: float, copy: th.Tensor | None = None) -> None:
    """The kernels' update in PyTorch: SB3's two operations, then the copy.

    :param param: the online parameter
    :param target: the target parameter, updated in place
    :param tau: the soft update coefficient
    :param copy: the target's copy, set to its new value (None: none)
    """
    target.mul_(1 - tau)  # theta' = (1 - tau) theta'
    th.add(target, param, alpha=tau, out=target)  # theta' = theta' + tau theta (a fused multiply-add)
    if copy is not None:
        copy.copy_(target)
