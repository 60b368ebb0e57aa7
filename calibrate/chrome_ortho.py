"""Light directions from chrome-ball images of an image set, with the orthographic camera.

An imported set has no calibrated camera: its chrome ball is located from its mask (centre the
mask's centroid, radius sqrt(area / pi) px) and each image's highlight (`find_highlight`: the
first moment of the brightest blob) is reflected at the ball's normal with the view (0, 0, 1)
(`highlight_to_ray`: r = 2 (n . v) n - v). NOTES.md: the orthographic assumption costs ~0.6 deg
on a bench at 0.5-1 m, nothing on an orthographic (telecentric, or distant) camera.
"""

from __future__ import annotations

import numpy as np

from calibrate.lights import find_highlight, highlight_to_ray
from calibrate.sphere import SphereFit
from rig.errors import CalibrationError


def ball_from_mask(mask: np.ndarray) -> SphereFit:
    """An orthographic `SphereFit` (centre (u, v, 0) px, radius px) of a chrome ball's mask."""
    m = np.asarray(mask, bool)
    rows, cols = np.nonzero(m)
    if rows.size < 20:
        raise CalibrationError(
            f"chrome ball: its mask covers {rows.size} pixels; at least 20 are needed"
        )
    cu, cv_ = float(cols.mean()), float(rows.mean())
    radius = float(np.sqrt(rows.size / np.pi))
    t = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    edge = np.stack([cu + radius * np.cos(t), cv_ + radius * np.sin(t)], axis=1)
    h, w = m.shape
    return SphereFit(np.array([cu, cv_, 0.0]), radius, None, edge, 0.0, (w, h))


def directions_from_chrome(images, mask: np.ndarray):
    """Unit world directions (K, 3) toward the light of each chrome-ball image (K of (H, W[, 3])
    linear), whether its highlight was found (K,), its pixel (K, 2) and the ball. A ball without
    a highlight is refused, naming the image (its light is hidden or off)."""
    ball = ball_from_mask(mask)
    dirs, px = [], []
    for k, img in enumerate(images):
        found = find_highlight(np.asarray(img, float), ball)
        if found is None:
            raise CalibrationError(
                f"chrome ball image {k + 1}: no highlight on the ball (the peak is less than 5x "
                "the ball's median); the light is hidden or the image is not of the ball"
            )
        uv = found[0]
        dirs.append(highlight_to_ray(ball, uv)[1])
        px.append(uv)
    return np.asarray(dirs), np.ones(len(dirs), bool), np.asarray(px), ball


__all__ = ["ball_from_mask", "directions_from_chrome"]
