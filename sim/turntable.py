"""A simulated turntable: finite speed and acceleration, homing, limits, stall, in two dialects.

`SimTurntable` is the physics (`sim.motion.Motion`, a trapezoidal velocity profile on the table's
angle, shared with `sim.grbl` without an import circle) plus the
firmware that speaks either the rig protocol (docs/protocol.md) or GRBL 1.1h (`sim.grbl.SimGrbl`:
G-code, ``ok`` / ``error:N``, ``ALARM:N``, ``$`` settings, homing, realtime ``?`` ``!`` ``~`` 0x18,
as GRBL's source and wiki specify). Host it on a port with `sim.serial_sim` to drive it over
serial, or (rig dialect) call its `Rotator` methods (`home`, `move_to`, `position`, `stop`)
directly for an instant in-process stand-in.

What the simulated camera reads: ``angle_deg`` (float, the PHYSICAL angle of the table in degrees
right now; after a reboot the firmware's count may differ until it re-homes, the table does not).
Faults: `inject_stall`, `inject_alarm`, `reboot` (mid-move: the table stops where it is). In the
GRBL dialect a stall goes unnoticed by the firmware (GRBL has no encoder) and an injected alarm
is a hard limit (ALARM:1).
"""

from __future__ import annotations

import logging
import math

from rig.devices import protocol
from rig.devices.protocol import Frame
from rig.errors import DeviceAlarm, DeviceError, LimitError
from sim import grbl
from sim.clock import Clock
from sim.device import Reply, SimDevice
from sim.motion import Motion

log = logging.getLogger(__name__)

GRBL_BANNER = grbl.BANNER
GRBL_VERSION = grbl.VERSION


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
        boot_s: float | None = None,
        start_deg: float = 37.0,
        grbl_settings: dict[int, float] | None = None,
        grbl_options: dict[str, object] | None = None,
    ) -> None:
        """``boot_s``: silence after power-up (default 0.2 s; GRBL 1.0 s, the boot loader).
        ``grbl_settings`` override `sim.grbl.DEFAULTS` (``{20: 1, 130: 358.0}``);
        ``grbl_options`` go to `sim.grbl.SimGrbl` (``switch_deg``, ``homing_cycles``,
        ``single_axis_commands``)."""
        if dialect not in ("rig", "grbl"):
            raise ValueError(f"sim turntable: dialect {dialect!r} is not rig or grbl")
        self.dialect = dialect
        self.min_deg, self.max_deg = min_deg, max_deg
        self.speed_deg_s, self.accel_deg_s2 = speed_deg_s, accel_deg_s2
        self.max_speed_deg_s = max_speed_deg_s
        self.home_deg = home_deg
        self._physical = start_deg
        self._offset = start_deg  # firmware count = physical - offset
        self._homed = False
        self.state = "IDLE"
        self._motion: Motion | None = None
        self._motion_seq: int | None = None
        self._homing = False
        self._last_done: tuple[int, bytes] | None = None
        self._stall_fraction: float | None = None
        self._alarm_code: str | None = None
        self.last_estop_at: float | None = None
        """Clock time the last ESTOP byte arrived (s); the soak measures stop latency with it."""
        self.moves_started = 0
        """Moves the firmware began (homing included); the soak checks relative moves with it."""
        self.last_moveby_from: float | None = None
        """The physical angle (deg) where the last relative move (MOVEBY) began."""
        self.grbl: grbl.SimGrbl | None = None
        if boot_s is None:
            boot_s = 1.0 if dialect == "grbl" else 0.2
        if dialect == "grbl":
            self.clock, self.serial_number = clock, serial_number
            self.grbl = grbl.SimGrbl(self, settings=grbl_settings, **(grbl_options or {}))
        super().__init__(clock, serial_number=serial_number, boot_s=boot_s)

    # -- physics -------------------------------------------------------------------------
    @property
    def homed(self) -> bool:
        """The firmware holds a homed position (no reset, power loss or alarm since)."""
        return self.grbl.homed if self.grbl is not None else self._homed

    @homed.setter
    def homed(self, value: bool) -> None:
        self._homed = value

    @property
    def angle_deg(self) -> float:
        """The table's physical angle now (deg)."""
        self.update()
        return self._physical_now()

    def _physical_now(self) -> float:
        if self.grbl is not None:
            return self.grbl.physical_now()
        if self._motion is not None:
            return self._motion.at(self.clock.now())
        return self._physical

    @property
    def firmware_deg(self) -> float:
        """The angle the firmware believes (deg): physical minus the unhomed offset (GRBL: its
        machine position mapped to the table angle the way a homed host maps it)."""
        if self.grbl is not None:
            self.update()
            return self.home_deg + self.grbl.mpos_now() - self.grbl._homed_mpos()
        return self.angle_deg - self._offset

    @property
    def moving(self) -> bool:
        self.update()
        if self.grbl is not None:
            return self.grbl.moving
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
        if self.grbl is not None:
            if not self.booting:
                self.grbl.update()
            return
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
        if self.grbl is not None:
            times += [t for t in (self.grbl.next_event_time(),) if t is not None]
        elif self._motion is not None:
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
        if self.grbl is not None:
            self.grbl.hard_limit()
            return
        self.update()
        self._halt()
        self._raise_alarm(code)

    def _raise_alarm(self, code: str) -> None:
        self.state = "ALARM"
        self.homed = False
        self._alarm_code = code
        self.send(None, protocol.ALARM, code, self._fmt(self.firmware_deg_now()))

    def firmware_deg_now(self) -> float:
        return self._physical_now() - self._offset

    def on_reboot(self) -> None:
        self._stall_fraction = None
        if self.grbl is not None:  # power lost: the table stops where it is
            self.grbl.update()
            self._physical = self.grbl.physical_now()
            self.grbl._power_up()
            return
        self._halt()
        self._offset = self._physical
        self.homed = False
        self.state = "IDLE"
        self._alarm_code = None
        self._last_done = None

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
            if word == "MOVEBY":
                self.last_moveby_from = self._physical_now()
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
        if self.grbl is None:
            super().on_booted()
            return
        self._out += self.grbl.boot_output()

    def receive(self, data: bytes) -> None:
        if self.grbl is None:
            super().receive(data)
            return
        self.update()
        if self.booting:
            return  # the boot loader: bytes are lost
        self.grbl.receive(data)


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
