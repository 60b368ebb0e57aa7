"""Where sessions live: the folder every command and the pipeline read sessions from."""

from __future__ import annotations

import os
from pathlib import Path

DEFAULT_SESSIONS_DIR = "sessions"


def sessions_dir(args) -> Path:
    """The folder of sessions: ``args.sessions_dir`` (--sessions-dir), else $RIG_SESSIONS_DIR,
    else ./sessions."""
    return Path(
        getattr(args, "sessions_dir", None)
        or os.environ.get("RIG_SESSIONS_DIR")
        or DEFAULT_SESSIONS_DIR
    )


__all__ = ["DEFAULT_SESSIONS_DIR", "sessions_dir"]
