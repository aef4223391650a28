"""Compute precision of the networks' forward and backward passes: ``"fp32"`` or ``"bf16"`` (mixed precision), or
``"auto"`` for a model: bf16 where the device multiplies bfloat16 natively, else fp32.

With ``"bf16"`` the matmuls run in bfloat16 (AMX or AVX512-BF16 on recent x86 CPUs, tensor cores on GPUs) through
:func:`torch.autocast`; everything that accumulates stays in float32: master weights, optimizer state, target
networks, n-step targets, losses, importance weights and priorities. Outputs are cast back to float32 before any
of those see them. Two kinds of bfloat16 weight copies save autocast's casts: :class:`Bfloat16Copy` for networks
that only run forward (targets), :class:`Bfloat16Shadows` for networks in training.
"""

from __future__ import annotations

import contextlib
import copy
import os
from collections.abc import Iterable, Iterator, Sequence
from typing import Any

import torch as th
from torch import nn

from sb3_d4td3.common.bf16_adam import adam_step, supports

#: what a network computes in
PRECISIONS = ("fp32", "bf16")
#: what a model accepts: ``"auto"`` is ``"bf16"`` on a device with native bfloat16 matmuls, else ``"fp32"``
MODEL_PRECISIONS = (*PRECISIONS, "auto")


def check_precision(precision: Any, allowed: tuple[str, ...] = PRECISIONS) -> str:
    """:return: ``precision`` if it is one of ``allowed``; else a ValueError naming the argument."""
    if precision not in allowed:
        raise ValueError(f"precision must be one of {allowed}, got {precision!r}")
    return precision


def resolve_precision(precision: str, device: th.device | str) -> str:
    """The precision a model's networks compute in: ``"auto"`` is ``"bf16"`` where :func:`native_bf16`, else
    ``"fp32"`` (emulated bfloat16 matmuls run 10-20x slower than float32); the others are themselves.

    :param precision: one of :data:`MODEL_PRECISIONS`
    :param device: the device of the networks
    """
    if precision == "auto":
        device = th.device(device)
        native = native_bf16(device) and (device.type != "cpu" or cpu_bf16_path() in AUTO_BF16_PATHS)
        return "bf16" if native else "fp32"
    return precision


#: the paths of a CPU's bfloat16 matmuls (oneDNN's kernels): AMX tiles, AVX512-BF16 dot products, or emulation
CPU_BF16_PATHS = ("amx", "avx512_bf16", "emulated")
#: the CPU paths on which ``"auto"`` chooses bf16: native, and at parity with fp32 in learning
#: (``benchmarks/results/bf16_parity.md``)
AUTO_BF16_PATHS = ("amx", "avx512_bf16")
#: oneDNN's instruction sets in order, as ``ONEDNN_MAX_CPU_ISA`` names them (aliases share a rank)
ONEDNN_ISAS = {
    "SSE41": 0,
    "AVX": 1,
    "AVX2": 2,
    "AVX2_VNNI": 3,
    "AVX2_VNNI_2": 4,
    "AVX512_CORE": 5,
    "AVX512_CORE_VNNI": 6,
    "AVX512_CORE_BF16": 7,
    "AVX512_CORE_FP16": 8,
    "AVX10_1_512": 8,
    "AVX512_CORE_AMX": 9,
    "AVX10_1_512_AMX": 9,
    "AVX512_CORE_AMX_FP16": 10,
    "AVX10_1_512_AMX_FP16": 10,
    "AVX10_2_512": 11,
    "AVX10_2_512_AMX_2": 12,
}


def cpu_bf16_path() -> str:
    """The path of this process's bfloat16 matmuls on the CPU, one of :data:`CPU_BF16_PATHS`: what the CPU has
    (``torch.cpu.get_capabilities()``) capped by ``ONEDNN_MAX_CPU_ISA`` (or ``DNNL_MAX_CPU_ISA``), which oneDNN reads
    once, at its first use. ``torch.cpu.get_capabilities()`` ignores the cap, and so does torch's own query
    (``torch.ops.mkldnn._is_mkldnn_bf16_supported()``) under a cap of ``AVX512_CORE``, where the matmuls are
    emulated (slower than float32); this torch without ``get_capabilities``: that query alone.
    """
    get_capabilities = getattr(th.cpu, "get_capabilities", None)
    if get_capabilities is None:
        return "avx512_bf16" if th.ops.mkldnn._is_mkldnn_bf16_supported() else "emulated"
    capabilities = get_capabilities()
    cap = (os.environ.get("ONEDNN_MAX_CPU_ISA") or os.environ.get("DNNL_MAX_CPU_ISA") or "").strip().upper()
    rank = ONEDNN_ISAS.get(cap, len(ONEDNN_ISAS))  # none, "ALL", "DEFAULT" (or a name oneDNN ignores): no cap
    if capabilities.get("amx_bf16") and rank >= ONEDNN_ISAS["AVX512_CORE_AMX"]:
        return "amx"
    if capabilities.get("avx512_bf16") and rank >= ONEDNN_ISAS["AVX512_CORE_BF16"]:
        return "avx512_bf16"
    return "emulated"


def native_bf16(device: th.device | str) -> bool:
    """Whether ``device`` multiplies bfloat16 natively: a CUDA device that supports it, or a CPU whose
    :func:`cpu_bf16_path` is AMX or AVX512-BF16 (True on other devices). Elsewhere bfloat16 matmuls are emulated,
    and ``"bf16"`` can run slower than ``"fp32"``.

    :param device: the device of the networks
    """
    device = th.device(device)
    if device.type == "cuda":
        return th.cuda.is_bf16_supported()
    return device.type != "cpu" or cpu_bf16_path() != "emulated"


def autocast(precision: str, device: th.device | str) -> contextlib.AbstractContextManager:
    """The context in which a forward pass runs at ``precision`` on ``device`` (a no-op for ``"fp32"``).

    :param precision: one of :data:`PRECISIONS`
    :param device: device of the network
    :return: a context manager
    """
    if precision == "fp32":
        return contextlib.nullcontext()
    return th.autocast(th.device(device).type, dtype=th.bfloat16)


@contextlib.contextmanager
def float32_matmuls(precision: str, device: th.device | str) -> Iterator[None]:
    """The context of the float32 matmuls (the output layers, forward and backward) of a ``precision`` pass.

    At ``"bf16"`` on the CPU they multiply in bfloat16 and accumulate and return float32 (oneDNN's bf16 math mode,
    ``torch.backends.mkldnn.matmul.fp32_precision = "bf16"``, AMX where the CPU has it): an output keeps float32's
    resolution, as autocast's float32 output layer gives it, and its weights are rounded to bfloat16 in the
    product, as every other layer's are. Elsewhere (``"fp32"``, CUDA, a torch without the setting) a no-op. The
    setting is global while the context lasts (the previous value comes back after).

    :param precision: one of :data:`PRECISIONS`
    :param device: device of the network
    """
    matmul: Any = getattr(th.backends.mkldnn, "matmul", None)
    if precision == "fp32" or th.device(device).type != "cpu" or not hasattr(matmul, "fp32_precision"):
        yield
        return
    previous = matmul.fp32_precision
    matmul.fp32_precision = "bf16"
    try:
        yield
    finally:
        matmul.fp32_precision = previous


class Bfloat16Copy:
    """A copy of a network whose weights are held in bfloat16, for no-grad forward passes under :func:`autocast`.

    Autocast casts every float32 weight on every call; a target network changes only at its soft update, so a
    copy refreshed then (:meth:`refresh`, one cast per update) saves the casts of every other pass. Layers named in
    ``keep_float32`` (the output layers, which run in float32) and all buffers keep their dtype.

    :param source: the float32 network (not modified)
    :param keep_float32: name prefixes of the parameters that stay float32 (e.g. ``"mu.4."``)
    :param memo: ``copy.deepcopy``'s memo, shared by the copies of networks that share layers (a features
        extractor): they then share the copy too, so that what a soft update writes into it is current in both
    """

    def __init__(self, source: th.nn.Module, keep_float32: tuple[str, ...] = (), memo: dict | None = None) -> None:
        self.source = source
        self.module = copy.deepcopy(source, memo).requires_grad_(False)
        for name, param in self.module.named_parameters():
            if param.is_floating_point() and not name.startswith(keep_float32):
                param.data = param.data.to(th.bfloat16)
        #: the copy's parameters, in the order of ``source.parameters()`` (what a soft update writes in its pass)
        self.parameters: list[th.Tensor] = list(self.module.parameters())
        self._buffers = list(zip(source.buffers(), self.module.buffers(), strict=True))
        self._params = list(zip(source.parameters(), self.parameters, strict=True))

    @th.no_grad()
    def refresh(self, buffers_only: bool = False) -> None:
        """Copy (and round) the source's current parameters and buffers into the copy.

        :param buffers_only: only the buffers (the parameters are current: a soft update just wrote them)
        """
        for src, dst in self._buffers if buffers_only else self._params + self._buffers:
            dst.copy_(src)


#: the layers whose weights autocast runs in bfloat16, and so :class:`Bfloat16Shadows` shadows
MATMUL_LAYERS: tuple[type[nn.Module], ...] = (nn.Linear, nn.Conv1d, nn.Conv2d, nn.Conv3d)


class Bfloat16Shadows:
    """bfloat16 copies of a network's matmul weights that stand in for them in its training passes.

    Autocast casts every float32 weight to bfloat16 on every forward pass, and every bfloat16 weight gradient back
    to float32 in the backward pass. Here the passes run on bfloat16 copies instead (:meth:`swapped`), their
    gradients stay on the copies in bfloat16, and :meth:`step` runs the optimizer's Adam update of the float32
    masters from them and writes the new copies, in one pass (:mod:`sb3_d4td3.common.bf16_adam`). The numbers are
    autocast's (the same roundings of weights and gradients), without the casts. Only parameters of ``layers`` that
    the optimizer trains are shadowed; the others (names in ``keep_float32``, normalisation layers) keep float32
    gradients, and :meth:`step` takes the same Adam step of them (the whole network in one call, without torch's
    per-step overhead; parameters the optimizer does not train, such as a features extractor shared with another
    network, are left alone).

    :param module: the float32 network
    :param optimizer: its optimizer, Adam or AdamW (:func:`~sb3_d4td3.common.bf16_adam.supports`)
    :param keep_float32: name prefixes of parameters left in float32 (the output layers, e.g. ``"mu.4."``)
    :param layers: the layer types whose parameters are shadowed (:data:`MATMUL_LAYERS` and the like)
    :param shadowed_elsewhere: parameters another network's shadows hold (a features extractor shared with the actor):
        one shadow per parameter, or the network swapped in last would hide the other's
    """

    def __init__(
        self,
        module: nn.Module,
        optimizer: th.optim.Optimizer,
        keep_float32: tuple[str, ...] = (),
        layers: tuple[type[nn.Module], ...] = MATMUL_LAYERS,
        shadowed_elsewhere: Iterable[th.Tensor] = (),
    ) -> None:
        if not supports(optimizer):
            raise ValueError(f"optimizer must be Adam or AdamW without amsgrad or capturable, got {optimizer!r}")
        self.module, self.optimizer = module, optimizer
        trained = {id(param) for group in optimizer.param_groups for param in group["params"]}
        trained -= {id(param) for param in shadowed_elsewhere}
        self._slots: list[tuple[nn.Module, str, nn.Parameter, th.Tensor]] = []  # (layer, name, master, shadow)
        for layer_name, layer in module.named_modules():
            if not isinstance(layer, layers):
                continue
            for name, param in layer.named_parameters(recurse=False):
                full_name = f"{layer_name}.{name}" if layer_name else name
                if id(param) in trained and param.dtype == th.float32 and not full_name.startswith(keep_float32):
                    self._slots.append((layer, name, param, param.detach().to(th.bfloat16).requires_grad_(True)))
        self.masters = [slot[2] for slot in self._slots]
        self.shadows = [slot[3] for slot in self._slots]
        shadowed = {id(master) for master in self.masters}
        others = [p for group in optimizer.param_groups for p in group["params"] if id(p) not in shadowed]
        #: (parameter, shadow or None) of every parameter the optimizer trains: what :meth:`step` steps
        self._params: list[tuple[th.Tensor, th.Tensor | None]] = [
            *zip(self.masters, self.shadows, strict=True),
            *((p, None) for p in others),
        ]
        #: the tensors that receive this network's gradients: the shadows and the parameters left in float32
        self.trainable = self.shadows + [p for p in module.parameters() if p.requires_grad and id(p) not in shadowed]

    @contextlib.contextmanager
    def swapped(self) -> Iterator[None]:
        """Within this context the network runs on the shadows (``module.weight`` is the bfloat16 copy)."""
        for layer, name, _, shadow in self._slots:
            # a plain tensor in the layer's parameter dict: no re-registration, and autograd sees the shadow
            layer._parameters[name] = shadow  # type: ignore[assignment]
        try:
            yield
        finally:
            for layer, name, master, _ in self._slots:
                layer._parameters[name] = master

    def zero_grad(self) -> None:
        """Clear the gradients of the shadows and of the optimizer's other parameters (``set_to_none``)."""
        for param, shadow in self._params:
            (param if shadow is None else shadow).grad = None

    def step(self) -> None:
        """The optimizer's Adam step of all its parameters: the shadowed from their shadows' gradients, the others
        (float32) from their own; its state is the optimizer's, as if it had stepped itself."""
        adam_step(self.optimizer, self._params)

    @th.no_grad()
    def refresh(self) -> None:
        """Round the masters' current values into the shadows (after the masters changed outside :meth:`step`)."""
        for master, shadow in zip(self.masters, self.shadows, strict=True):
            shadow.copy_(master)


def swapped(shadows: Bfloat16Shadows | None) -> contextlib.AbstractContextManager:
    """``shadows.swapped()``, or a no-op context for a network without shadows (``None``)."""
    return contextlib.nullcontext() if shadows is None else shadows.swapped()


def optimizer_step(
    optimizer: th.optim.Optimizer, loss: th.Tensor, shadows: Bfloat16Shadows | None, inputs: Sequence[th.Tensor] | None = None
) -> None:
    """zero_grad, backward and step of one network, through its shadows when it has them.

    :param optimizer: the network's optimizer
    :param loss: the loss to minimise
    :param shadows: the network's :class:`Bfloat16Shadows`, or None
    :param inputs: the tensors to differentiate (default: all leaves); with shadows, theirs (``shadows.trainable``)
    """
    (shadows or optimizer).zero_grad()
    loss.backward(inputs=shadows.trainable if shadows is not None and inputs is not None else inputs)
    (shadows or optimizer).step()
