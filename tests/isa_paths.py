"""``make test-isa``: the precision tests under each oneDNN instruction-set cap, so one machine tests every CPU path
of bfloat16 matmuls it can reach, and a summary of the paths reached and not reached here.

A cap above what the CPU has is the CPU's own path (an AVX512-BF16 machine capped at ``AVX512_CORE_AMX`` runs
AVX512-BF16), so a path no cap reaches here (AMX on an AMD EPYC) is named as not tested on this machine.
"""

from __future__ import annotations

import os
import subprocess
import sys

#: the caps, highest first: AMX, AVX512-BF16, and two emulated paths (oneDNN's AVX512 kernels, where torch still
#: calls bfloat16 supported, and none of oneDNN at all)
CAPS = ("AVX512_CORE_AMX", "AVX512_CORE_BF16", "AVX512_CORE", "AVX2")
TESTS = ("tests/test_precision.py", "tests/test_bf16_shadows.py")
PROBE = (
    "import torch as th; from sb3_d4td3.common.precision import cpu_bf16_path; "
    "print(cpu_bf16_path(), th.ops.mkldnn._is_mkldnn_bf16_supported())"
)


def main() -> int:
    from sb3_d4td3.common.precision import CPU_BF16_PATHS

    reached: dict[str, list[str]] = {}
    failed = []
    for cap in CAPS:
        env = {**os.environ, "ONEDNN_MAX_CPU_ISA": cap}
        path, torch_says = subprocess.run(
            [sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, check=True
        ).stdout.split()
        print(f"== ONEDNN_MAX_CPU_ISA={cap}: path {path} (torch's bf16 query: {torch_says})", flush=True)
        reached.setdefault(path, []).append(cap)
        if subprocess.run(
            [sys.executable, "-m", "pytest", "-q", "--disable-warnings", "-p", "no:cacheprovider", *TESTS], env=env
        ).returncode:
            failed.append(cap)
    print("\npaths reached on this machine:")
    for path in CPU_BF16_PATHS:
        caps = reached.get(path)
        print(f"  {path}: " + (f"tested under {', '.join(caps)}" if caps else "NOT REACHED here (not tested)"))
    if failed:
        print(f"failed under: {', '.join(failed)}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
