"""A turntable on GRBL 1.1 firmware (G-code over serial); satisfies `rig.devices.roles.Rotator`.

The table is GRBL's X axis, configured in degrees (steps per degree in ``$100``), so ``MPos`` X
is the angle. Each line is answered ``ok`` or ``error:N``; ``ALARM:N`` can arrive unprompted and
locks motion until ``$H``. Realtime bytes bypass the line queue: ``?`` (status report), ``!``
(feed hold), ``~`` (resume), 0x18 (soft reset). GRBL has no sequence numbers or checksums, so
this driver never resends a motion line: it queries the status instead. A move is
``G90 G1 X<deg> F<deg/min>`` then status polls until ``Idle`` at the target. A boot banner
(``Grbl 1.1h ['$' for help]``) in the middle of a session means the board reset: the driver
re-homes (if it had homed) and repeats the absolute move once.
"""

from __future__ import annotations

import logging
import math
import re
import threading
from dataclasses import dataclass
from typing import Any

import serial

from rig.config import TurntableConfig
from rig.devices.link import Identity, Stopped
from rig.errors import DeviceAlarm, DeviceDisconnected, DeviceError, DeviceTimeout, LimitError

log = logging.getLogger(__name__)

GRBL_ERRORS = {
    1: "G-code words consist of a letter and a value",
    2: "bad number format",
    3: "invalid $ statement",
    8: "not idle",
    9: "G-code locked out during alarm or jog state",
    15: "travel exceeded",
    20: "unsupported or invalid g-code command",
}
GRBL_ALARMS = {
    1: "hard limit triggered",
    2: "soft limit: motion target exceeds machine travel",
    3: "reset while in motion; position lost",
    4: "probe fail",
    8: "homing fail",
    9: "homing fail: could not find limit switch",
}
_STATUS = re.compile(r"<([A-Za-z]+)(?::\d+)?\|MPos:([-0-9.]+),")


class _Reset(Exception):
    pass


@dataclass(frozen=True)
class GrblStatus:
    state: str
    position_deg: float


class GrblTurntable:
    """GRBL turntable on an injected pyserial-like transport (see the module docstring)."""

    def __init__(
        self,
        transport: Any,
        config: TurntableConfig | None = None,
        *,
        clock: Any = None,
        reopen: Any = None,
        port: str = "?",
        poll_s: float = 0.05,
    ) -> None:
        from rig.devices.link import _MonotonicClock

        self.transport = transport
        self.config = config or TurntableConfig(dialect="grbl")
        self.clock = clock or _MonotonicClock()
        self.reopen = reopen
        self.port = port
        self.poll_s = poll_s
        self.name = "turntable"
        self.idle_hooks: list[Any] = []
        self.identity: Identity | None = None
        self._homed = False
        self._stop_requested = False
        self._where: float | None = None  # the last angle this host established (deg)
        self._pending: float | None = None  # the target of the move in progress
        self._lines: list[str] = []
        self._buf = bytearray()
        self._wlock = threading.Lock()
        self.resets_seen = 0

    @classmethod
    def from_url(cls, url: str, config: TurntableConfig | None = None) -> GrblTurntable:
        cfg = config or TurntableConfig(dialect="grbl")

        def opener() -> Any:
            try:
                return serial.serial_for_url(
                    url, baudrate=cfg.baudrate, timeout=0.1, exclusive=True
                )
            except (serial.SerialException, OSError, ValueError) as exc:
                raise DeviceDisconnected(f"turntable: cannot open port {url!r} ({exc})") from None

        return cls(opener(), cfg, reopen=opener, port=url)

    # -- setup ---------------------------------------------------------------------------
    def connect(self) -> Identity:
        """Wake the board, check it is GRBL 1.1, set speed and acceleration."""
        try:
            return self._connect()
        except _Reset:  # the banner of the reset that opening the port caused
            return self._connect()

    def _connect(self) -> Identity:
        self._write(b"\r\n\r\n")
        self._drain(0.3)
        info = self._command("$I")
        ver = next((x for x in info if x.startswith("[VER:")), None)
        if ver is None:
            raise DeviceError(f"{self.name}: {self.port} did not answer $I like GRBL ({info!r})")
        fields = ver[5:-1].split(":")
        version = fields[0]
        if not version.startswith("1.1"):
            raise DeviceError(
                f"{self.name}: {self.port} runs GRBL {version!r}; this host supports GRBL 1.1"
            )
        serial_number = fields[1] if len(fields) > 1 and fields[1] else "-"
        self.identity = Identity("grbl", "grbl-1.1", version, serial_number)
        self._command(f"$110={self.config.speed_deg_s * 60:.3f}")
        self._command(f"$120={self.config.accel_deg_s2:.3f}")
        return self.identity

    # -- Rotator -------------------------------------------------------------------------
    def home(self) -> None:
        """``$H`` (blocks until the homing cycle ends); clears an alarm."""
        self._stop_requested = False
        self._where = None
        self._once_more(lambda: self._command("$H", timeout_s=self._travel_s(360.0) + 10.0))
        self._homed = True
        self._where = self.config.home_deg

    def move_to(self, angle_deg: float) -> float:
        c = self.config
        if not math.isfinite(angle_deg) or not c.min_deg <= angle_deg <= c.max_deg:
            raise LimitError(
                f"{self.name}: {angle_deg:g} deg is outside the limits "
                f"[{c.min_deg:g}, {c.max_deg:g}] deg"
            )
        self._stop_requested = False
        self._pending = float(angle_deg)
        try:
            return self._move_with_recovery(float(angle_deg))
        finally:
            self._pending = None

    def _move_with_recovery(self, target: float) -> float:
        for attempt in range(2):
            try:
                reached = self._move(target)
                self._where = reached
                return reached
            except _Reset:
                self.resets_seen += 1
                if attempt:
                    raise DeviceError(f"{self.name}: board reset twice during one move") from None
                log.warning("%s: board reset during a move: re-homing and moving again", self.name)
                self._recover()
        raise AssertionError("unreachable")

    def _move(self, target: float) -> float:
        self._command(f"G90 G1 X{target:.3f} F{self.config.speed_deg_s * 60:.1f}")
        deadline = (
            self.clock.now() + self._travel_s(abs(self.config.max_deg - self.config.min_deg)) + 5
        )
        while True:
            st = self._status()
            if st.state == "Idle":
                if abs(st.position_deg - target) > self.config.tolerance_deg:
                    raise DeviceError(
                        f"{self.name}: asked for {target:g} deg, GRBL reports {st.position_deg:g}"
                    )
                return st.position_deg
            if st.state == "Hold":
                if self._stop_requested:
                    self._write(b"\x18")  # flush the planner; in hold, position is kept
                    self._expect_banner()
                    raise Stopped(f"{self.name}: stopped at {st.position_deg:g} deg", None)
            if st.state == "Alarm":
                raise DeviceAlarm(f"{self.name}: GRBL is in alarm at {st.position_deg:g} deg")
            if self.clock.now() > deadline:
                raise DeviceTimeout(f"{self.name}: move to {target:g} deg did not finish")
            for hook in self.idle_hooks:
                hook()
            self.clock.sleep(self.poll_s)

    def position(self) -> float:
        return self._once_more(self._status).position_deg

    def status(self):
        """State (IDLE / MOVING / HOLD / HOMING / ALARM), position (deg), homed."""
        from rig.devices.turntable import TurntableStatus

        st = self._once_more(self._status)
        state = {"Idle": "IDLE", "Run": "MOVING", "Hold": "HOLD", "Home": "HOMING"}.get(
            st.state, st.state.upper()
        )
        return TurntableStatus(state, st.position_deg, self._homed and state != "ALARM")

    def stop(self) -> None:
        """Feed hold (``!``) now; a running `move_to` then resets the planner and raises."""
        self._stop_requested = True
        self._write(b"!")

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()
            self.transport = None

    # -- wire ----------------------------------------------------------------------------
    def _write(self, data: bytes) -> None:
        log.debug("%s > %r", self.name, data)
        with self._wlock:
            if self.transport is None:
                raise DeviceDisconnected(f"{self.name}: the port is closed")
            try:
                self.transport.write(data)
            except (serial.SerialException, OSError) as exc:
                self._reconnect(exc)
                raise _Reset() from None

    def _readline(self, deadline: float) -> str | None:
        while not self._lines:
            remaining = deadline - self.clock.now()
            if remaining <= 0:
                return None
            try:
                self.transport.timeout = min(remaining, 0.2)
                data = self.transport.read_until(b"\n", 512)
            except (serial.SerialException, OSError) as exc:
                self._reconnect(exc)
                raise _Reset() from None
            if data:
                log.debug("%s < %r", self.name, data)
            self._buf += data
            while b"\n" in self._buf:
                raw, _, rest = bytes(self._buf).partition(b"\n")
                self._buf = bytearray(rest)
                text = raw.decode("ascii", errors="replace").strip()
                if text:
                    self._lines.append(text)
        return self._lines.pop(0)

    def _check_line(self, line: str) -> None:
        if line.startswith("ALARM:"):
            code = int(line[6:]) if line[6:].isdigit() else -1
            raise DeviceAlarm(
                f"{self.name}: GRBL {line} ({GRBL_ALARMS.get(code, 'unknown alarm')}); "
                "motion is locked until it is homed (rig turntable home)"
            )
        if line.startswith("Grbl "):
            raise _Reset()

    def _command(self, line: str, timeout_s: float | None = None) -> list[str]:
        """Send one line; return the lines before its ``ok``. Raises on ``error:N``."""
        self._write(line.encode("ascii") + b"\n")
        deadline = self.clock.now() + (timeout_s or self.config.timeout_s)
        info: list[str] = []
        while True:
            got = self._readline(deadline)
            if got is None:
                raise DeviceTimeout(f"{self.name}: no reply to {line!r} on {self.port}")
            if got == "ok":
                return info
            if got.startswith("error:"):
                code = int(got[6:]) if got[6:].isdigit() else -1
                if code == 9:
                    raise DeviceAlarm(
                        f"{self.name}: {line!r} refused: GRBL is in alarm; home it first "
                        "(rig turntable home)"
                    )
                raise DeviceError(
                    f"{self.name}: {line!r} refused: {got} ({GRBL_ERRORS.get(code, 'unknown')})"
                )
            self._check_line(got)
            if not got.startswith("<"):
                info.append(got)

    def _status(self) -> GrblStatus:
        self._write(b"?")
        deadline = self.clock.now() + self.config.timeout_s
        while True:
            got = self._readline(deadline)
            if got is None:
                raise DeviceTimeout(f"{self.name}: no status report from {self.port}")
            self._check_line(got)
            m = _STATUS.match(got)
            if m:
                return GrblStatus(m.group(1), float(m.group(2)))

    def _drain(self, seconds: float) -> None:
        deadline = self.clock.now() + seconds
        while self._readline(deadline) is not None:
            pass

    def _expect_banner(self) -> None:
        deadline = self.clock.now() + 3.0
        while True:
            got = self._readline(deadline)
            if got is None or got.startswith("Grbl "):
                return

    def _reconnect(self, cause: BaseException) -> None:
        if self.reopen is None:
            raise DeviceDisconnected(f"{self.name}: port {self.port} went away ({cause})")
        try:
            self.transport.close()
        except (serial.SerialException, OSError, AttributeError):
            pass
        deadline = self.clock.now() + 10.0
        while True:
            try:
                self.transport = self.reopen()
                break
            except (serial.SerialException, OSError, DeviceDisconnected) as exc:
                if self.clock.now() >= deadline:
                    raise DeviceDisconnected(
                        f"{self.name}: {self.port} did not come back ({exc})"
                    ) from None
                self.clock.sleep(0.1)
        self._buf.clear()
        self._lines.clear()

    def _once_more(self, action: Any) -> Any:
        """Run ``action``; if the board reset meanwhile, recover and run it once more (for
        actions that are safe to repeat: homing and queries)."""
        try:
            return action()
        except _Reset:
            self.resets_seen += 1
            log.warning("%s: the board reset: re-handshaking", self.name)
        try:
            self._recover()
            return action()
        except _Reset:
            raise DeviceError(f"{self.name}: the board keeps resetting") from None

    def _recover(self) -> None:
        self._drain(0.5)  # the rest of the banner; the board may still be booting
        self.connect()
        if self._homed:
            self._command("$H", timeout_s=self._travel_s(360.0) + 10.0)
            back = self._where
            if self._pending is None and back is not None and back != self.config.home_deg:
                self._move(back)  # back where this host had put it

    def _travel_s(self, distance_deg: float) -> float:
        v, a = self.config.speed_deg_s, self.config.accel_deg_s2
        return distance_deg / v + 2 * v / a


__all__ = ["GRBL_ALARMS", "GRBL_ERRORS", "GrblStatus", "GrblTurntable"]
