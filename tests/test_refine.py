"""Shape and material together (calibrate.refine, issue 24): the pixel maps projected out of the
normal steps, the robust material weights, and the refinement on the glossy textured sphere,
where holding the maps fixed left the alternation at photometric stereo's error."""

import math

import numpy as np

from calibrate.refine import (
    _frames,
    angle_deg,
    lambertian_start,
    material_weights,
    normal_steps,
    projected_maps,
    refine_normals,
    render_samples,
)
from reconstruct.bases import make_basis
from reconstruct.svbrdf import fit_spatial, lambertian_functions, pixel_coefficients, spatial_rows
from sim.imageset import encode, render_set, shade
from tests.support.photos import SMALL, measured_samples
from tests.support.photos import dome as _dome


def _synthetic(P=300, seed=0):
    """Noise-free pixels of two non-negative materials in SMALL, with per-pixel albedo and free
    weights, under 12 lights of unequal colour."""
    rng = np.random.default_rng(seed)
    n = rng.normal(size=(P, 3))
    n[:, 2] = np.abs(n[:, 2]) + 1.5
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    d = _dome(12, seed + 1)
    E = rng.uniform(0.7, 1.3, (12, 3))
    free = ~lambertian_functions(SMALL)
    X = rng.uniform(0.0, 0.3, (2, 3, SMALL.n_functions)) * free[None, None, :]
    albedo = rng.uniform(0.1, 0.8, (P, 3))
    weights = rng.uniform(0.2, 1.5, (P, 2))
    I = E[:, None, :] * render_samples(pixel_coefficients(albedo, weights, X, SMALL), n, d, SMALL)
    return I, n, d, E, X, albedo, weights


def test_projected_maps_recover_the_albedo_and_weights_of_noise_free_pixels():
    """At the true normals each pixel's exact non-negative least squares gives back its albedo
    and material weights (weights free, not a partition of unity) and a zero residual."""
    I, n, d, E, X, albedo, weights = _synthetic()
    w = np.ones_like(I)
    r, a, wts = projected_maps(I, w, E, X, n, d, SMALL)
    assert np.sqrt(np.sum(r * r) / np.sum(I * I)) < 1e-6
    np.testing.assert_allclose(a, albedo, rtol=1e-5)
    np.testing.assert_allclose(wts, weights, rtol=1e-5)


def test_normal_steps_find_the_normals_when_the_pixel_maps_are_unknown():
    """Given only the materials, normals started 4 deg off converge to the true ones with the
    maps projected out at every trial (holding maps fitted at the wrong normals is what kept
    the old alternation where it started). A few oblique pixels (8 of 300 here, n_z 0.5-0.8)
    stop in a local minimum of their own residual."""
    I, n, d, E, X, albedo, weights = _synthetic(seed=3)
    rng = np.random.default_rng(4)
    axis = np.cross(n, rng.normal(size=n.shape))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    a = math.radians(4.0)
    start = n * math.cos(a) + np.cross(axis, n) * math.sin(a)
    assert np.allclose(angle_deg(start, n), 4.0)
    ok = np.ones(I.shape[:2], bool)
    out, _, a_out, w_out = normal_steps(I, ok, E, X, start, d, SMALL, steps=10)
    err = angle_deg(out, n)
    assert np.median(err) < 1e-4
    assert np.mean(err < 0.01) >= 0.95
    found = err < 0.01
    np.testing.assert_allclose(a_out[found], albedo[found], rtol=1e-3)
    np.testing.assert_allclose(w_out[found], weights[found], rtol=1e-3)


def test_material_weights_are_cauchy_in_the_relative_residual():
    """w_p = 1 / (1 + (r_p / (2 median r))^2), r_p the pixel's relative residual."""
    I = np.ones((4, 5, 1))
    ok = np.ones((4, 5), bool)
    r = np.array([0.01, 0.02, 0.03, 0.04, 0.3])
    cost = r**2 * 4.0  # sum over 4 samples of value 1
    np.testing.assert_allclose(material_weights(cost, I, ok), 1.0 / (1.0 + (r / 0.06) ** 2))


def test_the_material_model_reproduces_the_simulated_sphere_to_its_noise():
    """With the true normals and lights the albedo + 2 materials fit reproduces the sphere's
    valid samples as well as the simulator's own true model does (sensor noise and 16-bit
    quantisation): image formation and material model agree, so the refinement's residual
    above the noise is the alternation's."""
    basis = make_basis("halfdiff", n_theta_h=24)
    s = render_set("sphere", 32, 32, 10, 0)
    I = (encode(s.images, "linear16") / 65535.0)[:, s.mask]
    ok = ~np.any(I >= 0.99, axis=2) & (I.mean(axis=2) > 0)
    n, d, E = s.normals[s.mask], s.directions, s.intensities
    fit = fit_spatial(spatial_rows(_frames(I, ok, d, E, n, np.arange(len(n))), basis), 2,
                      lambda_fraction=1e-4, nonnegative=False)  # fmt: skip
    coef = pixel_coefficients(fit.albedo[0], fit.weights[0], fit.materials, basis)
    fitted = E[:, None] * render_samples(coef, n, d, basis)
    true = shade(n, s.albedo[s.mask], s.weights[s.mask], s.materials, d, E)
    true *= s.lit[:, s.mask][..., None]

    def rel(pred):
        r = (I - pred) * ok[..., None]
        return math.sqrt(np.sum(r * r) / np.sum(ok[..., None] * I * I))

    assert rel(true) < 0.03  # the noise level
    assert rel(fitted) <= 1.05 * rel(true), (rel(fitted), rel(true))


def test_refined_normals_halve_photometric_stereo_error_on_the_glossy_sphere():
    """The textured glossy sphere, 8-bit linear, the file's lights (directions 1-2 deg off,
    intensities ones while the truth is off by up to 20%): the refined normals' median error is
    at most half that of Lambertian photometric stereo (issue 24's target; the refinement as it
    was, maps held fixed in the normal steps, reached 1.13x here)."""
    s = render_set("sphere", 40, 40, 10, 0)
    I, valid = measured_samples(s, "linear8")
    truth = s.normals[s.mask]
    ps, _, _ = lambertian_start(I, valid, s.file_directions, s.file_intensities,
                                refine_intensities=False)  # fmt: skip
    r = refine_normals(I, valid, s.file_directions, s.file_intensities, SMALL, n_materials=1,
                       iterations=8)  # fmt: skip
    e_ps = np.median(angle_deg(ps, truth))
    e_ref = np.median(angle_deg(r.normals, truth))
    assert e_ref <= 0.5 * e_ps, (e_ref, e_ps)
