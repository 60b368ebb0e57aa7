"""Camera RGB to linear sRGB or ACEScg from the DNG colour tags, through colour-science.

The recipe of NOTES.md: ``M = inv(ColorMatrix1)`` (ColorMatrix1 maps XYZ to camera RGB) scaled so
that ``M @ AsShotNeutral`` has Y = 1; ``XYZ = M @ camera_rgb``; then
``colour.XYZ_to_RGB(XYZ, space, illuminant=D65, chromatic_adaptation_transform="Bradford")``.
The result is linear (no transfer function). Output spaces are in ``SPACES``; "camera" leaves
the data as they are.
"""

from __future__ import annotations

import numpy as np

from rig.errors import ConfigError, InputError

SPACES = ("ACEScg", "sRGB", "camera")


def camera_to_xyz_matrix(color_matrix1: np.ndarray, as_shot_neutral: np.ndarray) -> np.ndarray:
    """(3, 3) camera RGB -> XYZ: inv(ColorMatrix1) scaled so the as-shot neutral has Y = 1."""
    cm = np.asarray(color_matrix1, dtype=float)
    n = np.asarray(as_shot_neutral, dtype=float).reshape(-1)
    if cm.shape != (3, 3) or n.shape != (3,):
        raise InputError(f"colour: ColorMatrix1 {cm.shape} / AsShotNeutral {n.shape}; need 3x3, 3")
    try:
        m = np.linalg.inv(cm)
    except np.linalg.LinAlgError as exc:
        raise InputError("colour: ColorMatrix1 is singular") from exc
    y = (m @ n)[1]
    if not y > 0:
        raise InputError(f"colour: the as-shot neutral {n.tolist()} maps to Y = {y:g} <= 0")
    return m / y


def camera_to_rgb(
    image: np.ndarray,
    color_matrix1: np.ndarray,
    as_shot_neutral: np.ndarray,
    space: str = "ACEScg",
) -> np.ndarray:
    """(..., 3) camera RGB -> (..., 3) linear RGB in ``space`` ("ACEScg", "sRGB", "camera")."""
    if space not in SPACES:
        raise ConfigError(f"colour space {space!r} is unknown; valid: {', '.join(SPACES)}")
    img = np.asarray(image, dtype=float)
    if img.shape[-1] != 3:
        raise InputError(f"colour: image of shape {img.shape}; expected (..., 3)")
    if space == "camera":
        return img.astype(np.float32)
    m = camera_to_rgb_matrix(color_matrix1, as_shot_neutral, space)
    return np.asarray(img @ m.T, dtype=np.float32)


def camera_to_rgb_matrix(
    color_matrix1: np.ndarray, as_shot_neutral: np.ndarray, space: str = "ACEScg"
) -> np.ndarray:
    """(3, 3) camera RGB -> linear ``space`` ("ACEScg", "sRGB"): colour-science's XYZ_to_RGB
    (D65, Bradford), which is linear, applied to the columns of `camera_to_xyz_matrix`; so a whole
    image costs one 3 x 3 product per pixel instead of colour-science's per-pixel chain."""
    if space not in SPACES or space == "camera":
        raise ConfigError(f"colour space {space!r} has no matrix; valid: ACEScg, sRGB")
    import colour

    to_xyz = camera_to_xyz_matrix(color_matrix1, as_shot_neutral)
    d65 = colour.CCS_ILLUMINANTS["CIE 1931 2 Degree Standard Observer"]["D65"]
    rows = colour.XYZ_to_RGB(
        to_xyz.T, space, illuminant=d65, chromatic_adaptation_transform="Bradford"
    )  # row j: the image of camera basis vector j
    return np.asarray(rows, dtype=float).T


__all__ = ["SPACES", "camera_to_rgb", "camera_to_rgb_matrix", "camera_to_xyz_matrix"]
