"""Where commands write, checked before the work: one line naming the file, the problem, the fix.

Every command that writes calls these before its long work, so a read-only folder, a folder that
is a file, or a full disk is said in one line up front, never an ``OSError`` traceback after the
fit:

- `sessions_root`: the sessions folder (``--sessions-dir``) is a folder (or can be made one);
- `session_folder`: the one session-name check (capture.session.session_path) and the folder;
- `writable_folder`: a folder that will be written exists or can be made, is not a file, is
  writable, and (``need_bytes``) has room;
- `output_file`: an output file's parent chain has no file in it and is writable;
- `inside`: a path a command writes stays inside the session;
- `os_error`: an ``OSError`` as that one line (the CLI's last resort, rig.cli).
"""

from __future__ import annotations

import errno
import os
import shutil
from pathlib import Path

from capture.session import session_path
from rig.errors import ConfigError, RigError, SessionError

_REASONS = {
    errno.EROFS: "the file system is read-only",
    errno.EACCES: "permission denied",
    errno.EPERM: "permission denied",
    errno.ENOSPC: "the disk is full",
    errno.EDQUOT: "the disk quota is exhausted",
    errno.ENOTDIR: "a part of the path is a file, not a folder",
    errno.EISDIR: "it is a folder, not a file",
    errno.EEXIST: "a file is in the way",
    errno.ENOENT: "no such file or folder",
    errno.ENAMETOOLONG: "the name is too long",
}


class PathError(ConfigError):
    """A path a command needs cannot be used (one line: the file, the problem, the fix)."""


def reason(exc: OSError) -> str:
    return _REASONS.get(exc.errno or 0, exc.strerror or str(exc))


def os_error(exc: OSError, fix: str = "") -> RigError:
    """One line for an OSError: the file, what is wrong, and ``fix`` (or a generic one)."""
    problem = reason(exc)
    if not fix:
        fix = {
            errno.EROFS: "write somewhere writable (e.g. --sessions-dir DIR or --out PATH)",
            errno.EACCES: "fix the permissions or write somewhere else",
            errno.EPERM: "fix the permissions or write somewhere else",
            errno.ENOSPC: "free space and rerun",
            errno.EDQUOT: "free space and rerun",
            errno.ENOTDIR: "remove or rename that file, or choose another path",
            errno.EEXIST: "remove or rename it, or choose another path",
        }.get(exc.errno or 0, "check the path and rerun")
    if exc.filename is None:  # a write() or read() on a file already open
        return PathError(f"reading or writing a file failed: {problem}; {fix}")
    return PathError(f"{exc.filename}: {problem}; {fix}")


def _existing(path: Path) -> Path:
    p = path
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def writable_folder(path: str | Path, what: str, *, need_bytes: int = 0, fix: str = "") -> Path:
    """Check that folder ``path`` (``what`` names it: ``--sessions-dir``) can be written: it is a
    folder or can be made one, is writable and has ``need_bytes`` free. Creates nothing."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise PathError(
            f"{what} {path} is a file, not a folder; {fix or 'give a folder (it is made if missing)'}"
        )
    base = _existing(path)
    if not base.is_dir():
        raise PathError(
            f"{what} {path}: {base} is a file, not a folder; "
            f"{fix or 'remove or rename it, or choose another path'}"
        )
    try:
        ro = bool(os.statvfs(base).f_flag & os.ST_RDONLY)
    except OSError:
        ro = False
    if ro or not os.access(base, os.W_OK | os.X_OK):
        problem = "the file system is read-only" if ro else "it is not writable (permissions)"
        where = f"{what} {path}" + ("" if base == path else f": {base}")
        raise PathError(
            f"{where} cannot be written, {problem}; "
            f"{fix or 'make it writable or choose a writable folder'}"
        )
    if need_bytes > 0:
        free = shutil.disk_usage(base).free
        if free < need_bytes:
            raise PathError(
                f"{what} {path}: {free / 1e6:.1f} MB free, this needs about "
                f"{need_bytes / 1e6:.1f} MB; free space or choose another folder"
            )
    return path


def output_file(path: str | Path, what: str = "--out", *, need_bytes: int = 0) -> Path:
    """Check that file ``path`` can be written (its parent chain holds no file, it is writable,
    it is not a folder, ``need_bytes`` free). Creates nothing."""
    path = Path(path)
    if path.is_dir():
        raise PathError(f"{what} {path} is a folder; give a file name")
    writable_folder(path.parent, f"{what} {path}: the folder", need_bytes=need_bytes,
                    fix="remove or rename that file, or choose another path")  # fmt: skip
    return path


def sessions_root(path: str | Path, *, write: bool = True) -> Path:
    """The sessions folder: a folder, or nothing yet (it is made); writable when ``write``."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise PathError(
            f"--sessions-dir {path} is a file, not a folder; give the folder that holds the "
            "sessions (it is made if missing)"
        )
    if write:
        writable_folder(path, "--sessions-dir")
    return path


def session_folder(sessions: str | Path, name: str, *, write: bool = True) -> Path:
    """The one check of a session name (plain folder name inside the sessions folder) and of
    the folders a command writes in; returns the session's path."""
    sessions_root(sessions, write=False)
    path = session_path(sessions, name)
    if write:
        writable_folder(path, f"session {name} at", fix="make the sessions folder writable or "
                        "copy the session to a writable --sessions-dir")  # fmt: skip
    return path


def inside(root: str | Path, path: str | Path, what: str = "output") -> Path:
    """``path`` resolved, refused unless it is inside the session folder ``root``."""
    root_r, p = Path(root).resolve(), Path(path).resolve()
    if p != root_r and root_r not in p.parents:
        raise SessionError(f"{what} {path} would be written outside the session folder {root}")
    return p


def bounded_pixels(width: int, height: int, bytes_per_pixel: float, what: str) -> None:
    """Refuse an image whose working memory (``bytes_per_pixel`` each) exceeds what is free."""
    need = float(width) * float(height) * float(bytes_per_pixel)
    avail = available_memory()
    if need > 0.5 * avail:
        side = int((0.5 * avail / max(bytes_per_pixel, 1.0)) ** 0.5)
        raise PathError(
            f"{what} {width} x {height} px needs about {need / 2**30:.1f} GiB of memory, "
            f"{avail / 2**30:.1f} GiB is available; use at most about {side} x {side} px"
        )


def available_memory() -> float:
    """Bytes of memory available (MemAvailable), else the physical memory."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return float(line.split()[1]) * 1024.0
    except OSError:
        pass
    return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))


__all__ = [
    "PathError",
    "available_memory",
    "bounded_pixels",
    "inside",
    "os_error",
    "output_file",
    "reason",
    "session_folder",
    "sessions_root",
    "writable_folder",
]
