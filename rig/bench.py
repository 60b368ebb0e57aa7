"""Open the bench's devices as roles: real drivers on their ports, or the simulated bench.

`open_devices(config, sim)` returns `Devices(turntable: Rotator, lights: Lights, sim)`. With
``sim=True`` the same drivers talk the same protocol to simulated devices hosted in-process
(`sim.serial_sim.SimPort`), on a `VirtualClock` unless a clock is given, so a capture runs in
seconds; ``devices.sim`` then holds the simulated devices whose state the simulated camera reads:
``devices.sim.turntable.angle_deg`` (deg) and ``devices.sim.lightstage.levels`` ((K,) in [0, 1]).
With ``sim=False`` each port of the configuration is resolved (path, URL or usb:VID:PID) and
opened exclusively. Either way both devices are handshaken and identity-checked, the light stage is
all off, and (by default) the turntable is homed.
"""

from __future__ import annotations

import dataclasses
import re
import sys
import threading
import time
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import serial

from rig.config import BenchConfig, load_config, resolve_port
from rig.devices import protocol
from rig.devices.grbl import GrblTurntable, stop_bytes
from rig.devices.lightstage import LightStage
from rig.devices.link import Link
from rig.devices.roles import Lights, Rotator
from rig.devices.turntable import Turntable
from rig.errors import ConfigError, RigError
from sim.clock import RealClock, VirtualClock
from sim.faults import FaultInjector, FaultPlan
from sim.lightstage import SimLightStage
from sim.serial_sim import PtyServer, SimConnector, TcpServer
from sim.turntable import SimTurntable


@dataclass
class SimDevices:
    """The simulated bench behind ``Devices`` when ``sim=True``.

    ``turntable.angle_deg`` and ``lightstage.levels`` are the physical state (what the camera
    sees); ``clock`` is the clock they and the drivers share; the connectors model unplugging
    (``turntable_port.unplug()``) and hold the fault injectors.
    """

    turntable: Any  # sim.turntable.SimTurntable
    lightstage: Any  # sim.lightstage.SimLightStage
    clock: Any
    turntable_port: Any  # sim.serial_sim.SimConnector
    lightstage_port: Any


@dataclass
class Devices:
    """The bench as roles. Close it (or use ``with``) to turn the lights off and free the ports."""

    turntable: Rotator
    lights: Lights
    sim: SimDevices | None = None
    closers: list[Any] = field(default_factory=list, repr=False)

    def close(self) -> None:
        errors: list[RigError] = []
        for closer in reversed(self.closers):
            try:
                closer()
            except RigError as exc:
                errors.append(exc)
        self.closers.clear()
        if errors:
            raise errors[0]

    def __enter__(self) -> Devices:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def sim_models(config: BenchConfig, clock: Any) -> tuple[SimTurntable, SimLightStage]:
    """The simulated turntable and light stage of ``config``'s sections, on ``clock``."""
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
    return table, stage


def make_sim_devices(
    config: BenchConfig,
    *,
    clock: Any = None,
    faults: Any = None,
    reboot_on_open: bool = False,
) -> SimDevices:
    """Simulated turntable + light stage built from ``config`` (not yet connected)."""
    clock = clock or VirtualClock()
    faults_t = faults_l = faults
    if isinstance(faults, FaultPlan):  # independent fault streams per link
        faults_t = FaultInjector(faults)
        faults_l = FaultInjector(dataclasses.replace(faults, seed=faults.seed + 1))
    table, stage = sim_models(config, clock)
    return SimDevices(
        turntable=table,
        lightstage=stage,
        clock=clock,
        turntable_port=SimConnector(
            table, faults_t, reboot_on_open=reboot_on_open, name="sim:turntable"
        ),
        lightstage_port=SimConnector(
            stage, faults_l, reboot_on_open=reboot_on_open, name="sim:lightstage"
        ),
    )


def open_devices(
    config: BenchConfig | None = None,
    sim: bool = False,
    *,
    clock: Any = None,
    faults: Any = None,
    home: bool | None = None,
) -> Devices:
    """Connect the bench's turntable and light stage (see the module docstring).

    ``home`` (default: True when simulated, False for real hardware) homes the turntable once
    connected. ``faults`` (a `sim.faults.FaultPlan`) applies to the simulated links.
    """
    config = config or load_config(None)
    home = sim if home is None else home
    devices: Devices
    if sim:
        sd = make_sim_devices(config, clock=clock, faults=faults)
        t_link = None
        if config.turntable.dialect == "rig":
            t_link = Link(
                sd.turntable_port.open(),
                name="turntable",
                port=sd.turntable_port.name,
                clock=sd.clock,
                timeout_s=config.turntable.timeout_s,
                retries=config.turntable.retries,
                reopen=sd.turntable_port.open,
            )
        l_link = Link(
            sd.lightstage_port.open(),
            name="light stage",
            port=sd.lightstage_port.name,
            clock=sd.clock,
            timeout_s=config.lightstage.timeout_s,
            retries=config.lightstage.retries,
            reopen=sd.lightstage_port.open,
        )
        table = _turntable_driver(config, t_link, sd.turntable_port)
        lights = LightStage(l_link, config.lightstage)
        devices = Devices(table, lights, sd)
    else:
        for role, port in (
            ("turntable", config.turntable.port),
            ("light stage", config.lightstage.port),
        ):
            if port == "sim":
                raise ConfigError(
                    f"{role}: the port in {config.source} is 'sim'; pass --sim or set a real port"
                )
        table = _turntable_driver(config, None, None)
        try:
            table.connect()  # the turntable answers (and is the right device) first
            lights = LightStage.from_url(
                resolve_port(config.lightstage.port, "light stage"), config.lightstage
            )
        except BaseException:
            table.close()
            raise
        devices = Devices(table, lights, None)
    devices.closers += [table.close, lights.close]
    try:
        if sim:
            table.connect()
        lights.connect()
        # the light stage's watchdog is fed while the turntable waits for long moves
        table.idle_hooks.append(lights.keepalive_hook)
        if not sim:
            lights.start_keepalive()
        if home:
            table.home()
    except BaseException:
        devices.close()
        raise
    return devices


def _turntable_driver(config: BenchConfig, link: Link | None, sim_port: Any) -> Any:
    """The driver of the configured dialect on ``link`` (or on its configured port)."""
    cfg = config.turntable
    if cfg.dialect == "grbl":
        if link is None and sim_port is not None:
            return GrblTurntable(sim_port.open(), cfg, clock=sim_port.clock, reopen=sim_port.open)
        return GrblTurntable.from_url(resolve_port(cfg.port, "turntable"), cfg)

    if link is not None:
        return Turntable(link, cfg)
    return Turntable.from_url(resolve_port(cfg.port, "turntable"), cfg)


# ---------------------------------------------------------------------------------------------
# device chores of the CLI: probe a port, stop through a lock, hold the lights, serve the simulator


SERVE_STOP = threading.Event()


def probe_port(device: str, timeout_s: float) -> str:
    """Who answers a HELLO (rig protocol) or $I (GRBL) on ``device``; never raises."""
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


def stop_through_the_lock(config: BenchConfig, exc: RigError) -> bool:
    """``rig turntable stop`` while another rig process holds the port (a move is running):
    write only the stop bytes through a second, unlocked handle (GRBL's feed hold ``!``; the
    rig protocol's ESTOP pair, twice). The process running the move sees the stop and finishes
    it (GRBL: waits for Hold:0, then resets the planner, position kept). False if ``exc`` was
    not the lock."""
    if "exclusively lock" not in str(exc):
        return False
    port = resolve_port(config.turntable.port, "turntable")
    stop = (protocol.ESTOP + protocol.ESTOP) * 2
    said = (
        f"turntable: stop sent to {port} (another rig process is using the port; it ends "
        "the move and reports where the table stopped)"
    )
    if config.turntable.dialect == "grbl":
        stop, said = stop_bytes(port)  # a feed hold, or a reset while that process homes
    try:
        with serial.serial_for_url(port, baudrate=config.turntable.baudrate, timeout=0.1) as s:
            s.write(stop)
            s.flush()
    except (serial.SerialException, OSError) as err:
        raise RigError(f"turntable: cannot send the stop to {port!r} ({err})") from None
    print(said)
    return True


def hold_lights(dev, seconds: float, sim: bool) -> None:
    """Keep the lights on for ``seconds``, feeding the watchdog (simulated: on its clock)."""
    clock = dev.sim.clock if sim else None
    now = clock.now if clock else time.monotonic
    pause = clock.sleep if clock else time.sleep
    end = now() + seconds
    while now() < end:
        dev.lights.keepalive()
        pause(0.05)


def serve_sim_devices(
    config: BenchConfig,
    *,
    tcp: bool = False,
    drop: float = 0.0,
    corrupt: float = 0.0,
    seed: int = 0,
    write_config: Path | None = None,
    config_path: Path | None = None,
    duration_s: float | None = None,
) -> None:
    """``rig sim serve``: the simulated turntable and light stage of ``config`` on pseudo-terminals
    (or TCP), in real time, until `SERVE_STOP` is set, ``duration_s`` passes or Ctrl-C; the ports
    are printed and, with ``write_config``, written into a copy of the configuration."""  # fmt: skip
    try:
        faults = FaultPlan(drop=drop, corrupt=corrupt, seed=seed)
    except ValueError as exc:
        raise ConfigError(f"sim serve: {exc}") from None
    clock = RealClock()
    t = config.turntable
    table, stage = sim_models(config, clock)
    if tcp:
        tcp = [TcpServer(table, faults).start(), TcpServer(stage, faults).start()]
        servers, ports = tcp, [srv.url for srv in tcp]
    else:
        ptys = [PtyServer(table, faults).start(), PtyServer(stage, faults).start()]
        servers, ports = ptys, [srv.path for srv in ptys]
    try:
        print(f"turntable    {ports[0]}   ({table.model}, dialect {t.dialect})", flush=True)
        print(f"light stage  {ports[1]}   ({stage.model}, {stage.channels} channels)", flush=True)
        if write_config:
            text = config_text(config_path)
            write_config.write_text(with_ports(text, ports[0], ports[1]), encoding="utf-8")
            print(f"wrote {write_config}", flush=True)
        print("serving; Ctrl-C to stop", file=sys.stderr, flush=True)
        end = None if duration_s is None else time.monotonic() + duration_s
        SERVE_STOP.clear()
        while (end is None or time.monotonic() < end) and not SERVE_STOP.wait(0.05):
            pass
    except KeyboardInterrupt:
        pass
    finally:
        for s in servers:
            s.close()


def config_text(path: Path | None) -> str:
    if path is None:
        return resources.files("rig").joinpath("defaults/bench.toml").read_text(encoding="utf-8")
    try:
        return Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise RigError(f"{path}: cannot read ({exc.strerror})") from None


def with_ports(text: str, turntable_port: str, lightstage_port: str) -> str:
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


__all__ = [
    "SERVE_STOP",
    "Devices",
    "SimDevices",
    "config_text",
    "hold_lights",
    "make_sim_devices",
    "open_devices",
    "probe_port",
    "serve_sim_devices",
    "stop_through_the_lock",
    "with_ports",
]
