"""The rig line protocol's framing codec (docs/protocol.md): pure bytes in, frames out, no I/O.

A line is ``SEQ WORD ARG ...*CRC\\n``: SEQ is a decimal sequence number 1..9999 (host commands and
the replies to them) or ``!`` (an unprompted device line); WORD is the command (``MOVE``) or the
reply kind (``OK``, ``ERR``, ``BUSY``, ``DONE``, ``ALARM``, ``BOOT``, ``NAK``, ``STOPPED``); ARGs
are printable ASCII tokens without spaces or ``*``; CRC is CRC-16/CCITT-FALSE (poly 0x1021, init
0xFFFF, `binascii.crc_hqx`) of every byte before the ``*``, as four upper-case hex digits. Tokens
are separated by exactly one space, so each frame has exactly one encoding. The emergency-stop byte
`ESTOP` (two 0x18 bytes in a row) bypasses the line queue; 0x18 is never part of a valid line,
and a single 0x18 (which one corrupted byte can produce) is ignored.

Any single corrupted byte makes its line invalid (a CRC-16 detects every burst of <= 16 bits, and
the strict syntax catches a corrupted separator or terminator), so `Decoder` reports it as
`Garbled` instead of a frame.
"""

from __future__ import annotations

import binascii
import re
from dataclasses import dataclass

from rig.errors import FormatError

PROTOCOL_VERSION = "1.0"
"""major.minor; a host accepts a device with the same major version."""
ESTOP_BYTE = 0x18
ESTOP = bytes([ESTOP_BYTE, ESTOP_BYTE])
"""Emergency stop: two CAN bytes in a row, acted on the moment the second arrives, even in the
middle of a line. One alone is ignored: a single corrupted byte must not stop a device."""
MAX_LINE = 250
"""Longest valid line in bytes, terminator included; longer input is garbled."""
SEQ_MAX = 9999
UNSOLICITED = "!"

OK, ERR, BUSY, DONE = "OK", "ERR", "BUSY", "DONE"
ALARM, BOOT, NAK, STOPPED = "ALARM", "BOOT", "NAK", "STOPPED"
REPLY_KINDS = frozenset({OK, ERR, BUSY, DONE, ALARM, BOOT, NAK, STOPPED})

_WORD = re.compile(rb"[A-Z][A-Z0-9?_]*")
_SEQ = re.compile(rb"[1-9][0-9]{0,3}|!")
_CRC = re.compile(rb"[0-9A-F]{4}")


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE of ``data`` (0..65535)."""
    return binascii.crc_hqx(data, 0xFFFF)


def next_seq(seq: int) -> int:
    """The sequence number after ``seq``: 1, 2, ..., 9999, 1, ..."""
    return seq % SEQ_MAX + 1


@dataclass(frozen=True)
class Frame:
    """One valid line: ``seq`` (None = unprompted ``!``), ``word``, ``args`` (strings)."""

    seq: int | None
    word: str
    args: tuple[str, ...] = ()

    def encode(self) -> bytes:
        """The exact bytes of this frame on the wire, terminator included."""
        return encode_frame(self.seq, self.word, *self.args)

    @property
    def is_reply(self) -> bool:
        return self.word in REPLY_KINDS


@dataclass(frozen=True)
class Garbled:
    """A line that failed the CRC or the syntax (``raw`` without its terminator)."""

    raw: bytes
    reason: str


def encode_frame(seq: int | None, word: str, *args: object) -> bytes:
    """Format one line. Raises `FormatError` for a value the syntax cannot carry."""
    if seq is not None and not (isinstance(seq, int) and 1 <= seq <= SEQ_MAX):
        raise FormatError(f"protocol: sequence number {seq!r} is outside 1..{SEQ_MAX}")
    tokens = [UNSOLICITED if seq is None else str(seq), word, *(str(a) for a in args)]
    body = " ".join(tokens).encode("ascii", errors="replace")
    for tok in tokens[1:]:
        if not tok or " " in tok or "*" in tok or not tok.isascii() or not tok.isprintable():
            raise FormatError(f"protocol: token {tok!r} is empty or has a space, '*' or non-ASCII")
    if not _WORD.fullmatch(word.encode("ascii", errors="replace")):
        raise FormatError(f"protocol: word {word!r} must be upper-case letters, digits, ? or _")
    line = body + b"*" + f"{crc16(body):04X}".encode() + b"\n"
    if len(line) > MAX_LINE:
        raise FormatError(f"protocol: line of {len(line)} bytes exceeds {MAX_LINE}")
    return line


def parse_line(line: bytes) -> Frame | Garbled:
    """Parse one line without its ``\\n`` terminator (a ``\\r`` just before it is allowed)."""
    if line.endswith(b"\r"):
        line = line[:-1]
    if len(line) + 1 > MAX_LINE:
        return Garbled(line, "too long")
    body, star, crc = line.rpartition(b"*")
    if not star:
        return Garbled(line, "no checksum")
    if not _CRC.fullmatch(crc):
        return Garbled(line, "malformed checksum")
    if any(b < 0x20 or b > 0x7E or b == 0x2A for b in body):
        return Garbled(line, "invalid character")
    if int(crc, 16) != crc16(body):
        return Garbled(line, "checksum mismatch")
    tokens = body.split(b" ")
    if len(tokens) < 2 or any(not t for t in tokens):
        return Garbled(line, "malformed tokens")
    if not _SEQ.fullmatch(tokens[0]) or not _WORD.fullmatch(tokens[1]):
        return Garbled(line, "malformed sequence number or word")
    seq = None if tokens[0] == b"!" else int(tokens[0])
    return Frame(seq, tokens[1].decode(), tuple(t.decode() for t in tokens[2:]))


class Decoder:
    """Incremental line splitter: `feed` bytes in any pieces, get frames / `Garbled` out.

    Empty lines are ignored. A line longer than `MAX_LINE` is reported once as garbled and the rest
    of it discarded up to the next terminator.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self._overflow = False

    def feed(self, data: bytes) -> list[Frame | Garbled]:
        out: list[Frame | Garbled] = []
        start = 0
        while True:
            end = data.find(b"\n", start)
            if end < 0:
                self._append(data[start:], out)
                return out
            self._append(data[start:end], out)
            line = bytes(self._buf)
            self._buf.clear()
            if self._overflow:
                self._overflow = False
            elif line and line != b"\r":
                out.append(parse_line(line))
            start = end + 1

    def _append(self, piece: bytes, out: list[Frame | Garbled]) -> None:
        if self._overflow:
            return
        self._buf += piece
        if len(self._buf) >= MAX_LINE:
            out.append(Garbled(bytes(self._buf[:MAX_LINE]), "too long"))
            self._buf.clear()
            self._overflow = True

    @property
    def pending(self) -> bytes:
        """Bytes of an incomplete line waiting for its terminator."""
        return bytes(self._buf)

    def flush(self) -> list[Frame | Garbled]:
        """End of stream: an incomplete line is garbled (it lost its terminator)."""
        rest = bytes(self._buf)
        self._buf.clear()
        self._overflow = False
        return [Garbled(rest, "no terminator")] if rest else []

    def reset(self) -> None:
        """Forget any partial line (after a reconnect)."""
        self._buf.clear()
        self._overflow = False


def decode_all(data: bytes) -> list[Frame | Garbled]:
    """Decode a whole byte stream; a trailing line without terminator counts as garbled."""
    dec = Decoder()
    return dec.feed(data) + dec.flush()


__all__ = [
    "ALARM",
    "BOOT",
    "BUSY",
    "DONE",
    "ERR",
    "ESTOP",
    "ESTOP_BYTE",
    "MAX_LINE",
    "NAK",
    "OK",
    "PROTOCOL_VERSION",
    "REPLY_KINDS",
    "SEQ_MAX",
    "STOPPED",
    "Decoder",
    "Frame",
    "Garbled",
    "crc16",
    "decode_all",
    "encode_frame",
    "next_seq",
    "parse_line",
]
