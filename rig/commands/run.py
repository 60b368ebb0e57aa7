"""`rig run`: the main job, from nothing to a measured material in one command.

capture -> process -> calibrate -> reconstruct -> report, on one session. Every step is
resumable (a capture resumes after its last committed frame; later steps redo only what is
missing), so after a failure or Ctrl-C the same command carries on where it stopped.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from rig.commands import sessions_dir
from rig.errors import RigError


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
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument(
        "--redo", action="store_true", help="rerun calibrate and reconstruct even if up to date"
    )
    p.set_defaults(func=run)


def session_root(args: argparse.Namespace) -> Path:
    return sessions_dir(args) / args.session


def brdf_path(args: argparse.Namespace) -> Path:
    return session_root(args) / "reconstruct" / "brdf.npz"


def steps(args: argparse.Namespace) -> list[tuple[str, list[str]]]:
    """The (name, argv) of each step, in order."""
    common = ["--session", args.session]
    if args.sessions_dir:
        common += ["--sessions-dir", args.sessions_dir]
    quiet = ["--no-progress"] if args.no_progress else []
    capture = ["capture", *common, *quiet]
    if args.sim or not args.config:
        capture.append("--sim")
    if args.config:
        capture += ["--config", args.config]
    if args.plan:
        capture += ["--plan", args.plan]
    calibrate = ["calibrate", *common, *quiet]
    if args.config:
        calibrate += ["--config", args.config]
    return [
        ("capture", capture),
        ("process", ["process", *common, *quiet]),
        ("calibrate", calibrate),
        ("reconstruct", ["reconstruct", *common, "--out", str(brdf_path(args))]),
        ("report", ["report", *common]),
    ]


def _newest(paths) -> float:
    return max((p.stat().st_mtime for p in paths if p.is_file()), default=0.0)


def up_to_date(name: str, root: Path) -> bool:
    """Whether step ``name`` already holds results newer than its inputs (then `rig run` does not
    redo it). Capture and process are always run: they resume and skip what is done themselves."""
    calib = root / "calibration"
    if name == "calibrate":
        outputs = [calib / n for n in ("camera.json", "lights.json", "probes.json",
                                       "environment.exr", "normals.exr")]  # fmt: skip
        index = root / "processed" / "index.json"
        return (
            all(p.is_file() for p in outputs)
            and index.is_file()
            and (min(p.stat().st_mtime for p in outputs) >= index.stat().st_mtime)
        )
    if name == "reconstruct":
        brdf = root / "reconstruct" / "brdf.npz"
        inputs = [*calib.glob("*.json"), *calib.glob("*.exr"), root / "processed" / "index.json"]
        return brdf.is_file() and brdf.stat().st_mtime >= _newest(inputs)
    return False


def run(args: argparse.Namespace) -> int:
    from rig.cli import main

    plan = steps(args)
    root = session_root(args)
    t_start = time.monotonic()
    for k, (name, argv) in enumerate(plan, 1):
        if not args.redo and up_to_date(name, root):
            print(f"\n== rig run [{k}/{len(plan)}] {name}: up to date (--redo to run it again)",
                  file=sys.stderr, flush=True)  # fmt: skip
            continue
        print(f"\n== rig run [{k}/{len(plan)}] {name}: rig {' '.join(argv)}",
              file=sys.stderr, flush=True)  # fmt: skip
        t0 = time.monotonic()
        code = main(argv)
        if code != 0:
            raise RigError(
                f"step {name!r} failed (exit {code}); fix what it said and rerun "
                f"`rig run --session {args.session}`: finished steps are not redone"
            )
        print(f"== {name} done in {time.monotonic() - t0:.1f} s", file=sys.stderr, flush=True)
    report = root / "reconstruct" / "report.html"
    print(f"\nrig run: session {args.session!r} done in {time.monotonic() - t_start:.0f} s")
    print(f"  material: {brdf_path(args)}")
    print(f"  report:   {report.resolve().as_uri()}  (open it in a browser)")
    return 0
