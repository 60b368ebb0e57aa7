"""What `rig` checks before any command's work, in one place (rig.cli calls `preflight`).

- The session name, for every command that takes ``--session``: a plain folder name inside the
  sessions folder (capture.session.session_path), and ``--sessions-dir`` a folder;
- the folders a writing command writes: the session (or the sessions folder) writable, not a
  file, on a file system that is not read-only (rig.pipeline.paths);
- ``--out``: its parent chain holds no file and is writable (a folder for ``session export``
  and ``sim video``);
- options that would be ignored are refused (``--camera`` on the simulated bench);
- sizes bounded by a memory estimate (``brdf plot --size``);
- committed inputs a command reads but does not check itself (``report``: calibration/ and
  processed/index.json against their journal sha256);
- a lock on the session for the whole of a command that writes it in several steps (``run``,
  ``reconstruct``, ``report``, ``validate``; capture, process and calibrate lock in open_session).
"""

from __future__ import annotations

import argparse
import contextlib
from collections.abc import Iterator
from pathlib import Path

from capture.session import hold_session, open_session
from rig.errors import ConfigError
from rig.pipeline.paths import (
    bounded_pixels,
    output_file,
    session_folder,
    sessions_root,
    writable_folder,
)
from rig.pipeline.sessions import sessions_dir

#: commands that write into their session
WRITES = {"capture", "process", "calibrate", "reconstruct", "report", "run", "validate",
          "session import", "session repair"}  # fmt: skip
#: commands that write their session in several steps: held locked for the whole command
HOLDS = {"reconstruct", "report", "run", "validate"}
#: commands whose --out is a file / a folder
OUT_FILE = {"reconstruct", "render", "brdf export", "brdf plot", "report"}
OUT_DIR = {"session export", "sim video"}
#: working bytes per pixel of `rig brdf plot` (measured: peak RSS 394 MB at 500 px, 592 MB at
#: 1000 px: about 270-330 B a pixel)
PLOT_BYTES_PER_PIXEL = 330
_SUBCOMMAND_DESTS = ("session_command", "plan_command", "brdf_command", "action")


def command_path(args: argparse.Namespace) -> str:
    """``"session import"``, ``"brdf plot"``, ``"reconstruct"``, ..."""
    parts = [str(getattr(args, "command", "") or "")]
    parts += [str(getattr(args, d)) for d in _SUBCOMMAND_DESTS if getattr(args, d, None)]
    return " ".join(p for p in parts if p)


@contextlib.contextmanager
def preflight(args: argparse.Namespace) -> Iterator[None]:
    """Check ``args`` of the command about to run (see the module docstring); holds the
    session's lock while the command runs when it is in HOLDS."""
    command = command_path(args)
    name = getattr(args, "session", None)
    if name is None and getattr(args, "old_session", None):
        name = args.old_session  # the deprecated positional form of rig session show/verify
    sessions = sessions_dir(args) if hasattr(args, "sessions_dir") else None
    if sessions is not None:
        sessions_root(sessions, write=False)
    if name is not None and sessions is not None:
        session_folder(sessions, name, write=False)
        if command in WRITES:
            if (sessions / name).is_dir():
                session_folder(sessions, name, write=True)
            else:
                writable_folder(sessions, "--sessions-dir")
    _options(command, args)
    out = getattr(args, "out", None)
    if out and command in OUT_FILE:
        output_file(out)
    elif out and command in OUT_DIR:
        writable_folder(out, "--out")
    if command == "report" and name is not None:
        _report_inputs(sessions, name)
    if (
        command in HOLDS
        and name is not None
        and (command == "run" or (sessions / name / "session.json").is_file())
    ):
        with hold_session(sessions, name, f"rig {command}"):
            yield
        return
    yield


def _options(command: str, args: argparse.Namespace) -> None:
    if command == "capture" and getattr(args, "camera", None):
        if args.sim or args.config is None:
            how = "--sim" if args.sim else "no --config"
            raise ConfigError(
                f"--camera {args.camera} selects a real camera, but this is the "
                f"simulated bench ({how}); give --config rig.toml (the real bench: its turntable "
                "and light stage ports) with --camera, or drop --camera to capture the simulation"
            )
    if command == "brdf plot":
        size = int(args.size)
        bounded_pixels(size, size, PLOT_BYTES_PER_PIXEL, f"brdf plot --size {size}:")


def _report_inputs(sessions: Path, name: str) -> None:
    """The committed calibration and processed index a report reads, against the journal."""
    if not (sessions / name / "session.json").is_file():
        return
    with open_session(sessions, name, readonly=True) as session:
        rels = [rel for rel in session.files if rel.startswith("calibration/")]
        if "processed/index.json" in session.files:
            rels.append("processed/index.json")
        session.check_inputs(sorted(rels))


__all__ = ["HOLDS", "OUT_DIR", "OUT_FILE", "WRITES", "command_path", "preflight"]
