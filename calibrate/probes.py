"""Locating the bench's probes and the object in light-stage frames (pure; images in, fits out).

With the environment off, a chrome ball is invisible except for the LED highlights (its rim
reflects what lies behind it, as dark as the background; with the environment on, the rim matches
the background next to it), so it is located from where it reflects the LEDs of known nominal
position (`mirror_ball_from_highlights`). The diffuse ball and the object are round blobs of the
per-pixel maximum over the single-LED frames: each side of their rim is lit nearly head-on by
some LED there, which keeps the outline's profile flat and its fit unbiased.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import cv2
import numpy as np

from calibrate.camera import CameraModel
from calibrate.sphere import (
    SphereFit,
    find_sphere,
    find_spots,
    mirror_ball_from_highlights,
    sphere_from_truth,
)
from rig.errors import CalibrationError

#: A chrome-ball fit worse than this (highlight reprojection RMS, px) is refused.
MAX_HIGHLIGHT_RMS_PX = 2.0


def round_blobs(image: np.ndarray, min_area: float = 200.0) -> list[tuple[float, float, float]]:
    """(u, v, radius px) of round bright blobs (Otsu on a gamma view), largest first."""
    lum = image.mean(axis=2) if image.ndim == 3 else image
    top = np.percentile(lum[lum > 0], 99.5) if np.any(lum > 0) else 1.0
    g = (np.clip(lum / top, 0, 1) ** (1 / 2.2) * 255).astype(np.uint8)
    _, mask = cv2.threshold(g, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, np.ones((5, 5), np.uint8))
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    out = []
    for c in contours:
        a = cv2.contourArea(c)
        p = cv2.arcLength(c, True)
        if a < min_area or p <= 0 or 4 * np.pi * a / p**2 < 0.7:
            continue
        (u, v), _ = cv2.minEnclosingCircle(c)
        out.append((u, v, float(np.sqrt(a / np.pi)), a))
    out.sort(key=lambda t: -t[3])
    return [(u, v, r) for u, v, r, _ in out]


def sphere_from_circle(
    camera: CameraModel, u: float, v: float, r_px: float, radius_m: float
) -> SphereFit:
    """A ball given by hand as a circle (centre u, v and radius in pixels), e.g. a chrome ball
    whose outline the images do not show."""
    d = camera.rays_camera(np.array([u, v], float))
    alpha = np.arctan(r_px / camera.K[0, 0])
    centre_cam = d * radius_m / np.sin(alpha)
    return sphere_from_truth(camera.R.T @ (centre_cam - camera.t), radius_m, camera)


@dataclass(frozen=True, eq=False)
class Probes:
    """The chrome ball, the diffuse ball and the object's blob (u, v, radius px)."""

    chrome: SphereFit
    diffuse: SphereFit
    object_blob: tuple[float, float, float]
    highlights_used: tuple[int, ...]


def object_and_diffuse_blobs(stack: np.ndarray, camera: CameraModel):
    """The object's blob (the round blob nearest the projection of the world origin, where the
    turntable axis holds it) and the other blobs, largest first."""
    blobs = round_blobs(stack)
    if len(blobs) < 2:
        raise CalibrationError(
            "probes: the diffuse ball and the object are not both visible in the LED frames"
        )
    o = camera.project(np.zeros(3))
    obj = min(blobs, key=lambda b: np.hypot(b[0] - o[0], b[1] - o[1]))
    return obj, [b for b in blobs if b is not obj]


def leds_in_view(camera: CameraModel, positions: np.ndarray, margin_px: float = 20.0) -> np.ndarray:
    """(K,) bool: the LED at each position (K, 3) m, world, is in front of the camera and
    inside the image grown by ``margin_px`` (compared in undistorted normalised coordinates: a
    distortion polynomial can fold points far outside the field back into the image)."""
    p = np.asarray(positions, float).reshape(-1, 3)
    pc = p @ camera.R.T + camera.t
    w, h = camera.image_size
    m = margin_px
    corners = np.array([[-m, -m], [w + m, -m], [-m, h + m], [w + m, h + m],
                        [w / 2, -m], [w / 2, h + m], [-m, h / 2], [w + m, h / 2]], float)  # fmt: skip
    rays = camera.rays_camera(corners)
    xy_max = np.max(np.abs(rays[:, :2] / rays[:, 2:3]), axis=0)
    front = pc[:, 2] > 1e-6
    xy = np.abs(pc[:, :2]) / np.where(front, pc[:, 2], 1.0)[:, None]
    return front & np.all(xy <= xy_max, axis=1)


def locate_probes(
    led_frames: Mapping[int, np.ndarray],
    camera: CameraModel,
    nominal_positions: np.ndarray,
    *,
    chrome_radius_m: float,
    diffuse_radius_m: float,
    chrome: SphereFit | None = None,
) -> Probes:
    """Find the diffuse ball (outline of the maximum over the frames) and the chrome ball (from
    its highlight in each frame and the nominal LED positions (K, 3), indexed like the frames'
    keys) in single-LED frames. A ``chrome`` given (e.g. `sphere_from_circle`) is used as is."""
    if not led_frames:
        raise CalibrationError("probes: no single-LED frames")
    # an LED the camera sees directly (behind the object, beside it in the frame) is far
    # brighter than any highlight: its frame would be taken for one, so it locates nothing
    seen = leds_in_view(camera, np.asarray(nominal_positions, float)[list(led_frames)])
    if np.count_nonzero(~seen) >= 3:
        led_frames = {k: f for (k, f), s in zip(led_frames.items(), seen, strict=True) if not s}
    stack = np.max(np.stack([np.asarray(f, float) for f in led_frames.values()]), axis=0)
    obj, rest = object_and_diffuse_blobs(stack, camera)
    # an HDR image holds a clipped pixel at its clip level, the image's maximum: a ball that
    # sits at that level nearly everywhere is saturated (find_sphere refuses it)
    diffuse = find_sphere(
        stack, camera=camera, radius_m=diffuse_radius_m, near_px=rest[0][:2],
        name="diffuse ball", saturation=float(np.max(stack)),
    )  # fmt: skip
    if chrome is not None:
        return Probes(chrome, diffuse, obj, ())
    h, w = stack.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w]
    exclude = np.zeros((h, w), bool)
    for u, v, r in [obj, *rest]:
        exclude |= (xx - u) ** 2 + (yy - v) ** 2 < (1.15 * r + 4) ** 2
    ks, q = [], []
    for k, img in led_frames.items():
        spots = find_spots(img, exclude=exclude)
        if len(spots):
            lum = img.mean(axis=2) if img.ndim == 3 else img
            ks.append(k)
            q.append(max(spots, key=lambda s: lum[round(s[1]), round(s[0])]))
    if len(ks) < 3:
        raise CalibrationError(
            f"probes: the chrome ball's LED highlights were found in {len(ks)} frames; at least "
            "3 are needed (or give the ball's circle by hand)"
        )
    fit = mirror_ball_from_highlights(
        np.array(q), np.asarray(nominal_positions, float)[ks], camera, chrome_radius_m
    )
    if fit.edge_rms_px > MAX_HIGHLIGHT_RMS_PX:
        raise CalibrationError(
            f"probes: the LED highlights do not fit one chrome ball ({fit.edge_rms_px:.1f} px "
            "RMS); check the LED positions in the configuration or give the ball's circle"
        )
    return Probes(fit, diffuse, obj, tuple(ks))


__all__ = [
    "Probes",
    "leds_in_view",
    "locate_probes",
    "object_and_diffuse_blobs",
    "round_blobs",
    "sphere_from_circle",
]
