"""DNG files written through pidng: rawpy reads them back bit-exactly, tags are as written."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
import rawpy
import tifffile

from rig.errors import InputError
from sim.dng import write_dng
from sim.sensor import SensorModel


def _write(tmp_path, exposure_s=1 / 60):
    s = SensorModel()
    rad = np.random.default_rng(0).uniform(0.0, 0.05, (48, 64, 3))
    mosaic = s.expose_to_raw(rad, 0.01, np.random.default_rng(0))
    path = write_dng(
        tmp_path / "f.dng",
        mosaic,
        black_level=s.black_level,
        white_level=s.white_level,
        color_matrix=np.asarray(s.color_matrix),
        as_shot_neutral=s.as_shot_neutral,
        exposure_s=exposure_s,
        iso=s.iso,
        description={"angle_deg": 12.5},
    )
    return s, mosaic, path


def test_rawpy_reads_the_mosaic_back_bit_exactly(tmp_path):
    s, mosaic, path = _write(tmp_path)
    with rawpy.imread(str(path)) as raw:
        visible = raw.raw_image_visible.copy()
        black = list(raw.black_level_per_channel)
        white = raw.white_level
        pattern = raw.raw_pattern.copy()
        desc = raw.color_desc
    assert visible.dtype == np.uint16 and np.array_equal(visible, mosaic)
    assert black == [s.black_level] * 4 and white == s.white_level
    # RGGB: top-left R (0), then G (1) / G2 (3), bottom-right B (2)
    assert desc == b"RGBG" and pattern.tolist() == [[0, 1], [3, 2]]
    assert not list(tmp_path.glob("*.part"))  # nothing left of the temporary name


def _rationals(value) -> np.ndarray:
    v = np.asarray(value, dtype=float).reshape(-1, 2)
    return v[:, 0] / v[:, 1]


def test_colour_exposure_and_level_tags_are_as_written(tmp_path):
    s, _, path = _write(tmp_path, exposure_s=1 / 250)
    with tifffile.TiffFile(path) as tf:
        tags = {t.name: t.value for t in tf.pages[0].tags.values()}
    np.testing.assert_array_equal(
        _rationals(tags["ColorMatrix1"]).reshape(3, 3), np.asarray(s.color_matrix)
    )
    np.testing.assert_allclose(_rationals(tags["AsShotNeutral"]), s.as_shot_neutral, atol=1e-9)
    assert Fraction(*tags["ExposureTime"]) == Fraction(1, 250)
    assert tags["CalibrationIlluminant1"] == 21  # D65
    assert int(tags["BlackLevel"]) == s.black_level and int(tags["WhiteLevel"]) == s.white_level
    assert tags["ISOSpeedRatings"] == s.iso
    assert '"angle_deg": 12.5' in tags["ImageDescription"]


def test_decimal_exposure_times_are_exact_rationals(tmp_path):
    _, _, path = _write(tmp_path, exposure_s=0.0125)
    with tifffile.TiffFile(path) as tf:
        num, den = tf.pages[0].tags["ExposureTime"].value
    assert Fraction(num, den) == Fraction(1, 80)


def test_bad_mosaic_is_refused(tmp_path):
    s = SensorModel()
    kw = dict(
        black_level=s.black_level,
        white_level=s.white_level,
        color_matrix=np.asarray(s.color_matrix),
        as_shot_neutral=s.as_shot_neutral,
        exposure_s=0.01,
    )
    with pytest.raises(InputError, match="uint16"):
        write_dng(tmp_path / "a.dng", np.zeros((4, 4), dtype=np.float32), **kw)
    with pytest.raises(InputError, match="even"):
        write_dng(tmp_path / "a.dng", np.zeros((5, 4), dtype=np.uint16), **kw)
    assert not list(tmp_path.iterdir())
