"""A principled material and the projection of any BRDF onto it (pure numpy / scipy).

`Principled` is the subset of OpenPBR Surface (and Autodesk Standard Surface, whose names
OpenPBR keeps) that a measured opaque material needs, with the parameters' OpenPBR names:
``base_color``, ``base_metalness``, ``specular_weight``, ``specular_color``,
``specular_roughness``, ``specular_ior``, ``coat_weight``, ``coat_roughness`` (coat IOR fixed
at `COAT_IOR`). OpenPBR defines its layers by their physics and leaves the evaluation to the
renderer; the closed form evaluated here is the glTF 2.0 metallic-roughness BRDF (glTF 2.0
specification, Appendix B) with KHR_materials_ior, KHR_materials_specular and
KHR_materials_clearcoat, which takes the same parameters:

- alpha = specular_roughness^2 (glTF, OpenPBR, Standard Surface, Mitsuba's principled),
  h = (wi + wo) / |wi + wo|, c_d = wi.h = wo.h, m5 = (1 - c_d)^5;
- GGX lobe(alpha) = D G / (4 cos_i cos_o), D = alpha^2 / (pi ((n.h)^2 (alpha^2 - 1) + 1)^2),
  G = G1(wi) G1(wo) with G1(w) = 2 / (1 + sqrt(1 + alpha^2 tan^2 theta_w)) (separable Smith,
  as `reconstruct.brdf.CookTorrance` and Mitsuba 3; glTF's sample code uses the
  height-correlated form, which differs only near grazing);
- conductor: F_m = base_color + (1 - base_color) m5 (Schlick, F0 = base colour);
  metal = F_m lobe;
- dielectric (KHR_materials_ior / _specular): f0 = min(((ior - 1) / (ior + 1))^2
  specular_color, 1), F_d = f0 + (1 - f0) m5 (Schlick), s = specular_weight;
  dielectric = (1 - s max3(F_d)) base_color / pi + s F_d lobe;
- base = (1 - base_metalness) dielectric + base_metalness metal;
- coat (KHR_materials_clearcoat): F_c = f0_c + (1 - f0_c)(1 - cos_o)^5 with f0_c from
  `COAT_IOR` (the glTF form uses n.v, the view), c = coat_weight;
  rho = (1 - c F_c) base + c F_c lobe(coat_roughness^2).

Every term is a scalar kernel of (cos_i, cos_o, wi.wo) times an RGB constant (max3(F_d) is
the Schlick curve of max(f0), Schlick being monotonic in f0), so `Principled` renders through
`reconstruct.render`'s fast path like the other analytic models. Colours are linear sRGB
(Rec.709 primaries, D65), the space of glTF and UsdPreviewSurface.

`project_principled` fits the parameters to any BRDF (a `FittedBRDF`, a MERL table, an
analytic model) by weighted non-linear least squares (scipy ``least_squares``, trf) over a
fixed quadrature of the (wi, wo) hemisphere pairs, from several starts (`STARTS`), and reports
the relative RMSE of rho cos(theta_i) over that quadrature (`hemisphere_samples`).
`environment_errors` gives the error of sphere renders under given environments.
`MitsubaPrincipled` is Mitsuba 3's own principled BSDF (Burley's model), and
`project_mitsuba` fits it to a `Principled` by its sphere renders, for the Mitsuba export.

Spatially varying albedo is not fitted yet (a `FittedBRDF` has no spatial term): the
projection fits one material. Where it will go: ``base_color`` is the only parameter a
per-texel albedo replaces (as a texture), and every writer takes it from one place,
`rig.exporters.base_color_of`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields

import numpy as np
from scipy.optimize import least_squares

from reconstruct.brdf import BRDF, Terms, _half_cosines, _Isotropic, _positive, _rgb
from reconstruct.colourspace import canonical_space
from reconstruct.frames import half_diff_to_io
from reconstruct.render import render, render_sphere_normals
from rig.errors import ConfigError, InputError

#: coat index of refraction (glTF KHR_materials_clearcoat and Standard Surface's default)
COAT_IOR = 1.5
#: bounds of the fitted roughnesses (alpha = r^2 >= 1.6e-3; Mitsuba clamps alpha at 1e-3)
ROUGHNESS_MIN = 0.04
#: largest dielectric F0 the fit allows (ior 3): beyond it a material is a conductor
F0_MAX = 0.25
#: starts of the projection: (metalness, roughness, coat weight), tried in order
STARTS = ((0.0, 0.3, 0.0), (1.0, 0.3, 0.0), (0.0, 0.3, 0.3), (1.0, 0.3, 0.3))
#: a start whose relative RMSE is below this is exact: the remaining starts are skipped
EXACT = 1e-6
#: quadrature of `hemisphere_samples`: theta_h (square-root warped), theta_d, phi_d nodes
SAMPLES = (24, 12, 12)


def _ior(model: str, value) -> float:
    v = _positive(model, "specular_ior", value, hi=10.0)
    if v < 1.0:
        raise ConfigError(f"{model}: specular_ior={value!r} is not allowed; expected >= 1")
    return v


def _unit(model: str, name: str, value) -> float:
    v = float(value) if np.isscalar(value) else np.nan
    if not np.isfinite(v) or v < 0.0 or v > 1.0:
        raise ConfigError(f"{model}: {name}={value!r} is not allowed; expected a number in [0, 1]")
    return v


def schlick_f0(ior: float) -> float:
    """Normal-incidence reflectance ((ior - 1) / (ior + 1))^2 of a dielectric."""
    return ((ior - 1.0) / (ior + 1.0)) ** 2


def ior_from_f0(f0: float) -> float:
    """Inverse of `schlick_f0` (f0 in [0, 1))."""
    r = np.sqrt(max(float(f0), 0.0))
    return float((1.0 + r) / (1.0 - r))


def ggx_lobe(alpha: float, ch, ci, co) -> np.ndarray:
    """D G1(wi) G1(wo) / (4 cos_i cos_o) of GGX (module docstring) at n.h, cos_i, cos_o."""
    a2 = alpha * alpha
    d = a2 / (np.pi * (ch * ch * (a2 - 1.0) + 1.0) ** 2)

    def g1(c):
        c2 = np.minimum(np.maximum(c * c, 1e-30), 1.0)
        return 2.0 / (1.0 + np.sqrt(1.0 + a2 * (1.0 - c2) / c2))

    return d * g1(ci) * g1(co) / (4.0 * ci * co)


@dataclass(frozen=True)
class Principled(_Isotropic):
    """The principled material of the module docstring; colours linear sRGB, in [0, 1]."""

    base_color: tuple[float, float, float] = (0.8, 0.8, 0.8)
    base_metalness: float = 0.0
    specular_weight: float = 1.0
    specular_color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    specular_roughness: float = 0.3
    specular_ior: float = 1.5
    coat_weight: float = 0.0
    coat_roughness: float = 0.0

    def __post_init__(self):
        who = "principled"
        object.__setattr__(self, "base_color", _rgb(who, "base_color", self.base_color, hi=1.0))
        object.__setattr__(self, "specular_color", _rgb(who, "specular_color", self.specular_color))
        object.__setattr__(self, "specular_ior", _ior(who, self.specular_ior))
        for name in (
            "base_metalness",
            "specular_weight",
            "specular_roughness",
            "coat_weight",
            "coat_roughness",
        ):
            object.__setattr__(self, name, _unit(who, name, getattr(self, name)))

    @property
    def f0(self) -> np.ndarray:
        """Dielectric normal-incidence reflectance per channel, min(f0(ior) specular_color, 1)."""
        return np.minimum(schlick_f0(self.specular_ior) * np.asarray(self.specular_color), 1.0)

    def params(self) -> dict:
        """The parameters as a JSON-able dict (OpenPBR names)."""
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}

    def terms(self, ci, co, dot) -> Terms:
        return self.pair_terms(Pairs(ci, co, dot))

    def pair_terms(self, pairs: Pairs) -> Terms:
        """The kernels of the module docstring at ``pairs``."""
        spec_lobe = pairs.ggx(max(self.specular_roughness, 1e-3) ** 2)
        m, s = self.base_metalness, self.specular_weight
        f0 = self.f0
        f0max = float(f0.max())
        m5 = pairs.m5
        keep = 1.0
        out: Terms = []
        if self.coat_weight > 0:
            fc0 = schlick_f0(COAT_IOR)
            fc = self.coat_weight * (fc0 + (1.0 - fc0) * (1.0 - np.minimum(pairs.co, 1.0)) ** 5)
            keep = 1.0 - fc
            out.append((fc * pairs.ggx(max(self.coat_roughness, 1e-3) ** 2), (1.0, 1.0, 1.0)))
        diffuse = keep * (1.0 - m) / np.pi * (1.0 - s * (f0max + (1.0 - f0max) * m5))
        spec = keep * spec_lobe * (1.0 - m5)
        out += [
            (diffuse, self.base_color),
            (spec * (1.0 - m) * s, tuple(float(x) for x in f0)),
            (spec * m, self.base_color),
            (keep * spec_lobe * m5 * ((1.0 - m) * s + m), (1.0, 1.0, 1.0)),
        ]
        return out


class Pairs:
    """Geometry of (wi, wo) pairs from cos_i, cos_o, wi.wo (broadcastable): n.h, c_d = wi.h,
    m5 = (1 - c_d)^5, and GGX lobes by alpha, kept (``cache=True``) for repeated evaluation
    with the same alpha (a finite-difference step moves one parameter at a time)."""

    def __init__(self, ci, co, dot, *, cache: bool = False):
        self.ci, self.co = ci, co
        self.ch, self.cd = _half_cosines(ci, co, dot)
        self.m5 = (1.0 - np.minimum(self.cd, 1.0)) ** 5
        self._cache: dict | None = {} if cache else None

    def ggx(self, alpha: float) -> np.ndarray:
        if self._cache is None:
            return ggx_lobe(alpha, self.ch, self.ci, self.co)
        if alpha not in self._cache:
            if len(self._cache) > 8:
                self._cache.clear()
            self._cache[alpha] = ggx_lobe(alpha, self.ch, self.ci, self.co)
        return self._cache[alpha]


PARAMETER_NAMES = tuple(f.name for f in fields(Principled))


# ---------------------------------------------------------------------------------------------
# the projection


def fresnel_dielectric(cos_i, eta: float) -> np.ndarray:
    """Unpolarised Fresnel reflectance of a dielectric of relative IOR eta >= 1, from outside."""
    c = np.clip(cos_i, 0.0, 1.0)
    ct = np.sqrt(np.maximum(1.0 - (1.0 - c * c) / (eta * eta), 0.0))
    rs = (c - eta * ct) / np.maximum(c + eta * ct, 1e-300)
    rp = (eta * c - ct) / np.maximum(eta * c + ct, 1e-300)
    return 0.5 * (rs * rs + rp * rp)


@dataclass(frozen=True)
class MitsubaPrincipled(_Isotropic):
    """Mitsuba 3's ``principled`` BSDF (Burley 2012/2015 as its principled.cpp evaluates it;
    reflection only: no spec_trans, anisotropy, sheen, flatness or spec_tint), so that the
    Mitsuba export can be fitted to our `Principled` in Mitsuba's own model. With
    F_w(c) = (1 - c)^5, alpha = max(0.001, roughness^2), c_d = wi.h:

    - diffuse: (1 - metallic) base_color / pi [(1 - F_w(cos_o)/2)(1 - F_w(cos_i)/2)
      + R (F_w(cos_o) + F_w(cos_i) + F_w(cos_o) F_w(cos_i)(R - 1))], R = 2 roughness c_d^2;
    - specular: [(1 - metallic) F_dielectric(c_d, eta) + metallic Schlick(base_color, c_d)]
      times the GGX lobe (separable Smith);
    - clear coat: 0.25 clearcoat (0.04 + 0.96 F_w(c_d)) D_GTR1(n.h) G1(wi) G1(wo), GTR1 alpha
      = 0.1 + (0.001 - 0.1) clearcoat_gloss, G1 GGX of alpha 0.25 (no 1/(4 cos_i cos_o)).

    tests/test_exporters.py checks it against Mitsuba's own ``eval``."""

    base_color: tuple[float, float, float] = (0.5, 0.5, 0.5)
    metallic: float = 0.0
    roughness: float = 0.5
    eta: float = 1.5
    clearcoat: float = 0.0
    clearcoat_gloss: float = 0.0

    def terms(self, ci, co, dot) -> Terms:
        return self.pair_terms(Pairs(ci, co, dot))

    def pair_terms(self, pairs: Pairs) -> Terms:
        m, r = self.metallic, self.roughness
        lobe = pairs.ggx(max(0.001, r * r))
        fi, fo = (1.0 - pairs.ci) ** 5, (1.0 - pairs.co) ** 5
        rr = 2.0 * r * pairs.cd**2
        diffuse = (
            (1 - m)
            / np.pi
            * ((1 - 0.5 * fi) * (1 - 0.5 * fo) + rr * (fo + fi + fo * fi * (rr - 1)))
        )
        white = lobe * ((1 - m) * fresnel_dielectric(pairs.cd, self.eta) + m * pairs.m5)
        out: Terms = [(diffuse, self.base_color), (lobe * m * (1 - pairs.m5), self.base_color)]
        if self.clearcoat > 0:
            a2 = (0.1 + (0.001 - 0.1) * self.clearcoat_gloss) ** 2
            d = (a2 - 1) / (np.pi * np.log(a2) * (1 + (a2 - 1) * pairs.ch**2))

            def g1(c):
                c2 = np.minimum(np.maximum(c * c, 1e-30), 1.0)
                return 2.0 / (1.0 + np.sqrt(1.0 + 0.0625 * (1.0 - c2) / c2))

            coat = (
                0.25 * self.clearcoat * (0.04 + 0.96 * pairs.m5) * d * g1(pairs.ci) * g1(pairs.co)
            )
            white = white + coat
        out.append((white, (1.0, 1.0, 1.0)))
        return out

    def params(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}


# Mitsuba parameter vector: base rgb (3), metallic, roughness, f0 (eta), clearcoat, gloss
_MI_LO = np.r_[np.zeros(3), 0.0, np.sqrt(0.001), schlick_f0(1.001), 0.0, 0.0]
_MI_HI = np.r_[np.ones(3), 1.0, 1.0, F0_MAX, 1.0, 1.0]


def _mitsuba_material(p: np.ndarray) -> MitsubaPrincipled:
    q = np.clip(p, _MI_LO, _MI_HI)
    return MitsubaPrincipled(
        tuple(float(x) for x in q[0:3]),
        float(q[3]),
        float(q[4]),
        ior_from_f0(q[5]),
        float(q[6]),
        float(q[7]),
    )


def mitsuba_start(material: Principled) -> MitsubaPrincipled:
    """The direct mapping of a `Principled` onto Mitsuba's principled (rig.exporters.mitsuba):
    same base colour, metalness and roughness; eta from the effective dielectric F0
    specular_weight f0(ior); clearcoat = coat_weight with GTR1 alpha = coat_roughness^2."""
    f0 = material.specular_weight * schlick_f0(material.specular_ior)
    gloss = float(np.clip((0.1 - material.coat_roughness**2) / 0.099, 0.0, 1.0))
    return MitsubaPrincipled(
        material.base_color,
        material.base_metalness,
        max(material.specular_roughness, float(_MI_LO[4])),
        max(ior_from_f0(f0), 1.001),
        material.coat_weight,
        gloss,
    )


def project_mitsuba(
    material: Principled, environments: dict, *, size: int = 24, max_nfev: int = 100
) -> tuple[MitsubaPrincipled, float]:
    """Mitsuba principled parameters whose sphere renders (``size`` px, `reconstruct.render`)
    under each of ``environments`` ({name: Environment}) match ``material``'s, by least squares
    on the pixels (from `mitsuba_start` and from it without a coat), and the relative RMSE of
    those renders. Render space, not the hemisphere metric: the two models differ in shape
    (Burley's diffuse, GTR1 coat), and a pointwise fit of rho trades a tall peak against broad
    reflection that every render sees (measured: a coated metal whose hemisphere-fitted
    Mitsuba parameters rendered 6% off renders 1.3% off with the direct mapping)."""
    if not environments:
        raise InputError("Mitsuba projection: no environments to fit the renders under")
    normals = render_sphere_normals(size)
    normals = normals[np.linalg.norm(normals, axis=2) > 0.5]
    envs = list(environments.values())
    ref = np.concatenate([render(material, normals, env).ravel() for env in envs])
    norm = float(np.linalg.norm(ref))
    if norm <= 0:
        raise InputError("Mitsuba projection: the material renders black")

    def residual(p):
        m = _mitsuba_material(p)
        return (np.concatenate([render(m, normals, env).ravel() for env in envs]) - ref) / norm

    m0 = mitsuba_start(material)
    p0 = np.r_[
        m0.base_color,
        m0.metallic,
        m0.roughness,
        schlick_f0(m0.eta),
        m0.clearcoat,
        m0.clearcoat_gloss,
    ]
    p1 = p0.copy()
    p1[6] = 0.0
    x, err, _ = _nlls(residual, [p0, p1], _MI_LO, _MI_HI, max_nfev)
    return _mitsuba_material(x), err


@dataclass(frozen=True)
class HemisphereSamples:
    """Quadrature of the (wi, wo) pairs above the surface: local directions (N, 3) and weights
    (N,) with sum w f ~ integral of f(wi, wo) dwi dwo (isotropy integrates phi_h: 2 pi)."""

    wi: np.ndarray
    wo: np.ndarray
    weights: np.ndarray


def hemisphere_samples(
    n_theta_h: int = SAMPLES[0], n_theta_d: int = SAMPLES[1], n_phi_d: int = SAMPLES[2]
) -> HemisphereSamples:
    """Midpoint nodes in (sqrt(theta_h / (pi/2)), theta_d, phi_d in [0, 2 pi)) with the Jacobian
    dwi dwo = 4 cos(theta_d) sin(theta_h) sin(theta_d) dtheta_h dphi_h dtheta_d dphi_d; the
    square-root warp puts nodes where specular lobes are (as MERL's table does). Pairs with
    wi or wo at or below the horizon are dropped."""
    u = (np.arange(n_theta_h) + 0.5) / n_theta_h
    th = u * u * (np.pi / 2)
    dth = np.pi * u / n_theta_h  # d theta_h = pi u du
    td = (np.arange(n_theta_d) + 0.5) / n_theta_d * (np.pi / 2)
    pd = (np.arange(n_phi_d) + 0.5) / n_phi_d * (2 * np.pi)
    TH, TD, PD = np.meshgrid(th, td, pd, indexing="ij")
    W = (
        4.0
        * np.cos(TD)
        * np.sin(TH)
        * np.sin(TD)
        * dth[:, None, None]
        * (np.pi / 2 / n_theta_d)
        * (2 * np.pi / n_phi_d)
        * 2
        * np.pi
    )
    wi, wo = half_diff_to_io(TH.ravel(), TD.ravel(), PD.ravel())
    ok = (wi[:, 2] > 1e-6) & (wo[:, 2] > 1e-6)
    return HemisphereSamples(wi[ok], wo[ok], W.ravel()[ok])


def hemisphere_error(
    brdf: BRDF, reference: BRDF, samples: HemisphereSamples | None = None
) -> float:
    """Relative RMSE of rho cos(theta_i) of ``brdf`` against ``reference`` over the hemisphere
    pairs of `hemisphere_samples` (both in the same colour space)."""
    s = hemisphere_samples() if samples is None else samples
    w = (s.wi[:, 2] * np.sqrt(s.weights))[:, None]  # rho cos(theta_i) sqrt(quadrature weight)
    ref = np.asarray(reference.eval(s.wi, s.wo), float) * w
    got = np.asarray(brdf.eval(s.wi, s.wo), float) * w
    return float(np.linalg.norm(got - ref) / max(np.linalg.norm(ref), 1e-300))


@dataclass(frozen=True)
class PrincipledFit:
    """Result of `project_principled`: the material, its hemisphere error (relative RMSE of
    rho cos theta_i), the final cost of every start and the colour space of the colours."""

    material: Principled
    hemisphere_rel_rmse: float
    start_errors: tuple[float, ...] = ()
    colour_space: str = "linear-sRGB"
    settings: dict = field(default_factory=dict)


# parameter vector: base rgb (3), metalness, specular weight, dielectric f0 (ior), roughness,
# coat weight, coat roughness. specular_color stays white: a dielectric's reflection is not
# tinted (a tinted reflection is a conductor's, through base_color); fitting it too makes the
# model degenerate (a tinted dielectric lobe trades against metalness exactly).
_LO = np.r_[np.zeros(3), 0.0, 0.0, 0.0, ROUGHNESS_MIN, 0.0, ROUGHNESS_MIN]
_HI = np.r_[np.ones(3), 1.0, 1.0, F0_MAX, 1.0, 1.0, 1.0]


def _material(p: np.ndarray) -> Principled:
    q = np.clip(p, _LO, _HI)
    return Principled(
        base_color=tuple(float(x) for x in q[0:3]),
        base_metalness=float(q[3]),
        specular_weight=float(q[4]),
        specular_ior=ior_from_f0(q[5]),
        specular_roughness=float(q[6]),
        coat_weight=float(q[7]),
        coat_roughness=float(q[8]),
    )


def _weighted_nlls(brdf, samples, model, p0s, lo, hi, max_nfev):
    """min over p of || (rho_model(p) - rho_brdf) cos(theta_i) sqrt(w) || / || rho_brdf ... ||
    (the hemisphere error) from each start of ``p0s`` (scipy least_squares, trf, bounds),
    stopping at the first start under `EXACT`. ``model(p)`` builds a BRDF with
    ``pair_terms(Pairs)``. Returns (best parameters, best error, error per start tried)."""
    s = hemisphere_samples() if samples is None else samples
    target = np.asarray(brdf.eval(s.wi, s.wo), dtype=float)
    if target.shape != (s.wi.shape[0], 3) or not np.all(np.isfinite(target)):
        raise InputError("principled projection: the BRDF gave non-finite or non-RGB values")
    w = (s.wi[:, 2] * np.sqrt(s.weights))[:, None]
    ref = target * w
    norm = float(np.linalg.norm(ref))
    if norm <= 0:
        raise InputError("principled projection: the BRDF is zero over the hemisphere")
    pairs = Pairs(s.wi[:, 2], s.wo[:, 2], np.sum(s.wi * s.wo, axis=1), cache=True)

    def residual(p):
        rho = np.zeros_like(target)
        for kernel, rgb in model(p).pair_terms(pairs):
            rho += np.asarray(kernel)[..., None] * np.asarray(rgb)
        return ((rho * w - ref) / norm).ravel()

    return _nlls(residual, p0s, lo, hi, max_nfev)


def _nlls(residual, p0s, lo, hi, max_nfev):
    """scipy least_squares (trf, bounds) of a relative residual from each start, stopping at
    the first under `EXACT`: (best parameters, best relative error, error per start)."""
    best, costs = None, []
    for p0 in p0s:
        p0 = np.clip(p0, lo + 1e-6, hi - 1e-6)
        sol = least_squares(
            residual,
            p0,
            bounds=(lo, hi),
            x_scale="jac",
            max_nfev=max_nfev,
            tr_solver="lsmr",
            xtol=1e-10,
            ftol=1e-10,
            gtol=1e-10,
        )
        costs.append(float(np.sqrt(2 * sol.cost)))
        if best is None or sol.cost < best.cost:
            best = sol
        if costs[-1] < EXACT:
            break
    return best.x, float(np.sqrt(2 * best.cost)), tuple(costs)


def _albedo(brdf, samples) -> np.ndarray:
    """The hemispherical-hemispherical albedo per channel (a start for base colours)."""
    s = hemisphere_samples() if samples is None else samples
    rho = np.asarray(brdf.eval(s.wi, s.wo), dtype=float)
    return np.clip((rho * (s.wi[:, 2] * s.weights)[:, None]).sum(0) / np.pi, 0.02, 0.98)


def project_principled(
    brdf: BRDF,
    *,
    colour_space: str | None = None,
    samples: HemisphereSamples | None = None,
    starts=STARTS,
    max_nfev: int = 100,
) -> PrincipledFit:
    """Fit a `Principled` material to ``brdf`` by weighted non-linear least squares.

    The residual is rho_principled - rho_brdf at the pairs of `hemisphere_samples`, weighted
    by cos(theta_i) sqrt(quadrature weight) (the rho cos that a renderer integrates), all
    three channels at once, divided by the norm of the weighted source (so the cost is the
    relative RMSE). scipy ``least_squares`` (trf, bounds, 2-point Jacobian) runs from every
    start of ``starts`` ((metalness, roughness, coat weight); colours start at the source's
    hemispherical albedo) until one fits to `EXACT`; the lowest final cost is kept. Fitted:
    base_color, base_metalness, specular_weight, specular_ior, specular_roughness,
    coat_weight, coat_roughness; specular_color is white (see the parameter vector above).

    ``brdf``: a `FittedBRDF` (converted exactly to linear sRGB with ``in_space`` first), a
    `MerlBRDF` or an analytic model (both linear sRGB by the colour contract).
    ``colour_space``: the source's space when ``brdf`` has no ``colour_space`` of its own.
    """
    if hasattr(brdf, "in_space"):
        brdf = brdf.in_space("linear-sRGB")
    elif colour_space is not None and canonical_space(colour_space) != "linear-sRGB":
        raise InputError(
            f"principled projection: a BRDF in {colour_space!r} without in_space() cannot be "
            "converted; give it in linear-sRGB"
        )
    albedo = _albedo(brdf, samples)
    p0s = [np.r_[albedo, metal, 0.5, 0.04, rough, coat, 0.3] for metal, rough, coat in starts]
    x, err, costs = _weighted_nlls(brdf, samples, _material, p0s, _LO, _HI, max_nfev)
    n = int((hemisphere_samples() if samples is None else samples).wi.shape[0])
    return PrincipledFit(
        _material(x),
        err,
        costs,
        settings={"samples": n, "starts": [list(x) for x in starts], "max_nfev": max_nfev},
    )


def sphere_renders(brdf: BRDF, material: BRDF, environments: dict, size: int = 48) -> dict:
    """``{name: (source image, principled image)}``: sphere renders (``size`` px,
    `reconstruct.render`, (size, size, 3), linear sRGB) under each named `Environment`."""
    if hasattr(brdf, "in_space"):
        brdf = brdf.in_space("linear-sRGB")
    normals = render_sphere_normals(size)
    return {
        name: (render(brdf, normals, env), render(material, normals, env))
        for name, env in environments.items()
    }


def render_error(source_image: np.ndarray, image: np.ndarray) -> float:
    """Relative RMSE of ``image`` against ``source_image`` (images, 0 outside the object)."""
    ref = np.asarray(source_image, float)
    return float(np.linalg.norm(image - ref) / max(np.linalg.norm(ref), 1e-300))


def environment_errors(brdf: BRDF, material: BRDF, environments: dict, size: int = 48) -> dict:
    """Relative RMSE of a sphere render of ``material`` against ``brdf``'s, per named
    environment (`sphere_renders`); pixels off the sphere are 0 in both."""
    renders = sphere_renders(brdf, material, environments, size)
    return {name: render_error(ref, got) for name, (ref, got) in renders.items()}


__all__ = [
    "COAT_IOR",
    "PARAMETER_NAMES",
    "STARTS",
    "HemisphereSamples",
    "MitsubaPrincipled",
    "Pairs",
    "Principled",
    "PrincipledFit",
    "environment_errors",
    "fresnel_dielectric",
    "ggx_lobe",
    "hemisphere_error",
    "hemisphere_samples",
    "ior_from_f0",
    "mitsuba_start",
    "project_mitsuba",
    "project_principled",
    "render_error",
    "schlick_f0",
    "sphere_renders",
]
