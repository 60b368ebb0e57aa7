"""A turntable on GRBL 1.1 firmware (G-code over serial); satisfies `rig.devices.roles.Rotator`.

The table is GRBL's X axis in degrees (GRBL's "mm": ``$100`` steps per degree). What this driver
relies on is GRBL 1.1's documented behaviour (its source, github.com/gnea/grbl, and the wiki pages
"Grbl v1.1 Interface" / "Grbl v1.1 Commands"); `sim.grbl` simulates exactly that. docs/protocol.md
section 9 is the summary for users; the rules:

- Replies: every line gets one ``ok`` or ``error:N``, in order. Lines in flight are a FIFO (their
  bytes never exceed GRBL's 128-byte receive buffer), so a late reply is matched to its own line.
  After a timeout, a stray reply, an alarm or a reset the link is *resynchronised* before anything
  else is sent: wait until the table is at rest, then, if GRBL is Idle, a sentinel round trip
  (``G21 G90 F<nonce>`` then ``$G``: every reply before the ``[GC:... F<nonce> ...]`` answer
  belongs to an older line); if it is in Alarm or Hold, a soft reset (0x18, harmless at rest:
  the position is kept) and its banner.
- Coordinates: moves are ``G21 G53 G1 X<machine deg> F<deg/min>`` (machine coordinates, mm units
  in the block itself), so work offsets, G20 and G91 cannot move the table elsewhere; the parser
  state is set (``G21 G90``) and checked (``$G``) at every resynchronisation. Positions are read
  from ``MPos`` or, with ``$10`` bit 0 clear, ``WPos`` + the work offset; in inches with ``$13=1``.
- Angles: after ``$H`` GRBL's machine position is -``$27`` (or -``$130`` + ``$27`` when bit 0 of
  ``$23`` homes negative), and that is the configured ``home_deg``; angle = home_deg + (MPos -
  MPos at home). With soft limits (``$20=1``) GRBL's travel is -``$130``..0: the configured limits
  must map inside it (checked on connect). The tolerance of a move is half a step (``$100``) plus
  the report's rounding, never less than ``tolerance_deg``.
- Homed: GRBL keeps its machine position across host processes but loses it at every power-up,
  and ALARM:1/3/6-9 mean it is no longer trusted. This driver marks a homed board by a G92 offset
  on the unused Z axis (``G92 Z-0.5``): GRBL clears G92 at every reset and power-up, so the mark
  lives exactly as long as the home, across processes (``rig status`` after ``rig turntable
  home``). An unexpected reset, a power loss or any alarm but ALARM:2 clears this host's homed
  state; a move then raises `PositionLost` unless this host had homed it, in which case it
  re-homes and repeats the absolute move (never a silent repeat in a new origin). `status` and
  `position` never move the table.
- Stop: the feed hold ``!``; GRBL decelerates (``Hold:1``) and then holds (``Hold:0``, position
  kept); only then the soft reset 0x18 flushes the planner (a reset during ``Hold:1`` would be a
  reset in motion: ALARM:3). A hold sent by another process (``rig turntable stop`` in a second
  terminal opens the port without the lock and writes ``!`` only) or GRBL's hold button ends a
  running move the same way. ``$X`` is sent only after ALARM:2 (soft limit), which GRBL documents
  as "machine position retained, may be safely unlocked"; every other alarm needs ``$H``.
"""

from __future__ import annotations

import itertools
import logging
import math
import re
import threading
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import serial

from rig.config import TurntableConfig
from rig.devices.link import Identity, Stopped
from rig.errors import DeviceAlarm, DeviceDisconnected, DeviceError, DeviceTimeout, LimitError

log = logging.getLogger(__name__)

GRBL_ERRORS = {
    1: "G-code words consist of a letter and a value; letter was not found",
    2: "missing the expected G-code word value or numeric value format is not valid",
    3: "Grbl '$' system command was not recognized or supported",
    4: "negative value received for an expected positive value",
    5: "homing cycle failure: homing is not enabled via settings ($22)",
    6: "minimum step pulse time must be greater than 3 usec",
    7: "an EEPROM read failed: auto-restoring affected EEPROM to default values",
    8: "Grbl '$' command cannot be used unless Grbl is IDLE",
    9: "G-code commands are locked out during alarm or jog state",
    10: "soft limits cannot be enabled without homing also enabled",
    11: "max characters per line exceeded: the line was not executed",
    12: "Grbl '$' setting value causes the step rate to exceed the maximum supported",
    13: "safety door detected as opened and door state initiated",
    14: "build info or startup line exceeded EEPROM line length limit: line not stored",
    15: "jog target exceeds machine travel: jog command has been ignored",
    16: "jog command has no '=' or contains prohibited g-code",
    17: "laser mode requires PWM output",
    20: "unsupported or invalid g-code command found in block",
    21: "more than one g-code command from same modal group found in block",
    22: "feed rate has not yet been set or is undefined",
    23: "g-code command in block requires an integer value",
    24: "more than one g-code command that requires axis words found in block",
    25: "repeated g-code word found in block",
    26: "no axis words found in block for g-code command or current modal state which needs them",
    27: "line number value is invalid",
    28: "g-code command is missing a required value word",
    29: "G59.x work coordinate systems are not supported",
    30: "G53 only allowed with G0 and G1 motion modes",
    31: "axis words found in block when no command or current modal state uses them",
    32: "G2 and G3 arcs require at least one in-plane axis word",
    33: "motion command target is invalid",
    34: "arc radius value is invalid",
    35: "G2 and G3 arcs require at least one in-plane offset word",
    36: "unused value words found in block",
    37: "G43.1 dynamic tool length offset is not assigned to configured tool length axis",
    38: "tool number greater than max supported value",
}
"""GRBL 1.1's error codes (gnea/grbl doc/csv/error_codes_en_US.csv; 18 and 19 are unused)."""

GRBL_ALARMS = {
    1: "hard limit triggered; machine position is likely lost",
    2: "soft limit: motion target exceeds machine travel; machine position retained",
    3: "reset while in motion; machine position is likely lost",
    4: "probe fail: the probe is not in the expected initial state",
    5: "probe fail: the probe did not contact the workpiece",
    6: "homing fail: the active homing cycle was reset",
    7: "homing fail: safety door was opened during the homing cycle",
    8: "homing fail: pull-off travel failed to clear the limit switch",
    9: "homing fail: could not find the limit switch within the search distance",
    10: "homing fail: second dual-axis limit switch not found",
}
"""GRBL 1.1's alarm codes (gnea/grbl doc/csv/alarm_codes_en_US.csv and the v1.1 wiki)."""

HOMED_MARK = "G92 Z-0.5"
"""The line that marks a board homed since its last reset (a G92 offset on the unused Z axis)."""
BOOT_S = 2.5  # an Arduino boot loader is silent ~1 s after the reset that opening the port causes
RX_BUFFER = 128
AFTER_BANNER_S = 0.05
_STATUS = re.compile(r"<([A-Za-z]+(?::\d)?)\|(MPos|WPos):([-0-9.]+),([-0-9.]+),([-0-9.]+)(.*)>")
_MOVING = ("Run", "Home", "Jog", "Hold:1")


class PositionLost(DeviceError):
    """GRBL's position is not trusted (a reset, power loss or alarm since it was homed)."""


class _Reset(Exception):
    """The board reset (a banner) or the port was reopened during an exchange."""


class _AlarmSeen(Exception):
    def __init__(self, code: int) -> None:
        super().__init__(code)
        self.code = code


@dataclass(frozen=True)
class GrblStatus:
    """One status report: ``state`` as GRBL says it (``Idle``, ``Run``, ``Hold:0``, ``Alarm``,
    ...), ``mpos`` the machine X position (deg), ``position_deg`` the table angle (deg)."""

    state: str
    mpos: float
    position_deg: float


@dataclass
class _Line:
    text: str
    info: list[str] = field(default_factory=list)
    reply: str | None = None
    timed_out: bool = False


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
        self.settings: dict[int, float] = {}
        self.options = ""
        self._homed = False
        self._stop_requested = False
        self._in_move = False
        self._where: float | None = None
        self._rx = bytearray()
        self._pending: deque[_Line] = deque()
        self._status: GrblStatus | None = None
        self._status_count = 0
        self._status_asked = 0
        self._resets = 0
        self._alarms: list[int] = []
        self._critical = False
        self._dirty = True  # resynchronise before the next command
        self._wco = [0.0, 0.0, 0.0]
        self._g92 = [0.0, 0.0, 0.0]
        self._wlock = threading.Lock()
        self._nonce = itertools.cycle(range(1001, 10000))
        self.resets_seen = 0
        """Resets this host did not ask for (banners, reconnects)."""
        self.stray_replies = 0
        """``ok``/``error`` lines that arrived with no line outstanding (0 on a sound link)."""
        self.late_replies = 0
        """Replies matched to a line whose command had already timed out."""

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

    # -- mapping -------------------------------------------------------------------------------
    @property
    def steps_per_deg(self) -> float:
        return self.settings.get(100, 0.0) or 1000.0

    @property
    def homed_mpos(self) -> float:
        """GRBL's machine position right after ``$H`` (deg): -$27, or -$130 + $27 with $23."""
        spm, pull = self.steps_per_deg, self.settings.get(27, 0.0)
        if int(self.settings.get(23, 0)) & 1:
            return round((-self.settings.get(130, 0.0) + pull) * spm) / spm
        return round(-pull * spm) / spm

    @property
    def tolerance_deg(self) -> float:
        """Half a step, plus the report's rounding (0.001 deg, or 0.0001 inch with $13=1)."""
        rounding = 0.0254 * 0.0001 if self.settings.get(13) else 0.001
        return max(self.config.tolerance_deg, 0.5 / self.steps_per_deg + 0.5 * rounding + 1e-9)

    def mpos_to_deg(self, mpos: float) -> float:
        return self.config.home_deg + (mpos - self.homed_mpos)

    def deg_to_mpos(self, angle_deg: float) -> float:
        return self.homed_mpos + (angle_deg - self.config.home_deg)

    def travel_deg(self) -> tuple[float, float] | None:
        """The angles GRBL's soft limits allow (deg), or None without soft limits ($20=0)."""
        if not self.settings.get(20):
            return None
        return (self.mpos_to_deg(-self.settings.get(130, 0.0)), self.mpos_to_deg(0.0))

    @property
    def established_deg(self) -> float | None:
        """The last angle this host established (homed or moved to), None when unknown."""
        return self._where if self._homed else None

    # -- setup ---------------------------------------------------------------------------------
    def connect(self) -> Identity:
        """Wait for the board (opening the port may reset it), resynchronise, identify it
        (``$I``), read its settings (``$$``) and offsets (``$#``), check the configuration."""
        for _ in range(self.config.retries + 2):
            try:
                return self._connect()
            except _Reset:
                continue
            except _AlarmSeen:
                self._release_lock()
        raise DeviceError(f"{self.name}: {self.port} keeps resetting or alarming on connect")

    def _connect(self) -> Identity:
        self._first_contact()
        self._sync()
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
        self.options = next((x[5:-1].split(",")[0] for x in info if x.startswith("[OPT:")), "")
        serial_number = fields[1] if len(fields) > 1 and fields[1] else "-"
        self.identity = Identity("grbl", "grbl-1.1", version, serial_number)
        self._read_settings()
        self._apply_speed()
        self._check_travel()
        marked = self._read_offsets()
        st = self._query_status()
        self._homed = marked and st.state == "Idle" and bool(self.settings.get(22))
        self._where = st.position_deg if self._homed else None
        return self.identity

    def _read_settings(self) -> None:
        settings = {}
        for item in self._command("$$"):
            m = re.fullmatch(r"\$(\d+)=([-0-9.]+)", item)
            if m:
                settings[int(m.group(1))] = float(m.group(2))
        missing = [
            k for k in (10, 13, 20, 22, 23, 24, 25, 27, 100, 110, 120, 130) if k not in settings
        ]
        if missing:
            raise DeviceError(
                f"{self.name}: $$ did not list ${', $'.join(map(str, missing))} ({self.port})"
            )
        self.settings = settings

    def _apply_speed(self) -> None:
        """$110 (max rate, deg/min) and $120 (acceleration, deg/s^2) from the configuration,
        written only when they differ (they live in EEPROM)."""
        for key, value in ((110, self.config.speed_deg_s * 60.0), (120, self.config.accel_deg_s2)):
            if abs(self.settings[key] - value) > 5e-4:
                log.info(
                    "%s: setting $%d=%.3f (was %.3f)", self.name, key, value, self.settings[key]
                )
                self._command(f"${key}={value:.3f}")
                self.settings[key] = round(value, 3)

    def _check_travel(self) -> None:
        travel = self.travel_deg()
        c = self.config
        if travel is not None and not (
            travel[0] - 1e-9 <= c.min_deg and c.max_deg <= travel[1] + 1e-9
        ):
            raise DeviceError(
                f"{self.name}: the configured limits [{c.min_deg:g}, {c.max_deg:g}] deg do not fit "
                f"GRBL's soft-limit travel [{travel[0]:g}, {travel[1]:g}] deg (home_deg "
                f"{c.home_deg:g} at MPos {self.homed_mpos:g}, $130={self.settings[130]:g}, "
                f"$27={self.settings[27]:g}, $23={int(self.settings[23])}); change the limits, "
                "home_deg or $130 (docs/real-bench.md, GRBL)"
            )

    def _read_offsets(self) -> bool:
        """Work offsets from ``$#`` (for WPos reports); True if the homed mark is set."""
        offsets: dict[str, list[float]] = {}
        for item in self._command("$#"):
            m = re.fullmatch(r"\[(G5[4-9]|G92):([-0-9.]+),([-0-9.]+),([-0-9.]+)\]", item)
            if m:
                offsets[m.group(1)] = [self._unit(float(x)) for x in m.group(2, 3, 4)]
        g92 = offsets.get("G92", [0.0, 0.0, 0.0])
        g54 = offsets.get("G54", [0.0, 0.0, 0.0])
        self._wco = [a + b for a, b in zip(g54, g92, strict=True)]
        self._g92 = g92
        return abs(g92[2]) > 1e-6

    # -- Rotator -------------------------------------------------------------------------------
    def home(self) -> None:
        """``$H`` (``$HX`` when GRBL has HOMING_SINGLE_AXIS_COMMANDS); blocks until the cycle
        ends (deadline from $24-$27, $130); clears any alarm."""
        self._stop_requested = False
        self._where = None
        self._homed = False
        reset = False
        for attempt in range(self.config.retries + 1):
            try:
                if reset:
                    log.warning("%s: the board reset during homing: homing again", self.name)
                    self._first_contact()
                self._home()
                return
            except _Reset:
                self.resets_seen += 1
                reset = True
                if attempt >= self.config.retries:
                    raise DeviceError(
                        f"{self.name}: the board kept resetting while homing"
                    ) from None
            except _AlarmSeen as exc:
                self._release_lock()
                raise self._homing_alarm(exc.code) from None
            except DeviceTimeout:
                self._dirty = True
                if attempt >= self.config.retries:
                    raise

    def _home(self) -> None:
        if not self.settings.get(22):
            raise DeviceError(
                f"{self.name}: homing is disabled on this GRBL ($22=0); this driver needs a "
                "homing switch to know the angle: set $22=1 (docs/real-bench.md, GRBL)"
            )
        self._ready()
        cmd = "$HX" if "H" in self.options else "$H"
        alarms = len(self._alarms)
        try:
            self._command(cmd, timeout_s=self._homing_s())
        except _AlarmSeen as exc:
            raise self._homing_alarm(exc.code) from None
        if len(self._alarms) > alarms:
            raise self._homing_alarm(self._alarms[-1])
        st = self._query_status()
        if st.state != "Idle" or abs(st.mpos - self.homed_mpos) > self.tolerance_deg:
            raise DeviceError(
                f"{self.name}: after {cmd} GRBL reports {st.state} at MPos {st.mpos:g}; expected "
                f"Idle at {self.homed_mpos:g} ($27 pull-off, $23 direction)"
            )
        self._command(HOMED_MARK)
        self._homed = True
        self._where = self.config.home_deg

    def _homing_alarm(self, code: int) -> DeviceAlarm:
        self._await_banner()
        text = GRBL_ALARMS.get(code, "unknown alarm")
        advice = {
            8: "increase the pull-off $27 or check the switch wiring",
            9: "check the switch and its wiring, the direction $23 and the search travel $130 "
            "(1.5 x $130 is searched); stock GRBL homes Z first: a one-axis table needs "
            "HOMING_CYCLE_0 (1<<X_AXIS) in config.h, or HOMING_SINGLE_AXIS_COMMANDS "
            "(docs/real-bench.md, GRBL)",
        }.get(code, "see docs/real-bench.md, GRBL")
        return DeviceAlarm(f"{self.name}: homing failed: GRBL ALARM:{code} ({text}); {advice}")

    def move_to(self, angle_deg: float) -> float:
        """Absolute move (deg); blocks until GRBL is Idle at the target; returns the angle."""
        c = self.config
        if not math.isfinite(angle_deg) or not c.min_deg <= angle_deg <= c.max_deg:
            raise LimitError(
                f"{self.name}: {angle_deg:g} deg is outside the limits "
                f"[{c.min_deg:g}, {c.max_deg:g}] deg"
            )
        self._stop_requested = False
        homed_at_start = self._homed
        self._where = None  # unknown until the move ends
        self._in_move = True
        rehome = False
        try:
            for attempt in range(c.retries + 1):
                try:
                    if rehome:
                        log.warning("%s: the board reset mid-move: re-homing", self.name)
                        self._first_contact()
                        self._home()
                        rehome = False
                    self._ready(moving=True)
                    reached = self._move(float(angle_deg))
                    self._where = reached
                    return reached
                except _Reset:
                    self.resets_seen += 1
                    self._homed = False
                    if not homed_at_start or attempt >= c.retries:
                        raise PositionLost(
                            f"{self.name}: the board reset during the move to {angle_deg:g} deg: "
                            "its position is lost; home it (rig turntable home)"
                        ) from None
                    rehome = True
                except _AlarmSeen as exc:
                    raise self._alarm(exc.code, f"the move to {angle_deg:g} deg") from None
                except DeviceTimeout:
                    self._dirty = True
                    if attempt >= c.retries:
                        raise
                    log.warning("%s: no answer during the move: resynchronising", self.name)
            raise AssertionError("unreachable")
        finally:
            self._in_move = False

    def _move(self, target: float) -> float:
        mpos = self.deg_to_mpos(target)
        feed = min(self.config.speed_deg_s * 60.0, self.settings[110])
        resets = self._resets
        try:
            self._command(f"G21 G53 G1 X{mpos:.3f} F{feed:.0f}")
        except _AlarmSeen as exc:
            raise self._alarm(exc.code, f"the move to {target:g} deg") from None
        start = self._status.mpos if self._status else None
        distance = abs(mpos - start) if start is not None else self.settings.get(130, 360.0)
        deadline = self.clock.now() + self._travel_s(distance) + 2 * self.config.timeout_s + 1.0
        early_idle = 0
        while True:
            try:
                st = self._query_status()
            except _AlarmSeen as exc:
                raise self._alarm(exc.code, f"the move to {target:g} deg") from None
            if self._resets > resets:
                raise _Reset()
            if st.state == "Idle":
                if abs(st.mpos - mpos) <= self.tolerance_deg:
                    return st.position_deg
                early_idle += 1  # a report can come before the cycle starts
                if early_idle > 3:
                    raise DeviceError(
                        f"{self.name}: asked for {target:g} deg, GRBL is idle at "
                        f"{st.position_deg:g} deg (MPos {st.mpos:g})"
                    )
            elif st.state.startswith("Hold") or st.state.startswith("Door"):
                self._finish_stop(st)
            elif st.state == "Alarm":
                raise self._alarm(
                    self._alarms[-1] if self._alarms else 0, f"the move to {target:g}"
                )
            if self.clock.now() > deadline:
                raise DeviceTimeout(f"{self.name}: move to {target:g} deg did not finish")
            self._idle()
            self.clock.sleep(self.poll_s)

    def position(self) -> float:
        """The table angle now (deg); raises `PositionLost` when the board is not homed."""
        st = self.status()
        if not st.homed:
            raise PositionLost(
                f"{self.name}: the angle is unknown: GRBL has not been homed since its last reset "
                f"or alarm ({st.state.lower()}); home it (rig turntable home)"
            )
        return st.position_deg

    def status(self):
        """State (IDLE / MOVING / HOLD / HOMING / ALARM), angle (deg), homed. Never moves."""
        from rig.devices.turntable import TurntableStatus

        reset = False
        for attempt in range(self.config.retries + 2):
            try:
                if reset:
                    self._first_contact()
                    reset = False
                if self._dirty or self._critical:
                    self._sync()
                st = self._query_status()
                break
            except _Reset:
                self.resets_seen += 1
                self._homed = False
                reset = True
            except DeviceTimeout:
                self._dirty = True
                if attempt >= self.config.retries:
                    raise
            except _AlarmSeen:
                self._dirty = True
        else:
            raise DeviceError(f"{self.name}: no status from {self.port}")
        state = st.state.split(":")[0]
        state = {
            "Idle": "IDLE",
            "Run": "MOVING",
            "Jog": "MOVING",
            "Hold": "HOLD",
            "Home": "HOMING",
        }.get(state, state.upper())
        return TurntableStatus(state, st.position_deg, self._homed and state != "ALARM")

    def stop(self) -> None:
        """Feed hold (``!``) now, from any thread. A running `move_to` then waits for
        ``Hold:0``, resets the planner (0x18, position kept) and raises `Stopped`; without one,
        this call does that itself."""
        self._stop_requested = True
        try:
            self._write(b"!")
            if not self._in_move:
                st = self._settle()
                if st.state.startswith("Hold"):
                    self._reset_at_rest(st)
        except _Reset:  # unplugged or reset meanwhile: it is not moving any more
            self.resets_seen += 1
            self._homed = False

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()
            self.transport = None

    # -- states --------------------------------------------------------------------------------
    def _ready(self, moving: bool = False) -> None:
        """Resynchronised, and (for a move) homed and not in alarm."""
        if self._dirty or self._critical:
            self._sync()
        if moving and not self._homed:
            st = self._status
            if st is not None and st.state == "Alarm":
                raise DeviceAlarm(
                    f"{self.name}: GRBL is in alarm; home it first (rig turntable home)"
                )
            raise PositionLost(
                f"{self.name}: not homed since the board's last reset, power-up or alarm: its "
                "position is unknown; home it first (rig turntable home)"
            )

    def _finish_stop(self, st: GrblStatus) -> None:
        if st.state in _MOVING:
            st = self._settle()
        self._reset_at_rest(st)
        here = self.mpos_to_deg(st.mpos)
        self._where = here if self._homed else None
        who = "" if self._stop_requested else " (a feed hold this process did not send)"
        raise Stopped(f"{self.name}: stopped at {here:g} deg{who}", f"{here:.3f}")

    def _alarm(self, code: int, what: str) -> DeviceError:
        """After an ALARM:N: release GRBL's lock; ALARM:2 is unlocked ($X), others need $H."""
        was_homed = self._homed and code == 2
        self._homed = False
        reset = self._critical or code in (1, 2)
        if reset:
            self._release_lock()
        text = GRBL_ALARMS.get(code, "unknown alarm")
        if code == 2:
            st = self._query_status()
            if st.state == "Alarm":
                self._command("$X")  # GRBL: "machine position retained, may be safely unlocked"
            if was_homed:
                self._command(HOMED_MARK)
                self._homed = True
            lo, hi = self.travel_deg() or (float("nan"), float("nan"))
            return LimitError(
                f"{self.name}: {what} exceeds GRBL's soft limits ({text}): its travel is "
                f"[{lo:g}, {hi:g}] deg ($130, $27, $23)"
            )
        self._dirty = not reset
        return DeviceAlarm(
            f"{self.name}: GRBL ALARM:{code} during {what} ({text}); motion is locked until it "
            "is homed (rig turntable home)"
        )

    def _settle(self) -> GrblStatus:
        """Poll until the table is at rest (not Run/Home/Jog/Hold:1)."""
        deadline = self.clock.now() + self._travel_s(self.settings.get(130, 360.0)) + 5.0
        while True:
            try:
                st = self._query_status()
            except _AlarmSeen:
                self._release_lock()
                continue
            if st.state not in _MOVING:
                return st
            if self.clock.now() > deadline:
                raise DeviceTimeout(f"{self.name}: GRBL still {st.state} after the longest move")
            self._idle()
            self.clock.sleep(self.poll_s)

    def _sync(self) -> None:
        """Resynchronise (see the module docstring): at rest, then a sentinel or a reset."""
        if self._critical:
            self._soft_reset()
        try:
            st = self._settle()
        except DeviceTimeout:
            # silent: booting, or a lock whose message we missed; only a reset wakes it
            self._soft_reset()
            st = self._settle()
        if st.state != "Idle":
            st = self._reset_at_rest(st)
            if st.state not in ("Idle", "Alarm"):
                raise DeviceError(f"{self.name}: GRBL is {st.state} after a reset")
        if st.state == "Idle":
            self._sentinel()
        else:
            self._pending.clear()
        self._dirty = False

    def _sentinel(self) -> None:
        nonce = next(self._nonce)
        deadline = self.clock.now() + max(self.config.timeout_s, 0.5) * 4
        resets = self._resets
        modal = self._send(f"G21 G90 F{nonce}")
        probe = self._send("$G")
        while probe.reply is None:
            if not self._pump(deadline):
                raise DeviceTimeout(f"{self.name}: no reply to the $G sentinel on {self.port}")
            if self._resets > resets:
                raise _Reset()
        if modal.reply == "error:9":  # in alarm after all (the Idle report was old)
            self._dirty = True
            raise DeviceTimeout(f"{self.name}: GRBL is in alarm, not idle: resynchronising")
        modes = next((x for x in probe.info if x.startswith("[GC:")), "")
        words = modes[4:-1].split()
        if f"F{nonce}" not in words:
            raise DeviceTimeout(f"{self.name}: the $G sentinel's answer {modes!r} is stale")
        self._pending.clear()  # anything older never got a reply: it was lost
        if "G21" not in words or "G90" not in words:
            raise DeviceError(f"{self.name}: GRBL did not take G21 G90 ({modes!r})")

    def _reset_at_rest(self, st: GrblStatus | None = None) -> GrblStatus:
        """0x18 with the table at rest (Idle, Hold:0, Alarm): the position is kept; re-mark a
        homed board. A board that comes back in Alarm from a non-alarm state lost power."""
        st = st or self._settle()
        was_homed = self._homed and st.state != "Alarm"
        self._soft_reset()
        after = self._query_status()
        kept = abs(after.mpos - st.mpos) <= self.tolerance_deg
        if was_homed and kept and after.state == "Idle":
            self._sentinel()
            self._command(HOMED_MARK)
            self._homed = True
        else:
            self._homed = False
        return after

    def _release_lock(self) -> None:
        """After ALARM:N with [MSG:Reset to continue] (or on its way): wait for the message
        (a reset before it is ignored), then 0x18."""
        self._await_line(lambda: self._critical, 1.5)
        self._soft_reset()

    def _soft_reset(self) -> None:
        resets = self._resets
        self._write(b"\x18")
        if not self._await_line(lambda: self._resets > resets, BOOT_S):
            raise DeviceTimeout(f"{self.name}: no banner after a soft reset (0x18) on {self.port}")
        self._pending.clear()  # sent before the 0x18: answered before the banner, or flushed
        self._after_banner()
        self._critical = False
        self._dirty = False

    def _await_banner(self) -> None:
        resets = self._resets
        if self._await_line(lambda: self._resets > resets, BOOT_S):
            self._after_banner()
        self._dirty = True

    def _after_banner(self) -> None:
        """Read what GRBL prints right after its banner ([MSG:'$H'|'$X' to unlock])."""
        self._await_line(lambda: False, AFTER_BANNER_S)

    def _first_contact(self) -> None:
        """Status, waiting out a boot (opening the port resets an Arduino), else a reset."""
        self._dirty = True
        resets = self._resets
        try:
            self._query_status(retries=0)
            return
        except DeviceTimeout:
            pass
        if self._await_line(lambda: self._resets > resets, BOOT_S):
            self._query_status()
            return
        self._soft_reset()
        self._query_status()

    # -- wire ----------------------------------------------------------------------------------
    def _idle(self) -> None:
        for hook in self.idle_hooks:
            hook()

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

    def _send(self, text: str) -> _Line:
        data = text.encode("ascii") + b"\n"
        deadline = self.clock.now() + self.config.timeout_s
        while sum(len(x.text) + 1 for x in self._pending) + len(data) > RX_BUFFER:
            if not self._pump(deadline):  # GRBL's receive buffer is full: wait for replies
                self._dirty = True
                raise DeviceTimeout(f"{self.name}: GRBL's receive buffer stays full")
        line = _Line(text)
        self._pending.append(line)
        self._write(data)
        return line

    def _command(self, text: str, timeout_s: float | None = None) -> list[str]:
        """Send one line; return its info lines. Raises on ``error:N``, an alarm, a reset."""
        resets, alarms = self._resets, len(self._alarms)
        line = self._send(text)
        deadline = self.clock.now() + (timeout_s or self.config.timeout_s)
        while line.reply is None:
            if not self._pump(deadline):
                self._dirty = True
                line.timed_out = True
                raise DeviceTimeout(
                    f"{self.name}: no reply to {text!r} on {self.port} (it may still execute)"
                )
            if self._resets > resets:
                raise _Reset()
            if self._critical:
                raise _AlarmSeen(self._alarms[-1] if self._alarms else 0)
        if line.reply.startswith("error:"):
            code = int(line.reply[6:]) if line.reply[6:].isdigit() else -1
            if code == 9:
                self._homed = False
                raise DeviceAlarm(
                    f"{self.name}: {text!r} refused: GRBL is in alarm; home it first "
                    "(rig turntable home)"
                )
            raise DeviceError(
                f"{self.name}: {text!r} refused: {line.reply} ({GRBL_ERRORS.get(code, 'unknown')})"
            )
        if self._resets > resets:
            raise _Reset()
        if len(self._alarms) > alarms and text not in ("$H", "$HX"):
            raise _AlarmSeen(self._alarms[-1])
        return line.info

    def _query_status(self, retries: int | None = None) -> GrblStatus:
        """``?`` and its report (resent after a timeout, ``retries`` times)."""
        for _ in range((self.config.retries if retries is None else retries) + 1):
            self._status_asked = max(self._status_asked, self._status_count) + 1
            self._write(b"?")
            # reports come in order: the one answering this ? is the asked-th (a late report
            # of an earlier, unanswered ? would otherwise pass for the state now)
            if self._await_line(
                lambda: self._status_count >= self._status_asked, self.config.timeout_s
            ):
                return self._status
            self._status_asked = self._status_count  # that ? is lost (a lock, a boot)
            if self._critical:
                raise _AlarmSeen(self._alarms[-1] if self._alarms else 0)
        self._dirty = True
        raise DeviceTimeout(f"{self.name}: no status report from {self.port}")

    def _await_line(self, done: Any, seconds: float) -> bool:
        deadline = self.clock.now() + seconds
        while not done():
            if not self._pump(deadline):
                return False
        return True

    def _pump(self, deadline: float) -> bool:
        """Read and dispatch what arrives until one line is handled; False at the deadline."""
        while True:
            i = self._rx.find(b"\n")
            if i >= 0:
                raw = bytes(self._rx[:i])
                del self._rx[: i + 1]
                text = raw.decode("ascii", errors="replace").strip()
                if text:
                    self._dispatch(text)
                    return True
                continue
            remaining = deadline - self.clock.now()
            if remaining <= 0:
                return False
            try:
                self.transport.timeout = min(remaining, 0.2)
                data = self.transport.read_until(b"\n", 512)
            except (serial.SerialException, OSError) as exc:
                self._reconnect(exc)
                raise _Reset() from None
            if data:
                log.debug("%s < %r", self.name, data)
                self._rx += data
            self._idle()

    def _dispatch(self, text: str) -> None:
        if text == "ok" or text.startswith("error:"):
            if not self._pending:
                self.stray_replies += 1
                self._dirty = True
                log.warning("%s: a reply %r to no line: resynchronising", self.name, text)
                return
            line = self._pending.popleft()
            line.reply = text
            if line.timed_out:
                self.late_replies += 1
                log.info("%s: late reply %r to %r", self.name, text, line.text)
            return
        if text.startswith("<") and text.endswith(">"):
            st = self._parse_status(text)
            if st is not None:
                self._status = st
                self._status_count += 1
            return
        if text.startswith("ALARM:"):
            code = int(text[6:]) if text[6:].isdigit() else 0
            log.warning("%s: GRBL %s (%s)", self.name, text, GRBL_ALARMS.get(code, "unknown"))
            self._alarms.append(code)
            if code != 2:
                self._homed = False
            return
        if text == "[MSG:Reset to continue]":
            self._critical = True
            return
        if text.startswith("Grbl "):
            log.info("%s: GRBL banner %r: the board reset", self.name, text)
            self._resets += 1
            self._critical = False
            self._homed = False  # until proven kept (`_reset_at_rest`) or homed again
            # lines still pending were flushed by the reset, or reached GRBL after it and are
            # answered after this banner: they stay queued until the next boundary (a sentinel
            # or a reset of ours) settles which
            self._wco = [self._wco[0] - self._g92[0], self._wco[1] - self._g92[1], 0.0]
            self._g92 = [0.0, 0.0, 0.0]  # a reset clears G92 (the homed mark with it)
            return
        if self._pending:
            self._pending[0].info.append(text)

    def _parse_status(self, text: str) -> GrblStatus | None:
        m = _STATUS.fullmatch(text)
        if m is None:
            return None
        state, kind = m.group(1), m.group(2)
        pos = [self._unit(float(x)) for x in m.group(3, 4, 5)]
        wco = re.search(r"\|WCO:([-0-9.]+),([-0-9.]+),([-0-9.]+)", m.group(6))
        if wco:
            self._wco = [self._unit(float(x)) for x in wco.groups()]
        if kind == "WPos":
            pos = [p + w for p, w in zip(pos, self._wco, strict=True)]
        return GrblStatus(state, pos[0], self.mpos_to_deg(pos[0]))

    def _unit(self, value: float) -> float:
        return value * 25.4 if self.settings.get(13) else value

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
        self._rx.clear()
        self._pending.clear()
        self._homed = False  # a replugged board powered up again: its position is gone
        self._dirty = True

    # -- timing --------------------------------------------------------------------------------
    def _travel_s(self, distance_deg: float) -> float:
        v = max(min(self.config.speed_deg_s * 60.0, self.settings.get(110, 1e9)) / 60.0, 1e-6)
        a = max(self.settings.get(120, self.config.accel_deg_s2), 1e-6)
        return distance_deg / v + 2 * v / a

    def _homing_s(self) -> float:
        """The longest a homing cycle can take (s): GRBL searches 1.5 x $130 at $25, pulls off
        $27 twice at $25, locates within 5 x $27 at $24, waits $26 ms four times (limits.c);
        a stock build searches Z ($132) and X+Y ($130, $131) first."""
        s = self.settings
        seek, feed = max(s.get(25, 500.0), 1e-6) / 60.0, max(s.get(24, 25.0), 1e-6) / 60.0
        a = max(s.get(120, 10.0), 1e-6)
        search = 1.5 * (s.get(130, 0.0) + s.get(131, 0.0) + s.get(132, 0.0))
        pull = s.get(27, 0.0)
        ramps = 8 * seek / a
        return (
            (search + 2 * pull) / seek
            + 5 * pull / feed
            + 4 * s.get(26, 250) / 1000
            + ramps
            + (self.config.timeout_s + 2.0)
        )


__all__ = [
    "GRBL_ALARMS",
    "GRBL_ERRORS",
    "HOMED_MARK",
    "GrblStatus",
    "GrblTurntable",
    "PositionLost",
]
