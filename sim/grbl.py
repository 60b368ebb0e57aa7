"""The firmware of a simulated GRBL 1.1h turntable: one axis (X, in degrees) behind G-code.

`SimGrbl` is what `sim.turntable.SimTurntable` runs in the ``grbl`` dialect. It copies the
behaviour of GRBL 1.1h as its source code (github.com/gnea/grbl, v1.1h.20190830: grbl/protocol.c,
report.c, limits.c, motion_control.c, system.c, planner.c, config.h) and its documents
(doc/markdown/interface.md, settings.md, commands.md, doc/csv/error_codes_en_US.csv,
alarm_codes_en_US.csv) say. The awkward parts a host must survive are all here:

- serial: a 128-byte receive buffer (serial.c RX_BUFFER_SIZE; bytes beyond it are lost); one
  ``ok`` / ``error:N`` per line (protocol.c protocol_main_loop), in order; lines wait in the
  buffer while the main loop is busy (homing, a hold, a full 15-block planner, a dwell, a critical
  alarm); realtime bytes ``?`` ``!`` ``~`` 0x18 act at once, never enter the buffer.
- power-up: silent for ``boot_s`` (the Arduino boot loader, ~1 s; bytes sent then are lost),
  then ``\\r\\nGrbl 1.1h ['$' for help]\\r\\n`` and, with homing enabled (HOMING_INIT_LOCK),
  ``[MSG:'$H'|'$X' to unlock]`` in Alarm. Machine position 0 wherever the table is.
- status (report.c report_realtime_status): ``<Idle|MPos:x,y,z|FS:f,s>``; ``Hold:1`` while a feed
  hold decelerates, ``Hold:0`` once stopped; ``WPos`` instead of ``MPos`` when bit 0 of ``$10`` is
  clear, ``|Bf:15,128`` with bit 1; ``|WCO:`` on the first report and then every 10 (idle) / 30
  (busy) reports or after an offset changed; ``|Ov:<feed>,100,100`` on the report after, then
  every 10 (idle) / 20 (busy) reports, and on the next report after an override changed; values
  in inches (4 decimals) with ``$13=1`` (report.c printFloat_CoordValue), and ``$G``'s feed in
  inch/min with 1 decimal (printFloat_RateValue). During a homing cycle a ``?`` is answered once,
  when the cycle ends (protocol_execute_realtime after limits_go_home), with state ``Home``.
- overrides (serial.c, protocol.c): the realtime bytes 0x90 (feed 100 %), 0x91 / 0x92 (+-10 %),
  0x93 / 0x94 (+-1 %), within 10..200 %; a G1 runs at F x override capped by ``$110``
  (planner.c plan_compute_profile_nominal_speed); a reset restores 100 %.
- feed hold ``!``: Run -> Hold:1 (decelerating at ``$120``) -> Hold:0; Idle -> Hold:0. In a hold the
  main loop answers no line until ``~`` (resume, only from Hold:0) or a reset. During homing
  ``!`` is ignored: limits_go_home polls only EXEC_RESET / door / cycle stop ("Only the abort
  realtime command can interrupt this process"), and system.c sets Idle after the cycle.
- soft reset 0x18 (motion_control.c mc_reset): in motion (Run, Home, Hold:1) it kills the
  steppers: ``ALARM:3`` (``ALARM:6`` while homing, EXEC_ALARM_HOMING_FAIL_RESET), the position is
  lost (here: the table coasts on by half a braking distance the step count never sees); after
  an alarm line GRBL waits 500 ms (report_alarm_message). An aborted ``$H`` line still gets its
  ``ok`` (system.c returns STATUS_OK), then the banner; an Alarm state survives the reset. A reset
  keeps the machine position (sys_position) and the G54-G59 offsets (EEPROM); it clears the
  parser state (G21 G90 G54 G94, F0), the G92 offset (gcode.c gc_init), the overrides and check
  mode.
- check mode ``$C`` (system.c): from Idle, ``[MSG:Enabled]``, state ``Check``: G-code is parsed
  and answered but never moves; ``$C`` again: ``[MSG:Disabled]`` and a soft reset.
- alarms: ALARM:1 (hard limit, `SimGrbl.hard_limit`) and ALARM:2 (soft limit: with ``$20=1`` a
  target outside machine travel -``$130``..0) print ``[MSG:Reset to continue]`` and then answer
  nothing (not even ``?``) until 0x18 (protocol.c, the critical-event loop); the line that hit the
  soft limit gets its ``ok`` after the reset. ``$X`` unlocks (``[MSG:Caution: Unlocked]``).
- ``$`` commands (system.c): ``$$`` refused (``error:8``) while running or holding; ``$#``,
  ``$I``, ``$N``, ``$H``, ``$x=val`` only in Idle or Alarm (``error:8``); ``$G`` and ``$X`` always;
  ``$H`` with ``$22=0`` -> ``error:5``; a negative setting -> ``error:4``; ``$20=1`` without
  homing -> ``error:10``. G-code in Alarm -> ``error:9``.
- homing (limits.c limits_go_home, per cycle): every axis of the cycle searches toward its switch
  (positive; negative with bit 0 of ``$23``) for up to 1.5 x the largest ``$13x`` of the cycle
  at ``$25`` capped by the smallest ``$11x`` of the cycle (plan_buffer_line limits each axis to
  its max rate; the sqrt(n) of the vector rate cancels) with the smallest ``$12x``; pull off
  ``$27``, locate at ``$24`` within 5 x ``$27``, pull off again, ``$26`` ms debounce after each;
  then MPos = -``$27`` (or -``$130`` + ``$27`` with ``$23``). A cycle ends only when every axis in
  it found its switch: on this one-switch table a cycle with Y or Z searches to its end:
  ``ALARM:9`` (EXEC_ALARM_HOMING_FAIL_APPROACH), and mc_homing_cycle runs no later cycle; a switch
  still pressed after the pull-off (``$27=0``): ``ALARM:8``; both followed by the cycle's ``ok``
  and a reset banner. ``homing_cycles`` is config.h's HOMING_CYCLE_0/1/2: stock GRBL homes Z
  first (HOMING_CYCLE_0 (1<<Z_AXIS), then X and Y); ``single_axis_commands`` is
  HOMING_SINGLE_AXIS_COMMANDS (``$HX``; ``H`` in OPT).
- the wire: `lose_replies` loses reply lines (``ok``, ``error:N``, reports, ``[...]`` answers) at
  random, `drop_next` the next one that starts with a prefix: a serial line loses bytes, and a
  host must never count replies. (Late replies are `sim.faults.FaultPlan`'s ``late``.)
- G-code (gcode.c), the part a turntable uses: G0 G1 G4 G10 L2/L20 G17 G20 G21 G53 G54-G59 G90 G91
  G92 G92.1 G94, F, N, M5/M9, S, T; errors 1, 2, 20-22, 25, 26, 28, 30. Targets are planned in
  whole steps of ``$100`` (planner.c lround).

The turntable's index switch is passed once per turn (physical angles ``switch_deg`` mod 360);
homing re-indexes the turn count (the physical angle after homing is that representative). With
``$21=1`` a normal move across the switch trips ALARM:1, as on a real table. Simplifications,
said here: one axis moves (Y and Z words only in G10/G92 offsets), each planner block starts and
ends at rest (GRBL blends junctions), an override change applies from the next block (GRBL
re-plans the running one), G0 follows the feed override too, no jogging, sleep, probing,
spindle or coolant.
"""

from __future__ import annotations

import math
import re

import numpy as np

from sim.motion import Motion, Ramp, Still, motion_velocity

BANNER = b"\r\nGrbl 1.1h ['$' for help]\r\n"
VERSION = "1.1h.20190830"
MSG_LOCK = b"[MSG:'$H'|'$X' to unlock]\r\n"
MSG_RESET = b"[MSG:Reset to continue]\r\n"
MSG_UNLOCKED = b"[MSG:Caution: Unlocked]\r\n"
HELP = b"[HLP:$$ $# $G $I $N $x=val $Nx=line $J=line $SLP $C $X $H ~ ! ? ctrl-x]\r\n"
RX_BUFFER = 128
LINE_BUFFER = 80
PLANNER_BLOCKS = 15
ALARM_DELAY_S = 0.5
SEARCH_SCALAR, LOCATE_SCALAR = 1.5, 5.0
SETTING_KEYS = (0, 1, 2, 3, 4, 5, 6, 10, 11, 12, 13, 20, 21, 22, 23, 24, 25, 26, 27, 30, 31, 32)
SETTING_KEYS += (100, 101, 102, 110, 111, 112, 120, 121, 122, 130, 131, 132)
INT_SETTINGS = {0, 1, 2, 3, 4, 5, 6, 10, 13, 20, 21, 22, 23, 26, 32}
DEFAULTS = {
    **{k: 0.0 for k in SETTING_KEYS},
    0: 10,
    1: 25,
    10: 1,
    11: 0.010,
    12: 0.002,
    22: 1,
    24: 360.0,
    25: 3600.0,
    26: 250,
    27: 1.0,
    30: 1000.0,
    100: 80.0,
    101: 250.0,
    102: 250.0,
    110: 5400.0,
    111: 500.0,
    112: 500.0,
    120: 180.0,
    121: 10.0,
    122: 10.0,
    130: 362.0,
    131: 200.0,
    132: 200.0,
}
"""The simulated table's EEPROM: GRBL's stock defaults except what a one-axis turntable sets:
homing on, seek 3600 deg/min and locate 360 deg/min, 80 steps/deg (a 200-step motor, 1/16
microstepping, a 9:1 worm), a travel of 362 deg (so the 1.5 x $130 search always finds the index
switch within a turn). $110 and $120 follow the table's speed and acceleration."""


class SimGrbl:
    """GRBL 1.1h on the simulated table (see the module docstring). Angles in deg = GRBL "mm"."""

    def __init__(
        self,
        table,
        *,
        settings: dict[int, float] | None = None,
        switch_deg: float | None = None,
        homing_cycles: tuple[str, ...] = ("X",),
        single_axis_commands: bool = False,
    ) -> None:
        self.table = table
        self.clock = table.clock
        self.settings = dict(DEFAULTS)
        self.settings[110] = table.speed_deg_s * 60.0
        self.settings[120] = table.accel_deg_s2
        self.settings.update(settings or {})
        self.homing_cycles = homing_cycles
        self.single_axis_commands = single_axis_commands
        self.build_info = table.serial_number
        # the index switch: by default where the table rests at home_deg after the pull-off
        d = -1.0 if self._homes_negative() else 1.0
        self.switch_deg = (
            table.home_deg + d * self.settings[27] if switch_deg is None else switch_deg
        )
        self.coord_systems = [[0.0, 0.0, 0.0] for _ in range(6)]  # G54..G59 (EEPROM)
        self.reply_loss = 0.0
        """Probability that a reply line (``ok``, ``error:N``, a report, ``[...]``) is lost on
        the wire (`lose_replies`); unprompted lines (banner, ALARM, MSG) always arrive."""
        self._loss_rng = None
        self._drop_next: list[bytes] = []
        self.replies_dropped = 0
        self.homings = 0
        self.homing_starts: list[tuple[float, bool]] = []
        """(clock time, board homed then) of every homing cycle started."""
        """Homing cycles started ($H / $HX executed): the soak checks none runs twice."""
        self.resets = 0
        """Soft resets and power-ups."""
        self.offset = table._physical  # physical - machine position (deg)
        self.homed = False
        self._power_up()

    # -- state --------------------------------------------------------------------------------
    def _power_up(self) -> None:
        self.resets = getattr(self, "resets", 0) + 1
        self.mpos = 0.0  # machine position at rest (deg): sys_position = 0 at power-up
        self.offset = self.table._physical
        self.homed = False
        self.state = "Alarm" if self.settings[22] else "Idle"  # HOMING_INIT_LOCK
        self.alarm: int | None = None
        self._reset_volatile()

    def _reset_volatile(self) -> None:
        self.rx = bytearray()
        self.motion = None  # Motion / Ramp in machine coordinates
        self.block: tuple[float, float] | None = None  # executing: (target mpos, rate deg/min)
        self.planner: list[tuple[float, float]] = []  # queued (target mpos, rate deg/min)
        self.hold_complete = False
        self.critical = False
        self.busy_until = 0.0
        self.waiting = None  # the line the main loop is blocked on: (kind, data)
        self.homing_phases: list = []
        self.status_due = False
        self.wco_counter = 0
        self.ovr_counter = 0
        self.late_ok = False
        self.units_mm, self.absolute, self.coord_select, self.feed = True, True, 0, 0.0
        self.feed_ovr = 100  # protocol.c: overrides are restored to 100 % by a reset
        self.check_mode = False
        self.motion_mode = 0
        self.g92 = [0.0, 0.0, 0.0]
        self.lost_bytes = 0

    def boot_output(self) -> bytes:
        return BANNER + (MSG_LOCK if self.state == "Alarm" else b"")

    # -- physics ------------------------------------------------------------------------------
    def mpos_now(self) -> float:
        if self.motion is not None:
            return self.motion.at(self.clock.now())
        return self.mpos

    def physical_now(self) -> float:
        return self.mpos_now() + self.offset

    @property
    def moving(self) -> bool:
        return self.motion is not None

    def _speed(self, rate_deg_min: float, rapid: bool = False) -> float:
        """planner.c plan_compute_profile_nominal_speed: the feed times the feed override
        (G1), capped by the axis max rate $110."""
        rate = rate_deg_min if rapid else rate_deg_min * self.feed_ovr / 100.0
        return min(rate, self.settings[110]) / 60.0

    def _start(self, target: float, rate: float, t0: float | None = None) -> None:
        now = self.clock.now() if t0 is None else t0
        self.motion = Motion(now, self.mpos, target, self._speed(rate), self.settings[120])
        self.block = (target, rate)
        self.state = "Run"
        self.table.moves_started += 1

    def next_event_time(self) -> float | None:
        times = []
        if self.motion is not None:
            times.append(self.motion.end)
            if self._limit_time() is not None:
                times.append(self._limit_time())
        if self.busy_until > self.clock.now():
            times.append(self.busy_until)
        if self.waiting is not None and self.waiting[0] == "dwell":
            times.append(self.waiting[1])
        return min(times) if times else None

    def update(self) -> None:
        now = self.clock.now()
        for _ in range(1000):  # events in time order until nothing is due
            t_limit = self._limit_time()
            if t_limit is not None and t_limit <= now:
                self.mpos = self.motion.at(t_limit)
                self.motion = None
                self._critical_alarm(1, t_limit)
                continue
            if self.motion is not None and now >= self.motion.end:
                self._motion_done()
                continue
            if self.waiting is not None and self._unblock():
                continue
            if self.busy_until <= now and self._main_step():
                continue
            break

    def _limit_time(self) -> float | None:
        """When a normal move crosses the index switch with hard limits on ($21=1)."""
        m = self.motion
        if m is None or not self.settings[21] or self.state == "Home" or isinstance(m, Ramp):
            return None
        lo, hi = sorted((m.p0 + self.offset, m.p1 + self.offset))
        k = math.ceil((lo - self.switch_deg) / 360.0)
        crossing = self.switch_deg + 360.0 * k
        if not lo < crossing <= hi:
            return None
        a, b = m.t0, m.end  # the profile is monotone: bisect for the crossing time
        for _ in range(60):
            mid = 0.5 * (a + b)
            if (m.at(mid) + self.offset - crossing) * (m.p1 - m.p0) < 0:
                a = mid
            else:
                b = mid
        return b

    def _motion_done(self) -> None:
        m = self.motion
        self.mpos = m.p1
        self.motion = None
        if self.state == "Home":
            self._homing_next(m.end)
            return
        stall = self.table._stall_fraction
        if stall is not None and not isinstance(m, Ramp):
            self.table._stall_fraction = None  # the motor stalled part way: GRBL never notices
            self.offset -= (1.0 - stall) * (m.p1 - m.p0)
        if self.state == "Hold":
            self.hold_complete = True  # Hold:0, the block's rest stays planned
            return
        self.block = None
        if self.planner:
            target, rate = self.planner.pop(0)
            self._start(target, rate, m.end)
        else:
            self.state = "Idle"

    # -- output -------------------------------------------------------------------------------
    def _out(self, data: bytes) -> None:
        if self.reply_loss > 0 or self._drop_next:
            data = self._lossy(data)
        self.table._out += data

    # -- faults on the wire -------------------------------------------------------------------
    def lose_replies(self, probability: float, seed: int = 0) -> None:
        """From now on each reply line is lost with ``probability`` (seeded)."""
        self.reply_loss = probability
        self._loss_rng = np.random.default_rng(seed)

    def drop_next(self, prefix: bytes, count: int = 1) -> None:
        """Lose the next ``count`` reply lines that start with ``prefix`` (``b"ok"``)."""
        self._drop_next += [prefix] * count

    def _lossy(self, data: bytes) -> bytes:
        out = b""
        for line in data.splitlines(keepends=True):
            reply = line.startswith((b"ok", b"error:", b"<")) or (
                line.startswith(b"[") and not line.startswith(b"[MSG:")
            )
            if reply and self._drop_next and line.startswith(self._drop_next[0]):
                self._drop_next.pop(0)
                self.replies_dropped += 1
                continue
            if reply and self.reply_loss > 0 and self._loss_rng.random() < self.reply_loss:
                self.replies_dropped += 1
                continue
            out += line
        return out

    def _fmt(self, value: float) -> str:
        if self.settings[13]:
            return f"{value / 25.4:.4f}"
        return f"{value:.3f}"

    def _axes(self, values) -> str:
        return ",".join(self._fmt(v) for v in values)

    def status_report(self) -> bytes:
        if self.state == "Hold":
            state = "Hold:0" if self.hold_complete else "Hold:1"
        elif self.check_mode and self.state == "Idle":
            state = "Check"
        else:
            state = self.state
        wco = [a + b for a, b in zip(self.coord_systems[self.coord_select], self.g92, strict=True)]
        pos = [round(self.mpos_now() * self.settings[100]) / self.settings[100], 0.0, 0.0]
        word = "MPos"
        if not int(self.settings[10]) & 1:
            word, pos = "WPos", [p - w for p, w in zip(pos, wco, strict=True)]
        text = f"<{state}|{word}:{self._axes(pos)}"
        if int(self.settings[10]) & 2:
            text += f"|Bf:{PLANNER_BLOCKS - len(self.planner)},{RX_BUFFER - len(self.rx)}"
        speed = abs(motion_velocity(self.motion, self.clock.now())) * 60 if self.motion else 0.0
        if self.settings[13]:
            speed /= 25.4
        text += f"|FS:{speed:.0f},0"
        busy = self.state in ("Run", "Hold", "Home")
        if self.wco_counter > 0:
            self.wco_counter -= 1
        else:
            self.wco_counter = 29 if busy else 9
            if self.ovr_counter == 0:
                self.ovr_counter = 1
            text += f"|WCO:{self._axes(wco)}"
        if self.ovr_counter > 0:
            self.ovr_counter -= 1
        else:
            self.ovr_counter = 19 if busy else 9
            text += f"|Ov:{self.feed_ovr},100,100"
        return (text + ">\r\n").encode()

    # -- realtime bytes -----------------------------------------------------------------------
    def receive(self, data: bytes) -> None:
        self.update()
        for b in data:
            ch = bytes([b])
            if ch == b"\x18":
                self.soft_reset()
            elif self.critical:
                self._store(ch)  # buffered, flushed by the reset; nothing is serviced
            elif ch == b"?":
                if self.state == "Home" or self.busy_until > self.clock.now():
                    self.status_due = True
                else:
                    self._out(self.status_report())
            elif ch == b"!":
                self._feed_hold()
            elif ch == b"~":
                self._cycle_start()
            elif 0x90 <= b <= 0x94:
                self._feed_override(b)
            elif b >= 0x80:
                pass  # other extended realtime commands: not simulated
            else:
                self._store(ch)
                if ch in (b"\n", b"\r"):
                    self.update()  # the main loop takes the line before the next bytes come
        self.update()

    def _store(self, ch: bytes) -> None:
        if len(self.rx) >= RX_BUFFER:
            self.lost_bytes += 1
            return
        self.rx += ch

    def _feed_override(self, b: int) -> None:
        """0x90 reset to 100 %, 0x91 / 0x92 +-10 %, 0x93 / 0x94 +-1 % (10..200 %, config.h);
        the report's Ov: shows a change at once (report.c). Simplification: a running block
        keeps its speed; the new override applies from the next block."""
        step = {0x90: 0, 0x91: 10, 0x92: -10, 0x93: 1, 0x94: -1}[b]
        value = 100 if b == 0x90 else min(200, max(10, self.feed_ovr + step))
        if value != self.feed_ovr:
            self.feed_ovr = value
            self.ovr_counter = 0

    def _feed_hold(self) -> None:
        now = self.clock.now()
        if self.state == "Run":
            v = motion_velocity(self.motion, now)
            self.mpos = self.motion.at(now)
            self.motion = Ramp(now, self.mpos, v, self.settings[120]) if v else None
            self.state, self.hold_complete = "Hold", self.motion is None
        elif self.state == "Idle":
            self.state, self.hold_complete = "Hold", True

    def _cycle_start(self) -> None:
        if self.state == "Hold" and self.hold_complete:
            self.state = "Idle"
            if self.block is not None:  # the rest of the held block, at its feed
                self.planner.insert(0, self.block)
                self.block = None
                self._next_block()

    def _next_block(self) -> None:
        if self.motion is None and self.planner and self.state == "Idle":
            target, rate = self.planner.pop(0)
            self._start(target, rate)

    def soft_reset(self) -> None:
        """0x18 (mc_reset): see the module docstring."""
        now = self.clock.now()
        if self.waiting is not None and self.waiting[0] == "critical":
            return  # still printing the alarm: the critical handler clears this reset flag
        out = b""
        homing = self.state == "Home"
        if (
            self.state == "Home"
            or self.state in ("Run",)
            or (self.state == "Hold" and not self.hold_complete)
        ):
            code = 6 if self.state == "Home" else 3
            v = motion_velocity(self.motion, now) if self.motion is not None else 0.0
            if self.motion is not None:
                self.mpos = self.motion.at(now)
            self.offset += math.copysign(v * v / (4 * self.settings[120]), v)  # unseen coast
            self.state, self.alarm, self.homed = "Alarm", code, False
            out += f"ALARM:{code}\r\n".encode()
        if self.late_ok:
            out += b"ok\r\n"  # the soft-limit line, answered once the lock is released
        self.resets += 1  # (a reset also ends check mode: _reset_volatile)
        state = "Alarm" if self.state == "Alarm" else "Idle"
        self._reset_volatile()
        self.state = state
        self._out(out)
        if out.startswith(b"ALARM"):
            self.busy_until = now + ALARM_DELAY_S
            # homing aborted: system.c still answers the $H line (ok) before the reset banner
            self.waiting = ("homing-failed", None) if homing else ("banner", None)
        else:
            self._out(self.boot_output())

    def hard_limit(self) -> None:
        """A limit switch pressed (or injected) now: ALARM:1, critical lock, position lost."""
        self.update()
        if self.state == "Alarm" and self.critical:
            return
        now = self.clock.now()
        if self.motion is not None:
            v = motion_velocity(self.motion, now)
            self.mpos = self.motion.at(now)
            self.motion = None
            self.offset += math.copysign(v * v / (4 * self.settings[120]), v)
        self._critical_alarm(1, now)

    def _critical_alarm(self, code: int, at: float) -> None:
        self.state, self.alarm, self.homed = "Alarm", code, False
        self.motion, self.planner, self.block = None, [], None
        self.waiting = None
        self._out(f"ALARM:{code}\r\n".encode())
        self.busy_until = at + ALARM_DELAY_S
        self.waiting = ("critical", None)

    def _unblock(self) -> bool:
        """Finish what the main loop waits on, if it is done; True when something happened."""
        kind, data = self.waiting
        now = self.clock.now()
        if kind == "homing-failed" and now >= self.busy_until:
            self.waiting, self.status_due = None, False  # the reset drops a pending ?
            self._out(b"ok\r\n" + self.boot_output())
            return True
        if kind == "banner" and now >= self.busy_until:
            self.waiting, self.status_due = None, False
            self._out(self.boot_output())
            return True
        if kind == "critical" and now >= self.busy_until:
            self.waiting = None
            self.critical = True
            self._out(MSG_RESET)
            return True
        if kind == "sync" and self.motion is None and not self.planner and self.state == "Idle":
            self.waiting = None
            data()
            return True
        if kind == "dwell" and now >= data:
            self.waiting = None
            self._out(b"ok\r\n")
            return True
        if kind == "plan" and len(self.planner) < PLANNER_BLOCKS:
            self.waiting = None
            self.planner.append(data)
            self._next_block()
            self._out(b"ok\r\n")
            return True
        if self.status_due and now >= self.busy_until and self.state != "Home":
            self.status_due = False
            self._out(self.status_report())
            return True
        return False

    # -- the main loop ------------------------------------------------------------------------
    def _main_step(self) -> bool:
        """Execute one buffered line if the main loop is free; True if one was executed."""
        if self.critical:
            return False
        if self.status_due and self.state != "Home":
            self.status_due = False
            self._out(self.status_report())
        if self.waiting is not None or self.state in ("Hold", "Home"):
            return False
        if self.table.booting:
            return False
        ends = [i for i in (self.rx.find(b"\n"), self.rx.find(b"\r")) if i >= 0]
        if not ends:
            return False
        i = min(ends)
        raw = bytes(self.rx[:i])
        del self.rx[: i + 1]
        self._execute(_clean(raw))
        return True

    def _execute(self, line: str | None) -> None:
        if line is None:
            self._out(b"error:11\r\n")
        elif not line:
            self._out(b"ok\r\n")
        elif line.startswith("$"):
            code = self._system(line)
            if code is not None:
                self._out(b"ok\r\n" if code == 0 else f"error:{code}\r\n".encode())
        elif self.state == "Alarm":
            self._out(b"error:9\r\n")
        else:
            code = self._gcode(line)
            if code is not None:
                self._out(b"ok\r\n" if code == 0 else f"error:{code}\r\n".encode())

    # -- $ commands (system.c) ----------------------------------------------------------------
    def _system(self, line: str) -> int | None:
        idle = self.state in ("Idle", "Alarm") and not self.check_mode
        if line == "$":
            self._out(HELP)
            return 0
        if line in ("$$", "$G", "$X", "$C"):
            if line == "$$":
                if self.state in ("Run", "Hold"):
                    return 8
                self._out(self._settings_report())
            elif line == "$G":
                self._out(self._modes_report())
            elif line == "$X":
                if self.state == "Alarm":
                    self._out(MSG_UNLOCKED)
                    self.state, self.alarm = "Idle", None
            else:
                # system.c '$C': toggles check mode (from Idle); leaving it is a soft reset
                if self.check_mode:
                    self._out(b"[MSG:Disabled]\r\n")
                    self.soft_reset()
                    return None
                if self.state != "Idle":
                    return 8
                self.check_mode = True
                self._out(b"[MSG:Enabled]\r\n")
            return 0
        if not idle:
            return 8
        if line == "$#":
            self._out(self._params_report())
            return 0
        if line == "$I":
            opt = "V" + ("H" if self.single_axis_commands else "")
            self._out(
                f"[VER:{VERSION}:{self.build_info}]\r\n[OPT:{opt},{PLANNER_BLOCKS},{RX_BUFFER}]\r\n".encode()
            )
            return 0
        if line == "$N":
            self._out(b"$N0=\r\n$N1=\r\n")
            return 0
        if line.startswith("$H"):
            if not self.settings[22]:
                return 5
            if line == "$H":
                cycles = self.homing_cycles
            elif self.single_axis_commands and line in ("$HX", "$HY", "$HZ"):
                cycles = (line[2],)
            else:
                return 3
            self._home(cycles)
            return None
        m = re.fullmatch(r"\$(\d+)=(.*)", line)
        if m is None:
            return 3
        value = _number(m.group(2))
        if value is None:
            return 2
        key = int(m.group(1))
        if value < 0:
            return 4
        if key not in self.settings:
            return 3
        if key in INT_SETTINGS:
            value = float(int(value))
        if key == 20 and value and not self.settings[22]:
            return 10
        self.settings[key] = value
        if key == 22 and not value:
            self.settings[20] = 0.0  # soft limits need homing
        return 0

    def _settings_report(self) -> bytes:
        lines = []
        for k in SETTING_KEYS:
            v = self.settings[k]
            lines.append(f"${k}={int(v)}" if k in INT_SETTINGS else f"${k}={v:.3f}")
        return ("\r\n".join(lines) + "\r\n").encode()

    def _modes_report(self) -> bytes:
        units = 21 if self.units_mm else 20
        dist = 90 if self.absolute else 91
        feed = self.feed / 25.4 if self.settings[13] else self.feed
        ffmt = f"{feed:.1f}" if self.settings[13] else f"{feed:.0f}"
        return (
            f"[GC:G{self.motion_mode} G{54 + self.coord_select} G17 G{units} G{dist} G94 M5 M9 "
            f"T0 F{ffmt} S0]\r\n"
        ).encode()

    def _params_report(self) -> bytes:
        out = [f"[G{54 + i}:{self._axes(cs)}]" for i, cs in enumerate(self.coord_systems)]
        out += [f"[G28:{self._axes([0, 0, 0])}]", f"[G30:{self._axes([0, 0, 0])}]"]
        out += [f"[G92:{self._axes(self.g92)}]", f"[TLO:{self._fmt(0.0)}]"]
        out += [f"[PRB:{self._axes([0, 0, 0])}:0]"]
        return ("\r\n".join(out) + "\r\n").encode()

    # -- homing (limits.c) --------------------------------------------------------------------
    def _homes_negative(self) -> bool:
        return bool(int(self.settings[23]) & 1)

    def _homed_mpos(self) -> float:
        spm, pull = self.settings[100], self.settings[27]
        if self._homes_negative():
            return round((-self.settings[130] + pull) * spm) / spm
        return round(-pull * spm) / spm

    def _home(self, cycles: tuple[str, ...]) -> None:
        """limits.c limits_go_home, per cycle of config.h's HOMING_CYCLE_n: every axis of the
        cycle seeks 1.5 x the largest $13x of the cycle at $25, capped by the smallest $11x of
        the cycle (planner.c limits each axis to its max rate; the sqrt(n) of the vector rate
        cancels), with the smallest $12x; a cycle ends when every axis in it found its switch.
        This table has one switch (X): a cycle with Y or Z searches to the end: ALARM:9, and
        mc_homing_cycle runs no later cycle (sys.abort)."""
        self.state, self.waiting = "Home", ("home", None)
        self.table.moves_started += 1
        self.homings += 1
        self.homing_starts.append((self.clock.now(), self.homed))
        s = self.settings
        pull, debounce = s[27], s[26] / 1000.0
        d = -1.0 if self._homes_negative() else 1.0
        phases: list[tuple] = []
        for cycle in cycles:
            axes = ["XYZ".index(c) for c in cycle]
            vmax = min(s[110 + i] for i in axes)
            acc = min(s[120 + i] for i in axes)
            seek, feed = min(s[25], vmax) / 60.0, min(s[24], vmax) / 60.0
            search = SEARCH_SCALAR * max(s[130 + i] for i in axes)
            search_s = Motion(0.0, 0.0, search, seek, acc).duration
            to_switch = ((self.switch_deg - self.physical_now()) * d) % 360.0
            if cycle != "X":  # an axis without a switch: its search runs to the end
                if "X" in cycle and to_switch <= search:
                    moved = Motion(0.0, 0.0, to_switch, seek, acc).duration
                    phases += [("move", d * to_switch, seek, acc)]
                    phases += [("pause", max(search_s - moved, 0.0))]
                else:
                    phases += [("pause", search_s)]
                phases += [("fail", 9)]
                break
            if to_switch > search:
                phases += [("move", d * search, seek, acc), ("fail", 9)]
                break
            phases += [("move", d * to_switch, seek, acc), ("pause", debounce)]
            if pull <= 0:  # the pull-off cannot clear the switch
                phases += [("fail", 8)]
                break
            phases += [("move", -d * pull, seek, acc), ("pause", debounce)]
            phases += [("move", d * pull, feed, acc), ("pause", debounce)]
            phases += [("move", -d * pull, seek, acc), ("pause", debounce)]
        else:
            phases += [("done",)]
        self.homing_phases = phases
        self._homing_next(self.clock.now())

    def _homing_next(self, now: float) -> None:
        if not self.homing_phases:
            return
        phase = self.homing_phases.pop(0)
        if phase[0] == "move":
            _, dist, speed, acc = phase
            self.motion = Motion(now, self.mpos, self.mpos + dist, speed, acc)
        elif phase[0] == "pause":
            self.motion = Still(now, self.mpos, phase[1])
        elif phase[0] == "fail":
            self._homing_failed(phase[1], now)
        else:
            self._homing_done()

    def _homing_done(self) -> None:
        d = -1.0 if self._homes_negative() else 1.0
        rest = self.switch_deg - d * self.settings[27]
        rest += 360.0 * round((self.physical_now() - rest) / 360.0)  # this turn's index
        rest -= 360.0 * round((rest - self.switch_deg) / 360.0)  # re-indexed to the first turn
        self.mpos = self._homed_mpos()
        self.offset = rest - self.mpos
        self.motion, self.waiting, self.homed = None, None, True
        self.state, self.alarm = "Idle", None
        if self.status_due:  # a ? during the cycle: answered as the cycle ends (still Home)
            self.status_due = False
            self.state = "Home"
            self._out(self.status_report())
            self.state = "Idle"
        self._out(b"ok\r\n")

    def _homing_failed(self, code: int, at: float) -> None:
        self._reset_volatile()
        self.state, self.alarm, self.homed = "Alarm", code, False
        self._out(f"ALARM:{code}\r\n".encode())
        self.busy_until = at + ALARM_DELAY_S
        self.waiting = ("homing-failed", None)  # then the $H line's ok and a reset banner

    # -- G-code (gcode.c) ---------------------------------------------------------------------
    def _gcode(self, line: str) -> int | None:
        words = []
        i = 0
        while i < len(line):
            letter = line[i]
            if not "A" <= letter <= "Z":
                return 1
            m = re.match(r"[-+]?(\d+\.?\d*|\.\d+)", line[i + 1 :])
            if m is None:
                return 2
            words.append((letter, float(m.group(0))))
            i += 1 + len(m.group(0))
        g_motion = g_units = g_dist = g_cs = g_nonmodal = None
        values: dict[str, float] = {}
        for letter, v in words:
            if letter == "G":
                if v in (0, 1):
                    if g_motion is not None:
                        return 21
                    g_motion = int(v)
                elif v in (20, 21):
                    if g_units is not None:
                        return 21
                    g_units = v == 21
                elif v in (90, 91):
                    if g_dist is not None:
                        return 21
                    g_dist = v == 90
                elif v in (54, 55, 56, 57, 58, 59):
                    g_cs = int(v) - 54
                elif v in (4, 10, 53, 92, 92.1):
                    if g_nonmodal is not None:
                        return 21
                    g_nonmodal = v
                elif v not in (17, 94):
                    return 20
            elif letter == "M":
                if v not in (5, 9):
                    return 20
            elif letter in "FPLXYZNST":
                if letter in values:
                    return 25
                values[letter] = v
            else:
                return 20
        scale = 1.0 if (self.units_mm if g_units is None else g_units) else 25.4
        units_mm = self.units_mm if g_units is None else g_units
        absolute = self.absolute if g_dist is None else g_dist
        cs = self.coord_select if g_cs is None else g_cs
        feed = values["F"] * scale if "F" in values else self.feed
        axes = {k: values[k] * scale for k in "XYZ" if k in values}
        motion = self.motion_mode if g_motion is None else g_motion
        if g_nonmodal == 4:
            if "P" not in values:
                return 28
            self._commit(units_mm, absolute, cs, feed, motion)
            self.waiting = ("sync", lambda: self._dwell(values["P"]))
            return None
        if g_nonmodal == 10:
            if "L" not in values or "P" not in values or values["L"] not in (2, 20):
                return 28
            p = int(values["P"])
            if not 0 <= p <= 6:
                return 29
            index = cs if p == 0 else p - 1
            self._commit(units_mm, absolute, cs, feed, motion)

            def write() -> None:
                for n, axis in enumerate("XYZ"):
                    if axis in axes:
                        pos = self.mpos if axis == "X" else 0.0
                        if values["L"] == 2:
                            self.coord_systems[index][n] = axes[axis]
                        else:
                            self.coord_systems[index][n] = pos - self.g92[n] - axes[axis]
                self.wco_counter = 0
                self._out(b"ok\r\n")

            self.waiting = ("sync", write)  # an EEPROM write waits for the motion to end
            return None
        if g_nonmodal == 92:
            for n, axis in enumerate("XYZ"):
                if axis in axes:
                    pos = self._planned_end() if axis == "X" else 0.0
                    self.g92[n] = pos - self.coord_systems[cs][n] - axes[axis]
            self._commit(units_mm, absolute, cs, feed, motion)
            self.wco_counter = 0
            return 0
        if g_nonmodal == 92.1:
            self.g92 = [0.0, 0.0, 0.0]
            self._commit(units_mm, absolute, cs, feed, motion)
            self.wco_counter = 0
            return 0
        if g_nonmodal == 53 and motion not in (0, 1):
            return 30
        if not axes:
            if g_nonmodal == 53:
                return 26
            self._commit(units_mm, absolute, cs, feed, motion)
            return 0
        if "Y" in axes or "Z" in axes:
            return 20  # the simulated table has one axis (see the module docstring)
        if motion == 1 and feed <= 0:
            return 22
        if g_nonmodal == 53:
            target = axes["X"]
        elif absolute:
            target = axes["X"] + self.coord_systems[cs][0] + self.g92[0]
        else:
            target = self._planned_end() + axes["X"]
        spm = self.settings[100]
        target = round(target * spm) / spm
        self._commit(units_mm, absolute, cs, feed, motion)
        if self.settings[20] and not -self.settings[130] <= target <= 0.0:
            self.late_ok = True  # answered after the reset that releases the lock
            self._critical_alarm(2, self.clock.now())
            return None
        if self.check_mode:
            return 0  # check mode: parsed, never planned (gc_execute_line)
        rate = self.settings[110] if motion == 0 else feed
        if len(self.planner) >= PLANNER_BLOCKS:
            self.waiting = ("plan", (target, rate))
            return None
        self.planner.append((target, rate))
        self._next_block()
        return 0

    def _commit(self, units_mm: bool, absolute: bool, cs: int, feed: float, motion: int) -> None:
        if cs != self.coord_select:
            self.wco_counter = 0
        self.units_mm, self.absolute, self.coord_select = units_mm, absolute, cs
        self.feed, self.motion_mode = feed, motion

    def _planned_end(self) -> float:
        if self.planner:
            return self.planner[-1][0]
        if self.block is not None:
            return self.block[0]
        return self.mpos_now()

    def _dwell(self, seconds: float) -> None:
        self.waiting = ("dwell", self.clock.now() + seconds)


def _clean(raw: bytes) -> str | None:
    """A received line as GRBL's main loop keeps it: no spaces, controls or comments,
    upper case; None when it overflows the 80-character line buffer."""
    out, paren, semi = [], False, False
    for b in raw:
        c = chr(b)
        if paren:
            paren = c != ")"
            continue
        if semi:
            continue
        if c <= " " or c == "/":
            continue
        if c == "(":
            paren = True
        elif c == ";":
            semi = True
        else:
            if len(out) >= LINE_BUFFER - 1:
                return None
            out.append(c.upper())
    return "".join(out)


def _number(text: str) -> float | None:
    m = re.fullmatch(r"[-+]?(\d+\.?\d*|\.\d+)", text)
    return float(text) if m else None


__all__ = ["BANNER", "DEFAULTS", "VERSION", "Ramp", "SimGrbl", "Still", "motion_velocity"]
