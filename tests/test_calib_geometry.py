"""Balls, probes, lights, normals and the turntable axis on frames ray-cast by test_calib_synth
(exact geometry, independent of sim/): each result against the closed form it inverts."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from test_calib_synth import camera, render_balls

from calibrate import (
    ProbeView,
    angular_error_deg,
    calibrate_lights,
    calibrate_turntable,
    environment_features,
    find_highlight,
    find_sphere,
    highlight_to_ray,
    normal_error_deg,
    photometric_stereo,
    probe_to_environment,
    sphere_from_truth,
    sphere_normal_map,
    triangulate,
)
from reconstruct.envmap import Environment, latlong_directions
from rig.errors import CalibrationError, ConfigError

CAM = camera()
SUN = np.array([0.5, 0.6, 0.4]) / np.linalg.norm([0.5, 0.6, 0.4])
BLOB = np.array([-0.7, 0.2, 0.3]) / np.linalg.norm([-0.7, 0.2, 0.3])


def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def make_env(h=128):
    d = latlong_directions(h, 2 * h)
    sky = 0.3 + 0.5 * np.clip(d[..., 1:2], 0, 1) * np.array([0.4, 0.6, 1.0])
    sun = 50 * np.exp(-(1 - d @ SUN) / (1 - np.cos(np.radians(2))))[..., None]
    blob = 2 * np.exp(-(1 - d @ BLOB) / (1 - np.cos(np.radians(10))))[..., None]
    return Environment(sky + sun + blob * np.array([1, 0.5, 0.2]))


ENV = make_env()


def mirror(env):
    def shade(k, P, n, v):
        return env.lookup(2 * np.sum(n * v, 1, keepdims=True) * n - v)

    return shade


def lambert_shade(l_dir=(0.3, 0.5, 0.8)):
    l_dir = _unit(l_dir)

    def shade(k, P, n, v):
        return np.repeat((0.2 + 0.8 * np.clip(n @ l_dir, 0, 1))[:, None], 3, axis=1)

    return shade


# ------------------------------------------------------------------------------------- spheres
@pytest.mark.parametrize("centre", [(0.0, 0.0, 0.0), (0.12, 0.08, 0.0), (-0.15, -0.1, 0.05)])
def test_sphere_fit_recovers_centre_and_distance(centre):
    c, r = np.array(centre), 0.025
    img = render_balls(CAM, [(c, r)], lambda_shade := lambert_shade(), ss=4, background=0.01)
    del lambda_shade
    fit = find_sphere(img, camera=CAM, radius_m=r)
    dist = np.linalg.norm(c - CAM.centre)
    # centre direction to a hundredth of a degree; distance to 0.6% (0.13 px of apparent radius)
    assert angular_error_deg(fit.centre_world - CAM.centre, c - CAM.centre) < 0.02
    assert np.linalg.norm(fit.centre_world - c) < 0.006 * dist
    assert fit.edge_rms_px < 0.2


def test_sphere_outline_is_clipped_or_missing_or_saturated():
    img = render_balls(CAM, [(np.array([0.34, 0.0, 0.0]), 0.04)], lambert_shade(), ss=1)
    with pytest.raises(CalibrationError, match="clipped by the frame edge"):
        find_sphere(img, camera=CAM)
    with pytest.raises(CalibrationError, match="no ball found"):
        find_sphere(np.zeros((480, 640)), camera=CAM)
    flat = render_balls(CAM, [(np.zeros(3), 0.03)], lambda k, P, n, v: np.ones((len(P), 3)), ss=2)
    with pytest.raises(CalibrationError, match="saturated; use a shorter exposure"):
        find_sphere(np.minimum(flat * 5, 1.0), camera=CAM, saturation=1.0)


def test_orthographic_fit_warns():
    img = render_balls(CAM, [(np.zeros(3), 0.03)], lambert_shade(), ss=2)
    with pytest.warns(UserWarning, match="orthographic"):
        fit = find_sphere(img)
    assert fit.camera is None
    assert fit.centre[0] == pytest.approx(CAM.K[0, 2], abs=0.2)


def test_sphere_normal_map_is_exact():
    c, r = np.array([0.1, -0.05, 0.05]), 0.03
    fit = sphere_from_truth(c, r, CAM)
    nm = sphere_normal_map(fit)
    mask = np.linalg.norm(nm, axis=2) > 0.5
    rows, cols = np.nonzero(mask)
    # independent: intersect each pixel's world ray with the sphere
    d = CAM.rays_world(np.column_stack([cols, rows]).astype(float))
    oc = CAM.centre - c
    b = d @ oc
    s = -b - np.sqrt(b * b - (oc @ oc - r * r))
    n = (CAM.centre + s[:, None] * d - c) / r
    assert normal_error_deg(nm, np.zeros_like(nm), mask).size == mask.sum()
    np.testing.assert_allclose(nm[mask], n, atol=1e-9)


# -------------------------------------------------------------------------------------- probes
@pytest.fixture(scope="module")
def probe_views():
    r = 0.03
    out = []
    for eye in ((0.0, 0.0, 1.0), (1.0, 0.0, 0.0)):
        cam = camera(eye=eye)
        c = np.array([0.0, 0.0, 0.0])
        img = render_balls(cam, [(c, r)], mirror(ENV), ss=3)
        out.append(ProbeView(img, find_sphere(img, camera=cam, radius_m=r)))
    return out


def test_probe_single_view(probe_views):
    pe = probe_to_environment(probe_views[:1], height=64)
    assert 0.9 < pe.coverage_fraction < 0.99  # everything but the blind cone behind the ball
    # ... which lights almost nothing the camera sees: a direction at phi from straight behind
    # lights the visible hemisphere of normals in proportion to (1 - cos phi) / 2, so the
    # rim_cos = 0.25 cone (half-angle a = pi - 2 acos 0.25, 29 deg) carries (1 - cos a)^2 / 4
    # = 0.39% of that light (texels are 2.8 deg: the cone's edge is quantised, hence 10%)
    a = np.pi - 2 * np.arccos(0.25)
    assert 1 - pe.lit_fraction == pytest.approx((1 - np.cos(a)) ** 2 / 4, rel=0.1)
    assert pe.advice() == []
    # a view that loses more (a ball seen only to n . v > 0.5) says to add a second view
    narrow = probe_to_environment(probe_views[:1], height=64, rim_cos=0.5)
    assert narrow.lit_fraction < 0.995 and "second probe view" in narrow.advice()[0]
    sun = environment_features(pe.environment)[0]
    assert angular_error_deg(sun, SUN) < 0.5
    truth = ENV.downsample(64).radiance
    rel = np.abs(pe.environment.radiance - truth) / truth
    # smooth regions the ball sees: within 5%; the sun's edge is where the error concentrates
    assert np.median(rel[pe.coverage]) < 0.01
    assert np.mean(rel[pe.coverage]) < 0.05


def test_probe_two_views_fill_the_blind_cone(probe_views):
    pe = probe_to_environment(probe_views, height=64, camera_cone_deg=8.0)
    assert pe.coverage_fraction > 0.999
    assert pe.advice() == []
    truth = ENV.downsample(64).radiance
    rel = np.abs(pe.environment.radiance - truth) / truth
    assert np.mean(rel) < 0.05
    # the direction straight behind the first view's ball is now measured, not filled
    behind = latlong_directions(64, 128) @ np.array([0.0, 0.0, -1.0]) > np.cos(np.radians(5))
    assert pe.coverage[behind].all()
    assert np.median(rel[behind]) < 0.02


def test_probe_orthographic_warns(probe_views):
    img = probe_views[0].image
    with pytest.warns(UserWarning):
        fit = find_sphere(img)
    with pytest.warns(UserWarning, match="orthographically"):
        pe = probe_to_environment([ProbeView(img, fit)], height=32)
    assert pe.orthographic and "calibrate camera" in " ".join(pe.advice())


# -------------------------------------------------------------------------------------- lights
LED_POS = np.array(
    [[0.5, 0.5, 0.7], [-0.6, 0.3, 0.6], [0.0, 0.8, 0.5], [0.7, 0.1, -0.3], [-0.2, 0.4, 0.85]]
)
LED_POS = 1.0 * _unit(LED_POS)  # a 1 m dome about the origin
LED_R = 0.03
INTENSITY = 2.0


def led_frames(chrome_c, diffuse_c, r, albedo=0.8):
    frames = []
    for L in LED_POS:

        def shade(k, P, n, v, L=L):
            if k == 0:  # chrome: does the mirror ray hit the LED sphere?
                d = 2 * np.sum(n * v, 1, keepdims=True) * n - v
                oc = P - L
                b = np.sum(d * oc, 1)
                hit = (b * b - (np.sum(oc * oc, 1) - LED_R**2) > 0) & (b < 0)
                return np.where(hit, INTENSITY / (np.pi * LED_R**2), 0.0)[:, None] * np.ones(3)
            to = L - P
            d2 = np.sum(to * to, 1)
            cos = np.clip(np.sum(n * to, 1) / np.sqrt(d2), 0, None)
            return (albedo / np.pi * INTENSITY / d2 * cos)[:, None] * np.ones(3)

        # the LED's reflection is under a pixel wide: 6 x 6 samples and a 0.6 px lens blur
        frames.append(render_balls(CAM, [(chrome_c, r), (diffuse_c, r)], shade, ss=(6, 3), psf=0.6))
    return frames


@pytest.fixture(scope="module")
def lights_setup():
    chrome_c = np.array([-0.12, -0.04, 0.05])
    diffuse_c = np.array([0.12, -0.04, 0.05])
    r = 0.03
    frames = led_frames(chrome_c, diffuse_c, r)
    lit = sum(frames)
    env_img = render_balls(
        CAM, [(chrome_c, r), (diffuse_c, r)], lambda k, P, n, v: np.ones((len(P), 3)), ss=4
    )
    chrome = find_sphere(env_img, camera=CAM, radius_m=r, near_px=CAM.project(chrome_c))
    diffuse = find_sphere(env_img, camera=CAM, radius_m=r, near_px=CAM.project(diffuse_c))
    return frames, lit, chrome, diffuse, chrome_c, diffuse_c


def mirror_point(c, r, L, eye):
    """The point of a mirror ball (c, r) that reflects L toward eye (fixed-point iteration)."""
    n = _unit(_unit(L - c) + _unit(eye - c))
    for _ in range(20):
        P = c + r * n
        n = _unit(_unit(L - P) + _unit(eye - P))
    return c + r * n


def test_light_directions_positions_and_irradiance(lights_setup):
    frames, _, chrome, diffuse, chrome_c, _ = lights_setup
    cal = calibrate_lights(frames, chrome, diffuse=diffuse, diffuse_albedo=0.8, dome_radius=1.0)
    assert cal.found.all() and cal.refined.all()
    # a box-filtered reflection smaller than a pixel is located to within half a pixel
    true_px = CAM.project(np.array([mirror_point(chrome_c, 0.03, L, CAM.centre) for L in LED_POS]))
    assert np.abs(cal.highlight_px - true_px).max() < 0.5
    # the diffuse ball's shading then pins each direction (exact geometry: 0.1 deg, 1 cm)
    assert angular_error_deg(cal.directions, _unit(LED_POS)).max() < 0.1
    assert np.linalg.norm(cal.positions - LED_POS, axis=1).max() < 0.01
    # irradiance at the object centre: I / |L|^2 = 2 (the dome is 1 m)
    np.testing.assert_allclose(cal.irradiance, INTENSITY, rtol=0.01)
    assert np.all(cal.fit_residual < 0.01)
    pl = cal.point_lights()
    assert pl.directions.shape == (5, 3)


def test_light_directions_from_the_highlight_alone(lights_setup):
    frames, _, chrome, _, chrome_c, _ = lights_setup
    cal = calibrate_lights(frames, chrome, dome_radius=1.0)
    # half a pixel on a 27 px ball is ~1 deg of normal, 2 deg of reflection at worst
    err = angular_error_deg(cal.ball_directions, _unit(LED_POS - chrome_c))
    assert err.max() < 2.0
    assert cal.irradiance is None and "no diffuse ball" in " ".join(cal.advice())


def test_light_without_highlight_is_reported(lights_setup):
    frames, _, chrome, *_ = lights_setup
    dark = np.zeros_like(frames[0])
    cal = calibrate_lights([frames[0], dark], chrome)
    assert cal.found.tolist() == [True, False]
    assert "LED(s) [1]" in cal.advice()[0]
    assert find_highlight(dark, chrome) is None
    with pytest.raises(CalibrationError, match="no LED highlight"):
        calibrate_lights([dark], chrome)


def test_triangulation_from_two_balls(lights_setup):
    frames, _, chrome, diffuse, *_ = lights_setup
    # treat the second ball as chrome too: render it mirror-like for LED 0
    L = LED_POS[0]
    hl = find_highlight(frames[0], chrome)
    p1, d1 = highlight_to_ray(chrome, hl[0])
    c2 = diffuse.centre_world
    # exact ray from the second ball: the normal that reflects the camera ray to L
    v = _unit(CAM.centre - c2)
    n = _unit(_unit(L - c2) + v)
    for _ in range(8):
        P = c2 + diffuse.radius * n
        n = _unit(_unit(L - P) + _unit(CAM.centre - P))
    P = c2 + diffuse.radius * n
    X = triangulate([p1, P], [d1, _unit(L - P)])
    # balls 0.24 m apart, LED 1 m away: 0.1 deg of direction error moves X by ~7 mm
    assert np.linalg.norm(X - L) < 0.02


# ------------------------------------------------------------------------------------- normals
def ps_frames(specular=0.0, n_lights=12, noise=0.0, seed=0):
    rng = np.random.default_rng(seed)
    el = np.radians(rng.uniform(15, 70, n_lights))
    az = np.radians(np.linspace(-160, 160, n_lights) + rng.uniform(-10, 10, n_lights))
    dirs = np.stack([np.cos(el) * np.sin(az), np.sin(el), np.cos(el) * np.cos(az)], axis=1)
    E = rng.uniform(0.8, 1.2, n_lights)
    c, r = np.zeros(3), 0.05
    imgs = []
    for l, e in zip(dirs, E, strict=True):

        def shade(k, P, n, v, l=l, e=e):
            cos = np.clip(n @ l, 0, None)
            h = _unit(l + v)
            spec = specular * 5 * np.clip(np.sum(n * h, 1), 0, None) ** 500 * (cos > 0)
            return ((0.6 / np.pi) * e * cos + spec * e)[:, None] * np.ones(3)

        img = render_balls(CAM, [(c, r)], shade, ss=1)
        imgs.append(img + rng.normal(0, noise, img.shape))
    truth = sphere_normal_map(sphere_from_truth(c, r, CAM), margin_px=1.0)
    return np.array(imgs), dirs * E[:, None], truth


def test_photometric_stereo_lambertian():
    imgs, S, truth = ps_frames()
    mask = np.linalg.norm(truth, axis=2) > 0.5
    ps = photometric_stereo(imgs, S, mask)
    err = normal_error_deg(ps.normals, truth, mask)
    assert err.mean() < 0.2
    np.testing.assert_allclose(np.median(ps.albedo[mask], axis=0), 0.6, rtol=0.01)


def test_photometric_stereo_rejects_highlights():
    imgs, S, truth = ps_frames(specular=1.0)
    mask = np.linalg.norm(truth, axis=2) > 0.5
    robust = normal_error_deg(photometric_stereo(imgs, S, mask).normals, truth, mask)
    plain = normal_error_deg(
        photometric_stereo(imgs, S, mask, method="woodham").normals, truth, mask
    )
    assert robust.mean() < 1.0
    assert plain.mean() > 2 * robust.mean()


def test_photometric_stereo_bad_input():
    imgs, S, truth = ps_frames(n_lights=4)
    mask = np.linalg.norm(truth, axis=2) > 0.5
    with pytest.raises(ConfigError, match="valid: robust, woodham"):
        photometric_stereo(imgs, S, mask, method="magic")
    with pytest.raises(CalibrationError, match="at least 3"):
        photometric_stereo(imgs[:2], S[:2], mask)
    with pytest.raises(CalibrationError, match="4 frames but 3"):
        photometric_stereo(imgs, S[:3], mask)


# ----------------------------------------------------------------------------------- turntable
def test_turntable_axis_offset_and_world_frame():
    # true bench: camera at (0, 0.05, 1) looking at the origin; board on the turntable
    R_wc, t_wc = camera(eye=(0.0, 0.0, 1.0)).R, camera(eye=(0.0, 0.0, 1.0)).t
    offset = 3.0
    R0 = np.diag([1.0, -1.0, -1.0])  # board x -> +X, y -> -Y, facing the camera
    c0 = np.array([0.0, 0.02, 0.12])
    angles = [-60.0, -30.0, 0.0, 30.0, 60.0]
    rng = np.random.default_rng(1)
    poses = []
    for a in angles:
        th = np.radians(a + offset)
        Ry = np.array([[np.cos(th), 0, np.sin(th)], [0, 1, 0], [-np.sin(th), 0, np.cos(th)]])
        Rb = Ry @ R0
        ob = Ry @ c0
        R_bc = R_wc @ Rb
        t_bc = R_wc @ ob + t_wc
        # pose noise typical of a solvePnP: 0.02 deg, 0.1 mm
        dR, _ = cv2.Rodrigues(rng.normal(0, np.radians(0.02), 3))
        poses.append((dR @ R_bc, t_bc + rng.normal(0, 1e-4, 3)))
    tt = calibrate_turntable(poses, angles)
    assert angular_error_deg(tt.axis, R_wc @ [0, 1, 0]) < 0.1
    assert tt.scale == pytest.approx(1.0, abs=2e-3)
    assert tt.offset_deg == pytest.approx(offset, abs=0.1)
    assert np.abs(tt.residual_deg).max() < 0.1
    np.testing.assert_allclose(tt.R_world_to_camera, R_wc, atol=3e-3)
    np.testing.assert_allclose(tt.t_world_to_camera, t_wc, atol=3e-3)
    assert tt.advice() == []


def test_turntable_needs_turning_views():
    R = np.diag([1.0, -1.0, -1.0])
    with pytest.raises(CalibrationError, match="at least 2 angles"):
        calibrate_turntable([(R, np.zeros(3))], [0.0])
    with pytest.raises(CalibrationError, match="does not turn"):
        calibrate_turntable([(R, np.zeros(3)), (R, np.zeros(3))], [0.0, 30.0])


def test_chrome_ball_located_from_its_highlights(lights_setup):
    """A mirror ball whose outline is invisible is found from where it reflects known LEDs."""
    from calibrate import find_spots, mirror_ball_from_highlights

    frames, _, _, diffuse, chrome_c, _ = lights_setup
    exclude = sphere_normal_map(diffuse, margin_px=-3.0).any(axis=2)
    spots = [find_spots(f, exclude=exclude) for f in frames]
    assert [len(s) for s in spots] == [1] * len(frames)
    fit = mirror_ball_from_highlights(np.array([s[0] for s in spots]), LED_POS, CAM, 0.03)
    # highlights are located to a fraction of a pixel: the centre to ~0.2 mm across the view
    err = fit.centre_world - chrome_c
    along = _unit(chrome_c - CAM.centre)
    assert np.linalg.norm(err - (err @ along) * along) < 3e-4
    assert abs(err @ along) < 3e-3
    assert fit.edge_rms_px < 0.5
