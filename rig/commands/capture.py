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
import shutil
import sys
import time
from pathlib import Path
from typing import ClassVar

from capture import (
    Bench,
    check_plan,
    dry_run,
    list_sessions,
    load_plan,
    open_capture_session,
    open_session,
    run_plan,
    session_path,
)
from capture.colour import SPACES
from capture.hdr import WEIGHTINGS
from capture.process import process_session
from capture.raw import DEMOSAIC
from capture.repair import repair_session
from rig.commands import sessions_dir
from rig.errors import ConfigError, RigError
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
DNG_OVERHEAD = 8192  # bytes of tags and header beside the 16-bit mosaic (pidng writes ~1 KiB)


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
        ("verify", cmd_session_verify, "check session.json, the journal, the manifest and "
         "every committed file against its checksum"),
        ("repair", cmd_session_repair, "rebuild a missing, short or corrupted journal from the "
         "manifest, the plan and the frames (restores kept-aside frames; deletes nothing)"),
    ):  # fmt: skip
        q = ss.add_parser(name, help=text)
        q.add_argument("--session", help="session name (a folder in --sessions-dir)")
        q.add_argument(
            "old_session", nargs="?", metavar="SESSION", help="deprecated: use --session SESSION"
        )
        _add_sessions_dir(q)
        q.set_defaults(func=func)
    from rig.commands.session_io import add_session_actions

    add_session_actions(ss)  # import, export (image sets)


# ------------------------------------------------------------------------------ benches
class TerminalOperator:
    """rig.devices.roles.Operator for a real bench: asks the person at the bench on the terminal."""

    TEXT: ClassVar[dict[str, str]] = {
        "show-board": "place the calibration board in pose {view}",
        "hide-board": "take the calibration board away",
        "environment-on": "turn the environment lighting on",
        "environment-off": "turn the environment lighting off",
    }

    def request(self, action: str, **details: object) -> None:
        if action not in self.TEXT:
            raise ConfigError(f"operator: unknown request {action!r}; known: {sorted(self.TEXT)}")
        if not sys.stdin.isatty():
            raise ConfigError(
                f"operator: the plan needs someone to {self.TEXT[action].format(**details)}, "
                "but there is no terminal to ask"
            )
        print(f"operator: {self.TEXT[action].format(**details)}, then press Enter", file=sys.stderr)
        sys.stdin.readline()


class _OpenBench:
    """The bench for a capture and what closes it."""

    def __init__(
        self, bench: Bench, kind: str, closers, extra: dict, frame_bytes: int, sim_cam,
        settle_sleep=None,
    ):  # fmt: skip
        self.bench, self.kind, self.closers, self.extra = bench, kind, closers, extra
        self.frame_bytes, self.sim_camera = frame_bytes, sim_cam
        self.settle_sleep = settle_sleep  # None: wait in real time

    def close(self) -> None:
        for close in reversed(self.closers):
            try:
                close()
            except RigError as exc:  # closing must not hide the capture's own outcome
                print(f"rig capture: warning: {exc}", file=sys.stderr)


def _open_sim(config, seed: int, scene_path: str | None) -> _OpenBench:
    from sim.bench import make_sim_bench
    from sim.scene import load_scene

    scene = load_scene(scene_path, led_positions=config.lightstage.led_positions)
    sb = make_sim_bench(config=config, scene=scene, seed=seed)
    cam = sb.camera
    bench = Bench(camera=cam, turntable=sb.turntable, lights=sb.lights, operator=sb.operator)
    extra: dict = {}
    sensor = getattr(cam, "sensor", None)
    if sensor is not None:
        extra["sensor"] = {
            "gain_dn_per_e": float(sensor.gain),
            "read_noise_dn": float(sensor.gain * sensor.read_noise_e),
            "black_level": int(sensor.black_level),
            "white_level": int(sensor.white_level),
        }
    width, height = cam.scene.width, cam.scene.height
    # the simulated light stage settles on the simulator's (virtual) clock, like its motion
    return _OpenBench(
        bench, "sim", [sb.close], extra, width * height * 2 + DNG_OVERHEAD, cam,
        settle_sleep=sb.devices.sim.clock.sleep,
    )  # fmt: skip


def _open_real(config, camera_spec: str | None) -> _OpenBench:
    from rig.bench import open_devices
    from rig.devices.cameras import open_camera

    spec = camera_spec or str(config.camera.get("driver", "") or "")
    if not spec:
        raise ConfigError(
            "capture: a real bench needs a camera: pass --camera gphoto2|video:DEV|hotfolder:DIR "
            "or set [camera] driver in rig.toml"
        )
    camera = open_camera(spec, config.camera)
    try:
        devices = open_devices(config, sim=False)
    except BaseException:
        camera.close()
        raise
    bench = Bench(
        camera=camera,
        turntable=devices.turntable,
        lights=devices.lights,
        operator=TerminalOperator(),
    )
    frame_bytes = int(config.camera.get("frame_bytes", 0) or getattr(camera, "frame_bytes", 0))
    return _OpenBench(bench, spec, [devices.close, camera.close], {}, frame_bytes, None)


def sim_frame_bytes(config, scene_path: str | None) -> int:
    """Bytes of one DNG of the simulated camera (a 16-bit mosaic and its tags)."""
    from sim.scene import load_scene

    scene = load_scene(scene_path, led_positions=config.lightstage.led_positions)
    return scene.width * scene.height * 2 + DNG_OVERHEAD


def _free_bytes(path: Path) -> int:
    p = path.resolve()
    while not p.exists():
        p = p.parent
    return shutil.disk_usage(p).free


# ------------------------------------------------------------------------------ commands
def cmd_capture(args: argparse.Namespace) -> int:
    from rig.config import load_config

    config = load_config(args.config)
    plan = load_plan(args.plan)
    sim = args.sim or args.config is None
    sessions = sessions_dir(args)
    channels = config.lightstage.channels
    limits = dict(
        channels=channels,
        angle_limits_deg=(config.turntable.min_deg, config.turntable.max_deg),
        bytes_free=_free_bytes(sessions),
    )
    if args.dry_run:
        if sim:
            frame_bytes = sim_frame_bytes(config, args.scene)
        else:
            frame_bytes = int(config.camera.get("frame_bytes", 0))
        report = dry_run(plan, frame_bytes=frame_bytes, **limits)
        print(report.summary())
        if report.ok:
            from rig.commands.plan import quick_check

            try:
                print(quick_check(plan, config).summary())
            except RigError as exc:
                print(f"plan check: {exc}")
        print(f"bench: {'simulated' if sim else config.source}; session: {sessions / args.session}")
        return 0 if report.ok else 1
    check_plan(plan, **limits)  # every limit, before anything moves
    session_path(sessions, args.session)  # a bad name fails before any device opens
    if args.scene and not sim:
        raise ConfigError("capture: --scene describes the simulated bench; add --sim")
    opened = _open_sim(config, args.seed, args.scene) if sim else _open_real(config, args.camera)
    try:
        check_plan(plan, frame_bytes=opened.frame_bytes, **limits)
        config_text = Path(args.config).read_text("utf-8") if args.config else ""
        session = open_capture_session(
            sessions, args.session, plan, channels=channels, config_text=config_text,
            bench=opened.kind,
        )  # fmt: skip
        with session:
            if opened.extra and "sensor" not in session.info():
                session.update_info(**opened.extra)
            resume = f"rig capture --session {args.session}" + _resume_flags(args)
            try:
                report = run_plan(
                    plan,
                    session,
                    opened.bench,
                    camera_timeout_s=args.camera_timeout,
                    progress=args.progress,
                    settle_sleep=opened.settle_sleep,
                )
            except RigError as exc:
                done = len(session.frames)
                print(f"rig capture: error: {exc}", file=sys.stderr)
                print(
                    f"rig capture: {done} frames are committed in {session.path}; "
                    f"fix the cause and run `{resume}` to resume",
                    file=sys.stderr,
                )
                return 1
            for note in report.notes:
                print(f"rig capture: {note}", file=sys.stderr)
            if report.complete and opened.sim_camera is not None:
                _write_truth(opened.sim_camera, session, plan, channels)
    finally:
        opened.close()
    split = (
        f"device {report.device_s:.1f} s, camera {report.camera_s:.1f} s, "
        f"commit {report.commit_s:.1f} s"
    )
    if report.interrupted:
        print(
            f"rig capture: stopped after {report.committed} of {report.planned} frames "
            f"({split}); resume with `{resume}`",
            file=sys.stderr,
        )
        return 130
    rate = report.taken / report.wall_s if report.wall_s > 0 else 0.0
    print(
        f"captured {report.taken} frames ({report.already} already there) into {session.path} "
        f"in {report.wall_s:.1f} s ({rate:.1f} frames/s; {split})"
    )
    return 0


def _resume_flags(args: argparse.Namespace) -> str:
    flags = ""
    for name in ("plan", "config", "camera", "scene", "sessions_dir"):
        value = getattr(args, name)
        if value:
            flags += f" --{name.replace('_', '-')} {value}"
    return flags + (" --sim" if args.sim else "")


def _write_truth(camera, session, plan, channels: int) -> None:
    """The simulator's ground truth beside the frames: <session>/truth/ (not committed)."""
    target = session.path / "truth"
    if (target / "scene.json").exists() or not hasattr(camera, "write_truth"):
        return
    angles = sorted({e.angle_deg for e in plan.exposures(channels)})
    camera.write_truth(target, angles_deg=tuple(angles))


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
    for note in report.notes:
        print(f"  note: {note}")
    if report.ok:
        print(f"session {report.session}: ok ({report.frames} frames, {report.files} other files)")
        return 0
    print(f"session {report.session}: {len(report.problems)} problems", file=sys.stderr)
    return 1


def cmd_session_repair(args: argparse.Namespace) -> int:
    _session_arg(args)
    report = repair_session(sessions_dir(args), args.session)
    for note in report.notes:
        print(f"  note: {note}")
    for lost in report.lost:
        print(f"  not rebuilt: {lost}")
    print(
        f"session {args.session}: {report.frames_rebuilt} frame records and "
        f"{report.files_rebuilt} file records rebuilt from the manifest, {report.restored} "
        f"frames restored" + ("" if report.changed else " (nothing to repair)")
        + (f"; `rig capture --session {args.session}` takes the {len(report.lost)} lost again"
           if report.lost else "")
        + f". Check with `rig session verify --session {args.session}`"
    )  # fmt: skip
    return 0
