"""A simulated LED light stage speaking the rig protocol, with a host watchdog.

What the simulated camera reads: ``levels`` ((K,) float64 in [0, 1], a fresh copy: the intensity
of each LED channel right now). Channels are 0-based. On the wire a level is an integer duty
0..65535 (`LEVEL_MAX`), so ``levels = duty / 65535``.

Watchdog: ``WATCHDOG MS`` arms it (0 disarms; default armed with ``watchdog_s``); if no line at
all arrives for that long while any LED is on, every LED is turned off and ``! ALARM WATCHDOG``
is sent. The emergency-stop byte turns everything off at once. A reboot turns everything off.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from rig.devices import protocol
from rig.devices.lightstage import encode_runs, pattern_levels
from rig.devices.protocol import Frame
from rig.errors import LimitError
from sim.clock import Clock
from sim.device import Reply, SimDevice

LEVEL_MAX = 65535


class SimLightStage(SimDevice):
    """K LED channels with 16-bit duty each, a watchdog, and the `Lights` role directly."""

    model = "rig-lightstage"

    def __init__(
        self,
        clock: Clock,
        *,
        channels: int = 29,  # the default bench's (rig/defaults/bench.toml)
        watchdog_s: float = 2.0,
        serial_number: str = "LS0001",
        boot_s: float = 0.2,
        patterns: Mapping[str, tuple[int, ...]] | None = None,
        rings: tuple[tuple[int, ...], ...] = (),
    ) -> None:
        self._duty = np.zeros(channels, dtype=np.int64)
        self.default_watchdog_s = watchdog_s
        self.watchdog_s = watchdog_s
        self.watchdog_trips = 0
        self._last_line = clock.now()
        self._patterns = dict(patterns or {})
        self._rings = rings
        super().__init__(clock, serial_number=serial_number, boot_s=boot_s)

    # -- state the camera reads ----------------------------------------------------------
    @property
    def levels(self) -> np.ndarray:
        """(K,) intensities in [0, 1] now."""
        self.update()
        return self._duty / LEVEL_MAX

    @property
    def channels(self) -> int:
        return len(self._duty)

    @property
    def any_on(self) -> bool:
        self.update()
        return bool(np.any(self._duty > 0))

    # -- time ----------------------------------------------------------------------------
    def update(self) -> None:
        super().update()
        if self.watchdog_s > 0 and np.any(self._duty > 0):
            if self.clock.now() >= self._last_line + self.watchdog_s:
                self._duty[:] = 0
                self._last = self._last_reply = None  # the state changed behind the cache
                self.watchdog_trips += 1
                self.send(None, protocol.ALARM, "WATCHDOG")

    def next_event_time(self) -> float | None:
        times = [t for t in (super().next_event_time(),) if t is not None]
        if self.watchdog_s > 0 and np.any(self._duty > 0):
            times.append(self._last_line + self.watchdog_s)
        return min(times) if times else None

    def on_line(self) -> None:
        self._last_line = self.clock.now()

    def on_reboot(self) -> None:
        self._duty[:] = 0
        self.watchdog_s = self.default_watchdog_s
        self._last_line = self.clock.now()

    def emergency_stop(self) -> None:
        self._duty[:] = 0
        # the state changed behind the cached reply: a resent command must run again
        self._last = None
        self._last_reply = None
        self.send(None, protocol.STOPPED, "0")

    # -- commands ------------------------------------------------------------------------
    def execute(self, frame: Frame) -> Reply:
        seq, word, args = frame.seq, frame.word, frame.args
        err = lambda *a: self.constant(self.line(seq, protocol.ERR, *a))  # noqa: E731
        ok = lambda *a: self.constant(self.line(seq, protocol.OK, *a))  # noqa: E731
        k = self.channels
        if word == "STATUS":
            return ok(str(int(np.count_nonzero(self._duty))), str(round(self.watchdog_s * 1000)))
        if word == "CH?":
            return ok(str(k))
        if word == "GET?":  # the channels that are on, as CH=DUTY / A-B=DUTY (others are 0)
            return ok(*encode_runs(self._duty))
        if word == "OFF":
            self._duty[:] = 0
            return ok()
        if word == "WATCHDOG":
            ms = _ints(args)
            if ms is None or len(ms) != 1 or not 0 <= ms[0] <= 600_000:
                return err("RANGE", "0", "600000")
            self.watchdog_s = ms[0] / 1000.0
            return ok(str(ms[0]))
        if word == "LEVELS":
            duty = _ints(args)
            if duty is None or len(duty) != k:
                return err("ARGS", str(k))
            if not all(0 <= d <= LEVEL_MAX for d in duty):
                return err("RANGE", "0", str(LEVEL_MAX))
            self._duty[:] = duty
            return ok()
        if word == "FILL":
            duty = _ints(args)
            if duty is None or len(duty) != 1:
                return err("ARGS", "DUTY")
            if not 0 <= duty[0] <= LEVEL_MAX:
                return err("RANGE", "0", str(LEVEL_MAX))
            self._duty[:] = duty[0]
            return ok()
        if word in ("SET", "ONLY"):
            pairs = []
            for a in args:
                run = _run(a)
                if run is None:
                    return err("ARGS", "CH=DUTY", "A-B=DUTY")
                pairs.append(run)
            if not pairs and word == "SET":
                return err("ARGS", "CH=DUTY", "A-B=DUTY")
            for lo, hi, d in pairs:
                if not 0 <= lo <= hi < k:
                    return err("CHANNEL", "0", str(k - 1))
                if not 0 <= d <= LEVEL_MAX:
                    return err("RANGE", "0", str(LEVEL_MAX))
            if word == "ONLY":
                self._duty[:] = 0
            for lo, hi, d in pairs:
                self._duty[lo : hi + 1] = d
            return ok()
        return super().execute(frame)

    # -- Lights role, directly (no serial) -----------------------------------------------
    def set_levels(self, levels: Mapping[int, float]) -> None:
        for ch, v in levels.items():
            if not 0 <= ch < self.channels:
                raise LimitError(
                    f"sim light stage: channel {ch} does not exist (0..{self.channels - 1})"
                )
            if not 0.0 <= v <= 1.0:
                raise LimitError(f"sim light stage: level {v:g} of channel {ch} is outside [0, 1]")
        for ch, v in levels.items():
            self._duty[ch] = round(v * LEVEL_MAX)
        self._last_line = self.clock.now()

    def pattern(self, name: str) -> None:
        levels = pattern_levels(name, self.channels, self._patterns, self._rings)
        self._duty[:] = np.round(levels * LEVEL_MAX).astype(np.int64)
        self._last_line = self.clock.now()

    def all_off(self) -> None:
        self._duty[:] = 0


def _run(token: str) -> tuple[int, int, int] | None:
    """``"5=100"`` -> (5, 5, 100); ``"8-15=65535"`` -> (8, 15, 65535); else None."""
    chans, eq, duty = token.partition("=")
    lo, dash, hi = chans.partition("-")
    nums = _ints([lo, hi if dash else lo, duty])
    if not eq or nums is None:
        return None
    return nums[0], nums[1], nums[2]


def _ints(args: tuple[str, ...] | list[str]) -> list[int] | None:
    out = []
    for a in args:
        if not a.isdigit():
            return None
        out.append(int(a))
    return out


__all__ = ["LEVEL_MAX", "SimLightStage"]
