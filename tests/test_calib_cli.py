"""`rig calibrate` end to end on a session of synthetic frames (test_calib_synth), checked
against the geometry the frames were ray-cast from."""

from __future__ import annotations

import json

import numpy as np
import pytest
from test_calib_geometry import ENV, SUN
from test_calib_synth import (
    BALL_R,
    CHROME_C,
    DIFFUSE_C,
    K_TRUE,
    LED_SUBSET,
    OBJECT_R,
    sphere_pixels_normals,
    synthetic_bench,
    write_session,
)

from calibrate import angular_error_deg, environment_features
from calibrate.io import read_camera, read_lights
from capture.exr import read_exr
from reconstruct.envmap import Environment
from rig.cli import main


@pytest.fixture(scope="module")
def bench_frames():
    return synthetic_bench(ENV)


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory, bench_frames):
    cam, leds, frames = bench_frames
    root = tmp_path_factory.mktemp("sessions")
    write_session(root, "s1", frames)
    code = main(["calibrate", "--session", "s1", "--sessions-dir", str(root), "--no-progress",
                 "--chrome-radius-m", str(BALL_R), "--diffuse-radius-m", str(BALL_R)])  # fmt: skip
    return cam, leds, root / "s1", code


def test_all_steps_run(calibrated, capsys):
    *_, path, code = calibrated
    assert code == 0
    for name in ("camera.json", "turntable.json", "lights.json", "probes.json",
                 "environment.exr", "normals.exr", "camera.png", "lights.png", "probe.png",
                 "turntable.png", "normals.png"):  # fmt: skip
        assert (path / "calibration" / name).is_file(), name
    # every file is journaled and in the manifest
    manifest = (path / "manifest-sha256.txt").read_text()
    assert "calibration/environment.exr" in manifest and "calibration/lights.json" in manifest


def test_camera_and_bench_pose(calibrated):
    cam, _, path, _ = calibrated
    model, doc = read_camera(path / "calibration" / "camera.json")
    np.testing.assert_allclose(np.diag(model.K)[:2], np.diag(K_TRUE)[:2], rtol=1e-3)
    assert doc["report"]["rms_px"] < 0.2
    assert doc["pose_source"] == "turntable"
    # the turntable gives the bench pose: camera at (0, 0, 1) looking at the origin
    np.testing.assert_allclose(model.centre, cam.centre, atol=3e-3)
    np.testing.assert_allclose(model.R, cam.R, atol=2e-3)


def test_lights_and_probes(calibrated):
    _, leds, path, _ = calibrated
    lights, _ = read_lights(path / "calibration" / "lights.json")
    assert lights.found[list(LED_SUBSET)].all()
    assert not lights.found[[k for k in range(len(leds)) if k not in LED_SUBSET]].any()
    d = leds[list(LED_SUBSET)]
    err = angular_error_deg(lights.directions[list(LED_SUBSET)], d)
    assert err.mean() < 0.5
    # intensity 1 at 1 m: irradiance 1 / |L|^2 at the object centre, every channel
    expected = np.repeat(1.0 / np.sum(d**2, axis=1)[:, None], 3, axis=1)
    np.testing.assert_allclose(lights.irradiance[list(LED_SUBSET)], expected, rtol=0.01)
    probes = json.loads((path / "calibration" / "probes.json").read_text())
    assert np.linalg.norm(np.array(probes["diffuse_ball"]["center_m"]) - DIFFUSE_C) < 2e-3
    assert np.linalg.norm(np.array(probes["chrome_ball"]["center_m"]) - CHROME_C) < 5e-3


def test_environment(calibrated):
    *_, path, _ = calibrated
    env = Environment(read_exr(path / "calibration" / "environment.exr"))
    assert env.height == 64
    assert angular_error_deg(environment_features(env)[0], SUN) < 1.0
    # against the map the frames were rendered from (independent truth), channel by channel:
    # power (sum L dw) per channel measured within 0.14-0.25% (the sun's edge, the blind cone
    # filled from its neighbours); 0.5% allowed (2x). The truth's channels differ by 17%
    # (R 4.79, B 5.59), so a swapped channel order, like a wrong scale, is far outside it.
    truth = ENV.downsample(64)
    ratio = env.power() / truth.power()
    np.testing.assert_allclose(ratio, 1.0, atol=0.005)
    # pixel by pixel: median relative error 0.019%, 90th percentile 0.34% measured; 0.1% and
    # 1% allowed (5x, 3x)
    rel = np.abs(env.radiance - truth.radiance) / truth.radiance
    assert np.median(rel) < 1e-3 and np.percentile(rel, 90) < 1e-2


def test_normals_of_the_sphere(calibrated):
    cam, _, path, _ = calibrated
    n = read_exr(path / "calibration" / "normals.exr")
    mask = np.linalg.norm(n, axis=2) > 0.5
    rows, cols, truth = sphere_pixels_normals(cam, np.zeros(3), OBJECT_R, mask)
    err = angular_error_deg(n[rows, cols], truth)
    assert mask.sum() > 1000
    assert err.mean() < 0.5


def test_failed_step_leaves_files_alone(calibrated, capsys):
    *_, path, _ = calibrated
    before = (path / "calibration" / "camera.json").read_bytes()
    root = path.parent
    # a board that is not the one in the frames: no board found in any view
    code = main(["calibrate", "camera", "--session", "s1", "--sessions-dir", str(root),
                 "--no-progress", "--board-dictionary", "DICT_4X4_50"])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 1
    assert "rig calibrate: error: camera calibration: the board was found in 0 of 17" in err
    assert "Traceback" not in err
    assert (path / "calibration" / "camera.json").read_bytes() == before


def test_unknown_session_and_bad_option(tmp_path, capsys):
    assert main(["calibrate", "--session", "nope", "--sessions-dir", str(tmp_path)]) == 1
    assert "no such session" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["calibrate", "warp", "--session", "s1"])


def _session_with(tmp_path, calibrated_path, frames):
    """A session of ``frames`` whose calibration/ starts as a copy of a calibrated one."""
    import shutil

    root = tmp_path / "sessions"
    write_session(root, "bad", frames)
    shutil.copytree(calibrated_path / "calibration", root / "bad" / "calibration",
                    dirs_exist_ok=True)  # fmt: skip
    before = {p.name: p.read_bytes() for p in (root / "bad" / "calibration").iterdir()}
    return root, before


def _run(root, step, capsys):
    code = main(["calibrate", step, "--session", "bad", "--sessions-dir", str(root),
                 "--no-progress", "--chrome-radius-m", str(BALL_R),
                 "--diffuse-radius-m", str(BALL_R)])  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    return code, err


def _unchanged(root, before):
    after = {p.name: p.read_bytes() for p in (root / "bad" / "calibration").iterdir()}
    return after == before


def test_too_few_board_views(tmp_path, bench_frames, calibrated, capsys):
    *_, frames = bench_frames
    path = calibrated[2]
    boards = [f for f in frames if f[0]["block"] == "camera"][:2]
    root, before = _session_with(tmp_path, path, boards)
    code, err = _run(root, "camera", capsys)
    assert code == 1 and len(err) == 1 and "Traceback" not in err[0]
    assert "found in 2 of 2 views; at least 3" in err[0]
    assert _unchanged(root, before)


def _led_frames(frames):
    return [(e, img) for e, img in frames if str(e["lights"]).startswith("led:")]


def test_clipped_diffuse_ball(tmp_path, bench_frames, calibrated, capsys):
    cam, _, frames = bench_frames
    u = cam.project(DIFFUSE_C)[0]
    shift = int(cam.image_size[0] - u - 5)  # the ball's centre 5 px from the right edge
    moved = [(e, np.roll(img, shift, axis=1)) for e, img in _led_frames(frames)]
    root, before = _session_with(tmp_path, calibrated[2], moved)
    code, err = _run(root, "lights", capsys)
    assert code == 1 and len(err) == 1
    assert "diffuse ball: the ball is clipped by the frame edge" in err[0]
    assert _unchanged(root, before)


def test_saturated_diffuse_ball(tmp_path, bench_frames, calibrated, capsys):
    cam, _, frames = bench_frames
    leds = _led_frames(frames)
    stack = np.max([img for _, img in leds], axis=0)
    rows, cols, _ = sphere_pixels_normals(cam, DIFFUSE_C, BALL_R, np.ones(stack.shape[:2], bool))
    level = np.percentile(stack[rows, cols].mean(axis=1), 3)  # 97% of the ball reaches it
    clipped = [(e, np.minimum(img, level)) for e, img in leds]
    root, before = _session_with(tmp_path, calibrated[2], clipped)
    code, err = _run(root, "lights", capsys)
    assert code == 1 and len(err) == 1
    assert "diffuse ball:" in err[0] and "saturated; use a shorter exposure" in err[0]
    assert _unchanged(root, before)


@pytest.mark.slow
def test_a_damaged_calibration_file_is_named_with_the_command_that_rebuilds_it(
    tmp_path, calibrated, capsys
):
    import shutil

    from capture.session import open_session

    root = tmp_path / "sessions"
    shutil.copytree(calibrated[2], root / "s1")
    lights = root / "s1" / "calibration" / "lights.json"
    size = lights.stat().st_size
    lights.write_bytes(lights.read_bytes()[: size // 2])
    said = f"calibration/lights.json has {size // 2} bytes, the journal says {size}"
    capsys.readouterr()
    for argv in (["reconstruct"], ["calibrate", "probe"]):
        code = main([*argv, "--session", "s1", "--sessions-dir", str(root), "--progress", "none"])
        err = capsys.readouterr().err
        assert code == 1 and len(err.strip().splitlines()) == 1, err
        assert said in err and "rebuild it with `rig calibrate --session s1`" in err
    # the named command rebuilds it, and the session verifies again
    assert main(["calibrate", "--session", "s1", "--sessions-dir", str(root), "--no-progress",
                 "--chrome-radius-m", str(BALL_R), "--diffuse-radius-m", str(BALL_R)]) == 0  # fmt: skip
    with open_session(root, "s1", readonly=True) as s:
        assert s.verify().ok, s.verify().problems
