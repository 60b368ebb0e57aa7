"""Analytic BRDF models, vectorised (pure numpy).

Every model is a frozen dataclass with ``eval(wi, wo) -> (..., 3)``: the BRDF rho in 1/sr for
LOCAL unit directions wi, wo (..., 3) (z = normal, both pointing away from the surface), 0 where
wi_z <= 0 or wo_z <= 0. Colour parameters are RGB 3-tuples (a scalar is grey). The diffuse term
of every model is ``diffuse / pi`` added to its specular lobe (no Fresnel coupling between them).

The analytic models are isotropic sums of scalar kernels of (cos_i, cos_o, wi.wo) times RGB
constants; ``terms(cos_i, cos_o, dot)`` exposes them so the renderer (and anyone assembling
linear systems) can turn each term into one matrix product.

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
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        arr = np.array([np.nan])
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


def _prepare(wi, wo) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(cos_i, cos_o, wi.wo, valid) of local directions, broadcast, in a float dtype.

    float32 inputs stay float32 (the renderer's low-memory mode); anything else is float64.
    """
    wi = np.asarray(wi)
    wo = np.asarray(wo)
    dt = np.result_type(wi.dtype, wo.dtype, np.float32)
    if dt not in (np.float32, np.float64):
        dt = np.float64
    wi = wi.astype(dt, copy=False)
    wo = wo.astype(dt, copy=False)
    ci, co = np.broadcast_arrays(wi[..., 2], wo[..., 2])
    dot = wi[..., 0] * wo[..., 0] + wi[..., 1] * wo[..., 1] + ci * co
    valid = (ci > 0) & (co > 0)
    return ci, co, dot, valid


def _half_cosines(ci: np.ndarray, co: np.ndarray, dot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(cos theta_h, cos theta_d) = (n.h, wi.h) of h = (wi + wo) / |wi + wo| from dot products:
    |wi + wo| = sqrt(2 + 2 wi.wo), n.h = (cos_i + cos_o) / |wi + wo|, wi.h = |wi + wo| / 2."""
    s = np.sqrt(np.maximum(2.0 + 2.0 * dot, 0.0))
    ch = np.minimum(np.maximum((ci + co) / np.where(s > 0, s, 1.0), 0.0), 1.0)
    return ch, 0.5 * s


Terms = list[tuple[np.ndarray | float, RGB]]


class _Isotropic:
    """Shared `eval` of the analytic models, which are sums of scalar kernels of
    (cos_i, cos_o, wi.wo) times RGB constants: rho = sum_k kernel_k * rgb_k (see `terms`).

    The renderer uses `terms` directly: each term of an image is then one matrix product."""

    def terms(self, ci: np.ndarray, co: np.ndarray, dot: np.ndarray) -> Terms:
        """[(kernel, rgb), ...] with rho = sum kernel * rgb for broadcastable cos_i, cos_o in
        (0, 1] and wi.wo in [-1, 1] (kernels must stay finite for any such inputs, consistent
        or not: the renderer gives pairs below a horizon weight 0 but still evaluates them)."""
        raise NotImplementedError

    def eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        ci, co, dot, valid = _prepare(wi, wo)
        # invalid pairs are evaluated at the harmless wi = wo = n, then zeroed
        one = np.ones((), ci.dtype)
        ci_, co_, dot_ = (np.where(valid, a, one) for a in (ci, co, dot))
        out = np.zeros((*valid.shape, 3), dtype=ci.dtype)
        for kernel, rgb in self.terms(ci_, co_, dot_):
            if any(rgb):
                out += np.asarray(kernel, dtype=ci.dtype)[..., None] * np.asarray(rgb, ci.dtype)
        out[~valid] = 0.0
        return out


@dataclass(frozen=True)
class Lambert(_Isotropic):
    """Lambertian: rho = albedo / pi."""

    albedo: RGB = (0.5, 0.5, 0.5)

    def __post_init__(self):
        object.__setattr__(self, "albedo", _rgb("lambert", "albedo", self.albedo))

    def terms(self, ci, co, dot) -> Terms:
        return [(1.0 / np.pi, self.albedo)]


@dataclass(frozen=True)
class BlinnPhong(_Isotropic):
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

    def terms(self, ci, co, dot) -> Terms:
        ch, _ = _half_cosines(ci, co, dot)
        n = self.exponent
        return [(1.0 / np.pi, self.diffuse), ((n + 8.0) / (8.0 * np.pi) * ch**n, self.specular)]


@dataclass(frozen=True)
class Ward(_Isotropic):
    """Isotropic Ward (1992) with its standard normalisation:
    rho = diffuse / pi + specular exp(-tan^2(theta_h) / alpha^2) / (4 pi alpha^2 sqrt(cos_i cos_o)).

    The normalisation is accurate only for small alpha near normal incidence; the
    1/sqrt(cos_i cos_o) factor makes the directional albedo unbounded as wo reaches the horizon
    (the known non-conservation at grazing angles, see tests).
    """

    diffuse: RGB = (0.5, 0.5, 0.5)
    specular: RGB = (0.04, 0.04, 0.04)
    alpha: float = 0.2

    def __post_init__(self):
        object.__setattr__(self, "diffuse", _rgb("ward", "diffuse", self.diffuse))
        object.__setattr__(self, "specular", _rgb("ward", "specular", self.specular))
        object.__setattr__(self, "alpha", _positive("ward", "alpha", self.alpha))

    def terms(self, ci, co, dot) -> Terms:
        ch, _ = _half_cosines(ci, co, dot)
        ch2 = np.square(np.maximum(ch, 1e-12))
        a2 = self.alpha**2
        lobe = np.exp((ch2 - 1.0) / (ch2 * a2)) / (4.0 * np.pi * a2 * np.sqrt(ci * co))
        return [(1.0 / np.pi, self.diffuse), (lobe, self.specular)]


FRESNEL = ("schlick", "none")


@dataclass(frozen=True)
class CookTorrance(_Isotropic):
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
        c = np.asarray(cos_h)
        a2 = self.roughness**2
        return a2 / (np.pi * (c * c * (a2 - 1.0) + 1.0) ** 2) * (c > 0)

    def smith_g1(self, cos_w: np.ndarray) -> np.ndarray:
        """Smith masking G1 for GGX of a direction at cos(theta_w) > 0."""
        c2 = np.minimum(np.maximum(np.square(cos_w), 1e-30), 1.0)
        return 2.0 / (1.0 + np.sqrt(1.0 + self.roughness**2 * (1.0 - c2) / c2))

    def terms(self, ci, co, dot) -> Terms:
        ch, cd = _half_cosines(ci, co, dot)
        lobe = self.distribution(ch) * self.smith_g1(ci) * self.smith_g1(co) / (4.0 * ci * co)
        if self.fresnel == "none":
            return [(1.0 / np.pi, self.diffuse), (lobe, self.specular)]
        # Schlick: F0 + (1 - F0) m^5 = F0 * 1 + (1 - F0) * m^5, two separable terms
        m5 = (1.0 - np.minimum(cd, 1.0)) ** 5  # cd = |wi + wo| / 2 >= 0
        rest = tuple(1.0 - f for f in self.specular)
        return [(1.0 / np.pi, self.diffuse), (lobe, self.specular), (lobe * m5, rest)]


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
        out[k] = weight @ brdf.eval(wi, v[None, :])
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
