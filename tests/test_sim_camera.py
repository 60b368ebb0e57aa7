"""The simulated camera against closed forms, OpenCV's camera model and its own ground truth."""

from __future__ import annotations

import dataclasses
import json
import math
from types import MappingProxyType

import cv2
import numpy as np
import pytest
import rawpy
from scipy import ndimage

from capture.exr import read_exr
from reconstruct.envmap import Environment, latlong_directions
from rig.devices.roles import Camera, Exposure
from rig.errors import InputError
from sim.camera import SceneState, SimCamera
from sim.scene import load_scene


def small_scene(scale: float = 0.4, **changes):
    """The default scene at a smaller image size (same field of view), for fast tests."""
    sc = load_scene()
    k = np.array(sc.K) * scale
    k[2, 2] = 1.0
    w, h = int(sc.width * scale) // 2 * 2, int(sc.height * scale) // 2 * 2
    return dataclasses.replace(sc, width=w, height=h, K=tuple(map(tuple, k)), **changes)


def levels(scene, *on):
    lv = [0.0] * len(scene.led_positions)
    for k in on:
        lv[k] = 1.0
    return tuple(lv)


def test_camera_satisfies_the_role_and_writes_a_decodable_dng(tmp_path):
    sc = small_scene()
    cam = SimCamera(sc, SceneState(levels=levels(sc, 4)))
    assert isinstance(cam, Camera)
    exp = cam.expose(0.01, tmp_path / "frame.dng")
    assert isinstance(exp, Exposure) and exp.path == tmp_path / "frame.dng"
    assert exp.exposure_s == 0.01 and exp.gain == cam.sensor.gain
    with rawpy.imread(str(exp.path)) as raw:
        visible = raw.raw_image_visible.copy()
    assert visible.shape == (sc.height, sc.width)
    assert visible.max() > cam.sensor.black_level + 100  # something is lit
    cam.close()


def test_same_seed_gives_identical_dng_bytes_and_another_seed_does_not(tmp_path):
    sc = small_scene()
    st = SceneState(levels=levels(sc, 3, 11))
    paths = []
    for i, seed in enumerate((5, 5, 6)):
        cam = SimCamera(sc, st, seed=seed)
        paths.append(cam.expose(0.02, tmp_path / f"f{i}.dng").path)
    a, b, c = (p.read_bytes() for p in paths)
    assert a == b and a != c


def test_lambertian_sphere_under_one_led_matches_the_closed_form_at_the_sub_light_point():
    albedo = 0.6
    sc = small_scene(
        scale=0.5,
        material=MappingProxyType({"model": "lambert", "albedo": albedo}),
    )
    k = 4  # an LED of the lowest ring, near the camera's side
    p = sc.leds[k]
    x = sc.radius * p / np.linalg.norm(p)  # sub-light point: its normal points at the LED
    cam = SimCamera(sc, SceneState(levels=levels(sc, k)))
    img = cam.radiance()
    u, v = sc.camera.project(x[None])[0]
    # bilinear read at the projected point: the shading is flat to first order there
    value = cv2.getRectSubPix(img.astype(np.float32), (1, 1), (float(u), float(v)))[0, 0]
    expected = albedo / math.pi * sc.led_intensity / np.sum((p - x) ** 2)
    # tolerance: second-order fall-off of cos and 1/r^2 within half a pixel (~1e-4)
    np.testing.assert_allclose(value, expected, rtol=1e-3)


def test_diffuse_ball_under_a_uniform_environment_is_albedo_times_radiance():
    sc = small_scene()
    sc = dataclasses.replace(sc, environment=MappingProxyType({"render_height": 32}))
    radiance = 0.7
    env = Environment(np.full((64, 128, 3), radiance))
    cam = SimCamera(sc, SceneState(environment_on=True), environment=env)
    img = cam.radiance()
    gt = cam.ground_truth()
    inner = ndimage.binary_erosion(gt["coverage"]["diffuse_ball"] == 1.0, iterations=4)
    vals = img[inner]
    assert inner.sum() > 100
    # lat-long midpoint quadrature of the cosine over a 32x64 map errs by up to ~0.1% with the
    # normal's position relative to the texel grid (measured max 0.09%)
    expected = np.broadcast_to(np.asarray(sc.diffuse_albedo) * radiance, vals.shape)
    np.testing.assert_allclose(vals, expected, rtol=2e-3)
    # the background shows the environment itself
    bg = ndimage.binary_erosion(gt["coverage"]["background"] == 1.0, iterations=4)
    # (to the ~1e-6 by which the PSF's pixel-grid and sub-pixel-grid discretisations differ
    # around the chrome ball; measured max 8e-7)
    np.testing.assert_allclose(img[bg], np.full(img[bg].shape, radiance), rtol=2e-6)


def test_chrome_ball_centre_reflects_the_direction_back_toward_the_camera():
    sc = small_scene()
    # an environment whose radiance encodes direction: L(d) = 1 + d (per channel x, y, z)
    h = 256
    d = latlong_directions(h, 2 * h)
    env = Environment(1.0 + d)
    cam = SimCamera(sc, SceneState(environment_on=True), environment=env)
    img = cam.radiance()
    c = np.array(sc.chrome_center)
    u, v = sc.camera.project(c[None])[0]
    value = cv2.getRectSubPix(img.astype(np.float32), (1, 1), (float(u), float(v)))[0, 0]
    to_camera = sc.camera.position - c
    to_camera /= np.linalg.norm(to_camera)
    # the ball's centre pixel sees the point whose normal faces the camera: the mirror sends
    # the view ray straight back. Tolerance: the reflected direction turns by ~2 / (ball radius
    # in px) per pixel, plus bilinear map error.
    ball_px = sc.K[0][0] * sc.chrome_radius / np.linalg.norm(sc.camera.position - c)
    np.testing.assert_allclose(value - 1.0, to_camera, atol=2.0 / ball_px, strict=False)


def test_led_highlight_on_the_chrome_ball_is_where_the_mirror_law_puts_it():
    sc = small_scene(scale=1.0)
    k = 12
    cam = SimCamera(sc, SceneState(levels=levels(sc, k)))
    img = cam.radiance().sum(axis=2)
    gt = cam.ground_truth()
    ball = gt["masks"]["chrome_ball"]
    sel = np.where(ball, img, 0.0)  # only this LED's highlight is lit on the ball
    rows, cols = np.nonzero(sel > 0)
    wts = sel[rows, cols]
    assert rows.size <= 60  # a sub-pixel highlight spread by the lens PSF
    centroid = np.array([np.sum(cols * wts), np.sum(rows * wts)]) / wts.sum()
    # mirror point: the normal bisects the directions to the camera and to the LED
    c = np.array(sc.chrome_center)
    n = None
    for _ in range(50):  # fixed point on the ball (the directions depend on the point)
        x = c if n is None else c + sc.chrome_radius * n
        a = sc.camera.position - x
        b = sc.leds[k] - x
        n = a / np.linalg.norm(a) + b / np.linalg.norm(b)
        n /= np.linalg.norm(n)
    expected = sc.camera.project((c + sc.chrome_radius * n)[None])[0]
    # tolerance: 8x8 samples per pixel place the ~0.3 px highlight to ~1/8 px / sqrt(#samples),
    # the 0.6 px PSF makes its sampled centroid unbiased (aliasing ~1e-3 px)
    np.testing.assert_allclose(centroid, expected, atol=0.03)


def test_ground_truth_and_write_truth(tmp_path):
    sc = small_scene()
    cam = SimCamera(sc, SceneState(), environment=Environment(np.ones((16, 32, 3))))
    gt = cam.ground_truth(SceneState(angle_deg=30.0))
    n = gt["normals"]
    m = gt["masks"]["object"]
    assert m.sum() > 1000 and np.allclose(np.linalg.norm(n[m], axis=1), 1.0)
    assert np.all(np.sum(n[m] * gt["views"][m], axis=1) > 0)  # facing the camera
    assert np.all(n[~m] == 0)
    path = cam.write_truth(tmp_path, angles_deg=(0.0, 30.0))
    doc = json.loads(path.read_text())
    assert doc["chrome_ball"]["radius"] == sc.chrome_radius
    np.testing.assert_allclose(doc["camera"]["K"], np.array(sc.K))
    written = read_exr(tmp_path / doc["normals"]["30.0"])
    np.testing.assert_array_equal(written, n.astype(np.float32))
    assert (tmp_path / "environment.exr").is_file()


def test_bad_state_is_refused():
    sc = small_scene()
    cam = SimCamera(sc, SceneState(levels=(1.0, 2.0)))
    with pytest.raises(InputError, match="LED levels"):
        cam.radiance()


def test_charuco_board_is_detected_at_sub_pixel_accuracy_in_a_rendered_frame():
    sc = load_scene()
    view = 5  # tilted about two axes, off-centre
    cam = SimCamera(sc, SceneState(levels=levels(sc, 3, 11), board_view=view))
    y = cam.radiance().mean(axis=2)
    gray = np.clip(y / np.percentile(y, 99) * 230.0, 0, 255).astype(np.uint8)
    board = sc.board.opencv_board()
    detector = cv2.aruco.CharucoDetector(
        board, cv2.aruco.CharucoParameters(), cv2.aruco.DetectorParameters()
    )
    corners, ids, _, _ = detector.detectBoard(gray)
    assert ids is not None and len(ids) >= 60  # of the 70 inner corners
    truth = np.array(cam.ground_truth()["board"]["corners_px"])[ids.ravel()]
    err = np.linalg.norm(corners.reshape(-1, 2) - truth, axis=1)
    # calibration needs RMS <= 0.2 px; the detector's own sub-pixel refinement on an 8-bit
    # image of an anti-aliased board lands within ~0.05 px of the projected corners
    assert err.mean() < 0.1 and err.max() < 0.3


def test_lambertian_ellipsoid_under_a_distant_led_follows_its_ground_truth_normals():
    albedo = 0.5
    sc = small_scene(
        shape="ellipsoid",
        near_field=False,
        material=MappingProxyType({"model": "lambert", "albedo": albedo}),
        psf_sigma_px=0.0,
    )
    k = 11
    cam = SimCamera(sc, SceneState(angle_deg=35.0, levels=levels(sc, k)))
    img = cam.radiance()
    gt = cam.ground_truth()
    # away from the outline, where each pixel is shaded once at its centre (at the outline the
    # shading is taken at the sub-sample nearest the centre, whose normal differs slightly)
    inner = ndimage.binary_erosion(gt["coverage"]["object"] == 1.0, iterations=2)
    assert inner.sum() > 1000
    light = gt["lights"]["directions_from_object"][k]
    irr = gt["lights"]["irradiance_at_object"][k]
    expected = albedo / math.pi * irr * np.clip(gt["normals"][inner] @ light, 0.0, None)
    np.testing.assert_allclose(img[inner][:, 1], expected, rtol=1e-9, atol=1e-12)
    # and it is not a sphere: its outline differs from the one at another turntable angle
    other = cam.ground_truth(SceneState(angle_deg=-35.0, levels=levels(sc, k)))
    assert np.sum(other["masks"]["object"] != gt["masks"]["object"]) > 100


def test_silhouette_coverage_equals_the_projected_disc_area():
    sc = small_scene(scale=0.5, dist=(0.0, 0.0, 0.0, 0.0, 0.0), psf_sigma_px=0.0)
    cam = SimCamera(sc, SceneState())
    cov = cam.ground_truth()["coverage"]["object"]
    d = np.linalg.norm(sc.camera.position)
    rho = sc.K[0][0] * sc.radius / math.sqrt(d * d - sc.radius**2)  # on-axis sphere outline
    partial = (cov > 0) & (cov < 1)
    assert partial.sum() > 50  # edges are anti-aliased
    # 4x4 samples per edge pixel: coverage errors of +-1/32 average out over the outline
    assert cov.sum() == pytest.approx(math.pi * rho**2, rel=2e-3)


def test_raw_frames_decode_to_the_rendered_radiance(tmp_path):
    sc = small_scene()
    cam = SimCamera(sc, SceneState(levels=levels(sc, 3, 4, 11, 12)))
    rad = cam.radiance()
    exp = cam.expose(0.02, tmp_path / "f.dng")
    with rawpy.imread(str(exp.path)) as raw:
        dn = raw.raw_image_visible.astype(float)
    gt = cam.ground_truth()
    inner = ndimage.binary_erosion(gt["coverage"]["diffuse_ball"] == 1.0, iterations=3)
    mean = cam.sensor.expected_dn(rad, 0.02)
    sel = inner & (mean < cam.sensor.white_level * 0.9)
    assert sel.sum() > 100
    resid = (dn[sel] - mean[sel]) / np.sqrt(cam.sensor.dn_variance(mean[sel]))
    # standardised residuals of a correct noise model: mean ~ 0 +- 5/sqrt(n), variance ~ 1
    assert abs(resid.mean()) < 5.0 / np.sqrt(sel.sum())
    assert resid.var() == pytest.approx(1.0, abs=5.0 * np.sqrt(2.0 / sel.sum()))


def test_fine_grid_filter_is_blur_then_bin_on_the_fine_grid():
    """`_fine_image` forms only pixel outputs; it must equal the direct route: Gaussian (as
    ndimage.correlate1d, zero outside) over the whole fine grid, then sum each s x s block."""
    from sim.camera import _fine_grid, _fine_image, _pixel_psf

    rng = np.random.default_rng(3)
    h, w, s, sigma = 40, 50, 8, 0.6
    rows, cols = np.mgrid[12:22, 15:30]  # a patch well inside the image
    pix = rng.choice((rows * w + cols).ravel(), size=60, replace=False)
    pix = np.repeat(pix, s * s)
    sub = np.tile(np.arange(s * s), pix.size // (s * s))
    samples = np.arange(pix.size)
    fine = _fine_grid(pix, sub, samples, s, w, h, sigma)
    contrib = rng.exponential(size=(pix.size, 3))
    got = _fine_image(fine, contrib, h, w, sigma)

    fh, fw = fine["shape"]
    r0, c0 = fine["origin"]
    ref = np.zeros((h, w, 3))
    kernel = _pixel_psf(sigma * s)
    for c in range(3):
        grid = np.bincount(fine["flat"], weights=contrib[:, c], minlength=fh * fw).reshape(fh, fw)
        for axis in (0, 1):
            grid = ndimage.correlate1d(grid, kernel, axis=axis, mode="constant")
        ref[r0 : r0 + fh // s, c0 : c0 + fw // s, c] = grid.reshape(fh // s, s, fw // s, s).sum(
            axis=(1, 3)
        )
    assert ref.sum() == pytest.approx(contrib.sum(), rel=1e-12)  # the padding holds the PSF
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12 * ref.max())
