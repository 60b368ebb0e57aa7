"""Seeded fault injection for simulated serial links.

`FaultPlan` says what goes wrong and how often (probabilities per byte for dropped and corrupted
bytes, per host line for disconnects and reboots, a latency and jitter in seconds); a
`FaultInjector` draws from one seeded `numpy.random.Generator`, so a failing soak replays exactly.
Device-level faults (a stall, an alarm, a reboot mid-move) are methods of the simulated devices:
`SimTurntable.inject_stall`, `SimTurntable.inject_alarm`, `SimDevice.reboot`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class FaultPlan:
    """Fault rates: per byte (``drop``, ``corrupt``), per host line (``disconnect``, ``reboot``),
    ``latency_s`` + uniform ``jitter_s`` on every device reply, and with probability ``late`` a
    reply ``late_s`` later still (past the host's deadline); ``down_s`` a disconnect lasts."""

    drop: float = 0.0
    corrupt: float = 0.0
    disconnect: float = 0.0
    reboot: float = 0.0
    latency_s: float = 0.0
    jitter_s: float = 0.0
    down_s: float = 0.5
    late: float = 0.0
    late_s: float = 1.0
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("drop", "corrupt", "disconnect", "reboot", "late"):
            p = getattr(self, name)
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"fault plan: {name} = {p} is not a probability in [0, 1]")
        if self.drop + self.corrupt > 1.0:
            raise ValueError("fault plan: drop + corrupt exceeds 1")


class FaultInjector:
    """Applies a `FaultPlan` to bytes and lines; counts what it did."""

    def __init__(self, plan: FaultPlan | None = None) -> None:
        self.plan = plan or FaultPlan()
        self.rng = np.random.default_rng(self.plan.seed)
        self.dropped = 0
        self.corrupted = 0
        self.disconnects = 0
        self.reboots = 0
        self.late = 0
        self.enabled = True

    @property
    def active(self) -> bool:
        p = self.plan
        return self.enabled and (p.drop > 0 or p.corrupt > 0)

    def bytes(self, data: bytes) -> bytes:
        """``data`` with bytes dropped and corrupted (XOR with a random non-zero mask)."""
        if not data or not self.active:
            return data
        p = self.plan
        r = self.rng.random(len(data))
        arr = np.frombuffer(data, dtype=np.uint8).copy()
        corrupt = (r >= p.drop) & (r < p.drop + p.corrupt)
        n_corrupt = int(corrupt.sum())
        if n_corrupt:
            arr[corrupt] ^= self.rng.integers(1, 256, n_corrupt, dtype=np.uint8)
        keep = r >= p.drop
        self.dropped += int((~keep).sum())
        self.corrupted += n_corrupt
        return arr[keep].tobytes()

    def delay(self) -> float:
        """Latency (s) of one device reply."""
        p = self.plan
        delay = p.latency_s
        if p.jitter_s > 0:
            delay += p.jitter_s * float(self.rng.random())
        if p.late > 0 and self.enabled and float(self.rng.random()) < p.late:
            self.late += 1
            delay += p.late_s
        return delay

    def line_event(self) -> str | None:
        """Draw the fault (if any) that strikes as a host line goes out: "disconnect"/"reboot"."""
        p = self.plan
        if not self.enabled or (p.disconnect <= 0 and p.reboot <= 0):
            return None
        r = float(self.rng.random())
        if r < p.disconnect:
            self.disconnects += 1
            return "disconnect"
        if r < p.disconnect + p.reboot:
            self.reboots += 1
            return "reboot"
        return None


__all__ = ["FaultInjector", "FaultPlan"]
