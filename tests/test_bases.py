"""Bases: registry, the paper basis against scipy's spherical harmonics, reciprocity of halfdiff."""

import math

import numpy as np
import pytest
from scipy.special import sph_harm_y

from reconstruct.bases import (
    BASES,
    DEFAULT_BASIS,
    chebyshev_cos,
    half_diff_cosines,
    hat_values,
    hat_weights,
    make_basis,
    sh_index,
    sh_legendre,
)
from reconstruct.frames import from_spherical, half_diff, io_angles
from rig.errors import ConfigError


def hemisphere(rng, n):
    theta = np.arccos(rng.uniform(0.02, 1.0, n))
    phi = rng.uniform(-np.pi, np.pi, n)
    return from_spherical(theta, phi)


def test_registry_names_and_errors():
    assert set(BASES) >= {"paper", "halfdiff"} and DEFAULT_BASIS in BASES
    with pytest.raises(ConfigError, match="valid bases are halfdiff, halfdiff_td, paper"):
        make_basis("wavelets")
    with pytest.raises(ConfigError, match="n_bands"):
        make_basis("paper", n_bands=0)
    with pytest.raises(ConfigError, match="bad parameters"):
        make_basis("halfdiff", order=3)


@pytest.mark.parametrize("name", ["paper", "halfdiff", "halfdiff_td"])
def test_params_rebuild_the_same_basis(name):
    b = make_basis(name)
    again = make_basis(name, **b.params)
    rng = np.random.default_rng(0)
    wi, wo = hemisphere(rng, 50), hemisphere(rng, 50)
    np.testing.assert_array_equal(b.eval(wi, wo), again.eval(wi, wo))
    assert b.eval(wi, wo).shape == (50, b.n_functions) == (50, b.penalty().shape[0])


def test_chebyshev_is_cos_k_t():
    t = np.linspace(0, np.pi, 37)
    np.testing.assert_allclose(chebyshev_cos(np.cos(t), 12), np.cos(np.arange(12)[:, None] * t),
                               atol=1e-12)  # fmt: skip


def test_sh_legendre_matches_scipy_real_harmonics():
    # real SH with cos(m phi): sqrt(2) (-1)^m Re Y_l^m for m > 0 (scipy includes Condon-Shortley)
    L = 40
    theta = np.linspace(0.01, np.pi - 0.01, 23)
    phi = 0.7
    ls, ms = sh_index(L)
    table = sh_legendre(np.cos(theta), L) * np.cos(ms[:, None] * phi)
    for i, (l, m) in enumerate(zip(ls, ms, strict=True)):
        ref = np.real(sph_harm_y(l, m, theta, phi)) * (-1) ** m * (math.sqrt(2) if m else 1.0)
        np.testing.assert_allclose(table[i], ref, atol=1e-10, rtol=1e-10)


def test_paper_basis_is_the_seed_formula():
    b = make_basis("paper", n_bands=4, n_cosines=3)
    rng = np.random.default_rng(1)
    wi, wo = hemisphere(rng, 30), hemisphere(rng, 30)
    ti, to, pd = io_angles(wi, wo)
    k, l, m = b.index()
    vals = b.eval(wi, wo)
    for j in range(b.n_functions):
        y = np.real(sph_harm_y(l[j], m[j], to, 0.0)) * (-1) ** m[j] * (math.sqrt(2) if m[j] else 1)
        np.testing.assert_allclose(vals[:, j], np.cos(k[j] * ti) * y * np.cos(m[j] * pd),
                                   atol=1e-12)  # fmt: skip


@pytest.mark.parametrize("name", ["paper", "halfdiff", "halfdiff_td"])
def test_zero_below_the_horizon(name):
    b = make_basis(name)
    rng = np.random.default_rng(2)
    up = hemisphere(rng, 20)
    down = up * np.array([1, 1, -1])
    assert np.all(b.eval(down, up) == 0) and np.all(b.eval(up, down) == 0)


def test_half_diff_cosines_agree_with_frames():
    rng = np.random.default_rng(3)
    wi, wo = hemisphere(rng, 200), hemisphere(rng, 200)
    uh, cd, c2 = half_diff_cosines(wi, wo)
    th, td, pd = half_diff(wi, wo)
    np.testing.assert_allclose(uh, np.sqrt(th / (np.pi / 2)), atol=1e-12)
    np.testing.assert_allclose(cd, np.cos(td), atol=1e-12)
    np.testing.assert_allclose(c2, np.cos(2 * pd), atol=1e-9)


def test_halfdiff_is_reciprocal_and_isotropic():
    b = make_basis("halfdiff", n_theta_h=8, n_theta_d=3, n_phi_d=3)
    rng = np.random.default_rng(4)
    wi, wo = hemisphere(rng, 300), hemisphere(rng, 300)
    np.testing.assert_allclose(b.eval(wi, wo), b.eval(wo, wi), atol=1e-10)
    # turning both directions about the normal changes nothing
    c, s = np.cos(1.1), np.sin(1.1)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    np.testing.assert_allclose(b.eval(wi @ rot.T, wo @ rot.T), b.eval(wi, wo), atol=1e-10)
    # the paper basis is not reciprocal
    p = make_basis("paper", n_bands=4, n_cosines=3)
    assert np.max(np.abs(p.eval(wi, wo) - p.eval(wo, wi))) > 1e-2


def test_halfdiff_lambert_term_and_hats():
    b = make_basis("halfdiff", n_theta_h=5, n_theta_d=2, n_phi_d=1, lobe_scale="none")
    rng = np.random.default_rng(5)
    wi, wo = hemisphere(rng, 40), hemisphere(rng, 40)
    vals = b.eval(wi, wo)
    np.testing.assert_allclose(vals[:, 0], 1 / np.pi)
    # hats are a partition of unity: the theta_d-order-0 lobes sum to 1
    np.testing.assert_allclose(vals[:, 1::2].sum(axis=1), 1.0, atol=1e-12)
    # the microfacet scale divides every lobe (not the Lambertian term) by 4 cos_i cos_o
    mf = make_basis("halfdiff", n_theta_h=5, n_theta_d=2, lobe_scale="microfacet", cos_floor=0.2)
    scale = 0.25 / (np.maximum(wi[:, 2], 0.2) * np.maximum(wo[:, 2], 0.2))
    np.testing.assert_allclose(mf.eval(wi, wo)[:, 1:], vals[:, 1:] * scale[:, None], rtol=1e-12)
    np.testing.assert_allclose(mf.eval(wi, wo)[:, 0], 1 / np.pi)
    with pytest.raises(ConfigError, match="lobe_scale"):
        make_basis("halfdiff", lobe_scale="fresnel")
    u = rng.uniform(0, 1, 100)
    i, t = hat_weights(u, 7)
    dense = hat_values(u, 7)
    np.testing.assert_allclose(dense[i, np.arange(100)], 1 - t, atol=1e-12)
    np.testing.assert_allclose(dense[i + 1, np.arange(100)], t, atol=1e-12)


def test_halfdiff_penalty_grows_with_theta_d_and_phi_d_order():
    b = make_basis("halfdiff", n_theta_h=2, n_theta_d=2, n_phi_d=2, theta_d_penalty=3,
                   phi_d_penalty=5)  # fmt: skip
    np.testing.assert_array_equal(b.penalty(), [1, 1, 6, 4, 9, 1, 6, 4, 9])


@pytest.mark.parametrize("kind", ["cos", "hat"])
def test_halfdiff_td_is_reciprocal_isotropic_and_the_formula(kind):
    b = make_basis("halfdiff_td", n_theta_h=6, n_theta_d=5, n_phi_d=2, theta_d=kind,
                   lobe_scale="none")  # fmt: skip
    rng = np.random.default_rng(7)
    wi, wo = hemisphere(rng, 300), hemisphere(rng, 300)
    vals = b.eval(wi, wo)
    np.testing.assert_allclose(vals, b.eval(wo, wi), atol=1e-10)
    c, s = np.cos(0.4), np.sin(0.4)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    np.testing.assert_allclose(b.eval(wi @ rot.T, wo @ rot.T), vals, atol=1e-10)
    # the formula, from the Rusinkiewicz angles of reconstruct.frames (independent code)
    th, td, pd = half_diff(wi, wo)
    hats = hat_values(np.sqrt(th / (np.pi / 2)), 6)
    if kind == "cos":
        g = np.cos(np.arange(5)[:, None] * td)
    else:  # hats on theta_d / (pi/2), nodes 0, 1/4, ..., 1
        g = np.clip(1 - np.abs(td / (np.pi / 2) * 4 - np.arange(5)[:, None]), 0, None)
    m = np.cos(2 * np.arange(2)[:, None] * pd)
    ref = (hats[:, None, None] * g[None, :, None] * m[None, None, :]).reshape(60, -1).T
    np.testing.assert_allclose(vals[:, 1:], ref, atol=1e-9)
    np.testing.assert_allclose(vals[:, 0], 1 / np.pi)


def test_halfdiff_td_hats_from_a_smallest_theta_d():
    """theta_d_min_deg: hats on [lo, 90 deg] (nodes lo + b (90 - lo) / (n - 1)) and below lo
    the value at lo (issue 22: the camera's body leaves theta_d < ~10 deg unobserved)."""
    b = make_basis("halfdiff_td", n_theta_h=3, n_theta_d=4, theta_d="hat", theta_d_min_deg=18.0,
                   lobe_scale="none")  # fmt: skip
    rng = np.random.default_rng(5)
    wi, wo = hemisphere(rng, 400), hemisphere(rng, 400)
    _, td, _ = half_diff(wi, wo)
    g = np.clip(1 - np.abs((np.maximum(np.degrees(td), 18.0) - 18.0) / 24.0
                           - np.arange(4)[:, None]), 0, None)  # fmt: skip
    vals = b.eval(wi, wo)[:, 1:].reshape(-1, 3, 4).sum(axis=1)  # summed over the theta_h hats
    th, _, _ = half_diff(wi, wo)
    lobes = hat_values(np.sqrt(th / (np.pi / 2)), 3).sum(axis=0)  # 1: the hats partition
    np.testing.assert_allclose(vals, (g * lobes).T, atol=1e-9)
    assert np.all(g[0][np.degrees(td) < 18.0] == 1.0)  # constant below lo
    with pytest.raises(ConfigError, match="theta_d_min_deg"):
        make_basis("halfdiff_td", theta_d="cos", theta_d_min_deg=5.0)


def test_halfdiff_td_cosines_hold_a_schlick_fresnel_rise_exactly():
    # (1 - cos theta_d)^5 is a degree-5 polynomial of cos theta_d: six cos(b theta_d) terms span
    # it; the even cos(2 b theta_d) terms of `halfdiff` do not (square-root branch at 90 deg)
    td = np.linspace(0.0, np.pi / 2, 200)
    schlick = (1 - np.cos(td)) ** 5
    odd_even = np.cos(np.arange(6)[:, None] * td).T
    even = np.cos(2 * np.arange(6)[:, None] * td).T
    res_td = np.linalg.lstsq(odd_even, schlick, rcond=None)[0] @ odd_even.T - schlick
    res_even = np.linalg.lstsq(even, schlick, rcond=None)[0] @ even.T - schlick
    assert np.max(np.abs(res_td)) < 1e-12
    assert np.max(np.abs(res_even)) > 1e-4
    # and the basis's cos terms are exactly those functions of theta_d
    b = make_basis("halfdiff_td", n_theta_h=2, n_theta_d=6, n_phi_d=1)
    f = b.factors(np.cos(td), np.ones_like(td))
    np.testing.assert_allclose(f.T, odd_even, atol=1e-12)


def test_halfdiff_td_bad_parameters():
    with pytest.raises(ConfigError, match="theta_d='legendre' is unknown; valid: cos, hat"):
        make_basis("halfdiff_td", theta_d="legendre")
    # one theta_d hat is the constant 1 (issue 22: a theta_d-free non-negative residual)
    with pytest.raises(ConfigError, match=r"n_theta_d=0 is not an integer in \[1, 64\]"):
        make_basis("halfdiff_td", theta_d="hat", n_theta_d=0)
    one = make_basis("halfdiff_td", n_theta_h=3, theta_d="hat", n_theta_d=1)
    np.testing.assert_allclose(one.factors(np.array([1.0, 0.5, 0.01]), np.zeros(3)), 1.0)
    with pytest.raises(ConfigError, match="phi_d='sin' is unknown; valid: cos, hat"):
        make_basis("halfdiff_td", phi_d="sin")
    with pytest.raises(ConfigError, match="lobe_scale"):
        make_basis("halfdiff_td", lobe_scale="smith")
    b = make_basis("halfdiff_td", n_theta_h=2, n_theta_d=2, n_phi_d=2, theta_d_penalty=3,
                   phi_d_penalty=5)  # fmt: skip
    np.testing.assert_array_equal(b.penalty(), [1, 1, 6, 4, 9, 1, 6, 4, 9])


def test_halfdiff_td_system_matrix_equals_the_direct_quadrature():
    from reconstruct.envmap import PointLights
    from reconstruct.render import render_sphere_normals
    from reconstruct.system import assemble, assemble_direct
    from sim.environments import make_environment

    nm = render_sphere_normals(12)
    n = nm[np.linalg.norm(nm, axis=2) > 0.5]
    views = np.tile([0.2, 0.1, 1.0], (len(n), 1))
    for kind, phi in (("cos", "cos"), ("hat", "cos"), ("hat", "hat")):
        b = make_basis("halfdiff_td", n_theta_h=5, n_theta_d=4, n_phi_d=3 if phi == "hat" else 2,
                       theta_d=kind, phi_d=phi)  # fmt: skip
        for light in (make_environment("studio", 8), PointLights([[0.3, 0.4, 0.8]], [[1, 2, 3]])):
            for v in (None, views):
                ref = assemble_direct(b, n, v, light)
                np.testing.assert_allclose(assemble(b, n, v, light), ref, rtol=1e-10, atol=1e-13)
