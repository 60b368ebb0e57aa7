"""Raw frames to scene-linear camera RGB, and the DNG tags that describe them.

Scene-linear camera RGB here is ``(DN - black) / (white - black)`` per channel: not white
balanced, not brightened, not colour-converted (capture.colour does that), 1.0 = the white level.
Values may be slightly negative (read noise around the black level) and are kept so: clipping
them would bias HDR merges in the shadows.

Demosaic methods (registry ``DEMOSAIC``; an unknown name lists the valid ones):

- ``bilinear`` (default): OpenCV's bilinear Bayer interpolation on the raw DN (black levels
  equalised first, so the interpolation is linear in the signal), then the exact scaling above.
- ``ea``: OpenCV's edge-aware Bayer interpolation, same scaling.
- ``half``: each 2x2 CFA tile becomes one pixel (R, mean of the two G, B): exact, half size.
- ``rawpy``: LibRaw's own pipeline with the settings of NOTES.md (linear gamma, no auto-bright,
  ``adjust_maximum_thr=0``, raw colour, unit white balance, 16-bit); clips below black.

The saturation mask comes from the raw DN (a site ``>= white_level``) before any scaling: an output
pixel is saturated if any raw site its interpolation reads is (3x3 for the full-size methods, the
tile for ``half``).

DNG tags are read with tifffile (rawpy returns zeros for a DNG's ``rgb_xyz_matrix``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from rig.errors import ConfigError, InputError

_CHANNEL = {"R": 0, "G": 1, "B": 2}


# ------------------------------------------------------------------------------ DNG tags
@dataclass(frozen=True)
class DngTags:
    """What a DNG says about its raw data and colour (None where the file has no such tag).

    ``color_matrix1``: (3, 3) camera RGB from XYZ under ``calibration_illuminant1`` (EXIF code,
    21 = D65); ``as_shot_neutral``: (3,) camera RGB of the scene's white; ``exposure_s`` in s.
    """

    width: int
    height: int
    cfa_pattern: str | None
    black_level: tuple[float, ...]
    white_level: int | None
    color_matrix1: np.ndarray | None
    as_shot_neutral: np.ndarray | None
    calibration_illuminant1: int | None
    exposure_s: float | None
    iso: int | None
    make: str | None
    model: str | None
    description: str | None


def _tag_value(tag) -> object:
    """A tag's value with RATIONAL / SRATIONAL (TIFF types 5, 10) turned into floats."""
    value = tag.value
    if int(tag.dtype) in (5, 10):
        v = np.asarray(value, dtype=float).reshape(-1)
        return tuple(v[0::2] / v[1::2])
    return value


def read_dng_tags(path: str | Path) -> DngTags:
    """Read the colour and level tags of a DNG (IFD0 and its sub-IFDs) with tifffile."""
    import tifffile

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such raw file")
    try:
        with tifffile.TiffFile(path) as tf:
            pages = list(tf.pages)
            for page in list(pages):
                pages.extend(getattr(page, "pages", None) or [])
            tags: dict[str, object] = {}
            raw_page = None
            for page in pages:
                if raw_page is None and page.photometric == 32803:  # CFA
                    raw_page = page
                for tag in page.tags.values():
                    tags.setdefault(tag.name, _tag_value(tag))
            if raw_page is None:
                raise InputError(f"{path}: no CFA (raw) image in this TIFF/DNG file")
            # the level tags belong to the raw IFD
            for name in ("BlackLevel", "WhiteLevel", "CFAPattern"):
                if name in raw_page.tags:
                    tags[name] = _tag_value(raw_page.tags[name])
            width, height = int(raw_page.imagewidth), int(raw_page.imagelength)
    except InputError:
        raise
    except Exception as exc:
        raise InputError(f"{path}: not a readable DNG/TIFF file ({exc})") from exc

    def get(name: str):
        return tags.get(name)

    cfa = get("CFAPattern")
    pattern = None
    if cfa is not None:
        pattern = "".join("RGB"[int(c)] if int(c) < 3 else "?" for c in bytes(cfa))
    black = get("BlackLevel")
    black_t = (0.0,) if black is None else tuple(float(b) for b in np.atleast_1d(black))
    cm = get("ColorMatrix1")
    asn = get("AsShotNeutral")
    exp = get("ExposureTime")
    iso = get("ISOSpeedRatings") or get("PhotographicSensitivity")
    white = get("WhiteLevel")
    return DngTags(
        width=width,
        height=height,
        cfa_pattern=pattern,
        black_level=black_t,
        white_level=None if white is None else int(np.max(np.atleast_1d(white))),
        color_matrix1=None if cm is None else np.asarray(cm, dtype=float).reshape(3, 3),
        as_shot_neutral=None if asn is None else np.asarray(asn, dtype=float),
        calibration_illuminant1=None
        if get("CalibrationIlluminant1") is None
        else int(get("CalibrationIlluminant1")),
        exposure_s=None if exp is None else float(np.atleast_1d(exp)[0]),
        iso=None if iso is None else int(np.atleast_1d(iso)[0]),
        make=get("Make"),
        model=get("Model"),
        description=get("ImageDescription"),
    )


# ------------------------------------------------------------------------------ demosaic
@dataclass(frozen=True)
class LinearImage:
    """A raw frame as scene-linear camera RGB.

    ``rgb``: (H, W, 3) float32, ``(DN - black) / (white - black)``, camera RGB, not balanced;
    ``saturated``: (H, W) bool, a raw site the pixel depends on reached the white level;
    ``exposure_s`` in s (None if the file does not say); ``tags``: the DNG tags (or None).
    """

    rgb: np.ndarray
    saturated: np.ndarray
    exposure_s: float | None
    black_level: tuple[float, ...]
    white_level: float
    tags: DngTags | None = None


def _pattern_from_channels(channels: np.ndarray) -> str:
    return "".join("RGB"[int(c)] for c in channels[:2, :2].reshape(-1))


def _site_black(black: np.ndarray, channels_shape: tuple[int, int]) -> np.ndarray:
    b = np.asarray(black, dtype=float).reshape(-1)
    h, w = channels_shape
    if b.size == 1:
        return np.full((h, w), b[0])
    if b.size == 4:  # per 2x2 CFA site, row-major
        tile = b.reshape(2, 2)
        return np.tile(tile, (h // 2 + 1, w // 2 + 1))[:h, :w]
    raise InputError(f"raw: {b.size} black levels; expected 1 or 4 (one per 2x2 CFA site)")


def _opencv(mosaic, site_black, channels, white, code_suffix):
    pattern = _pattern_from_channels(channels)
    code = getattr(cv2, f"COLOR_Bayer{pattern}2RGB{code_suffix}", None)
    if code is None:
        raise InputError(f"raw: CFA pattern {pattern!r} is not a Bayer pattern OpenCV knows")
    b_max = float(site_black.max())
    lifted = mosaic.astype(np.int64) + np.rint(b_max - site_black).astype(np.int64)
    if lifted.max(initial=0) > 65535:
        raise InputError("raw: black levels too uneven to equalise within 16 bits")
    # OpenCV fills its outermost rows/columns by copying; a 2-pixel mirror border (even, so the
    # CFA phase is kept) makes the edges interpolate like the interior
    padded = cv2.copyMakeBorder(lifted.astype(np.uint16), 2, 2, 2, 2, cv2.BORDER_REFLECT_101)
    rgb = cv2.demosaicing(padded, code)[2:-2, 2:-2].astype(np.float32)
    rgb = (rgb - np.float32(b_max)) / np.float32(white - b_max)
    return rgb


def _saturation_full(site_sat: np.ndarray) -> np.ndarray:
    kernel = np.ones((3, 3), np.uint8)
    return cv2.dilate(site_sat.astype(np.uint8), kernel, borderType=cv2.BORDER_REPLICATE) > 0


def _bilinear(mosaic, site_black, channels, white):
    return _opencv(mosaic, site_black, channels, white, ""), _saturation_full(mosaic >= white)


def _edge_aware(mosaic, site_black, channels, white):
    return _opencv(mosaic, site_black, channels, white, "_EA"), _saturation_full(mosaic >= white)


def _half(mosaic, site_black, channels, white):
    h, w = mosaic.shape
    if h % 2 or w % 2:
        raise InputError(f"raw: half-size demosaic needs an even mosaic, got {mosaic.shape}")
    norm = (mosaic.astype(np.float64) - site_black) / (white - site_black)
    out = np.zeros((h // 2, w // 2, 3))
    count = np.zeros(3)
    for dy in (0, 1):
        for dx in (0, 1):
            c = int(channels[dy, dx])
            out[..., c] += norm[dy::2, dx::2]
            count[c] += 1
    if np.any(count == 0):
        raise InputError("raw: the CFA tile lacks one of R, G, B")
    sat = mosaic >= white
    tile_sat = sat[0::2, 0::2] | sat[0::2, 1::2] | sat[1::2, 0::2] | sat[1::2, 1::2]
    return (out / count).astype(np.float32), tile_sat


Demosaic = Callable[[np.ndarray, np.ndarray, np.ndarray, float], tuple[np.ndarray, np.ndarray]]
DEMOSAIC: dict[str, Demosaic | None] = {
    "bilinear": _bilinear,
    "ea": _edge_aware,
    "half": _half,
    "rawpy": None,  # needs the LibRaw object: handled in read_raw
}


def mosaic_to_linear(
    mosaic: np.ndarray,
    channels: np.ndarray,
    black_level: float | np.ndarray,
    white_level: float,
    *,
    method: str = "bilinear",
) -> tuple[np.ndarray, np.ndarray]:
    """Raw mosaic (H, W) uint16 DN -> ((H, W, 3) float32 camera RGB, (H, W) bool saturated).

    ``channels``: (H, W) 0/1/2 = R/G/B of every site (at least its 2x2 tile); ``black_level``: one
    value or four (per 2x2 site, row-major) in DN; ``white_level`` in DN. Pure.
    """
    fn = DEMOSAIC.get(method)
    if fn is None:
        valid = ", ".join(k for k, v in DEMOSAIC.items() if v is not None)
        raise ConfigError(f"demosaic method {method!r} is unknown here; valid: {valid}")
    mosaic = np.asarray(mosaic)
    if mosaic.ndim != 2 or mosaic.dtype != np.uint16:
        raise InputError(f"raw: mosaic {mosaic.shape} {mosaic.dtype}; expected (H, W) uint16")
    channels = np.asarray(channels)
    site_black = _site_black(np.asarray(black_level), mosaic.shape)
    if not float(white_level) > float(site_black.max()):
        raise InputError(f"raw: white level {white_level} is not above the black level")
    return fn(mosaic, site_black, channels, float(white_level))


@dataclass(frozen=True)
class RawMosaic:
    """The raw data of a frame, undecoded: ``mosaic`` (H, W) uint16 DN, ``channels`` (H, W)
    0/1/2 = R/G/B per site, ``black`` (H, W) DN per site, ``white`` DN."""

    mosaic: np.ndarray
    channels: np.ndarray
    black: np.ndarray
    white: float

    def normalised(self) -> tuple[np.ndarray, np.ndarray]:
        """((H, W) float64 (DN - black) / (white - black), (H, W) bool saturated sites)."""
        x = (self.mosaic.astype(np.float64) - self.black) / (self.white - self.black)
        return x, self.mosaic >= self.white


def _decode(path: Path, postprocess: bool) -> tuple[RawMosaic, np.ndarray | None]:
    import rawpy

    if not path.is_file():
        raise InputError(f"{path}: no such raw file")
    try:
        with rawpy.imread(str(path)) as raw:
            # raw_image_visible is a view into LibRaw's memory: copy it inside the with block
            mosaic = np.array(raw.raw_image_visible, dtype=np.uint16, copy=True)
            desc = raw.color_desc.decode()
            colors = np.array(raw.raw_colors_visible, copy=True)
            black = np.array(raw.black_level_per_channel, dtype=float)
            white = float(raw.white_level)
            pp = None
            if postprocess:
                pp = raw.postprocess(
                    gamma=(1, 1),
                    no_auto_bright=True,
                    output_bps=16,
                    output_color=rawpy.ColorSpace.raw,
                    user_wb=[1.0, 1.0, 1.0, 1.0],
                    user_flip=0,
                    adjust_maximum_thr=0.0,
                    demosaic_algorithm=rawpy.DemosaicAlgorithm.AHD,
                )
    except (rawpy.LibRawError, OSError) as exc:
        raise InputError(f"{path}: rawpy cannot decode it ({exc})") from exc
    # LibRaw's colour indices -> R/G/B (color_desc is e.g. "RGBG": index 3 is the second green);
    # black_level_per_channel is indexed by colour index
    to_rgb = np.array([_CHANNEL[c] for c in desc])
    return RawMosaic(mosaic, to_rgb[colors], black[colors], white), pp


def read_mosaic(path: str | Path) -> RawMosaic:
    """The undecoded CFA data of a raw file (rawpy), for per-site work (HDR checks, noise)."""
    return _decode(Path(path), False)[0]


def read_raw(path: str | Path, *, method: str = "bilinear") -> LinearImage:
    """Decode a raw file (rawpy) into a :class:`LinearImage` (see the module docstring)."""
    if method not in DEMOSAIC:
        raise ConfigError(f"demosaic method {method!r} is unknown; valid: {', '.join(DEMOSAIC)}")
    path = Path(path)
    raw, pp = _decode(path, method == "rawpy")
    tags = read_dng_tags(path) if path.suffix.lower() == ".dng" else None
    exposure = tags.exposure_s if tags is not None else None
    site_black = raw.black[:2, :2].reshape(-1)
    if pp is not None:
        rgb = pp.astype(np.float32) / np.float32(65535.0)
        sat = _saturation_full(raw.mosaic >= raw.white)
    else:
        rgb, sat = mosaic_to_linear(raw.mosaic, raw.channels, site_black, raw.white, method=method)
    black_t = tuple(float(b) for b in site_black)
    return LinearImage(rgb, sat, exposure, black_t, raw.white, tags)


def bayer_channels(pattern: str, height: int, width: int) -> np.ndarray:
    """(H, W) channel index 0/1/2 of a 2x2 CFA ``pattern`` such as "RGGB"."""
    if len(pattern) != 4 or set(pattern) - set("RGB"):
        raise InputError(f"CFA pattern {pattern!r} is not a 2x2 pattern of R, G, B")
    tile = np.array([_CHANNEL[c] for c in pattern]).reshape(2, 2)
    return np.tile(tile, (height // 2 + 1, width // 2 + 1))[:height, :width]


__all__ = [
    "DEMOSAIC",
    "DngTags",
    "LinearImage",
    "RawMosaic",
    "bayer_channels",
    "mosaic_to_linear",
    "read_dng_tags",
    "read_mosaic",
    "read_raw",
]
