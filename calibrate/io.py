"""JSON files of the calibration folder (DESIGN.md section 4: ``calibration/``), written atomically.

``camera.json``: ``{"format": "rig-camera/1", "camera": {K, dist, image_size, R, t},
"pose_source": "turntable" | "assumed", "board": {...}, "report": {...}}`` — K in pixels, OpenCV
distortion (k1, k2, p1, p2, k3), pose world -> camera (x_cam = R x_world + t, metres).
``lights.json``: ``{"format": "rig-lights/1", "lights": LightCalibration.to_dict(), ...}``.
``turntable.json``, ``probes.json``: reports and ball geometry (plain JSON).
EXR outputs (environment.exr, normals.exr) are written by the CLI through capture.exr.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from calibrate.camera import CameraModel
from calibrate.lights import LightCalibration
from rig.errors import CalibrationError

CAMERA_FORMAT = "rig-camera/1"
LIGHTS_FORMAT = "rig-lights/1"


def write_json(path: str | Path, doc: dict) -> None:
    """Write ``doc`` as JSON to a temporary name, fsync, rename (never a half-written file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part")
    with open(tmp, "w", encoding="utf-8") as f:
        json.dump(doc, f, indent=1, sort_keys=True)
        f.flush()
        os.fsync(f.fileno())
    tmp.replace(path)


def read_json(path: str | Path, what: str) -> dict:
    path = Path(path)
    if not path.is_file():
        raise CalibrationError(f"{path}: no {what} calibration; run `rig calibrate` first")
    try:
        return json.loads(path.read_text("utf-8"))
    except ValueError as exc:
        raise CalibrationError(f"{path}: not valid JSON ({exc})") from exc


def camera_doc(camera: CameraModel, *, pose_source: str, **extra) -> dict:
    return {
        "format": CAMERA_FORMAT,
        "camera": camera.to_dict(),
        "pose_source": pose_source,
        **extra,
    }


def read_camera(path: str | Path) -> tuple[CameraModel, dict]:
    """The camera model of a camera.json and the whole document."""
    doc = read_json(path, "camera")
    if doc.get("format") != CAMERA_FORMAT:
        raise CalibrationError(f"{path}: format {doc.get('format')!r} is not {CAMERA_FORMAT!r}")
    return CameraModel.from_dict(doc["camera"]), doc


def lights_doc(lights: LightCalibration, **extra) -> dict:
    return {"format": LIGHTS_FORMAT, "lights": lights.to_dict(), **extra}


def read_lights(path: str | Path) -> tuple[LightCalibration, dict]:
    """The LightCalibration of a lights.json and the whole document."""
    doc = read_json(path, "lights")
    if doc.get("format") != LIGHTS_FORMAT:
        raise CalibrationError(f"{path}: format {doc.get('format')!r} is not {LIGHTS_FORMAT!r}")
    return LightCalibration.from_dict(doc["lights"]), doc


__all__ = [
    "CAMERA_FORMAT",
    "LIGHTS_FORMAT",
    "camera_doc",
    "lights_doc",
    "read_camera",
    "read_json",
    "read_lights",
    "write_json",
]
