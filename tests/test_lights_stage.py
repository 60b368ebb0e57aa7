"""LEDs behind the object (issue 22): the stage's mechanical layout registered to the LEDs the
chrome ball calibrates, checked against the simulator's true LED positions; the simulator's
rendering of back-lit LEDs (seen beside the object, hidden behind it)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from calibrate import (
    GRAZING_HIGHLIGHT_DEG,
    LightCalibration,
    angular_error_deg,
    calibrate_stage,
    highlight_angle_deg,
    locate_probes,
    register_stage,
)
from calibrate.camera import CameraModel
from rig.config import load_config
from sim.camera import SceneState, SimCamera
from sim.scene import load_scene

#: the default bench's LEDs used here: eight of the rings, the three behind the object that the
#: ball still calibrates (24-26) and the two it cannot (27, 28: highlights at ~75 deg)
CHANNELS = [0, 3, 4, 11, 12, 16, 19, 20, 24, 25, 26, 27, 28]
BEHIND = [27, 28]
#: the stage as mounted: turned 1.5 deg about a tilted axis through the dome's centre, which
#: moves each LED ~26 mm from the bench file's position
MOUNT = Rotation.from_rotvec(np.radians(1.5) * np.array([0.3, 1.0, 0.2]) / np.sqrt(1.13))


def test_register_stage_recovers_a_rigid_motion():
    gen = np.random.default_rng(3)
    nominal = gen.normal(size=(7, 3))
    R = Rotation.from_rotvec([0.2, -0.4, 0.1]).as_matrix()
    t = np.array([0.01, -0.02, 0.03])
    reg = register_stage(nominal, nominal @ R.T + t, leds=range(7))
    np.testing.assert_allclose(reg.rotation, R, atol=1e-12)
    np.testing.assert_allclose(reg.translation, t, atol=1e-12)
    assert reg.residual_m.max() < 1e-12
    assert reg.rotation_deg == pytest.approx(np.degrees(np.linalg.norm([0.2, -0.4, 0.1])))
    # one LED off by 5 mm along x shows in the residuals, not hidden by the fit
    moved = nominal @ R.T + t
    moved[2, 0] += 0.005
    assert register_stage(nominal, moved).residual_m.argmax() == 2


@pytest.fixture(scope="module")
def mounted():
    """Single-LED radiance frames of CHANNELS with the stage turned by MOUNT (the truth), and
    the bench file's nominal positions of those LEDs."""
    nominal = load_config(None).lightstage.led_positions[CHANNELS]
    truth = MOUNT.apply(nominal)
    scene = load_scene(None, led_positions=truth)
    sim = SimCamera(scene, SceneState())
    frames = {}
    for k in range(len(CHANNELS)):
        levels = [0.0] * len(CHANNELS)
        levels[k] = 1.0
        frames[k] = sim.radiance(SceneState(levels=tuple(levels)))
    c = scene.camera
    camera = CameraModel(c.K, c.dist, (c.width, c.height), c.R, c.t)
    return scene, sim, camera, nominal, frames


def test_leds_behind_the_object_from_the_registered_stage(mounted):
    scene, sim, camera, nominal, frames = mounted
    pr = locate_probes(frames, camera, nominal, chrome_radius_m=scene.chrome_radius,
                       diffuse_radius_m=scene.diffuse_radius)  # fmt: skip
    # the LEDs in the frame (26-28, beside the object) locate nothing (the LED itself would be
    # taken for its highlight); the others find the ball within 2 mm (measured 2.0 mm: the
    # nominal layout it is located by is 26 mm off)
    assert [CHANNELS[k] for k in pr.highlights_used] == CHANNELS[:10]
    assert np.linalg.norm(pr.chrome.centre_world - scene.chrome_center) < 3e-3
    dome = float(np.mean(np.linalg.norm(nominal, axis=1)))
    cal = calibrate_stage([frames[k] for k in sorted(frames)], nominal, pr.chrome,
                          diffuse=pr.diffuse, diffuse_albedo=scene.diffuse_albedo,
                          dome_radius=dome)  # fmt: skip
    behind = [CHANNELS.index(k) for k in BEHIND]
    assert np.flatnonzero(cal.stage_model).tolist() == behind
    assert cal.calibrated.all() and not cal.found[behind].any()
    # their highlights would be near the ball's rim: 74.7 / 75.2 deg from the view
    angle = highlight_angle_deg(pr.chrome, nominal)
    assert np.all(angle[behind] > GRAZING_HIGHLIGHT_DEG) and angle[behind].min() > 74
    truth = sim.ground_truth(SceneState(levels=(1.0,) * len(CHANNELS)))["lights"]
    true_pos = np.asarray(truth["positions"])
    reg = cal.registration
    # the registration finds the mounting: 1.5 deg (measured 1.48), residuals 1-4 mm (the
    # highlight LEDs' own calibration error)
    assert reg["rotation_deg"] == pytest.approx(1.5, abs=0.15)
    assert reg["residual_rms_m"] < 4e-3  # measured 1.8 mm
    # the LEDs behind the object land as close to the truth as the LEDs the ball calibrates
    # (measured 5.5 / 5.1 mm against 1.2-11.3 mm; the chrome ball, located by the nominal layout,
    # is 2 mm off), where the bench file's positions are 26 mm off
    off = np.linalg.norm(cal.positions - true_pos, axis=1)
    assert off[behind].max() < 8e-3 and off[behind].max() <= off[~cal.stage_model].max(), off
    assert np.linalg.norm(nominal[behind] - true_pos[behind], axis=1).min() > 0.02
    err = angular_error_deg(cal.directions, np.asarray(truth["directions_from_object"]))
    assert err[behind].max() < 0.5, err  # measured 0.31 deg; the issue-5 bar is 0.5 deg
    # the simulated LEDs are alike: the median intensity over r^2 is their irradiance (measured
    # 0.2% off); the diffuse ball sees both and agrees to 3.4% / 2.9% (its lit crescent)
    irr = np.asarray(truth["irradiance_at_object"])
    np.testing.assert_allclose(cal.irradiance[behind].mean(axis=1), irr[behind], rtol=0.01)
    seen = [c for c in reg["diffuse_check"] if c is not None]
    assert len(seen) == 2 and all(abs(c - 1) < 0.05 for c in seen), reg["diffuse_check"]
    # lights.json keeps which LEDs came from where, and the registration
    back = LightCalibration.from_dict(cal.to_dict())
    assert back.stage_model.tolist() == cal.stage_model.tolist()
    assert back.registration["from_stage_model"] == behind


def test_backlit_leds_render_as_a_camera_sees_them():
    """An LED straight behind the object is hidden by it (only the rim it lights shows); one
    beside the object in the frame is seen at its full radiance (a sensor clips it: 1415 white
    levels / s x 0.032 s is 45 x full scale); the object's front, which it does not light, is
    black."""
    pos = np.array([[0.0, 0.0, -1.0], [-0.321, 0.342, -0.883]])
    scene = load_scene(None, led_positions=pos)
    sim = SimCamera(scene, SceneState())
    hidden = sim.radiance(SceneState(levels=(1.0, 0.0))).mean(axis=2)
    beside = sim.radiance(SceneState(levels=(0.0, 1.0))).mean(axis=2)
    uv = scene.camera.project(pos)
    u0, v0 = np.round(uv[0]).astype(int)
    assert hidden[v0 - 40 : v0 + 41, u0 - 40 : u0 + 41].max() == 0.0  # object's front, LED hidden
    assert hidden.max() < 0.1 * scene.led_radiance  # the lit rim only, no LED sphere anywhere
    u1, v1 = np.round(uv[1]).astype(int)
    assert beside[v1, u1] == pytest.approx(scene.led_radiance, rel=1e-6)
    # and it lights the object's rim on its side (the grazing observations)
    assert beside[v0 - 110 : v0 + 110, u0 - 110 : u0].max() > 0.0
