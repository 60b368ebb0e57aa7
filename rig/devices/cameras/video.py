"""A video device or file through OpenCV, as rig.devices.roles.Camera (8-bit frames saved as PNG).

Right after a light change a video device still hands out frames it buffered before the change
(NOTES.md), so each exposure first drops ``drop_frames`` frames (``grab`` without decoding), then
keeps the next one. For a file or image sequence (``clip.mp4``, ``frames/f_%04d.png``) frames are
read in order and ``drop_frames`` defaults to 0. ``exposure_s`` is applied with
``CAP_PROP_EXPOSURE`` only when ``set_exposure=True`` (its units are backend-specific); the frames
are not linear raw data, so they are for video sources (capture/video.py), not for HDR merging.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2

from rig.devices.roles import Exposure
from rig.errors import ConfigError, DeviceError, DeviceTimeout


class VideoCamera:
    """rig.devices.roles.Camera over a ``cv2.VideoCapture``-like object (grab, retrieve, set, release)."""

    suffix = ".png"

    def __init__(
        self,
        capture: Any,
        *,
        drop_frames: int = 3,
        set_exposure: bool = False,
        retries: int = 3,
        name: str = "video",
    ):
        if drop_frames < 0:
            raise ConfigError(f"camera {name}: drop_frames={drop_frames} must be >= 0")
        self.capture, self.drop_frames, self.set_exposure = capture, int(drop_frames), set_exposure
        self.retries, self.name = int(retries), name
        self.frames_read = 0

    @classmethod
    def open(cls, source: int | str, **options: Any) -> VideoCamera:
        """Open a device index or a file / image-sequence pattern with cv2.VideoCapture."""
        is_file = isinstance(source, str)
        if is_file and "%" not in source and not Path(source).is_file():
            raise ConfigError(f"camera video:{source}: no such file")
        capture = cv2.VideoCapture(source)
        if not capture.isOpened():
            raise DeviceError(f"camera video:{source}: OpenCV cannot open it")
        options.setdefault("drop_frames", 0 if is_file else 3)
        return cls(capture, name=f"video:{source}", **options)

    def _grab(self) -> bool:
        for _ in range(self.retries):
            if self.capture.grab():
                self.frames_read += 1
                return True
        return False

    def expose(self, exposure_s: float, dest: Path) -> Exposure:
        """Drop the stale frames, keep the next one as ``dest`` (.png)."""
        if self.set_exposure:
            self.capture.set(cv2.CAP_PROP_EXPOSURE, float(exposure_s))
        for _ in range(self.drop_frames + 1):
            if not self._grab():
                raise DeviceTimeout(
                    f"camera {self.name}: no frame after {self.frames_read} frames "
                    "(end of the file, or the device stopped answering)"
                )
        ok, frame = self.capture.retrieve()
        if not ok or frame is None:
            raise DeviceError(f"camera {self.name}: frame {self.frames_read} does not decode")
        target = Path(dest).with_suffix(".png")
        if not cv2.imwrite(str(target), frame):
            raise DeviceError(f"camera {self.name}: cannot write {target}")
        return Exposure(target, float(exposure_s), 1.0, {"frame_index": self.frames_read - 1})

    def close(self) -> None:
        self.capture.release()


__all__ = ["VideoCamera"]
