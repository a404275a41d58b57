"""The machine a study runs on, as experiment.json and the benchmarks record it: its cores, CPU
and memory, how fast it runs at the moment, and which numerical kernels it computes with."""
from __future__ import annotations

import os
import platform
import time
from pathlib import Path
from typing import Any

from tissue_contract.runtime import blas


def cpu_probe() -> float:
    """Milliseconds a fixed pure-Python loop takes here now: how fast this (shared, virtual)
    machine runs at the moment, so two runs' times can be compared (recorded in
    experiment.json at the start and the end of the study)."""
    started = time.perf_counter()
    total = 0
    for i in range(1_000_000):
        total += i & 7
    return round((time.perf_counter() - started) * 1e3, 1)


def machine() -> str:
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem = ""
    try:
        kb = int(Path("/proc/meminfo").read_text().split()[1])
        mem = f", {kb / 2**20:.0f} GiB"
    except (OSError, ValueError, IndexError):
        pass
    return f"{os.cpu_count()} cores, {model}{mem}, {platform.system()} {platform.release()}"


def kernel_record() -> dict[str, Any]:
    """The kernels this process (and so the graphs it starts) computes with (``runtime.blas``)."""
    return blas.state().as_dict()
