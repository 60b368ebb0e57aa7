"""A tethered camera through python-gphoto2 (``pip install -e '.[camera]'``), raw capture.

`GPhoto2Camera(gp, camera)` wraps an initialised ``gp.Camera``; `GPhoto2Camera.open()` imports
gphoto2 lazily, finds and initialises the camera. Each exposure:

1. drains pending camera events (a file left over from before is downloaded and discarded),
2. sets ``shutterspeed`` to the nearest choice the camera offers (the exposure it really used is
   returned; the saved value is restored on ``close``, with every other setting we touched),
3. captures, retrying "camera busy" (-110) and "I/O in progress" (-110 / -111 with PTP) errors
   with exponential backoff (draining events between tries),
4. collects the FILE_ADDED events that follow (RAW and JPEG arrive separately, in a vendor-
   dependent order), downloads the raw one to ``dest`` with its own extension, and deletes what it
   captured from the camera's card (``keep_on_camera=False``).

Options (the ``[camera]`` table): ``settings`` (a table of gphoto2 config names to values set
when opening, e.g. ``{ iso = "100", imageformat = "RAW" }``), ``retries`` (5), ``backoff_s``
(0.2, doubled per retry), ``event_timeout_ms`` (100), ``files_timeout_s`` (5).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Mapping
from fractions import Fraction
from pathlib import Path
from typing import Any

from rig.config import extra_hint
from rig.devices.roles import Exposure
from rig.errors import ConfigError, DeviceError, DeviceTimeout

log = logging.getLogger(__name__)

RAW_EXTENSIONS = (".dng", ".cr2", ".cr3", ".nef", ".nrw", ".arw", ".raf", ".orf", ".rw2", ".pef")
BUSY_CODES = (-110, -111)  # GP_ERROR_CAMERA_BUSY; I/O in progress on some PTP stacks


def parse_shutter(text: str) -> float | None:
    """A gphoto2 shutterspeed choice ("1/250", "0.5", "30", "2.5s") in s; None for "bulb"."""
    t = text.strip().lower().rstrip("s").strip()
    try:
        return float(Fraction(t)) if "/" in t else float(t)
    except (ValueError, ZeroDivisionError):
        return None


class GPhoto2Camera:
    """rig.devices.roles.Camera over python-gphoto2 (the module is passed in, so tests use a fake)."""

    suffix = ".raw"  # the real extension is the camera's (Exposure.path says which)

    def __init__(
        self,
        gp: Any,
        camera: Any,
        *,
        settings: Mapping[str, str] | None = None,
        retries: int = 5,
        backoff_s: float = 0.2,
        event_timeout_ms: int = 100,
        files_timeout_s: float = 5.0,
        keep_on_camera: bool = False,
        sleep: Callable[[float], None] = time.sleep,
        clock: Callable[[], float] = time.monotonic,
    ):
        self.gp, self.camera = gp, camera
        self.retries, self.backoff_s = int(retries), float(backoff_s)
        self.event_timeout_ms, self.files_timeout_s = int(event_timeout_ms), float(files_timeout_s)
        self.keep_on_camera = keep_on_camera
        self._sleep, self._clock = sleep, clock
        self._saved: dict[str, str] = {}
        self._closed = False
        for name, value in (settings or {}).items():
            self._set(name, str(value))

    @classmethod
    def open(cls, **options: Any) -> GPhoto2Camera:
        """Import gphoto2, initialise the first camera found and wrap it."""
        try:
            import gphoto2 as gp
        except ImportError as exc:
            raise ConfigError(
                "camera 'gphoto2' needs python-gphoto2: " + extra_hint("camera", "gphoto2")
            ) from exc
        camera = gp.Camera()
        try:
            camera.init()
        except gp.GPhoto2Error as exc:
            raise DeviceError(f"camera: gphoto2 found no usable camera ({exc})") from exc
        return cls(gp, camera, **options)

    # ------------------------------------------------------------------ configuration
    def _set(self, name: str, value: str) -> None:
        widget = self._call(self.camera.get_single_config, name)
        current = str(widget.get_value())
        self._saved.setdefault(name, current)  # the value from before we touched it
        if current != value:
            widget.set_value(value)
            self._call(self.camera.set_single_config, name, widget)
            log.debug("camera: %s %r -> %r", name, current, value)

    def _shutter_choice(self, exposure_s: float) -> tuple[str, float]:
        widget = self._call(self.camera.get_single_config, "shutterspeed")
        choices = [(c, parse_shutter(c)) for c in widget.get_choices()]
        timed = [(c, t) for c, t in choices if t is not None and t > 0]
        if not timed:
            raise DeviceError("camera: shutterspeed offers no timed choices (is it in M mode?)")
        lo, hi = min(t for _, t in timed), max(t for _, t in timed)
        if not lo / 1.5 <= exposure_s <= hi * 1.5:
            raise DeviceError(
                f"camera: exposure {exposure_s:g} s is outside the camera's shutter range "
                f"[{lo:g}, {hi:g}] s"
            )
        return min(timed, key=lambda ct: abs(math.log(ct[1] / exposure_s)))

    # ------------------------------------------------------------------ events and retries
    def _call(self, fn: Callable, *args: Any) -> Any:
        """Call a gphoto2 function, retrying busy errors with exponential backoff."""
        delay = self.backoff_s
        for attempt in range(self.retries + 1):
            try:
                return fn(*args)
            except self.gp.GPhoto2Error as exc:
                if exc.code not in BUSY_CODES or attempt == self.retries:
                    raise DeviceError(f"camera: gphoto2 error {exc.code} ({exc})") from exc
                log.debug("camera busy (%s); retry %d in %.2f s", exc.code, attempt + 1, delay)
                self._sleep(delay)
                delay *= 2
                self._drain()
        raise AssertionError("unreachable")

    def _drain(self) -> list[Any]:
        """Read events until a timeout; returns the FILE_ADDED paths seen (stale files)."""
        added = []
        for _ in range(1000):
            kind, data = self.camera.wait_for_event(self.event_timeout_ms)
            if kind == self.gp.GP_EVENT_TIMEOUT:
                return added
            if kind == self.gp.GP_EVENT_FILE_ADDED:
                added.append(data)
        raise DeviceError("camera: it keeps sending events (more than 1000 while draining)")

    def _discard(self, paths: list[Any]) -> None:
        for p in paths:
            log.debug("camera: discarding stale %s/%s", p.folder, p.name)
            if not self.keep_on_camera:
                self._call(self.camera.file_delete, p.folder, p.name)

    # ------------------------------------------------------------------ the role
    def expose(self, exposure_s: float, dest: Path) -> Exposure:
        """Capture one raw frame of about ``exposure_s`` s into ``dest`` (with the camera's
        raw extension); returns the Exposure with the shutter time really used."""
        if self._closed:
            raise DeviceError("camera: expose after close")
        self._discard(self._drain())
        choice, actual = self._shutter_choice(float(exposure_s))
        self._set("shutterspeed", choice)
        first = self._call(self.camera.capture, self.gp.GP_CAPTURE_IMAGE)
        files = [first]
        deadline = self._clock() + self.files_timeout_s
        while not any(Path(f.name).suffix.lower() in RAW_EXTENSIONS for f in files):
            if self._clock() > deadline:
                names = ", ".join(f.name for f in files)
                raise DeviceTimeout(
                    f"camera: no raw file within {self.files_timeout_s:g} s of the capture "
                    f"(got {names}); set imageformat to RAW or RAW+JPEG"
                )
            files.extend(self._drain())
        files.extend(self._drain())  # the JPEG of RAW+JPEG may come after the raw file
        raw = next(f for f in files if Path(f.name).suffix.lower() in RAW_EXTENSIONS)
        target = Path(dest).with_suffix(Path(raw.name).suffix.lower())
        camera_file = self._call(
            self.camera.file_get, raw.folder, raw.name, self.gp.GP_FILE_TYPE_NORMAL
        )
        camera_file.save(str(target))
        if not self.keep_on_camera:
            for f in files:
                self._call(self.camera.file_delete, f.folder, f.name)
        return Exposure(
            target,
            actual,
            1.0,
            {"shutterspeed": choice, "camera_file": f"{raw.folder}/{raw.name}"},
        )

    def close(self) -> None:
        """Restore every setting changed, then release the camera."""
        if self._closed:
            return
        self._closed = True
        errors = []
        for name, value in self._saved.items():
            try:
                widget = self._call(self.camera.get_single_config, name)
                if str(widget.get_value()) != value:
                    widget.set_value(value)
                    self._call(self.camera.set_single_config, name, widget)
            except DeviceError as exc:
                errors.append(exc)
        self.camera.exit()
        if errors:
            raise errors[0]


__all__ = ["GPhoto2Camera", "parse_shutter"]
