"""Issue 5's figures on frames from the simulated camera (sim.camera.SimCamera.radiance), against
the simulator's ground truth. Frames are rendered once per session (module fixtures); the camera
and turntable chain, which needs a dozen board views, is marked slow."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from calibrate import (
    ProbeView,
    angular_error_deg,
    board_pose,
    calibrate_camera,
    calibrate_lights,
    calibrate_turntable,
    detect_board,
    environment_features,
    find_sphere,
    locate_probes,
    normal_error_deg,
    object_and_diffuse_blobs,
    photometric_stereo_near,
    probe_to_environment,
    sphere_normal_map,
)
from calibrate.camera import CameraModel
from rig.config import load_config
from sim.camera import SceneState, SimCamera
from sim.environments import features
from sim.scene import load_scene


def led_states(n, angle=0.0):
    out = []
    for k in range(n):
        lv = [0.0] * n
        lv[k] = 1.0
        out.append(SceneState(angle_deg=angle, levels=tuple(lv)))
    return out


@pytest.fixture(scope="module")
def scene():
    # the default bench's three rings (channels 0-23), which the chrome ball calibrates; the
    # LEDs behind the object (24-28) are placed by the stage layout (tests/test_lights_stage.py)
    rings = [k for ring in load_config(None).lightstage.rings[:3] for k in ring]
    return load_scene(None, led_positions=load_config(None).lightstage.led_positions[rings])


@pytest.fixture(scope="module")
def true_camera(scene):
    c = scene.camera
    return CameraModel(c.K, c.dist, (c.width, c.height), c.R, c.t)


@pytest.fixture(scope="module")
def led_frames(scene):
    sim = SimCamera(scene, SceneState())
    return sim, {k: sim.radiance(s) for k, s in enumerate(led_states(len(scene.leds)))}


@pytest.fixture(scope="module")
def lights(scene, true_camera, led_frames):
    _, frames = led_frames
    pr = locate_probes(frames, true_camera, scene.leds, chrome_radius_m=scene.chrome_radius,
                       diffuse_radius_m=scene.diffuse_radius)  # fmt: skip
    dome = float(np.mean(np.linalg.norm(scene.leds, axis=1)))
    cal = calibrate_lights(list(frames.values()), pr.chrome, diffuse=pr.diffuse,
                           diffuse_albedo=scene.diffuse_albedo, dome_radius=dome)  # fmt: skip
    return pr, cal


def test_light_directions_within_half_a_degree(scene, true_camera, led_frames, lights):
    sim, _ = led_frames
    pr, cal = lights
    truth = sim.ground_truth(SceneState(levels=(1.0,) * len(scene.leds)))["lights"]
    assert cal.found.all()
    err = angular_error_deg(cal.directions, np.asarray(truth["directions_from_object"]))
    assert err.mean() <= 0.5  # the bar
    irr = np.asarray(truth["irradiance_at_object"])
    # irradiance: worst LED 0.50% off measured; 1% allowed (2x)
    np.testing.assert_allclose(cal.irradiance.mean(axis=1), irr, rtol=0.01)
    # the probes were found where the scene put them. Chrome ball (from its LED highlights):
    # 0.033 mm measured, 0.1 mm allowed (3x).
    assert np.linalg.norm(pr.chrome.centre_world - scene.chrome_center) < 1e-4
    # Diffuse ball (from its outline): across the line of sight 0.26 mm measured, 0.5 mm allowed
    # (2x); along it the distance comes from the apparent radius (~39 px at 1 m: 0.1 px of
    # outline is 2.5 mm of depth), 0.89 mm measured, 1.8 mm allowed (2x)
    err = pr.diffuse.centre_world - scene.diffuse_center
    ray = scene.diffuse_center - true_camera.centre
    ray /= np.linalg.norm(ray)
    along = abs(err @ ray)
    across = np.linalg.norm(err - (err @ ray) * ray)
    assert across < 5e-4 and along < 1.8e-3, (across, along)


def test_environment_from_the_chrome_ball(scene, led_frames, lights):
    sim, _ = led_frames
    pr, _ = lights
    img = sim.radiance(SceneState(levels=(0.0,) * len(scene.leds), environment_on=True))
    pe = probe_to_environment([ProbeView(img, pr.chrome)], height=64)
    feats = features(scene.environment["name"], seed=int(scene.environment.get("seed", 0)))
    assert feats.sun is not None
    sun = environment_features(pe.environment)[0]
    assert angular_error_deg(sun, feats.sun) <= 1.0
    true_env = sim.environment.downsample(64).radiance
    rel = np.abs(pe.environment.radiance - true_env) / np.maximum(true_env, 1e-9)
    assert np.median(rel[pe.coverage]) <= 0.05


@pytest.mark.slow  # 24 frames rendered per shape, then a depth search of the near-light solve
@pytest.mark.parametrize(
    ("material", "shape", "bar_deg"),
    [
        ({"model": "lambert", "albedo": [0.6, 0.5, 0.4]}, "sphere", 1.0),
        ({"model": "lambert", "albedo": [0.6, 0.5, 0.4]}, "ellipsoid", 1.0),
    ],
)
def test_photometric_stereo_lambertian(scene, true_camera, lights, material, shape, bar_deg):
    _, cal = lights
    sc = dataclasses.replace(scene, material=material, shape=shape)
    sim = SimCamera(sc, SceneState())
    imgs = np.stack([sim.radiance(s) for s in led_states(len(sc.leds))])
    gt = sim.ground_truth(SceneState(levels=(1.0,) * len(sc.leds)))
    stack = imgs.max(axis=0)
    ob, _ = object_and_diffuse_blobs(stack, true_camera)
    fit = find_sphere(stack, camera=true_camera, near_px=ob[:2], name="object")
    scale = float(np.linalg.norm(true_camera.t)) / float(np.linalg.norm(fit.centre))
    obj = dataclasses.replace(fit, centre=fit.centre * scale, radius=scale)
    lum = stack.mean(axis=2)
    solve = sphere_normal_map(obj, margin_px=-3.0).any(axis=2)
    solve &= lum > 0.02 * np.percentile(lum[solve], 99)
    # near LEDs: the surface points are integrated from the normals and fitted in depth
    ps = photometric_stereo_near(imgs, true_camera, solve, cal.positions, cal.irradiance,
                                 obj.centre_world, obj.radius)  # fmt: skip
    inner = gt["masks"]["object"] & (gt["coverage"]["object"] > 0.999)
    err = normal_error_deg(ps.normals, gt["normals"], ps.mask & inner)
    assert (ps.mask & inner).sum() > 0.9 * inner.sum()
    assert err.mean() <= bar_deg


@pytest.mark.slow
def test_camera_and_turntable_from_board_views(scene):
    sim = SimCamera(scene, SceneState())
    on = (1.0,) * len(scene.leds)
    views = [i for i, v in enumerate(scene.board.views) if v.mount == "world"]
    dets = [detect_board(sim.radiance(SceneState(levels=on, board_view=i))) for i in views]
    cal = calibrate_camera(dets)
    assert cal.rms <= 0.2  # the bar on a sharp board
    np.testing.assert_allclose(np.diag(cal.camera.K)[:2], np.diag(scene.camera.K)[:2], rtol=1e-3)
    tv = next(i for i, v in enumerate(scene.board.views) if v.mount == "turntable")
    angles = [-30.0, 0.0, 30.0]  # at +-60 deg the markers are too foreshortened to decode
    poses = [
        board_pose(detect_board(sim.radiance(SceneState(angle_deg=a, levels=on, board_view=tv))),
                   cal.camera)[:2]
        for a in angles
    ]  # fmt: skip
    tt = calibrate_turntable(poses, angles)
    assert angular_error_deg(tt.axis, scene.camera.R @ [0.0, 1.0, 0.0]) < 0.2
    assert abs(tt.offset_deg) < 0.2
    cam = cal.camera.with_pose(tt.R_world_to_camera, tt.t_world_to_camera)
    assert np.linalg.norm(cam.centre - scene.camera.position) < 0.01
