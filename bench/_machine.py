"""The machine line every benchmark table starts with (run the scripts from the repository root
or from bench/: the scripts put this folder first on sys.path)."""

from __future__ import annotations

import os
import platform
from datetime import UTC, datetime

import numpy as np


def machine() -> str:
    """'N cores (nproc), CPU model (lscpu "Model name"), python, numpy, UTC date' for the tables."""
    model = "unknown CPU"
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return (
        f"{len(os.sched_getaffinity(0))} cores (nproc; shared with other jobs), {model}, "
        f"python {platform.python_version()}, numpy {np.__version__}, "
        f"{datetime.now(UTC):%Y-%m-%d %H:%M} UTC"
    )


def peaks(matmul_n: int = 3000, copy_mib: int = 512) -> tuple[float, float]:
    """The machine's measured limits: (float64 matmul flop/s, memory bandwidth bytes/s).

    Flops: the best of three ``n x n`` float64 matrix products (2 n^3 flops each; numpy's BLAS,
    all its threads). Bandwidth: the best of three copies of a ``copy_mib`` MiB array (each byte
    read once and written once: 2 x size bytes moved)."""
    import time

    a = np.random.default_rng(0).random((matmul_n, matmul_n))
    best = np.inf
    for _ in range(3):
        t = time.perf_counter()
        a @ a
        best = min(best, time.perf_counter() - t)
    flops = 2.0 * matmul_n**3 / best
    src = np.ones(copy_mib * 2**20 // 8)
    dst = np.empty_like(src)
    best = np.inf
    for _ in range(3):
        t = time.perf_counter()
        np.copyto(dst, src)
        best = min(best, time.perf_counter() - t)
    return flops, 2.0 * src.nbytes / best


def load() -> str:
    """'load average 1/5/15 min' for the table headers."""
    one, five, fifteen = os.getloadavg()
    return f"load average {one:.2f} / {five:.2f} / {fifteen:.2f}"
