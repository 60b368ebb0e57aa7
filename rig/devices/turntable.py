"""The turntable driver over the rig protocol (docs/protocol.md); satisfies `rig.devices.roles.Rotator`.

``Turntable(link, config)`` wraps an injected `rig.devices.link.Link`; `Turntable.from_url` opens one.
Every argument is checked against the configured limits before anything is sent, so a move
outside them raises `LimitError` and nothing moves. Angles in degrees, speeds in deg/s.

Recovery: after a reboot or a reconnect the link handshakes again and calls `_restore`, which
re-applies speed and acceleration and re-homes if the table had been homed, so an absolute move
resent afterwards lands where it was asked. A relative move (`move_by`) is never repeated.
A spurious STOPPED (not asked for by this host) during an absolute move is recovered by moving
again; an asked-for `stop` ends the move with `Stopped`.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

from rig.config import TurntableConfig
from rig.devices import protocol
from rig.devices.link import Identity, Link, Refused, Stopped
from rig.errors import DeviceAlarm, DeviceError, DeviceTimeout, LimitError

log = logging.getLogger(__name__)

MODEL = "rig-turntable"


@dataclass(frozen=True)
class TurntableStatus:
    """``state`` IDLE / MOVING / HOMING / ALARM, ``position_deg``, ``homed``."""

    state: str
    position_deg: float
    homed: bool


class Turntable:
    """A rig-protocol turntable (see the module docstring)."""

    def __init__(self, link: Link, config: TurntableConfig | None = None) -> None:
        self.link = link
        self.config = config or TurntableConfig()
        self.name = link.name
        self._homed_by_host = False
        self._stop_requested = False
        self._where: float | None = None  # the last angle this host established (deg)
        self._pending: float | None = None  # the target of the absolute move in progress
        link.expect_model = MODEL
        link.on_reset = self._restore

    @classmethod
    def from_url(
        cls, url: str, config: TurntableConfig | None = None, **kwargs: object
    ) -> Turntable:
        cfg = config or TurntableConfig()
        link = Link.from_url(
            url,
            name="turntable",
            baudrate=cfg.baudrate,
            timeout_s=cfg.timeout_s,
            retries=cfg.retries,
            **kwargs,  # type: ignore[arg-type]
        )
        return cls(link, cfg)

    @property
    def established_deg(self) -> float | None:
        """The last angle this host established (homed or moved to), None when unknown."""
        return self._where

    @property
    def identity(self) -> Identity | None:
        """What the device said it is at the last handshake."""
        return self.link.identity

    @property
    def idle_hooks(self) -> list:
        """Callables run while the driver waits (the light stage's keep-alive)."""
        return self.link.idle_hooks

    # -- setup ---------------------------------------------------------------------------
    def connect(self) -> Identity:
        """Handshake, check the device's limits contain the configured ones, set the speed."""
        ident = self.link.hello()
        lo, hi = (float(x) for x in self.link.request("LIMITS?").args[:2])
        c = self.config
        if c.min_deg < lo or c.max_deg > hi:
            raise DeviceError(
                f"{self.name}: the configured limits [{c.min_deg:g}, {c.max_deg:g}] deg exceed "
                f"the device's [{lo:g}, {hi:g}] deg"
            )
        self.set_speed(c.speed_deg_s, c.accel_deg_s2)
        # a table homed before we took it over is kept homed across resets
        st = self.status()
        if st.homed:
            self._homed_by_host = True
            self._where = st.position_deg
        return ident

    def set_speed(self, speed_deg_s: float, accel_deg_s2: float) -> None:
        for label, v in (("speed", speed_deg_s), ("acceleration", accel_deg_s2)):
            if not (math.isfinite(v) and v > 0):
                raise LimitError(f"{self.name}: {label} {v} must be a positive number")
        self.link.request("SPEED", _fmt(speed_deg_s), _fmt(accel_deg_s2))
        self._speed = (speed_deg_s, accel_deg_s2)

    def _restore(self) -> None:
        """After a reset: speed again; if the table lost its home, re-home and return to the
        last angle this host established (unless an absolute move is about to be resent)."""
        speed = getattr(self, "_speed", (self.config.speed_deg_s, self.config.accel_deg_s2))
        self.link.request("SPEED", _fmt(speed[0]), _fmt(speed[1]))
        st = self.status()
        if self._homed_by_host and not st.homed:
            log.info("%s: lost its home after a reset: re-homing", self.name)
            self.link.request("HOME", long_s=self._travel_s(360.0) + 5.0)
            back = self._where
            if self._pending is None and back is not None and back != self.config.home_deg:
                long_s = self._travel_s(abs(back - self.config.home_deg)) + 2.0
                self.link.request("MOVE", _fmt(back), long_s=long_s)

    # -- Rotator -------------------------------------------------------------------------
    def home(self) -> None:
        """Home (blocks until done); clears an alarm."""
        self._stop_requested = False
        self._where = None
        for _ in range(self.config.retries + 1):
            try:
                self.link.request("HOME", long_s=self._travel_s(360.0) + 5.0)
                break
            except Refused as exc:
                if exc.code != "MOVING":
                    raise
                self._wait_idle()  # a move this host gave up on is still running
        else:
            raise DeviceError(f"{self.name}: cannot home: the table keeps moving")
        self._homed_by_host = True
        self._where = self.config.home_deg

    def move_to(self, angle_deg: float) -> float:
        """Absolute move (deg); blocks until done; returns the angle the table reports."""
        target = self._check(angle_deg)
        self._stop_requested = False
        long_s = self._travel_s(self.config.max_deg - self.config.min_deg) + 2.0
        self._pending = target
        try:
            return self._move_to(target, long_s)
        finally:
            self._pending = None

    def _move_to(self, target: float, long_s: float) -> float:
        for attempt in range(self.config.retries + 1):
            try:
                done = self.link.request("MOVE", _fmt(target), long_s=long_s)
            except Stopped:
                if self._stop_requested:
                    raise
                log.warning("%s: a stop this host did not send; moving again", self.name)
                self.link.stats.retried += 1
                continue
            except Refused as exc:
                if exc.code == "MOVING":  # not executed: wait for the table, then send again
                    self._wait_idle()
                    continue
                if exc.code == "NOTHOMED" and self._homed_by_host:
                    # it lost its home without us seeing the boot banner: re-check and restore
                    log.warning("%s: lost its home (an unseen reset): restoring", self.name)
                    self._restore()
                    continue
                raise self._refused(exc, f"move to {target:g} deg") from None
            reached = float(done.args[0]) if done.args else self.position()
            if abs(reached - target) > self.config.tolerance_deg:
                raise DeviceError(
                    f"{self.name}: asked for {target:g} deg, the table reports {reached:g} deg"
                )
            if attempt:
                self.link.stats.recovered += 1
            self._where = reached
            return reached
        raise DeviceError(f"{self.name}: move to {target:g} deg kept being stopped; giving up")

    def move_by(self, delta_deg: float) -> float:
        """Relative move (deg). Never repeated if its outcome is unknown (raises instead)."""
        if not math.isfinite(delta_deg):
            raise LimitError(f"{self.name}: relative move {delta_deg!r} deg is not a number")
        here = self._wait_idle().position_deg  # relative to where the table comes to rest
        self._check(here + delta_deg, what=f"{here:g} + {delta_deg:g} deg")
        self._stop_requested = False
        long_s = self._travel_s(abs(delta_deg)) + 2.0
        try:
            done = self.link.request("MOVEBY", _fmt(delta_deg), safe=False, long_s=long_s)
        except Refused as exc:
            raise self._refused(exc, f"move by {delta_deg:g} deg") from None
        except (DeviceAlarm, Stopped):
            raise
        except DeviceError as exc:
            # outcome unknown: never repeated; let the table settle and say where it is
            self._where = None
            try:
                st = self._wait_idle()
            except DeviceError:
                raise exc from None
            self._where = st.position_deg
            raise DeviceError(f"{exc}; the table is now at {st.position_deg:g} deg") from None
        reached = float(done.args[0]) if done.args else self.position()
        self._where = reached
        return reached

    def position(self) -> float:
        return float(self.link.request("POS?").args[0])

    def status(self) -> TurntableStatus:
        r = self.link.request("STATUS")
        return TurntableStatus(r.args[0], float(r.args[1]), r.args[2] == "1")

    def stop(self) -> None:
        """Emergency stop: the ESTOP sequence, bypassing the command queue (safe from any
        thread); sent twice, so one damaged byte cannot lose the stop."""
        self._stop_requested = True
        self.link.send_realtime(protocol.ESTOP + protocol.ESTOP)

    def close(self) -> None:
        self.link.close()

    def _wait_idle(self) -> TurntableStatus:
        """Poll STATUS until the table is not moving (deadline: a full-range move)."""
        deadline = (
            self.link.clock.now() + self._travel_s(self.config.max_deg - self.config.min_deg) + 5
        )
        while True:
            st = self.status()
            if st.state not in ("MOVING", "HOMING"):
                return st
            if self.link.clock.now() > deadline:
                raise DeviceTimeout(f"{self.name}: still {st.state.lower()} after the longest move")
            self.link.clock.sleep(0.05)

    # -- helpers -------------------------------------------------------------------------
    def _check(self, angle_deg: float, what: str | None = None) -> float:
        c = self.config
        if not math.isfinite(angle_deg) or not c.min_deg <= angle_deg <= c.max_deg:
            raise LimitError(
                f"{self.name}: {what or f'{angle_deg:g} deg'} is outside the limits "
                f"[{c.min_deg:g}, {c.max_deg:g}] deg"
            )
        return float(angle_deg)

    def _travel_s(self, distance_deg: float) -> float:
        v, a = getattr(self, "_speed", (self.config.speed_deg_s, self.config.accel_deg_s2))
        return distance_deg / v + 2 * v / a

    def _refused(self, exc: Refused, what: str) -> DeviceError:
        code = exc.code
        if code == "NOTHOMED":
            return DeviceError(f"{self.name}: cannot {what}: not homed (run `rig turntable home`)")
        if code == "ALARM":
            return DeviceAlarm(
                f"{self.name}: cannot {what}: in alarm {' '.join(exc.frame.args[1:])}; "
                "home it to clear (`rig turntable home`)"
            )
        if code == "LIMIT":
            return LimitError(
                f"{self.name}: cannot {what}: outside the device's limits "
                f"[{', '.join(exc.frame.args[1:3])}] deg"
            )
        return exc


def _fmt(x: float) -> str:
    return f"{x:.3f}"


__all__ = ["MODEL", "Turntable", "TurntableStatus"]
