"""Camera drivers behind rig.devices.roles.Camera (the simulated camera is sim.camera.SimCamera).

``open_camera(spec, options)`` builds one by name (registry ``CAMERAS``):

- ``gphoto2``: a tethered camera through python-gphoto2 (the ``camera`` extra: ``pip install -e '.[camera]'``), raw capture.
- ``video:INDEX`` / ``video:PATH``: a video device or file through OpenCV (8-bit frames as PNG).
- ``hotfolder:DIR``: frames another program drops into DIR.

``options`` is the ``[camera]`` table of rig.toml (driver-specific keys, documented per driver).
"""

from __future__ import annotations

import inspect
from collections.abc import Mapping

from rig.devices.cameras.gphoto import GPhoto2Camera
from rig.devices.cameras.hotfolder import HotFolderCamera
from rig.devices.cameras.video import VideoCamera
from rig.devices.roles import Camera
from rig.errors import ConfigError

CAMERAS = ("gphoto2", "video", "hotfolder")


def _check_options(kind: str, options: Mapping[str, object], init, skip: tuple[str, ...]) -> None:
    allowed = [p for p in inspect.signature(init).parameters if p not in ("self", *skip)]
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise ConfigError(
            f"camera {kind!r}: unknown option(s) {unknown} in [camera]; allowed: {allowed}"
        )


def open_camera(spec: str, options: Mapping[str, object] | None = None) -> Camera:
    """A camera from ``"gphoto2"``, ``"video:0"``, ``"video:clip.mp4"`` or ``"hotfolder:DIR"``."""
    options = dict(options or {})
    options.pop("driver", None)
    options.pop("frame_bytes", None)
    kind, _, arg = spec.partition(":")
    if kind == "gphoto2":
        _check_options(kind, options, GPhoto2Camera.__init__, skip=("gp", "camera"))
        return GPhoto2Camera.open(**options)
    if kind == "video":
        if not arg:
            raise ConfigError("camera 'video' needs a device index or file: video:0, video:a.mp4")
        _check_options(kind, options, VideoCamera.__init__, skip=("capture", "name"))
        source: int | str = int(arg) if arg.isdigit() else arg
        return VideoCamera.open(source, **options)
    if kind == "hotfolder":
        if not arg:
            raise ConfigError("camera 'hotfolder' needs a folder: hotfolder:/path/to/incoming")
        _check_options(kind, options, HotFolderCamera.__init__, skip=("folder", "clock", "sleep"))
        return HotFolderCamera(arg, **options)
    raise ConfigError(
        f"camera {spec!r} is unknown; valid: gphoto2, video:INDEX|PATH, hotfolder:DIR"
    )


__all__ = ["CAMERAS", "GPhoto2Camera", "HotFolderCamera", "VideoCamera", "open_camera"]
