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
