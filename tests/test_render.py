"""The forward renderer against closed forms (DESIGN.md section 2 image formation), and the
synthetic environments it is used with."""

import dataclasses

import numpy as np
import pytest

from reconstruct import (
    BlinnPhong,
    CookTorrance,
    Environment,
    Lambert,
    PointLights,
    Ward,
    latlong_directions,
    latlong_solid_angles,
    render,
    render_sphere_normals,
)
from rig.errors import ConfigError, InputError
from sim.environments import PRESETS, direction, features, make_environment, sun_power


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


def test_point_lights_irradiance_shapes():
    d = np.array([[0.0, 0.0, 1.0], [0.0, 0.6, 0.8]])
    grey = PointLights(d, 2.0)  # one number: the same grey irradiance for every light
    np.testing.assert_array_equal(grey.irradiance, np.full((2, 3), 2.0))
    np.testing.assert_array_equal(PointLights(d, [1.0, 3.0]).irradiance, [[1.0] * 3, [3.0] * 3])
    with pytest.raises(InputError, match="do not match"):
        PointLights(d, np.ones((3, 3)))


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
    with pytest.raises(InputError, match="expected an Environment, PointLights or NearLights"):
        render(Lambert(), np.ones((4, 3)), np.ones((4, 8, 3)))
    with pytest.raises(InputError, match="dtype float16"):
        render(Lambert(), np.ones((4, 3)), env, dtype=np.float16)
    bad = np.ones((4, 3))
    bad[2, 1] = np.nan
    with pytest.raises(InputError, match="normals contain NaN"):
        render(Lambert(), bad, env)
    with pytest.raises(InputError, match="views contain NaN"):
        render(Lambert(), np.ones((4, 3)), env, views=bad)
    with pytest.raises(InputError, match="size=0"):
        render_sphere_normals(0)


# --- synthetic environments (sim/environments.py) -------------------------------------------
def test_environment_presets_build_and_are_seeded():
    for name in PRESETS:
        a = make_environment(name, height=32, seed=1)
        assert a.radiance.shape == (32, 64, 3)
        assert np.all(a.radiance >= 0) and np.all(np.isfinite(a.radiance))
        np.testing.assert_array_equal(a.radiance, make_environment(name, 32, seed=1).radiance)
        assert not np.array_equal(a.radiance, make_environment(name, 32, seed=2).radiance)
    with pytest.raises(ConfigError, match=r"'beach' is not known; valid: sunny, sunset"):
        make_environment("beach")
    with pytest.raises(ConfigError, match=r"height=3"):
        make_environment("sunny", height=3)


@pytest.mark.parametrize("name", ["sunny", "sunset"])
def test_sun_power_is_exact_at_every_height_and_located(name):
    preset = PRESETS[name]
    no_sun = dataclasses.replace(preset, sun=dataclasses.replace(preset.sun, irradiance=(0, 0, 0)))
    feat = features(name, seed=0)
    for h in (4, 16, 64, 128, 256):
        env = make_environment(name, h)
        sun = env.power() - make_environment(no_sun, h).power()
        np.testing.assert_allclose(sun, sun_power(name), rtol=1e-12)
        # the sun's texels are centred on the sun direction: to 1/4 texel once the disc spans
        # several texels, else within the half-diagonal of the one texel that holds it
        sun_rad = (env.radiance - make_environment(no_sun, h).radiance).reshape(-1, 3)[:, 0]
        centre = (sun_rad * env.solid_angles) @ env.directions
        ang = np.arccos(np.clip(centre @ feat.sun / np.linalg.norm(centre), -1, 1))
        assert ang < (0.25 if h >= 64 else 0.75) * np.pi / h
    # a coarse resampling keeps the sun's energy (energy-preserving resampling)
    fine = make_environment(name, 64)
    np.testing.assert_allclose(fine.downsample(16).power(), fine.power(), rtol=1e-12)


def test_features_are_where_the_blobs_and_softboxes_are():
    for name in ("overcast", "studio"):
        env = make_environment(name, 128, seed=3)
        feat = features(name, seed=3)
        assert (feat.sun is None) and feat.blobs.shape == (PRESETS[name].n_blobs, 3)
        for c in [*feat.blobs, *feat.softboxes]:
            side = np.cross(c, [0.0, 1.0, 0.0])
            side /= np.linalg.norm(side)
            away = np.cos(0.6) * c + np.sin(0.6) * side  # 34 deg away, same elevation
            assert env.lookup(c).sum() > env.lookup(away).sum()
    assert features("sunny").sun @ direction(45.0, 35.0) == pytest.approx(1.0)
    np.testing.assert_allclose(direction(0.0, 90.0), [1.0, 0.0, 0.0], atol=1e-16)


def test_lambert_top_under_cie_overcast_closed_form():
    # CIE overcast L = Lz (1 + 2 sin e) / 3: irradiance on an up-facing surface is
    # 2 pi Lz / 3 (1/2 + 2/3) = 7 pi Lz / 9, so a Lambertian pixel facing up shows albedo 7 Lz / 9.
    # Tolerance: the lat-long quadrature bound (pi / H)^2; the 1-deg soft horizon changes the
    # result by < 1e-4 relative.
    p = dataclasses.replace(PRESETS["overcast"], n_blobs=0)
    h = 128
    env = make_environment(p, h)
    up = np.array([[0.0, 1.0, 0.0]])
    lz = np.asarray(p.zenith)
    img = render(Lambert(0.6), up, env, views=up)
    np.testing.assert_allclose(img[0], 0.6 * 7 / 9 * lz, rtol=(np.pi / h) ** 2)


class _EvalOnly:
    """Any BRDF with only ``eval`` takes the renderer's general path (local frames)."""

    def __init__(self, inner):
        self.inner = inner

    def eval(self, wi, wo):
        return self.inner.eval(wi, wo)


@pytest.mark.parametrize(
    "brdf",
    [
        CookTorrance(0.1, (0.9, 0.5, 0.2), 0.25),
        Ward(0.2, 0.3, 0.2),
        BlinnPhong(0.1, 0.5, 30.0),
    ],
    ids=lambda b: type(b).__name__,
)
def test_general_path_equals_separable_terms_path(brdf):
    rng = np.random.default_rng(4)
    env = Environment(rng.random((8, 16, 3)))
    n = render_sphere_normals(10)
    views = rng.normal(size=n.shape) * 0.3 + [0.0, 0.0, 1.0]
    views /= np.linalg.norm(views, axis=-1, keepdims=True)
    for v in (None, views):
        np.testing.assert_allclose(
            render(_EvalOnly(brdf), n, env, v, chunk_pixels=13),
            render(brdf, n, env, v),
            rtol=1e-12,
            atol=1e-15,
        )


@pytest.mark.parametrize("general", [False, True], ids=["terms", "general"])
def test_working_memory_does_not_grow_with_the_image(general):
    # Beyond the per-pixel arrays (normals copy, lengths, indices, output: at most 12 float64
    # per pixel), the renderer's blocks have a fixed size, so the traced peak may grow by at
    # most 12 x 8 bytes per added pixel.
    import tracemalloc

    env = Environment(np.random.default_rng(0).random((8, 16, 3)))
    ct = CookTorrance(0.1, 0.04, 0.3)
    brdf = _EvalOnly(ct) if general else ct
    peaks = []
    for npix in (8_000, 24_000):
        n = np.random.default_rng(1).normal(size=(npix, 3))
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        tracemalloc.start()
        render(brdf, n, env)
        peaks.append(tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
    assert peaks[1] - peaks[0] <= 12 * 8 * 16_000


def test_near_lights_lambertian_is_the_inverse_square_closed_form():
    """A Lambertian sphere of 9 cm under two LEDs on a 1 m dome: every pixel reads
    a / pi sum_k E_k |p_k - ref|^2 / |p_k - x|^2 max(0, n . (p_k - x) / |p_k - x|)."""
    from reconstruct.envmap import NearLights

    n = render_sphere_normals(24)
    pts = 0.09 * n
    pos = np.array([[0.3, 0.5, 0.81], [-0.7, 0.2, 0.68]])
    e_ref = np.array([[1.0, 0.8, 0.6], [0.5, 0.5, 2.0]])
    albedo = np.array([0.5, 0.3, 0.2])
    out = render(Lambert(albedo), n, NearLights(pos, e_ref, np.zeros(3)), points=pts)
    inside = _inside(n)
    x = pts[inside]
    expected = np.zeros((x.shape[0], 3))
    for p, e in zip(pos, e_ref, strict=True):
        to = p - x
        r = np.linalg.norm(to, axis=1)
        cos = np.clip(np.sum(n[inside] * to, axis=1) / r, 0.0, None)
        expected += (albedo / np.pi) * e * (np.sum(p**2) / r**2 * cos)[:, None]
    np.testing.assert_allclose(out[inside], expected, rtol=1e-12)
    assert np.all(out[~inside] == 0)
    # the falloff matters: the distant approximation is off by up to ~20% on this sphere
    far = render(Lambert(albedo), n, NearLights(pos, e_ref, np.zeros(3)).distant())
    lit = expected > 0.05 * expected.max()
    assert np.max(np.abs(far[inside][lit] / expected[lit] - 1)) > 0.1
    with pytest.raises(InputError, match="near lights need the surface points"):
        render(Lambert(albedo), n, NearLights(pos, e_ref, np.zeros(3)))
