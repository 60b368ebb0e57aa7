"""BRDF models against closed forms: white furnace, GGX normalisation, reciprocity, registry."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import quad

from reconstruct import (
    MODELS,
    BlinnPhong,
    CookTorrance,
    Lambert,
    Ward,
    directional_albedo,
    make_brdf,
)
from reconstruct.brdf import FRESNEL
from rig.errors import ConfigError

# Gauss-Legendre x midpoint quadrature of `directional_albedo` on these smooth lobes converges
# to ~1e-9; 1e-6 leaves room for the sharper ones without hiding a wrong factor (>= 1e-3).
QUAD_TOL = 1e-6


def _dirs(n, seed, upper=True):
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    if upper:
        v[:, 2] = np.abs(v[:, 2])
    return v


ALL = [
    Lambert((0.2, 0.5, 0.8)),
    BlinnPhong((0.1, 0.2, 0.3), (0.5, 0.4, 0.3), 40.0),
    Ward((0.1, 0.2, 0.3), 0.3, 0.15),
    CookTorrance((0.1, 0.0, 0.2), (0.9, 0.6, 0.3), 0.3, "schlick"),
    CookTorrance(0.0, (0.9, 0.6, 0.3), 0.1, "none"),
]


@pytest.mark.parametrize("brdf", ALL, ids=lambda b: type(b).__name__)
def test_reciprocity_and_shape(brdf):
    wi, wo = _dirs(500, 1), _dirs(500, 2)
    a = brdf.eval(wi, wo)
    assert a.shape == (500, 3)
    np.testing.assert_allclose(a, brdf.eval(wo, wi), rtol=1e-12, atol=0)
    assert np.all(a > 0)
    # broadcasting: one view against many lights
    np.testing.assert_allclose(brdf.eval(wi, wo[:1]), brdf.eval(wi, np.repeat(wo[:1], 500, 0)))


@pytest.mark.parametrize("brdf", ALL, ids=lambda b: type(b).__name__)
def test_zero_below_horizon(brdf):
    wi, wo = _dirs(200, 3), _dirs(200, 4)
    below = wi * np.array([1, 1, -1])
    assert np.all(brdf.eval(below, wo) == 0)
    assert np.all(brdf.eval(wi, wo * np.array([1, 1, -1])) == 0)
    grazing = wi.copy()
    grazing[:, 2] = 0.0
    assert np.all(brdf.eval(grazing, wo) == 0)


def test_float32_stays_float32():
    wi, wo = _dirs(50, 5).astype(np.float32), _dirs(50, 6).astype(np.float32)
    for b in ALL:
        out = b.eval(wi, wo)
        assert out.dtype == np.float32
        np.testing.assert_allclose(out, b.eval(wi.astype(float), wo.astype(float)), rtol=2e-4)


def test_lambert_white_furnace_is_exact():
    wo = _dirs(5, 7)
    a = directional_albedo(Lambert((0.2, 0.5, 0.8)), wo, n_theta=8, n_phi=4)
    np.testing.assert_allclose(a, np.tile([0.2, 0.5, 0.8], (5, 1)), rtol=1e-13)


@pytest.mark.parametrize("n", [1.0, 10.0, 100.0, 1000.0])
def test_blinn_phong_albedo_at_normal_incidence_closed_form(n):
    # wo = normal: theta_h = theta_i / 2; with u = cos(theta_i / 2) the integral is polynomial:
    # a = 2 pi (n + 8) / (8 pi) * 4 [2 u^(n+4) / (n+4) - u^(n+2) / (n+2)] from u = 1/sqrt(2) to 1.
    def prim(u):
        return 2 * u ** (n + 4) / (n + 4) - u ** (n + 2) / (n + 2)

    exact = (n + 8) * (prim(1.0) - prim(2**-0.5))
    got = directional_albedo(BlinnPhong(0.0, 1.0, n), np.array([0.0, 0.0, 1.0]), n_theta=512)
    np.testing.assert_allclose(got, exact, rtol=QUAD_TOL)
    # the (n + 8) / (8 pi) normalisation keeps the lobe near 1 (8% worst, at small n) ...
    assert abs(exact - 1) < 0.08
    # ... and becomes exact for sharp lobes
    if n >= 1000:
        assert abs(exact - 1) < 0.003


def test_ward_albedo_normal_incidence_and_grazing_defect():
    alpha = 0.1
    ward = Ward(0.0, 1.0, alpha)

    # independent 1-D reference at wo = normal: theta_h = theta_i / 2
    def f(t):
        return (
            2
            * np.pi
            * np.exp(-(np.tan(t / 2) ** 2) / alpha**2)
            / (4 * np.pi * alpha**2 * np.sqrt(np.cos(t)))
            * np.cos(t)
            * np.sin(t)
        )

    exact, _ = quad(f, 0, np.pi / 2, epsabs=1e-12)
    got = directional_albedo(ward, np.array([0.0, 0.0, 1.0]), n_theta=512, n_phi=8)
    np.testing.assert_allclose(got, exact, rtol=QUAD_TOL)
    # Ward's normalisation is accurate to O(alpha^2) at normal incidence
    assert 1 - 3 * alpha**2 < exact < 1
    # known defect: 1 / sqrt(cos_i cos_o) makes the albedo unbounded as wo reaches the horizon
    c = 1e-6
    wo = np.array([np.sqrt(1 - c * c), 0.0, c])
    assert directional_albedo(ward, wo, n_theta=512, n_phi=512)[0] > 1.0


@pytest.mark.parametrize("alpha", [0.05, 0.2, 0.6, 1.0])
def test_ggx_distribution_normalised(alpha):
    ct = CookTorrance(0.0, 1.0, alpha)
    total, _ = quad(lambda mu: 2 * np.pi * ct.distribution(mu) * mu, 0, 1, epsabs=1e-13, limit=200)
    assert total == pytest.approx(1.0, abs=1e-9)


@pytest.mark.parametrize("theta_o", [0.0, 0.7, 1.3, 1.55])
def test_smith_weak_white_furnace(theta_o):
    # Heitz 2014, eq. 38: integral over h of G1(wo) max(0, wo.h) D(h) / cos(theta_o) dh = 1
    # exactly for the Smith G1 of the distribution (the projected area of the microsurface).
    alpha = 0.4
    ct = CookTorrance(0.0, 1.0, alpha)
    wo = np.array([np.sin(theta_o), 0.0, np.cos(theta_o)])
    x, w = np.polynomial.legendre.leggauss(400)
    mu, wmu = 0.5 * (x + 1), 0.5 * w
    phi = 2 * np.pi * (np.arange(400) + 0.5) / 400
    st = np.sqrt(1 - mu**2)[:, None]
    h = np.stack(np.broadcast_arrays(st * np.cos(phi), st * np.sin(phi), mu[:, None]), axis=-1)
    integrand = ct.distribution(h[..., 2]) * np.clip(h @ wo, 0, None) * ct.smith_g1(wo[2])
    total = np.sum(integrand * wmu[:, None]) * 2 * np.pi / 400 / wo[2]
    assert total == pytest.approx(1.0, abs=1e-5)


def test_cook_torrance_conserves_energy_and_fresnel_modes():
    wo = np.array([[0.0, 0.0, 1.0], [np.sin(1.2), 0.0, np.cos(1.2)]])
    a = directional_albedo(CookTorrance(0.0, 1.0, 0.3, "none"), wo, n_theta=400, n_phi=400)
    # single-scattering microfacet loses energy, never creates it
    assert np.all(a < 1) and np.all(a > 0.8)
    # Schlick with F0 = 1 is a perfect mirror Fresnel: identical to "none" with specular 1
    wi, wv = _dirs(300, 8), _dirs(300, 9)
    np.testing.assert_allclose(
        CookTorrance(0.0, 1.0, 0.3, "schlick").eval(wi, wv),
        CookTorrance(0.0, 1.0, 0.3, "none").eval(wi, wv),
        rtol=1e-14,
    )
    # Schlick at normal incidence (wi = wo = n) is F0
    n = np.array([0.0, 0.0, 1.0])
    ct = CookTorrance(0.0, (0.04, 0.5, 0.9), 0.3)
    ref = ct.distribution(1.0) * ct.smith_g1(1.0) ** 2 / 4
    np.testing.assert_allclose(ct.eval(n, n), ref * np.array([0.04, 0.5, 0.9]), rtol=1e-13)
    # mirror configuration (h = n): the ratio to the F = 1 lobe is Schlick's closed form, which
    # goes to 1 at grazing for every F0
    mirror = CookTorrance(0.0, 1.0, 0.3, "none")
    for t in [0.3, 1.0, 1.5, 1.5707]:
        wi = np.array([np.sin(t), 0.0, np.cos(t)])
        wm = np.array([-np.sin(t), 0.0, np.cos(t)])
        f0 = np.array([0.04, 0.5, 0.9])
        np.testing.assert_allclose(
            ct.eval(wi, wm) / mirror.eval(wi, wm), f0 + (1 - f0) * (1 - np.cos(t)) ** 5, rtol=1e-12
        )


def test_diffuse_term_is_additive():
    wi, wo = _dirs(100, 11), _dirs(100, 12)
    for cls, kw in [
        (BlinnPhong, {"exponent": 30.0}),
        (Ward, {"alpha": 0.2}),
        (CookTorrance, {"roughness": 0.2}),
    ]:
        both = cls(diffuse=0.3, specular=0.5, **kw).eval(wi, wo)
        spec = cls(diffuse=0.0, specular=0.5, **kw).eval(wi, wo)
        np.testing.assert_allclose(both - spec, 0.3 / np.pi, rtol=1e-10)


def test_registry_and_errors():
    assert set(MODELS) == {"lambert", "blinn_phong", "ward", "cook_torrance"}
    b = make_brdf("ward", diffuse=0.1, specular=(0.2, 0.3, 0.4), alpha=0.2)
    assert b == Ward((0.1, 0.1, 0.1), (0.2, 0.3, 0.4), 0.2)
    with pytest.raises(ConfigError, match=r"'phong'.*valid models: lambert, blinn_phong"):
        make_brdf("phong")
    with pytest.raises(ConfigError, match=r"unknown parameter\(s\) rougness; allowed: diffuse"):
        make_brdf("cook_torrance", rougness=0.2)
    with pytest.raises(ConfigError, match=r"cook_torrance: roughness=-0.1 .* \(0, inf\]"):
        CookTorrance(roughness=-0.1)
    with pytest.raises(ConfigError, match=r"lambert: albedo=\(1, 2\)"):
        Lambert((1, 2))
    with pytest.raises(ConfigError, match=r"fresnel='fast' is not known; valid: schlick, none"):
        CookTorrance(fresnel="fast")
    with pytest.raises(ConfigError, match=r"lambert: albedo='grey' is not allowed"):
        make_brdf("lambert", albedo="grey")
    with pytest.raises(ConfigError, match=r"ward: specular=-1"):
        Ward(specular=-1)


@settings(max_examples=25, deadline=None)
@given(
    roughness=st.floats(0.05, 1.0),
    theta_o=st.floats(0.0, 1.5),
    f0=st.floats(0.0, 1.0),
)
def test_cook_torrance_never_creates_energy(roughness, theta_o, f0):
    # any GGX/Smith lobe with F <= 1 reflects at most what arrives (white furnace <= 1); the
    # quadrature (256 x 256) is accurate to < 1e-3 for roughness >= 0.05 away from grazing
    wo = np.array([np.sin(theta_o), 0.0, np.cos(theta_o)])
    for fresnel in FRESNEL:
        a = directional_albedo(CookTorrance(0.0, f0, roughness, fresnel), wo)
        assert np.all(a <= 1.0 + 1e-3) and np.all(a >= 0)


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    name=st.sampled_from(sorted(MODELS)),
)
def test_every_model_is_reciprocal_and_nonnegative(seed, name):
    rng = np.random.default_rng(seed)
    params = {
        "lambert": {"albedo": rng.random(3)},
        "blinn_phong": {
            "diffuse": rng.random(3),
            "specular": rng.random(3),
            "exponent": rng.uniform(1, 500),
        },
        "ward": {
            "diffuse": rng.random(3),
            "specular": rng.random(3),
            "alpha": rng.uniform(0.02, 1),
        },
        "cook_torrance": {
            "diffuse": rng.random(3),
            "specular": rng.random(3),
            "roughness": rng.uniform(0.02, 1),
        },
    }[name]
    b = make_brdf(name, **params)
    wi, wo = _dirs(64, seed % 1000), _dirs(64, seed % 1000 + 1)
    f = b.eval(wi, wo)
    assert np.all(np.isfinite(f)) and np.all(f >= 0)
    np.testing.assert_allclose(f, b.eval(wo, wi), rtol=1e-12)
