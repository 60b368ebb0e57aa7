"""System matrix: fast assembly equals direct quadrature; closed forms for a Lambertian."""

import numpy as np
import pytest

from reconstruct import Environment, PointLights
from reconstruct.bases import make_basis
from reconstruct.envmap import NearLights
from reconstruct.system import assemble, assemble_direct, select_pixels
from rig.errors import ConfigError, InputError


def random_normals(rng, n):
    v = rng.normal(size=(n, 3))
    v[:, 2] = np.abs(v[:, 2]) + 0.05
    return v / np.linalg.norm(v, axis=1, keepdims=True)


BASES = [
    ("paper", {"n_bands": 6, "n_cosines": 5}),
    ("halfdiff", {"n_theta_h": 7, "n_theta_d": 3, "n_phi_d": 2}),
    ("halfdiff", {"n_theta_h": 5, "n_theta_d": 2, "lobe_scale": "microfacet"}),
    ("halfdiff", {"n_theta_h": 6, "n_theta_d": 1, "n_phi_d": 3, "lobe_scale": "none"}),
    ("halfdiff", {"n_theta_h": 4, "n_theta_d": 4, "cos_floor": 0.0}),
    ("halfdiff_td", {"n_theta_h": 6, "n_theta_d": 5, "n_phi_d": 2, "theta_d": "cos"}),
    ("halfdiff_td", {"n_theta_h": 5, "n_theta_d": 4, "theta_d": "hat", "lobe_scale": "none"}),
    (
        "halfdiff_td",
        {
            "n_theta_h": 5,
            "n_theta_d": 4,
            "theta_d": "hat",
            "n_phi_d": 2,
            "phi_d": "hat",
            "theta_d_min_deg": 10.0,
        },
    ),
]


@pytest.mark.parametrize(("name", "params"), BASES)
@pytest.mark.parametrize("views", ["ortho", "perspective"])
def test_fast_equals_direct_float64(name, params, views):
    rng = np.random.default_rng(0)
    env = Environment(rng.random((12, 24, 3)))
    n = random_normals(rng, 60)
    v = None if views == "ortho" else random_normals(rng, 60)
    basis = make_basis(name, **params)
    fast = assemble(basis, n, v, env, chunk_pixels=17)
    ref = assemble_direct(basis, n, v, env)
    assert fast.shape == (3, 60, basis.n_functions)
    np.testing.assert_allclose(fast, ref, rtol=0, atol=1e-10 * np.abs(ref).max())
    assert np.abs(ref).max() > 0.1


@pytest.mark.parametrize(("name", "params"), BASES)
def test_degenerate_geometry_equals_direct(name, params):
    """Half vector on the normal (light = view = normal), grazing light, light behind."""
    n = np.array([[0.0, 0.0, 1.0], [0.0, 0.6, 0.8], [0.0, 0.0, 1.0]])
    dirs = np.array([[0.0, 0.0, 1.0], [0.0, 0.6, 0.8], [1.0, 0.0, 1e-9], [0.0, 0.0, -1.0]])
    lights = PointLights(dirs, np.ones((4, 3)))
    views = np.array([[0.0, 0.0, 1.0], [0.0, 0.6, 0.8], [0.0, 0.0, 1.0]])
    basis = make_basis(name, **params)
    ref = assemble_direct(basis, n, views, lights)
    np.testing.assert_allclose(assemble(basis, n, views, lights), ref, rtol=0, atol=1e-12)


@pytest.mark.parametrize(("name", "params"), BASES)
def test_point_lights_and_float32(name, params):
    rng = np.random.default_rng(1)
    lights = PointLights(random_normals(rng, 5), rng.uniform(0.5, 2, (5, 3)))
    n = random_normals(rng, 20)
    basis = make_basis(name, **params)
    ref = assemble_direct(basis, n, None, lights)
    f32 = assemble(basis, n, None, lights, dtype=np.float32)
    assert f32.dtype == np.float32
    np.testing.assert_allclose(f32, ref, atol=1e-5 * np.abs(ref).max())


def test_lambertian_sphere_under_uniform_light_is_albedo_times_radiance():
    # halfdiff term 0 is 1/pi: coefficient = albedo; uniform radiance L gives I = a L exactly
    # up to the lat-long midpoint quadrature of the cosine lobe (error ~ (pi/H)^2)
    h = 64
    env = Environment(np.full((h, 2 * h, 3), 2.0))
    rng = np.random.default_rng(2)
    n = random_normals(rng, 40)
    A = assemble(make_basis("halfdiff", n_theta_h=4), n, None, env)
    np.testing.assert_allclose(A[:, :, 0] * 0.5, 0.5 * 2.0, rtol=(np.pi / h) ** 2)


def test_pixel_subsampling_picks_rows():
    rng = np.random.default_rng(3)
    env = Environment(rng.random((6, 12, 3)))
    n = random_normals(rng, 30)
    basis = make_basis("paper", n_bands=3, n_cosines=2)
    full = assemble(basis, n, None, env)
    idx = select_pixels(30, 10, rng=7)
    assert len(np.unique(idx)) == 10
    np.testing.assert_array_equal(assemble(basis, n, None, env, pixels=10, rng=7), full[:, idx])
    np.testing.assert_array_equal(assemble(basis, n, None, env, pixels=idx), full[:, idx])


def test_bad_inputs():
    env = Environment(np.ones((4, 8, 3)))
    basis = make_basis("paper", n_bands=2, n_cosines=2)
    with pytest.raises(InputError, match="normals: shape"):
        assemble(basis, np.ones((5, 2)), None, env)
    with pytest.raises(InputError, match=r"length < 0\.5"):
        assemble(basis, np.zeros((5, 3)), None, env)
    with pytest.raises(InputError, match="views: shape"):
        assemble(basis, np.eye(3), np.ones((2, 3)), env)
    with pytest.raises(ConfigError, match="float32 or float64"):
        assemble(basis, np.eye(3), None, env, dtype=np.int32)
    with pytest.raises(ConfigError, match=r"indices must lie in \[0, 2\]"):
        assemble(basis, np.eye(3), None, env, pixels=np.array([5]))


def test_thread_count_from_environment(monkeypatch):
    rng = np.random.default_rng(3)
    env = Environment(rng.random((8, 16, 3)))
    n = random_normals(rng, 40)
    basis = make_basis("halfdiff")
    monkeypatch.setenv("RIG_NUM_THREADS", "1")
    one = assemble(basis, n, None, env, chunk_pixels=7)
    monkeypatch.setenv("RIG_NUM_THREADS", "3")
    np.testing.assert_array_equal(assemble(basis, n, None, env, chunk_pixels=7), one)
    monkeypatch.setenv("RIG_NUM_THREADS", "two")
    with pytest.raises(ConfigError, match="RIG_NUM_THREADS='two'"):
        assemble(basis, n, None, env)


@pytest.mark.parametrize(("name", "params"), BASES[:2] + BASES[5:6])
def test_near_lights_are_each_pixels_own_point_lights(name, params):
    """Near field: a pixel's row is the distant-light row of that pixel's own directions and
    1/r^2 irradiances (built here independently, one pixel at a time)."""
    rng = np.random.default_rng(3)
    n = random_normals(rng, 12)
    pts = 0.09 * n  # a sphere of 9 cm at the origin
    v = random_normals(rng, 12)
    pos = 1.0 * random_normals(rng, 4)  # LEDs on a 1 m dome
    e_ref = rng.uniform(0.5, 2.0, (4, 3))
    near = NearLights(pos, e_ref, np.zeros(3))
    basis = make_basis(name, **params)
    fast = assemble(basis, n, v, near, points=pts, chunk_pixels=5)
    for p in range(12):
        to = pos - pts[p]
        r2 = np.sum(to**2, axis=1)
        own = PointLights(to, e_ref * (1.0 / r2)[:, None])  # |pos - ref|^2 = 1
        row = assemble_direct(basis, n[p : p + 1], v[p : p + 1], own)
        np.testing.assert_allclose(fast[:, p : p + 1], row, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(
        assemble_direct(basis, n, v, near, points=pts), fast, rtol=1e-10, atol=1e-12
    )
    # and it differs from the distant approximation by the falloff (1.2x across 9 cm at 1 m)
    distant = assemble(basis, n, v, near.distant())
    assert np.max(np.abs(fast - distant)) > 0.05 * np.max(np.abs(distant))
    with pytest.raises(InputError, match=r"surface points of the pixels \(P, 3\) are needed"):
        assemble(basis, n, v, near)
