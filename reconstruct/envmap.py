"""Lat-long environment maps in the fixed orientation (DESIGN.md section 2; Mitsuba's `envmap`).

Pixel (row i, col j) of an H x W map is the direction
``theta = pi (i + 0.5) / H, phi = 2 pi (j + 0.5) / W,
d = (sin theta sin phi, cos theta, -sin theta cos phi)``, solid angle (2 pi / W)(pi / H) sin theta.
Values are linear radiance (W sr^-1 m^-2 or any consistent unit), shape (H, W, C).

Lighting types (each exposes ``directions`` and ``weighted`` quadrature terms): `Environment`
(distant, a map), `PointLights` (distant point lights) and `NearLights` (point lights at known
positions: per-point directions and 1/r^2 falloff from `NearLights.at`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from rig.errors import InputError


def latlong_directions(height: int, width: int) -> np.ndarray:
    """World directions (H, W, 3) of the texel centres."""
    theta = np.pi * (np.arange(height) + 0.5) / height
    phi = 2.0 * np.pi * (np.arange(width) + 0.5) / width
    st = np.sin(theta)[:, None]
    return np.stack(
        np.broadcast_arrays(
            st * np.sin(phi)[None, :], np.cos(theta)[:, None], -st * np.cos(phi)[None, :]
        ),
        axis=-1,
    )


def latlong_solid_angles(height: int, width: int) -> np.ndarray:
    """Solid angle (H, W) of each texel in sr: (2 pi / W)(pi / H) sin(theta)."""
    theta = np.pi * (np.arange(height) + 0.5) / height
    return np.broadcast_to(
        (2.0 * np.pi / width) * (np.pi / height) * np.sin(theta)[:, None], (height, width)
    ).copy()


def direction_to_latlong(d: np.ndarray, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Continuous pixel coordinates (row, col) of world directions, texel centres at integers."""
    d = np.asarray(d, dtype=float)
    theta = np.arccos(np.clip(d[..., 1], -1.0, 1.0))
    phi = np.mod(np.arctan2(d[..., 0], -d[..., 2]), 2.0 * np.pi)
    return theta / np.pi * height - 0.5, phi / (2.0 * np.pi) * width - 0.5


@dataclass(frozen=True, eq=False)
class Environment:
    """A lat-long environment map: radiance (H, W, C) float, C = 3 for RGB."""

    radiance: np.ndarray

    def __post_init__(self):
        r = np.asarray(self.radiance)
        if r.ndim == 2:
            r = r[..., None]
        if r.ndim != 3 or r.shape[1] != 2 * r.shape[0] or r.shape[0] < 2:
            raise InputError(
                f"environment map: shape {np.shape(self.radiance)} is not a lat-long map; "
                "expected (H, 2H, C) with H >= 2"
            )
        if not np.all(np.isfinite(r)):
            raise InputError("environment map: contains NaN or infinite radiance")
        object.__setattr__(self, "radiance", np.asarray(r, dtype=float))

    @property
    def height(self) -> int:
        return self.radiance.shape[0]

    @property
    def width(self) -> int:
        return self.radiance.shape[1]

    @cached_property
    def directions(self) -> np.ndarray:
        """(H*W, 3) texel directions, row-major."""
        return latlong_directions(self.height, self.width).reshape(-1, 3)

    @cached_property
    def solid_angles(self) -> np.ndarray:
        """(H*W,) texel solid angles in sr."""
        return latlong_solid_angles(self.height, self.width).reshape(-1)

    @cached_property
    def weighted(self) -> np.ndarray:
        """(H*W, C) radiance times solid angle: the quadrature weights L_d dw_d."""
        return self.radiance.reshape(-1, self.radiance.shape[2]) * self.solid_angles[:, None]

    def power(self) -> np.ndarray:
        """Integral of radiance over the sphere per channel (sum of L dw)."""
        return self.weighted.sum(axis=0)

    def lookup(self, d: np.ndarray) -> np.ndarray:
        """Bilinear radiance (..., C) in world directions d (..., 3); wraps in phi, clamps at poles."""
        r, c = direction_to_latlong(d, self.height, self.width)
        r = np.clip(r, 0.0, self.height - 1.0)
        r0 = np.floor(r).astype(int)
        r1 = np.minimum(r0 + 1, self.height - 1)
        fr = (r - r0)[..., None]
        c0f = np.floor(c)
        fc = (c - c0f)[..., None]
        c0 = np.mod(c0f.astype(int), self.width)
        c1 = np.mod(c0 + 1, self.width)
        L = self.radiance
        return (1 - fr) * ((1 - fc) * L[r0, c0] + fc * L[r0, c1]) + fr * (
            (1 - fc) * L[r1, c0] + fc * L[r1, c1]
        )

    def downsample(self, height: int) -> Environment:
        """Energy-preserving resampling to (height, 2 height): each coarse texel holds the
        solid-angle-weighted mean of the fine texels it overlaps, so sum(L dw) is unchanged
        exactly (to rounding) for any ratio, integer or not."""
        if height < 2 or height > self.height:
            raise InputError(
                f"environment map: cannot downsample {self.height}x{self.width} to height {height}; "
                f"allowed heights are 2..{self.height}"
            )
        if height == self.height:
            return self
        width = 2 * height
        rows = _overlap(self.height, height)
        cols = _overlap(self.width, width)
        fine = self.radiance * latlong_solid_angles(self.height, self.width)[..., None]
        # rows (h, H) @ fine (H, W, C) @ cols^T (W, w) as two BLAS contractions (a plain einsum
        # of the three operands loops over all h x w x H x W terms)
        coarse = np.tensordot(np.tensordot(rows, fine, axes=(1, 0)), cols, axes=(1, 1))
        coarse = coarse.transpose(0, 2, 1)
        return Environment(coarse / latlong_solid_angles(height, width)[..., None])

    def rotated_y(self, angle_rad: float) -> Environment:
        """The environment turned by angle_rad about +Y (right-handed), resampled bilinearly.

        Equivalently, the lighting an object sees after it turns by -angle_rad on a turntable.
        """
        c, s = np.cos(angle_rad), np.sin(angle_rad)
        rot = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
        d = latlong_directions(self.height, self.width)
        return Environment(self.lookup(d @ rot))  # L'(d) = L(R^-1 d); d @ R = R^T d


@dataclass(frozen=True, eq=False)
class PointLights:
    """Distant point lights (calibrated LEDs): unit directions (K, 3) toward each light and the
    irradiance (K, C) each delivers at normal incidence. Same quadrature interface as
    `Environment` (``directions``, ``weighted``), so renderers and the system matrix take either."""

    directions: np.ndarray
    irradiance: np.ndarray

    def __post_init__(self):
        d = np.atleast_2d(np.asarray(self.directions, dtype=float))
        e = np.asarray(self.irradiance, dtype=float)
        if e.ndim == 0:  # one grey irradiance for every light
            e = np.full((d.shape[0], 3), float(e))
        if e.ndim == 1:
            e = (
                np.repeat(e[:, None], 3, axis=1)
                if e.shape[0] == d.shape[0]
                else np.tile(e, (d.shape[0], 1))
            )
        if d.ndim != 2 or d.shape[1] != 3 or e.shape[0] != d.shape[0]:
            raise InputError(
                f"point lights: directions {np.shape(self.directions)} and irradiance "
                f"{np.shape(self.irradiance)} do not match; expected (K, 3) and (K, C)"
            )
        norm = np.linalg.norm(d, axis=1, keepdims=True)
        if np.any(norm < 1e-9):
            raise InputError("point lights: a light direction has zero length")
        object.__setattr__(self, "directions", d / norm)
        object.__setattr__(self, "irradiance", e)

    @property
    def weighted(self) -> np.ndarray:
        """(K, C) quadrature weights: the irradiance of each light."""
        return self.irradiance

    def power(self) -> np.ndarray:
        return self.irradiance.sum(axis=0)


@dataclass(frozen=True, eq=False)
class NearLights:
    """Point lights at known positions (calibrated LEDs): near-field lighting (DESIGN.md section 2).

    positions (K, 3) world metres; irradiance (K, C) each light delivers at normal incidence at
    ``reference`` (3,) (the object centre, where calibration measured it). At a surface point x
    light k arrives from ``(p_k - x) / |p_k - x|`` with irradiance
    ``E_k |p_k - reference|^2 / |p_k - x|^2`` (an isotropic point source). ``directions`` and
    ``weighted`` are the distant approximation at the reference point (what `PointLights` holds),
    for code that only needs the lighting's overall shape; `at` gives the exact per-point terms.
    """

    positions: np.ndarray
    irradiance: np.ndarray
    reference: np.ndarray

    def __post_init__(self):
        p = np.atleast_2d(np.asarray(self.positions, dtype=float))
        ref = np.asarray(self.reference, dtype=float).reshape(-1)
        if p.ndim != 2 or p.shape[1] != 3 or ref.shape != (3,):
            raise InputError(
                f"near lights: positions {np.shape(self.positions)} and reference "
                f"{np.shape(self.reference)}; expected (K, 3) and (3,) in metres"
            )
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(ref))):
            raise InputError("near lights: positions and reference must be finite")
        distant = PointLights(p - ref, self.irradiance)  # validates the irradiance's shape
        if np.any(np.linalg.norm(p - ref, axis=1) < 1e-6):
            raise InputError("near lights: a light sits at the reference point")
        object.__setattr__(self, "positions", p)
        object.__setattr__(self, "reference", ref)
        object.__setattr__(self, "irradiance", distant.irradiance)
        object.__setattr__(self, "_distant", distant)

    @property
    def directions(self) -> np.ndarray:
        """(K, 3) unit directions toward each light from the reference point."""
        return self._distant.directions

    @property
    def weighted(self) -> np.ndarray:
        """(K, C) irradiance at the reference point."""
        return self.irradiance

    def power(self) -> np.ndarray:
        return self.irradiance.sum(axis=0)

    def distant(self) -> PointLights:
        """The distant approximation: every point lit as the reference point is."""
        return self._distant

    def at(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per-point lighting at surface points (P, 3) m: unit directions (P, K, 3) toward each
        light and irradiance (P, K, C) with the 1/r^2 falloff."""
        x = np.asarray(points, dtype=float)
        if x.ndim != 2 or x.shape[1] != 3 or not np.all(np.isfinite(x)):
            raise InputError(
                f"near lights: surface points of shape {x.shape}; expected finite (P, 3) metres"
            )
        to = self.positions[None, :, :] - x[:, None, :]  # (P, K, 3)
        r2 = np.einsum("pkj,pkj->pk", to, to)
        if np.any(r2 < 1e-12):
            raise InputError("near lights: a surface point coincides with a light")
        ref2 = np.sum((self.positions - self.reference) ** 2, axis=1)  # (K,)
        dirs = to / np.sqrt(r2)[..., None]
        return dirs, self.irradiance[None, :, :] * (ref2[None, :] / r2)[..., None]


def _overlap(n_fine: int, n_coarse: int) -> np.ndarray:
    """(n_coarse, n_fine) fraction of each fine cell covered by each coarse cell on [0, 1]."""
    fe = np.linspace(0.0, 1.0, n_fine + 1)
    ce = np.linspace(0.0, 1.0, n_coarse + 1)
    lo = np.maximum(ce[:-1, None], fe[None, :-1])
    hi = np.minimum(ce[1:, None], fe[None, 1:])
    return np.clip(hi - lo, 0.0, None) * n_fine


__all__ = [
    "Environment",
    "NearLights",
    "PointLights",
    "direction_to_latlong",
    "latlong_directions",
    "latlong_solid_angles",
]
