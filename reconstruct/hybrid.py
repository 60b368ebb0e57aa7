"""A parametric base with a non-negative sparse residual: the single-image fit (pure numpy/scipy).

``principled_residual`` is a basis whose first three functions are one fitted `Principled`
material (`reconstruct.principled`), each column that material's rho in one colour channel, then
`RETRO_HATS` retro functions (`retro_hats`: hats in theta_d near 0, functions of wi.wo alone, a
back-scattering lobe around wi = wo that no principled material has: retro-reflective fabric;
one image observes them in the sky light arriving from near the view direction), and whose
other functions are a non-negative ``halfdiff_td`` basis (`RESIDUAL`: hats in
sqrt(theta_h / (pi/2)), the microfacet scale, the Lambertian 1/pi; hats in theta_d if asked).
The fit (`reconstruct.fit.fit_system`) solves the non-negative lasso (SpaRSA with the projected
soft threshold, x >= 0) in it, channel c using base column c only, with a small L1 weight on the
base and retro columns (`BASE_PENALTY`; at the residual's weight 1 the retro columns, whose
norms are small, stayed 0 at every lambda tried): every function is >= 0, so the BRDF is >= 0
everywhere by construction, and reciprocal (the base, retro and residual functions all are).

Why both: from one image under a sun and an orthographic view, every pixel sees the sun at one
theta_d. The base carries a physical extrapolation where the data are silent (a Fresnel rise with
an effective IOR, the GGX shape of the lobe); the sparse residual corrects what the 9-parameter
model cannot express (a conductor's tinted Fresnel, a measured lobe's tail), and where a residual
function is not observed its coefficient stays 0 (x >= 0 with an L1 weight: no data, no mass).

`fit_base` is the base: `Principled` parameters (base colour, metalness, dielectric F0,
roughness; specular weight 1, no coat: see `fit_base`; with ``parameters="all"`` also specular
weight, coat weight and coat roughness: the 9-parameter peer) by weighted non-linear least squares (scipy ``least_squares``, trf, bounds) of the rendered pixels against
the measured ones, on `BASE_PIXELS` pixels (`base_pixels`: the brightest quarter and a
weighted uniform sample of the rest, so a sharp highlight is never missed) under the lighting
with its dim texels merged
(`BASE_MERGE`), rendered by `BaseRenderer` (tabulated lobes: the NLLS costs seconds), from
`BASE_STARTS`. The 9-parameter fit alone is the "principled peer" of the benchmarks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace

import numpy as np
from scipy.optimize import least_squares

from reconstruct.bases import BASES, SINGLE_IMAGE_BASIS, HalfDiffThetaDBasis
from reconstruct.envmap import Environment, NearLights, PointLights
from reconstruct.frames import tangent_frame
from reconstruct.principled import COAT_IOR, Pairs, Principled, ggx_lobe, ior_from_f0, schlick_f0
from reconstruct.quadrature import merge_dim_texels
from reconstruct.system import lighting_terms
from rig.errors import ConfigError, InputError

NAME = SINGLE_IMAGE_BASIS
#: the residual basis (``halfdiff_td``, non-negative: theta_d and phi_d factors are hats or 1)
RESIDUAL = {"n_theta_h": 24, "n_theta_d": 1, "n_phi_d": 1, "theta_d": "hat", "phi_d": "hat",
            "cos_floor": 0.2}  # fmt: skip
#: L1 weight of the base columns relative to the residual's (cheap: the base is kept)
BASE_PENALTY = 0.01
#: the retro block: hats in theta_d at 0, RETRO_STEP_DEG, ... (RETRO_HATS of them), each / pi
RETRO_HATS = 4
RETRO_STEP_DEG = 10.0
#: pixels and lighting terms the base's non-linear least squares renders
BASE_PIXELS = 400
BASE_BRIGHTEST = 0.25  # fraction of them that are the image's brightest (see `base_pixels`)
BASE_MERGE = 3e-4  # `reconstruct.quadrature.merge_dim_texels` threshold of an environment
ROUGHNESS_GRID = np.geomspace(0.03, 1.0, 64)
#: starts (metalness, roughness, coat weight) of the base fit
BASE_STARTS = ((0.0, 0.3, 0.0), (1.0, 0.3, 0.0), (0.0, 0.1, 0.0), (0.0, 0.3, 0.5))
BASE_ITERATIONS = 60
#: parameter vector of the base fit: base rgb, metalness, specular weight, F0, roughness, coat
#: weight, coat roughness (the 9 parameters)
_LO = np.r_[np.zeros(3), 0.0, 0.0, 0.0, 0.03, 0.0, 0.03]
#: the free entries of that vector: the hybrid's base, or all 9 (the peer)
PARAMETER_SETS = {"base": np.array([0, 1, 2, 3, 5, 6]), "all": np.arange(9)}
_HI = np.r_[np.ones(3), 1.0, 1.0, 0.25, 1.0, 1.0, 1.0]


def material_of(p: np.ndarray) -> Principled:
    """The `Principled` of a base parameter vector (clipped to the bounds)."""
    q = np.clip(np.asarray(p, dtype=float), _LO, _HI)
    return Principled(
        base_color=tuple(float(x) for x in q[0:3]),
        base_metalness=float(q[3]),
        specular_weight=float(q[4]),
        specular_ior=ior_from_f0(q[5]),
        specular_roughness=float(q[6]),
        coat_weight=float(q[7]),
        coat_roughness=float(q[8]),
    )


def _principled(params: dict | None) -> Principled:
    if params is None:
        return Principled()
    try:
        kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in params.items()}
        return Principled(**kw)
    except TypeError as exc:
        raise ConfigError(f"basis {NAME!r}: base parameters {params} are not a principled "
                          f"material ({exc})") from exc  # fmt: skip


@dataclass(frozen=True, eq=False)
class PrincipledResidualBasis:
    """The basis of the module docstring. ``base``: `Principled` parameters (OpenPBR names;
    None: not fitted yet, `fit_brdf` fits it and an unfitted basis evaluates the default
    material); ``residual``: ``halfdiff_td`` parameters (must be non-negative);
    ``base_penalty``: the base columns' L1 weight; ``retro``: hats of the retro block (0: none).
    J = 3 + retro + the residual's J, in that order."""

    base: dict | None = None
    residual: dict = field(default_factory=lambda: dict(RESIDUAL))
    base_penalty: float = BASE_PENALTY
    retro: int = RETRO_HATS
    name: str = field(default=NAME, init=False)

    def __post_init__(self):
        object.__setattr__(self, "_material", _principled(self.base))
        res = HalfDiffThetaDBasis(**{**RESIDUAL, **(self.residual or {})})
        if not res.nonnegative:
            raise ConfigError(
                f"basis {NAME!r}: residual {self.residual} has signed functions; use theta_d="
                "'hat' and phi_d='hat' (or n_phi_d=1)"
            )
        object.__setattr__(self, "_residual", res)
        try:
            bp = float(self.base_penalty)
        except (TypeError, ValueError):
            bp = float("nan")
        if not (math.isfinite(bp) and bp > 0):
            raise ConfigError(f"basis {NAME!r}: base_penalty={self.base_penalty!r} must be > 0")
        object.__setattr__(self, "base_penalty", bp)
        if (
            isinstance(self.retro, bool)
            or int(self.retro) != self.retro
            or not 0 <= self.retro <= 9
        ):
            raise ConfigError(f"basis {NAME!r}: retro={self.retro!r} must be an integer in 0..9")
        object.__setattr__(self, "retro", int(self.retro))

    @property
    def material(self) -> Principled:
        return self._material

    @property
    def residual_basis(self) -> HalfDiffThetaDBasis:
        return self._residual

    @property
    def fitted(self) -> bool:
        return self.base is not None

    @property
    def n_functions(self) -> int:
        return 3 + self.retro + self._residual.n_functions

    @property
    def params(self) -> dict:
        return {"base": None if self.base is None else self._material.params(),
                "residual": self._residual.params, "base_penalty": self.base_penalty,
                "retro": self.retro}  # fmt: skip

    nonnegative = True

    def fit_to(self, b, normals, lighting, views=None, *, rng=None):
        """(this basis with its base fitted to the pixels by `fit_base`, the base fit's record):
        what `reconstruct.fit.fit_brdf` calls on an unfitted basis."""
        base = fit_base(b, normals, lighting, views, rng=rng)
        fitted = self.with_base(base.material)
        return fitted, dict(base.summary(), description=describe_base(fitted))

    def with_base(self, material: Principled) -> PrincipledResidualBasis:
        return PrincipledResidualBasis(
            material.params(), self._residual.params, self.base_penalty, self.retro
        )

    def penalty(self) -> np.ndarray:
        return np.concatenate(
            [np.full(3 + self.retro, self.base_penalty), self._residual.penalty()]
        )

    def channel_columns(self, c: int) -> np.ndarray:
        """(J,) bool: the columns channel c may use (its own base column, every retro and
        residual one)."""
        keep = np.ones(self.n_functions, dtype=bool)
        keep[:3] = False
        keep[c] = True
        return keep

    def pair_work(self) -> int:
        """Basis values a (pixel, lighting term) pair costs in the assembly (pixel budget)."""
        r = self._residual
        return 2 * r.n_theta_d * r.n_phi_d + 1 + 4 + 60 + 4 * self.retro

    def eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        wi, wo = np.broadcast_arrays(np.asarray(wi, float), np.asarray(wo, float))
        wi, wo = wi.reshape(-1, 3), wo.reshape(-1, 3)
        base = _BaseColumns(self._material, self.retro)
        return np.concatenate([base.eval(wi, wo), self._residual.eval(wi, wo)], axis=1)

    def parts(self) -> tuple:
        """The column blocks `reconstruct.system.assemble` assembles one by one: the base and
        retro columns (by direct quadrature) and the residual (its compiled loop)."""
        return (_BaseColumns(self._material, self.retro), self._residual)


def retro_hats(cos_wi_wo: np.ndarray, n: int) -> np.ndarray:
    """(N, n) the retro functions at wi.wo: hats in theta_d = acos(wi.wo) / 2 centred at
    0, `RETRO_STEP_DEG`, ..., of half-width `RETRO_STEP_DEG`, divided by pi (a Lambertian
    scale: a coefficient is the albedo the lobe adds at its theta_d). Functions of wi.wo
    alone: reciprocal, >= 0, and 0 beyond theta_d = n RETRO_STEP_DEG."""
    td = np.degrees(0.5 * np.arccos(np.clip(cos_wi_wo, -1.0, 1.0)))[..., None]
    centres = RETRO_STEP_DEG * np.arange(n)
    return np.maximum(0.0, 1.0 - np.abs(td - centres) / RETRO_STEP_DEG) / np.pi


@dataclass(frozen=True, eq=False)
class _BaseColumns:
    """The three base columns (rho of the material per channel) and the ``retro`` columns
    (`retro_hats`), for the assembly."""

    material: Principled
    retro: int = 0

    @property
    def n_functions(self) -> int:
        return 3 + self.retro

    def eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        wi, wo = np.broadcast_arrays(np.asarray(wi, float), np.asarray(wo, float))
        wi, wo = wi.reshape(-1, 3), wo.reshape(-1, 3)
        base = np.asarray(self.material.eval(wi, wo), dtype=float).reshape(-1, 3)
        above = ((wi[:, 2] > 0) & (wo[:, 2] > 0))[:, None]
        retro = retro_hats(np.sum(wi * wo, axis=1), self.retro) * above
        return np.concatenate([base, retro], axis=1)

    def rows(self, n, v, dirs, weights, chunk: int = 256) -> np.ndarray:
        """(C, P, 3) system-matrix columns at unit normals, views (P, 3) under lighting terms:
        column j is the material's channel-j rho (a grey copy of it rendered by
        `BaseRenderer`, exact at its own roughnesses) under each lighting channel c; the
        retro columns by direct quadrature (functions of wi.wo = d.v: no local frame)."""
        m = self.material
        nodes = [m.specular_roughness, m.coat_roughness]
        grey = [replace(m, base_color=(b, b, b)) for b in m.base_color]
        C = np.shape(weights)[-1]
        out = np.zeros((C, n.shape[0], self.n_functions))
        for s in range(0, n.shape[0], chunk):
            sl = slice(s, min(n.shape[0], s + chunk))
            d, w = (dirs[sl], weights[sl]) if np.ndim(dirs) == 3 else (dirs, weights)
            rend = renderer_for_terms(n[sl], v[sl], d, w, nodes)
            for j, g in enumerate(grey):
                out[:, sl, j] = rend.render(g)[:, :C].T
            if self.retro:
                dd = d if np.ndim(d) == 3 else np.broadcast_to(d, (sl.stop - sl.start, *d.shape))
                ww = w if np.ndim(w) == 3 else np.broadcast_to(w, (sl.stop - sl.start, *w.shape))
                ci = np.einsum("pdi,pi->pd", dd, n[sl])
                lit = (ci > 0) & (np.sum(n[sl] * v[sl], axis=1) > 0)[:, None]
                hats = retro_hats(np.einsum("pdi,pi->pd", dd, v[sl]), self.retro)  # (p, D, K)
                out[:, sl, 3:] = np.einsum("pdc,pd,pdk->cpk", ww, np.where(lit, ci, 0.0), hats)
        return out


# ---------------------------------------------------------------------------------------------
# the base: non-linear least squares on the rendered pixels


def _terms(lighting, points=None):
    """Lighting terms (dirs (D, 3) | (P, D, 3), weights (D, C) | (P, D, C)); an environment
    with its dim texels merged (`reconstruct.quadrature.merge_dim_texels` at `BASE_MERGE`)."""
    if isinstance(lighting, Environment):
        lighting = merge_dim_texels(lighting, BASE_MERGE)
    if isinstance(lighting, (Environment, PointLights, NearLights)):
        return lighting_terms(lighting, points)
    raise InputError(f"principled base: lighting of type {type(lighting).__name__} is unknown")


class BaseRenderer:
    """Renders of `Principled` materials at fixed pixels, fast: the model is linear in its
    colours, weights and Fresnel F0, and its non-linear parameters (the roughnesses) enter only
    through GGX lobes, so the pixels' integrals of lobe (1 - m5) and lobe m5 against the
    lighting are tabulated once on a grid of roughness (`ROUGHNESS_GRID`, interpolated linearly
    in log roughness) and every render is a few products (the formula of
    `reconstruct.principled`'s module docstring; tests check it against `Principled.eval`).
    ``ci``, ``co``, ``dot`` (p, D) of every (pixel, term) pair, ``lam`` (p, D, 3) its radiance x
    solid angle x cos_i (0 below a horizon)."""

    def __init__(self, ci, co, dot, lam, roughness=None, cos_view=None):
        pairs = Pairs(ci, co, dot)
        m5 = pairs.m5
        if roughness is None:
            self.nodes = ROUGHNESS_GRID
        else:  # given nodes (exact there); one node gets a neighbour to interpolate between
            r = np.unique(np.maximum(np.asarray(roughness, float), 1e-3))
            self.nodes = r if r.size > 1 else np.r_[r, r * 1.001]
        self.grid = np.log(self.nodes)
        k1, k2 = [], []
        for r in self.nodes:
            lobe = ggx_lobe(r * r, pairs.ch, ci, co)
            k1.append(np.einsum("pd,pdc->pc", lobe * (1.0 - m5), lam))
            k2.append(np.einsum("pd,pdc->pc", lobe * m5, lam))
        self.k1, self.k2 = np.stack(k1), np.stack(k2)  # (R, p, 3)
        self.d0 = lam.sum(axis=1) / np.pi
        self.d5 = np.einsum("pd,pdc->pc", m5, lam) / np.pi
        fc0 = schlick_f0(COAT_IOR)
        cv = co[:, 0] if cos_view is None else np.asarray(cos_view)  # cos_o of each pixel
        self.fc = fc0 + (1.0 - fc0) * (1.0 - np.clip(cv, 0.0, 1.0)) ** 5

    def _lobes(self, r: float) -> tuple[np.ndarray, np.ndarray]:
        x = np.log(np.clip(r, self.nodes[0], self.nodes[-1]))
        i = int(np.clip(np.searchsorted(self.grid, x) - 1, 0, len(self.grid) - 2))
        t = (x - self.grid[i]) / (self.grid[i + 1] - self.grid[i])
        return (
            (1 - t) * self.k1[i] + t * self.k1[i + 1],
            (1 - t) * self.k2[i] + t * self.k2[i + 1],
        )

    def render(self, m: Principled) -> np.ndarray:
        """(p, 3) radiance of the material at the pixels."""
        base = np.asarray(m.base_color)
        f0 = m.f0
        f0max = float(f0.max())
        mt, s = m.base_metalness, m.specular_weight
        k1, k2 = self._lobes(max(m.specular_roughness, 1e-3))
        keep = (1.0 - m.coat_weight * self.fc)[:, None] if m.coat_weight > 0 else 1.0
        out = keep * (
            (1 - mt) * base * ((1 - s * f0max) * self.d0 - s * (1 - f0max) * self.d5)
            + k1 * ((1 - mt) * s * f0 + mt * base)
            + k2 * ((1 - mt) * s + mt)
        )
        if m.coat_weight > 0:
            c1, c2 = self._lobes(max(m.coat_roughness, 1e-3))
            out = out + m.coat_weight * self.fc[:, None] * (c1 + c2)
        return out


def base_renderer(normals, lighting, views=None, points=None) -> BaseRenderer:
    """A `BaseRenderer` of unit world normals (p, 3) (views (p, 3) or None) under lighting."""
    n = np.asarray(normals, dtype=float)
    v = np.broadcast_to([0.0, 0.0, 1.0], n.shape) if views is None else np.asarray(views, float)
    dirs, weights = _terms(lighting, points)
    return renderer_for_terms(n, v, dirs, weights)


def renderer_for_terms(n, v, dirs, weights, roughness=None) -> BaseRenderer:
    """A `BaseRenderer` of unit normals and views (p, 3) under lighting terms (dirs (D, 3),
    weights (D, C), or per pixel (p, D, 3), (p, D, C)); ``roughness``: its tabulated nodes."""
    if weights.shape[-1] == 1:
        weights = np.repeat(weights, 3, axis=-1)
    frames = tangent_frame(n)  # (p, 3, 3)
    wo = np.einsum("pij,pj->pi", frames, v)
    if dirs.ndim == 2:
        wi = np.einsum("pij,dj->pdi", frames, dirs)
        wts = np.broadcast_to(weights, (n.shape[0], *weights.shape))
    else:
        wi = np.einsum("pij,pdj->pdi", frames, dirs)
        wts = weights
    ci = wi[..., 2]
    co = np.broadcast_to(wo[:, None, 2], ci.shape)
    lit = (ci > 0) & (co > 0)
    dot = np.where(lit, np.einsum("pdi,pi->pd", wi, wo), 1.0)
    lam = np.where(lit[..., None], wts * np.maximum(ci, 0.0)[..., None], 0.0)
    out = BaseRenderer(
        np.where(lit, ci, 1.0), np.where(lit, co, 1.0), dot, lam, roughness, wo[:, 2]
    )
    out.n_terms = int(np.shape(dirs)[-2])
    return out


@dataclass(frozen=True)
class BaseFit:
    """The base fit: the material, the relative RMSE of its rendered pixels, the error of every
    start tried, pixels and lighting terms used."""

    material: Principled
    residual_rel: float
    start_errors: tuple[float, ...]
    pixels: int
    terms: int

    def summary(self) -> dict:
        return {"material": self.material.params(), "residual_rel": self.residual_rel,
                "start_errors": list(self.start_errors), "pixels": self.pixels,
                "terms": self.terms}  # fmt: skip


def fit_base(
    b: np.ndarray,
    normals: np.ndarray,
    lighting,
    views: np.ndarray | None = None,
    *,
    points: np.ndarray | None = None,
    pixels: int = BASE_PIXELS,
    rng=None,
    starts=BASE_STARTS,
    max_nfev: int = BASE_ITERATIONS,
    parameters: str = "base",
) -> BaseFit:
    """The `Principled` whose render of the pixels (P, 3) of world ``normals`` (P, 3)
    (``views`` (P, 3) or None: orthographic) under ``lighting`` best matches ``b`` (P, 3), by
    non-linear least squares on at most ``pixels`` of them (module docstring).

    ``parameters``: "base" fits base colour, metalness, F0 and roughness with specular weight 1
    and no coat: the physical dielectric, whose Fresnel rise beyond the observed theta_d follows
    from its F0 (from one theta_d, specular weight, F0 and a coat trade against each other, and
    a weight < 1 or a coat flattens the rise; the coat's view-only Fresnel is also not
    reciprocal); "all" fits all 9 (the principled peer of the benchmarks)."""
    if parameters not in PARAMETER_SETS:
        raise ConfigError(f"principled base: parameters={parameters!r}; valid: base, all")
    free = PARAMETER_SETS[parameters]
    b = np.asarray(b, dtype=float)
    n = np.asarray(normals, dtype=float)
    idx, weight = base_pixels(b, pixels, rng)
    n = n[idx] / np.linalg.norm(n[idx], axis=1, keepdims=True)
    v = None if views is None else np.asarray(views)[idx]
    renderer = base_renderer(n, lighting, v, None if points is None else np.asarray(points)[idx])
    target = b[idx]
    scale = float(np.linalg.norm(weight * target))
    if scale <= 0:
        raise InputError("principled base: the pixels are black")

    full = np.r_[np.zeros(3), 0.0, 1.0, 0.04, 0.3, 0.0, 0.3]  # the fixed values

    def vector(q):
        p = full.copy()
        p[free] = q
        return p

    def residual(q):
        return (weight * (renderer.render(material_of(vector(q))) - target) / scale).ravel()

    albedo = _albedo_start(target, renderer.d0)
    best, errs = None, []
    tried = set()
    for metal, rough, coat in starts:
        p0 = np.r_[albedo, metal, 0.5 if parameters == "all" else 1.0, 0.04, rough, coat, 0.3]
        key = tuple(p0[free])
        if key in tried:  # a start that differs only in fixed parameters
            continue
        tried.add(key)
        lo, hi = _LO[free], _HI[free]
        q0 = np.clip(p0[free], lo + 1e-6, hi - 1e-6)
        sol = least_squares(residual, q0, bounds=(lo, hi), x_scale="jac", max_nfev=max_nfev,
                            tr_solver="lsmr")  # fmt: skip
        errs.append(float(np.linalg.norm(sol.fun)))
        if best is None or sol.cost < best.cost:
            best = sol
    return BaseFit(material_of(vector(best.x)), float(np.linalg.norm(best.fun)), tuple(errs),
                   int(n.shape[0]), renderer.n_terms)  # fmt: skip


def base_pixels(b: np.ndarray, pixels: int, rng=None) -> tuple[np.ndarray, np.ndarray]:
    """(indices, (p, 1) weights) of the pixels the base fit renders: all of them when there
    are at most ``pixels``; else the `BASE_BRIGHTEST` fraction of ``pixels`` brightest ones
    (weight 1) and a uniform sample of the others weighted by sqrt(others / sampled), so the
    weighted squared error estimates the whole image's without missing a sharp highlight
    (a uniform sample of 400 of 3200 pixels of a sharp gold sphere held ~2 highlight pixels:
    the fit read 0.5% on its sample and 5.3% on the image)."""
    P = b.shape[0]
    if P <= pixels:
        return np.arange(P), np.ones((P, 1))
    gen = np.random.default_rng(rng)
    top = max(1, round(BASE_BRIGHTEST * pixels))
    order = np.argsort(-np.sum(b, axis=1), kind="stable")
    rest = gen.choice(order[top:], size=pixels - top, replace=False)
    idx = np.r_[order[:top], rest]
    weight = np.r_[np.ones(top), np.full(rest.size, np.sqrt((P - top) / rest.size))]
    keep = np.argsort(idx)
    return idx[keep], weight[keep, None]


def _albedo_start(target, irr) -> np.ndarray:
    """Albedo of a Lambertian matching the pixels: b = a / pi * irradiance (irr: E / pi)."""
    a = (target * irr).sum(0) / np.maximum((irr * irr).sum(0), 1e-300)
    return np.clip(a, 0.02, 0.98)


def describe_base(basis) -> str:
    """One line on a fitted base (for summaries)."""
    if not isinstance(basis, PrincipledResidualBasis) or not basis.fitted:
        return ""
    m = basis.material
    f0 = m.specular_weight * schlick_f0(m.specular_ior)
    return (f"base: principled, metalness {m.base_metalness:.2f}, roughness "
            f"{m.specular_roughness:.2f}, effective IOR {ior_from_f0(f0):.2f}, coat "
            f"{m.coat_weight:.2f}")  # fmt: skip


def make_principled_residual(
    base=None, residual=None, base_penalty=BASE_PENALTY, retro=None, **residual_params
) -> PrincipledResidualBasis:
    """The registry's constructor: residual parameters may also be given flat
    (``make_basis("principled_residual", n_theta_h=16)``, ``--basis-param n_theta_h=16``).
    ``retro`` None: `RETRO_HATS` for a new basis (no ``residual`` dict), 0 for stored
    parameters without the key (files written before the retro block)."""
    if retro is None:
        retro = RETRO_HATS if residual is None else 0
    valid = [f.name for f in fields(HalfDiffThetaDBasis) if f.init]
    unknown = sorted(k for k in {**(residual or {}), **residual_params} if k not in valid)
    if unknown:
        raise ConfigError(
            f"basis {NAME!r}: unknown parameter(s) {', '.join(unknown)}; valid: base, residual, "
            f"base_penalty and the halfdiff_td residual's {', '.join(valid)}"
        )
    return PrincipledResidualBasis(
        base, {**(residual or {}), **residual_params}, base_penalty, retro
    )


BASES[NAME] = make_principled_residual


__all__ = [
    "BASE_PENALTY",
    "NAME",
    "RESIDUAL",
    "BaseFit",
    "PrincipledResidualBasis",
    "describe_base",
    "fit_base",
    "material_of",
]
