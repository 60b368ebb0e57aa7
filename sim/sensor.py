"""The simulated sensor: scene radiance to a raw RGGB Bayer mosaic (pure numpy, seeded).

Image formation, per photosite (row r, column c) of the mosaic:

```
cam      = color_matrix @ XYZ(radiance)             camera RGB, XYZ from linear sRGB (D65)
mean_e   = electrons_per_unit * exposure_s * cam[channel(r, c)]   (electrons, >= 0)
e        = min(Poisson(mean_e), full_well_e)        shot noise, full well
dn       = round(black_level + gain * (e + Normal(0, read_noise_e)))   clipped to [0, white_level]
```

So the scale from radiance to electrons is ``electrons_per_unit`` electrons per unit of camera RGB
per second: a neutral (D65-white) linear-sRGB radiance L gives ``electrons_per_unit * t * L`` mean
electrons in the green channel, and ``gain`` DN per electron on top of the black level. The noise
variance in DN is ``gain * (mean_dn - black_level) + (gain * read_noise_e)^2`` below saturation
(the photon-transfer curve). ``color_matrix`` is the DNG ColorMatrix1 (camera RGB from XYZ, D65),
normalised so the D65 white (Y = 1) maps to camera RGB with maximum 1; ``as_shot_neutral`` is that
white's camera RGB. Channel order of the 2x2 CFA tile is R G / G B (RGGB).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cache

import numpy as np

from rig.errors import ConfigError, InputError

# A plausible non-identity camera matrix (XYZ -> camera, D65), in 1/10000 units as DNG files store
# it; rows are normalised below so that the D65 white has camera RGB with maximum 1.
_CAMERA_MATRIX_D65 = (
    (4716, 603, -830),
    (-7798, 15474, 2480),
    (-1496, 1937, 6651),
)

CFA_RGGB = ((0, 1), (1, 2))  # channel index (R=0, G=1, B=2) of each photosite of the 2x2 tile


# linear sRGB (D65) -> CIE XYZ as IEC 61966-2-1:1999 publishes it (4 decimals), the matrix
# colour-science's "sRGB" colourspace uses (a test checks they are equal); written out here so
# that the simulated camera does not import colour-science (seconds of start-up) to build it
_SRGB_TO_XYZ = (
    (0.4124, 0.3576, 0.1805),
    (0.2126, 0.7152, 0.0722),
    (0.0193, 0.1192, 0.9505),
)


@cache
def srgb_to_xyz_matrix() -> np.ndarray:
    """(3, 3) linear sRGB (D65) to CIE XYZ (IEC 61966-2-1, as colour-science's sRGB)."""
    return np.array(_SRGB_TO_XYZ, dtype=float)


@cache
def d65_white_xyz() -> np.ndarray:
    """(3,) XYZ of the D65 white with Y = 1 (the sRGB white point)."""
    return srgb_to_xyz_matrix() @ np.ones(3)


def default_color_matrix() -> tuple[tuple[float, float, float], ...]:
    """The default ColorMatrix1: camera RGB from XYZ, D65 white -> max 1, on a 1/10000 grid."""
    m = np.array(_CAMERA_MATRIX_D65, dtype=float) / 10000.0
    m = m / np.max(m @ d65_white_xyz())
    m = np.round(m * 10000.0) / 10000.0
    return tuple(tuple(float(v) for v in row) for row in m)


@dataclass(frozen=True)
class SensorModel:
    """A linear raw sensor with an RGGB colour filter array.

    Levels are in DN (digital numbers of the 16-bit raw file), charges in electrons, ``gain`` in
    DN per electron, ``electrons_per_unit`` in electrons per (unit of camera-RGB radiance x s).
    """

    black_level: int = 512
    white_level: int = 16383
    full_well_e: float = 36000.0
    gain: float = 0.5
    read_noise_e: float = 4.0
    electrons_per_unit: float = 2.0e6
    iso: int = 100
    color_matrix: tuple[tuple[float, float, float], ...] = field(
        default_factory=default_color_matrix
    )

    def __post_init__(self):
        def bad(name, value, allowed):
            raise ConfigError(f"sensor: {name}={value!r} is not allowed; expected {allowed}")

        if not (0 <= int(self.black_level) < int(self.white_level) <= 65535):
            bad(
                "black_level/white_level",
                (self.black_level, self.white_level),
                "integers with 0 <= black < white <= 65535 DN",
            )
        for name in ("full_well_e", "gain", "electrons_per_unit"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                bad(name, v, "a positive number")
        if not (np.isfinite(self.read_noise_e) and self.read_noise_e >= 0):
            bad("read_noise_e", self.read_noise_e, "a number >= 0 electrons")
        if not (1 <= int(self.iso) <= 65535):
            bad("iso", self.iso, "an integer in [1, 65535]")
        m = np.asarray(self.color_matrix, dtype=float)
        if m.shape != (3, 3) or not np.all(np.isfinite(m)) or abs(np.linalg.det(m)) < 1e-6:
            bad("color_matrix", self.color_matrix, "an invertible 3x3 matrix (XYZ -> camera)")
        object.__setattr__(self, "black_level", int(self.black_level))
        object.__setattr__(self, "white_level", int(self.white_level))
        object.__setattr__(self, "iso", int(self.iso))
        object.__setattr__(self, "color_matrix", tuple(tuple(float(v) for v in row) for row in m))

    @property
    def camera_from_srgb(self) -> np.ndarray:
        """(3, 3) camera RGB from linear sRGB: color_matrix @ sRGB->XYZ."""
        return np.asarray(self.color_matrix) @ srgb_to_xyz_matrix()

    @property
    def as_shot_neutral(self) -> np.ndarray:
        """(3,) camera RGB of the D65 white (linear sRGB (1, 1, 1)), scaled to maximum 1."""
        n = np.asarray(self.color_matrix) @ d65_white_xyz()
        return n / n.max()

    def cfa_channels(self, height: int, width: int) -> np.ndarray:
        """(H, W) channel index (0 R, 1 G, 2 B) of every photosite (RGGB, row 0 = R G ...)."""
        tile = np.asarray(CFA_RGGB)
        return np.tile(tile, (height // 2 + 1, width // 2 + 1))[:height, :width]

    def mean_electrons(self, radiance: np.ndarray, exposure_s: float) -> np.ndarray:
        """(H, W) expected electrons per photosite (before noise and full-well clipping)."""
        rad = _check_radiance(radiance)
        m = self.camera_from_srgb
        h, w = rad.shape[:2]
        mosaic = np.empty((h, w))
        # per site of the 2x2 CFA tile, only the camera channel that site records
        for dr, row in enumerate(CFA_RGGB):
            for dc, channel in enumerate(row):
                site = rad[dr::2, dc::2]
                mosaic[dr::2, dc::2] = (
                    site[..., 0] * m[channel, 0]
                    + site[..., 1] * m[channel, 1]
                    + site[..., 2] * m[channel, 2]
                )
        np.clip(mosaic, 0.0, None, out=mosaic)
        return mosaic * (self.electrons_per_unit * float(exposure_s))

    def expose_to_raw(
        self, radiance: np.ndarray, exposure_s: float, rng: np.random.Generator
    ) -> np.ndarray:
        """Raw mosaic (H, W) uint16 of a linear-sRGB radiance image (H, W, 3) exposed exposure_s
        seconds; shot noise (Poisson), full well, read noise (Gaussian), quantisation, clipping."""
        if not (np.isfinite(exposure_s) and exposure_s > 0):
            raise ConfigError(
                f"sensor: exposure {exposure_s!r} s is not allowed; expected a positive time in s"
            )
        mean_e = self.mean_electrons(radiance, exposure_s)
        e = rng.poisson(np.minimum(mean_e, 1e12)).astype(float)
        e = np.minimum(e, self.full_well_e)
        if self.read_noise_e > 0:
            e += rng.normal(0.0, self.read_noise_e, size=e.shape)
        dn = np.rint(self.black_level + self.gain * e)
        return np.clip(dn, 0, self.white_level).astype(np.uint16)

    def expected_dn(self, radiance: np.ndarray, exposure_s: float) -> np.ndarray:
        """(H, W) noise-free DN (float), before clipping: black + gain * mean electrons."""
        return self.black_level + self.gain * self.mean_electrons(radiance, exposure_s)

    def dn_variance(self, mean_dn: np.ndarray) -> np.ndarray:
        """Noise variance in DN^2 at mean level mean_dn below saturation (photon transfer),
        plus the 1/12 DN^2 of rounding."""
        sig = np.clip(np.asarray(mean_dn, dtype=float) - self.black_level, 0.0, None)
        return self.gain * sig + (self.gain * self.read_noise_e) ** 2 + 1.0 / 12.0


def _check_radiance(radiance: np.ndarray) -> np.ndarray:
    rad = np.asarray(radiance, dtype=float)
    if rad.ndim != 3 or rad.shape[2] != 3 or rad.shape[0] < 2 or rad.shape[1] < 2:
        raise InputError(
            f"sensor: radiance of shape {rad.shape} is not allowed; expected (H, W, 3), H, W >= 2"
        )
    if rad.shape[0] % 2 or rad.shape[1] % 2:
        raise InputError(
            f"sensor: radiance of shape {rad.shape} has an odd size; the RGGB mosaic needs even H, W"
        )
    if not np.all(np.isfinite(rad)):
        raise InputError("sensor: radiance contains NaN or infinite values")
    return rad


__all__ = ["CFA_RGGB", "SensorModel", "default_color_matrix", "srgb_to_xyz_matrix"]
