"""The simulated scene: camera model against OpenCV, geometry, board poses, configuration errors."""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest

from rig.config import load_config
from rig.errors import ConfigError
from sim.camera import SceneState, SimCamera, board_truth
from sim.scene import Ellipsoid, load_scene, rotation_y


@pytest.fixture(scope="module")
def scene():
    return load_scene()


def test_pixel_rays_invert_cv2_project_points(scene):
    cam = scene.camera
    rng = np.random.default_rng(0)
    uv = rng.uniform([0, 0], [cam.width - 1, cam.height - 1], size=(500, 2))
    rays = cam.pixel_rays(uv)
    depth = rng.uniform(0.3, 2.0, size=(500, 1))
    points = cam.position + depth * rays
    back, _ = cv2.projectPoints(points.reshape(-1, 1, 3), cam.rvec, cam.t, cam.K, cam.dist)
    np.testing.assert_allclose(back.reshape(-1, 2), uv, atol=0.01)
    assert np.max(np.abs(back.reshape(-1, 2) - uv)) < 1e-6  # in fact exact to rounding


def test_distortion_model_matches_opencv(scene):
    cam = scene.camera
    xn = np.random.default_rng(1).uniform(-0.45, 0.45, size=(300, 2))
    pts = np.concatenate([xn, np.ones((300, 1))], axis=1).reshape(-1, 1, 3)
    ref, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), np.eye(3), cam.dist)
    np.testing.assert_allclose(cam.distort(xn), ref.reshape(-1, 2), atol=1e-12)


def test_default_camera_is_on_plus_z_looking_at_the_origin(scene):
    cam = scene.camera
    np.testing.assert_allclose(cam.position, [0.0, 0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(cam.R, np.diag([1.0, -1.0, -1.0]), atol=1e-12)
    (u0, v0), (ux, vx), (uy, vy) = cam.project(np.array([[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0]]))
    assert u0 == pytest.approx(scene.K[0][2]) and v0 == pytest.approx(scene.K[1][2])
    assert ux > u0 and abs(vx - v0) < 1.0  # +X is to the right (column 0 is the -X side)
    assert vy < v0 and abs(uy - u0) < 1.0  # +Y is up (row 0 is the top)


def test_everything_is_in_view(scene):
    cam = scene.camera
    for c, r in (
        (scene.chrome_center, scene.chrome_radius),
        (scene.diffuse_center, scene.diffuse_radius),
        ((0, 0, 0), scene.radius),
    ):
        rim = np.array(c) + r * np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0]])
        uv = cam.project(rim)
        assert (
            np.all(uv > 5)
            and np.all(uv[:, 0] < cam.width - 5)
            and np.all(uv[:, 1] < cam.height - 5)
        )


def test_sub_pixel_rays_interpolate_the_exact_inverse(scene):
    cam = SimCamera(scene, SceneState())
    rng = np.random.default_rng(2)
    uv = rng.uniform([0, 0], [scene.width - 1, scene.height - 1], size=(2000, 2))
    approx = cam._subpixel_rays(uv)
    exact = scene.camera.pixel_rays(uv)
    # angle between them, in pixels of focal length
    err_px = np.arccos(np.clip(np.sum(approx * exact, axis=1), -1, 1)) * scene.K[0][0]
    assert err_px.max() < 1e-3


def test_ellipsoid_intersection_and_normals_against_the_implicit_surface():
    rot = rotation_y(30.0) @ np.array(
        [[1, 0, 0], [0, math.cos(0.3), -math.sin(0.3)], [0, math.sin(0.3), math.cos(0.3)]]
    )
    e = Ellipsoid(np.array([0.01, -0.02, 0.0]), np.array([0.10, 0.075, 0.065]), rot)
    rng = np.random.default_rng(3)
    origin = np.array([0.0, 0.0, 1.0])
    target = rng.uniform(-0.06, 0.06, size=(400, 3))
    d = target - origin
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t = e.intersect(origin, d)
    hit = np.isfinite(t)
    assert hit.sum() > 300
    p = origin + t[hit, None] * d[hit]
    q = (p - e.center) @ e.rotation / e.semi_axes
    np.testing.assert_allclose(np.sum(q * q, axis=1), 1.0, atol=1e-12)  # on the surface
    # the normal is the implicit function's gradient direction, checked by finite differences
    n = e.normal(p)

    def f(x):
        y = (x - e.center) @ e.rotation / e.semi_axes
        return np.sum(y * y, axis=-1)

    h = 1e-6
    grad = np.stack([(f(p + h * ax) - f(p - h * ax)) / (2 * h) for ax in np.eye(3)], axis=1)
    grad /= np.linalg.norm(grad, axis=1, keepdims=True)
    np.testing.assert_allclose(n, grad, atol=1e-6)
    assert np.all(np.sum(n * d[hit], axis=1) < 0)  # the first hit faces the ray


def test_object_turns_with_the_turntable(scene):
    ell = dataclasses.replace(scene, shape="ellipsoid")
    a, b = ell.object_at(0.0), ell.object_at(90.0)
    np.testing.assert_allclose(b.rotation, rotation_y(90.0) @ a.rotation, atol=1e-12)
    # a point on the object's +x axis at 0 deg is on its -z ... i.e. R_y(90) takes +X to -Z
    np.testing.assert_allclose(rotation_y(90.0) @ [1.0, 0, 0], [0, 0, -1.0], atol=1e-12)
    assert not np.allclose(a.rotation, b.rotation)


def test_board_poses_face_the_camera_and_turn_with_the_turntable(scene):
    for k, view in enumerate(scene.board.views):
        plane = scene.board.pose(k)
        assert plane.normal @ (scene.camera.position - plane.origin) > 0, k
        t = board_truth(scene, k, 0.0)
        corners = np.array(t["corners_px"])
        # rvec/tvec (board -> camera) reproduce the projected corners through OpenCV
        obj = scene.board.opencv_board().getChessboardCorners().reshape(-1, 1, 3)
        uv, _ = cv2.projectPoints(
            obj, np.array(t["rvec"]), np.array(t["tvec"]), scene.camera.K, scene.camera.dist
        )
        np.testing.assert_allclose(uv.reshape(-1, 2), corners, atol=1e-9)
        if view.mount == "turntable":
            p0, p1 = scene.board.pose(k, 0.0), scene.board.pose(k, 40.0)
            np.testing.assert_allclose(p1.origin, rotation_y(40.0) @ p0.origin, atol=1e-12)


def test_leds_come_from_the_bench_configuration(scene):
    np.testing.assert_allclose(scene.leds, load_config(None).lightstage.led_positions)


@pytest.mark.parametrize(
    "old, new, word",
    [
        ('shape = "sphere"', 'shape = "teapot"', "valid: sphere, ellipsoid"),
        ('model = "cook_torrance"', 'model = "phong2"', "valid models"),
        ("width = 800", "width = 801", "even sizes"),
        ('views]]\nmount = "world"', 'views]]\nmount = "wall"', "valid: world, turntable"),
        ("radius = 0.035\nreflectance", "radius = -0.035\nreflectance", "positive"),
        ("fx = 1100.0", 'fx = "wide"', "camera.fx"),
    ],
)
def test_bad_scene_files_are_one_clear_error(tmp_path, old, new, word):
    from importlib import resources

    text = resources.files("sim").joinpath("defaults/scene.toml").read_text("utf-8")
    assert old in text
    path = tmp_path / "scene.toml"
    path.write_text(text.replace(old, new, 1))
    with pytest.raises(ConfigError, match=word):
        load_scene(path)


def test_missing_scene_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_scene(tmp_path / "nope.toml")


def test_sub_pixel_rays_are_bilinear_in_the_undistorted_plane(scene):
    from scipy import ndimage

    cam = SimCamera(scene, SceneState())
    rng = np.random.default_rng(5)
    uv = rng.uniform([-0.5, -0.5], [scene.width - 0.5, scene.height - 0.5], size=(3000, 2))
    uv[:4] = [[-0.5, -0.5], [scene.width - 0.5, scene.height - 0.5], [0, 0], [3, 7]]
    got = cam._subpixel_rays(uv)
    xy = np.stack(
        [
            ndimage.map_coordinates(cam._plane[..., c], [uv[:, 1] + 1, uv[:, 0] + 1], order=1)
            for c in range(2)
        ],
        axis=1,
    )
    d = np.concatenate([xy, np.ones((len(uv), 1))], axis=1) @ scene.camera.R
    np.testing.assert_allclose(got, d / np.linalg.norm(d, axis=1, keepdims=True), atol=1e-14)


def test_written_out_row_products_equal_matmul():
    from sim.scene import rowdot, rowmat

    rng = np.random.default_rng(6)
    a, v, m = rng.normal(size=(1000, 3)), rng.normal(size=3), rng.normal(size=(3, 3))
    np.testing.assert_allclose(rowdot(a, v), a @ v, rtol=0, atol=1e-14)
    np.testing.assert_allclose(rowmat(a, m), a @ m, rtol=0, atol=1e-14)
    np.testing.assert_allclose(rowmat(v, m), v @ m, rtol=0, atol=1e-14)  # one row
