"""`rig capture`, `rig process` and `rig session ls|show|verify`.

Which bench ``rig capture`` uses:

- ``--sim``, or no ``--config``: the simulated bench (sim.bench.make_sim_bench: simulated
  turntable and light stage behind the real drivers, the simulated camera writing DNG files, a
  simulated operator). ``--config rig.toml --sim`` simulates the bench that file describes.
- ``--config rig.toml`` without ``--sim``: the real devices of that file (rig.bench.open_devices),
  the camera named by ``--camera`` (or the file's ``[camera] driver``): ``gphoto2``,
  ``video:INDEX|PATH`` or ``hotfolder:DIR`` (rig.devices.cameras), and the person at the bench as the
  operator (asked on the terminal).

Sessions live in ``--sessions-dir`` (default: ``$RIG_SESSIONS_DIR`` or ./sessions). Rerunning the
same ``rig capture --session NAME`` resumes after the last committed frame.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from capture import (
    list_sessions,
    open_session,
)
from capture.colour import SPACES
from capture.hdr import WEIGHTINGS
from capture.process import process_session
from capture.raw import DEMOSAIC
from rig.commands import sessions_dir
from rig.errors import ConfigError
from rig.progress import add_progress_option

CAPTURE_DESCRIPTION = """\
Run a capture plan (turntable angles x light patterns x exposure brackets) into a session.
Rerunning the same command resumes after the last committed frame; every committed frame is
checked against its journal record first, and a missing or damaged one is captured again.

The bench: --sim, or no --config, is the simulated bench (simulated turntable and light stage
behind the real drivers, a simulated camera writing DNG files); --config rig.toml --sim simulates
the bench that file describes; --config rig.toml alone drives the real devices it names, with the
camera of --camera (gphoto2, video:INDEX|PATH or hotfolder:DIR) or the file's [camera] driver.
"""


def _add_sessions_dir(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--sessions-dir",
        metavar="DIR",
        help="folder holding the sessions (default: $RIG_SESSIONS_DIR or ./sessions)",
    )


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "capture",
        help="run a capture plan into a session (resumes an interrupted one)",
        description=CAPTURE_DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--session", required=True, help="session name (a folder in --sessions-dir)")
    p.add_argument("--plan", help="plan TOML (default: the embedded capture/defaults/plan.toml)")
    p.add_argument("--config", help="bench rig.toml (default: the simulated default bench)")
    p.add_argument("--sim", action="store_true", help="use the simulated bench")
    p.add_argument("--camera", help="camera for a real bench: gphoto2, video:DEV, hotfolder:DIR")
    p.add_argument("--dry-run", action="store_true", help="check the plan and print it; no motion")
    p.add_argument("--seed", type=int, default=0, help="simulated bench seed (default 0)")
    p.add_argument("--scene", help="simulated scene TOML (default: sim/defaults/scene.toml)")
    p.add_argument(
        "--camera-timeout",
        type=float,
        default=60.0,
        metavar="S",
        help="seconds to wait for a frame before giving up (default 60)",
    )
    add_progress_option(p)
    _add_sessions_dir(p)
    p.set_defaults(func=cmd_capture)

    p = sub.add_parser(
        "process",
        help="HDR images of every exposure group of a session",
        description="Merge the raw frames of every exposure group of a session into one linear "
        "HDR EXR per group (processed/), after checking every frame against its journal record. "
        "Groups whose frames and outputs are unchanged are skipped.",
    )
    p.add_argument("--session", required=True, help="session name (a folder in --sessions-dir)")
    p.add_argument("--space", default="ACEScg", choices=SPACES, help="output colour space")
    p.add_argument("--method", choices=list(WEIGHTINGS), help="HDR weighting (default: best known)")
    p.add_argument(
        "--demosaic",
        default="bilinear",
        choices=list(DEMOSAIC),
        help="demosaic method (default bilinear)",
    )
    p.add_argument("--force", action="store_true", help="redo groups already processed")
    add_progress_option(p)
    _add_sessions_dir(p)
    p.set_defaults(func=cmd_process)

    p = sub.add_parser("session", help="list, show, verify, import or export sessions")
    ss = p.add_subparsers(dest="session_command", metavar="ACTION", required=True)
    q = ss.add_parser("ls", help="list the sessions")
    _add_sessions_dir(q)
    q.set_defaults(func=cmd_session_ls)
    for name, func, text in (
        ("show", cmd_session_show, "what a session holds"),
        ("verify", cmd_session_verify, "check every committed file against its checksum"),
    ):
        q = ss.add_parser(name, help=text)
        q.add_argument("--session", help="session name (a folder in --sessions-dir)")
        q.add_argument(
            "old_session", nargs="?", metavar="SESSION", help="deprecated: use --session SESSION"
        )
        _add_sessions_dir(q)
        q.set_defaults(func=func)
    from rig.commands.session_io import add_session_actions

    add_session_actions(ss)  # import, export (image sets)


# ------------------------------------------------------------------------------ commands
def cmd_capture(args: argparse.Namespace) -> int:
    from rig.pipeline.capture import capture_session

    return capture_session(args)


def cmd_process(args: argparse.Namespace) -> int:
    with open_session(sessions_dir(args), args.session, purpose="rig process") as session:
        imported = session.info().get("import")
        if imported is not None:  # rig session import linearised its images already
            print(
                f"session {session.name} is an imported image set: its images were linearised "
                f"when imported (processed/, response {imported['response']['name']}); "
                "nothing to process"
            )
            return 0
        report = process_session(
            session,
            space=args.space,
            method=args.method,
            demosaic=args.demosaic,
            force=args.force,
            progress=args.progress,
        )
    for note in report.notes:
        print(f"rig process: {note}", file=sys.stderr)
    print(
        f"processed {len(report.written)} groups ({len(report.skipped)} unchanged) into "
        f"{session.path / 'processed'} ({report.space}, {report.method} weights)"
    )
    return 0


def cmd_session_ls(args: argparse.Namespace) -> int:
    rows = list_sessions(sessions_dir(args))
    if not rows:
        print(f"no sessions in {sessions_dir(args)}")
        return 0
    print(f"{'session':<24} {'frames':>13}  {'state':<10} {'plan':<12} created")
    for r in rows:
        frames = "?" if r["frames"] is None else f"{r['frames']}/{r.get('planned') or '?'}"
        created = (
            time.strftime("%Y-%m-%d %H:%M", time.localtime(r["created"]))
            if r.get("created")
            else ""
        )
        print(f"{r['name']:<24} {frames:>13}  {r['state']:<10} {r.get('plan') or '':<12} {created}")
    return 0


def _session_arg(args: argparse.Namespace) -> str:
    """--session, or the old positional form (with a note that it is deprecated)."""
    if args.session and args.old_session and args.session != args.old_session:
        raise ConfigError(
            f"session {args.session!r} (--session) and {args.old_session!r} (positional) "
            "disagree; give --session only"
        )
    if args.old_session and not args.session:
        print(
            f"rig session {args.session_command}: note: the positional session is deprecated; "
            f"use `rig session {args.session_command} --session {args.old_session}`",
            file=sys.stderr,
        )
        args.session = args.old_session
    if not args.session:
        raise ConfigError(f"rig session {args.session_command}: which session? give --session NAME")
    return args.session


def cmd_session_show(args: argparse.Namespace) -> int:
    _session_arg(args)
    with open_session(sessions_dir(args), args.session, readonly=True) as session:
        info = session.info()
        frames = list(session.frame_records())
        blocks: dict[str, int] = {}
        for f in frames:
            blocks[str(f.record.get("block", "?"))] = blocks.get(str(f.record.get("block")), 0) + 1
        print(f"session {session.name} ({session.path})")
        print(f"  plan {info.get('plan_name')!r}: {len(frames)} of {info.get('planned_frames')} "
              f"frames committed, state {info.get('state')}, bench {info.get('bench') or '?'}")  # fmt: skip
        for name, n in blocks.items():
            print(f"  block {name}: {n} frames")
        if frames:
            print(f"  last committed: {frames[-1].step} ({frames[-1].file})")
        print(f"  other files: {len(session.files)}")
        if "sensor" in info:
            print(f"  sensor: {json.dumps(info['sensor'])}")
    return 0


def cmd_session_verify(args: argparse.Namespace) -> int:
    _session_arg(args)
    with open_session(sessions_dir(args), args.session, readonly=True) as session:
        report = session.verify()
    for problem in report.problems:
        print(f"  {problem}")
    if report.ok:
        print(f"session {report.session}: ok ({report.frames} frames, {report.files} other files)")
        return 0
    print(f"session {report.session}: {len(report.problems)} problems", file=sys.stderr)
    return 1
