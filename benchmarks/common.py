"""Shared helpers for the benchmark scripts: machine description, timing and result files."""

from __future__ import annotations

import json
import os
import platform
import subprocess
import time
from collections.abc import Callable
from importlib import metadata
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"

_PACKAGES = ("torch", "numpy", "stable_baselines3", "sb3_contrib", "gymnasium", "mujoco", "rl_zoo3", "sb3-d4td3")


def machine_info() -> dict:
    """Describe the machine and the package versions a result was measured with."""
    cpu = platform.processor()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        gpu = subprocess.run(
            ["nvidia-smi", "--query-gpu=name", "--format=csv,noheader"], capture_output=True, text=True, timeout=10
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        gpu = ""
    versions = {}
    for name in _PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "gpu": gpu or None,
        "python": platform.python_version(),
        "platform": platform.platform(),
        "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        "versions": versions,
    }


def time_per_call(
    fn: Callable[[], object], repeats: int, warmup: int = 3, clock: Callable[[], float] = time.perf_counter
) -> float:
    """Median-of-five time per call of ``fn``, in seconds, after ``warmup`` calls.

    :param clock: ``time.perf_counter`` (wall time) or ``time.process_time`` (CPU time of all threads: robust to load)
    """
    for _ in range(warmup):
        fn()
    runs = []
    for _ in range(5):
        start = clock()
        for _ in range(repeats):
            fn()
        runs.append((clock() - start) / repeats)
    return sorted(runs)[len(runs) // 2]


def write_results(name: str, data: dict, table: str, label: str = "Machine") -> None:
    """Write ``results/<name>.json`` (data plus machine) and ``results/<name>.md`` (table plus machine).

    :param label: what the footer's machine is: ``"Machine"`` for a measurement made now, ``"Report written on"``
        for a report of runs made earlier (which states their own machine; the JSON's ``machine`` is the writer's)
    """
    RESULTS.mkdir(parents=True, exist_ok=True)
    info = machine_info()
    (RESULTS / f"{name}.json").write_text(json.dumps({"machine": info, **data}, indent=2) + "\n")
    versions = ", ".join(f"{k} {v}" for k, v in info["versions"].items() if v)
    footer = f"\n\n{label}: {info['cpu']}, {info['cores']} cores" + (f", GPU {info['gpu']}" if info["gpu"] else "")
    footer += f"; Python {info['python']}; {versions}; {info['date']}.\n"
    (RESULTS / f"{name}.md").write_text(table.rstrip() + footer)
    print(table)
