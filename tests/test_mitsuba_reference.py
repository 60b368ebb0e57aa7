"""Our renderer and BRDFs against Mitsuba 3 (scalar_rgb), the independent reference."""

import sys

import numpy as np
import pytest

from reconstruct import (
    BlinnPhong,
    CookTorrance,
    Environment,
    Lambert,
    latlong_directions,
    render,
)
from rig.errors import ConfigError, RigError
from sim.environments import make_environment
from sim.mitsuba import mitsuba_bsdf_for, mitsuba_eval, render_sphere_mitsuba

# Mitsuba's scalar_rgb variant evaluates in float32: ~1e-7 relative per operation
FLOAT32_TOL = 1e-5


def _dirs(n, seed):
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    v[:, 2] = np.abs(v[:, 2]) + 0.02
    return v / np.linalg.norm(v, axis=1, keepdims=True)


@pytest.mark.parametrize(
    "model",
    [
        Lambert((0.2, 0.5, 0.8)),
        CookTorrance(0.0, (0.9, 0.6, 0.3), 0.3, "none"),
        CookTorrance(0.0, (0.95, 0.9, 0.8), 0.08, "none"),
        CookTorrance((0.2, 0.1, 0.05), (0.4, 0.5, 0.3), 0.15, "none"),
        CookTorrance((0.6, 0.3, 0.1), (0.35, 0.4, 0.2), 0.2, "none"),
    ],
    ids=["lambert", "ggx-0.3", "ggx-0.08", "diffuse+ggx", "bright-diffuse+ggx"],
)
def test_brdf_values_equal_mitsuba(model):
    wi, wo = _dirs(300, 1), _dirs(300, 2)
    np.testing.assert_allclose(
        model.eval(wi, wo), mitsuba_eval(mitsuba_bsdf_for(model), wi, wo), rtol=FLOAT32_TOL
    )


def test_bsdf_mapping_refuses_models_without_an_equivalent():
    with pytest.raises(ConfigError, match="no exact Mitsuba equivalent"):
        mitsuba_bsdf_for(BlinnPhong())
    with pytest.raises(ConfigError, match="no exact Mitsuba equivalent"):
        mitsuba_bsdf_for(CookTorrance(fresnel="schlick"))
    with pytest.raises(ConfigError, match=r"max\(diffuse\) \+ max\(specular\) = 1.3 > 1"):
        mitsuba_bsdf_for(CookTorrance(0.5, 0.8, 0.2, "none"))


def test_missing_mitsuba_is_a_clear_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "mitsuba", None)  # makes `import mitsuba` fail
    with pytest.raises(RigError, match=r"needs the 'mitsuba' package .*pip install"):
        render_sphere_mitsuba(mitsuba_bsdf_for(Lambert()), _smooth_environment(4), size=4, spp=1)


def _centroid(img):
    w = img[..., 0]
    rows, cols = np.indices(w.shape)
    return np.array([(w * rows).sum(), (w * cols).sum()]) / w.sum()


@pytest.mark.parametrize(
    ("row", "col", "where"),
    [(7, 8, "right"), (7, 24, "left"), (2, 16, "top"), (7, 16, "centre")],
)
def test_envmap_orientation_matches_ours(row, col, where):
    # one bright texel of a 16 x 32 map: col 8 (u ~ 0.27) is +X, col 24 is -X, row 2 is up,
    # col 16 (u ~ 0.52) faces the camera. Mitsuba lights the same side of the sphere as we do.
    h, size = 16, 32
    rad = np.zeros((h, 2 * h, 3))
    rad[row, col] = 500.0
    env = Environment(rad)
    img, n = render_sphere_mitsuba(mitsuba_bsdf_for(Lambert(0.5)), env, size=size, spp=32)
    ours = render(Lambert(0.5), n, env)
    cm, co = _centroid(img), _centroid(ours)
    mid = (size - 1) / 2
    side = {"right": (0, +1), "left": (0, -1), "top": (-1, 0), "centre": (0, 0)}[where]
    for axis in (0, 1):
        if side[axis]:
            assert np.sign(cm[axis] - mid) == side[axis] and abs(cm[axis] - mid) > 3
        else:
            assert abs(cm[axis] - mid) < 2
    # Mitsuba interpolates the texel bilinearly, we integrate it as a constant: same place
    # to within a pixel or two
    assert np.linalg.norm(cm - co) < 2.0


def _smooth_environment(h):
    d = latlong_directions(h, 2 * h)
    lobe = np.exp(6.0 * (d @ np.array([0.6, 0.5, 0.62]) - 1.0))[..., None]
    rad = (
        0.5
        + 0.3 * d[..., 1:2] * np.array([1.0, 0.8, 0.5])
        + 0.2 * d[..., 0:1] * np.array([0.2, 0.5, 1.0])
        + 2.0 * lobe * np.array([1.0, 0.7, 0.4])
    )
    return Environment(rad)


def _compare_within_noise(model, size, spp, env=None, upsample=1):
    """Render with Mitsuba at two seeds, ours once; check agreement within Mitsuba's noise.

    Noise is estimated from the renders themselves: for independent seeds, E[(m0 - m1)^2] =
    2 s^2 per pixel, and the mean of the two has variance s^2 / 2 = E[(m0 - m1)^2] / 4.
    1. Mean square of (mean - ours) over interior pixels <= 1.5 x that noise variance (it is
       1 + bias^2 / noise in expectation; the 0.5 margin is > 5 standard deviations of the
       ratio at these pixel counts and allows a per-pixel bias of up to 0.7 noise sigma).
    2. The average difference over the interior (the bias) within 4 standard errors.
    Pixels at the silhouette (partly covered in Mitsuba's box filter) are excluded. The known
    systematic difference (Mitsuba interpolates the map bilinearly, we integrate texels as
    constants) is ~0.1-0.2% at a 64 x 128 map, below the standard error used here.
    """
    env = _smooth_environment(64) if env is None else env
    bsdf = mitsuba_bsdf_for(model)
    m0, n = render_sphere_mitsuba(bsdf, env, size=size, spp=spp, seed=0, upsample=upsample)
    m1, _ = render_sphere_mitsuba(bsdf, env, size=size, spp=spp, seed=1, upsample=upsample)
    ours = render(model, n, env)
    c = -1 + (np.arange(size) + 0.5) * 2 / size
    x, y = np.meshgrid(c, -c)
    interior = np.sqrt(x * x + y * y) < 1 - 2.0 / size
    mean = 0.5 * (m0 + m1)[interior]
    ref = ours[interior]
    noise_var = np.mean((m0 - m1)[interior] ** 2, axis=0) / 4
    mse = np.mean((mean - ref) ** 2, axis=0)
    assert np.all(mse <= 1.5 * noise_var), (mse, noise_var)
    bias = np.mean(mean - ref, axis=0)
    se = np.sqrt(noise_var / interior.sum())
    assert np.all(np.abs(bias) <= 4 * se), (bias, se)
    # and the comparison is not vacuous: the image is lit and the noise is a few percent
    assert np.all(ref.mean(axis=0) > 0.1)
    assert np.all(np.sqrt(noise_var) < 0.1 * ref.mean(axis=0))


def test_diffuse_sphere_matches_mitsuba():
    _compare_within_noise(Lambert((0.7, 0.5, 0.3)), size=32, spp=64)


@pytest.mark.slow
@pytest.mark.parametrize("roughness", [0.3, 0.12])
def test_rough_conductor_sphere_matches_mitsuba(roughness):
    _compare_within_noise(CookTorrance(0.0, (0.9, 0.7, 0.5), roughness, "none"), size=48, spp=64)


@pytest.mark.slow
def test_sunny_environment_matches_mitsuba_with_replicated_texels():
    # a 2-deg sun on a 64 x 128 map: Mitsuba's bilinear interpolation would blur the sun over
    # ~3 texels; replicating each texel 4 x 4 gives Mitsuba the piecewise-constant map we
    # integrate, and the renders agree within its noise
    env = make_environment("sunny", 64)
    _compare_within_noise(
        CookTorrance(0.0, (0.95, 0.7, 0.4), 0.3, "none"), size=48, spp=128, env=env, upsample=4
    )
