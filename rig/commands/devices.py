"""Device commands: ``rig devices``, ``rig status``, ``rig turntable ...``, ``rig lights ...``,
``rig sim serve``. Each takes ``--config rig.toml`` (default: the embedded bench) and ``--sim``
(drive the simulated bench in-process instead of the configured ports)."""

from __future__ import annotations

import argparse
import re
import sys
import threading
import time
from pathlib import Path

from rig.config import BenchConfig, load_config, resolve_port
from rig.errors import ConfigError, LimitError, RigError

SERVE_STOP = threading.Event()
"""Set it to end a running `rig sim serve` from another thread (as Ctrl-C does)."""


def _common() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(add_help=False)
    p.add_argument("--config", type=Path, help="bench description rig.toml (default: built-in)")
    p.add_argument("--sim", action="store_true", help="use the simulated bench")
    return p


def register(sub: argparse._SubParsersAction) -> None:
    common = _common()
    p = sub.add_parser(
        "devices", parents=[common], help="serial ports found and which device answers on each"
    )
    p.add_argument("--probe-timeout", type=float, default=0.5, help="seconds per port (0.5)")
    p.set_defaults(func=cmd_devices)

    p = sub.add_parser("status", parents=[common], help="state of the turntable and light stage")
    p.set_defaults(func=cmd_status)

    p = sub.add_parser("turntable", help="home, move or stop the turntable")
    tsub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    tsub.add_parser("home", parents=[common], help="home (clears an alarm)").set_defaults(
        func=cmd_turntable
    )
    m = tsub.add_parser("move", parents=[common], help="absolute move to DEG degrees")
    m.add_argument("deg", type=float, metavar="DEG", help="target angle in degrees")
    m.set_defaults(func=cmd_turntable)
    tsub.add_parser("stop", parents=[common], help="emergency stop").set_defaults(
        func=cmd_turntable
    )

    p = sub.add_parser("lights", help="set LED channels, light a pattern, or all off")
    lsub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    hold = argparse.ArgumentParser(add_help=False)
    hold.add_argument(
        "--hold",
        type=float,
        default=0.0,
        metavar="S",
        help="keep the lights on for S seconds (Ctrl-C ends early); they go off when rig exits",
    )
    s = lsub.add_parser(
        "set", parents=[common, hold], help="channel CH (0-based) to VALUE in [0, 1]"
    )
    s.add_argument("channel", type=int, metavar="CH", help="LED channel, 0-based")
    s.add_argument("value", type=float, metavar="VALUE", help="level in [0, 1]")
    s.set_defaults(func=cmd_lights)
    s = lsub.add_parser("pattern", parents=[common, hold], help="light a named pattern")
    s.add_argument(
        "name", metavar="NAME", help="all, off, led:K, leds:A,B, ring:R or a rig.toml name"
    )
    s.set_defaults(func=cmd_lights)
    lsub.add_parser("off", parents=[common], help="every LED off").set_defaults(func=cmd_lights)

    p = sub.add_parser("sim", help="the simulated bench")
    ssub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    s = ssub.add_parser(
        "serve",
        help="serve simulated devices on pseudo-terminals until Ctrl-C",
        parents=[_common()],
    )
    s.add_argument("--write-config", type=Path, help="write a rig.toml that points at the ports")
    s.add_argument(
        "--tcp", action="store_true", help="serve on TCP ports (socket:// URLs) instead of ptys"
    )
    s.add_argument("--duration", type=float, help="stop after this many seconds")
    s.add_argument("--corrupt", type=float, default=0.0, help="probability a byte is corrupted")
    s.add_argument("--drop", type=float, default=0.0, help="probability a byte is dropped")
    s.add_argument("--seed", type=int, default=0, help="fault RNG seed")
    s.set_defaults(func=cmd_sim_serve)
    from rig.commands.sim_video import add_sim_video

    add_sim_video(ssub)  # rig sim video: a clip of the bench for rig reconstruct --video
    from rig.commands.sim_imageset import add_sim_imageset

    add_sim_imageset(ssub)  # rig sim imageset: a photometric-stereo set with its truth


def _config(args: argparse.Namespace) -> BenchConfig:
    return load_config(args.config)


def _open(args: argparse.Namespace, *, home: bool = False):
    from rig.bench import open_devices

    return open_devices(_config(args), sim=args.sim, home=home or args.sim)


def cmd_devices(args: argparse.Namespace) -> int:
    config = _config(args)
    if args.sim:
        with _open(args) as dev:
            print(f"sim:turntable    {dev.turntable.identity}")
            print(f"sim:lightstage   {dev.lights.identity}")
        return 0
    from serial.tools import list_ports

    ports = sorted(list_ports.comports(), key=lambda p: p.device)
    wanted = {}
    for role, spec in (
        ("turntable", config.turntable.port),
        ("light stage", config.lightstage.port),
    ):
        try:
            wanted[resolve_port(spec, role)] = role
        except ConfigError as exc:
            print(f"{role}: {exc}")
    listed = {p.device for p in ports}
    if not ports:
        print("no serial ports found by the system")
    for p in ports:
        usb = f"usb:{p.vid:04X}:{p.pid:04X}:{p.serial_number or '-'}" if p.vid is not None else "-"
        answer = _probe(p.device, args.probe_timeout)
        role = f"  [{wanted[p.device]}]" if p.device in wanted else ""
        print(f"{p.device:16s} {usb:28s} {answer}{role}")
    for device, role in wanted.items():  # configured ports the system does not list (ptys, URLs)
        if device not in listed and device != "sim":
            print(f"{device:16s} {'-':28s} {_probe(device, args.probe_timeout)}  [{role}]")
    return 0


def _probe(device: str, timeout_s: float) -> str:
    """Who answers a HELLO (rig protocol) or $I (GRBL) on ``device``; never raises."""
    import serial

    from rig.devices import protocol

    try:
        with serial.serial_for_url(device, baudrate=115200, timeout=timeout_s, exclusive=True) as s:
            s.write(protocol.encode_frame(1, "HELLO"))
            dec = protocol.Decoder()
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline:
                for item in dec.feed(s.read_until(b"\n", 512)):
                    if isinstance(item, protocol.Frame) and item.seq == 1 and item.word == "OK":
                        return " ".join(item.args)
            s.write(b"\r\n$I\n")
            text = s.read(512).decode("ascii", errors="replace")
            ver = re.search(r"\[VER:([^:\]]+)", text)
            if ver:
                return f"grbl {ver.group(1)}"
            return "no answer"
    except (serial.SerialException, OSError) as exc:
        return f"cannot open ({exc.__class__.__name__})"


def cmd_status(args: argparse.Namespace) -> int:
    with _open(args) as dev:
        st = dev.turntable.status()
        print(
            f"turntable    {st.state.lower()}, {st.position_deg:.3f} deg, "
            f"{'homed' if st.homed else 'NOT homed'}"
        )
        levels = dev.lights.read_levels()
        lit = [i for i, v in enumerate(levels) if v > 0]
        print(
            f"light stage  {dev.lights.channels} channels, {len(lit)} on"
            + (f" ({', '.join(str(i) for i in lit)})" if lit else "")
        )
    return 0


def _stop_through_the_lock(config: BenchConfig, exc: RigError) -> bool:
    """``rig turntable stop`` while another rig process holds the port (a move is running):
    write only the stop bytes through a second, unlocked handle (GRBL's feed hold ``!``; the
    rig protocol's ESTOP pair, twice). The process running the move sees the stop and finishes
    it (GRBL: waits for Hold:0, then resets the planner, position kept). False if ``exc`` was
    not the lock."""
    import serial

    from rig.devices import protocol

    if "exclusively lock" not in str(exc):
        return False
    port = resolve_port(config.turntable.port, "turntable")
    stop = b"!" if config.turntable.dialect == "grbl" else (protocol.ESTOP + protocol.ESTOP) * 2
    try:
        with serial.serial_for_url(port, baudrate=config.turntable.baudrate, timeout=0.1) as s:
            s.write(stop)
            s.flush()
    except (serial.SerialException, OSError) as err:
        raise RigError(f"turntable: cannot send the stop to {port!r} ({err})") from None
    print(
        f"turntable: stop sent to {port} (another rig process is using the port; it ends "
        "the move and reports where the table stopped)"
    )
    return True


def cmd_turntable(args: argparse.Namespace) -> int:
    config = _config(args)
    if args.action == "stop" and not args.sim:  # the turntable alone: stopping needs no lights
        from rig.bench import _turntable_driver

        try:
            table = _turntable_driver(config, None, None)
        except RigError as exc:
            if _stop_through_the_lock(config, exc):
                return 0
            raise
        try:
            table.connect()
            table.stop()
            print(f"turntable stopped at {table.status().position_deg:.3f} deg")
        finally:
            table.close()
        return 0
    if args.action == "move":
        c = config.turntable
        if not c.min_deg <= args.deg <= c.max_deg:
            raise LimitError(
                f"turntable: {args.deg:g} deg is outside the limits [{c.min_deg:g}, "
                f"{c.max_deg:g}] deg"
            )
    with _open(args) as dev:
        if args.action == "home":
            dev.turntable.home()
            print(f"turntable homed at {dev.turntable.position():.3f} deg")
        elif args.action == "move":
            try:
                reached = dev.turntable.move_to(args.deg)
            except KeyboardInterrupt:  # Ctrl-C during the move is an emergency stop
                dev.turntable.stop()
                print("turntable: emergency stop (Ctrl-C)", file=sys.stderr)
                raise
            print(f"turntable at {reached:.3f} deg")
        else:
            dev.turntable.stop()
            print(f"turntable stopped at {dev.turntable.status().position_deg:.3f} deg")
    return 0


def cmd_lights(args: argparse.Namespace) -> int:
    config = _config(args)
    if args.action == "set":
        k = config.lightstage.channels
        if not 0 <= args.channel < k:
            raise LimitError(
                f"light stage: channel {args.channel} does not exist; channels are 0..{k - 1}"
            )
        if not 0.0 <= args.value <= 1.0:
            raise LimitError(
                f"light stage: level {args.value:g} of channel {args.channel} is outside [0, 1]"
            )
    with _open(args) as dev:
        if args.action == "set":
            dev.lights.set_levels({args.channel: args.value})
        elif args.action == "pattern":
            dev.lights.pattern(args.name)
        else:
            dev.lights.all_off()
        lit = [i for i, v in enumerate(dev.lights.levels) if v > 0]
        print(f"light stage: {len(lit)} on" + (f" ({', '.join(map(str, lit))})" if lit else ""))
        hold = getattr(args, "hold", 0.0)
        if lit and hold > 0:
            print(f"holding for {hold:g} s (Ctrl-C ends early)", file=sys.stderr, flush=True)
            try:
                _hold(dev, hold, args.sim)
            except KeyboardInterrupt:
                pass
        if lit:
            print(
                "light stage: every LED off again as rig exits (the stage never stays lit "
                "without a host)"
            )
    return 0


def _hold(dev, seconds: float, sim: bool) -> None:
    """Keep the lights on for ``seconds``, feeding the watchdog (simulated: on its clock)."""
    clock = dev.sim.clock if sim else None
    now = clock.now if clock else time.monotonic
    pause = clock.sleep if clock else time.sleep
    end = now() + seconds
    while now() < end:
        dev.lights.keepalive()
        pause(0.05)


def cmd_sim_serve(args: argparse.Namespace) -> int:
    from sim.clock import RealClock
    from sim.faults import FaultPlan
    from sim.lightstage import SimLightStage
    from sim.serial_sim import PtyServer, TcpServer
    from sim.turntable import SimTurntable

    config = _config(args)
    try:
        faults = FaultPlan(drop=args.drop, corrupt=args.corrupt, seed=args.seed)
    except ValueError as exc:
        raise ConfigError(f"sim serve: {exc}") from None
    clock = RealClock()
    t, ls = config.turntable, config.lightstage
    table = SimTurntable(
        clock,
        dialect=t.dialect,
        min_deg=t.min_deg,
        max_deg=t.max_deg,
        speed_deg_s=t.speed_deg_s,
        accel_deg_s2=t.accel_deg_s2,
        home_deg=t.home_deg,
    )
    stage = SimLightStage(
        clock, channels=ls.channels, watchdog_s=ls.watchdog_s, patterns=ls.patterns, rings=ls.rings
    )
    if args.tcp:
        tcp = [TcpServer(table, faults).start(), TcpServer(stage, faults).start()]
        servers, ports = tcp, [srv.url for srv in tcp]
    else:
        ptys = [PtyServer(table, faults).start(), PtyServer(stage, faults).start()]
        servers, ports = ptys, [srv.path for srv in ptys]
    try:
        print(f"turntable    {ports[0]}   ({table.model}, dialect {t.dialect})", flush=True)
        print(f"light stage  {ports[1]}   ({stage.model}, {stage.channels} channels)", flush=True)
        if args.write_config:
            text = _config_text(args.config)
            args.write_config.write_text(_with_ports(text, ports[0], ports[1]), encoding="utf-8")
            print(f"wrote {args.write_config}", flush=True)
        print("serving; Ctrl-C to stop", file=sys.stderr, flush=True)
        end = None if args.duration is None else time.monotonic() + args.duration
        SERVE_STOP.clear()
        while (end is None or time.monotonic() < end) and not SERVE_STOP.wait(0.05):
            pass
    except KeyboardInterrupt:
        pass
    finally:
        for s in servers:
            s.close()
    return 0


def _config_text(path: Path | None) -> str:
    if path is None:
        from importlib import resources

        return resources.files("rig").joinpath("defaults/bench.toml").read_text(encoding="utf-8")
    try:
        return path.read_text(encoding="utf-8")
    except OSError as exc:
        raise RigError(f"{path}: cannot read ({exc.strerror})") from None


def _with_ports(text: str, turntable_port: str, lightstage_port: str) -> str:
    """``text`` with the port of [turntable] and of [lightstage] replaced."""
    out, section = [], None
    ports = {"turntable": turntable_port, "lightstage": lightstage_port}
    for line in text.splitlines():
        head = re.match(r"\s*\[\[?([A-Za-z_.]+)\]\]?", line)
        if head:
            section = head.group(1)
        if section in ports and re.match(r"\s*port\s*=", line):
            line = f'port = "{ports[section]}"'
        out.append(line)
    return "\n".join(out) + "\n"
