"""Injectable clocks: `RealClock` (monotonic wall time) and `VirtualClock` (advanced by hand).

Simulated devices, simulated ports and the serial client read time only through a clock, so a
test with a `VirtualClock` runs a 30 s move in microseconds and is never flaky. Times in seconds.
"""

from __future__ import annotations

import threading
import time
from typing import Protocol, runtime_checkable


@runtime_checkable
class Clock(Protocol):
    """Something that tells the time (s, monotonic) and can wait."""

    def now(self) -> float: ...

    def sleep(self, seconds: float) -> None: ...


class RealClock:
    """`time.monotonic` and `time.sleep`."""

    virtual = False

    def now(self) -> float:
        return time.monotonic()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)


class VirtualClock:
    """A clock that only moves when told: `sleep` and `advance_to` jump forward instantly."""

    virtual = True

    def __init__(self, start: float = 0.0) -> None:
        self._t = float(start)
        self._lock = threading.Lock()

    def now(self) -> float:
        return self._t

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            with self._lock:
                self._t += seconds

    def advance_to(self, t: float) -> None:
        """Jump to time ``t`` (s) if it is later than now."""
        with self._lock:
            self._t = max(self._t, t)


__all__ = ["Clock", "RealClock", "VirtualClock"]
