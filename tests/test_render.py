"""The forward renderer against closed forms (DESIGN.md section 2 image formation)."""

import numpy as np
import pytest

from reconstruct import (
    CookTorrance,
    Environment,
    Lambert,
    PointLights,
    latlong_directions,
    latlong_solid_angles,
    render,
    render_sphere_normals,
)
from rig.errors import InputError


def _inside(n):
    return np.linalg.norm(n, axis=-1) >= 0.5


def test_sphere_normals_orientation():
    n = render_sphere_normals(8)
    assert n.shape == (8, 8, 3)
    ins = _inside(n)
    np.testing.assert_allclose(np.linalg.norm(n[ins], axis=-1), 1.0, rtol=1e-14)
    assert not ins[0, 0] and ins[3, 3] and ins[4, 4]
    # row 0 is the top (+Y), column 0 the left (-X), all normals face the camera at +Z
    assert n[0, 3, 1] > 0.8 and n[7, 3, 1] < -0.8
    assert n[3, 0, 0] < -0.8 and n[3, 7, 0] > 0.8
    assert np.all(n[ins][:, 2] > 0)
    # pixel-centre convention: (i, j) -> x = -1 + (j + 0.5) 2/size, y = 1 - (i + 0.5) 2/size
    np.testing.assert_allclose(n[2, 5, :2], [-1 + 5.5 / 4, 1 - 2.5 / 4])


@pytest.mark.parametrize("h", [16, 32, 64])
def test_lambert_sphere_under_uniform_environment(h):
    # closed form: I = albedo x radiance for every normal. The lat-long midpoint quadrature
    # errs only where the horizon cuts texels; that error is second order in the texel size,
    # bounded by (pi / H)^2 (measured ~1 / H^2).
    albedo, radiance = np.array([0.2, 0.5, 0.9]), np.array([2.0, 1.0, 3.0])
    n = render_sphere_normals(24)
    env = Environment(np.broadcast_to(radiance, (h, 2 * h, 3)).copy())
    img = render(Lambert(albedo), n, env, chunk_pixels=100)
    ins = _inside(n)
    np.testing.assert_allclose(
        img[ins], np.tile(albedo * radiance, (ins.sum(), 1)), rtol=(np.pi / h) ** 2
    )
    assert np.all(img[~ins] == 0)


def test_uniform_environment_error_converges_second_order():
    n = render_sphere_normals(16)
    ins = _inside(n)
    errs = []
    for h in (16, 32, 64):
        img = render(Lambert(1.0), n, Environment(np.ones((h, 2 * h, 3))))
        errs.append(np.abs(img[ins] - 1).mean())
    assert errs[1] < errs[0] / 3 and errs[2] < errs[1] / 3


def test_single_bright_texel_is_albedo_over_pi_power_cosine():
    h = 16
    rad = np.zeros((h, 2 * h, 3))
    i, j = 5, 11
    rad[i, j] = [100.0, 50.0, 20.0]
    env = Environment(rad)
    d = latlong_directions(h, 2 * h)[i, j]
    power = rad[i, j] * latlong_solid_angles(h, 2 * h)[i, j]
    np.testing.assert_allclose(env.power(), power, rtol=1e-14)
    n = render_sphere_normals(20)
    img = render(Lambert(0.6), n, env)
    expect = 0.6 / np.pi * power * np.clip(n @ d, 0, None)[..., None]
    expect[~_inside(n)] = 0
    np.testing.assert_allclose(img, expect, rtol=1e-12, atol=1e-15)
    assert np.sum(img[..., 0] > 0) > 50  # the lit side really is lit


def test_point_lights_and_flat_normals():
    d = np.array([[0.3, 0.4, 0.866], [-0.5, 0.0, 0.5]])
    e = np.array([[2.0, 2.0, 2.0], [1.0, 0.5, 0.25]])
    lights = PointLights(d, e)
    rng = np.random.default_rng(0)
    n = rng.normal(size=(300, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    n[:10] *= 0.3  # outside the mask
    img = render(Lambert((0.5, 0.25, 1.0)), n, lights)
    unit = lights.directions
    cos = np.clip(n @ unit.T, 0, None)
    expect = np.array([0.5, 0.25, 1.0]) / np.pi * (cos @ e)
    expect[:10] = 0
    expect[n[:, 2] <= 0] = 0  # facing away from the camera at +Z: wo below the horizon
    np.testing.assert_allclose(img, expect, rtol=1e-12, atol=1e-15)


def test_views_and_specular_peak():
    # a mirror-like lobe peaks where the light reflects into the view: for light at +Z and the
    # orthographic view (0,0,1) that is the sphere centre; with per-pixel views equal to
    # (0,0,1) the result must be identical, and with views (1,0,0)-ish it moves.
    n = render_sphere_normals(33)
    lights = PointLights(np.array([[0.0, 0.0, 1.0]]), np.array([[1.0, 1.0, 1.0]]))
    ct = CookTorrance(0.0, 1.0, 0.05, "none")
    a = render(ct, n, lights)
    b = render(ct, n, lights, views=np.broadcast_to([0.0, 0.0, 1.0], n.shape))
    c = render(ct, n, lights, views=np.array([0.0, 0.0, 1.0]))
    np.testing.assert_allclose(a, b, rtol=1e-14)
    np.testing.assert_allclose(a, c, rtol=1e-14)
    assert np.unravel_index(np.argmax(a[..., 0]), a.shape[:2]) == (16, 16)
    v = np.array([np.sin(0.6), 0.0, np.cos(0.6)])
    m = render(ct, n, lights, views=v)
    i, j = np.unravel_index(np.argmax(m[..., 0]), m.shape[:2])
    # the peak normal is the half vector of (0,0,1) and v: x = sin(0.3)
    assert n[i, j, 0] == pytest.approx(np.sin(0.3), abs=2 / 33)


def test_chunking_float32_and_progress_do_not_change_the_image():
    rng = np.random.default_rng(1)
    env = Environment(rng.random((8, 16, 3)))
    n = render_sphere_normals(12)
    ct = CookTorrance(0.2, (0.9, 0.5, 0.2), 0.3)
    ref = render(ct, n, env)
    seen = []
    np.testing.assert_allclose(
        render(ct, n, env, chunk_pixels=7, progress=seen.append), ref, rtol=1e-13, atol=1e-16
    )
    assert sum(seen) == _inside(n).sum()
    f32 = render(ct, n, env, dtype=np.float32)
    assert f32.dtype == np.float32
    np.testing.assert_allclose(f32, ref, rtol=1e-4, atol=1e-6)


def test_single_channel_lighting_and_black_map():
    n = render_sphere_normals(6)
    img = render(Lambert(0.5), n, Environment(np.ones((8, 16))))
    assert img.shape == (6, 6, 3)
    np.testing.assert_allclose(img[_inside(n)], 0.5, rtol=(np.pi / 8) ** 2)
    assert np.all(render(Lambert(0.5), n, Environment(np.zeros((8, 16, 3)))) == 0)


def test_bad_inputs():
    env = Environment(np.ones((4, 8, 3)))
    with pytest.raises(InputError, match=r"normals have shape \(4, 2\)"):
        render(Lambert(), np.ones((4, 2)), env)
    with pytest.raises(InputError, match=r"views have shape \(3, 3\)"):
        render(Lambert(), np.ones((4, 3)), env, views=np.ones((3, 3)))
    with pytest.raises(InputError, match="expected an Environment or PointLights"):
        render(Lambert(), np.ones((4, 3)), np.ones((4, 8, 3)))
    with pytest.raises(InputError, match="dtype float16"):
        render(Lambert(), np.ones((4, 3)), env, dtype=np.float16)
    with pytest.raises(InputError, match="size=0"):
        render_sphere_normals(0)
