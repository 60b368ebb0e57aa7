"""Video files and frame sequences as linear images (capture.video)."""

import numpy as np
import pytest

from capture.exr import write_exr
from capture.video import read_frames, read_video, video_info, write_video
from rig.errors import ConfigError, InputError


@pytest.fixture(scope="module")
def images():
    rng = np.random.default_rng(7)
    return [rng.uniform(0.0, 3.0, size=(16, 24, 3)) for _ in range(5)]


def test_linear16_round_trip_to_quantisation(tmp_path, images):
    path = tmp_path / "v.mkv"
    assert write_video(path, images, fps=5, peak=4.0) == 5
    info = video_info(path)
    assert (info.width, info.height, info.encoding, info.peak) == (24, 16, "linear16", 4.0)
    assert info.fps == pytest.approx(5.0)
    frames = list(read_video(path))
    assert [f.index for f in frames] == [0, 1, 2, 3, 4]
    np.testing.assert_allclose([f.time_s for f in frames], np.arange(5) / 5.0, atol=1e-3)
    # code = round(L / peak * 65535): half a code step, plus float32 rounding of the result
    step = 4.0 / 65535
    for f, img in zip(frames, images, strict=True):
        assert f.image.dtype == np.float32
        np.testing.assert_allclose(f.image, img, rtol=0, atol=0.5 * step + 3.0 * 2.0**-23)
    assert not list(tmp_path.glob("*.part*"))


def test_codes_are_exact(tmp_path, images):
    """Values that are exact codes come back bit for bit (the codec is lossless)."""
    codes = [np.rint(img / 4.0 * 65535) for img in images]
    write_video(tmp_path / "c.mkv", [c / 65535 * 4.0 for c in codes], peak=4.0)
    for f, c in zip(read_video(tmp_path / "c.mkv"), codes, strict=True):
        np.testing.assert_array_equal(np.rint(f.image.astype(np.float64) / 4.0 * 65535), c)


def test_srgb8_video_is_linearised(tmp_path, images):
    path = tmp_path / "v.mp4"
    linear = [img / 3.0 for img in images]
    write_video(path, linear, encoding="srgb8")
    assert video_info(path).encoding == "srgb8"
    frames = list(read_video(path, step=2))
    assert [f.index for f in frames] == [0, 2, 4]
    # 8-bit sRGB codes: the linear step is at most 1/255 x max slope of the EOTF (~2.4 at 1)
    for f in frames:
        np.testing.assert_allclose(f.image, linear[f.index], atol=0.5 / 255 * 2.5)
        assert np.abs(f.image - linear[f.index]).max() > 0  # really went through 8 bits


def test_exr_sequence(tmp_path, images):
    for i, img in enumerate(images):
        write_exr(tmp_path / f"frame_{i:03d}.exr", img)
    frames = list(read_frames(tmp_path, step=2))
    assert [f.index for f in frames] == [0, 2, 4]
    np.testing.assert_array_equal(frames[1].image, images[2].astype(np.float32))


def test_bad_video_input(tmp_path, images):
    with pytest.raises(InputError, match="no such video file"):
        video_info(tmp_path / "missing.mkv")
    (tmp_path / "junk.mkv").write_bytes(b"not a video at all")
    with pytest.raises(InputError, match="not a readable video"):
        video_info(tmp_path / "junk.mkv")
    with pytest.raises(ConfigError, match=r"\*\.mkv"):
        write_video(tmp_path / "v.mp4", images)
    with pytest.raises(InputError, match="one size"):
        write_video(tmp_path / "v.mkv", [images[0], images[0][:8]])
    assert not (tmp_path / "v.mkv").exists()
    with pytest.raises(ConfigError, match="step"):
        list(read_video(tmp_path / "junk.mkv", step=0))
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no EXR frames"):
        list(read_frames(tmp_path / "empty"))
    with pytest.raises(InputError, match="no such EXR file"):
        list(read_frames(tmp_path / "missing"))
