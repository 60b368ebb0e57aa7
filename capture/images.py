"""Image files beyond raw: 8/16-bit PNG, TIFF, JPEG, TGA and float OpenEXR, read as code values.

OpenCV 5's wheel decodes PNG, TIFF and JPEG (8 and 16 bit) but neither TGA nor EXR: TGA goes
through Pillow, EXR through `capture.exr` (linear float, never clipped or quantised). Integer
images come back as code values in [0, 1] (the integer divided by 2^bits - 1), for a
`capture.response.Response` to linearise; grey images are repeated to three channels.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from capture.exr import read_exr
from rig.errors import InputError

IMAGE_SUFFIXES = (".png", ".tif", ".tiff", ".jpg", ".jpeg", ".tga", ".exr")


@dataclass(frozen=True, eq=False)
class CodeImage:
    """An image as read: ``code`` (H, W, 3) float64 code values in [0, 1] (or linear values for
    EXR), ``bits`` 8 or 16 (None for float EXR) and ``raw`` the decoded integers (None for
    EXR)."""

    path: str
    code: np.ndarray
    bits: int | None
    raw: np.ndarray | None

    @property
    def shape(self) -> tuple[int, int]:
        return self.code.shape[:2]


def read_image(path: str | Path) -> CodeImage:
    """Read one image file (see the module docstring); InputError naming the file otherwise."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in IMAGE_SUFFIXES:
        raise InputError(
            f"{path}: {suffix or 'no suffix'} is not an image type rig reads; "
            f"valid: {', '.join(IMAGE_SUFFIXES)}"
        )
    if not path.is_file():
        raise InputError(f"{path}: no such image file")
    if suffix == ".exr":
        img = np.asarray(read_exr(path), float)
        if img.ndim == 2:
            img = img[..., None]
        img = np.repeat(img, 3, axis=2) if img.shape[2] == 1 else img[..., :3]
        if not np.all(np.isfinite(img)):
            raise InputError(f"{path}: the EXR holds NaN or infinite values")
        return CodeImage(str(path), img, None, None)
    if suffix == ".tga":
        from PIL import Image

        try:
            with Image.open(path) as im:
                raw = np.asarray(im.convert("RGB"))
        except OSError as exc:
            raise InputError(f"{path}: Pillow cannot decode it ({exc})") from exc
    else:
        import cv2

        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise InputError(f"{path}: OpenCV cannot decode it (damaged or not a {suffix} file)")
        if raw.ndim == 3:
            raw = raw[..., 2::-1] if raw.shape[2] >= 3 else raw[..., :1]  # BGR(A) -> RGB
    if raw.dtype == np.uint8:
        bits = 8
    elif raw.dtype == np.uint16:
        bits = 16
    else:
        raise InputError(f"{path}: {raw.dtype} pixels; expected 8- or 16-bit integers (or EXR)")
    if raw.ndim == 2:
        raw = raw[..., None]
    if raw.shape[2] == 1:
        raw = np.repeat(raw, 3, axis=2)
    raw = np.ascontiguousarray(raw)
    return CodeImage(str(path), raw / float(2**bits - 1), bits, raw)


def read_mask(path: str | Path) -> np.ndarray:
    """A mask image as (H, W) bool: any channel above half scale (DiLiGenT's mask.png)."""
    img = read_image(path)
    return np.asarray(img.code.max(axis=2) > 0.5)


__all__ = ["IMAGE_SUFFIXES", "CodeImage", "read_image", "read_mask"]
