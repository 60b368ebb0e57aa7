"""What every simulated serial device shares: an input decoder, an output buffer, booting, and
the rig-protocol reply cache (a resent line with the same sequence number is answered again from
the cache, never executed twice).

A device is passive: the port that hosts it (`sim.serial_sim`) calls `receive(bytes)` with what
the host wrote, `update()` to let simulated time act (moves finish, watchdogs expire), and
`read_output()` for what the device says; `next_event_time()` tells a virtual-clock port how far
it may jump.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

from rig.devices import protocol
from rig.devices.protocol import Frame, Garbled
from sim.clock import Clock

log = logging.getLogger(__name__)

Reply = Callable[[], list[bytes]]


class SimDevice:
    """Base of `SimTurntable` and `SimLightStage` (rig protocol); subclasses add commands.

    Reply cache: a command whose sequence number, word and arguments equal the last one's is
    answered from the cache, not executed again; queries (``...?``, STATUS, HELLO, PING) are
    always answered afresh, so a resent query never reports a stale state.
    """

    model = "rig-device"
    firmware = "sim-1.0"
    protocol_version = protocol.PROTOCOL_VERSION

    def __init__(self, clock: Clock, *, serial_number: str = "SIM0001", boot_s: float = 0.2):
        self.clock = clock
        self.serial_number = serial_number
        self.boot_s = boot_s
        self._out = bytearray()
        self._decoder = protocol.Decoder()
        self._can_run = 0
        self._boot_done: float | None = None
        self._last: tuple[int, str, tuple[str, ...]] | None = None
        self._last_reply: Reply | None = None
        self.boots = 0
        """How many times the device has (re)booted since it was made."""
        self.executed: list[Frame] = []
        """Every command frame the device executed (replays of a cached reply are not here)."""
        self.replays = 0
        self.naks = 0
        self.greeted = False
        """False from power-up until the host's HELLO: until then every other command is
        answered ``ERR BOOTED`` (so a host that missed the BOOT line still learns of it)."""
        self._emit_boot()

    # -- what the port calls -------------------------------------------------------------
    @property
    def booting(self) -> bool:
        return self._boot_done is not None and self.clock.now() < self._boot_done

    def receive(self, data: bytes) -> None:
        """Bytes the host wrote (after any injected faults)."""
        self.update()
        if self.booting:
            return  # a board that is still booting hears nothing
        for b in data:  # realtime: two CAN bytes in a row, anywhere in the stream
            if b == protocol.ESTOP_BYTE:
                self._can_run += 1
                if self._can_run == 2:
                    self._can_run = 0
                    self.emergency_stop()
            else:
                self._can_run = 0
        for item in self._decoder.feed(data):
            self.on_line()
            if isinstance(item, Garbled):
                self.naks += 1
                log.debug("%s: garbled line %r (%s): NAK", self.model, item.raw, item.reason)
                self.send(None, protocol.NAK)
            else:
                self._dispatch(item)

    def update(self) -> None:
        """Let simulated time act; subclasses extend this."""
        if self._boot_done is not None and self.clock.now() >= self._boot_done:
            self._boot_done = None
            self.on_booted()

    def next_event_time(self) -> float | None:
        """When the device will next change on its own (s, clock time), or None."""
        return self._boot_done

    def read_output(self) -> bytes:
        """Everything the device has said since the last call."""
        self.update()
        out = bytes(self._out)
        self._out.clear()
        return out

    def reboot(self) -> None:
        """Power-cycle: all volatile state is lost; a BOOT banner follows after ``boot_s``."""
        self.boots += 1
        self._decoder.reset()
        self._out.clear()
        self._last = None
        self._last_reply = None
        self.greeted = False
        self.on_reboot()
        self._emit_boot()

    # -- for subclasses ------------------------------------------------------------------
    def identity(self) -> tuple[str, ...]:
        return (self.model, self.protocol_version, self.firmware, self.serial_number)

    def send(self, seq: int | None, word: str, *args: object) -> None:
        self._out += protocol.encode_frame(seq, word, *args)

    def line(self, seq: int | None, word: str, *args: object) -> bytes:
        return protocol.encode_frame(seq, word, *args)

    def on_booted(self) -> None:
        """Booting finished: announce it."""
        self.send(None, protocol.BOOT, *self.identity())

    def emergency_stop(self) -> None:
        """The ESTOP sequence arrived."""

    def on_line(self) -> None:
        """Any line arrived (valid or not): keep-alive hook."""

    def on_reboot(self) -> None:
        """Reset volatile state."""

    def execute(self, frame: Frame) -> Reply:
        """Run one command; return a callable that produces its reply line(s) (for replays)."""
        if frame.word == "HELLO":
            return self.constant(self.line(frame.seq, protocol.OK, *self.identity()))
        if frame.word == "PING":
            return self.constant(self.line(frame.seq, protocol.OK))
        return self.constant(self.line(frame.seq, protocol.ERR, "UNKNOWN", frame.word))

    @staticmethod
    def constant(*lines: bytes) -> Reply:
        return lambda: list(lines)

    # -- internals -----------------------------------------------------------------------
    def _emit_boot(self) -> None:
        self._boot_done = self.clock.now() + self.boot_s
        if self.boot_s <= 0:
            self.update()

    def _dispatch(self, frame: Frame) -> None:
        if frame.seq is None:
            self.send(None, protocol.ERR, "SEQ", "missing")
            return
        if not self.greeted and frame.word != "HELLO":
            self.send(frame.seq, protocol.ERR, "BOOTED")
            return
        if frame.word == "HELLO":
            self.greeted = True
        key = (frame.seq, frame.word, frame.args)
        query = frame.word.endswith("?") or frame.word in ("STATUS", "HELLO", "PING")
        if key == self._last and self._last_reply is not None and not query:
            self.replays += 1
            log.debug("%s: replay of seq %d", self.model, frame.seq)
        else:
            self.executed.append(frame)
            self._last = key
            self._last_reply = self.execute(frame)
        for line in self._last_reply():
            self._out += line


__all__ = ["SimDevice"]
