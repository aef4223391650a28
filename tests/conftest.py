import os

import pytest

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MUJOCO_GL", "egl")

import torch

torch.set_num_threads(1)


@pytest.fixture(scope="session")
def onednn_bf16_path() -> str:
    """The path oneDNN takes for a bfloat16 matmul in a process with this one's environment (its cap included), as
    ``ONEDNN_VERBOSE`` names the kernel: "amx", "avx512_bf16", or "emulated" (any other kernel, or torch's own where
    oneDNN is not used). An oracle for :func:`sb3_d4td3.common.precision.cpu_bf16_path`."""
    import subprocess
    import sys

    code = "import torch as th; a = th.ones(64, 64, dtype=th.bfloat16); a @ a"
    env = {**os.environ, "ONEDNN_VERBOSE": "1"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout
    kernels = [line.split(",")[6] for line in out.splitlines() if ",primitive,exec,cpu,matmul," in line]
    if any("amx" in kernel for kernel in kernels):
        return "amx"
    return "avx512_bf16" if any("avx512_core_bf16" in kernel for kernel in kernels) else "emulated"
