"""Analytic BRDF models, vectorised (pure numpy).

Every model is a frozen dataclass with ``eval(wi, wo) -> (..., 3)``: the BRDF rho in 1/sr for
LOCAL unit directions wi, wo (..., 3) (z = normal, both pointing away from the surface), 0 where
wi_z <= 0 or wo_z <= 0. Colour parameters are RGB 3-tuples (a scalar is grey). The diffuse term
of every model is ``diffuse / pi`` added to its specular lobe (no Fresnel coupling between them).

Models are registered by name in `MODELS`; `make_brdf(name, **params)` builds one.
`directional_albedo` is the white-furnace integral used to check energy conservation.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Protocol, runtime_checkable

import numpy as np

from rig.errors import ConfigError

RGB = tuple[float, float, float]


@runtime_checkable
class BRDF(Protocol):
    """Anything that evaluates rho(wi, wo) in 1/sr for local directions (..., 3) -> (..., 3)."""

    def eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray: ...


def _rgb(model: str, name: str, value, *, lo: float = 0.0, hi: float = np.inf) -> RGB:
    """Validate a colour parameter (scalar or 3 values) into an RGB tuple within [lo, hi]."""
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.size == 1:
        arr = np.repeat(arr, 3)
    if arr.size != 3 or not np.all(np.isfinite(arr)) or np.any(arr < lo) or np.any(arr > hi):
        raise ConfigError(
            f"{model}: {name}={value!r} is not allowed; expected a scalar or 3 finite values "
            f"in [{lo:g}, {hi:g}]"
        )
    return (float(arr[0]), float(arr[1]), float(arr[2]))


def _positive(model: str, name: str, value, *, hi: float = np.inf) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = np.nan
    if not np.isfinite(v) or v <= 0 or v > hi:
        raise ConfigError(
            f"{model}: {name}={value!r} is not allowed; expected a number in (0, {hi:g}]"
        )
    return v


def _prepare(wi, wo) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Broadcast inputs; return (wi, wo, cos_i, cos_o, valid) in a float dtype.

    float32 inputs stay float32 (the renderer's low-memory mode); anything else is float64.
    """
    wi = np.asarray(wi)
    wo = np.asarray(wo)
    dt = np.result_type(wi.dtype, wo.dtype, np.float32)
    if dt not in (np.float32, np.float64):
        dt = np.float64
    wi = wi.astype(dt, copy=False)
    wo = wo.astype(dt, copy=False)
    ci = wi[..., 2]
    co = wo[..., 2]
    valid = (ci > 0) & (co > 0)
    return wi, wo, ci, co, valid


def _half(wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
    h = wi + wo
    n = np.sqrt(np.sum(h * h, axis=-1, keepdims=True))
    return h / np.where(n > 0, n, 1.0)


def _colour(scalar: np.ndarray, rgb: RGB, dtype) -> np.ndarray:
    return scalar[..., None] * np.asarray(rgb, dtype=dtype)


@dataclass(frozen=True)
class Lambert:
    """Lambertian: rho = albedo / pi."""

    albedo: RGB = (0.5, 0.5, 0.5)

    def __post_init__(self):
        object.__setattr__(self, "albedo", _rgb("lambert", "albedo", self.albedo))

    def eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        wi, _, _, _, valid = _prepare(wi, wo)
        return _colour(valid.astype(wi.dtype) / np.pi, self.albedo, wi.dtype)


@dataclass(frozen=True)
class BlinnPhong:
    """Energy-normalised Blinn-Phong:
    rho = diffuse / pi + specular (n + 8) / (8 pi) cos^n(theta_h), n = exponent.

    (n + 8) / (8 pi) is the usual approximate normalisation (Akenine-Moller et al.): the
    directional albedo of the lobe is close to 1 at normal incidence for every n (see tests).
    """

    diffuse: RGB = (0.5, 0.5, 0.5)
    specular: RGB = (0.04, 0.04, 0.04)
    exponent: float = 50.0

    def __post_init__(self):
        object.__setattr__(self, "diffuse", _rgb("blinn_phong", "diffuse", self.diffuse))
        object.__setattr__(self, "specular", _rgb("blinn_phong", "specular", self.specular))
        object.__setattr__(self, "exponent", _positive("blinn_phong", "exponent", self.exponent))

    def eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        wi, wo, _, _, valid = _prepare(wi, wo)
        ch = np.clip(_half(wi, wo)[..., 2], 0.0, 1.0)
        n = self.exponent
        lobe = np.where(valid, (n + 8.0) / (8.0 * np.pi) * ch**n, 0.0).astype(wi.dtype)
        diff = valid.astype(wi.dtype) / np.pi
        return _colour(diff, self.diffuse, wi.dtype) + _colour(lobe, self.specular, wi.dtype)


@dataclass(frozen=True)
class Ward:
    """Isotropic Ward (1992) with its standard normalisation:
    rho = diffuse / pi + specular exp(-tan^2(theta_h) / alpha^2) / (4 pi alpha^2 sqrt(cos_i cos_o)).

    The normalisation is exact only for small alpha near normal incidence; the 1/sqrt(cos_i cos_o)
    factor makes the directional albedo exceed 1 at grazing angles (a known defect, see tests).
    """

    diffuse: RGB = (0.5, 0.5, 0.5)
    specular: RGB = (0.04, 0.04, 0.04)
    alpha: float = 0.2

    def __post_init__(self):
        object.__setattr__(self, "diffuse", _rgb("ward", "diffuse", self.diffuse))
        object.__setattr__(self, "specular", _rgb("ward", "specular", self.specular))
        object.__setattr__(self, "alpha", _positive("ward", "alpha", self.alpha))

    def eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        wi, wo, ci, co, valid = _prepare(wi, wo)
        ch2 = np.clip(_half(wi, wo)[..., 2], 1e-12, 1.0) ** 2
        tan2 = (1.0 - ch2) / ch2
        a2 = self.alpha**2
        cc = np.where(valid, ci * co, 1.0)
        lobe = np.exp(-tan2 / a2) / (4.0 * np.pi * a2 * np.sqrt(cc))
        lobe = np.where(valid, lobe, 0.0).astype(wi.dtype)
        diff = valid.astype(wi.dtype) / np.pi
        return _colour(diff, self.diffuse, wi.dtype) + _colour(lobe, self.specular, wi.dtype)


FRESNEL = ("schlick", "none")


@dataclass(frozen=True)
class CookTorrance:
    """Microfacet Cook-Torrance with the GGX distribution (Mitsuba 3's `roughconductor` lobe):
    rho = diffuse / pi + F D G / (4 cos_i cos_o), with

    - D(h) = alpha^2 / (pi ((n.h)^2 (alpha^2 - 1) + 1)^2), alpha = roughness (Mitsuba's convention,
      no squaring),
    - G = G1(wi) G1(wo), separable Smith for GGX: G1(w) = 2 / (1 + sqrt(1 + alpha^2 tan^2 theta_w)),
    - F = Schlick, F0 + (1 - F0)(1 - wi.h)^5 with F0 = specular (``fresnel="schlick"``), or the
      constant ``specular`` (``fresnel="none"``: a conductor with specular_reflectance = specular).
    """

    diffuse: RGB = (0.0, 0.0, 0.0)
    specular: RGB = (0.9, 0.9, 0.9)
    roughness: float = 0.2
    fresnel: str = "schlick"

    def __post_init__(self):
        object.__setattr__(self, "diffuse", _rgb("cook_torrance", "diffuse", self.diffuse))
        object.__setattr__(self, "specular", _rgb("cook_torrance", "specular", self.specular))
        object.__setattr__(
            self, "roughness", _positive("cook_torrance", "roughness", self.roughness)
        )
        if self.fresnel not in FRESNEL:
            raise ConfigError(
                f"cook_torrance: fresnel={self.fresnel!r} is not known; valid: {', '.join(FRESNEL)}"
            )

    def distribution(self, cos_h: np.ndarray) -> np.ndarray:
        """GGX normal distribution D (1/sr) at cos(theta_h); integral of D cos(theta_h) dw = 1."""
        c2 = np.asarray(cos_h) ** 2
        a2 = self.roughness**2
        return a2 / (np.pi * (c2 * (a2 - 1.0) + 1.0) ** 2) * (np.asarray(cos_h) > 0)

    def smith_g1(self, cos_w: np.ndarray) -> np.ndarray:
        """Smith masking G1 for GGX of a direction at cos(theta_w) > 0."""
        c2 = np.clip(np.asarray(cos_w) ** 2, 1e-30, 1.0)
        tan2 = (1.0 - c2) / c2
        return 2.0 / (1.0 + np.sqrt(1.0 + self.roughness**2 * tan2))

    def eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        wi, wo, ci, co, valid = _prepare(wi, wo)
        h = _half(wi, wo)
        d = self.distribution(h[..., 2])
        g = self.smith_g1(ci) * self.smith_g1(co)
        cc = np.where(valid, 4.0 * ci * co, 1.0)
        lobe = np.where(valid, d * g / cc, 0.0).astype(wi.dtype)
        diff = valid.astype(wi.dtype) / np.pi
        out = _colour(diff, self.diffuse, wi.dtype)
        f0 = np.asarray(self.specular, dtype=wi.dtype)
        if self.fresnel == "none":
            return out + lobe[..., None] * f0
        cd = np.clip(np.sum(wi * h, axis=-1), 0.0, 1.0)
        m5 = ((1.0 - cd) ** 5)[..., None]
        return out + lobe[..., None] * (f0 + (1.0 - f0) * m5)


MODELS: dict[str, Callable[..., BRDF]] = {
    "lambert": Lambert,
    "blinn_phong": BlinnPhong,
    "ward": Ward,
    "cook_torrance": CookTorrance,
}


def make_brdf(name: str, **params) -> BRDF:
    """Build a registered model by name, e.g. ``make_brdf("ward", specular=0.1, alpha=0.15)``."""
    cls = MODELS.get(name)
    if cls is None:
        raise ConfigError(f"BRDF model {name!r} is not known; valid models: {', '.join(MODELS)}")
    allowed = [f.name for f in fields(cls)]  # type: ignore[arg-type]
    unknown = sorted(set(params) - set(allowed))
    if unknown:
        raise ConfigError(
            f"BRDF model {name!r}: unknown parameter(s) {', '.join(unknown)}; "
            f"allowed: {', '.join(allowed)}"
        )
    return cls(**params)


def directional_albedo(
    brdf: BRDF, wo: np.ndarray, *, n_theta: int = 256, n_phi: int = 256
) -> np.ndarray:
    """White-furnace integral a(wo) = integral over the hemisphere of rho(wi, wo) cos(theta_i) dwi.

    wo: local unit directions (..., 3). Returns (..., 3). Quadrature: Gauss-Legendre in
    cos(theta_i) on [0, 1] (n_theta nodes) times the midpoint rule in phi_i (n_phi nodes), which
    is exact for a Lambertian and converges fast for smooth lobes (use more nodes for sharp ones).
    """
    wo = np.asarray(wo, dtype=float)
    x, w = np.polynomial.legendre.leggauss(n_theta)
    mu = 0.5 * (x + 1.0)
    wmu = 0.5 * w
    phi = 2.0 * np.pi * (np.arange(n_phi) + 0.5) / n_phi
    st = np.sqrt(1.0 - mu**2)
    wi = np.stack(
        np.broadcast_arrays(st[:, None] * np.cos(phi), st[:, None] * np.sin(phi), mu[:, None]),
        axis=-1,
    ).reshape(-1, 3)
    weight = (wmu[:, None] * mu[:, None] * (2.0 * np.pi / n_phi) * np.ones(n_phi)).reshape(-1)
    lead = wo.shape[:-1]
    flat = wo.reshape(-1, 3)
    out = np.empty((flat.shape[0], 3))
    for k, v in enumerate(flat):
        out[k] = np.einsum("dc,d->c", brdf.eval(wi, v[None, :]), weight)
    return out.reshape(*lead, 3)


__all__ = [
    "BRDF",
    "FRESNEL",
    "MODELS",
    "BlinnPhong",
    "CookTorrance",
    "Lambert",
    "Ward",
    "directional_albedo",
    "make_brdf",
]
