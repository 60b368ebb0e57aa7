"""The simulated sensor against its own noise model (photon transfer) and colour definition."""

from __future__ import annotations

import numpy as np
import pytest

from rig.errors import ConfigError, InputError
from sim.sensor import SensorModel, srgb_to_xyz_matrix

# Sample-variance estimates from n values have a relative standard error of sqrt(2 / n); the
# tests compare at 5 standard errors so a correct model fails with probability < 1e-6.
N_SIGMA = 5.0


def _channel(mosaic: np.ndarray, dy: int, dx: int) -> np.ndarray:
    return mosaic[dy::2, dx::2].astype(float).ravel()


def test_photon_transfer_mean_and_variance_follow_the_model():
    s = SensorModel()
    rng = np.random.default_rng(1)
    radiance = np.full((256, 256, 3), 0.01)  # neutral grey, linear sRGB
    for exposure in (0.002, 0.01, 0.05):
        raw = s.expose_to_raw(radiance, exposure, rng)
        expected = s.expected_dn(radiance, exposure)
        for dy, dx in ((0, 0), (0, 1), (1, 1)):  # R, G, B sites
            x = _channel(raw, dy, dx)
            mu = float(expected[dy, dx])
            var = float(s.dn_variance(mu))
            n = x.size
            assert abs(x.mean() - mu) < N_SIGMA * np.sqrt(var / n)
            assert abs(x.var(ddof=1) / var - 1.0) < N_SIGMA * np.sqrt(2.0 / n)


def test_mean_scales_linearly_with_exposure_and_radiance_to_electrons_scale():
    s = SensorModel()
    rad = np.full((4, 4, 3), 0.02)
    e1 = s.mean_electrons(rad, 0.01)
    e2 = s.mean_electrons(rad, 0.04)
    np.testing.assert_allclose(e2, 4.0 * e1, rtol=1e-12)
    # D65 white maps to camera RGB with max 1 in green: electrons = scale * t * L there
    assert e1[0, 1] == pytest.approx(s.electrons_per_unit * 0.01 * 0.02, rel=1e-3)


def test_neutral_radiance_gives_the_as_shot_neutral_ratios():
    s = SensorModel()
    e = s.mean_electrons(np.full((2, 2, 3), 0.5), 1e-3)
    rgb = np.array([e[0, 0], e[0, 1], e[1, 1]])
    np.testing.assert_allclose(rgb / rgb.max(), s.as_shot_neutral, rtol=1e-9)
    m = np.asarray(s.color_matrix)
    assert not np.allclose(m / np.abs(m).max(), np.eye(3), atol=0.1)  # a real, non-identity CCM
    np.testing.assert_allclose(s.camera_from_srgb, m @ srgb_to_xyz_matrix())


def test_saturation_clips_at_the_white_level_and_dark_frame_sits_on_black():
    s = SensorModel()
    rng = np.random.default_rng(2)
    bright = s.expose_to_raw(np.full((64, 64, 3), 100.0), 0.1, rng)
    assert np.all(bright == s.white_level)
    dark = s.expose_to_raw(np.zeros((128, 128, 3)), 0.1, rng).astype(float)
    read_var = (s.gain * s.read_noise_e) ** 2 + 1.0 / 12.0
    assert abs(dark.mean() - s.black_level) < N_SIGMA * np.sqrt(read_var / dark.size)
    assert abs(dark.var() / read_var - 1.0) < N_SIGMA * np.sqrt(2.0 / dark.size)


def test_cfa_is_rggb():
    ch = SensorModel().cfa_channels(4, 6)
    assert ch[0, 0] == 0 and ch[0, 1] == 1 and ch[1, 0] == 1 and ch[1, 1] == 2
    assert np.array_equal(ch[2:4, 2:4], ch[0:2, 0:2])


def test_seeded_rng_reproduces_the_mosaic_exactly():
    s = SensorModel()
    rad = np.random.default_rng(0).uniform(0, 0.05, (32, 32, 3))
    a = s.expose_to_raw(rad, 0.01, np.random.default_rng(7))
    b = s.expose_to_raw(rad, 0.01, np.random.default_rng(7))
    c = s.expose_to_raw(rad, 0.01, np.random.default_rng(8))
    assert np.array_equal(a, b) and not np.array_equal(a, c)


@pytest.mark.parametrize(
    "kwargs, word",
    [
        ({"black_level": 20000}, "black_level"),
        ({"gain": 0.0}, "gain"),
        ({"read_noise_e": -1.0}, "read_noise_e"),
        ({"color_matrix": ((1, 0, 0), (0, 1, 0), (0, 0, 0))}, "color_matrix"),
    ],
)
def test_bad_sensor_parameters_are_named(kwargs, word):
    with pytest.raises(ConfigError, match=word):
        SensorModel(**kwargs)


def test_bad_radiance_and_exposure_are_refused():
    s = SensorModel()
    rng = np.random.default_rng(0)
    with pytest.raises(InputError, match="odd size"):
        s.expose_to_raw(np.zeros((3, 4, 3)), 0.01, rng)
    with pytest.raises(InputError, match=r"\(H, W, 3\)"):
        s.expose_to_raw(np.zeros((4, 4)), 0.01, rng)
    with pytest.raises(ConfigError, match="exposure"):
        s.expose_to_raw(np.zeros((4, 4, 3)), -1.0, rng)


def test_each_site_records_its_cfa_channel_of_the_camera_rgb():
    s = SensorModel()
    rad = np.random.default_rng(4).uniform(-0.01, 0.5, (6, 8, 3))  # negatives clip to 0
    e = s.mean_electrons(rad, 0.02)
    cam = rad @ s.camera_from_srgb.T  # every channel everywhere, then the site's channel
    ch = s.cfa_channels(6, 8)
    ref = np.clip(np.take_along_axis(cam, ch[..., None], axis=2)[..., 0], 0.0, None)
    np.testing.assert_allclose(e, ref * s.electrons_per_unit * 0.02, rtol=1e-12, atol=1e-9)
    assert ch[0, 0] == 0 and ch[0, 1] == 1 and ch[1, 0] == 1 and ch[1, 1] == 2  # RGGB


def test_srgb_matrix_is_colour_sciences():
    import colour

    m = np.array(colour.RGB_COLOURSPACES["sRGB"].matrix_RGB_to_XYZ, dtype=float)
    assert np.array_equal(srgb_to_xyz_matrix(), m)
