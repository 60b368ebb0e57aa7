"""A simulated turntable: finite speed and acceleration, homing, limits, stall, in two dialects.

`SimTurntable` is the physics (a trapezoidal velocity profile on the table's angle) plus the
firmware that speaks either the rig protocol (docs/protocol.md) or GRBL 1.1 (G-code, ``ok`` /
``error:N``, ``ALARM:N``, ``$H``, realtime ``?``, ``!``, ``~``, 0x18). Host it on a port with
`sim.serial_sim` to drive it over serial, or call its `Rotator` methods (`home`, `move_to`,
`position`, `stop`) directly for an instant in-process stand-in.

What the simulated camera reads: ``angle_deg`` (float, the PHYSICAL angle of the table in degrees
right now; after a reboot the firmware's count may differ until it re-homes, the table does not).
Faults: `inject_stall`, `inject_alarm`, `reboot` (mid-move: the table stops where it is).
"""

from __future__ import annotations

import logging
import math
import re
from dataclasses import dataclass

from rig.devices import protocol
from rig.devices.protocol import Frame
from rig.errors import DeviceAlarm, DeviceError, LimitError
from sim.clock import Clock
from sim.device import Reply, SimDevice

log = logging.getLogger(__name__)

GRBL_BANNER = b"\r\nGrbl 1.1h ['$' for help]\r\n"
GRBL_VERSION = "1.1h.20190825"


@dataclass(frozen=True)
class Motion:
    """A trapezoidal move from ``p0`` to ``p1`` (deg) starting at ``t0`` (s), peak speed ``v``
    (deg/s) and acceleration ``a`` (deg/s^2); triangular when the move is too short to cruise."""

    t0: float
    p0: float
    p1: float
    v: float
    a: float

    @property
    def _ramp(self) -> tuple[float, float, float]:
        d = abs(self.p1 - self.p0)
        if d <= self.v * self.v / self.a:  # never reaches v: triangle
            ta = math.sqrt(d / self.a)
            return ta, 0.0, self.a * ta
        ta = self.v / self.a
        return ta, (d - self.v * ta) / self.v, self.v

    @property
    def duration(self) -> float:
        ta, tc, _ = self._ramp
        return 2 * ta + tc

    @property
    def end(self) -> float:
        return self.t0 + self.duration

    def at(self, t: float) -> float:
        """Angle (deg) at time ``t`` (s)."""
        ta, tc, vp = self._ramp
        s = min(max(t - self.t0, 0.0), 2 * ta + tc)
        if s < ta:
            x = 0.5 * self.a * s * s
        elif s < ta + tc:
            x = 0.5 * self.a * ta * ta + vp * (s - ta)
        else:
            r = 2 * ta + tc - s
            x = abs(self.p1 - self.p0) - 0.5 * self.a * r * r
        return self.p0 + math.copysign(x, self.p1 - self.p0)


class SimTurntable(SimDevice):
    """The simulated turntable (see the module docstring). Angles in deg, times in s."""

    model = "rig-turntable"

    def __init__(
        self,
        clock: Clock,
        *,
        dialect: str = "rig",
        min_deg: float = -180.0,
        max_deg: float = 180.0,
        speed_deg_s: float = 90.0,
        accel_deg_s2: float = 180.0,
        home_deg: float = 0.0,
        max_speed_deg_s: float = 720.0,
        serial_number: str = "TT0001",
        boot_s: float = 0.2,
        start_deg: float = 37.0,
    ) -> None:
        if dialect not in ("rig", "grbl"):
            raise ValueError(f"sim turntable: dialect {dialect!r} is not rig or grbl")
        self.dialect = dialect
        self.min_deg, self.max_deg = min_deg, max_deg
        self.speed_deg_s, self.accel_deg_s2 = speed_deg_s, accel_deg_s2
        self.max_speed_deg_s = max_speed_deg_s
        self.home_deg = home_deg
        self._physical = start_deg
        self._offset = start_deg  # firmware count = physical - offset
        self.homed = False
        self.state = "IDLE"
        self._motion: Motion | None = None
        self._motion_seq: int | None = None
        self._homing = False
        self._last_done: tuple[int, bytes] | None = None
        self._stall_fraction: float | None = None
        self._alarm_code: str | None = None
        # GRBL
        self._grbl_line = bytearray()
        self._grbl_queue: list[float] = []
        self._grbl_waiting: list[str] = []  # deferred "ok"s: "home" or "dwell"
        self._grbl_relative = False
        self._grbl_hold_target: float | None = None
        self.last_estop_at: float | None = None
        """Clock time the last ESTOP byte arrived (s); the soak measures stop latency with it."""
        self.moves_started = 0
        """Moves the firmware began (homing included); the soak checks relative moves with it."""
        super().__init__(clock, serial_number=serial_number, boot_s=boot_s)
        if dialect == "grbl":  # GRBL with homing enabled ($22=1) boots locked
            self.state, self._alarm_code = "ALARM", "HOMING"

    # -- physics -------------------------------------------------------------------------
    @property
    def angle_deg(self) -> float:
        """The table's physical angle now (deg)."""
        self.update()
        return self._physical_now()

    def _physical_now(self) -> float:
        if self._motion is not None:
            return self._motion.at(self.clock.now())
        return self._physical

    @property
    def firmware_deg(self) -> float:
        """The angle the firmware believes (deg): physical minus the unhomed offset."""
        return self.angle_deg - self._offset

    @property
    def moving(self) -> bool:
        self.update()
        return self._motion is not None

    def _start(self, target_fw: float, seq: int | None, *, homing: bool = False) -> None:
        now = self.clock.now()
        p0 = self._physical_now()
        p1 = target_fw + (0.0 if homing else self._offset)
        self._motion = Motion(now, p0, p1, self.speed_deg_s, self.accel_deg_s2)
        self._motion_seq = seq
        self._homing = homing
        self.state = "HOMING" if homing else "MOVING"
        self.moves_started += 1

    def _halt(self) -> None:
        self._physical = self._physical_now()
        self._motion = None
        self._homing = False

    def update(self) -> None:
        super().update()
        m = self._motion
        if m is None:
            return
        now = self.clock.now()
        if self._stall_fraction is not None and not self._homing:
            t_stall = m.t0 + self._stall_fraction * m.duration
            if now >= t_stall:
                self._stall_fraction = None
                self._physical = m.at(t_stall)
                self._motion = None
                self._raise_alarm("STALL")
                return
        if now >= m.end:
            self._physical = m.p1
            self._motion = None
            if self._homing:
                self._homing = False
                self.homed = True
                self._offset = 0.0
                self._alarm_code = None
            self.state = "IDLE"
            self._finished()

    def next_event_time(self) -> float | None:
        times = [t for t in (super().next_event_time(),) if t is not None]
        if self._motion is not None:
            times.append(self._motion.end)
            if self._stall_fraction is not None:
                times.append(self._motion.t0 + self._stall_fraction * self._motion.duration)
        return min(times) if times else None

    # -- faults --------------------------------------------------------------------------
    def inject_stall(self, fraction: float = 0.5) -> None:
        """The next move (not homing) stalls after ``fraction`` of its duration: ALARM."""
        self._stall_fraction = fraction

    def inject_alarm(self, code: str = "LIMIT") -> None:
        """An unprompted alarm now (a limit switch hit): motion stops, locked until homed."""
        self.update()
        self._halt()
        self._raise_alarm(code)

    def _raise_alarm(self, code: str) -> None:
        self.state = "ALARM"
        self.homed = False
        self._alarm_code = code
        self._grbl_queue.clear()
        if self.dialect == "rig":
            self.send(None, protocol.ALARM, code, self._fmt(self.firmware_deg_now()))
        else:
            number = {"LIMIT": 1, "STALL": 1, "SOFTLIMIT": 2, "RESET": 3}.get(code, 1)
            self._out += f"ALARM:{number}\r\n".encode()
            self._grbl_waiting.clear()

    def firmware_deg_now(self) -> float:
        return self._physical_now() - self._offset

    def on_reboot(self) -> None:
        self._halt()
        self._offset = self._physical
        self.homed = False
        self.state = "IDLE" if self.dialect == "rig" else "ALARM"
        self._alarm_code = None if self.dialect == "rig" else "HOMING"
        self._last_done = None
        self._stall_fraction = None
        self._grbl_line.clear()
        self._grbl_queue.clear()
        self._grbl_waiting.clear()
        self._grbl_relative = False
        self._grbl_hold_target = None

    @staticmethod
    def _fmt(x: float) -> str:
        return f"{x:.3f}"

    # -- Rotator role, directly (no serial) ----------------------------------------------
    def home(self) -> None:
        """Home now and wait until done (clock time)."""
        self.update()
        self._start(self.home_deg, None, homing=True)
        self._wait()

    def move_to(self, angle_deg: float) -> float:
        """Absolute move in deg; waits (clock time) and returns the angle reached."""
        self.update()
        if not self.min_deg <= angle_deg <= self.max_deg:
            raise LimitError(
                f"sim turntable: {angle_deg:g} deg is outside the limits "
                f"[{self.min_deg:g}, {self.max_deg:g}] deg"
            )
        if self.state == "ALARM":
            raise DeviceAlarm(f"sim turntable: in alarm {self._alarm_code}; home it first")
        if not self.homed:
            raise DeviceError("sim turntable: not homed; home it before moving")
        self._start(angle_deg, None)
        self._wait()
        if self.state == "ALARM":
            raise DeviceAlarm(f"sim turntable: alarm {self._alarm_code} during the move")
        return self.firmware_deg

    def position(self) -> float:
        return self.firmware_deg

    def stop(self) -> None:
        self.update()
        self._halt()
        self.state = "IDLE"

    def _wait(self) -> None:
        while self._motion is not None:
            self.clock.sleep(max(self._motion.end - self.clock.now(), 1e-6))
            self.update()

    # -- rig dialect ---------------------------------------------------------------------
    def _finished(self) -> None:
        if self.dialect == "grbl":
            self._grbl_next()
            return
        seq = self._motion_seq
        if seq is not None:
            line = self.line(seq, protocol.DONE, self._fmt(self.firmware_deg_now()))
            self._last_done = (seq, line)
            self._out += line

    def emergency_stop(self) -> None:
        self.last_estop_at = self.clock.now()
        self.update()
        was_moving = self._motion is not None
        self._halt()
        if self.state in ("MOVING", "HOMING"):
            self.state = "IDLE"
        if was_moving and self._motion_seq is not None:
            self._last_done = (
                self._motion_seq,
                self.line(
                    self._motion_seq, protocol.ERR, "STOPPED", self._fmt(self.firmware_deg_now())
                ),
            )
        self.send(None, protocol.STOPPED, self._fmt(self.firmware_deg_now()))

    def execute(self, frame: Frame) -> Reply:
        seq, word, args = frame.seq, frame.word, frame.args
        assert seq is not None
        err = lambda *a: self.constant(self.line(seq, protocol.ERR, *a))  # noqa: E731
        ok = lambda *a: self.constant(self.line(seq, protocol.OK, *a))  # noqa: E731
        if word == "STATUS":
            homed = "1" if self.homed else "0"
            return ok(self.state, self._fmt(self.firmware_deg_now()), homed)
        if word == "POS?":
            return ok(self._fmt(self.firmware_deg_now()))
        if word == "LIMITS?":
            return ok(self._fmt(self.min_deg), self._fmt(self.max_deg))
        if word == "SPEED":
            nums = _numbers(args, 2)
            if nums is None:
                return err("ARGS", "SPEED_DEG_S", "ACCEL_DEG_S2")
            v, a = nums
            if not (0 < v <= self.max_speed_deg_s and a > 0):
                return err("RANGE", "0", self._fmt(self.max_speed_deg_s))
            self.speed_deg_s, self.accel_deg_s2 = v, a
            return ok(self._fmt(v), self._fmt(a))
        if word == "STOP":
            self.emergency_stop()
            return ok(self._fmt(self.firmware_deg_now()))
        if word in ("HOME", "MOVE", "MOVEBY"):
            if self._motion is not None:
                return err("MOVING")
            if word == "HOME":
                self._start(self.home_deg, seq, homing=True)
                return self._busy_reply(seq)
            nums = _numbers(args, 1)
            if nums is None:
                return err("ARGS", "DEG")
            if self.state == "ALARM":
                return err("ALARM", self._alarm_code or "?")
            if not self.homed:
                return err("NOTHOMED")
            target = nums[0] if word == "MOVE" else self.firmware_deg_now() + nums[0]
            if not self.min_deg <= target <= self.max_deg:
                return err("LIMIT", self._fmt(self.min_deg), self._fmt(self.max_deg))
            self._start(target, seq)
            return self._busy_reply(seq)
        return super().execute(frame)

    def _busy_reply(self, seq: int) -> Reply:
        def reply() -> list[bytes]:
            if self._motion is not None and self._motion_seq == seq:
                return [self.line(seq, protocol.BUSY)]
            if self._last_done is not None and self._last_done[0] == seq:
                return [self._last_done[1]]
            return [self.line(seq, protocol.ERR, "STATE", self.state)]

        return reply

    # -- GRBL dialect --------------------------------------------------------------------
    def on_booted(self) -> None:
        if self.dialect == "rig":
            super().on_booted()
            return
        self._out += GRBL_BANNER
        if not self.homed:
            self._out += b"[MSG:'$H'|'$X' to unlock]\r\n"

    def receive(self, data: bytes) -> None:
        if self.dialect == "rig":
            super().receive(data)
            return
        self.update()
        if self.booting:
            return
        for b in data:
            ch = bytes([b])
            if ch == b"?":
                self._out += self._grbl_status().encode()
            elif ch == b"!":
                self._grbl_hold()
            elif ch == b"~":
                self._grbl_resume()
            elif ch == b"\x18":
                self._grbl_reset()
            elif ch == b"\n":
                line = self._grbl_line.decode("ascii", errors="replace")
                self._grbl_line.clear()
                self._grbl_execute(line)
            elif ch != b"\r":
                self._grbl_line += ch

    def _grbl_status(self) -> str:
        self.update()
        if self.state == "ALARM":
            st = "Alarm"
        elif self._grbl_hold_target is not None:
            st = "Hold:0"
        elif self._homing:
            st = "Home"
        elif self._motion is not None:
            st = "Run"
        else:
            st = "Idle"
        return f"<{st}|MPos:{self.firmware_deg_now():.3f},0.000,0.000|FS:0,0>\r\n"

    def _grbl_hold(self) -> None:
        self.update()
        if self._motion is not None and not self._homing:
            self._grbl_hold_target = self._motion.p1 - self._offset
            self._halt()
            self.state = "HOLD"

    def _grbl_resume(self) -> None:
        if self._grbl_hold_target is not None:
            target, self._grbl_hold_target = self._grbl_hold_target, None
            self._start(target, None)

    def _grbl_reset(self) -> None:
        self.update()
        in_motion = self._motion is not None
        self._halt()
        self._grbl_queue.clear()
        self._grbl_waiting.clear()
        self._grbl_line.clear()
        self._grbl_hold_target = None
        if in_motion:
            self._raise_alarm("RESET")
        elif self.state != "ALARM":
            self.state = "IDLE"
        self._out += GRBL_BANNER
        if self.state == "ALARM":
            self._out += b"[MSG:'$H'|'$X' to unlock]\r\n"

    def _grbl_execute(self, raw: str) -> None:
        line = raw.strip().upper().replace(" ", "")
        ok, out = b"ok\r\n", self._out
        if not line:
            out += ok
        elif line == "$H":
            if self._motion is not None:
                out += b"error:8\r\n"
                return
            self._start(self.home_deg, None, homing=True)
            self._grbl_waiting.append("home")
        elif line == "$X":
            if self.state == "ALARM":
                self.state = "IDLE"
                self._alarm_code = None
                out += b"[MSG:Caution: Unlocked]\r\n"
            out += ok
        elif line == "$I":
            out += f"[VER:{GRBL_VERSION}:{self.serial_number}]\r\n[OPT:V,15,128]\r\n".encode()
            out += ok
        elif line == "$$":
            out += (
                f"$20=1\r\n$22=1\r\n$110={self.speed_deg_s * 60:.3f}\r\n"
                f"$120={self.accel_deg_s2:.3f}\r\n$130={self.max_deg:.3f}\r\n"
            ).encode()
            out += ok
        elif m := re.fullmatch(r"\$(\d+)=([-+0-9.]+)", line):
            key, value = int(m.group(1)), _float(m.group(2))
            if value is None:
                out += b"error:2\r\n"
                return
            if key == 110 and value > 0:
                self.speed_deg_s = min(value / 60.0, self.max_speed_deg_s)
            elif key == 120 and value > 0:
                self.accel_deg_s2 = value
            out += ok
        elif line.startswith("$"):
            out += b"error:3\r\n"
        else:
            self._grbl_gcode(line)

    def _grbl_gcode(self, line: str) -> None:
        words = re.findall(r"([A-Z])([-+]?[0-9]*\.?[0-9]+)", line)
        if "".join(a + b for a, b in words) != line:
            self._out += b"error:20\r\n"
            return
        if self.state == "ALARM":
            self._out += b"error:9\r\n"
            return
        target = None
        dwell = False
        for letter, value in words:
            v = float(value)
            if letter == "G" and v == 90:
                self._grbl_relative = False
            elif letter == "G" and v == 91:
                self._grbl_relative = True
            elif letter == "G" and v == 4:
                dwell = True
            elif letter in "GP" or (letter == "F" and v > 0):
                if letter == "F":
                    self.speed_deg_s = min(v / 60.0, self.max_speed_deg_s)
            elif letter == "X":
                target = v
            else:
                self._out += b"error:20\r\n"
                return
        if target is not None:
            last = self._grbl_queue[-1] if self._grbl_queue else None
            base = (
                last
                if last is not None
                else (self._motion.p1 - self._offset if self._motion else self.firmware_deg_now())
            )
            absolute = base + target if self._grbl_relative else target
            if self.homed and not self.min_deg <= absolute <= self.max_deg:
                self._raise_alarm("SOFTLIMIT")
                return
            self._grbl_queue.append(absolute)
            self._out += b"ok\r\n"
            if self._motion is None and self._grbl_hold_target is None:
                self._grbl_next()
        elif dwell:
            if self._motion is None and not self._grbl_queue:
                self._out += b"ok\r\n"
            else:
                self._grbl_waiting.append("dwell")
        else:
            self._out += b"ok\r\n"

    def _grbl_next(self) -> None:
        if self._grbl_waiting and self._grbl_waiting[0] == "home":
            self._grbl_waiting.pop(0)
            self.state = "IDLE"
            self._out += b"ok\r\n"
        if self._grbl_queue:
            self._start(self._grbl_queue.pop(0), None)
            return
        self.state = "IDLE"
        while self._grbl_waiting and self._grbl_waiting[0] == "dwell":
            self._grbl_waiting.pop(0)
            self._out += b"ok\r\n"


def _float(text: str) -> float | None:
    try:
        v = float(text)
    except ValueError:
        return None
    return v if math.isfinite(v) else None


def _numbers(args: tuple[str, ...], n: int) -> list[float] | None:
    if len(args) != n:
        return None
    out = [_float(a) for a in args]
    return None if any(v is None for v in out) else out  # type: ignore[return-value]


__all__ = ["GRBL_BANNER", "GRBL_VERSION", "Motion", "SimTurntable"]
