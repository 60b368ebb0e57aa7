"""The fit: recovery of known coefficients, a Lambertian closed form, lambda choice, inputs."""

import numpy as np
import pytest

from reconstruct import Environment, make_brdf, render, render_sphere_normals
from reconstruct.bases import make_basis
from reconstruct.brdffile import load_brdf, save_brdf
from reconstruct.fit import FittedBRDF, fit_brdf, fit_gram, fit_system
from reconstruct.sparsa import Gram
from reconstruct.system import assemble
from rig.errors import ConfigError, InputError


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(0)
    env = Environment(rng.random((8, 16, 3)) ** 3 * 4.0)
    normals = render_sphere_normals(24)
    return env, normals


def test_lambertian_albedo_is_recovered(scene):
    env, normals = scene
    albedo = (0.6, 0.4, 0.2)
    image = render(make_brdf("lambert", albedo=albedo), normals, env)
    fitted = fit_brdf(image, normals, env, basis="halfdiff", lam="auto", rng=0)
    # term 0 of halfdiff is 1/pi; the renderer and A use the same quadrature
    np.testing.assert_allclose(fitted.coefficients[:, 0], albedo, rtol=1e-3)
    assert fitted.diagnostics["residual_rel"] < 1e-3
    assert fitted.settings["lambda_kind"] == "fraction"
    assert "auto" in fitted.diagnostics


def test_known_sparse_coefficients_are_recovered(scene):
    env, normals = scene
    basis = make_basis("halfdiff", n_theta_h=6, n_theta_d=2, n_phi_d=1)
    x = np.zeros((3, basis.n_functions))
    x[:, 0] = [0.3, 0.2, 0.1]
    x[:, 3] = [0.5, 0.4, 0.3]
    truth = FittedBRDF(basis, x)
    image = render(truth, normals, env)
    fitted = fit_brdf(image, normals, env, basis=basis, lam="1e-7max", tol=1e-10)
    np.testing.assert_allclose(fitted.coefficients, x, atol=1e-4)


def test_fitted_brdf_renders_its_own_image(scene):
    env, normals = scene
    image = render(make_brdf("cook_torrance", diffuse=0.3, specular=0.04, roughness=0.3),
                   normals, env)  # fmt: skip
    fitted = fit_brdf(image, normals, env, lam="auto", rng=1)
    again = render(fitted, normals, env)
    mask = np.linalg.norm(normals, axis=-1) > 0.5
    err = np.linalg.norm(again[mask] - image[mask]) / np.linalg.norm(image[mask])
    assert err == pytest.approx(fitted.diagnostics["residual_rel"], rel=1e-6, abs=1e-9)
    assert err < 0.05


def test_pixel_subsampling_and_seed(scene):
    env, normals = scene
    image = render(make_brdf("lambert", albedo=0.5), normals, env)
    a = fit_brdf(image, normals, env, pixels=50, rng=3, lam="0.01max")
    b = fit_brdf(image, normals, env, pixels=50, rng=3, lam="0.01max")
    np.testing.assert_array_equal(a.coefficients, b.coefficients)
    assert a.settings["pixels"] == 50 and a.settings["pixels_masked"] == int(
        np.sum(np.linalg.norm(normals, axis=-1) > 0.5)
    )


@pytest.fixture
def ward_system(scene):
    """(basis, A, b) of a Ward sphere under the test environment."""
    env, normals = scene
    image = render(make_brdf("ward", specular=0.1, alpha=0.2), normals, env)
    basis = make_basis("halfdiff", n_theta_h=8)
    mask = np.linalg.norm(normals, axis=-1) > 0.5
    return basis, assemble(basis, normals[mask], None, env), image[mask].T


def test_gram_fit_matches_matrix_fit(ward_system):
    basis, A, b = ward_system
    direct = fit_system(A, b, basis, lam="0.001max", tol=1e-9)
    grams = [Gram.from_matrix(A[c], b[c]) for c in range(3)]
    streamed = fit_gram(grams, basis, lam="0.001max", tol=1e-9)
    np.testing.assert_allclose(streamed.coefficients, direct.coefficients, atol=1e-6)


def test_eval_shapes_and_grey_coefficients():
    basis = make_basis("halfdiff", n_theta_h=4)
    grey = FittedBRDF(basis, np.r_[np.pi, np.zeros(basis.n_functions - 1)][None, :])
    wi = np.tile([0.0, 0.0, 1.0], (2, 5, 1))
    np.testing.assert_allclose(grey.eval(wi, wi), np.ones((2, 5, 3)))
    with pytest.raises(InputError, match="do not match basis"):
        FittedBRDF(basis, np.zeros((3, 2)))


def test_bad_inputs(scene):
    env, normals = scene
    image = np.ones_like(normals)
    with pytest.raises(InputError, match="does not match the image"):
        fit_brdf(image[:-1], normals, env)
    with pytest.raises(InputError, match="mask is empty"):
        fit_brdf(image, np.zeros_like(normals), env)
    bad = image.copy()
    bad[12, 12] = np.nan
    with pytest.raises(InputError, match="NaN or infinite"):
        fit_brdf(bad, normals, env)
    with pytest.raises(ConfigError, match="lambda"):
        fit_brdf(image, normals, env, lam="much")
    with pytest.raises(ConfigError, match="valid bases"):
        fit_brdf(image, normals, env, basis="nope")


def test_diagnostics_carry_the_sparsa_history_through_the_brdf_file(ward_system, tmp_path):
    basis, A, b = ward_system
    direct = fit_system(A, b, basis, lam="0.001max", tol=1e-9)
    streamed = fit_gram([Gram.from_matrix(A[c], b[c]) for c in range(3)], basis,
                        lam="0.001max", tol=1e-9)  # fmt: skip
    for fitted in (direct, streamed):
        for c, ch in enumerate(fitted.diagnostics["channels"]):
            h = ch["history"]
            assert set(h) == {"iteration", "objective", "gap", "nnz"}
            assert 2 <= len(h["iteration"]) <= 200 and h["iteration"][0] == 1
            assert h["iteration"][-1] == ch["iterations"]
            assert h["objective"][-1] == ch["objective"] and h["gap"][-1] == ch["relative_gap"]
            # the last entry is the objective of the returned coefficients
            x = fitted.coefficients[c]
            lam = ch["lambda"]
            f = 0.5 * np.sum((A[c] @ x - b[c]) ** 2) + lam * basis.penalty() @ np.abs(x)
            assert h["objective"][-1] == pytest.approx(f, rel=1e-9)
            assert h["nnz"][-1] == np.count_nonzero(x)
        back = load_brdf(save_brdf(tmp_path / "m.npz", fitted))
        assert back.diagnostics == fitted.diagnostics
        assert (
            back.diagnostics["channels"][1]["history"]
            == fitted.diagnostics["channels"][1]["history"]
        )
