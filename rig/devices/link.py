"""The rig-protocol client over any pyserial transport: one trustworthy exchange at a time.

`Link` sends a command with a fresh sequence number and waits for the reply with that number, with
a deadline on every exchange. It discards stale replies (an old sequence number), resynchronises
after garbage (the decoder drops a bad line at its terminator), resends after a NAK or a garbled
reply (the device answers a repeated sequence number from its reply cache, never executing twice),
and recovers from a reboot (a BOOT line) or a disconnect (reopen, with a deadline) by handshaking
again and calling the driver's ``on_reset`` hook (which re-homes and re-checks state) before the
command is sent again — but only a command marked ``safe``; an unsafe one (a relative move) whose
outcome is unknown raises instead of being repeated.

`Link.from_url` is the only place in rig that opens a pyserial port (`serial.serial_for_url`:
device paths, ptys, ``socket://``, ``loop://``, ``spy://``), with ``exclusive=True`` (an advisory
lock, so two processes never drive one device).
"""

from __future__ import annotations

import logging
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import serial

from rig.devices import protocol
from rig.devices.protocol import Frame, Garbled
from rig.errors import DeviceAlarm, DeviceDisconnected, DeviceError, DeviceTimeout

log = logging.getLogger(__name__)


class Transport(Protocol):
    """The part of `serial.Serial` the link uses."""

    timeout: float | None

    def write(self, data: bytes) -> int | None: ...

    def read_until(self, expected: bytes = ..., size: int | None = ...) -> bytes: ...

    def close(self) -> None: ...


class _Clock(Protocol):
    def now(self) -> float: ...

    def sleep(self, seconds: float) -> None: ...


class _MonotonicClock:
    def now(self) -> float:
        import time

        return time.monotonic()

    def sleep(self, seconds: float) -> None:
        import time

        if seconds > 0:
            time.sleep(seconds)


@dataclass(frozen=True)
class Identity:
    """What a device says it is in its HELLO reply / BOOT banner."""

    model: str
    protocol: str
    firmware: str
    serial_number: str

    def __str__(self) -> str:
        return (
            f"{self.model} {self.firmware} (serial {self.serial_number}, protocol {self.protocol})"
        )


@dataclass
class LinkStats:
    """Counters of one link (what the soak reports)."""

    commands: int = 0
    sent: int = 0
    retried: int = 0
    recovered: int = 0
    failed: int = 0
    naks: int = 0
    garbled: int = 0
    stale: int = 0
    timeouts: int = 0
    reboots: int = 0
    reconnects: int = 0
    events: list[Frame] = field(default_factory=list)


class _Resend(Exception):
    def __init__(self, reason: str, executed_unknown: bool) -> None:
        super().__init__(reason)
        self.executed_unknown = executed_unknown


class _Reset(Exception):
    """The device rebooted or the transport was reopened: its volatile state is gone.
    ``not_executed``: the command in flight certainly did not run (ERR BOOTED)."""

    def __init__(self, reason: str, not_executed: bool = False) -> None:
        super().__init__(reason)
        self.not_executed = not_executed


class Refused(DeviceError):
    """The device answered ERR; ``frame`` is its reply (``frame.args[0]`` the error code)."""

    def __init__(self, message: str, frame: Frame) -> None:
        super().__init__(message)
        self.frame = frame

    @property
    def code(self) -> str:
        return self.frame.args[0] if self.frame.args else ""


class Stopped(DeviceError):
    """A long action ended with STOPPED (an emergency stop) instead of DONE."""

    def __init__(self, message: str, position: str | None) -> None:
        super().__init__(message)
        self.position = position


class Link:
    """A rig-protocol client on one transport (see the module docstring).

    ``name`` is the device's role ("turntable") used in every error; ``clock`` gives time
    (`sim.clock` clocks or anything with now()/sleep()); ``reopen`` makes a new transport after a
    disconnect; ``expect_model`` is checked at every handshake.
    """

    def __init__(
        self,
        transport: Transport,
        *,
        name: str,
        port: str = "?",
        clock: _Clock | None = None,
        timeout_s: float = 1.0,
        retries: int = 3,
        reopen: Callable[[], Transport] | None = None,
        reconnect_s: float = 10.0,
        expect_model: str | None = None,
    ) -> None:
        self.transport: Transport | None = transport
        self.name = name
        self.port = port
        self.clock = clock or _MonotonicClock()
        self.timeout_s = timeout_s
        self.retries = retries
        self.reopen = reopen
        self.reconnect_s = reconnect_s
        self.expect_model = expect_model
        self.identity: Identity | None = None
        self.stats = LinkStats()
        self.on_reset: Callable[[], None] | None = None
        self.on_state_lost: Callable[[], None] | None = None
        """Called as soon as a reset is seen, before the re-handshake: the driver must treat
        the device's state as unknown until `on_reset` (or its own next command) restores it,
        since the restore can fail after the device already accepted the HELLO."""
        self.on_event: Callable[[Frame], None] | None = None
        self.idle_hooks: list[Callable[[], None]] = []
        self._decoder = protocol.Decoder()
        self._frames: deque[Frame | Garbled] = deque()
        self._seq = 0
        self._lock = threading.RLock()
        self._wlock = threading.Lock()
        self._recovering = False
        self.last_send = self.clock.now()
        self.last_reply = self.clock.now()
        """Clock time of the last valid reply to one of our commands (s)."""

    # -- construction --------------------------------------------------------------------
    @classmethod
    def from_url(
        cls,
        url: str,
        *,
        name: str,
        baudrate: int = 115200,
        exclusive: bool = True,
        **kwargs: Any,
    ) -> Link:
        """Open ``url`` with `serial.serial_for_url` (exclusive) and make a link on it."""

        def opener() -> Transport:
            try:
                return serial.serial_for_url(
                    url, baudrate=baudrate, timeout=0.1, write_timeout=2.0, exclusive=exclusive
                )
            except (serial.SerialException, OSError, ValueError) as exc:
                raise DeviceDisconnected(f"{name}: cannot open port {url!r} ({exc})") from None

        return cls(opener(), name=name, port=url, reopen=opener, **kwargs)

    def close(self) -> None:
        with self._lock:
            if self.transport is not None:
                try:
                    self.transport.close()
                finally:
                    self.transport = None

    # -- the exchange --------------------------------------------------------------------
    def request(
        self,
        word: str,
        *args: object,
        safe: bool = True,
        long_s: float | None = None,
        timeout_s: float | None = None,
    ) -> Frame:
        """Send one command and return its final reply (OK, or DONE for a long action).

        ``safe``: may be repeated after a reboot / unknown outcome (absolute moves, queries);
        ``long_s``: the action answers BUSY then DONE within this many seconds.
        Raises `Refused` on an ERR reply (``.frame`` and ``.code`` hold it), `DeviceAlarm`,
        `Stopped`, `DeviceTimeout` after the retries, `DeviceDisconnected` if the port does not
        come back, `DeviceError` when an unsafe command's outcome became unknown.
        """
        with self._lock:
            self.stats.commands += 1
            troubled = False
            resets = 0
            while True:
                try:
                    reply = self._exchange(word, args, safe, long_s, timeout_s)
                except _Reset as exc:
                    if self._recovering:
                        raise  # the outer request restarts the recovery
                    troubled = True
                    reason = str(exc)
                    repeatable = safe or exc.not_executed
                    while True:
                        resets += 1
                        if resets > self.retries + 1:
                            self.stats.failed += 1
                            raise DeviceError(
                                f"{self.name}: keeps resetting during {_show(word, args)} "
                                f"({reason}); giving up"
                            ) from None
                        try:
                            self._recover(reason)
                            break
                        except _Reset as again:
                            reason = str(again)
                    if not repeatable:
                        self.stats.failed += 1
                        raise DeviceError(
                            f"{self.name}: the device reset during {_show(word, args)}; "
                            "a relative action is never repeated: check the state and re-issue"
                        ) from None
                    continue
                except DeviceError:
                    if not self._recovering:
                        self.stats.failed += 1
                    raise
                if troubled or reply[1]:
                    self.stats.recovered += 1
                return reply[0]

    def _exchange(
        self,
        word: str,
        args: tuple[object, ...],
        safe: bool,
        long_s: float | None,
        timeout_s: float | None,
    ) -> tuple[Frame, bool]:
        self._seq = protocol.next_seq(self._seq)
        seq = self._seq
        line = protocol.encode_frame(seq, word, *args)
        timeout = self.timeout_s if timeout_s is None else timeout_s
        attempt = 0
        while True:
            self._send(line)
            try:
                reply = self._await(seq, self.clock.now() + timeout, word)
                break
            except _Resend as exc:
                attempt += 1
                if exc.executed_unknown and not safe:
                    raise DeviceError(
                        f"{self.name}: {exc} after {_show(word, args)}; its outcome is unknown "
                        "and a relative action is never repeated: check the state and re-issue"
                    ) from None
                if attempt > self.retries:
                    self.stats.timeouts += 1
                    raise DeviceTimeout(
                        f"{self.name}: no valid reply to {_show(word, args)} on {self.port} "
                        f"after {attempt} tries ({exc}; deadline {timeout} s each)"
                    ) from None
                self.stats.retried += 1
                log.debug("%s: resend seq %d (%s)", self.name, seq, exc)
        retried = attempt > 0
        if reply.word == protocol.ERR and reply.args[:1] == ("BOOTED",):
            # it rebooted and has not been greeted since (its BOOT line was lost): not executed
            self.stats.reboots += 1
            raise _Reset("the device answered ERR BOOTED", not_executed=True)
        if reply.word == protocol.ERR:
            raise Refused(_err_text(self.name, word, args, reply), reply)
        if reply.word == protocol.BUSY and long_s is not None:
            reply, polled = self._await_done(seq, word, args, long_s)
            retried = retried or polled
        return reply, retried

    def _await_done(
        self, seq: int, word: str, args: tuple[object, ...], long_s: float
    ) -> tuple[Frame, bool]:
        """After BUSY: wait for DONE; if it is lost or garbled, ask STATUS (a new command)."""
        deadline = self.clock.now() + long_s + self.timeout_s
        polled = False
        while True:
            try:
                reply = self._await(seq, deadline, word, done=True)
            except _Resend as exc:
                polled = True
                log.debug("%s: lost DONE of seq %d (%s): asking STATUS", self.name, seq, exc)
                status = self._status_poll()
                if status is not None:
                    return status, polled
                if self.clock.now() >= deadline:
                    raise DeviceTimeout(
                        f"{self.name}: {_show(word, args)} did not finish within {long_s:.1f} s"
                    ) from None
                continue
            if reply.word == protocol.ERR:
                if reply.args[:1] == ("STOPPED",):
                    raise Stopped(
                        f"{self.name}: {_show(word, args)} was stopped at "
                        f"{reply.args[1] if len(reply.args) > 1 else '?'}",
                        reply.args[1] if len(reply.args) > 1 else None,
                    )
                raise Refused(_err_text(self.name, word, args, reply), reply)
            return reply, polled

    def _status_poll(self) -> Frame | None:
        """A DONE-equivalent from STATUS when the action has ended, else None."""
        self._seq = protocol.next_seq(self._seq)
        seq = self._seq
        line = protocol.encode_frame(seq, "STATUS")
        for _ in range(self.retries + 1):
            self._send(line)
            try:
                st = self._await(seq, self.clock.now() + self.timeout_s, "STATUS")
            except _Resend:
                self.stats.retried += 1
                continue
            if st.word == protocol.ERR and st.args[:1] == ("BOOTED",):
                self.stats.reboots += 1  # it rebooted during the action; the banner was lost
                raise _Reset("the device answered ERR BOOTED during a long action")
            if st.word != protocol.OK or not st.args:
                return None
            state = st.args[0]
            if state in ("MOVING", "HOMING"):
                return None
            if state == "ALARM":
                raise DeviceAlarm(f"{self.name}: in alarm (status {' '.join(st.args)})")
            if st.args[2:3] == ("0",):
                # idle but not homed after a long action: it reset and the banner was lost
                self.stats.reboots += 1
                raise _Reset("the device lost its home (an unseen reset)")
            return Frame(seq, protocol.DONE, st.args[1:2])
        return None

    def _await(self, seq: int, deadline: float, word: str, done: bool = False) -> Frame:
        while True:
            item = self._next_item(deadline)
            if item is None:
                raise _Resend("timeout", executed_unknown=True)
            if isinstance(item, Garbled):
                self.stats.garbled += 1
                log.debug("%s: garbled %r (%s)", self.name, item.raw, item.reason)
                raise _Resend(f"garbled reply {item.raw!r}", executed_unknown=True)
            if item.seq is None:
                self._unprompted(item, done, word)
                continue
            if not item.is_reply:
                self.stats.stale += 1  # our own line echoed back (a loopback or an echoing tty)
                log.debug("%s: ignoring a non-reply line %s", self.name, item)
                continue
            if item.seq != seq:
                self.stats.stale += 1
                log.debug("%s: stale reply %s (waiting for seq %d)", self.name, item, seq)
                continue
            self.last_reply = self.clock.now()
            if item.word == protocol.BUSY and done:
                continue  # a replayed BUSY while waiting for DONE
            return item

    def _unprompted(self, item: Frame, done: bool, word: str) -> None:
        kind = item.word
        if kind == protocol.NAK:
            self.stats.naks += 1
            raise _Resend("NAK (the device received a garbled line)", executed_unknown=False)
        if kind == protocol.BOOT:
            if self.identity is None:  # the banner after opening the port: not a fault
                raise _Resend("boot banner before the handshake", executed_unknown=False)
            self.stats.reboots += 1
            raise _Reset(f"boot banner {' '.join(item.args)!r}")
        self.stats.events.append(item)
        if self.on_event is not None:
            self.on_event(item)
        if kind == protocol.ALARM and done:
            raise DeviceAlarm(
                f"{self.name}: alarm {' '.join(item.args)} during {word}; "
                "motion is locked until the device is homed"
            )
        if kind == protocol.STOPPED and done:
            pos = item.args[0] if item.args else None
            raise Stopped(f"{self.name}: {word} was stopped at {pos}", pos)

    # -- transport -----------------------------------------------------------------------
    def _send(self, line: bytes) -> None:
        log.debug("%s > %r", self.name, line)
        try:
            with self._wlock:
                if self.transport is None:
                    raise DeviceDisconnected(f"{self.name}: the link is closed")
                self.transport.write(line)
        except (serial.SerialException, OSError) as exc:
            self._reconnect(exc)
            raise _Reset("reconnected") from None
        self.stats.sent += 1
        self.last_send = self.clock.now()

    def send_realtime(self, byte: bytes) -> None:
        """Write realtime bytes (ESTOP) now, bypassing the exchange lock and the queue."""
        with self._wlock:
            if self.transport is None:
                raise DeviceDisconnected(f"{self.name}: the link is closed")
            try:
                self.transport.write(byte)
            except (serial.SerialException, OSError) as exc:
                raise DeviceDisconnected(f"{self.name}: cannot send ({exc})") from None

    def _next_item(self, deadline: float) -> Frame | Garbled | None:
        while not self._frames:
            remaining = deadline - self.clock.now()
            if remaining <= 0:
                return None
            if self.transport is None:
                raise DeviceDisconnected(f"{self.name}: the link is closed")
            try:
                self.transport.timeout = min(remaining, 0.2)
                data = self.transport.read_until(b"\n", 4 * protocol.MAX_LINE)
            except (serial.SerialException, OSError) as exc:
                self._reconnect(exc)
                raise _Reset("reconnected") from None
            if data:
                log.debug("%s < %r", self.name, data)
                self._frames.extend(self._decoder.feed(data))
            for hook in self.idle_hooks:
                hook()
        return self._frames.popleft()

    def _reconnect(self, cause: BaseException) -> None:
        """Reopen the port (deadline ``reconnect_s``) after it went away."""
        log.info("%s: port %s went away (%s): reconnecting", self.name, self.port, cause)
        if self.transport is not None:
            try:
                self.transport.close()
            except (serial.SerialException, OSError):
                pass
        self.transport = None
        if self.reopen is None:
            raise DeviceDisconnected(f"{self.name}: port {self.port} went away ({cause})")
        deadline = self.clock.now() + self.reconnect_s
        while True:
            try:
                self.transport = self.reopen()
                break
            except (serial.SerialException, OSError, DeviceDisconnected) as exc:
                if self.clock.now() >= deadline:
                    raise DeviceDisconnected(
                        f"{self.name}: port {self.port} did not come back within "
                        f"{self.reconnect_s} s ({exc})"
                    ) from None
                self.clock.sleep(0.1)
        self.stats.reconnects += 1
        self._decoder.reset()
        self._frames.clear()

    # -- handshake and recovery ----------------------------------------------------------
    def hello(self) -> Identity:
        """Identify the device and check its model and protocol version (raises DeviceError)."""
        reply = self.request("HELLO")
        if len(reply.args) < 4:
            raise DeviceError(f"{self.name}: {self.port} answered HELLO with {reply.args!r}")
        ident = Identity(*reply.args[:4])
        self._check_identity(ident)
        self.identity = ident
        return ident

    def _check_identity(self, ident: Identity) -> None:
        if self.expect_model is not None and ident.model != self.expect_model:
            raise DeviceError(
                f"{self.name}: {self.port} answered as {ident.model!r} (serial "
                f"{ident.serial_number}); expected a {self.expect_model!r}"
            )
        major = ident.protocol.split(".")[0]
        ours = protocol.PROTOCOL_VERSION.split(".")[0]
        if major != ours:
            raise DeviceError(
                f"{self.name}: {self.port} speaks protocol {ident.protocol!r}; this host speaks "
                f"{ours}.x (update the firmware or rig)"
            )

    def _recover(self, reason: str) -> None:
        """Re-handshake and let the driver restore its state (re-home, re-apply levels)."""
        log.info("%s: device reset (%s): re-handshaking", self.name, reason)
        self._recovering = True
        try:
            self._frames.clear()
            if self.on_state_lost is not None:
                self.on_state_lost()
            self.hello()
            if self.on_reset is not None:
                self.on_reset()
        finally:
            self._recovering = False


def _show(word: str, args: tuple[object, ...]) -> str:
    return " ".join([word, *(str(a) for a in args)])


def _err_text(name: str, word: str, args: tuple[object, ...], reply: Frame) -> str:
    return f"{name}: {_show(word, args)} refused: {' '.join(reply.args)!r}"


__all__ = ["Identity", "Link", "LinkStats", "Refused", "Stopped", "Transport"]
