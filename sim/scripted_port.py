"""A scripted fake port for transcript tests (in the style of pymeasure's ``expected_protocol``).

``ScriptedPort(pairs, clock)`` holds the exact ``(sent, reply)`` byte pairs of a conversation.
Every write must continue the next expected ``sent`` bytes exactly (anything else fails at once,
naming the pair); when a ``sent`` is complete its ``reply`` becomes readable. A pair with
``sent=None`` is an unprompted device line, readable right after the pair before it. ``reply=None``
means the device stays silent: a read then waits out its timeout (on the clock: a `VirtualClock`
jumps) and returns nothing. `assert_done` fails if a pair is unused or a reply byte is unread.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import serial


def ref_crc(data: bytes) -> int:
    """CRC-16/CCITT-FALSE bit by bit (poly 0x1021, init 0xFFFF): an independent reference for
    building expected transcripts, deliberately not `rig.devices.protocol.crc16`."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else crc << 1
            crc &= 0xFFFF
    return crc


def ref_line(text: str) -> bytes:
    """The wire bytes of the rig-protocol line ``text`` (``"5 MOVE 45.000"``)."""
    body = text.encode("ascii")
    return body + b"*" + f"{ref_crc(body):04X}".encode() + b"\n"


class ScriptError(AssertionError):
    """The conversation differed from the script."""


class ScriptedPort:
    """See the module docstring. ``disconnect_after`` (a pair index) makes I/O raise afterwards."""

    def __init__(
        self,
        pairs: Sequence[tuple[bytes | None, bytes | None]],
        clock: Any,
        *,
        timeout: float | None = 1.0,
    ) -> None:
        self.pairs = list(pairs)
        self.clock = clock
        self.timeout = timeout
        self.is_open = True
        self.unplugged = False
        """Set it to make every read and write raise `serial.SerialException` (a yanked cable)."""
        self.port = "scripted"
        self._next = 0
        self._partial = b""
        self._rx = bytearray()
        self.written = bytearray()
        self._release_unprompted()

    def _release_unprompted(self) -> None:
        while self._next < len(self.pairs) and self.pairs[self._next][0] is None:
            reply = self.pairs[self._next][1]
            self._rx += reply or b""
            self._next += 1

    def write(self, data: bytes) -> int:
        if not self.is_open:
            raise serial.PortNotOpenError()
        if self.unplugged:
            raise serial.SerialException("scripted: device disconnected")
        self.written += data
        pending = self._partial + bytes(data)
        while pending:
            if self._next >= len(self.pairs):
                raise ScriptError(f"unexpected write {pending!r}: the script is finished")
            expected = self.pairs[self._next][0]
            assert expected is not None
            if expected.startswith(pending):
                if pending == expected:
                    self._rx += self.pairs[self._next][1] or b""
                    self._next += 1
                    self._release_unprompted()
                    pending = b""
                break
            if pending.startswith(expected):
                self._rx += self.pairs[self._next][1] or b""
                self._next += 1
                self._release_unprompted()
                pending = pending[len(expected) :]
                continue
            raise ScriptError(
                f"pair {self._next}: expected the host to send {expected!r}, it sent {pending!r}"
            )
        self._partial = pending
        return len(data)

    def read(self, size: int = 1) -> bytes:
        return self._take(lambda: min(size, len(self._rx)))

    def read_until(self, expected: bytes = b"\n", size: int | None = None) -> bytes:
        def n() -> int:
            i = self._rx.find(expected)
            if i >= 0:
                k = i + len(expected)
                return k if size is None else min(k, size)
            return len(self._rx) if size is not None and len(self._rx) >= size else 0

        return self._take(n)

    def _take(self, n_ready: Any) -> bytes:
        if not self.is_open:
            raise serial.PortNotOpenError()
        if self.unplugged:
            raise serial.SerialException("scripted: device disconnected")
        n = n_ready()
        if n == 0:
            # nothing more will come before the timeout: wait it out, return what there is
            if self.timeout:
                self.clock.sleep(self.timeout)
            out = bytes(self._rx)
            self._rx.clear()
            return out
        out = bytes(self._rx[:n])
        del self._rx[:n]
        return out

    @property
    def in_waiting(self) -> int:
        return len(self._rx)

    def reset_input_buffer(self) -> None:
        self._rx.clear()

    def flush(self) -> None:
        """Nothing to flush."""

    def close(self) -> None:
        self.is_open = False

    def assert_done(self) -> None:
        """Fail unless every pair was used and every reply byte read."""
        if self._partial:
            raise ScriptError(f"the host sent an incomplete line {self._partial!r}")
        if self._next < len(self.pairs):
            raise ScriptError(
                f"{len(self.pairs) - self._next} scripted pair(s) unused, first: "
                f"{self.pairs[self._next]!r}"
            )
        if self._rx:
            raise ScriptError(f"reply bytes left unread: {bytes(self._rx)!r}")


__all__ = ["ScriptError", "ScriptedPort", "ref_crc", "ref_line"]
