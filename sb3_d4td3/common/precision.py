"""Compute precision of the networks' forward and backward passes: ``"fp32"`` or ``"bf16"`` (mixed precision).

With ``"bf16"`` the matmuls run in bfloat16 (AMX or AVX512-BF16 on recent x86 CPUs, tensor cores on GPUs) through
:func:`torch.autocast`; everything that accumulates stays in float32: master weights, optimizer state, target
networks, n-step targets, losses, importance weights and priorities. Outputs are cast back to float32 before any
of those see them.
"""

from __future__ import annotations

import contextlib
import copy
from typing import Any

import torch as th

PRECISIONS = ("fp32", "bf16")


def check_precision(precision: Any) -> str:
    """:return: ``precision`` if it is one of :data:`PRECISIONS`; else a ValueError naming the argument."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    return precision


def autocast(precision: str, device: th.device | str) -> contextlib.AbstractContextManager:
    """The context in which a forward pass runs at ``precision`` on ``device`` (a no-op for ``"fp32"``).

    :param precision: one of :data:`PRECISIONS`
    :param device: device of the network
    :return: a context manager
    """
    if precision == "fp32":
        return contextlib.nullcontext()
    return th.autocast(th.device(device).type, dtype=th.bfloat16)


class Bfloat16Copy:
    """A copy of a network whose weights are held in bfloat16, for no-grad forward passes under :func:`autocast`.

    Autocast casts every float32 weight on every call; a target network changes only at its soft update, so a
    copy refreshed then (:meth:`refresh`, one cast per update) saves the casts of every other pass. Layers named in
    ``keep_float32`` (the output layers, which run in float32) and all buffers keep their dtype.

    :param source: the float32 network (not modified)
    :param keep_float32: name prefixes of the parameters that stay float32 (e.g. ``"mu.4."``)
    """

    def __init__(self, source: th.nn.Module, keep_float32: tuple[str, ...] = ()) -> None:
        self.source = source
        self.module = copy.deepcopy(source).requires_grad_(False)
        for name, param in self.module.named_parameters():
            if param.is_floating_point() and not name.startswith(keep_float32):
                param.data = param.data.to(th.bfloat16)
        sources: list[th.Tensor] = [*source.parameters(), *source.buffers()]
        self._pairs = list(zip(sources, [*self.module.parameters(), *self.module.buffers()], strict=True))

    @th.no_grad()
    def refresh(self) -> None:
        """Copy (and round) the source's current parameters and buffers into the copy."""
        for src, dst in self._pairs:
            dst.copy_(src)
