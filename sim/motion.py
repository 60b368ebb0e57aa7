"""The motion model the simulated turntables share: a trapezoidal move (`Motion`), a braking ramp
(`Ramp`, a feed hold or a reset in motion) and a standstill (`Still`, a homing debounce), each a
function of the (injected) clock's time; `motion_velocity` is the signed speed of any of them.
Positions in deg, times in s. Used by `sim.turntable` (both dialects) and `sim.grbl`."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Motion:
    """A trapezoidal move from ``p0`` to ``p1`` (deg) starting at ``t0`` (s), peak speed ``v``
    (deg/s) and acceleration ``a`` (deg/s^2); triangular when the move is too short to cruise."""

    t0: float
    p0: float
    p1: float
    v: float
    a: float

    @property
    def _ramp(self) -> tuple[float, float, float]:
        d = abs(self.p1 - self.p0)
        if d <= self.v * self.v / self.a:  # never reaches v: triangle
            ta = math.sqrt(d / self.a)
            return ta, 0.0, self.a * ta
        ta = self.v / self.a
        return ta, (d - self.v * ta) / self.v, self.v

    @property
    def duration(self) -> float:
        ta, tc, _ = self._ramp
        return 2 * ta + tc

    @property
    def end(self) -> float:
        return self.t0 + self.duration

    def at(self, t: float) -> float:
        """Angle (deg) at time ``t`` (s)."""
        ta, tc, vp = self._ramp
        s = min(max(t - self.t0, 0.0), 2 * ta + tc)
        if s < ta:
            x = 0.5 * self.a * s * s
        elif s < ta + tc:
            x = 0.5 * self.a * ta * ta + vp * (s - ta)
        else:
            r = 2 * ta + tc - s
            x = abs(self.p1 - self.p0) - 0.5 * self.a * r * r
        return self.p0 + math.copysign(x, self.p1 - self.p0)


@dataclass(frozen=True)
class Ramp:
    """Braking from ``p0`` at signed speed ``v0`` (deg/s) with deceleration ``a`` from ``t0``."""

    t0: float
    p0: float
    v0: float
    a: float

    @property
    def end(self) -> float:
        return self.t0 + abs(self.v0) / self.a

    @property
    def p1(self) -> float:
        return self.p0 + math.copysign(self.v0 * self.v0 / (2 * self.a), self.v0)

    def at(self, t: float) -> float:
        s = min(max(t - self.t0, 0.0), abs(self.v0) / self.a)
        return self.p0 + self.v0 * s - math.copysign(0.5 * self.a * s * s, self.v0)

    def velocity(self, t: float) -> float:
        s = min(max(t - self.t0, 0.0), abs(self.v0) / self.a)
        return self.v0 - math.copysign(self.a * s, self.v0)


@dataclass(frozen=True)
class Still:
    """Standing at ``p0`` for ``duration`` s from ``t0`` (a debounce pause of the homing cycle)."""

    t0: float
    p0: float
    duration: float

    @property
    def end(self) -> float:
        return self.t0 + self.duration

    @property
    def p1(self) -> float:
        return self.p0

    def at(self, t: float) -> float:
        return self.p0


def motion_velocity(m, t: float) -> float:
    """Signed speed (deg/s) of a `Motion`, `Ramp` or `Still` at time ``t``."""
    if isinstance(m, Ramp):
        return m.velocity(t)
    if isinstance(m, Still):
        return 0.0
    ta, tc, vp = m._ramp
    s = t - m.t0
    if s <= 0 or s >= 2 * ta + tc:
        return 0.0
    v = m.a * s if s < ta else vp if s < ta + tc else m.a * (2 * ta + tc - s)
    return math.copysign(v, m.p1 - m.p0)


__all__ = ["Motion", "Ramp", "Still", "motion_velocity"]
