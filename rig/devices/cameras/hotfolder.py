"""A hot folder as rig.devices.roles.Camera: frames dropped into a folder by another program.

`HotFolderCamera(folder)` remembers the files already there; each ``expose`` waits for a NEW
file with one of ``suffixes`` whose size is non-zero and unchanged for ``stable_s`` seconds (the
other program has finished writing it), then moves it to ``dest`` (keeping its extension). The
exposure time is what was asked (the other program decides; the DNG tags tell the truth later).
No new complete file within ``timeout_s``: DeviceTimeout. Time comes from ``clock`` / ``sleep``
(injectable for tests).
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Callable, Iterable
from pathlib import Path

from rig.devices.roles import Exposure
from rig.errors import ConfigError, DeviceTimeout

DEFAULT_SUFFIXES = (".dng", ".cr2", ".cr3", ".nef", ".arw", ".raf", ".orf", ".rw2", ".tif", ".png")


class HotFolderCamera:
    suffix = ".dng"

    def __init__(
        self,
        folder: str | Path,
        *,
        suffixes: Iterable[str] = DEFAULT_SUFFIXES,
        stable_s: float = 0.5,
        poll_s: float = 0.05,
        timeout_s: float = 60.0,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ):
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise ConfigError(f"camera hotfolder:{folder}: no such folder")
        self.suffixes = tuple(s.lower() for s in suffixes)
        self.stable_s, self.poll_s, self.timeout_s = (
            float(stable_s),
            float(poll_s),
            float(timeout_s),
        )
        self._clock, self._sleep = clock, sleep
        self._seen = {p.name for p in self.folder.iterdir()}

    def _candidates(self) -> list[Path]:
        new = [
            p
            for p in self.folder.iterdir()
            if p.name not in self._seen
            and p.is_file()
            and p.suffix.lower() in self.suffixes
            and not p.name.startswith(".")
        ]
        return sorted(new, key=lambda p: (p.stat().st_mtime, p.name))

    def expose(self, exposure_s: float, dest: Path) -> Exposure:
        """Wait for the next complete new file in the folder and move it to ``dest``."""
        deadline = self._clock() + self.timeout_s
        watched: dict[str, tuple[int, float]] = {}  # name -> (size, since when unchanged)
        while True:
            now = self._clock()
            for p in self._candidates():
                size = p.stat().st_size
                last = watched.get(p.name)
                if last is None or last[0] != size:
                    watched[p.name] = (size, now)
                elif size > 0 and now - last[1] >= self.stable_s:
                    self._seen.add(p.name)
                    target = Path(dest).with_suffix(p.suffix.lower())
                    shutil.move(str(p), str(target))
                    return Exposure(target, float(exposure_s), 1.0, {"source": p.name})
            if now > deadline:
                raise DeviceTimeout(
                    f"camera hotfolder:{self.folder}: no new complete file within "
                    f"{self.timeout_s:g} s"
                )
            self._sleep(self.poll_s)

    def close(self) -> None:
        pass


__all__ = ["HotFolderCamera"]
