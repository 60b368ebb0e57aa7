"""`rig run`: the main job, from nothing to a measured material in one command.

capture -> process -> calibrate -> reconstruct -> report, on one session. A step whose inputs
(the files it reads, by content hash, and its options) are those of its last successful run, and
whose outputs are still the files it wrote then, is skipped as up to date; `--redo STEP` runs it
anyway. A capture resumes after its last committed frame, so after a failure or Ctrl-C the same
command carries on where it stopped.
"""

from __future__ import annotations

import argparse

from rig.pipeline.run import STEP_NAMES
from rig.progress import add_progress_option


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "run",
        help="the whole job on one session: capture, process, calibrate, reconstruct, report",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--session", required=True, help="session name (a folder in --sessions-dir)")
    p.add_argument(
        "--sim", action="store_true", help="use the simulated bench (the default without --config)"
    )
    p.add_argument("--config", help="bench rig.toml (default: the simulated default bench)")
    p.add_argument("--plan", help="plan TOML (default: the embedded default plan)")
    p.add_argument(
        "--sessions-dir",
        help="folder holding the sessions (default: $RIG_SESSIONS_DIR or ./sessions)",
    )
    add_progress_option(p)
    p.add_argument(
        "--redo",
        action="append",
        choices=[*STEP_NAMES, "all"],
        default=[],
        metavar="STEP",
        help="run STEP even if it is up to date (repeatable; all: every step; "
        f"one of {', '.join(STEP_NAMES)})",
    )
    p.set_defaults(func=cmd_run)


def cmd_run(args: argparse.Namespace) -> int:
    from rig.pipeline.run import run

    return run(args)


__all__ = ["register"]
