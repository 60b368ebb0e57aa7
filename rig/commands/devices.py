"""Device commands: ``rig devices``, ``rig status``, ``rig turntable ...``, ``rig lights ...``,
``rig sim serve``. Each takes ``--config rig.toml`` (default: the embedded bench) and ``--sim``
(drive the simulated bench in-process instead of the configured ports)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from rig.errors import ConfigError, LimitError, RigError

if TYPE_CHECKING:
    from rig.config import BenchConfig

# rig.bench and rig.config (numpy, the simulator) are imported when a command runs, not to
# build the parser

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
    s = lsub.add_parser(
        "pattern",
        parents=[common, hold],
        help="light a named pattern (off when rig exits; --hold S keeps it S seconds)",
    )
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
    from rig.config import load_config

    return load_config(args.config)


def _open(args: argparse.Namespace, *, home: bool = False):
    from rig.bench import open_devices  # looked up per call (tests spy on it)

    return open_devices(_config(args), sim=args.sim, home=home or args.sim)


def cmd_devices(args: argparse.Namespace) -> int:
    from rig.bench import probe_port
    from rig.config import resolve_port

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
        answer = probe_port(p.device, args.probe_timeout)
        role = f"  [{wanted[p.device]}]" if p.device in wanted else ""
        print(f"{p.device:16s} {usb:28s} {answer}{role}")
    for device, role in wanted.items():  # configured ports the system does not list (ptys, URLs)
        if device not in listed and device != "sim":
            print(f"{device:16s} {'-':28s} {probe_port(device, args.probe_timeout)}  [{role}]")
    return 0


def cmd_status(args: argparse.Namespace) -> int:
    with _open(args) as dev:
        st = dev.turntable.status()
        print(
            f"turntable    {st.state.lower()}, {st.position_deg:.3f} deg, "
            f"{'homed' if st.homed else 'NOT homed'}"
        )
        if getattr(st, "note", ""):  # GRBL: why the home is trusted (or not), what it is doing
            print(f"             ({st.note})")
        levels = dev.lights.read_levels()
        lit = [i for i, v in enumerate(levels) if v > 0]
        print(
            f"light stage  {dev.lights.channels} channels, {len(lit)} on"
            + (f" ({', '.join(str(i) for i in lit)})" if lit else "")
        )
    return 0


def cmd_turntable(args: argparse.Namespace) -> int:
    from rig.bench import _turntable_driver, stop_through_the_lock

    config = _config(args)
    if args.action == "stop" and not args.sim:  # the turntable alone: stopping needs no lights
        try:
            table = _turntable_driver(config, None, None)
        except RigError as exc:
            if stop_through_the_lock(config, exc):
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
            try:
                dev.turntable.home()
            except KeyboardInterrupt:  # GRBL: the driver reset it (the only way to end homing)
                note = getattr(dev.turntable, "abort_note", "")
                print(f"turntable: {note or 'homing interrupted (Ctrl-C)'}", file=sys.stderr)
                raise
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
    from rig.bench import hold_lights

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
                hold_lights(dev, hold, args.sim)
            except KeyboardInterrupt:
                pass
        if lit:
            print(
                "light stage: every LED off again as rig exits (the stage never stays lit "
                "without a host)"
            )
    return 0


def cmd_sim_serve(args: argparse.Namespace) -> int:
    from rig.bench import serve_sim_devices

    serve_sim_devices(
        _config(args), tcp=args.tcp, drop=args.drop, corrupt=args.corrupt, seed=args.seed,
        write_config=args.write_config, config_path=args.config, duration_s=args.duration,
    )  # fmt: skip
    return 0
