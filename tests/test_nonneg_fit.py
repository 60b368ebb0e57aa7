"""Non-negative by construction (issue 22): the projected SpaRSA step, the principled base with a
non-negative residual, its extrapolation beyond the observed theta_d, and no refusal."""

import numpy as np
import pytest
from scipy.optimize import nnls

from capture.exr import write_exr
from reconstruct import CookTorrance, render, render_sphere_normals
from reconstruct.brdffile import load_brdf
from reconstruct.coverage import coverage_mask
from reconstruct.fit import fit_brdf
from reconstruct.frames import half_diff_to_io
from reconstruct.hybrid import base_renderer, material_of, renderer_for_terms
from reconstruct.kernels import nonneg_lasso_gap
from reconstruct.metrics import negative_fraction_merl
from reconstruct.principled import Principled
from reconstruct.quadrature import merge_dim_texels
from reconstruct.sparsa import Gram, sparsa
from rig.cli import main
from sim.environments import make_environment


def test_projected_step_is_the_closed_form_on_orthonormal_columns():
    # with A^T A = I the non-negative weighted lasso is x = max(0, A^T b - lam w), exactly
    rng = np.random.default_rng(0)
    Q, _ = np.linalg.qr(rng.normal(size=(30, 6)))
    b = Q @ np.array([1.0, -0.8, 0.6, 0.1, -0.3, 2.0]) + 0.01 * rng.normal(size=30)
    w = np.array([1.0, 0.5, 2.0, 1.0, 0.1, 1.5])
    lam = 0.2
    expect = np.maximum(0.0, Q.T @ b - lam * w)
    assert np.any(expect == 0) and np.any(expect > 0)  # both sides of the projection occur
    for kw in ({"A": Q, "b": b}, {"gram": Gram.from_matrix(Q, b)}):
        r = sparsa(**kw, lam=lam, weights=w, nonnegative=True, tol=1e-12, scale_columns=False)
        np.testing.assert_allclose(r.x, expect, atol=1e-12)
        assert r.stop_reason == "gap"
    # the signed lasso on the same problem keeps the negative soft-thresholded values
    signed = sparsa(Q, b, lam=lam, weights=w, tol=1e-12, scale_columns=False).x
    t = Q.T @ b
    np.testing.assert_allclose(signed, np.sign(t) * np.maximum(np.abs(t) - lam * w, 0), atol=1e-12)


def test_nonnegative_lasso_tends_to_nnls_and_its_gap_vanishes_at_the_optimum():
    rng = np.random.default_rng(1)
    A = rng.normal(size=(40, 7))
    b = A @ np.abs(rng.normal(size=7)) - 2.0 * A[:, 0]  # the unconstrained optimum has x0 < 0
    ref, _ = nnls(A, b)
    x = sparsa(A, b, lam=1e-10, nonnegative=True, tol=1e-13).x
    np.testing.assert_allclose(x, ref, atol=1e-6)
    assert x.min() >= 0 and ref[0] == 0
    r = A @ ref - b
    _, gap = nonneg_lasso_gap(A.T @ b, float(b @ b), ref, 0.5 * r @ r, A.T @ r, np.full(7, 1e-10))
    assert gap < 1e-9


def test_base_renderer_matches_the_principled_model():
    # the tabulated-lobe renderer (exact at its nodes) against render() of Principled.eval
    env = make_environment("sunny", height=16, seed=0)
    n = render_sphere_normals(16)
    n = n[np.linalg.norm(n, axis=2) > 0.5]
    lights = merge_dim_texels(env, 3e-4)
    for p in ([0.2, 0.5, 0.7, 0.0, 1.0, 0.04, 0.3, 0.0, 0.3],
              [0.9, 0.6, 0.5, 0.7, 0.5, 0.1, 0.2, 0.5, 0.6]):  # fmt: skip
        m = material_of(np.array(p))
        ref = render(m, n, lights, reflectance_map=False)
        got = renderer_for_terms(
            n, np.broadcast_to([0.0, 0.0, 1.0], n.shape), lights.directions, lights.weighted,
            sorted({m.specular_roughness, m.coat_roughness}),
        ).render(m)  # fmt: skip
        np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-12)
    assert base_renderer(n, env).n_terms == lights.directions.shape[0]


@pytest.fixture(scope="module")
def sphere():
    env = make_environment("sunny", height=16, seed=0)
    normals = render_sphere_normals(24)
    mask = np.linalg.norm(normals, axis=2) > 0.5
    return env, normals, mask


def test_fit_is_nonnegative_on_the_merl_grid_and_records_what_it_observed(sphere):
    env, normals, mask = sphere
    copper = CookTorrance(0.0, (0.95, 0.64, 0.54), 0.15, "none")
    image = render(copper, normals, env)
    fit = fit_brdf(image[mask], normals[mask], env, basis="principled_residual",
                   basis_params={"n_theta_h": 8}, rng=0)  # fmt: skip
    assert fit.diagnostics["nonnegative"] == "constraint"
    assert np.all(fit.coefficients >= 0)
    assert negative_fraction_merl(fit) == 0.0  # not "at most 0.5%": none, anywhere
    cov = fit.settings["coverage"]
    mask_td = coverage_mask(cov)
    assert mask_td.shape == tuple(cov["bins"]) and mask_td.any() and not mask_td.all()
    lo, hi = cov["theta_d_observed_deg"]
    assert 0 <= lo < hi < 90


def test_base_extrapolates_a_fresnel_rise_the_image_never_observed(sphere):
    # a dielectric seen under one sun: theta_d observed only up to ~60 deg; the fitted BRDF's
    # specular reflection at theta_d = 80 deg (theta_h = 0) follows the true Fresnel rise
    env, normals, mask = sphere
    truth = Principled(base_color=(0.3, 0.2, 0.1), specular_roughness=0.35, specular_ior=1.6)
    image = render(truth, normals, env)
    fit = fit_brdf(image[mask], normals[mask], env, basis="principled_residual",
                   basis_params={"n_theta_h": 8}, rng=0)  # fmt: skip
    assert fit.settings["coverage"]["theta_d_observed_deg"][1] < 75
    wi, wo = half_diff_to_io(np.zeros(2), np.radians([20.0, 80.0]), np.zeros(2))

    def specular(brdf):  # rho at theta_h = 0 minus its diffuse part's value there (grey mean)
        return np.asarray(brdf.eval(wi, wo)).mean(axis=1)

    t, f = specular(truth), specular(fit)
    rise_truth, rise_fit = t[1] / t[0], f[1] / f[0]
    assert rise_truth > 3  # the rise is real (Fresnel + the microfacet denominator)
    assert abs(rise_fit / rise_truth - 1) < 0.15


def test_a_previously_refused_conductor_is_written_and_exits_0(tmp_path, sphere, capsys):
    # issue 22: copper from one image was refused (38.1% negative values) with exit 1
    env, normals, _ = sphere
    copper = CookTorrance(0.0, (0.95, 0.64, 0.54), 0.1, "none")
    write_exr(tmp_path / "env.exr", env.radiance.astype(np.float32))
    write_exr(tmp_path / "n.exr", normals.astype(np.float32))
    write_exr(tmp_path / "i.exr", render(copper, normals, env).astype(np.float32))
    rc = main(["reconstruct", "--image", str(tmp_path / "i.exr"), "--normals",
               str(tmp_path / "n.exr"), "--env", str(tmp_path / "env.exr"), "--basis-param",
               "n_theta_h=8", "--out", str(tmp_path / "m.npz"), "--progress", "none"])  # fmt: skip
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert "not physically plausible" not in captured.err
    fit = load_brdf(tmp_path / "m.npz")
    assert fit.basis.name == "principled_residual" and fit.basis.fitted
    assert fit.diagnostics["plausibility"]["negative_fraction"] == 0.0


def test_the_nonnegative_bases_have_no_negative_function_and_phi_d_hats_span_the_cosines():
    from reconstruct.bases import make_basis
    from reconstruct.hybrid import PrincipledResidualBasis
    from reconstruct.multiframe import WIDE_THETA_D_BASIS

    rng = np.random.default_rng(3)
    wi, wo = half_diff_to_io(*(rng.uniform(0, 1, 4000) * [[np.pi / 2], [np.pi / 2], [np.pi]]))
    wide = make_basis(WIDE_THETA_D_BASIS[0], **WIDE_THETA_D_BASIS[1])
    hybrid = PrincipledResidualBasis(Principled(coat_weight=0.3).params())
    for basis in (wide, hybrid):
        assert basis.nonnegative and basis.eval(wi, wo).min() >= 0.0
    signed = make_basis("halfdiff_td", **{**WIDE_THETA_D_BASIS[1], "phi_d": "cos"})
    assert not signed.nonnegative and signed.eval(wi, wo).min() < 0
    # the same span: hats (1 + c)/2, (1 - c)/2 of c = cos 2 phi_d against 1, c
    x, *_ = np.linalg.lstsq(wide.eval(wi, wo), signed.eval(wi, wo), rcond=None)
    np.testing.assert_allclose(wide.eval(wi, wo) @ x, signed.eval(wi, wo), atol=1e-9)


def test_base_pixels_keep_every_highlight_pixel_and_estimate_the_whole_image():
    from reconstruct.hybrid import BASE_BRIGHTEST, base_pixels

    rng = np.random.default_rng(4)
    b = rng.uniform(0.1, 0.2, size=(3000, 3))
    b[rng.choice(3000, 30, replace=False)] = 50.0  # a sharp highlight: 1% of the pixels
    idx, w = base_pixels(b, 400, rng=0)
    top = round(BASE_BRIGHTEST * 400)
    assert idx.size == 400 and np.unique(idx).size == 400 and np.all(np.diff(idx) > 0)
    assert set(np.flatnonzero(b[:, 0] == 50.0)) <= set(idx[w[:, 0] == 1.0])
    assert int(np.sum(w == 1.0)) == top
    # the weights make a count (and any sum over the uniform part) unbiased: sum w^2 = P
    assert np.sum(w**2) == pytest.approx(3000, rel=1e-12)
    small, ws = base_pixels(b[:300], 400, rng=0)
    assert np.array_equal(small, np.arange(300)) and np.all(ws == 1.0)


def _retro_fabric():
    from dataclasses import dataclass

    from reconstruct.brdf import _Isotropic

    @dataclass(frozen=True)
    class Fabric(_Isotropic):  # Lambertian + a back-scattering lobe exp((wi.wo - 1) / s^2)
        def terms(self, ci, co, dot):
            return [(1.0 / np.pi, (0.35, 0.1, 0.08)),
                    (np.exp((dot - 1.0) / 0.0625) / (np.pi * 0.0625), (0.25,) * 3)]  # fmt: skip

    return Fabric()


def test_the_retro_columns_assemble_as_their_direct_quadrature_and_are_reciprocal():
    from reconstruct.hybrid import make_principled_residual, retro_hats
    from reconstruct.system import assemble, assemble_direct

    env = make_environment("sunny", height=16, seed=0)
    n = render_sphere_normals(10)
    n = n[np.linalg.norm(n, axis=2) > 0.5]
    basis = make_principled_residual(n_theta_h=4).with_base(Principled(specular_roughness=0.4))
    assert basis.retro == 4 and basis.n_functions == 3 + 4 + 5
    A, B = assemble(basis, n, None, env), assemble_direct(basis, n, None, env)
    np.testing.assert_allclose(A, B, rtol=1e-12, atol=1e-14)
    assert np.abs(B[:, :, 3:7]).max() > 0
    # a hat is 1/pi at its centre and 0 one step away; wi.wo = cos(2 theta_d)
    vals = retro_hats(np.cos(2 * np.radians([0.0, 10.0, 15.0, 40.0])), 4) * np.pi
    np.testing.assert_allclose(vals[:, :2], [[1, 0], [0, 1], [0, 0.5], [0, 0]], atol=1e-12)
    # a stored file written before the block (no "retro" key) reads as before
    stored = make_principled_residual(residual=basis.residual_basis.params)
    assert stored.retro == 0 and stored.n_functions == 3 + 5


def test_a_retro_reflective_lobe_is_recovered_from_the_sky_near_the_view(sphere):
    # one image under a sun (theta_d ~ 27 deg): the lobe around wi = wo is seen only in the sky
    # light from near the camera; the retro hats recover it, the theta_d-constant residual not
    env, normals, mask = sphere
    truth = _retro_fabric()
    image = render(truth, normals, env)
    novel = make_environment("sunset", height=16, seed=0)
    ref = render(truth, normals, novel)[mask]
    errs = {}
    for retro in (0, 4):
        fit = fit_brdf(image[mask], normals[mask], env, basis="principled_residual",
                       basis_params={"n_theta_h": 8, "retro": retro}, rng=0)  # fmt: skip
        errs[retro] = np.linalg.norm(render(fit, normals[mask], novel) - ref) / np.linalg.norm(ref)
    # measured: 14.8% without the retro block, 1.6% with it
    assert errs[0] > 0.1 and errs[4] < 0.04, errs


def test_a_sun_texel_split_into_sub_texels_integrates_a_sharp_lobe_like_brute_force():
    # one bright texel (a sun) over a faint sky, a GGX lobe of alpha 0.05 at normals whose
    # mirror directions fall inside that texel and at its edge: one term per texel (a point)
    # is off, the split quadrature agrees with a brute-force midpoint integral over the texel
    from reconstruct.envmap import Environment, PointLights
    from reconstruct.frames import tangent_frame
    from reconstruct.quadrature import reference_lighting, split_bright_texels

    H, W, (i, j) = 32, 64, (11, 27)
    rad = np.full((H, W, 3), 1e-4)
    rad[i, j] = (500.0, 400.0, 300.0)
    env = Environment(rad)
    lobe = CookTorrance(0.0, (1.0, 1.0, 1.0), 0.05, "none")
    split = split_bright_texels(env)
    assert split.directions.shape[0] == H * W - 1 + 64
    np.testing.assert_allclose(split.weighted.sum(0), env.power(), rtol=1e-12)
    # the texel by brute force: 400 x 400 midpoints with their exact solid angles
    m = 400
    th = np.pi * (i + (np.arange(m) + 0.5) / m) / H
    ph = 2 * np.pi * (j + (np.arange(m) + 0.5) / m) / W
    edge = np.pi * (i + np.arange(m + 1) / m) / H
    dw = np.repeat((np.cos(edge[:-1]) - np.cos(edge[1:])) * 2 * np.pi / W / m, m)
    st = np.sin(th)[:, None]
    d = np.stack(np.broadcast_arrays(st * np.sin(ph), np.cos(th)[:, None], -st * np.cos(ph)), -1)
    d = d.reshape(-1, 3)
    centre = env.directions.reshape(H, W, 3)[i, j]
    v = np.array([0.0, 0.0, 1.0])
    normals = []
    for off in (0.0, 0.3, 0.5):  # mirror direction at the texel centre, inside, at its edge
        r = centre + off * np.pi / H * np.cross(centre, [0.0, 1.0, 0.0])
        r /= np.linalg.norm(r)
        normals.append((r + v) / np.linalg.norm(r + v))
    normals = np.array(normals)
    frames = tangent_frame(normals)
    brute = np.array([
        (lobe.eval(d @ f.T, np.broadcast_to(f @ v, d.shape)) * (np.clip(d @ nn, 0, None) * dw)[:, None]).sum(0)
        for f, nn in zip(frames, normals, strict=True)
    ]) * rad[i, j]  # fmt: skip

    def sun_only(lights):  # the brute force integrates the sun texel alone
        return PointLights(lights.directions, np.where(lights.weighted > 1e-3, lights.weighted, 0))

    point = render(lobe, normals, sun_only(PointLights(env.directions, env.weighted)))
    got = render(lobe, normals, sun_only(split))
    # measured: the point 30% off (max over the three normals), the split texel 0.3%
    assert np.abs(got - brute).max() / brute.max() < 0.01
    assert np.abs(point - brute).max() / brute.max() > 0.1
    # the reference lighting (dim texels merged, the sun split) keeps the power and the lobe
    ref = reference_lighting(env)
    assert ref.directions.shape[0] < split.directions.shape[0] // 4
    np.testing.assert_allclose(ref.weighted.sum(0), env.power(), rtol=1e-12)
    np.testing.assert_allclose(render(lobe, normals, ref), render(lobe, normals, split), rtol=1e-3)
    flat = Environment(np.ones((8, 16, 3)))  # no bright texel: nothing split, nothing doubled
    np.testing.assert_allclose(reference_lighting(flat).weighted.sum(0), flat.power(), rtol=1e-12)
