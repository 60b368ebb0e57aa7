"""Synthetic natural environments (pure numpy, seeded) in the fixed lat-long orientation.

Each preset combines a sky gradient (zenith to horizon colour, by elevation), a ground, an
optional sun (a uniform disc of a few degrees, very bright, with a soft aureole), optional
softboxes (bright rounded rectangles with soft edges) and a few soft coloured blobs (von
Mises-Fisher lobes whose directions and colours come from ``seed``).

Directions are given by elevation (degrees above the horizon, +Y up) and azimuth (degrees from
+Z, the default camera, toward +X): ``d = (cos e sin a, sin e, cos e cos a)``.

The sun disc is supersampled (8 x 8 per texel, by solid angle), so its power is right at any
map height; its radius (2 deg for "sunny") is about one texel of the 64 x 128 fit resolution,
which `Environment.downsample` handles exactly (energy preserving). Use ``features(name, seed)``
for the ground-truth directions (sun, blob and softbox centres).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from reconstruct.envmap import Environment, latlong_directions, latlong_solid_angles
from rig.errors import ConfigError

RGB = tuple[float, float, float]


def direction(elevation_deg: float, azimuth_deg: float) -> np.ndarray:
    """World unit vector (3,) at an elevation above the horizon and azimuth from +Z toward +X."""
    e, a = np.radians(elevation_deg), np.radians(azimuth_deg)
    return np.array([np.cos(e) * np.sin(a), np.sin(e), np.cos(e) * np.cos(a)])


@dataclass(frozen=True)
class Sun:
    """A uniform disc: angular radius in degrees, radiance chosen so that the disc alone gives
    ``irradiance`` (per channel) on a surface facing it."""

    elevation: float
    azimuth: float
    radius_deg: float
    irradiance: RGB
    aureole: float = 0.0  # peak radiance of the soft glow around the disc (fraction of zenith)


@dataclass(frozen=True)
class Softbox:
    """A soft rounded rectangle of the given angular half-sizes (degrees) and radiance."""

    elevation: float
    azimuth: float
    half_width_deg: float
    half_height_deg: float
    radiance: RGB


@dataclass(frozen=True)
class Preset:
    zenith: RGB
    horizon: RGB
    ground: RGB
    sun: Sun | None = None
    softboxes: tuple[Softbox, ...] = ()
    n_blobs: int = 3
    blob_radiance: float = 0.5
    overcast: bool = False  # CIE overcast luminance law (1 + 2 sin e) / 3 instead of a gradient


PRESETS: dict[str, Preset] = {
    "sunny": Preset(
        zenith=(0.18, 0.35, 0.85),
        horizon=(0.65, 0.78, 1.0),
        ground=(0.22, 0.2, 0.17),
        sun=Sun(
            elevation=45.0, azimuth=35.0, radius_deg=2.0, irradiance=(14.0, 13.0, 11.5), aureole=2.0
        ),
        n_blobs=3,
        blob_radiance=0.4,
    ),
    "sunset": Preset(
        zenith=(0.08, 0.12, 0.35),
        horizon=(1.0, 0.55, 0.25),
        ground=(0.12, 0.08, 0.06),
        sun=Sun(
            elevation=8.0, azimuth=-60.0, radius_deg=2.5, irradiance=(9.0, 5.0, 2.0), aureole=3.0
        ),
        n_blobs=3,
        blob_radiance=0.3,
    ),
    "studio": Preset(
        zenith=(0.03, 0.03, 0.03),
        horizon=(0.05, 0.05, 0.05),
        ground=(0.02, 0.02, 0.02),
        softboxes=(
            Softbox(35.0, 40.0, 15.0, 10.0, (12.0, 12.0, 11.0)),  # key
            Softbox(10.0, -70.0, 12.0, 20.0, (3.0, 3.2, 3.5)),  # fill
            Softbox(50.0, 170.0, 8.0, 8.0, (6.0, 6.0, 6.0)),  # rim
        ),
        n_blobs=2,
        blob_radiance=0.2,
    ),
    "overcast": Preset(
        zenith=(0.9, 0.92, 0.95),
        horizon=(0.9, 0.92, 0.95),
        ground=(0.18, 0.18, 0.17),
        overcast=True,
        n_blobs=3,
        blob_radiance=0.15,
    ),
}


@dataclass(frozen=True, eq=False)
class EnvironmentFeatures:
    """Ground-truth directions of a preset: ``sun`` (3,) or None, ``blobs`` (K, 3),
    ``softboxes`` (S, 3); all world unit vectors."""

    sun: np.ndarray | None
    blobs: np.ndarray
    softboxes: np.ndarray


def _preset(name: str | Preset) -> Preset:
    if isinstance(name, Preset):
        return name
    p = PRESETS.get(name)
    if p is None:
        raise ConfigError(f"environment preset {name!r} is not known; valid: {', '.join(PRESETS)}")
    return p


def _blobs(preset: Preset, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Blob centres (K, 3), colours (K, 3) and vMF concentrations (K,) for a seed."""
    rng = np.random.default_rng(seed)
    k = preset.n_blobs
    elev = rng.uniform(-10.0, 60.0, k)
    azim = rng.uniform(-180.0, 180.0, k)
    centres = np.array([direction(e, a) for e, a in zip(elev, azim, strict=True)]).reshape(k, 3)
    hue = rng.uniform(0.0, 1.0, k)
    colours = 0.5 + 0.5 * np.cos(2 * np.pi * (hue[:, None] + np.array([0.0, 1 / 3, 2 / 3])))
    width = np.radians(rng.uniform(8.0, 20.0, k))  # angular std of each lobe
    return centres, colours * preset.blob_radiance, 1.0 / width**2


def features(name: str | Preset, seed: int = 0) -> EnvironmentFeatures:
    """The ground-truth feature directions of `make_environment(name, seed=seed)`."""
    p = _preset(name)
    centres, _, _ = _blobs(p, seed)
    sun = None if p.sun is None else direction(p.sun.elevation, p.sun.azimuth)
    boxes = np.array([direction(b.elevation, b.azimuth) for b in p.softboxes]).reshape(-1, 3)
    return EnvironmentFeatures(sun=sun, blobs=centres, softboxes=boxes)


def _sky(p: Preset, d: np.ndarray) -> np.ndarray:
    y = d[..., 1:2]
    up = np.clip(y, 0.0, 1.0)
    if p.overcast:
        sky = np.asarray(p.zenith) * (1.0 + 2.0 * up) / 3.0
    else:
        t = up**0.5  # fast change near the horizon, like a clear sky
        sky = (1 - t) * np.asarray(p.horizon) + t * np.asarray(p.zenith)
    ground = np.asarray(p.ground) * (0.6 + 0.4 * np.clip(1.0 + y, 0.0, 1.0))
    # a soft horizon, 1 deg wide, keeps the map band-limited enough for coarse fits
    w = 0.5 * (1.0 + np.tanh(y / np.sin(np.radians(1.0))))
    return w * sky + (1 - w) * ground


def _softbox(b: Softbox, d: np.ndarray) -> np.ndarray:
    c = direction(b.elevation, b.azimuth)
    right = np.cross([0.0, 1.0, 0.0], c)
    right /= np.linalg.norm(right)
    up = np.cross(c, right)
    front = d @ c
    u = np.degrees(np.arctan2(d @ right, front)) / b.half_width_deg
    v = np.degrees(np.arctan2(d @ up, front)) / b.half_height_deg
    r = (np.abs(u) ** 6 + np.abs(v) ** 6) ** (1 / 6)  # rounded rectangle
    mask = 0.5 * (1.0 - np.tanh((r - 1.0) / 0.08)) * (front > 0)
    return mask[..., None] * np.asarray(b.radiance)


def _sun_coverage(sun: Sun, height: int, width: int) -> tuple[np.ndarray, float]:
    """(H, W) fraction of each texel's solid angle inside the sun disc, and the disc's solid
    angle in sr. Only texels near the disc are supersampled (sub x sub, weighted by sin theta,
    with sub >= 8 and sub-samples at most a quarter of the disc radius apart)."""
    c = direction(sun.elevation, sun.azimuth)
    r = np.radians(sun.radius_deg)
    d = latlong_directions(height, width)
    ang = np.arccos(np.clip(d @ c, -1.0, 1.0))
    texel = np.pi / height
    sub = max(8, int(np.ceil(4.0 * texel / r)))
    near = np.argwhere(ang < r + 3.0 * texel)
    cov = np.zeros((height, width))
    o = (np.arange(sub) + 0.5) / sub
    for i, j in near:
        th = np.pi * (i + o) / height
        ph = 2.0 * np.pi * (j + o) / width
        st = np.sin(th)[:, None]
        dd = np.stack(
            np.broadcast_arrays(st * np.sin(ph), np.cos(th)[:, None], -st * np.cos(ph)), -1
        )
        inside = (dd @ c) >= np.cos(r)
        wgt = np.broadcast_to(st, inside.shape)
        cov[i, j] = np.sum(wgt * inside) / np.sum(wgt)
    return cov, 2.0 * np.pi * (1.0 - np.cos(r))


def make_environment(name: str | Preset, height: int = 256, seed: int = 0) -> Environment:
    """A synthetic environment (height, 2 height, 3) of linear radiance from a preset name
    (or a `Preset`, e.g. ``dataclasses.replace(PRESETS["sunny"], n_blobs=0)``).

    Presets: "sunny", "sunset", "studio" (softboxes, no sun), "overcast" (CIE overcast sky).
    ``seed`` places and colours the blobs; the sun and softboxes are fixed by the preset.
    """
    p = _preset(name)
    if int(height) != height or height < 4:
        raise ConfigError(f"environment: height={height!r}; expected an integer >= 4")
    height = int(height)
    width = 2 * height
    d = latlong_directions(height, width)
    rad = _sky(p, d)
    centres, colours, kappa = _blobs(p, seed)
    for mu, col, k in zip(centres, colours, kappa, strict=True):
        rad = rad + np.exp(k * (d @ mu - 1.0))[..., None] * col
    for b in p.softboxes:
        rad = rad + _softbox(b, d)
    if p.sun is not None:
        s = p.sun
        c = direction(s.elevation, s.azimuth)
        if s.aureole > 0:
            glow = np.exp(60.0 * (d @ c - 1.0))[..., None]  # ~7 deg wide
            rad = rad + s.aureole * glow * np.asarray(p.zenith)
        cov, _ = _sun_coverage(s, height, width)
        # normalise by the supersampled disc area so the sun's power is exact at any height
        sun_radiance = np.asarray(s.irradiance) / np.sum(cov * latlong_solid_angles(height, width))
        rad = rad + cov[..., None] * sun_radiance
    return Environment(rad)


def sun_power(name: str | Preset) -> np.ndarray:
    """Sum of L dw (per channel) the sun disc contributes to `make_environment(name, ...)` at
    every height (the disc radiance is normalised by its supersampled solid angle)."""
    p = _preset(name)
    if p.sun is None:
        return np.zeros(3)
    return np.asarray(p.sun.irradiance, dtype=float)


__all__ = [
    "PRESETS",
    "EnvironmentFeatures",
    "Preset",
    "Softbox",
    "Sun",
    "direction",
    "features",
    "make_environment",
    "sun_power",
]
