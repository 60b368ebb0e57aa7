"""The albedo texture the Mitsuba and glTF exports carry for a BRDF file with spatial maps
(issue 12): the per-view camera-grid albedo maps beside the BRDF file (`rig.pipeline.spatial`)
resampled onto the sphere's texture (`reconstruct.sphere_texture`: parametrisation, merge of the
turntable angles by n . v, fill rule of unseen texels), converted to linear sRGB (the exports'
space). Pixels whose albedo is not a reflectance (outside [0, 1] in linear sRGB: on the simulated
`tex` session 36 pixels at the bottom, where the LEDs barely light the object, reach 11) are left
out, as if outside the object, so the fill does not spread them; ``source`` counts them.

Session geometry read here: the world normals of each view (``calibration/normals.exr`` for the
first angle, ``normals-a<angle>.exr`` for the others, as `rig calibrate normals` writes them) and
the turntable (``turntable.json``: axis in the camera frame and the angle scale; with
``camera.json``'s pose the axis in the world frame). Without the two the nominal bench is
assumed: axis +Y, scale 1 (DESIGN.md: +Y up along the axis).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from calibrate.io import read_camera
from capture.exr import read_exr
from reconstruct.colourspace import convert_rgb
from reconstruct.sphere_texture import resample_views
from rig.errors import InputError
from rig.pipeline.spatial import load_spatial
from rig.report.html import tonemap

#: texture height in texels (width twice it): about the pixel density of a 256-pixel sphere
TEXTURE_HEIGHT = 256
EXPORT_SPACE = "linear-sRGB"


@dataclass(frozen=True, eq=False)
class AlbedoTexture:
    """``albedo`` (H, 2H, 3) linear sRGB reflectance, ``seen`` (H, 2H) bool (False: filled),
    ``source`` (what it was made from, for the file's comment)."""

    albedo: np.ndarray
    seen: np.ndarray
    source: str


def turntable_geometry(calibration: Path) -> tuple[np.ndarray, float, str]:
    """(axis in the world frame, angle scale, where they came from) of a calibration folder."""
    tt, cam = calibration / "turntable.json", calibration / "camera.json"
    if not (tt.is_file() and cam.is_file()):
        return np.array([0.0, 1.0, 0.0]), 1.0, "nominal turntable (axis +Y, scale 1)"
    doc = json.loads(tt.read_text(encoding="utf-8"))
    camera, _ = read_camera(cam)
    axis = camera.R.T @ np.asarray(doc["axis_camera"], float)  # camera -> world frame
    return axis / np.linalg.norm(axis), float(doc.get("scale", 1.0)), f"axis from {tt.name}"


def normals_of_view(calibration: Path, angle: float) -> Path:
    """The world normal map of the view at turntable ``angle`` (deg)."""
    path = calibration / f"normals-a{angle:g}.exr"
    return path if path.is_file() else calibration / "normals.exr"


def spatial_albedo_texture(brdf_path, calibration=None, height: int = TEXTURE_HEIGHT):
    """The `AlbedoTexture` of a BRDF file with spatial maps, or None for one without maps.
    ``calibration`` defaults to the session's (``<session>/calibration`` beside
    ``<session>/reconstruct/``)."""
    brdf_path = Path(brdf_path)
    if brdf_path.suffix != ".npz":
        return None
    sm = load_spatial(brdf_path)
    if sm is None:
        return None
    calib = Path(calibration) if calibration else brdf_path.resolve().parent.parent / "calibration"
    axis, scale, where = turntable_geometry(calib)
    views, dropped = [], 0
    for name, albedo in sm.albedo.items():
        path = normals_of_view(calib, sm.angles[name])
        if not path.is_file():
            raise InputError(f"export: {brdf_path} has maps at {sm.angles[name]:g} deg but "
                             f"{path} does not exist; pass the session's calibration folder "
                             "with --calibration")  # fmt: skip
        normals = read_exr(path).astype(float)
        if normals.shape[:2] != albedo.shape[:2]:
            raise InputError(f"export: {path} is {normals.shape[1]}x{normals.shape[0]} pixels, "
                             f"the maps of {sm.angles[name]:g} deg {albedo.shape[1]}x"
                             f"{albedo.shape[0]}; they must share the pixel grid")  # fmt: skip
        mapped = (np.abs(albedo).sum(axis=2) > 0) | (sm.weights[name].sum(axis=2) > 0)
        rgb = convert_rgb(albedo.astype(float), sm.mean.colour_space, EXPORT_SPACE)
        physical = np.all((rgb >= 0) & (rgb <= 1), axis=2)
        dropped += int((mapped & ~physical).sum())
        normals[~(mapped & physical)] = 0.0  # not fitted, or not a reflectance: outside
        views.append((normals, rgb, sm.angles[name]))
    tex = resample_views(views, axis, height, scale=scale)
    angles = ", ".join(f"{sm.angles[n]:g}" for n in sm.albedo)
    source = (f"albedo maps of {brdf_path.name} at {angles} deg ({sm.mean.colour_space} -> "
              f"{EXPORT_SPACE}), {where}; {tex.seen.mean():.1%} of texels seen, {dropped} "
              "pixel(s) outside [0, 1] left out")  # fmt: skip
    return AlbedoTexture(tex.values.astype(np.float32), tex.seen, source)


def texture_png(texture: AlbedoTexture) -> bytes:
    """8-bit sRGB-encoded RGBA PNG (glTF's baseColorTexture): alpha 255 seen, 0 filled."""
    import cv2

    rgb = tonemap(texture.albedo, exposure=1.0)
    alpha = np.where(texture.seen, 255, 0).astype(np.uint8)
    bgra = np.dstack([rgb[..., ::-1], alpha])
    ok, buf = cv2.imencode(".png", bgra)
    if not ok:
        raise InputError("export: the albedo texture could not be encoded as PNG")
    return buf.tobytes()


__all__ = [
    "TEXTURE_HEIGHT",
    "AlbedoTexture",
    "normals_of_view",
    "spatial_albedo_texture",
    "texture_png",
    "turntable_geometry",
]
