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
from dataclasses import dataclass, field
from typing import Any

from rig.config import BenchConfig, load_config, resolve_port
from rig.devices.link import Link
from rig.devices.roles import Lights, Rotator
from rig.errors import ConfigError, RigError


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


def make_sim_devices(
    config: BenchConfig,
    *,
    clock: Any = None,
    faults: Any = None,
    reboot_on_open: bool = False,
) -> SimDevices:
    """Simulated turntable + light stage built from ``config`` (not yet connected)."""
    from sim.clock import VirtualClock
    from sim.faults import FaultInjector, FaultPlan
    from sim.lightstage import SimLightStage
    from sim.serial_sim import SimConnector
    from sim.turntable import SimTurntable

    clock = clock or VirtualClock()
    t, ls = config.turntable, config.lightstage
    faults_t = faults_l = faults
    if isinstance(faults, FaultPlan):  # independent fault streams per link
        faults_t = FaultInjector(faults)
        faults_l = FaultInjector(dataclasses.replace(faults, seed=faults.seed + 1))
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
        clock,
        channels=ls.channels,
        watchdog_s=ls.watchdog_s,
        patterns=ls.patterns,
        rings=ls.rings,
    )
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
    from rig.devices.lightstage import LightStage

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
        from rig.devices.grbl import GrblTurntable

        if link is None and sim_port is not None:
            return GrblTurntable(sim_port.open(), cfg, clock=sim_port.clock, reopen=sim_port.open)
        return GrblTurntable.from_url(resolve_port(cfg.port, "turntable"), cfg)
    from rig.devices.turntable import Turntable

    if link is not None:
        return Turntable(link, cfg)
    return Turntable.from_url(resolve_port(cfg.port, "turntable"), cfg)


__all__ = ["Devices", "SimDevices", "make_sim_devices", "open_devices"]
