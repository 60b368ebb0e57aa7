"""Camera calibration on boards ray-cast through a known distorted camera (test_calib_synth)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from test_calib_synth import BOARD, DIST_TRUE, K_TRUE, board_poses, camera, render_board

from calibrate import (
    BoardSpec,
    CameraModel,
    board_pose,
    calibrate_camera,
    detect_board,
    detect_boards,
)
from rig.errors import CalibrationError, ConfigError


@pytest.fixture(scope="module")
def views():
    cam = camera()
    poses = board_poses(12, seed=1)
    imgs = [
        render_board(cam, R, t, ss=2, noise=0.004, rng=np.random.default_rng(i), blur=0.5)
        for i, (R, t) in enumerate(poses)
    ]
    return cam, poses, imgs, detect_boards(imgs, BOARD)


def test_intrinsics_recovered(views):
    _, _, _, dets = views
    cal = calibrate_camera(dets)
    # sharp synthetic board: sub-0.2 px RMS (the bar) and focal within 0.1%
    assert cal.rms < 0.2
    np.testing.assert_allclose(np.diag(cal.camera.K)[:2], np.diag(K_TRUE)[:2], rtol=1e-3)
    np.testing.assert_allclose(cal.camera.K[:2, 2], K_TRUE[:2, 2], atol=1.5)
    # k1 is well determined at this field of view; the higher orders trade off against each other
    assert cal.camera.dist[0] == pytest.approx(DIST_TRUE[0], abs=0.02)
    assert cal.holdout_rms is not None and cal.holdout_rms < 2 * cal.rms
    assert cal.mean_error <= cal.rms <= cal.p95_error
    assert cal.coverage.sum() == len(cal.residuals)
    assert len(cal.per_view_rms) == len(cal.used) == 12
    assert cal.std_intrinsics["fx"] > 0
    assert cal.advice() == []


def test_poses_and_undistortion_round_trip(views):
    _, poses, _, dets = views
    cal = calibrate_camera(dets)
    R, t, err = board_pose(dets[0], cal.camera)
    assert err < 0.2
    np.testing.assert_allclose(t, poses[0][1], atol=2e-3)  # metres at 0.75 m
    ang = np.degrees(np.linalg.norm(cv2.Rodrigues(R @ poses[0][0].T)[0]))
    assert ang < 0.2
    # rays_camera inverts project_camera
    uv = np.array([[10.0, 20.0], [320.0, 240.0], [630.0, 470.0]])
    d = cal.camera.rays_camera(uv)
    np.testing.assert_allclose(cal.camera.project_camera(d), uv, atol=1e-6)


def test_outlier_view_rejected(views):
    _, _, _, dets = views
    bad = dets[3]
    rng = np.random.default_rng(5)
    corrupted = type(bad)(
        bad.image_points + rng.normal(0, 3.0, bad.image_points.shape),
        bad.object_points,
        bad.ids,
        bad.image_size,
    )
    cal = calibrate_camera([*dets[:3], corrupted, *dets[4:]])
    assert cal.rejected == (3,)
    assert cal.rms < 0.2


def test_too_few_views_is_a_clear_error(views):
    _, _, imgs, dets = views
    blank = np.zeros_like(imgs[0])
    assert detect_board(blank, BOARD) is None
    with pytest.raises(CalibrationError, match=r"found in 2 of 5 views; at least 3"):
        calibrate_camera([dets[0], None, dets[1], None, None])


def test_camera_model_dict_round_trip():
    cam = CameraModel(K_TRUE, DIST_TRUE, (640, 480))
    back = CameraModel.from_dict(cam.to_dict())
    np.testing.assert_array_equal(back.K, cam.K)
    np.testing.assert_array_equal(back.dist, cam.dist)
    assert back.image_size == (640, 480)
    with pytest.raises(CalibrationError, match="malformed"):
        CameraModel.from_dict({"K": 1})


def test_chessboard_detection():
    spec = BoardSpec(kind="chessboard", squares=(9, 7), square_m=0.03)
    pts = spec.corner_points()
    assert pts.shape == (48, 3)
    size = 60
    img = np.kron((np.indices((7, 9)).sum(0) % 2).astype(float), np.ones((size, size)))
    img = np.pad(img, 40, constant_values=1.0)
    det = detect_board(img, spec)
    assert det is not None and len(det.image_points) == 48
    # inner corners of a 60 px grid padded by 40 px sit at 40 + 60 k - 0.5 (pixel centres)
    gx = 40 + 60 * np.arange(1, 9) - 0.5
    gy = 40 + 60 * np.arange(1, 7) - 0.5
    dx = np.abs(det.image_points[:, :1] - gx[None]).min(axis=1)
    dy = np.abs(det.image_points[:, 1:] - gy[None]).min(axis=1)
    assert dx.max() < 0.1 and dy.max() < 0.1


def test_bad_board_spec():
    with pytest.raises(ConfigError, match="expected 'charuco' or 'chessboard'"):
        BoardSpec(kind="circles")
    with pytest.raises(ConfigError, match="no ArUco dictionary"):
        BoardSpec(dictionary="DICT_NOPE")


def test_small_blurred_board_is_decoded(monkeypatch):
    """Markers whose bits are ~3 px wide and blurred (a 30 mm board at 1.1 m, 900 px focal,
    lens blur 0.8 px): OpenCV's default bit sampling (4 px per cell, error correction 0.6) loses
    most of them; `ARUCO_PASSES` decodes them, and every corner is where the camera puts it."""
    import calibrate.camera as camera_module

    cam = camera()
    imgs = [
        (R, t, render_board(cam, R, t, ss=2, noise=0.004, rng=np.random.default_rng(i), blur=0.8))
        for i, (R, t) in enumerate(board_poses(4, seed=3, distance=1.1))
    ]
    for R, t, img in imgs:
        det = detect_board(img, BOARD)
        assert det is not None and len(det.ids) >= 16
        rv, _ = cv2.Rodrigues(R)
        uv, _ = cv2.projectPoints(det.object_points.reshape(-1, 1, 3), rv, t, cam.K, cam.dist)
        assert np.abs(uv.reshape(-1, 2) - det.image_points).max() < 0.5  # px, no misread id
    monkeypatch.setattr(camera_module, "ARUCO_PASSES", ((4, 0.6),))
    default = [detect_board(img, BOARD) for *_, img in imgs]
    assert sum(d is None for d in default) >= 2
    assert all(d is None or len(d.ids) <= 10 for d in default)
