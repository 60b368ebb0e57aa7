"""Compact sources in the probe map (issue 11): the sun on the chrome ball is ~1.5 px, under the
2-px Bayer period, so the demosaiced map gets its colour wrong by several percent and a one-pixel
shift of the scene flips the sign; the diffuse ball in the same frame measures it.

The frames are the simulated camera's DNG files of a strip of the default scene (the default
camera's rows and columns around the two balls, so the sun's image on the chrome ball has the
default session's size), captured, processed and calibrated by the CLI (`rig capture --sim`,
`rig process`, `rig calibrate probe`) with the true camera and ball positions."""

from __future__ import annotations

import dataclasses
import json
import re
from importlib import resources

import numpy as np
import pytest

from calibrate import (
    angular_error_deg,
    check_with_diffuse,
    environment_features,
    find_compact_sources,
)
from calibrate.camera import CameraModel
from calibrate.io import camera_doc, write_json
from calibrate.probe import SOURCE_TAIL
from capture.colour import camera_to_rgb_matrix
from capture.exr import read_exr
from capture.plan import load_plan
from reconstruct.brdf import Lambert
from reconstruct.envmap import Environment, latlong_directions, latlong_solid_angles
from reconstruct.render import render
from rig.cli import main
from rig.pipeline.calibration import MAX_REST_SCALE_DEVIATION
from sim.environments import PRESETS, features, make_environment
from sim.scene import load_scene
from sim.sensor import SensorModel, srgb_to_xyz_matrix

#: Bound on the compact source's colour and power error per channel. Measured on these frames
#: (against the disc and the aureole inside the footprint): -0.23 / -0.17 / -0.32% and -0.06 /
#: -0.12 / -0.19% at the two pixel phases, where the chrome ball alone is off by +8.3 / +2.4 /
#: -7.8% and -4.4 / -1.0 / +2.9% (the issue's +7.0 / +2.2 / -7.8% on the default session).
SOURCE_BOUND = 0.005
#: Bound on the diffuse ball's relative RMS residual with the corrected powers (measured 0.7-1.0%;
#: 1.1-7.4% with the chrome ball's powers).
RESIDUAL_BOUND = 0.015
#: Bound on the sun's direction (deg): measured 0.017-0.021 from the diffuse ball, 0.28-0.30
#: from the chrome ball alone (demosaicing moves its centroid).
DIRECTION_BOUND_DEG = 0.05
X0, Y0, WIDTH, HEIGHT = 90, 330, 620, 120  # the strip of the default 800 x 600 image
#: the default plan's environment bracket (s)
ENV_EXPOSURES = next(b for b in load_plan(None).blocks if b.name == "environment").exposures_s


def strip_scene(tmp_path, shift_px: int, chrome_reflectance: float = 1.0):
    """The default scene cropped to the strip (principal point moved with the crop), shifted by
    ``shift_px`` columns; the object shrunk out of the way (it plays no part here)."""
    text = resources.files("sim").joinpath("defaults/scene.toml").read_text("utf-8")
    sc = load_scene(None)
    subs = {
        r"^width = \d+": f"width = {WIDTH}",
        r"^height = \d+": f"height = {HEIGHT}",
        r"^cx = [\d.]+": f"cx = {sc.K[0][2] - X0 + shift_px}",
        r"^cy = [\d.]+": f"cy = {sc.K[1][2] - Y0}",
        r"^radius = 0.09": "radius = 0.02",
        r"^reflectance = 1.0": f"reflectance = {chrome_reflectance}",
    }
    for pattern, repl in subs.items():
        text, n = re.subn(pattern, repl, text, count=1, flags=re.M)
        assert n == 1, pattern
    path = tmp_path / f"scene{shift_px}-{chrome_reflectance}.toml"
    path.write_text(text)
    return path, load_scene(path)


def to_processed(scene) -> np.ndarray:
    """(3, 3) simulator radiance (linear sRGB) -> the processed frames' ACEScg units, by the
    processing chain's own matrices: the sensor (sRGB -> XYZ -> camera RGB, electrons, DN) and
    `rig process` (DNG ColorMatrix1 / AsShotNeutral -> ACEScg through colour-science)."""
    s = SensorModel()
    units = s.gain * s.electrons_per_unit / (s.white_level - s.black_level)
    cm = np.asarray(s.color_matrix, float)
    return camera_to_rgb_matrix(cm, s.as_shot_neutral, "ACEScg") @ cm @ srgb_to_xyz_matrix() * units


def true_compact_power(scene, direction, footprint_deg) -> np.ndarray:
    """The sun's sum of L dw (disc and the aureole inside the footprint, i.e. the map minus the
    same map without a sun) in the processed frames' units."""
    spec = scene.environment
    name, h = str(spec["name"]), int(spec["height"])
    with_sun = make_environment(name, height=h, seed=int(spec["seed"]))
    no_sun = make_environment(dataclasses.replace(PRESETS[name], sun=None), height=h,
                              seed=int(spec["seed"]))  # fmt: skip
    cap = with_sun.directions @ direction > np.cos(np.radians(footprint_deg))
    excess = (with_sun.weighted - no_sun.weighted)[cap].sum(axis=0) * float(spec["scale"])
    return to_processed(scene) @ excess


def calibrate_probe(root, name, config=None):
    args = ["calibrate", "probe", "--session", name, "--sessions-dir", str(root), "--no-progress"]
    assert main(args + (["--config", str(config)] if config else [])) == 0
    cal = root / name / "calibration"
    doc = json.loads((cal / "probe.json").read_text())
    env, meta = read_exr(cal / "environment.exr", with_metadata=True)
    return doc, env, meta


def strip_session(tmp, shift_px: int, chrome_reflectance: float = 1.0):
    """Capture and process the strip's environment frame (the default plan's bracket) and give
    it the true camera.json and probes.json (as `rig calibrate camera` / `lights` write them)."""
    root = tmp / "sessions"
    plan = tmp / "plan.toml"
    plan.write_text(f'[[block]]\nname = "environment"\nlights = ["environment"]\n'
                    f"exposures_s = {list(ENV_EXPOSURES)}\n")  # fmt: skip
    path, scene = strip_scene(tmp, shift_px, chrome_reflectance)
    name = f"s{shift_px}-{chrome_reflectance}"
    d = ["--session", name, "--sessions-dir", str(root), "--no-progress"]
    assert main(["capture", "--sim", "--scene", str(path), "--plan", str(plan), *d]) == 0
    assert main(["process", *d]) == 0
    c = scene.camera
    cam = CameraModel(c.K, c.dist, (c.width, c.height), c.R, c.t)
    cal = root / name / "calibration"
    write_json(cal / "camera.json", camera_doc(cam, pose_source="truth"))
    write_json(cal / "probes.json", {"format": "rig-probes/1",
               "chrome_ball": {"center_m": list(scene.chrome_center),
                               "radius_m": scene.chrome_radius},
               "diffuse_ball": {"center_m": list(scene.diffuse_center),
                                "radius_m": scene.diffuse_radius,
                                "albedo": scene.diffuse_albedo[0]}})  # fmt: skip
    return scene, root, name


@pytest.fixture(scope="module")
def sessions(tmp_path_factory):
    """{shift px: (scene, sessions root, name, probe.json, environment)} at two pixel phases."""
    tmp = tmp_path_factory.mktemp("probe")
    out = {}
    for shift in (0, 1):
        scene, root, name = strip_session(tmp, shift)
        out[shift] = (scene, root, name, *calibrate_probe(root, name)[:2])
    return out


def _errors(scene, doc):
    (src,) = doc["compact_sources"]
    truth = true_compact_power(scene, np.asarray(src["direction"]), src["footprint_deg"])
    return (np.asarray(src["power"]) / truth - 1, np.asarray(src["power_from_map"]) / truth - 1)


def test_sun_colour_and_power_from_the_diffuse_ball(sessions):
    scene, _, _, doc, env = sessions[0]
    err, _ = _errors(scene, doc)
    assert np.abs(err).max() <= SOURCE_BOUND, err
    # the power as the map's luminance sees it (the sum over channels) too
    assert abs(err.mean()) <= SOURCE_BOUND
    chk = doc["diffuse_check"]
    assert max(chk["residual_after"]) <= RESIDUAL_BOUND
    assert max(chk["residual_after"]) < max(chk["residual_before"])
    # the map holds the corrected power: the sun's texels sum to the source's power (+ the rest)
    (src,) = doc["compact_sources"]
    e = Environment(env.astype(float))
    near = e.directions @ np.asarray(src["direction"]) > np.cos(np.radians(src["footprint_deg"]))
    assert np.all(e.weighted[near].sum(axis=0) >= 0.99 * np.asarray(src["power"]))
    assert doc["space"] == "ACEScg" and doc["chrome_reflectance"] == [1.0, 1.0, 1.0]
    sun = features(scene.environment["name"], seed=int(scene.environment["seed"])).sun
    assert angular_error_deg(np.asarray(src["direction"]), sun) <= DIRECTION_BOUND_DEG
    assert angular_error_deg(np.asarray(src["direction_from_map"]), sun) > DIRECTION_BOUND_DEG


def test_one_pixel_shift_does_not_flip_the_colour(sessions):
    errs = {k: _errors(v[0], v[3]) for k, v in sessions.items()}
    for err, _ in errs.values():
        assert np.abs(err).max() <= SOURCE_BOUND, err
    # the frames do alias: the chrome ball alone is off beyond the bound at some phase
    assert max(np.abs(m).max() for _, m in errs.values()) > SOURCE_BOUND


def test_chrome_reflectance_round_trip(sessions, tmp_path):
    _, root, name, _, env1 = sessions[0]
    cfg = tmp_path / "rig.toml"
    cfg.write_text("[probes]\nchrome_reflectance = [0.7, 0.8, 0.9]\n")
    doc, env, header = calibrate_probe(root, name, cfg)
    assert doc["chrome_reflectance"] == [0.7, 0.8, 0.9]
    assert json.loads(header["rig:chrome_reflectance"]) == [0.7, 0.8, 0.9]
    # away from the compact source the map is the ball's image divided by the reflectance
    (src,) = doc["compact_sources"]
    e = Environment(env.astype(float))
    away = e.directions @ np.asarray(src["direction"]) < np.cos(
        np.radians(src["footprint_deg"] + 3)
    )
    np.testing.assert_allclose(env.reshape(-1, 3)[away] * [0.7, 0.8, 0.9],
                               env1.reshape(-1, 3)[away], rtol=1e-5, atol=1e-6)  # fmt: skip
    calibrate_probe(root, name)  # back to the default for the other tests


def test_bad_chrome_reflectance_is_one_clear_error(sessions, tmp_path, capsys):
    _, root, name, *_ = sessions[0]
    cfg = tmp_path / "rig.toml"
    cfg.write_text("[probes]\nchrome_reflectance = [0.7, 1.5, 0.9]\n")
    args = ["calibrate", "probe", "--session", name, "--sessions-dir", str(root), "--no-progress"]
    assert main([*args, "--config", str(cfg)]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "probes.chrome_reflectance = [0.7, 1.5, 0.9] is not allowed" in err[0]


# ------------------------------------------------------------------- the numerical core, closed forms
def smeared_source_map(height, direction, power, sigma_deg, sky):
    """A uniform sky (C,) plus a source of `power` (C,) spread as a von Mises-Fisher lobe of
    angular sigma ``sigma_deg`` (normalised on the map's own quadrature, so sum L dw is exact)."""
    d = latlong_directions(height, 2 * height).reshape(-1, 3)
    dw = latlong_solid_angles(height, 2 * height).reshape(-1)
    lobe = np.exp((d @ direction - 1.0) / np.radians(sigma_deg) ** 2)
    lobe /= np.sum(lobe * dw)
    L = np.asarray(sky, float) + lobe[:, None] * np.asarray(power, float)
    return Environment(L.reshape(height, 2 * height, 3))


SUN_DIR = np.array([0.4, 0.7, 0.6]) / np.linalg.norm([0.4, 0.7, 0.6])
SUN_E = np.array([900.0, 820.0, 700.0])
SKY = np.array([0.3, 0.4, 0.6])


def test_compact_source_power_and_direction_from_a_smeared_map():
    env = smeared_source_map(64, SUN_DIR, SUN_E, 3.0, SKY)
    found = find_compact_sources(env)
    (src,) = found.sources
    # the footprint's tail holds SOURCE_TAIL of a Gaussian's power at most
    np.testing.assert_allclose(src.from_map, SUN_E, rtol=2 * SOURCE_TAIL)
    assert angular_error_deg(src.direction, SUN_DIR) < 0.05
    # the footprint is set to the background (the sky, up to the lobe's tail beyond it, which
    # is below SOURCE_TAIL of the peak); the rest of the map is untouched
    np.testing.assert_allclose(src.background, SKY, rtol=2e-3)
    fp = found.footprint
    np.testing.assert_array_equal(
        found.rest.radiance[fp], np.broadcast_to(src.background, (fp.sum(), 3))
    )
    np.testing.assert_array_equal(found.rest.radiance[~fp], env.radiance[~fp])
    peak = env.radiance.max(axis=(0, 1)) - SKY
    assert np.all(env.radiance[~fp] - SKY <= SOURCE_TAIL * peak)
    # the rebuilt map holds the power at the source's direction, exactly
    rebuilt = found.environment()
    np.testing.assert_allclose(rebuilt.power(), found.rest.power() + src.power, rtol=1e-12)
    assert angular_error_deg(environment_features(rebuilt)[0], SUN_DIR) < 180 / 64


def test_a_wide_bright_region_is_not_a_compact_source():
    env = smeared_source_map(64, SUN_DIR, SUN_E, 15.0, SKY)  # a softbox, resolved by the probe
    found = find_compact_sources(env)
    assert found.sources == () and not found.footprint.any()
    np.testing.assert_array_equal(found.environment().radiance, env.radiance)
    dim = smeared_source_map(64, SUN_DIR, 1e-4 * SUN_E, 3.0, SKY)  # peak 14x the sky
    assert find_compact_sources(dim).sources == ()


LAMP_DIR = np.array([-0.6, 0.2, 0.75]) / np.linalg.norm([-0.6, 0.2, 0.75])
LAMP_E = np.array([150.0, 130.0, 90.0])


def test_a_sun_and_a_lamp_are_both_recovered():
    sun = smeared_source_map(64, SUN_DIR, SUN_E, 3.0, SKY)
    lamp = smeared_source_map(64, LAMP_DIR, LAMP_E, 2.0, 0 * SKY)
    found = find_compact_sources(Environment(sun.radiance + lamp.radiance))
    assert len(found.sources) == 2  # brightest first
    # measured: 5e-5 and 1e-3 deg, powers within 5e-6 (the tail outside each footprint)
    assert angular_error_deg(found.sources[0].direction, SUN_DIR) < 0.005
    assert angular_error_deg(found.sources[1].direction, LAMP_DIR) < 0.005
    np.testing.assert_allclose(found.sources[0].from_map, SUN_E, rtol=1e-5)
    np.testing.assert_allclose(found.sources[1].from_map, LAMP_E, rtol=1e-5)
    # the diffuse ball measures both at once
    rng = np.random.default_rng(2)
    n = rng.normal(size=(3000, 3))
    n = n[n[:, 2] > 0.1] / np.linalg.norm(n[n[:, 2] > 0.1], axis=1, keepdims=True)
    a = np.array([0.8, 0.8, 0.8])
    y = render(Lambert(albedo=tuple(a)), n, found.rest) + a / np.pi * (
        np.clip(n @ SUN_DIR, 0, None)[:, None] * SUN_E + np.clip(n @ LAMP_DIR, 0, None)[:, None]
        * LAMP_E
    )  # fmt: skip
    fixed, check = check_with_diffuse(found, n, y, a)
    # the solve uses the found directions (measured within 3e-6 of the true powers)
    np.testing.assert_allclose(fixed.sources[0].power, SUN_E, rtol=1e-5)
    np.testing.assert_allclose(fixed.sources[1].power, LAMP_E, rtol=1e-5)
    assert check.constrained.all()


def test_diffuse_ball_solves_the_source_power_in_closed_form():
    """A Lambertian ball under a uniform sky L0 and a point source E at s has radiance
    a / pi (pi L0 + E max(0, n . s)); the map's own (wrong) power is replaced by E."""
    env = smeared_source_map(64, SUN_DIR, SUN_E * [1.07, 1.02, 0.92], 3.0, SKY)
    found = find_compact_sources(env)
    rng = np.random.default_rng(1)
    n = rng.normal(size=(3000, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    n = n[n[:, 2] > 0.1]  # the side a camera on +Z sees
    albedo = np.array([0.8, 0.7, 0.6])
    src = found.sources[0]
    rest = render(Lambert(albedo=tuple(albedo)), n, found.rest)  # a / pi x the quadrature of pi L0
    y = rest + albedo / np.pi * np.clip(n @ src.direction, 0, None)[:, None] * SUN_E
    fixed, check = check_with_diffuse(found, n, y, albedo)
    np.testing.assert_allclose(fixed.sources[0].power, SUN_E, rtol=1e-9)
    np.testing.assert_array_equal(fixed.sources[0].from_diffuse, fixed.sources[0].power)
    np.testing.assert_array_equal(fixed.sources[0].from_map, src.from_map)
    assert check.constrained.all() and check.residual_after.max() < 1e-9
    assert check.residual_before.min() > 0.01
    np.testing.assert_allclose(check.rest_scale, 1.0, atol=1e-9)
    # the diffuse ball on the far side does not see the source: the map's power stays
    back = n * [1, 1, -1]
    back = back[back @ src.direction < 0]
    y_back = render(Lambert(albedo=tuple(albedo)), back, found.rest)
    fixed, check = check_with_diffuse(found, back, y_back, albedo)
    assert not check.constrained.any() and fixed.sources[0].from_diffuse is None
    np.testing.assert_array_equal(fixed.sources[0].power, src.from_map)


def test_a_dim_chrome_ball_is_caught_and_corrected_by_its_reflectance(tmp_path, capsys):
    """A ball of reflectance 0.8 calibrated as a perfect mirror: the diffuse ball sees more light
    than the map holds and the report says to check chrome_reflectance; set to 0.8 in rig.toml,
    the map and the sun's power are right again."""
    scene, root, name = strip_session(tmp_path, 0, chrome_reflectance=0.8)
    capsys.readouterr()
    doc, _, _ = calibrate_probe(root, name)
    assert doc["quality"] == "POOR"
    assert any("check [probes] chrome_reflectance" in a for a in doc["advice"])
    # the map is 0.8 x too dark: the ball sees ~1 / 0.8 of its light (measured 1.26-1.27)
    np.testing.assert_allclose(doc["diffuse_check"]["rest_scale"], 1 / 0.8, rtol=0.03)
    assert min(doc["diffuse_check"]["rest_scale"]) > 1 + MAX_REST_SCALE_DEVIATION
    assert "quality: POOR" in capsys.readouterr().out
    cfg = tmp_path / "rig.toml"
    cfg.write_text("[probes]\nchrome_reflectance = 0.8\n")
    doc, _, _ = calibrate_probe(root, name, cfg)
    assert doc["quality"] == "GOOD", doc["advice"]
    err, _ = _errors(scene, doc)
    assert np.abs(err).max() <= SOURCE_BOUND, err
