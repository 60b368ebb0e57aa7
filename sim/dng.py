"""Real DNG raw files from a Bayer mosaic, through pidng (the only module that touches pidng).

Tags written: 16-bit uncompressed CFA (one tile), CFAPattern RGGB, BlackLevel, WhiteLevel,
ColorMatrix1 (XYZ -> camera, D65, CalibrationIlluminant1 = D65), AsShotNeutral, ExposureTime,
PhotographicSensitivity (ISO), Make / Model / UniqueCameraModel and an ImageDescription (a JSON
string with whatever the caller passes, e.g. the simulator state). Rationals: ColorMatrix1 on a
1/10000 grid, AsShotNeutral on 1/10^9, ExposureTime as the nearest fraction with a denominator
below 2^31 (exact for 1/n s and for decimal times down to 1 us).

Files are written to a temporary name in the destination folder, flushed, fsynced and renamed, so
a crash never leaves a half-written DNG under the final name.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from fractions import Fraction
from pathlib import Path

import numpy as np
from pidng.core import RAW2DNG
from pidng.defs import CalibrationIlluminant, CFAPattern, Orientation, PhotometricInterpretation
from pidng.dng import DNGTags, Tag

from rig.errors import InputError

_MAX_DEN = 2**31 - 1


def _rational(value: float, max_den: int = _MAX_DEN) -> list[int]:
    f = Fraction(float(value)).limit_denominator(max_den)
    return [f.numerator, f.denominator]


def dng_bytes(
    mosaic: np.ndarray,
    *,
    black_level: int,
    white_level: int,
    color_matrix: np.ndarray,
    as_shot_neutral: np.ndarray,
    exposure_s: float,
    iso: int = 100,
    make: str = "rig",
    model: str = "SimCamera",
    description: Mapping[str, object] | None = None,
) -> bytes:
    """The bytes of a DNG file holding an (H, W) uint16 RGGB mosaic with the given tags."""
    raw = np.asarray(mosaic)
    if raw.ndim != 2 or raw.dtype != np.uint16 or raw.shape[0] % 2 or raw.shape[1] % 2:
        raise InputError(
            f"DNG: mosaic of shape {raw.shape} and dtype {raw.dtype} is not allowed; "
            "expected an (H, W) uint16 array with even H and W"
        )
    if raw.shape[0] > 65535 or raw.shape[1] > 65535:
        raise InputError(f"DNG: mosaic of shape {raw.shape} is too large (max 65535 per side)")
    cm = np.asarray(color_matrix, dtype=float)
    asn = np.asarray(as_shot_neutral, dtype=float)
    if cm.shape != (3, 3) or asn.shape != (3,) or np.any(asn <= 0):
        raise InputError(
            f"DNG: color matrix {cm.shape} / as-shot neutral {asn.shape} not allowed; "
            "expected (3, 3) and three positive values"
        )
    h, w = raw.shape
    t = DNGTags()
    t.set(Tag.ImageWidth, w)
    t.set(Tag.ImageLength, h)
    t.set(Tag.TileWidth, w)
    t.set(Tag.TileLength, h)
    t.set(Tag.Orientation, Orientation.Horizontal)
    t.set(Tag.PhotometricInterpretation, PhotometricInterpretation.Color_Filter_Array)
    t.set(Tag.SamplesPerPixel, 1)
    t.set(Tag.BitsPerSample, 16)
    t.set(Tag.CFARepeatPatternDim, [2, 2])
    t.set(Tag.CFAPattern, CFAPattern.RGGB)
    t.set(Tag.BlackLevel, int(black_level))
    t.set(Tag.WhiteLevel, int(white_level))
    t.set(Tag.ColorMatrix1, [[round(v * 10000), 10000] for v in cm.reshape(-1)])
    t.set(Tag.CalibrationIlluminant1, CalibrationIlluminant.D65)
    t.set(Tag.AsShotNeutral, [[round(v * 10**9), 10**9] for v in asn])
    t.set(Tag.ExposureTime, [_rational(exposure_s)])
    t.set(Tag.PhotographicSensitivity, [int(iso)])
    t.set(Tag.Make, make)
    t.set(Tag.Model, model)
    t.set(Tag.UniqueCameraModel, f"{make} {model}")
    if description:
        t.set(Tag.ImageDescription, json.dumps(dict(description), sort_keys=True))
    writer = RAW2DNG()
    writer.options(t, path="", compress=False)
    return bytes(writer.convert(np.ascontiguousarray(raw)))


def write_dng(path: str | Path, mosaic: np.ndarray, **tags) -> Path:
    """Write a DNG (see `dng_bytes` for the tags) atomically: temp name, fsync, rename."""
    path = Path(path)
    data = dng_bytes(mosaic, **tags)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.part")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


__all__ = ["dng_bytes", "write_dng"]
