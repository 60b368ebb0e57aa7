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


# -- a video of the simulated bench, fitted end to end -------------------------------------------


@pytest.fixture(scope="module")
def bench_video(tmp_path_factory):
    """Six frames of the simulated bench (scene at 0.35 x the default resolution) of a static
    glossy sphere beside the chrome ball, under the studio environment turned by 60 deg per
    frame, written as a linear16 video with the calibration a session would hold (camera.json,
    probes.json) and the object's normal map; plus the scene and its ground truth. The normal
    map leaves out a 3-pixel rim inside the silhouette, as a user's mask would: there the
    lens blur and partial coverage mix in the background, which is up to 15x brighter than the
    object when the key light is behind it (the edge pixels then read up to 3x too bright)."""
    from sim.video import write_bench_clip  # what `rig sim video` writes

    clip = write_bench_clip(tmp_path_factory.mktemp("bench_video"))
    return clip.folder, clip.scene, clip.truth


def _novel_errors(brdf_path, scene, truth):
    from capture.exr import read_exr
    from reconstruct.brdffile import load_brdf
    from reconstruct.render import render
    from sim.environments import make_environment

    fitted = load_brdf(brdf_path)
    mask = np.linalg.norm(read_exr(brdf_path.parent / "normals.exr"), axis=2) >= 0.5
    n, v = truth["normals"][mask], truth["views"][mask]
    errs = []
    for name in ("sunset", "overcast"):
        env = make_environment(name, 32)
        ref = render(scene.brdf(), n, env, v)
        errs.append(float(np.linalg.norm(render(fitted, n, env, v) - ref) / np.linalg.norm(ref)))
    return fitted, errs


@pytest.mark.slow
def test_simulated_bench_video_is_fitted_end_to_end(bench_video, capsys):
    """rig reconstruct --video: each frame's lighting comes from the chrome ball, the fit uses
    all six; it predicts the true material under two novel environments better than a fit
    from the first frame alone (which sees one lighting), and within 6% relative RMSE
    (measured: 3.6% / 3.4%, and 4.8% / 3.9% from the first frame alone; the lighting is read
    off a 14-pixel ball at 16x32 texels, which bounds how well any frame is explained)."""
    from rig.cli import main

    out, scene, truth = bench_video
    common = ["reconstruct", "--video", str(out / "video.mkv"), "--normals", str(out / "normals.exr"),
              "--probe", str(out / "probes.json"), "--camera", str(out / "camera.json"),
              "--pixels", "2000", "--no-dask"]  # fmt: skip
    assert main([*common, "--out", str(out / "all.npz")]) == 0
    summary = capsys.readouterr().out
    assert "Multi-frame: 6 frames" in summary and "stacked mode in this process" in summary
    assert "held-out frames" in summary
    # one frame under one lighting: 7% of its values came out negative before the non-negative
    # penalty, 0.4% with it (plausible)
    assert main([*common, "--max-frames", "1", "--out", str(out / "one.npz")]) == 0
    assert "Multi-frame: 1 frames" in capsys.readouterr().out
    fitted, errs_all = _novel_errors(out / "all.npz", scene, truth)
    _, errs_one = _novel_errors(out / "one.npz", scene, truth)
    assert fitted.settings["input"]["frames_used"] == 6
    assert fitted.settings["input"]["perspective"] is True
    assert fitted.diagnostics["multiframe"]["mode"] == "stacked"
    for a, b in zip(errs_all, errs_one, strict=True):
        assert a < b, (errs_all, errs_one)
    assert max(errs_all) < 0.06, errs_all


def test_probe_argument_is_checked():
    from capture.video import parse_probe

    assert parse_probe("auto") == {}
    assert parse_probe("10,20,50,60") == {"roi": (10, 20, 50, 60)}
    assert parse_probe("30.5,40") == {"near_px": (30.5, 40.0)}
    with pytest.raises(ConfigError, match="x0,y0,x1,y1"):
        parse_probe("50,20,10,60")
    with pytest.raises(ConfigError, match="needs the calibrated --camera"):
        parse_probe("calibration/probes.json")
