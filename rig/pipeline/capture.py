"""A capture (``rig capture``: the dry run, or the plan run into a session) and the bench it
runs on: the simulated bench (`sim.bench`) or the real one (drivers on their ports, a camera,
the person at the bench asked on the terminal), and what one raw frame takes on disk."""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path
from typing import ClassVar

from capture import (
    Bench,
    check_plan,
    dry_run,
    load_plan,
    open_capture_session,
    run_plan,
    session_path,
)
from rig.bench import open_devices
from rig.config import load_config
from rig.devices.cameras import open_camera
from rig.errors import ConfigError, RigError
from rig.pipeline.plancheck import quick_check
from rig.pipeline.sessions import sessions_dir
from sim.bench import make_sim_bench
from sim.scene import load_scene

DNG_OVERHEAD = 8192  # bytes of tags and header beside the 16-bit mosaic (pidng writes ~1 KiB)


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
    scene = load_scene(scene_path, led_positions=config.lightstage.led_positions)
    return scene.width * scene.height * 2 + DNG_OVERHEAD


def _free_bytes(path: Path) -> int:
    p = path.resolve()
    while not p.exists():
        p = p.parent
    return shutil.disk_usage(p).free


def capture_session(args: argparse.Namespace) -> int:
    """``rig capture``: the plan's dry run (``args.dry_run``), or the capture on the simulated or
    the real bench into the session (resumed where it stopped); the exit code."""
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


__all__ = ["DNG_OVERHEAD", "TerminalOperator", "capture_session", "sim_frame_bytes"]
