"""The LED light-stage driver over the rig protocol; satisfies `rig.devices.roles.Lights`.

Channels are 0-based; an intensity is in [0, 1] and goes on the wire as a 16-bit duty
(round(level * 65535)). The driver keeps the levels it asked for, so after a reboot or a
reconnect `_restore` re-arms the watchdog and sets them again (an absolute, repeatable command).
From the moment a reset is seen until a command that sets every channel has succeeded, the
levels are unknown (the restore itself can fail after the stage accepted the HELLO, and a later
single-channel SET would then leave the others dark): the next `set_levels` sends all of them.

Patterns (`pattern_levels`): ``all``, ``off``, ``led:K``, ``leds:A,B,C``, ``ring:R`` (the rings of
the configuration) and the names in ``[lightstage.patterns]`` of rig.toml, each at full level.

Watchdog: the stage turns every LED off when no line arrives for ``watchdog_s``. `keepalive`
sends PING when a quarter of that has passed since the last good reply; the link calls it while it waits
(`Link.idle_hooks`), and `start_keepalive` runs it in a thread for long host-side pauses.
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Mapping, Sequence

import numpy as np

from rig.config import LightStageConfig
from rig.devices.link import Identity, Link
from rig.errors import DeviceError, LimitError

log = logging.getLogger(__name__)

MODEL = "rig-lightstage"
LEVEL_MAX = 65535
_SET_CHUNK = 8  # channels per SET / ONLY line (short lines survive a noisy link)


def encode_runs(duty: Sequence[int] | np.ndarray) -> list[str]:
    """The non-zero channels as wire tokens: ``CH=DUTY``, or ``A-B=DUTY`` for a run of equal
    duties on consecutive channels. [0, 9, 9, 9, 0, 5] -> ["1-3=9", "5=5"]."""
    out: list[str] = []
    ch, n = 0, len(duty)
    while ch < n:
        d = int(duty[ch])
        end = ch
        while end + 1 < n and int(duty[end + 1]) == d:
            end += 1
        if d:
            out.append(f"{ch}={d}" if end == ch else f"{ch}-{end}={d}")
        ch = end + 1
    return out


def decode_runs(tokens: Sequence[str], channels: int) -> np.ndarray:
    """(K,) duties from `encode_runs` tokens; raises ValueError on a malformed token."""
    out = np.zeros(channels, dtype=np.int64)
    for tok in tokens:
        chans, eq, duty = tok.partition("=")
        lo, dash, hi = chans.partition("-")
        hi = hi if dash else lo
        if not (eq and lo.isdigit() and hi.isdigit() and duty.isdigit()):
            raise ValueError(tok)
        a, b = int(lo), int(hi)
        if not 0 <= a <= b < channels or int(duty) > LEVEL_MAX:
            raise ValueError(tok)
        out[a : b + 1] = int(duty)
    return out


def pattern_names(
    channels: int,
    patterns: Mapping[str, Sequence[int]],
    rings: Sequence[Sequence[int]],
) -> list[str]:
    """The valid pattern names, for error messages and `rig lights --help`."""
    names = ["all", "off", f"led:K (K = 0..{channels - 1})", "leds:A,B,..."]
    if rings:
        names.append(f"ring:R (R = 0..{len(rings) - 1})")
    return names + sorted(patterns)


def pattern_levels(
    name: str,
    channels: int,
    patterns: Mapping[str, Sequence[int]],
    rings: Sequence[Sequence[int]],
) -> np.ndarray:
    """(K,) levels in [0, 1] of the named pattern (see the module docstring)."""
    out = np.zeros(channels)
    kind, _, arg = name.partition(":")

    def bad() -> LimitError:
        return LimitError(
            f"light stage: unknown pattern {name!r}; valid: "
            f"{', '.join(pattern_names(channels, patterns, rings))}"
        )

    if name == "all":
        out[:] = 1.0
    elif name == "off":
        pass
    elif kind in ("led", "leds") and arg:
        try:
            idx = [int(x) for x in arg.split(",")]
        except ValueError:
            raise bad() from None
        if kind == "led" and len(idx) != 1:
            raise bad()
        for i in idx:
            if not 0 <= i < channels:
                raise LimitError(
                    f"light stage: pattern {name!r} names LED {i}; channels are 0..{channels - 1}"
                )
        out[idx] = 1.0
    elif kind == "ring" and arg:
        if not arg.isdigit() or int(arg) >= len(rings):
            raise LimitError(
                f"light stage: pattern {name!r}: rings are 0..{len(rings) - 1}"
                if rings
                else f"light stage: pattern {name!r}: this stage has no rings configured"
            )
        out[list(rings[int(arg)])] = 1.0
    elif name in patterns:
        out[list(patterns[name])] = 1.0
    else:
        raise bad()
    return out


class LightStage:
    """A rig-protocol light stage (see the module docstring)."""

    def __init__(self, link: Link, config: LightStageConfig) -> None:
        self.link = link
        self.config = config
        self.name = link.name
        self._levels = np.zeros(config.channels)
        self._watchdog_ms = round(config.watchdog_s * 1000)
        self._keepalive_thread: threading.Thread | None = None
        self._keepalive_stop = threading.Event()
        self.watchdog_trips = 0
        self._unsure = False
        link.expect_model = MODEL
        link.on_reset = self._restore
        link.on_state_lost = self._state_lost
        link.on_event = self._event

    @classmethod
    def from_url(cls, url: str, config: LightStageConfig, **kwargs: object) -> LightStage:
        link = Link.from_url(
            url,
            name="light stage",
            baudrate=config.baudrate,
            timeout_s=config.timeout_s,
            retries=config.retries,
            **kwargs,  # type: ignore[arg-type]
        )
        return cls(link, config)

    @property
    def identity(self) -> Identity | None:
        """What the device said it is at the last handshake."""
        return self.link.identity

    @property
    def channels(self) -> int:
        return self.config.channels

    @property
    def led_positions(self) -> np.ndarray:
        """(K, 3) LED positions in metres, world frame (from the configuration)."""
        return self.config.led_positions

    @property
    def levels(self) -> np.ndarray:
        """(K,) levels this host last set (a copy)."""
        return self._levels.copy()

    # -- setup ---------------------------------------------------------------------------
    def connect(self) -> Identity:
        """Handshake, check the channel count, arm the watchdog, everything off."""
        ident = self.link.hello()
        n = int(self.link.request("CH?").args[0])
        if n != self.channels:
            raise DeviceError(
                f"{self.name}: the device has {n} channels; the configuration has {self.channels}"
            )
        self.link.request("WATCHDOG", self._watchdog_ms)
        self.all_off()
        return ident

    def _event(self, frame) -> None:
        if frame.word == "ALARM" and frame.args[:1] == ("WATCHDOG",):
            log.warning("%s: the watchdog turned every LED off (the host was silent)", self.name)
            self.watchdog_trips += 1
            self._levels[:] = 0.0

    def _state_lost(self) -> None:
        """A reset: the stage is dark until `_restore` (or the next full command) succeeds."""
        self._unsure = True

    def _restore(self) -> None:
        self.link.request("WATCHDOG", self._watchdog_ms)
        self._send_all(self._levels)

    # -- Lights --------------------------------------------------------------------------
    def set_levels(self, levels: Mapping[int, float]) -> None:
        """Set the given channels (0-based) to levels in [0, 1]; the others keep theirs."""
        items = sorted(levels.items())
        for ch, v in items:
            if not (isinstance(ch, int | np.integer) and 0 <= ch < self.channels):
                raise LimitError(
                    f"{self.name}: channel {ch!r} does not exist; channels are "
                    f"0..{self.channels - 1}"
                )
            if not (math.isfinite(v) and 0.0 <= v <= 1.0):
                raise LimitError(f"{self.name}: level {v!r} of channel {ch} is outside [0, 1]")
        updated = np.round(self._levels * LEVEL_MAX).astype(np.int64)
        mask = np.zeros(self.channels, dtype=bool)
        for ch, v in items:
            updated[ch] = _duty(v)
            mask[ch] = True
        if self._unsure:  # a failed command left the stage's state unknown: send all of it
            self._send_all(updated / LEVEL_MAX)
            return
        # runs of equal duty on consecutive requested channels, a few per line
        masked = np.where(mask, updated, 0)
        tokens = encode_runs(masked)
        zeros = [ch for ch in np.flatnonzero(mask) if updated[ch] == 0]
        tokens += [f"{ch}=0" for ch in zeros]
        for start in range(0, len(tokens), _SET_CHUNK):
            self._request("SET", *tokens[start : start + _SET_CHUNK])
        self._levels = updated / LEVEL_MAX

    def set_all(self, levels: Sequence[float] | np.ndarray) -> None:
        """Set every channel at once: (K,) levels in [0, 1]."""
        arr = np.asarray(levels, dtype=np.float64)
        if arr.shape != (self.channels,):
            raise LimitError(f"{self.name}: expected {self.channels} levels, got shape {arr.shape}")
        if not np.all(np.isfinite(arr)) or arr.min() < 0 or arr.max() > 1:
            raise LimitError(f"{self.name}: levels must be in [0, 1]")
        self._send_all(arr)

    def pattern(self, name: str) -> None:
        """Light a named pattern (every other LED off)."""
        c = self.config
        self._send_all(pattern_levels(name, self.channels, c.patterns, c.rings))

    def all_off(self) -> None:
        self._request("OFF")
        self._levels[:] = 0.0
        self._unsure = False

    def _request(self, word: str, *args: object) -> None:
        """A command that changes levels; if it fails, the stage's state is unknown until the
        next command that sets every channel."""
        try:
            self.link.request(word, *args)
        except DeviceError:
            self._unsure = True
            raise

    def read_levels(self) -> np.ndarray:
        """(K,) levels the device reports now."""
        args = self.link.request("GET?").args
        try:
            return decode_runs(args, self.channels) / LEVEL_MAX
        except ValueError as exc:
            raise DeviceError(
                f"{self.name}: GET? answered {' '.join(args)!r}; bad token {exc}"
            ) from None

    def _send_all(self, levels: np.ndarray) -> None:
        """Every channel at once, in the shortest form: FILL, ONLY (sparse) or LEVELS."""
        duty = [_duty(v) for v in levels]
        runs = encode_runs(duty)
        if len(set(duty)) == 1:
            self._request("FILL", duty[0])
        elif len(runs) <= _SET_CHUNK:
            self._request("ONLY", *runs)
        else:
            self._request("LEVELS", *duty)
        self._levels = np.array(duty, dtype=np.float64) / LEVEL_MAX
        self._unsure = False

    # -- watchdog ------------------------------------------------------------------------
    def keepalive(self) -> None:
        """PING when a quarter of the watchdog period has passed since the last good reply;
        with a short deadline, so a lost PING is resent well before the watchdog expires."""
        if self._watchdog_ms <= 0 or self.link.transport is None:
            return
        period = self._watchdog_ms / 1000.0
        if self.link.clock.now() - self.link.last_reply >= period / 4:
            self.link.request("PING", timeout_s=min(self.link.timeout_s, period / 8))

    def keepalive_hook(self) -> None:
        """`keepalive` for another device's wait loop: a failure is logged, never raised there."""
        try:
            self.keepalive()
        except DeviceError as exc:
            log.warning("%s: keep-alive failed: %s", self.name, exc)

    def start_keepalive(self) -> None:
        """Keep the watchdog fed from a background thread (real clock)."""
        if self._keepalive_thread is not None:
            return
        period = max(self._watchdog_ms / 4000.0, 0.05)

        def run() -> None:
            while not self._keepalive_stop.wait(period):
                try:
                    self.keepalive()
                except DeviceError as exc:  # the main thread will see the fault itself
                    log.warning("%s: keep-alive failed: %s", self.name, exc)

        self._keepalive_thread = threading.Thread(
            target=run, name="lightstage keepalive", daemon=True
        )
        self._keepalive_thread.start()

    def close(self) -> None:
        """Everything off, stop the keep-alive, close the port."""
        self._keepalive_stop.set()
        if self._keepalive_thread is not None:
            self._keepalive_thread.join(timeout=2.0)
        try:
            if self.link.transport is not None:
                self.all_off()
        finally:
            self.link.close()


def _duty(v: float) -> int:
    return round(float(v) * LEVEL_MAX)


__all__ = [
    "LEVEL_MAX",
    "MODEL",
    "LightStage",
    "decode_runs",
    "encode_runs",
    "pattern_levels",
    "pattern_names",
]
