"""Camera RGB to linear sRGB / ACEScg from the DNG colour tags (checked on the simulated sensor)."""

import colour
import numpy as np
import pytest

from capture import camera_to_rgb, camera_to_xyz_matrix
from rig.errors import ConfigError, InputError
from sim.sensor import SensorModel

SENSOR = SensorModel()
RGB = np.random.default_rng(3).uniform(0.0, 2.0, (50, 3))  # linear sRGB radiance


def test_camera_rgb_back_to_linear_srgb():
    cam = RGB @ SENSOR.camera_from_srgb.T  # what the simulated sensor sees
    out = camera_to_rgb(cam, SENSOR.color_matrix, SENSOR.as_shot_neutral, "sRGB")
    # colour-science's published sRGB RGB->XYZ and XYZ->RGB matrices are inverses to 4e-5 only
    # (NOTES.md measured 2e-4 against ground truth)
    np.testing.assert_allclose(out, RGB, rtol=0, atol=2e-4)


def test_acescg_matches_colour_science_rgb_to_rgb():
    cam = RGB @ SENSOR.camera_from_srgb.T
    out = camera_to_rgb(cam, SENSOR.color_matrix, SENSOR.as_shot_neutral, "ACEScg")
    ref = colour.RGB_to_RGB(RGB, "sRGB", "ACEScg", chromatic_adaptation_transform="Bradford")
    np.testing.assert_allclose(out, ref, rtol=0, atol=2e-4)  # as above
    white = camera_to_rgb(SENSOR.as_shot_neutral, SENSOR.color_matrix, SENSOR.as_shot_neutral)
    np.testing.assert_allclose(white, [1, 1, 1], atol=2e-4)  # D65 white -> ACES white, Y = 1


def test_neutral_has_unit_luminance():
    m = camera_to_xyz_matrix(SENSOR.color_matrix, SENSOR.as_shot_neutral * 0.3)
    assert (m @ (SENSOR.as_shot_neutral * 0.3))[1] == pytest.approx(1.0)


def test_camera_space_is_identity_and_errors():
    assert np.array_equal(camera_to_rgb(RGB, np.eye(3), np.ones(3), "camera"), RGB.astype("f4"))
    with pytest.raises(ConfigError, match="colour space 'XYZ' is unknown; valid: ACEScg, sRGB"):
        camera_to_rgb(RGB, np.eye(3), np.ones(3), "XYZ")
    with pytest.raises(InputError, match="singular"):
        camera_to_xyz_matrix(np.zeros((3, 3)), np.ones(3))


@pytest.mark.parametrize("space", ["ACEScg", "sRGB"])
def test_one_matrix_equals_colour_sciences_per_pixel_chain(space):
    cam = np.random.default_rng(5).uniform(0.0, 3.0, (4, 7, 3))
    out = camera_to_rgb(cam, SENSOR.color_matrix, SENSOR.as_shot_neutral, space)
    xyz = cam @ camera_to_xyz_matrix(SENSOR.color_matrix, SENSOR.as_shot_neutral).T
    d65 = colour.CCS_ILLUMINANTS["CIE 1931 2 Degree Standard Observer"]["D65"]
    ref = colour.XYZ_to_RGB(xyz, space, illuminant=d65, chromatic_adaptation_transform="Bradford")
    assert out.shape == cam.shape and out.dtype == np.float32
    np.testing.assert_allclose(out, ref, rtol=1e-6, atol=1e-7)  # float32 output
