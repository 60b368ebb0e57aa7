"""Issue 14 fast paths against the exact ones: the compiled paper-basis rows, the compiled render
of fitted BRDFs, the reflectance map and the compressed environment quadrature."""

import numpy as np
import pytest

from reconstruct import Environment, PointLights, render
from reconstruct.bases import make_basis
from reconstruct.envmap import NearLights
from reconstruct.system import _assemble_paper, _assemble_paper_numpy, _prepare


def random_normals(rng, n):
    v = rng.normal(size=(n, 3))
    v[:, 2] = np.abs(v[:, 2]) + 0.05
    return v / np.linalg.norm(v, axis=1, keepdims=True)


@pytest.mark.parametrize("lighting", ["env", "points", "near"])
@pytest.mark.parametrize("views", ["ortho", "perspective"])
def test_compiled_paper_rows_equal_the_numpy_rows(lighting, views):
    rng = np.random.default_rng(4)
    n = random_normals(rng, 40)
    n[0] = (0.0, 0.0, 1.0)  # light = view = normal below: the cos phi_d pole
    v = None if views == "ortho" else random_normals(rng, 40)
    light = {
        "env": Environment(rng.random((8, 16, 3))),
        "points": PointLights(np.vstack([[0, 0, 1.0], random_normals(rng, 5)]), rng.random((6, 3))),
        "near": NearLights(random_normals(rng, 5), rng.random((5, 3)), np.zeros(3)),
    }[lighting]
    pts = 0.05 * n if lighting == "near" else None
    basis = make_basis("paper", n_bands=7, n_cosines=6)
    args = _prepare(n, v, light, None, None, pts)
    ref = _assemble_paper_numpy(basis, *args, np.float64, None)
    fast = _assemble_paper(basis, *args, np.float64, 9)
    assert np.abs(ref).max() > 0.05
    np.testing.assert_allclose(fast, ref, rtol=0, atol=1e-12 * np.abs(ref).max())


class _EvalOnly:
    """A BRDF seen only through ``eval``: the general per-pair path."""

    def __init__(self, brdf):
        self.brdf = brdf

    def eval(self, wi, wo):
        return self.brdf.eval(wi, wo)


@pytest.fixture(scope="module")
def fitted():
    """Fitted BRDFs of a GGX metal sphere in the halfdiff and paper bases (cheap bases)."""
    from reconstruct import CookTorrance, fit_brdf, render_sphere_normals

    env = Environment(np.random.default_rng(5).random((8, 16, 3)) + 0.1)
    n = render_sphere_normals(24)
    img = render(CookTorrance(0.1, (0.9, 0.6, 0.3), 0.25, "none"), n, env)
    out = {}
    for name, params in (("halfdiff", {"n_theta_h": 8}), ("paper", {"n_bands": 5, "n_cosines": 4})):
        out[name] = fit_brdf(img, n, env, basis=name, basis_params=params, lam="1e-3max")
    return out


@pytest.mark.parametrize("name", ["halfdiff", "paper"])
@pytest.mark.parametrize("lighting", ["env", "near"])
def test_fitted_brdf_renders_through_the_compiled_rows_as_eval_does(fitted, name, lighting):
    rng = np.random.default_rng(6)
    n = random_normals(rng, 50)
    v = random_normals(rng, 50)
    if lighting == "env":
        light, pts = Environment(rng.random((8, 16, 3))), None
    else:
        light, pts = NearLights(random_normals(rng, 4), rng.random((4, 3)), np.zeros(3)), 0.05 * n
    brdf = fitted[name]
    fast = render(brdf, n, light, v, points=pts)
    ref = render(_EvalOnly(brdf), n, light, v, points=pts)
    assert np.abs(ref).max() > 0.01
    np.testing.assert_allclose(fast, ref, rtol=0, atol=1e-12 * np.abs(ref).max())


def test_hemioctahedral_map_round_trips_and_its_boundary_is_the_silhouette():
    from reconstruct.fastrender import hemioct_coordinates, hemioct_directions

    rng = np.random.default_rng(7)
    d = random_normals(rng, 500)
    ab = hemioct_coordinates(d)
    assert np.all(np.abs(ab) <= 1.0)
    np.testing.assert_allclose(hemioct_directions(ab), d, atol=1e-14)
    rim = np.array([[1.0, 0.0, 0.0], [0.6, -0.8, 0.0]])
    np.testing.assert_allclose(np.max(np.abs(hemioct_coordinates(rim)), axis=1), 1.0)


def test_reflectance_map_meets_its_bound_against_the_exact_render():
    """A 290 px sphere (66,000 object pixels: the map is on by default) of a glossy metal
    under a map with a sun: the whole image within MAP_TOLERANCE of the exact render."""
    from reconstruct import CookTorrance, render_sphere_normals
    from reconstruct.fastrender import MAP_TOLERANCE
    from reconstruct.quadrature import rel_rmse
    from reconstruct.render import MAP_MIN_PIXELS, render_report
    from sim.environments import make_environment

    env = make_environment("sunny", 16)
    n = render_sphere_normals(290)
    inside = np.linalg.norm(n, axis=-1) > 0.5
    assert inside.sum() >= MAP_MIN_PIXELS
    brdf = CookTorrance(0.1, (0.9, 0.6, 0.3), 0.3, "none")
    fast, how = render_report(brdf, n, env)
    exact = render(brdf, n, env, reflectance_map=False)
    assert how is not None and how.grid > 0 and how.bright_texels > 0
    assert how.exact_pixels < 0.05 * inside.sum()
    assert rel_rmse(fast[inside], exact[inside]) <= MAP_TOLERANCE
    assert np.all(fast[~inside] == 0)


def test_map_falls_back_to_the_exact_render_when_no_grid_meets_the_bound():
    """A discontinuous 'radiance' (a step across x = 0.013) no grid interpolates within the
    bound: every pixel is then the exact value, and the report says so."""
    from reconstruct.fastrender import render_by_map

    rng = np.random.default_rng(8)
    n = random_normals(rng, 70_000)
    calls = []

    def exact_for(_light):
        def exact(nn):
            calls.append(nn.shape[0])
            return np.where(nn[:, :1] > 0.013, 1.0, 0.0) * np.ones(3)

        return exact

    out, how = render_by_map(exact_for, PointLights([0, 0, 1.0], 1.0), n, np.array([0, 0, 1.0]),
                             grids=(128,))  # fmt: skip
    assert how.grid == 0 and "no grid met the bound" in how.reason
    assert how.tried[0][0] == 128 and how.tried[0][1] > 2e-3
    np.testing.assert_array_equal(out, np.where(n[:, :1] > 0.013, 1.0, 0.0) * np.ones(3))


def test_merged_quadrature_keeps_the_power_and_bright_texels():
    from reconstruct.quadrature import merge_dim_texels

    rng = np.random.default_rng(9)
    rad = rng.random((16, 32, 3)) * 0.01
    rad[3, 7] = (500.0, 400.0, 300.0)  # a sun
    rad[10:12, 4:6] = 0.0  # black texels: dropped
    env = Environment(rad)
    full = merge_dim_texels(env, 0.0)
    assert full.directions.shape[0] == 16 * 32 - 4
    merged = merge_dim_texels(env, 1e-3)
    assert merged.directions.shape[0] < 0.2 * full.directions.shape[0]
    np.testing.assert_allclose(merged.weighted.sum(axis=0), env.power(), rtol=1e-12)
    sun = env.directions[3 * 32 + 7]
    hit = np.flatnonzero(np.all(np.isclose(merged.directions, sun, atol=1e-12), axis=1))
    assert hit.size == 1
    np.testing.assert_allclose(merged.weighted[hit[0]], env.weighted[3 * 32 + 7], rtol=1e-14)


def test_threshold_choice_is_the_coarsest_within_the_bound():
    from reconstruct.quadrature import THRESHOLDS, choose_threshold

    env = Environment(np.random.default_rng(10).random((8, 16, 3)))
    errors = dict(zip(THRESHOLDS, [0.5, 0.2, 0.05, 0.01, 0.001, 0.0, 0.0, 0.0], strict=True))
    seen = []

    def error_of(lights):
        t = THRESHOLDS[len(seen)]
        seen.append(lights.directions.shape[0])
        return errors[t]

    light, t, err, tried = choose_threshold(env, error_of, 0.02)
    assert (t, err) == (THRESHOLDS[3], 0.01) and len(tried) == 4
    assert seen == sorted(seen)  # finer thresholds keep more terms
    light, t, err, _ = choose_threshold(env, lambda q: 1.0, 0.02)
    assert light is env and t == 0.0


def test_pixel_budget_uses_every_pixel_when_cheap_and_says_why_not():
    from reconstruct.pixelbudget import MATRIX_BUDGET, WORK_BUDGET, fit_pixels, pair_work

    hd = make_basis("halfdiff")
    assert fit_pixels(205_892, hd, 355.0, 3) == (None, "all 205892 object pixels")
    keep, why = fit_pixels(205_892, hd, 4096.0, 3)
    assert keep == int(WORK_BUDGET / (4096.0 * 3 * pair_work(hd)))
    assert why.startswith(f"{keep} of 205892 object pixels at random: 4096 lit lighting terms")
    assert "--pixels N overrides" in why
    paper = make_basis("paper", n_bands=16, n_cosines=16)
    keep, why = fit_pixels(205_892, paper, 10.0, 3)
    assert keep == int(MATRIX_BUDGET / (8.0 * 3 * paper.n_functions))
    assert "system matrix of 205892 pixels x 2176 functions would take" in why


def test_rig_reconstruct_fits_every_pixel_by_default_and_prints_why_it_subsamples(
    tmp_path, capsys, monkeypatch
):
    from capture.exr import write_exr
    from reconstruct import Lambert, load_brdf, render_sphere_normals
    from rig.cli import main

    rng = np.random.default_rng(11)
    env = (rng.random((8, 16, 3)) ** 3 * 4).astype(np.float32)
    normals = render_sphere_normals(20).astype(np.float32)
    write_exr(tmp_path / "env.exr", env)
    write_exr(tmp_path / "normals.exr", normals)
    write_exr(tmp_path / "image.exr", render(Lambert(0.5), normals, Environment(env)))
    argv = ["reconstruct", "--image", str(tmp_path / "image.exr"), "--normals",
            str(tmp_path / "normals.exr"), "--env", str(tmp_path / "env.exr"), "--basis-param",
            "n_theta_h=4", "--lambda", "0.001max", "--out", str(tmp_path / "m.npz"),
            "--progress", "none"]  # fmt: skip
    assert main(argv) == 0
    captured = capsys.readouterr()
    fitted = load_brdf(tmp_path / "m.npz")
    assert fitted.settings["pixels"] == fitted.settings["pixels_masked"] == 316
    assert "at random" not in captured.err
    q = fitted.settings["quadrature"]
    assert q["row_error"] <= q["bound"] and q["terms"] <= q["texels"]
    monkeypatch.setattr("reconstruct.pixelbudget.WORK_BUDGET", 2.0e5)
    assert main(argv) == 0
    err = capsys.readouterr().err
    fitted = load_brdf(tmp_path / "m.npz")
    assert 0 < fitted.settings["pixels"] < 316
    assert f"fitting {fitted.settings['pixels']} of 316 object pixels at random" in err
    assert "the assembly budget; --pixels N overrides" in err


def test_rows_through_the_map_meet_their_bound_against_the_exact_rows():
    """The fit's system matrix through the reflectance map (orthographic view, a map with a
    sun): every row block within the tolerance of `assemble`'s exact rows."""
    from reconstruct import assemble, render_sphere_normals
    from reconstruct.fastrender import assemble_by_map
    from reconstruct.quadrature import rel_rmse
    from sim.environments import make_environment

    env = make_environment("sunny", 16)
    n = render_sphere_normals(230).reshape(-1, 3)  # 41,500 pixels: >= 4 x 96^2, a map
    n = n[np.linalg.norm(n, axis=1) > 0.5]
    basis = make_basis("halfdiff", n_theta_h=8)
    A, how = assemble_by_map(basis, n, None, env, tolerance=1e-2)
    exact = assemble(basis, n, None, env)
    assert how.grid > 0 and how.bright_texels > 0 and A.shape == exact.shape
    assert rel_rmse(A, exact) <= 1e-2
