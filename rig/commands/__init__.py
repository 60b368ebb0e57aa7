"""Subcommand modules of the `rig` CLI, in the order `rig --help` lists them.

Add a module here (one name per line) with a ``register(subparsers)`` function.
"""

from __future__ import annotations

import os
from pathlib import Path

MODULES: list[str] = [
    "devices",
    "capture",
    "plan",
    "reconstruct",
    "calibrate",
    "report",
    "run",
    "setup",
    "spatial",
]


def sessions_dir(args) -> Path:
    """The folder of sessions every command uses: --sessions-dir, else $RIG_SESSIONS_DIR, else
    ./sessions."""
    return Path(
        getattr(args, "sessions_dir", None) or os.environ.get("RIG_SESSIONS_DIR") or "sessions"
    )
