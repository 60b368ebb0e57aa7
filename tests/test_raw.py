"""Raw decoding against the simulated sensor's known values (black, white, colour tags)."""

import numpy as np
import pytest

from capture import mosaic_to_linear, read_dng_tags, read_raw
from capture.raw import read_mosaic
from rig.errors import ConfigError, InputError
from sim.dng import write_dng
from sim.sensor import SensorModel

SENSOR = SensorModel()
H, W = 48, 64


def _radiance():
    y, x = np.mgrid[0:H, 0:W] / np.array([H, W])[:, None, None]
    return np.stack([0.002 + 0.004 * x, 0.003 + 0.002 * y, 0.001 + 0.003 * x * y], axis=-1)


def _write(path, mosaic, exposure_s=0.004):
    return write_dng(
        path,
        mosaic,
        black_level=SENSOR.black_level,
        white_level=SENSOR.white_level,
        color_matrix=np.asarray(SENSOR.color_matrix),
        as_shot_neutral=SENSOR.as_shot_neutral,
        exposure_s=exposure_s,
        iso=SENSOR.iso,
    )


@pytest.fixture
def frame(tmp_path):
    expected = SENSOR.expected_dn(_radiance(), 0.004)  # noise-free DN, float
    mosaic = np.rint(expected).astype(np.uint16)
    return _write(tmp_path / "f.dng", mosaic), mosaic, expected


def test_dng_tags_are_the_sensor_values(frame):
    tags = read_dng_tags(frame[0])
    assert tags.black_level == (512.0,) and tags.white_level == 16383
    assert tags.cfa_pattern == "RGGB" and (tags.width, tags.height) == (W, H)
    # ColorMatrix1 is stored on a 1/10000 grid; the sensor's matrix is already on it
    np.testing.assert_allclose(tags.color_matrix1, SENSOR.color_matrix, atol=1e-12)
    np.testing.assert_allclose(tags.as_shot_neutral, SENSOR.as_shot_neutral, atol=1e-9)
    assert tags.exposure_s == 0.004 and tags.iso == 100
    assert tags.calibration_illuminant1 == 21  # D65


def test_native_samples_are_exact_and_within_quantisation_of_the_truth(frame):
    path, mosaic, expected = frame
    img = read_raw(path)
    scale = SENSOR.white_level - SENSOR.black_level
    assert img.rgb.shape == (H, W, 3) and img.rgb.dtype == np.float32
    assert img.white_level == 16383 and img.black_level == (512.0,) * 4
    ch = SENSOR.cfa_channels(H, W)
    native = np.take_along_axis(img.rgb, ch[..., None], axis=2)[..., 0]
    exact = (mosaic.astype(float) - SENSOR.black_level) / scale
    np.testing.assert_allclose(native, exact, rtol=0, atol=1e-6)  # float32 rounding
    truth = (expected - SENSOR.black_level) / scale
    assert np.abs(native - truth).max() <= 0.5 / scale + 1e-6  # rounding to DN only
    assert not img.saturated.any()
    assert img.exposure_s == 0.004


def test_half_size_tiles_are_exact(frame):
    path, mosaic, _ = frame
    img = read_raw(path, method="half")
    scale = SENSOR.white_level - SENSOR.black_level
    m = (mosaic.astype(float) - 512) / scale
    assert img.rgb.shape == (H // 2, W // 2, 3)
    np.testing.assert_allclose(img.rgb[..., 0], m[0::2, 0::2], atol=1e-6)
    np.testing.assert_allclose(img.rgb[..., 1], (m[0::2, 1::2] + m[1::2, 0::2]) / 2, atol=1e-6)
    np.testing.assert_allclose(img.rgb[..., 2], m[1::2, 1::2], atol=1e-6)


def test_interpolated_channels_of_a_flat_field_are_exact(tmp_path):
    rad = np.ones((H, W, 3)) * np.array([0.004, 0.003, 0.002])
    mosaic = np.rint(SENSOR.expected_dn(rad, 0.004)).astype(np.uint16)
    img = read_raw(_write(tmp_path / "flat.dng", mosaic))
    scale = SENSOR.white_level - SENSOR.black_level
    for c, (r0, c0) in enumerate([(0, 0), (0, 1), (1, 1)]):  # an R, a G and a B site
        want = (float(mosaic[r0, c0]) - 512) / scale
        np.testing.assert_allclose(img.rgb[2:-2, 2:-2, c], want, atol=1e-6)


def test_rawpy_route_agrees_with_the_exact_route(frame):
    path, _, _ = frame
    exact = read_raw(path).rgb
    lib = read_raw(path, method="rawpy").rgb
    ch = SENSOR.cfa_channels(H, W)
    a = np.take_along_axis(exact, ch[..., None], axis=2)[4:-4, 4:-4]
    b = np.take_along_axis(lib, ch[..., None], axis=2)[4:-4, 4:-4]
    np.testing.assert_allclose(b, a, atol=1.5 / 65535)  # LibRaw's 16-bit output step


def test_saturation_mask_comes_from_raw_dn(tmp_path):
    mosaic = np.full((H, W), 3000, np.uint16)
    mosaic[20, 30] = SENSOR.white_level
    img = read_raw(_write(tmp_path / "s.dng", mosaic))
    expected = np.zeros((H, W), bool)
    expected[19:22, 29:32] = True  # every pixel whose 3x3 interpolation reads the clipped site
    np.testing.assert_array_equal(img.saturated, expected)
    half = read_raw(tmp_path / "s.dng", method="half")
    assert half.saturated.sum() == 1 and half.saturated[10, 15]


def test_per_site_black_levels_are_subtracted_per_site():
    mosaic = np.tile(np.array([[600, 700], [800, 900]], np.uint16), (8, 8))
    ch = np.tile(np.array([[0, 1], [1, 2]]), (8, 8))
    rgb, _ = mosaic_to_linear(mosaic, ch, np.array([500, 600, 700, 800]), 4500.0, method="half")
    np.testing.assert_allclose(rgb[..., 0], 100 / 4000)  # (600 - 500) / (4500 - 500)
    np.testing.assert_allclose(rgb[..., 2], 100 / 3700)
    full, _ = mosaic_to_linear(mosaic, ch, np.array([500, 600, 700, 800]), 4500.0)
    np.testing.assert_allclose(full[4:-4, 4:-4, 0], 100 / 3700, rtol=1e-6)  # lifted to 800


def test_bad_inputs(tmp_path):
    with pytest.raises(ConfigError, match="demosaic method 'amaze' is unknown"):
        read_raw(tmp_path / "x.dng", method="amaze")
    with pytest.raises(InputError, match="no such raw file"):
        read_raw(tmp_path / "x.dng")
    (tmp_path / "bad.dng").write_bytes(b"II*\0garbage")
    with pytest.raises(InputError, match="rawpy cannot decode it"):
        read_raw(tmp_path / "bad.dng")


def test_read_mosaic_is_the_sensor_data_bit_exactly(frame):
    path, mosaic, _ = frame
    raw = read_mosaic(path)
    np.testing.assert_array_equal(raw.mosaic, mosaic)
    np.testing.assert_array_equal(raw.channels, SENSOR.cfa_channels(H, W))
    assert (raw.black == 512).all() and raw.white == 16383
    x, sat = raw.normalised()
    np.testing.assert_allclose(x, (mosaic - 512.0) / (16383 - 512))
    assert not sat.any()
