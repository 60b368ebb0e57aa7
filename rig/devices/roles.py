"""Device roles: what capture code may ask of the bench, never a concrete driver.

Real drivers (rig.devices.turntable, rig.devices.lightstage, rig.devices.cameras) and simulated devices (sim) both satisfy
these structurally. Angles are in degrees at this layer; intensities are in [0, 1].
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol, runtime_checkable


@runtime_checkable
class Rotator(Protocol):
    """Something that turns the object: a turntable."""

    def home(self) -> None: ...

    def move_to(self, angle_deg: float) -> float:
        """Absolute move; blocks until done; returns the position reached (deg)."""
        ...

    def position(self) -> float: ...

    def stop(self) -> None: ...


@runtime_checkable
class Lights(Protocol):
    """Something that lights the object: an LED light stage."""

    @property
    def channels(self) -> int: ...

    def set_levels(self, levels: Mapping[int, float]) -> None:
        """Set the given channels (0-based) to intensities in [0, 1]; others are unchanged."""
        ...

    def pattern(self, name: str) -> None: ...

    def all_off(self) -> None: ...


@dataclass(frozen=True)
class Exposure:
    """A raw frame a camera produced: the file and what it was taken with."""

    path: Path
    exposure_s: float
    gain: float = 1.0
    metadata: Mapping[str, object] = field(default_factory=dict)


@runtime_checkable
class Camera(Protocol):
    """Something that exposes: writes one raw frame to ``dest`` and says what it did."""

    def expose(self, exposure_s: float, dest: Path) -> Exposure: ...

    def close(self) -> None: ...


@runtime_checkable
class Operator(Protocol):
    """The person at the bench (or the simulator standing in): does what no motor can.

    ``action`` is one of: "show-board" (details: view=int, the k-th board pose), "hide-board",
    "environment-on", "environment-off". Blocks until done.
    """

    def request(self, action: str, **details: object) -> None: ...


__all__ = ["Camera", "Exposure", "Lights", "Operator", "Rotator"]
