"""Host a simulated device on a port: in-process (`SimPort`, pyserial-like) or on a pty.

`SimPort` has the part of the `serial.Serial` interface the rig client uses (``write``, ``read``,
``read_until``, ``in_waiting``, ``timeout``, ``reset_input_buffer``, ``flush``, ``close``,
``is_open``). Reading waits in the device's clock: with a `VirtualClock` it jumps straight to the
next thing that can happen (a reply's latency, a move ending, a watchdog, the read timeout), so
a test of a 30 s move runs instantly. A `SimConnector` opens ports to one device and models
unplugging: after a disconnect, reads and writes raise `serial.SerialException` and opening fails
until ``down_s`` has passed; re-opening may reboot the board (``reboot_on_open``, as DTR does to an
Arduino).

`PtyServer` serves a device on a pseudo-terminal (`pty.openpty`; its path is ``os.ttyname`` of the
slave side), in a thread on the real clock, so the real pyserial code path runs; `TcpServer` does
the same on a TCP port for ``socket://`` URLs.
"""

from __future__ import annotations

import logging
import os
import select
import threading
import tty

import serial

from sim.device import SimDevice
from sim.faults import FaultInjector, FaultPlan

log = logging.getLogger(__name__)


class SimConnector:
    """Opens `SimPort`s to one device; the place where unplug / replug is modelled."""

    def __init__(
        self,
        device: SimDevice,
        faults: FaultPlan | FaultInjector | None = None,
        *,
        reboot_on_open: bool = False,
        name: str = "sim",
    ) -> None:
        self.device = device
        self.clock = device.clock
        self.faults = faults if isinstance(faults, FaultInjector) else FaultInjector(faults)
        self.reboot_on_open = reboot_on_open
        self.name = name
        self.down_until: float | None = None
        self.port: SimPort | None = None
        self.opens = 0
        self.lock = threading.RLock()

    def open(self, timeout: float = 1.0) -> SimPort:
        """A new port to the device (the old one, if any, is closed)."""
        with self.lock:
            if self.down_until is not None:
                if self.clock.now() < self.down_until:
                    raise serial.SerialException(f"{self.name}: device not present (unplugged)")
                self.down_until = None
                self.device.reboot()  # a replugged USB board powers up again
            elif self.reboot_on_open and self.opens > 0:
                self.device.reboot()
            if self.port is not None:
                self.port.is_open = False
            self.opens += 1
            self.port = SimPort(self, timeout=timeout)
            return self.port

    def reboot_in(self, seconds: float) -> None:
        """Reboot the device ``seconds`` from now (as seen by the open port), e.g. mid-move."""
        with self.lock:
            if self.port is not None:
                self.port._reboot_at = self.clock.now() + seconds

    def unplug(self, down_s: float | None = None) -> None:
        """Disconnect now for ``down_s`` seconds (default: the fault plan's)."""
        with self.lock:
            self.down_until = self.clock.now() + (
                self.faults.plan.down_s if down_s is None else down_s
            )
            if self.port is not None:
                self.port.broken = True


class SimPort:
    """A pyserial-like port to an in-process simulated device (see the module docstring)."""

    def __init__(self, connector: SimConnector, *, timeout: float | None = 1.0) -> None:
        self._conn = connector
        self.device = connector.device
        self.clock = connector.clock
        self.faults = connector.faults
        self.timeout = timeout
        self.port = connector.name
        self.is_open = True
        self.broken = False
        self._rx = bytearray()
        self._pending: list[tuple[float, bytes]] = []
        self._reboot_at: float | None = None

    # -- pyserial interface --------------------------------------------------------------
    def write(self, data: bytes) -> int:
        with self._conn.lock:
            self._check()
            event = self.faults.line_event() if b"\n" in data else None
            if event == "disconnect":
                self._conn.unplug()
                self._check()
            self.device.receive(self.faults.bytes(bytes(data)))
            if event == "reboot":
                # strike somewhere in the next half second: often in the middle of a move
                self._reboot_at = self.clock.now() + 0.5 * float(self.faults.rng.random())
            self._pump()
            return len(data)

    def read(self, size: int = 1) -> bytes:
        return self._read(lambda: min(size, len(self._rx)) if len(self._rx) >= size else 0)

    def read_until(self, expected: bytes = b"\n", size: int | None = None) -> bytes:
        def ready() -> int:
            i = self._rx.find(expected)
            if i >= 0:
                n = i + len(expected)
                return n if size is None else min(n, size)
            if size is not None and len(self._rx) >= size:
                return size
            return 0

        return self._read(ready)

    @property
    def in_waiting(self) -> int:
        with self._conn.lock:
            self._check()
            self._pump()
            return len(self._rx)

    def reset_input_buffer(self) -> None:
        with self._conn.lock:
            self._pump()
            self._rx.clear()

    def reset_output_buffer(self) -> None:
        """Nothing is buffered on the way out."""

    def flush(self) -> None:
        """Writes are delivered at once."""

    def close(self) -> None:
        self.is_open = False

    # -- internals -----------------------------------------------------------------------
    def _check(self) -> None:
        if not self.is_open:
            raise serial.PortNotOpenError()
        if self.broken:
            raise serial.SerialException(f"{self.port}: device disconnected")

    def _pump(self) -> None:
        now = self.clock.now()
        if self._reboot_at is not None and now >= self._reboot_at:
            self._reboot_at = None
            self.device.reboot()
        out = self.device.read_output()
        if out:
            self._pending.append((now + self.faults.delay(), self.faults.bytes(out)))
        while self._pending and self._pending[0][0] <= now:
            self._rx += self._pending.pop(0)[1]

    def _read(self, ready) -> bytes:
        with self._conn.lock:
            self._check()
            deadline = None if self.timeout is None else self.clock.now() + self.timeout
            while True:
                self._pump()
                n = ready()
                if n:
                    out = bytes(self._rx[:n])
                    del self._rx[:n]
                    return out
                now = self.clock.now()
                if deadline is not None and now >= deadline:
                    out = bytes(self._rx)
                    self._rx.clear()
                    return out
                self._wait(now, deadline)
                self._check()

    def _wait(self, now: float, deadline: float | None) -> None:
        times = [t for t in (deadline, self.device.next_event_time(), self._reboot_at) if t]
        times += [t for t, _ in self._pending[:1]]
        target = min((t for t in times if t is not None), default=now + 0.01)
        if getattr(self.clock, "virtual", False):
            self.clock.advance_to(max(target, now + 1e-9))
        else:
            self._conn.lock.release()
            try:
                self.clock.sleep(min(max(target - now, 0.0), 0.002))
            finally:
                self._conn.lock.acquire()


class PtyServer:
    """Serve one simulated device (on a `RealClock`) on a pseudo-terminal, in a thread."""

    def __init__(self, device: SimDevice, faults: FaultPlan | FaultInjector | None = None):
        if getattr(device.clock, "virtual", False):
            raise ValueError("PtyServer: a device on a pty must run on a RealClock")
        self.device = device
        self.faults = faults if isinstance(faults, FaultInjector) else FaultInjector(faults)
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.path = os.ttyname(self._slave)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name=f"pty {self.path}", daemon=True)
        self.lock = threading.Lock()

    def start(self) -> PtyServer:
        if not self._thread.is_alive():
            self._thread.start()
        return self

    def __enter__(self) -> PtyServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass

    def reboot(self) -> None:
        """Power-cycle the device now (from any thread)."""
        with self.lock:
            self.device.reboot()

    def _serve(self) -> None:
        clock = self.device.clock
        while not self._stop.is_set():
            nxt = self.device.next_event_time()
            wait = 0.01 if nxt is None else min(max(nxt - clock.now(), 0.0), 0.01)
            try:
                readable, _, _ = select.select([self._master], [], [], wait)
            except (OSError, ValueError):
                return
            with self.lock:
                if readable:
                    try:
                        data = os.read(self._master, 4096)
                    except OSError:
                        return
                    self.device.receive(self.faults.bytes(data))
                out = self.device.read_output()
            if out:
                delay = self.faults.delay()
                if delay > 0:
                    clock.sleep(delay)
                try:
                    os.write(self._master, self.faults.bytes(out))
                except OSError:
                    return


class TcpServer:
    """Serve one simulated device (on a `RealClock`) on a TCP port of 127.0.0.1, one client at a
    time, so ``socket://127.0.0.1:PORT`` URLs run the real pyserial socket transport."""

    def __init__(
        self,
        device: SimDevice,
        faults: FaultPlan | FaultInjector | None = None,
        port: int = 0,
    ) -> None:
        import socket

        if getattr(device.clock, "virtual", False):
            raise ValueError("TcpServer: a device on a socket must run on a RealClock")
        self.device = device
        self.faults = faults if isinstance(faults, FaultInjector) else FaultInjector(faults)
        self._listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._listener.bind(("127.0.0.1", port))
        self._listener.listen(1)
        self.port = self._listener.getsockname()[1]
        self.url = f"socket://127.0.0.1:{self.port}"
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name=f"tcp {self.port}", daemon=True)

    def start(self) -> TcpServer:
        if not self._thread.is_alive():
            self._thread.start()
        return self

    def __enter__(self) -> TcpServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self._listener.close()

    def _serve(self) -> None:
        clock = self.device.clock
        while not self._stop.is_set():
            readable, _, _ = select.select([self._listener], [], [], 0.05)
            if not readable:
                continue
            conn, _ = self._listener.accept()
            with conn:
                while not self._stop.is_set():
                    nxt = self.device.next_event_time()
                    wait = 0.01 if nxt is None else min(max(nxt - clock.now(), 0.0), 0.01)
                    readable, _, _ = select.select([conn], [], [], wait)
                    if readable:
                        data = conn.recv(4096)
                        if not data:
                            break  # the client went away; wait for the next one
                        self.device.receive(self.faults.bytes(data))
                    out = self.device.read_output()
                    if out:
                        try:
                            conn.sendall(self.faults.bytes(out))
                        except OSError:
                            break


def serve_pty(device: SimDevice, faults: FaultPlan | None = None) -> PtyServer:
    """Start serving ``device`` on a new pty; read its path from ``.path``; ``.close()`` ends."""
    return PtyServer(device, faults).start()


__all__ = ["PtyServer", "SimConnector", "SimPort", "TcpServer", "serve_pty"]
