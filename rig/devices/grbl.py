"""A turntable on GRBL 1.1 firmware (G-code over serial); satisfies `rig.devices.roles.Rotator`.

The table is GRBL's X axis in degrees (GRBL's "mm": ``$100`` steps per degree). The driver relies
only on GRBL 1.1's documented behaviour: gnea/grbl doc/markdown/interface.md (the ``ok`` /
``error:N`` per line, realtime ``?`` ``!`` ``~`` 0x18, the status report and its ``WCO:`` /
``Ov:`` fields, "a lost ``ok``" in streaming), doc/markdown/settings.md (``$10``, ``$13``,
``$2x`` homing, ``$11x`` max rates, ``$12x`` accelerations, ``$13x`` travel) and
doc/markdown/commands.md (``$G``, ``$#``, ``$I``, ``$H`` / ``$HX``, ``$X``, ``$C``), read with the
firmware (grbl/protocol.c, report.c, limits.c, motion_control.c, system.c, config.h). `sim.grbl`
simulates exactly that; docs/protocol.md section 9 and docs/real-bench.md are the users' summary.

- Replies: every line gets one ``ok`` or ``error:N``, in order (interface.md). One line is in
  flight at a time outside a resynchronisation. A serial line loses bytes, so a reply can be
  lost: after a timeout, a stray reply, an alarm or a reset the link is *resynchronised* before
  anything else is sent, never by counting replies: wait until the table is at rest, then, if
  GRBL is Idle, a sentinel ``G21 G90 F<nonce>`` + ``$G`` with a nonce unique to this resync;
  everything read until ``$G``'s ``[GC:... F<nonce> ...]`` answer and the ``ok`` right after it
  is discarded (late or orphaned replies of older lines). In Alarm or Hold: a soft reset (0x18,
  harmless at rest: the position is kept) and its banner. A moving machine is never reset.
- Units: ``$13=1`` makes GRBL report positions, offsets and ``$G``'s feed in inches (report.c
  printFloat_CoordValue / printFloat_RateValue); every line rig sends carries ``G21`` (mm in the
  block itself, whatever G20/G21 another program left), the sentinel's feed is compared in the
  reported unit, and positions are snapped to whole steps of ``$100`` (GRBL counts steps).
- Coordinates: moves are ``G21 G53 G1 X<machine deg> F<deg/min>`` (machine coordinates), so
  work offsets, G20 and G91 cannot move the table elsewhere. Positions come from ``MPos`` or, with
  ``$10`` bit 0 clear, ``WPos`` + ``WCO``. The move's deadline follows the feed override read from
  the report's ``Ov:`` field (a 10 % override makes a move 10 times longer, not a timeout).
- Angles: after ``$H`` GRBL's machine position is -``$27`` (or -``$130`` + ``$27`` when bit 0 of
  ``$23`` homes negative; limits.c limits_go_home), and that is the configured ``home_deg``;
  angle = home_deg + (MPos - MPos at home). With soft limits (``$20=1``) GRBL's travel is
  -``$130``..0: the configured limits must map inside it (checked on connect).
- Homing: ``$HX`` when GRBL has HOMING_SINGLE_AXIS_COMMANDS (``H`` in ``$I``'s OPT), else ``$H``,
  which runs config.h's HOMING_CYCLE_0/1/2 (stock: Z first, then X+Y). The deadline is GRBL's own
  longest search (limits.c): per cycle, 1.5 x the largest ``$13x`` of its axes at ``$25``
  capped by the smallest ``$11x`` (the planner limits every axis to its max rate), two pull-offs
  ``$27`` at that rate, a locate of 5 x ``$27`` at ``$24``, four ``$26`` debounces and the ramps
  of ``$12x``; so GRBL's ``ALARM:9`` always comes first, and the error says which cycle ran out
  (from when it came) and what to change. ``!`` is ignored during homing (only a reset aborts it,
  motion_control.c mc_homing_cycle): `stop` and Ctrl-C during homing send 0x18 (``ALARM:6``, not
  homed) and say so; a reset from another process during homing is reported, never re-homed.
  ``$H`` is never sent twice for one request: a lost ``ok`` is recognised by the end-of-cycle
  status report and GRBL at rest at the homed position.
- Homed: GRBL keeps its machine position across host processes but loses it at every power-up,
  and ALARM:1/3/6-9 mean it is no longer trusted. After ``$H`` rig writes a random token as G92
  offsets on the unused Y and Z axes and keeps the token, with the board's identity (``$I``) and
  port, in a small file on this host (`GrblHostState`). GRBL clears G92 at every reset and
  power-up (gcode.c gc_init), so the board is trusted as homed exactly when its G92 offsets are
  this host's token for this board: ``G92``/``$X`` from another sender cannot fake it, and `status`
  says why it trusts it (or not). A soft reset at rest keeps the home (a new token is written)
  when GRBL reports no alarm and the same position.
- Stop: the feed hold ``!``; GRBL decelerates (``Hold:1``) and then holds (``Hold:0``, position
  kept); only then the soft reset 0x18 flushes the planner (a reset during ``Hold:1`` would be a
  reset in motion: ALARM:3). ``$X`` is sent only after ALARM:2 (soft limit), which GRBL documents
  as "machine position retained, may be safely unlocked"; every other alarm needs ``$H``.
- Busy: a machine found moving (another program's move) is never touched: `status` reports Run
  and the angle (with the settings this host last read from this board); a move or home waits
  for rest.
"""

from __future__ import annotations

import itertools
import json
import logging
import math
import os
import random
import re
import threading
import time
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import serial

from rig.config import TurntableConfig
from rig.devices.link import Identity, Stopped, _MonotonicClock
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

BOOT_S = 2.5  # an Arduino boot loader is silent ~1 s after the reset that opening the port causes
RX_BUFFER = 128
AFTER_BANNER_S = 0.05
ALARM_DELAY_S = 0.5  # report.c report_alarm_message: delay_ms(500) after every ALARM line
SEARCH_SCALAR, LOCATE_SCALAR = 1.5, 5.0  # limits.c HOMING_AXIS_SEARCH/LOCATE_SCALAR
STOCK_CYCLES = ("Z", "XY")  # config.h: HOMING_CYCLE_0 (1<<Z_AXIS), HOMING_CYCLE_1 X|Y
_STATUS = re.compile(r"<([A-Za-z]+(?::\d)?)\|(MPos|WPos):([-0-9.]+),([-0-9.]+),([-0-9.]+)(.*)>")
_MOVING = ("Run", "Home", "Jog", "Hold:1")
_TOKEN_KEYS = (13, 23, 27, 100, 130)  # the settings needed to read a report without $$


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


@dataclass(frozen=True)
class GrblTableStatus:
    """What `GrblTurntable.status` says: ``state`` IDLE / MOVING / HOLD / HOMING / ALARM / CHECK,
    ``position_deg`` (nan when unknown), ``homed`` and ``note``, why the home is trusted or not
    (and what GRBL is doing when it is busy)."""

    state: str
    position_deg: float
    homed: bool
    note: str = ""


@dataclass
class _Line:
    text: str
    info: list[str] = field(default_factory=list)
    reply: str | None = None
    timed_out: bool = False


@dataclass
class _Sentinel:
    nonce: int
    either_unit: bool
    seen: bool = False
    words: list[str] = field(default_factory=list)
    done: bool = False
    discarded: int = 0
    refused: bool = False


class GrblHostState:
    """What this host keeps about the GRBL board on one port, between processes: the homed token
    (the G92 Y/Z offsets rig wrote after ``$H``, with the board's identity and when), the settings
    needed to read a status report while GRBL is too busy for ``$$``, and a homing in progress (so
    `rig turntable stop` from another terminal knows a feed hold would be ignored). ``path`` None
    keeps it in memory (the in-process simulator)."""

    def __init__(self, path: Path | None = None) -> None:
        self.path = path
        self._mem: dict[str, Any] = {}

    @classmethod
    def in_memory(cls, port: str) -> GrblHostState:
        """The record of ``port`` kept in this process (shared by every driver on it)."""
        return _MEMORY.setdefault(port, cls())

    @classmethod
    def for_port(cls, port: str, state_dir: Path | None = None) -> GrblHostState:
        """The file for ``port`` in ``state_dir`` (default ``$RIG_STATE_DIR``, else
        ``$XDG_STATE_HOME/rig``, else ``~/.local/state/rig``)."""
        if state_dir is None:
            env = os.environ.get("RIG_STATE_DIR")
            xdg = os.environ.get("XDG_STATE_HOME")
            state_dir = Path(env) if env else (Path(xdg) if xdg else Path.home() / ".local/state")
            state_dir = state_dir if env else state_dir / "rig"
        slug = re.sub(r"[^A-Za-z0-9._-]+", "_", port).strip("_") or "port"
        return cls(state_dir / f"grbl-{slug}.json")

    def load(self) -> dict[str, Any]:
        if self.path is None:
            return json.loads(json.dumps(self._mem))
        try:
            data = json.loads(self.path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            return {}
        except (OSError, ValueError) as exc:
            log.warning("grbl: cannot read %s (%s): trusting no home mark", self.path, exc)
            return {}
        return data if isinstance(data, dict) else {}

    def update(self, **values: Any) -> None:
        data = self.load()
        data.update(values)
        if self.path is None:
            self._mem = data
            return
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            tmp = self.path.with_name(self.path.name + f".{os.getpid()}.tmp")
            tmp.write_text(json.dumps(data, indent=1, sort_keys=True), encoding="utf-8")
            os.replace(tmp, self.path)
        except OSError as exc:
            log.warning("grbl: cannot write %s (%s)", self.path, exc)

    def homing_by(self) -> int | None:
        """The pid of a live process homing this board now, else None."""
        h = self.load().get("homing")
        if not isinstance(h, dict) or not isinstance(h.get("pid"), int):
            return None
        pid = h["pid"]
        if pid == os.getpid() and self.path is None:
            return pid
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return None
        except PermissionError:
            return pid
        return pid


_MEMORY: dict[str, GrblHostState] = {}


def stop_bytes(port: str, state: GrblHostState | None = None) -> tuple[bytes, str]:
    """What `rig turntable stop` writes to a GRBL board another rig process is using: the feed
    hold ``!``, or, while that process homes, a soft reset (GRBL ignores ``!`` during homing;
    only a reset aborts it), with the line saying which and why."""
    state = state or GrblHostState.for_port(port)
    pid = state.homing_by()
    if pid is not None:
        return b"\x18", (
            f"turntable: homing runs in process {pid} and GRBL ignores a feed hold while homing: "
            f"sent a soft reset (0x18) to {port}; homing aborts (ALARM:6) and the table is NOT "
            "homed"
        )
    return b"!", (
        f"turntable: stop sent to {port} (another rig process is using the port; it ends the "
        "move and reports where the table stopped)"
    )


class GrblTurntable:
    """GRBL turntable on an injected pyserial-like transport (see the module docstring).

    ``state``: the host's record of this board (default: in memory; `from_url` uses the port's
    file). ``nonces`` / ``tokens``: the sentinel's feeds and the homed token's offsets (default:
    random; tests inject fixed ones)."""

    def __init__(
        self,
        transport: Any,
        config: TurntableConfig | None = None,
        *,
        clock: Any = None,
        reopen: Any = None,
        port: str = "?",
        poll_s: float = 0.05,
        state: GrblHostState | None = None,
        nonces: Iterator[int] | None = None,
        tokens: Iterator[tuple[float, float]] | None = None,
    ) -> None:
        self.transport = transport
        self.config = config or TurntableConfig(dialect="grbl")
        self.clock = clock or _MonotonicClock()
        self.reopen = reopen
        self.port = port
        self.poll_s = poll_s
        self.state = state or GrblHostState.in_memory(port)
        rng = random.SystemRandom()
        self._nonces = nonces or (rng.randrange(1000, 10000) for _ in itertools.count())
        self._tokens = tokens or (
            (rng.randrange(10000, 99999) / 100.0, -rng.randrange(10000, 99999) / 100.0)
            for _ in itertools.count()
        )
        self.name = "turntable"
        self.idle_hooks: list[Any] = []
        self.identity: Identity | None = None
        self.settings: dict[int, float] = {}
        self.options = ""
        self.feed_override = 100.0
        """GRBL's feed override (%), from the last ``Ov:`` field of a status report."""
        self.trust = "not checked yet"
        """Why this host trusts (or not) that the board is homed: `status` shows it."""
        self.abort_note = ""
        """What happened when a homing was aborted (Ctrl-C, stop): the CLI prints it."""
        self._homed = False
        self._stop_requested = False
        self._in_move = False
        self._homing = False
        self._h_sent = False
        self._abort_requested = False
        self._where: float | None = None
        self._rx = bytearray()
        self._pending: deque[_Line] = deque()
        self._sentinel_wait: _Sentinel | None = None
        self._last_feed: float | None = None
        self._status: GrblStatus | None = None
        self._status_count = 0
        self._status_asked = 0
        self._wco_count = 0
        self._resets = 0
        self._alarms: list[int] = []
        self._critical = False
        self._dirty = True  # resynchronise before the next command
        self._wco = [0.0, 0.0, 0.0]
        self._g92 = [0.0, 0.0, 0.0]
        self._g54 = [0.0, 0.0, 0.0]
        self._busy_connect = False  # connected to a machine that was moving: identify later
        self._settings_read = False
        self._wlock = threading.Lock()
        self.resets_seen = 0
        """Resets this host did not ask for (banners, reconnects)."""
        self.stray_replies = 0
        """``ok``/``error`` lines that arrived with no line outstanding (0 on a sound link)."""
        self.late_replies = 0
        """Replies to older lines discarded by a resynchronisation (late or orphaned)."""
        self.lost_replies = 0
        """Replies that did not come in time (lost; a late one is also in `late_replies`)."""
        self.homings_sent = 0
        """``$H`` / ``$HX`` lines this driver wrote."""

    @classmethod
    def from_url(
        cls, url: str, config: TurntableConfig | None = None, *, state_dir: Path | None = None
    ) -> GrblTurntable:
        cfg = config or TurntableConfig(dialect="grbl")

        def opener() -> Any:
            try:
                return serial.serial_for_url(
                    url, baudrate=cfg.baudrate, timeout=0.1, exclusive=True
                )
            except (serial.SerialException, OSError, ValueError) as exc:
                raise DeviceDisconnected(f"turntable: cannot open port {url!r} ({exc})") from None

        state = GrblHostState.for_port(url, state_dir)
        return cls(opener(), cfg, reopen=opener, port=url, state=state)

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
    def resolution(self) -> float:
        """What one last digit of a report is (mm = deg): 0.001 mm, or 0.0001 inch with $13=1."""
        return 0.00254 if self.settings.get(13) else 0.001

    @property
    def tolerance_deg(self) -> float:
        """Half a step, plus the report's rounding (0.001 deg, or 0.0001 inch with $13=1)."""
        step = 1.0 / self.steps_per_deg
        rounding = 0.0 if step > 2 * self.resolution else 0.5 * self.resolution
        return max(self.config.tolerance_deg, 0.5 * step + rounding + 1e-9)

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
        (``$I``), read its settings (``$$``) and offsets (``$#``), check the configuration and
        the homed token. A machine found moving is left alone (see `status`)."""
        for _ in range(self.config.retries + 2):
            try:
                return self._connect()
            except (_Reset, _Silent):
                continue
            except _AlarmSeen:
                self._release_lock()
            except DeviceTimeout:  # a lost reply: resynchronise and identify again
                self._dirty = True
        raise DeviceError(f"{self.name}: {self.port} keeps resetting or alarming on connect")

    def _connect(self) -> Identity:
        if not self._settings_read:  # until $$ answers: what this host last read (units, $27)
            rec = self.state.load().get("settings", {})
            self.settings = {int(k): float(v) for k, v in rec.items()}
        self._first_contact()
        st = self._status
        if st is not None and st.state in _MOVING:
            # another program's move or homing: never reset it; identify once it is at rest
            self._busy_connect = True
            self._homed = False
            self.trust = f"not checked: GRBL is busy ({st.state}) with a move rig did not send"
            return Identity("grbl", "grbl-1.1", "?", "?")
        return self._connect_at_rest()

    def _connect_at_rest(self) -> Identity:
        self._busy_connect = False
        carried = self._sync(connecting=True)
        info = self._ask("$I")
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
        self._read_offsets()
        st = self._query_status()
        if carried and st.state == "Idle" and self._board_key() == carried:
            self._mark("kept across a soft reset at rest (no alarm, same position)")
        else:
            self._check_token(st)
        self._where = st.position_deg if self._homed else None
        return self.identity

    def _board_key(self) -> str:
        ident = self.identity
        return f"{self.port}|{ident.firmware}|{ident.serial_number}" if ident else ""

    def _check_token(self, st: GrblStatus) -> None:
        """Trust the home when GRBL's G92 Y/Z offsets are the token this host wrote after ``$H``
        on this board (and GRBL is not in alarm)."""
        rec = self.state.load()
        token = rec.get("token")
        g92 = self._g92[1:]
        tol = 2 * self.resolution
        self._homed = False
        if not self.settings.get(22):
            self.trust = "homing is disabled ($22=0)"
        elif st.state == "Alarm":
            self.trust = "GRBL is in alarm (a reset, power-up or alarm since any home)"
        elif not token:
            self.trust = "no homed token from this host for this port" + (
                f" (GRBL has G92 Y/Z {g92[0]:g}, {g92[1]:g}: another sender?)" if any(g92) else ""
            )
        elif rec.get("board") != self._board_key():
            self.trust = f"the token was written to another board ({rec.get('board')})"
        elif all(abs(a - b) <= tol for a, b in zip(g92, token, strict=True)):
            self._homed = True
            self.trust = (
                f"GRBL's G92 Y/Z offsets are the token this host wrote after $H at "
                f"{rec.get('homed_at', '?')} on this board, and GRBL clears them at every reset"
            )
        elif not any(g92):
            self.trust = "no G92 mark: GRBL reset or powered up since this host homed it"
        else:
            self.trust = (
                f"G92 Y/Z {g92[0]:g}, {g92[1]:g} are not this host's token (another G-code "
                "sender's G92?)"
            )

    def _mark(self, why: str) -> None:
        """Write a fresh random token as G92 Y/Z offsets, read it back, keep it on the host."""
        y, z = next(self._tokens)
        self._ask(f"G21 G92 Y{y:.2f} Z{z:.2f}")
        self._read_offsets()
        self.state.update(
            token=self._g92[1:],
            board=self._board_key(),
            homed_at=time.strftime("%Y-%m-%d %H:%M:%S"),
            settings={str(k): self.settings[k] for k in _TOKEN_KEYS if k in self.settings},
            wco=self._wco[1:],
        )
        self._homed = True
        self.trust = f"homed: {why}; token written as G92 Y/Z and kept on this host"

    def _token_in_wco(self) -> bool:
        """Before a reset at rest in Hold or Check ($# is refused there): the status report's
        WCO Y/Z is this host's recorded token plus G54 (a fresh report with WCO is waited for)."""
        rec = self.state.load()
        wco = rec.get("wco")
        if not wco or rec.get("board", "").split("|")[0] != self.port:
            return False
        seen = self._wco_count
        for _ in range(32):  # WCO is in every 10th report at rest, 30th when busy (report.c)
            self._query_status()
            if self._wco_count > seen:
                break
        else:
            return False
        tol = 2 * self.resolution
        return all(abs(a - b) <= tol for a, b in zip(self._wco[1:], wco, strict=True))

    def _read_settings(self) -> None:
        settings = {}
        for item in self._ask("$$"):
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
        self._settings_read = True

    def _apply_speed(self) -> None:
        """$110 (max rate, deg/min) and $120 (acceleration, deg/s^2) from the configuration,
        written only when they differ (they live in EEPROM)."""
        for key, value in ((110, self.config.speed_deg_s * 60.0), (120, self.config.accel_deg_s2)):
            if abs(self.settings[key] - value) > 5e-4:
                log.info(
                    "%s: setting $%d=%.3f (was %.3f)", self.name, key, value, self.settings[key]
                )
                self._ask(f"${key}={value:.3f}")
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

    def _read_offsets(self) -> None:
        """Work offsets from ``$#`` (G54 and G92, for WPos reports and the homed token)."""
        offsets: dict[str, list[float]] = {}
        for item in self._ask("$#"):
            m = re.fullmatch(r"\[(G5[4-9]|G92):([-0-9.]+),([-0-9.]+),([-0-9.]+)\]", item)
            if m:
                offsets[m.group(1)] = [self._unit(float(x)) for x in m.group(2, 3, 4)]
        self._g92 = offsets.get("G92", [0.0, 0.0, 0.0])
        self._g54 = offsets.get("G54", [0.0, 0.0, 0.0])
        self._wco = [a + b for a, b in zip(self._g54, self._g92, strict=True)]

    # -- Rotator -------------------------------------------------------------------------------
    def home(self) -> None:
        """``$H`` (``$HX`` when GRBL has HOMING_SINGLE_AXIS_COMMANDS); blocks until the cycle
        ends (GRBL's own longest search is the deadline); clears any alarm. Never sends ``$H``
        twice for one call unless GRBL provably did not run the first."""
        self._stop_requested = False
        self._abort_requested = False
        self.abort_note = ""
        self._where = None
        for attempt in range(self.config.retries + 1):
            try:
                if self._home():
                    return
            except _Reset:
                self.resets_seen += 1
                self._homed = False
                if attempt >= self.config.retries:
                    raise DeviceError(f"{self.name}: the board kept resetting") from None
                self._first_contact()
            except _AlarmSeen as exc:
                self._release_lock()
                raise self._homing_alarm(exc.code) from None
            except DeviceTimeout:
                self._dirty = True
                if attempt >= self.config.retries or self._h_sent:
                    raise  # a $H that GRBL may have run is never sent again
        raise DeviceError(
            f"{self.name}: homing did not start after {self.config.retries + 1} tries"
        )

    def _home(self) -> bool:
        """One homing; False when GRBL provably never ran the ``$H`` (it may be sent again)."""
        self._ready()
        if not self.settings.get(22):
            raise DeviceError(
                f"{self.name}: homing is disabled on this GRBL ($22=0); this driver needs a "
                "homing switch to know the angle: set $22=1 (docs/real-bench.md, GRBL)"
            )
        cmd = "$HX" if "H" in self.options else "$H"
        self._h_sent = False
        before = self._query_status()
        self._homed = False
        self.state.update(homing={"pid": os.getpid(), "since": time.time()})
        self._homing = True
        try:
            return self._run_homing(cmd, before)
        except KeyboardInterrupt:
            self._abort_homing("Ctrl-C")
            raise
        finally:
            self._homing = False
            self.state.update(homing=None)

    def _run_homing(self, cmd: str, before: GrblStatus) -> bool:
        cycles = ("X",) if cmd == "$HX" else STOCK_CYCLES
        limit_s = self._homing_s(cycles)
        resets, alarms = self._resets, len(self._alarms)
        tol = self.tolerance_deg
        at_home_before = before.state == "Idle" and abs(before.mpos - self.homed_mpos) <= tol
        t0 = self.clock.now()
        line = self._send(cmd)
        self._h_sent = True
        self.homings_sent += 1
        # GRBL answers a ? sent during homing when the cycle ends (one report, state Home),
        # then the line's ok; a ? right after $H could be answered before the cycle starts
        seen, next_poll, ended, others = self._status_count, t0 + 1.0, None, 0
        quiet = 3 * self.config.timeout_s + 1.0  # a late answer to a ? sent before $H is older
        while line.reply is None and self._resets == resets and len(self._alarms) == alarms:
            now = self.clock.now()
            if self._critical:
                raise _AlarmSeen(self._alarms[-1] if self._alarms else 0)
            if self._status_count > seen:
                seen, r = self._status_count, self._status
                at_home = r.state == "Idle" and abs(r.mpos - self.homed_mpos) <= tol
                if r.state == "Home" or (at_home and not at_home_before):
                    ended = ended if ended is not None else now
                elif ended is None and now > t0 + quiet:
                    others += 1  # answered at once, well after $H: GRBL is not homing
            if others >= 2 or now >= t0 + limit_s:
                break
            if ended is not None and now >= ended + self.config.timeout_s:
                break
            until = min(t0 + limit_s, next_poll)
            if ended is not None:
                until = min(until, ended + self.config.timeout_s)
            self._pump(until)
            if self.clock.now() >= next_poll:
                self._write(b"?")
                next_poll = self.clock.now() + 1.0
        elapsed = self.clock.now() - t0
        new_alarms = self._alarms[alarms:]
        if new_alarms or self._resets > resets:
            code = new_alarms[0] if new_alarms else 0
            if self._resets == resets:
                self._await_banner()  # ALARM:8/9, the line's ok, then GRBL resets itself
            self._pending.clear()
            self._dirty = True
            self._homed = False
            if code in (0, 6):
                who = (
                    "this process (stop or Ctrl-C)"
                    if self._abort_requested
                    else "another process or the reset button (rig turntable stop in another "
                    "terminal sends a reset during homing)"
                    if code == 6
                    else "a power loss or a reset of the board"
                )
                raise DeviceAlarm(
                    f"{self.name}: homing aborted after {elapsed:.1f} s: GRBL was reset during "
                    f"the cycle by {who}" + (" (ALARM:6)" if code == 6 else "") + "; the table "
                    "is NOT homed; home it again (rig turntable home)"
                )
            raise self._homing_alarm(code, elapsed, cmd)
        if line.reply is None:
            line.timed_out = True
            self._dirty = True
            if ended is None and others >= 2:
                return False  # GRBL is not homing: the $H never ran (may be sent again)
            if ended is None:
                self._abort_homing("no end within GRBL's longest homing search")
                raise DeviceTimeout(
                    f"{self.name}: no reply to {cmd!r} within {limit_s:.0f} s, GRBL's longest "
                    f"homing search for the cycles {', '.join(cycles)} ($25 capped by $11x, "
                    "$13x, $27, $24, $26): the board's config.h homes differently; rig resets "
                    "GRBL to end it (docs/real-bench.md, GRBL)"
                )
            self.lost_replies += 1
            log.warning("%s: the ok of %s was lost; checking GRBL's state", self.name, cmd)
        elif line.reply.startswith("error:"):
            code = int(line.reply[6:]) if line.reply[6:].isdigit() else -1
            raise DeviceError(
                f"{self.name}: {cmd!r} refused: {line.reply} ({GRBL_ERRORS.get(code, 'unknown')})"
            )
        if self._dirty:
            self._sync()
        st = self._query_status()
        if st.state != "Idle" or abs(st.mpos - self.homed_mpos) > tol:
            unchanged = st.state == before.state and abs(st.mpos - before.mpos) <= tol
            if line.reply is None and unchanged:
                return False  # GRBL never ran it (the line was lost on its way)
            raise DeviceError(
                f"{self.name}: after {cmd} GRBL reports {st.state} at MPos {st.mpos:g}; expected "
                f"Idle at {self.homed_mpos:g} ($27 pull-off, $23 direction)"
            )
        self._mark(f"{cmd} completed for this host")
        self._where = self.config.home_deg
        return True

    def _abort_homing(self, why: str) -> None:
        """0x18: the only way to end a homing cycle (ALARM:6, then the ``$H`` line's ``ok`` and
        a reset banner); records what happened in `abort_note`."""
        self._abort_requested = True
        resets = self._resets
        try:
            self._write(b"\x18")
            self._await_line(lambda: self._resets > resets, ALARM_DELAY_S + BOOT_S)
            self._after_banner()
        except (_Reset, DeviceError):
            pass
        finally:
            self._pending.clear()
            self._dirty = True
            self._homed = False
        self.abort_note = (
            f"homing aborted ({why}): rig sent a soft reset (0x18), GRBL's only way to end a "
            "homing cycle (it ignores a feed hold then); GRBL reports ALARM:6 and the table is "
            "NOT homed: home it again (rig turntable home)"
        )

    def _homing_alarm(
        self, code: int, elapsed: float | None = None, cmd: str = "$H"
    ) -> DeviceAlarm:
        text = GRBL_ALARMS.get(code, "unknown alarm")
        head = f"{self.name}: homing failed: GRBL ALARM:{code} ({text})"
        if elapsed is not None:
            head += f" after {elapsed:.1f} s"
        if code == 8:
            return DeviceAlarm(f"{head}; increase the pull-off $27 or check the switch wiring")
        if code != 9:
            return DeviceAlarm(f"{head}; see docs/real-bench.md, GRBL")
        single = (
            "in config.h set HOMING_CYCLE_0 to (1<<X_AXIS) and delete HOMING_CYCLE_1, or enable "
            "HOMING_SINGLE_AXIS_COMMANDS (rig then sends $HX); reflash (docs/real-bench.md, GRBL)"
        )
        cands = [("X", self._search_s("X"))]
        if cmd == "$H":
            z = self._search_s("Z")
            cands += [("Z", z), ("XY", self._cycle_s("Z") + self._search_s("XY"))]
        axis, t = min(cands, key=lambda c: abs(c[1] - elapsed) if elapsed is not None else 0)
        if axis == "Z":
            d, v = self._search_geometry("Z")
            return DeviceAlarm(
                f"{head}: that is homing cycle 0 searching Z ({SEARCH_SCALAR:g} x $132 = {d:g} at "
                f"{v:g}/min, $25 capped by $112: {t:.1f} s): stock config.h homes Z first "
                f"(HOMING_CYCLE_0 (1<<Z_AXIS)) and this table has no Z switch; {single}"
            )
        d, v = self._search_geometry(axis)
        where = "homing cycle 1 (X and Y, after Z)" if axis == "XY" else "the X search"
        return DeviceAlarm(
            f"{head}: {where} ran out ({SEARCH_SCALAR:g} x $130 = {d:g} deg at {v:g} deg/min: "
            f"{t:.1f} s) without finding the switch: check the switch and its wiring, the "
            "direction $23 and the search travel $130"
            + (f"; a table with only an X switch: {single}" if axis == "XY" else "")
        )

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
                        self.home()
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
        lost_ok = False
        try:
            self._command(f"G21 G53 G1 X{mpos:.3f} F{feed:.0f}")
        except _AlarmSeen as exc:
            raise self._alarm(exc.code, f"the move to {target:g} deg") from None
        except DeviceTimeout:
            # the line's ok is late or lost: GRBL's state says whether it runs (it is absolute)
            lost_ok = True
            self.lost_replies += 1
        start = self._status.mpos if self._status else None
        distance = abs(mpos - start) if start is not None else self.settings.get(130, 360.0)
        t0 = self.clock.now()
        margin = 2 * self.config.timeout_s + 1.0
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
                    if lost_ok:
                        raise DeviceTimeout(
                            f"{self.name}: no reply to the move to {target:g} deg and GRBL is "
                            f"idle at {st.position_deg:g} deg: resynchronising"
                        )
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
            # the deadline follows the feed override GRBL reports (Ov:), read at every poll
            if self.clock.now() > t0 + self._travel_s(distance) + margin:
                raise DeviceTimeout(
                    f"{self.name}: move to {target:g} deg did not finish "
                    f"(feed override {self.feed_override:g} %)"
                )
            self._idle()
            self.clock.sleep(self.poll_s)

    def position(self) -> float:
        """The table angle now (deg); raises `PositionLost` when the board is not homed."""
        st = self.status()
        if not st.homed:
            raise PositionLost(
                f"{self.name}: the angle is unknown: GRBL has not been homed since its last reset "
                f"or alarm ({st.state.lower()}: {st.note}); home it (rig turntable home)"
            )
        return st.position_deg

    def status(self) -> GrblTableStatus:
        """State (IDLE / MOVING / HOLD / HOMING / ALARM), angle (deg), homed and why. Never
        moves the table, and never resets a moving machine: while GRBL runs a move (another
        program's), it reports Run and the angle."""
        reset = False
        for attempt in range(self.config.retries + 2):
            try:
                if reset:
                    self._first_contact()
                    reset = False
                st = self._query_status()
                if st.state not in _MOVING:
                    if self._busy_connect:
                        self._connect_at_rest()
                        st = self._query_status()
                    elif self._dirty or self._critical:
                        self._sync()
                        st = self._query_status()
                break
            except _Reset:
                self.resets_seen += 1
                self._homed = False
                self.trust = "GRBL reset (a banner): its position is lost"
                reset = True
            except DeviceTimeout:
                self._dirty = True
                if attempt >= self.config.retries:
                    raise
            except _AlarmSeen:
                self._dirty = True
        else:
            raise DeviceError(f"{self.name}: no status from {self.port}")
        word = st.state.split(":")[0]
        state = {"Idle": "IDLE", "Run": "MOVING", "Jog": "MOVING", "Hold": "HOLD"}.get(word)
        state = state or {"Home": "HOMING"}.get(word, word.upper())
        homed = self._homed and state != "ALARM"
        note = self.trust
        position = st.position_deg
        if st.state in _MOVING and not self._homed:
            if self._busy_connect and self.settings:
                note = (
                    f"GRBL runs a move rig did not send (state {st.state}); the angle uses the "
                    "settings this host last read from this board; the home is checked at rest"
                )
            elif self._busy_connect:
                position = float("nan")
                note = (
                    f"GRBL runs a move rig did not send (state {st.state}, MPos {st.mpos:g}); the "
                    "angle is unknown until it stops (no settings read from this board yet)"
                )
        return GrblTableStatus(state, position, homed, note)

    def stop(self) -> None:
        """Feed hold (``!``) now, from any thread. A running `move_to` then waits for
        ``Hold:0``, resets the planner (0x18, position kept) and raises `Stopped`; without one,
        this call does that itself. During homing GRBL ignores ``!``: this sends the soft reset
        instead (homing aborts: ALARM:6, not homed) and `home` says so."""
        self._stop_requested = True
        try:
            if self._homing:
                self._abort_requested = True
                self._write(b"\x18")
                return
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
        """Resynchronised, identified (a machine found busy is waited for, never reset), and
        (for a move) homed and not in alarm."""
        if self._busy_connect:
            self._settle()
            self._connect_at_rest()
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
                f"position is unknown ({self.trust}); home it first (rig turntable home)"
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
        self.trust = f"GRBL ALARM:{code} since the home"
        reset = self._critical or code in (1, 2)
        if reset:
            self._release_lock()
        text = GRBL_ALARMS.get(code, "unknown alarm")
        if code == 2:
            st = self._query_status()
            if st.state == "Alarm":
                self._ask("$X")  # GRBL: "machine position retained, may be safely unlocked"
            if was_homed:
                self._mark("kept across ALARM:2 (soft limit: position retained) and $X")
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
        """Poll until the table is at rest (not Run/Home/Jog/Hold:1). A machine still moving
        after the longest move is reported, never reset."""
        t0 = self.clock.now()
        while True:
            try:
                st = self._query_status()
            except _AlarmSeen:
                self._release_lock()
                continue
            if st.state not in _MOVING:
                return st
            limit = self._travel_s(max(self.settings.get(130, 360.0), 360.0)) + 5.0
            if st.state == "Home":
                limit = max(limit, self._homing_s(STOCK_CYCLES))
            if self.clock.now() > t0 + limit:
                raise DeviceTimeout(
                    f"{self.name}: GRBL is still {st.state} after {limit:.0f} s (a move rig did not "
                    "send?); rig never resets a moving machine: wait for it to end or stop it "
                    "(rig turntable stop)"
                )
            self._idle()
            self.clock.sleep(self.poll_s)

    def _sync(self, connecting: bool = False) -> str | None:
        """Resynchronise (see the module docstring): at rest, then a sentinel or a reset. With
        ``connecting``, returns the board key whose token a reset at rest carried (else None)."""
        if self._critical:
            self._soft_reset()
        try:
            st = self._settle()
        except _Silent:
            # silent: booting, or a lock whose message we missed; only a reset wakes it
            self._soft_reset()
            st = self._settle()
        carried = None
        if st.state != "Idle":
            trusted = self._homed
            if connecting and st.state != "Alarm" and self._token_in_wco():
                trusted = True
                carried = self.state.load().get("board")
            st, kept = self._reset_at_rest(st, trusted, mark=not connecting)
            if not kept:
                carried = None
            if st.state not in ("Idle", "Alarm"):
                raise DeviceError(f"{self.name}: GRBL is {st.state} after a reset")
        else:
            self._sentinel()
        if st.state != "Idle":
            self._pending.clear()
        self._dirty = False
        return carried

    def _sentinel(self) -> None:
        """``G21 G90 F<nonce>`` + ``$G``: discard every reply until ``$G``'s answer with this
        resync's nonce and the ``ok`` after it (never counts replies)."""
        nonce = next(self._nonces)
        while self._last_feed is not None and abs(nonce - self._last_feed) < (
            3 if self.settings.get(13) else 1
        ):
            nonce = next(self._nonces)
        for line in self._pending:
            line.timed_out = True
        self._pending.clear()  # older lines: whatever they still get is discarded below
        s = _Sentinel(nonce, either_unit=not self._settings_read)
        deadline = self.clock.now() + max(self.config.timeout_s, 0.5) * 4
        resets = self._resets
        self._sentinel_wait = s
        try:
            self._write(f"G21 G90 F{nonce}\n$G\n".encode("ascii"))
            while not s.done:
                if self._resets > resets:
                    raise _Reset()
                if not self._pump(deadline):
                    self._dirty = True
                    if s.refused:  # in alarm after all (the Idle report was old)
                        raise DeviceTimeout(
                            f"{self.name}: GRBL is in alarm, not idle: resynchronising"
                        )
                    self.lost_replies += 1
                    raise DeviceTimeout(
                        f"{self.name}: no answer to the $G sentinel F{nonce} on {self.port}"
                    )
        finally:
            self._sentinel_wait = None
        self._last_feed = nonce
        self.late_replies += max(0, s.discarded - 1)  # one of them is the sentinel's own line's
        if "G21" not in s.words or "G90" not in s.words:
            raise DeviceError(f"{self.name}: GRBL did not take G21 G90 ({' '.join(s.words)})")

    def _reset_at_rest(
        self, st: GrblStatus | None = None, trusted: bool | None = None, mark: bool = True
    ) -> tuple[GrblStatus, bool]:
        """0x18 with the table at rest (Idle, Hold:0, Check, Alarm): the position is kept. The
        home is kept when it was trusted, GRBL reports no alarm and the same position (a new
        token is written unless ``mark`` is False). Returns the state after and whether kept."""
        st = st or self._settle()
        trusted = self._homed if trusted is None else trusted
        was_homed = trusted and st.state != "Alarm"
        alarms = len(self._alarms)
        self._soft_reset()
        after = self._query_status()
        same = abs(after.mpos - st.mpos) <= self.tolerance_deg
        kept = was_homed and same and after.state == "Idle" and len(self._alarms) == alarms
        if after.state == "Idle":
            self._sentinel()
        if kept and mark:
            self._mark("kept across a soft reset at rest (no alarm, same position)")
        elif not kept:
            self._homed = False
            self.trust = "a soft reset without a trusted home (or with an alarm or a moved table)"
        return after, kept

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
        if self._await_line(lambda: self._resets > resets, ALARM_DELAY_S + BOOT_S):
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
        if len(self._alarms) > alarms:
            raise _AlarmSeen(self._alarms[-1])
        return line.info

    def _ask(self, text: str) -> list[str]:
        """`_command` for a line that may be sent again (``$I``, ``$$``, ``$#``, a G92, a
        setting: the same result twice): after a lost reply, resynchronise and send it again."""
        for attempt in range(self.config.retries + 1):
            try:
                return self._command(text)
            except DeviceTimeout:
                if attempt >= self.config.retries:
                    raise
                log.warning("%s: no reply to %r: resynchronising, asking again", self.name, text)
                self._sync()
        raise AssertionError("unreachable")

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
        raise _Silent(f"{self.name}: no status report from {self.port}")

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
        s = self._sentinel_wait
        if text == "ok" or text.startswith("error:"):
            if s is not None:
                if s.seen:
                    s.done = True  # the $G's own ok, right after its answer
                else:
                    s.discarded += 1
                    s.refused = s.refused or text == "error:9"
                return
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
                self.trust = f"GRBL ALARM:{code}"
            return
        if text == "[MSG:Reset to continue]":
            self._critical = True
            return
        if text.startswith("Grbl "):
            log.info("%s: GRBL banner %r: the board reset", self.name, text)
            self._resets += 1
            self._critical = False
            self._homed = False  # until proven kept (`_reset_at_rest`) or homed again
            self.trust = "GRBL reset since (a banner): G92 and the home mark are gone"
            self._wco = [self._wco[0] - self._g92[0], self._wco[1] - self._g92[1], 0.0]
            self._g92 = [0.0, 0.0, 0.0]  # a reset clears G92 (the homed token with it)
            return
        if s is not None:
            if text.startswith("[GC:") and text.endswith("]"):
                words = text[4:-1].split()
                if any(w.startswith("F") and self._is_nonce(w, s) for w in words):
                    s.seen, s.words = True, words
            return  # anything else before the sentinel's answer belongs to older lines
        if self._pending:
            self._pending[0].info.append(text)

    def _is_nonce(self, word: str, s: _Sentinel) -> bool:
        """``F<value>`` of ``$G`` is this sentinel's feed: mm/min, or inch/min with $13=1
        (report.c printFloat_RateValue, 1 decimal); either while $13 is not known yet."""
        try:
            value = float(word[1:])
        except ValueError:
            return False
        mm = abs(value - s.nonce) <= 0.5
        inch = abs(value * 25.4 - s.nonce) <= 0.05 * 25.4 + 1e-6
        if s.either_unit:
            return mm or inch
        return inch if self.settings.get(13) else mm

    def _parse_status(self, text: str) -> GrblStatus | None:
        m = _STATUS.fullmatch(text)
        if m is None:
            return None
        state, kind, tail = m.group(1), m.group(2), m.group(6)
        try:
            pos = [self._unit(float(x)) for x in m.group(3, 4, 5)]
        except ValueError:
            return None
        wco = re.search(r"\|WCO:([-0-9.]+),([-0-9.]+),([-0-9.]+)", tail)
        if wco:
            try:
                self._wco = [self._unit(float(x)) for x in wco.groups()]
                self._wco_count += 1
            except ValueError:
                return None
        ov = re.search(r"\|Ov:(\d+),(\d+),(\d+)", tail)
        if ov:
            self.feed_override = float(ov.group(1))
        if kind == "WPos":
            pos = [p + w for p, w in zip(pos, self._wco, strict=True)]
        x = pos[0]
        spm = self.steps_per_deg
        if 1.0 / spm > 2 * self.resolution:  # GRBL counts whole steps: snap the rounding away
            x = round(x * spm) / spm
        return GrblStatus(state, x, self.mpos_to_deg(x))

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
        self.trust = "the port went away and came back (the board powered up again)"
        self._dirty = True

    # -- timing --------------------------------------------------------------------------------
    def _travel_s(self, distance_deg: float) -> float:
        """A move's duration at rig's feed, GRBL's max rate and the reported feed override."""
        feed = self.config.speed_deg_s * 60.0 * max(self.feed_override, 1.0) / 100.0
        v = max(min(feed, self.settings.get(110, 1e9)) / 60.0, 1e-6)
        a = max(self.settings.get(120, self.config.accel_deg_s2), 1e-6)
        return _ramp_s(distance_deg, v, a)

    def _axis(self, axes: str, base: int, default: float) -> list[float]:
        return [self.settings.get(base + "XYZ".index(a), default) for a in axes]

    def _search_geometry(self, axes: str) -> tuple[float, float]:
        """The first search of a homing cycle (limits.c): distance 1.5 x the largest $13x of
        its axes, at $25 capped by the smallest $11x (the planner's per-axis max rate)."""
        d = SEARCH_SCALAR * max(self._axis(axes, 130, 0.0))
        v = min([self.settings.get(25, 500.0), *self._axis(axes, 110, 1e9)])
        return d, max(v, 1e-6)

    def _search_s(self, axes: str) -> float:
        d, v = self._search_geometry(axes)
        return _ramp_s(d, v / 60.0, max(min(self._axis(axes, 120, 10.0)), 1e-6))

    def _cycle_s(self, axes: str) -> float:
        """The longest one homing cycle can take (s): the search, a pull-off $27, a locate of
        5 x $27 at $24, a pull-off, four $26 debounces (limits.c limits_go_home)."""
        s = self.settings
        vmax = min(self._axis(axes, 110, 1e9))
        a = max(min(self._axis(axes, 120, 10.0)), 1e-6)
        seek = max(min(s.get(25, 500.0), vmax), 1e-6) / 60.0
        feed = max(min(s.get(24, 25.0), vmax), 1e-6) / 60.0
        pull = s.get(27, 1.0)
        return (
            self._search_s(axes)
            + 2 * _ramp_s(pull, seek, a)
            + _ramp_s(LOCATE_SCALAR * pull, feed, a)
            + 4 * s.get(26, 250.0) / 1000.0
        )

    def _homing_s(self, cycles: tuple[str, ...]) -> float:
        """The homing deadline: every cycle at its longest, GRBL's alarm delay, a margin."""
        return sum(self._cycle_s(c) for c in cycles) + ALARM_DELAY_S + self.config.timeout_s + 2.0


class _Silent(DeviceTimeout):
    """GRBL answered no ``?`` at all (booting, a critical lock, or homing)."""


def _ramp_s(distance: float, v: float, a: float) -> float:
    """Duration of a trapezoidal move of ``distance`` at peak speed ``v`` and acceleration ``a``."""
    if distance <= 0:
        return 0.0
    if distance <= v * v / a:
        return 2.0 * math.sqrt(distance / a)
    return distance / v + v / a


__all__ = [
    "GRBL_ALARMS",
    "GRBL_ERRORS",
    "GrblHostState",
    "GrblStatus",
    "GrblTableStatus",
    "GrblTurntable",
    "PositionLost",
    "stop_bytes",
]
