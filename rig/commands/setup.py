"""Setting up a bench: ``rig init`` writes a commented rig.toml and plan for a new bench,
``rig doctor`` checks one (configuration, ports, device identities, camera, disk space) and says
what is wrong and what to do about it."""

from __future__ import annotations

import argparse
import shutil
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from rig.commands import sessions_dir
from rig.errors import ConfigError, RigError

#: raw frame size assumed when rig.toml does not give [camera] frame_bytes (a 24 MP raw)
ASSUMED_RAW_BYTES = 30_000_000


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("init", help="write a commented rig.toml and plan.toml for a new bench")
    p.add_argument("--dir", type=Path, default=Path("."), help="where to write them (default .)")
    p.add_argument("--force", action="store_true", help="overwrite existing files")
    p.set_defaults(func=cmd_init)

    p = sub.add_parser("doctor", help="check a bench: config, ports, identities, camera, disk")
    p.add_argument("--config", type=Path, help="bench rig.toml (default: ./rig.toml if present)")
    p.add_argument("--plan", type=Path, help="plan TOML (default: ./plan.toml or the built-in)")
    p.add_argument("--sim", action="store_true", help="check the simulated bench")
    p.add_argument(
        "--sessions-dir",
        type=Path,
        help="folder of sessions (default: $RIG_SESSIONS_DIR or ./sessions)",
    )
    p.set_defaults(func=cmd_doctor)


# ------------------------------------------------------------------------------------- init
def _ports_comment() -> str:
    from serial.tools import list_ports

    lines = []
    for p in sorted(list_ports.comports(), key=lambda p: p.device):
        usb = f"usb:{p.vid:04X}:{p.pid:04X}:{p.serial_number or '-'}" if p.vid is not None else ""
        lines.append(f"#   {p.device:16s} {usb:28s} {p.description or ''}".rstrip())
    if not lines:
        return "# No serial ports were connected when `rig init` ran; `rig devices` lists them.\n"
    return (
        "# Serial ports connected when `rig init` ran (`rig devices` also says who answers):\n"
        + ("\n".join(lines) + "\n")
    )


def bench_template() -> str:
    """The default bench's rig.toml, pointed at real ports and with a [camera] section."""
    text = resources.files("rig").joinpath("defaults/bench.toml").read_text("utf-8")
    head = (
        "# rig.toml: this bench. Written by `rig init`; edit the ports, limits and LED positions,\n"
        "# then run `rig doctor`. Reference: docs/real-bench.md, protocol: docs/protocol.md.\n"
    )
    from rig.bench import with_ports

    text = with_ports(text.split("\n", 3)[3], "/dev/ttyUSB0", "/dev/ttyUSB1")
    camera = (
        "\n# The camera. driver: gphoto2 (tethered, raw; pip install 'rig[camera]'), video:INDEX|PATH\n"
        "# (OpenCV), or hotfolder:DIR (frames dropped in by the camera's own software).\n"
        "[camera]\n"
        'driver = "gphoto2"\n'
    )
    ports = (
        "# Ports: a device path, a pyserial URL or usb:VID:PID[:SERIAL] (stable across replugging).\n"
        + _ports_comment()
    )
    return head + ports + "\n" + text + camera


def plan_template() -> str:
    text = resources.files("capture").joinpath("defaults/plan.toml").read_text("utf-8")
    head = (
        "# plan.toml: what `rig capture --plan plan.toml` does. Written by `rig init` from the\n"
        "# built-in plan; `rig capture --dry-run --plan plan.toml` checks it against the bench.\n"
    )
    return head + text


def cmd_init(args: argparse.Namespace) -> int:
    import tomllib

    from capture.plan import plan_from_toml
    from rig.config import parse_config

    out = Path(args.dir)
    files = {out / "rig.toml": bench_template(), out / "plan.toml": plan_template()}
    existing = [str(p) for p in files if p.exists()]
    if existing and not args.force:
        raise ConfigError(
            f"init: {', '.join(existing)} already exist(s); nothing written (--force overwrites)"
        )
    # what is written must parse: the user starts from a valid bench and plan
    parse_config(tomllib.loads(files[out / "rig.toml"]), "rig.toml")
    plan_from_toml(files[out / "plan.toml"], where="plan.toml")
    out.mkdir(parents=True, exist_ok=True)
    for path, text in files.items():
        path.write_text(text, "utf-8")
        print(f"wrote {path}")
    print("next: edit the ports in rig.toml, then `rig doctor --config rig.toml`")
    return 0


# ----------------------------------------------------------------------------------- doctor
@dataclass
class Check:
    name: str
    ok: bool
    detail: str
    fix: str = ""
    warn: bool = False  # not ok, but the bench can still run (e.g. a predicted miss)

    def line(self) -> str:
        mark = "ok  " if self.ok else ("warn" if self.warn else "FAIL")
        text = f"[{mark}] {self.name:12s} {self.detail}"
        return text + (f"\n              -> {self.fix}" if self.fix and not self.ok else "")


def _check_devices(config, sim: bool) -> list[Check]:
    from rig.bench import _turntable_driver, open_devices
    from rig.config import resolve_port
    from rig.devices.lightstage import LightStage

    if sim:
        try:
            with open_devices(config, sim=True) as dev:
                return [
                    Check("turntable", True, f"sim: {dev.turntable.identity}"),
                    Check("light stage", True, f"sim: {dev.lights.identity}"),
                ]
        except RigError as exc:
            return [Check("devices", False, f"simulated bench: {exc}")]
    checks = []
    for role, port in (
        ("turntable", config.turntable.port),
        ("light stage", config.lightstage.port),
    ):
        if port == "sim":
            checks.append(Check(role, False, f"port is 'sim' in {config.source}",
                                "set the real port (a device path or usb:VID:PID), or pass --sim"))  # fmt: skip
            continue
        driver = None
        try:
            if role == "turntable":
                driver = _turntable_driver(config, None, None)
            else:
                driver = LightStage.from_url(resolve_port(port, role), config.lightstage)
            driver.connect()
            checks.append(Check(role, True, f"{port}: {driver.identity}"))
        except (RigError, OSError) as exc:
            checks.append(Check(role, False, f"{port}: {exc}",
                                "`rig devices` lists the ports and who answers on each; check the "
                                "cable, the board's power and the port in rig.toml"))  # fmt: skip
        finally:
            if driver is not None:
                driver.close()
    return checks


def _check_camera(config, sim: bool) -> Check:
    if sim:
        return Check("camera", True, "simulated camera (sim.camera.SimCamera)")
    spec = str(config.camera.get("driver", "") or "")
    if not spec:
        return Check("camera", False, f"no [camera] driver in {config.source}",
                     "set driver = gphoto2 | video:INDEX | hotfolder:DIR")  # fmt: skip
    from rig.devices.cameras import open_camera

    try:
        cam = open_camera(spec, config.camera)
    except (RigError, OSError, ImportError) as exc:
        return Check("camera", False, f"{spec}: {exc}",
                     "is the camera on, in PC/tether mode, and not claimed by another program?")  # fmt: skip
    try:
        name = getattr(cam, "description", None) or getattr(cam, "name", None) or spec
        return Check("camera", True, f"{spec}: {name}")
    finally:
        cam.close()


def _check_disk(plan, config, sessions: Path, sim: bool) -> Check:
    from capture.plan import dry_run

    frame_bytes = int(config.camera.get("frame_bytes", 0) or 0)
    assumed = not sim and not frame_bytes
    if assumed:
        frame_bytes = ASSUMED_RAW_BYTES
    if sim and not frame_bytes:
        from rig.pipeline.capture import sim_frame_bytes

        frame_bytes = sim_frame_bytes(config, None)
    probe = sessions if sessions.exists() else next(p for p in sessions.parents if p.exists())
    free = shutil.disk_usage(probe).free
    report = dry_run(plan, channels=config.lightstage.channels, frame_bytes=frame_bytes)
    need = report.bytes_needed  # the estimate `rig capture --dry-run` prints
    detail = (
        f"{free / 1e9:.1f} GB free in {probe}; plan {plan.name!r} needs about "
        f"{need / 1e9:.2f} GB ({report.frames} frames: raw, processed and results)"
    )
    if assumed:
        detail += (
            f"; {ASSUMED_RAW_BYTES / 1e6:.0f} MB a raw frame assumed (set [camera] frame_bytes)"
        )
    return Check("disk", free >= need, detail, "free space or use --sessions-dir on a bigger disk")


def _check_prediction(plan, config) -> Check:
    """`rig plan check`'s prediction (quick form): a warning when the plan is predicted to miss."""
    from rig.pipeline.plancheck import quick_check

    try:
        check = quick_check(plan, config)
    except RigError as exc:
        return Check("prediction", False, f"plan check: {exc}", "fix the plan", warn=True)
    m, e, worst = check.prediction.worst()
    detail = f"worst predicted novel-lighting error: {m} under {e} {worst:.1%}"
    if check.warnings:
        detail += "; " + "; ".join(check.warnings)
    return Check(
        "prediction",
        not check.warnings,
        detail,
        "`rig plan check` lists the extra LEDs or angles that help most",
        warn=True,
    )


def cmd_doctor(args: argparse.Namespace) -> int:
    from capture.plan import load_plan
    from rig.config import load_config

    config_path = args.config or (Path("rig.toml") if Path("rig.toml").is_file() else None)
    sim = args.sim or config_path is None
    checks: list[Check] = []
    try:
        config = load_config(config_path)
        checks.append(Check("config", True, str(config_path or "built-in simulated bench")))
    except RigError as exc:
        print(
            Check("config", False, str(exc), "fix the file (`rig init` writes a valid one)").line()
        )
        return 1
    plan_path = args.plan or (Path("plan.toml") if Path("plan.toml").is_file() else None)
    try:
        plan = load_plan(plan_path)
        checks.append(Check("plan", True, f"{plan_path or 'built-in'}: {plan.name!r}"))
    except RigError as exc:
        checks.append(Check("plan", False, str(exc), "fix the plan file"))
        plan = None
    checks += _check_devices(config, sim)
    checks.append(_check_camera(config, sim))
    sessions = sessions_dir(args)
    if plan is not None:
        checks.append(_check_disk(plan, config, sessions.resolve(), sim))
        checks.append(_check_prediction(plan, config))
    for c in checks:
        print(c.line())
    bad = [c.name for c in checks if not c.ok and not c.warn]
    warned = [c.name for c in checks if c.warn and not c.ok]
    print(
        f"\n{len(checks) - len(bad) - len(warned)} of {len(checks)} checks ok"
        + (f"; failing: {', '.join(bad)}" if bad else "")
        + (f"; warnings: {', '.join(warned)}" if warned else "")
    )
    return 1 if bad else 0
