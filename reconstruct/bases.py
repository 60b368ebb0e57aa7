"""Linear bases for isotropic BRDFs, in a registry chosen by name (pure numpy, radians).

A basis has ``n_functions`` (J), ``params`` (a JSON-able dict: ``make_basis(name, **params)``
rebuilds it), ``eval(wi, wo) -> (N, J)`` in 1/sr on LOCAL unit directions (z = normal; every
function is zero when either direction is at or below the horizon) and ``penalty() -> (J,)``,
the relative L1 weight of each coefficient (the prior the fit uses). The fast assembly of the
system matrix (`reconstruct.system`) uses the structure each basis exposes.

``paper``
    The seed's basis (Zupancic & Soler): for each theta_i the outgoing lobe in real spherical
    harmonics of (theta_o, phi_d) with only the cos(m phi_d) terms (isotropy), each SH
    coefficient expanded in cosines of theta_i:
    ``B_klm = cos(k theta_i) N_lm P_l^m(cos theta_o) cos(m phi_d)`` (times sqrt(2) for m > 0,
    the real-SH normalisation), k = 0..K-1, l = 0..L-1, 0 <= m <= l, so J = K L (L + 1) / 2.
    N_lm P_l^m comes from the normalised three-term recurrence (no Condon-Shortley phase);
    cos(k x) from the Chebyshev recurrence on cos x. It is not reciprocal.

``halfdiff``
    Rusinkiewicz half/difference angles, reciprocal by construction: a Lambertian term 1/pi
    (its coefficient is the albedo) plus tensor products
    ``hat_a(u_h) cos(2 b theta_d) cos(2 m phi_d)``, with u_h = sqrt(theta_h / (pi/2)) (the MERL
    warp: fine bins near the specular peak) and hat_a piecewise-linear hats on a uniform grid
    of u_h in [0, 1] (a = 0..n_theta_h-1). Swapping wi and wo keeps (theta_h, theta_d) and adds
    pi to phi_d, so only even harmonics of phi_d appear. Each point touches only two hats,
    which the fast assembly exploits (a sparse-times-dense product). s is 1 (``lobe_scale=
    "none"``) or the microfacet denominator 1 / (4 cos theta_i cos theta_o) with each cosine
    floored at ``cos_floor`` (``"microfacet"``): symmetric, so still reciprocal. ``penalty`` grows with the
    theta_d and phi_d orders (``theta_d_penalty``, ``phi_d_penalty``): one sun and an
    orthographic view see each pixel at nearly one theta_d, so that dependence is mostly
    unobserved and must be paid for.

``halfdiff_td``
    ``halfdiff`` with a finer theta_d dependence: every harmonic cos(b theta_d) (``theta_d=
    "cos"``, which holds a Schlick Fresnel rise exactly) or hats in theta_d (``"hat"``), for
    captures that observe theta_d widely (a light stage with LEDs behind the object); the
    multi-frame default when the frames reach grazing theta_d (`reconstruct.multiframe`).

The default (`DEFAULT_BASIS` = ``halfdiff`` with ``lobe_scale="microfacet"``, cos_floor 0.2) is
chosen by measured prediction accuracy under novel lighting (bench/bench_reconstruct_accuracy.py,
docs/benchmarks.md). One sun and an orthographic view show each pixel's highlight at one
theta_d, so how a lobe changes with theta_d must come from the prior: dividing the lobes by the
microfacet denominator 4 cos theta_i cos theta_o extrapolates it the way real glossy BRDFs do.
On noise-free renders of a GGX metal (roughness 0.1) fitted under "sunny", the error under
"studio" (whose rim light sits at theta_d ~ 75 deg) fell from 21% (lobe_scale "none") to 2.9%;
at roughness 0.3 from 15% to 3.2%. cos_floor 0.2 was as good as 0.05 at roughness 0.1 and
better at 0.3, and keeps noisy rim pixels from being amplified.
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from rig.errors import ConfigError

# ----------------------------------------------------------------------------------------------
# 1-D building blocks


def chebyshev_cos(x: np.ndarray, n: int) -> np.ndarray:
    """cos(k t) for k = 0..n-1 from x = cos(t) by the Chebyshev recurrence: shape (n, *x.shape)."""
    x = np.asarray(x, dtype=float)
    out = np.empty((n, *x.shape))
    if n > 0:
        out[0] = 1.0
    if n > 1:
        out[1] = x
    for k in range(2, n):
        out[k] = 2.0 * x * out[k - 1] - out[k - 2]
    return out


def sh_index(n_bands: int) -> tuple[np.ndarray, np.ndarray]:
    """(l, m) of the zonal-and-cosine real SH terms l = 0..n_bands-1, 0 <= m <= l, l-major."""
    ls = np.array([l for l in range(n_bands) for m in range(l + 1)], dtype=int)
    ms = np.array([m for l in range(n_bands) for m in range(l + 1)], dtype=int)
    return ls, ms


def sh_legendre(x: np.ndarray, n_bands: int) -> np.ndarray:
    """Real-SH normalised associated Legendre functions c_m N_lm P_l^m(x), c_m = sqrt(2) for
    m > 0 (1 for m = 0), no Condon-Shortley phase, in the order of `sh_index`: (n_lm, *x.shape).

    So that ``sh_legendre(cos theta)[lm] * cos(m phi)`` is the real spherical harmonic, which
    integrates to 1 squared over the sphere. Normalised three-term recurrence (stable to high l).
    """
    x = np.asarray(x, dtype=float)
    s = np.sqrt(np.clip(1.0 - x * x, 0.0, None))
    table: dict[tuple[int, int], np.ndarray] = {}
    pmm = np.full(x.shape, math.sqrt(1.0 / (4.0 * math.pi)))
    for m in range(n_bands):
        if m > 0:
            pmm = math.sqrt((2.0 * m + 1.0) / (2.0 * m)) * s * pmm
        table[m, m] = pmm
        if m + 1 < n_bands:
            table[m + 1, m] = math.sqrt(2.0 * m + 3.0) * x * pmm
        for l in range(m + 2, n_bands):
            a = math.sqrt((4.0 * l * l - 1.0) / (l * l - m * m))
            b = math.sqrt(((l - 1.0) ** 2 - m * m) / (4.0 * (l - 1.0) ** 2 - 1.0))
            table[l, m] = a * (x * table[l - 1, m] - b * table[l - 2, m])
    ls, ms = sh_index(n_bands)
    out = np.empty((len(ls), *x.shape))
    for i, (l, m) in enumerate(zip(ls, ms, strict=True)):
        out[i] = table[l, m] * (math.sqrt(2.0) if m > 0 else 1.0)
    return out


def hat_weights(u: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Piecewise-linear hats on the uniform grid u_a = a / (n - 1), a = 0..n-1, over [0, 1].

    Returns (index (...,) int of the left hat, fraction t (...,)): the point has weight 1 - t on
    hat ``index`` and t on hat ``index + 1`` (index + 1 <= n - 1 always; t = 0 at u = 1).
    """
    g = np.clip(np.asarray(u, dtype=float), 0.0, 1.0) * (n - 1)
    i = np.minimum(np.floor(g).astype(np.int64), n - 2)
    return i, g - i


def hat_values(u: np.ndarray, n: int) -> np.ndarray:
    """Dense hat values (n, *u.shape) (for evaluation and the direct reference)."""
    g = np.clip(np.asarray(u, dtype=float), 0.0, 1.0) * (n - 1)
    return np.clip(1.0 - np.abs(g[None] - np.arange(n).reshape(-1, *([1] * g.ndim))), 0.0, None)


def cos_phi_d(wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
    """cos(phi_o - phi_i) of local directions (1 where either is at the pole)."""
    dot = wi[..., 0] * wo[..., 0] + wi[..., 1] * wo[..., 1]
    norm = np.sqrt((wi[..., 0] ** 2 + wi[..., 1] ** 2) * (wo[..., 0] ** 2 + wo[..., 1] ** 2))
    return np.clip(np.divide(dot, norm, out=np.ones_like(dot), where=norm > 1e-300), -1.0, 1.0)


def half_diff_cosines(wi: np.ndarray, wo: np.ndarray) -> tuple[np.ndarray, ...]:
    """(u_h, cos theta_d, cos 2 phi_d) of local directions without trigonometric round trips.

    h = normalize(wi + wo); cos theta_d = wi . h; u_h = sqrt(theta_h / (pi/2));
    cos 2 phi_d = 2 cos^2 phi_d - 1, with cos phi_d from wi's component normal to h projected
    against the direction of steepest descent of h (the Rusinkiewicz frame's x axis).
    """
    s = wi + wo
    ns = np.linalg.norm(s, axis=-1)
    h = s / np.where(ns > 0, ns, 1.0)[..., None]
    cd = np.clip(np.sum(wi * h, axis=-1), -1.0, 1.0)
    th = np.arccos(np.clip(h[..., 2], -1.0, 1.0))
    uh = np.sqrt(th / (0.5 * math.pi))
    # x axis of the half-vector frame: d(h)/d(theta_h) = (cos th cos ph, cos th sin ph, -sin th)
    hxy = np.sqrt(h[..., 0] ** 2 + h[..., 1] ** 2)
    safe = hxy > 1e-12
    cph = np.where(safe, h[..., 0] / np.where(safe, hxy, 1.0), 1.0)
    sph = np.where(safe, h[..., 1] / np.where(safe, hxy, 1.0), 0.0)
    ex = np.stack([h[..., 2] * cph, h[..., 2] * sph, -hxy], axis=-1)
    ey = np.stack([-sph, cph, np.zeros_like(cph)], axis=-1)
    dx = np.sum(wi * ex, axis=-1)
    dy = np.sum(wi * ey, axis=-1)
    r2 = dx * dx + dy * dy
    c2 = np.divide(dx * dx - dy * dy, r2, out=np.ones_like(r2), where=r2 > 1e-300)
    return uh, cd, c2


# ----------------------------------------------------------------------------------------------
# bases


def _check_int(name: str, key: str, value: Any, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not lo <= value <= hi:
        raise ConfigError(f"basis {name!r}: {key}={value!r} is not an integer in [{lo}, {hi}]")
    return int(value)


def _check_float(name: str, key: str, value: Any, lo: float) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = float("nan")
    if not math.isfinite(v) or v < lo:
        raise ConfigError(f"basis {name!r}: {key}={value!r} is not a finite number >= {lo}")
    return v


def _check_choice(name: str, key: str, value: Any, valid) -> None:
    if value not in valid:
        raise ConfigError(f"basis {name!r}: {key}={value!r} is unknown; valid: {', '.join(valid)}")


def _local_pairs(wi, wo) -> tuple[np.ndarray, np.ndarray]:
    wi = np.asarray(wi, dtype=float)
    wo = np.asarray(wo, dtype=float)
    wi, wo = np.broadcast_arrays(wi, wo)
    if wi.shape[-1] != 3:
        raise ConfigError(f"basis eval: directions have shape {wi.shape}; expected (..., 3)")
    return wi.reshape(-1, 3), wo.reshape(-1, 3)


@dataclass(frozen=True)
class PaperBasis:
    """The seed's basis ``cos(k theta_i) N_lm P_l^m(cos theta_o) cos(m phi_d)``.

    n_bands = L (l = 0..L-1), n_cosines = K (k = 0..K-1); J = K L (L+1) / 2, ordered
    j = k * n_lm + lm with lm in the order of `sh_index`.
    """

    n_bands: int = 8
    n_cosines: int = 8
    name: str = field(default="paper", init=False)

    def __post_init__(self):
        object.__setattr__(self, "n_bands", _check_int("paper", "n_bands", self.n_bands, 1, 64))
        object.__setattr__(
            self, "n_cosines", _check_int("paper", "n_cosines", self.n_cosines, 1, 64)
        )

    @property
    def n_lm(self) -> int:
        return self.n_bands * (self.n_bands + 1) // 2

    @property
    def n_functions(self) -> int:
        return self.n_cosines * self.n_lm

    @property
    def params(self) -> dict:
        return {"n_bands": self.n_bands, "n_cosines": self.n_cosines}

    def index(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(k, l, m) of every function, each (J,)."""
        ls, ms = sh_index(self.n_bands)
        k = np.repeat(np.arange(self.n_cosines), self.n_lm)
        return k, np.tile(ls, self.n_cosines), np.tile(ms, self.n_cosines)

    def penalty(self) -> np.ndarray:
        return np.ones(self.n_functions)

    def eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        """(N, J) values in 1/sr at N local direction pairs (..., 3) (broadcast, flattened)."""
        wi, wo = _local_pairs(wi, wo)
        ci, co = wi[:, 2], wo[:, 2]
        above = (ci > 0) & (co > 0)
        ck = chebyshev_cos(np.clip(ci, -1.0, 1.0), self.n_cosines)  # (K, N)
        cm = chebyshev_cos(cos_phi_d(wi, wo), self.n_bands)  # (L, N)
        plm = sh_legendre(np.clip(co, -1.0, 1.0), self.n_bands)  # (n_lm, N)
        _, ms = sh_index(self.n_bands)
        lobe = plm * cm[ms]  # (n_lm, N)
        out = (ck[:, None, :] * lobe[None, :, :]).reshape(self.n_functions, -1).T
        return out * above[:, None]


@dataclass(frozen=True)
class HalfDiffBasis:
    """Lambertian 1/pi plus ``hat_a(sqrt(theta_h/(pi/2))) cos(2 b theta_d) cos(2 m phi_d)``.

    J = 1 + n_theta_h * n_theta_d * n_phi_d; function 0 is the Lambertian term, then
    j = 1 + (a * n_theta_d + b) * n_phi_d + m.
    """

    n_theta_h: int = 24
    n_theta_d: int = 2
    n_phi_d: int = 1
    theta_d_penalty: float = 1.0
    phi_d_penalty: float = 1.0
    lobe_scale: str = "microfacet"
    cos_floor: float = 0.2
    name: str = field(default="halfdiff", init=False)

    def __post_init__(self):
        chk = _check_int
        object.__setattr__(self, "n_theta_h", chk("halfdiff", "n_theta_h", self.n_theta_h, 2, 512))
        object.__setattr__(self, "n_theta_d", chk("halfdiff", "n_theta_d", self.n_theta_d, 1, 64))
        object.__setattr__(self, "n_phi_d", chk("halfdiff", "n_phi_d", self.n_phi_d, 1, 64))
        for key in ("theta_d_penalty", "phi_d_penalty", "cos_floor"):
            object.__setattr__(self, key, _check_float("halfdiff", key, getattr(self, key), 0.0))
        _check_choice("halfdiff", "lobe_scale", self.lobe_scale, LOBE_SCALES)

    @property
    def n_functions(self) -> int:
        return 1 + self.n_theta_h * self.n_theta_d * self.n_phi_d

    @property
    def params(self) -> dict:
        """Every constructor argument (the dataclass fields but the name), in field order."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.init}

    def scale(self, cos_i: np.ndarray, cos_o: np.ndarray) -> np.ndarray:
        """Factor (N,) every lobe (not the Lambertian term) is multiplied by: 1 for "none";
        1 / (4 max(cos_i, f) max(cos_o, f)) for "microfacet" (f = cos_floor), the microfacet
        denominator, symmetric in i and o so reciprocity is kept. With f = 0 a direction on or
        below the horizon (where every function is zero) gets 0, not a division by zero."""
        if self.lobe_scale == "none":
            return np.ones(np.shape(cos_i))
        f = self.cos_floor
        den = np.maximum(cos_i, f) * np.maximum(cos_o, f)
        return np.divide(0.25, den, out=np.zeros(np.shape(den)), where=den > 0)

    def penalty(self) -> np.ndarray:
        """(J,) L1 weights: 1 for the Lambertian term and the theta_h-only lobes, growing by
        ``theta_d_penalty`` per theta_d order and ``phi_d_penalty`` per phi_d order."""
        b = np.arange(self.n_theta_d)[:, None]
        m = np.arange(self.n_phi_d)[None, :]
        w = 1.0 + self.theta_d_penalty * b + self.phi_d_penalty * m
        return np.concatenate([[1.0], np.tile(w.reshape(-1), self.n_theta_h)])

    def factors(self, cd: np.ndarray, c2: np.ndarray) -> np.ndarray:
        """(n_theta_d * n_phi_d, N) products cos(2 b theta_d) cos(2 m phi_d) from cos theta_d and
        cos 2 phi_d; cos(2 b theta_d) = T_b(cos 2 theta_d) = T_b(2 cos^2 theta_d - 1)."""
        gb = chebyshev_cos(2.0 * cd * cd - 1.0, self.n_theta_d)
        gm = chebyshev_cos(c2, self.n_phi_d)
        return (gb[:, None, :] * gm[None, :, :]).reshape(self.n_theta_d * self.n_phi_d, -1)

    def eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        """(N, J) values in 1/sr at N local direction pairs (..., 3) (broadcast, flattened)."""
        wi, wo = _local_pairs(wi, wo)
        above = (wi[:, 2] > 0) & (wo[:, 2] > 0)
        uh, cd, c2 = half_diff_cosines(wi, wo)
        hats = hat_values(uh, self.n_theta_h)  # (A, N)
        f = self.factors(cd, c2)  # (BM, N)
        lobes = (hats[:, None, :] * f[None, :, :]).reshape(self.n_functions - 1, len(uh))
        lobes = lobes * self.scale(wi[:, 2], wo[:, 2])[None, :]
        out = np.concatenate([np.full((1, len(uh)), 1.0 / math.pi), lobes]).T
        return out * above[:, None]


THETA_D_TERMS = ("cos", "hat")
PHI_D_TERMS = ("cos", "hat")


@dataclass(frozen=True)
class HalfDiffThetaDBasis:
    """``halfdiff`` with a finer theta_d dependence, for captures that observe theta_d widely
    (light stages with LEDs behind the object, many environments):
    ``hat_a(sqrt(theta_h/(pi/2))) g_b(theta_d) cos(2 m phi_d)`` times the same lobe scale, plus
    the Lambertian 1/pi, with g_b either ``cos(b theta_d)`` (``theta_d="cos"``, b = 0..n-1: every
    harmonic, where ``halfdiff`` has only the even ones cos(2 b theta_d)) or piecewise-linear hats
    on a uniform grid of theta_d in [0, pi/2] (``theta_d="hat"``), or in [``theta_d_min_deg``,
    pi/2] with the value at ``theta_d_min_deg`` below it (a camera and an LED cannot be closer
    than the camera's own body: the smallest theta_d is unobserved, and constant is how a
    Fresnel factor behaves there).

    Why: a Fresnel rise such as Schlick's (1 - cos theta_d)^5 is a polynomial of degree 5 in
    cos theta_d, so six ``cos`` terms hold it exactly, while in cos 2 theta_d = 2 cos^2 theta_d - 1
    it has a square-root branch at theta_d = 90 deg and the even series converges slowly (see
    docs/benchmarks.md, issue 6). But the cos(b theta_d) are nearly collinear over [0, 90] deg,
    which slows SpaRSA (on a 96-LED dome it stopped far from their least-squares fit); the hats
    are well conditioned and are what `reconstruct.multiframe.frames_basis` uses. Any function
    of theta_d is unchanged by swapping wi and wo, so the basis stays reciprocal. Unlike ``halfdiff`` it is not extrapolated safely beyond the
    theta_d the capture saw (hats there are unobserved): `reconstruct.multiframe.frames_basis`
    picks it only when the frames reach grazing theta_d.

    J = 1 + n_theta_h * n_theta_d * n_phi_d, ordered as ``halfdiff``; `reconstruct.system`
    assembles it with the same compiled loop as ``halfdiff`` (through `factors`' definition).
    """

    n_theta_h: int = 24
    n_theta_d: int = 6
    n_phi_d: int = 1
    theta_d: str = "cos"
    theta_d_penalty: float = 0.0
    phi_d_penalty: float = 1.0
    lobe_scale: str = "microfacet"
    cos_floor: float = 0.2
    phi_d: str = "cos"
    theta_d_min_deg: float = 0.0
    name: str = field(default="halfdiff_td", init=False)

    def __post_init__(self):
        chk, who = _check_int, "halfdiff_td"
        object.__setattr__(self, "n_theta_h", chk(who, "n_theta_h", self.n_theta_h, 2, 512))
        # one theta_d hat is the constant 1 (no theta_d dependence)
        object.__setattr__(self, "n_theta_d", chk(who, "n_theta_d", self.n_theta_d, 1, 64))
        object.__setattr__(self, "n_phi_d", chk(who, "n_phi_d", self.n_phi_d, 1, 64))
        for key in ("theta_d_penalty", "phi_d_penalty", "cos_floor", "theta_d_min_deg"):
            object.__setattr__(self, key, _check_float(who, key, getattr(self, key), 0.0))
        if self.theta_d_min_deg >= 90.0 or (self.theta_d_min_deg > 0 and self.theta_d != "hat"):
            raise ConfigError(
                f"{who}: theta_d_min_deg = {self.theta_d_min_deg:g} must be in [0, 90) deg, and "
                "0 unless theta_d = 'hat'"
            )
        _check_choice(who, "theta_d", self.theta_d, THETA_D_TERMS)
        _check_choice(who, "phi_d", self.phi_d, PHI_D_TERMS)
        _check_choice(who, "lobe_scale", self.lobe_scale, LOBE_SCALES)

    # the same J, parameters, lobe scale, L1 weights (b: the cosine order or the theta_d hat
    # index) and evaluation as halfdiff; only `factors`, the theta_d terms, differ
    n_functions = HalfDiffBasis.n_functions
    params = HalfDiffBasis.params
    scale = HalfDiffBasis.scale
    penalty = HalfDiffBasis.penalty
    eval = HalfDiffBasis.eval

    @property
    def nonnegative(self) -> bool:
        """Every function >= 0 (hats in theta_d and in phi_d, or no phi_d dependence): with
        coefficients >= 0 the BRDF cannot be negative anywhere."""
        return self.theta_d == "hat" and (self.phi_d == "hat" or self.n_phi_d == 1)

    def factors(self, cd: np.ndarray, c2: np.ndarray) -> np.ndarray:
        """(n_theta_d * n_phi_d, N) products g_b(theta_d) h_m(phi_d) from cos theta_d and
        cos 2 phi_d; h_m = cos(2 m phi_d) (``phi_d="cos"``) or hats on sin^2 phi_d =
        (1 - cos 2 phi_d) / 2 (``"hat"``: non-negative, the same span as cos for n_phi_d = 2)."""
        cd = np.clip(cd, 0.0, 1.0)  # theta_d <= pi/2 for directions above the horizon
        if self.theta_d == "cos":
            gb = chebyshev_cos(cd, self.n_theta_d)
        else:  # hats on [lo, 90 deg]; below lo the value at lo
            lo = math.radians(self.theta_d_min_deg)
            td = np.maximum(np.arccos(cd), lo)
            gb = hat_values((td - lo) / (0.5 * math.pi - lo), self.n_theta_d)
        if self.phi_d == "hat" and self.n_phi_d > 1:
            gm = hat_values(0.5 * (1.0 - np.asarray(c2)), self.n_phi_d)
        else:
            gm = chebyshev_cos(c2, self.n_phi_d)
        return (gb[:, None, :] * gm[None, :, :]).reshape(self.n_theta_d * self.n_phi_d, -1)


LOBE_SCALES = ("none", "microfacet")

BASES: dict[str, Callable[..., Any]] = {
    "paper": PaperBasis,
    "halfdiff": HalfDiffBasis,
    "halfdiff_td": HalfDiffThetaDBasis,
}
DEFAULT_BASIS = "halfdiff"
#: the single-image default of `rig reconstruct --image`: a fitted principled base with a
#: non-negative sparse residual (defined in `reconstruct.hybrid`, which builds on this module)
SINGLE_IMAGE_BASIS = "principled_residual"
#: bases defined in modules that import this one: name -> module, imported (and so registered
#: in BASES) when the basis is first asked for, e.g. by a BRDF file that names it
BASE_MODULES = {SINGLE_IMAGE_BASIS: "reconstruct.hybrid"}


def basis_names() -> list[str]:
    """Every basis `make_basis` makes, sorted."""
    return sorted({*BASES, *BASE_MODULES})


def make_basis(name: str, **params) -> PaperBasis | HalfDiffBasis | HalfDiffThetaDBasis:
    """The basis registered as ``name`` with its parameters (ConfigError lists valid names)."""
    if name not in BASES and name in BASE_MODULES:
        importlib.import_module(BASE_MODULES[name])  # registers itself in BASES
    if name not in BASES:
        raise ConfigError(f"basis {name!r} is unknown; valid bases are {', '.join(basis_names())}")
    try:
        return BASES[name](**params)
    except TypeError as exc:
        raise ConfigError(f"basis {name!r}: bad parameters {params} ({exc})") from exc


__all__ = [
    "BASES",
    "DEFAULT_BASIS",
    "SINGLE_IMAGE_BASIS",
    "HalfDiffBasis",
    "HalfDiffThetaDBasis",
    "PaperBasis",
    "chebyshev_cos",
    "cos_phi_d",
    "half_diff_cosines",
    "hat_values",
    "hat_weights",
    "make_basis",
    "sh_index",
    "sh_legendre",
]
