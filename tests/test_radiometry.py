"""Issue 11's radiometry: noise weights against a Monte Carlo of the sensor, the silhouette margin,
the report scored in one colour space with no scale, and perspective views at the command line."""

from __future__ import annotations

import json

import numpy as np
import pytest

from capture.exr import read_exr, write_exr
from capture.hdr import NoiseModel, merge_exposures
from reconstruct import Lambert, render, render_sphere_normals
from reconstruct.bases import make_basis
from reconstruct.colourspace import rgb_matrix
from reconstruct.fit import FittedBRDF
from rig.pipeline.frames import fit_mask, frame_noise_weights
from rig.report.session_report import novel_lighting_section

GAIN, READ, SCALE = 0.5, 2.0, 15871.0  # the default simulated sensor (DN/e-, DN, DN of X = 1)


def test_noise_weights_are_the_inverse_variance_of_the_merged_bracket():
    """Merge 4000 simulated brackets (Poisson electrons + Gaussian read noise, noise-optimal
    weights) at three rates, one of them saturating the longest exposure: the empirical variance
    of the merged value matches 1 / weight within the Monte Carlo's own error (+-5% at 4000)."""
    rng = np.random.default_rng(0)
    times = np.array([0.002, 0.008, 0.032])
    rates = np.array([2.0, 20.0, 60.0])  # X per second; 60 saturates at 32 ms (X = 1.9)
    n = 4000
    model = NoiseModel(GAIN, READ, SCALE)
    merged = []
    for _ in range(n):
        x = rates[None, :] * times[:, None]  # (T, R) expected X
        electrons = rng.poisson(np.minimum(x, 1.0) * SCALE / GAIN)
        dn = electrons * GAIN + rng.normal(0.0, READ, x.shape)
        xs = np.minimum(dn / SCALE, 1.0)
        sat = x >= 1.0
        hdr = merge_exposures(xs[:, None, :, None], times, sat[:, None, :], noise=model)
        merged.append(hdr.radiance[0, :, 0])
    var = np.var(np.asarray(merged, float), axis=0)
    # flat images (the 5 x 5 smoothing keeps them), one per rate
    w = np.array([frame_noise_weights(np.full((9, 9, 3), r), times, GAIN, READ, SCALE)[4, 4]
                  for r in rates])  # fmt: skip
    np.testing.assert_allclose(1.0 / w, var, rtol=0.05)
    # and a bright pixel is worth less than a dim one (frames count by information)
    assert w[0] > w[1] > w[2]


def test_fit_mask_drops_the_outline_band():
    yy, xx = np.mgrid[0:41, 0:41]
    disc = (yy - 20) ** 2 + (xx - 20) ** 2 <= 15**2
    inner = fit_mask(disc, 2.5)
    assert inner.sum() < disc.sum() and np.all(disc[inner])
    # every kept pixel is more than 2.5 px from every background pixel
    bg = np.argwhere(~disc)
    for p in np.argwhere(inner)[::37]:
        assert np.min(np.hypot(*(bg - p).T)) > 2.5
    ring = disc & ~inner
    r = np.hypot(*(np.argwhere(ring) - 20).T)
    assert r.min() > 15 - 3.5  # only the outer band is dropped


def _truth_session(tmp_path, material: dict, space: str = "linear-sRGB"):
    root = tmp_path / "s"
    (root / "truth").mkdir(parents=True)
    doc = {"object": {"material": material, "colour_space": space}}
    (root / "truth" / "scene.json").write_text(json.dumps(doc))
    return root


def test_report_scores_a_fit_equal_to_the_truth_in_another_space_as_exact(tmp_path):
    """A fit equal to T x truth (T = sRGB -> ACEScg), stored as ACEScg, scores < 1% unscaled
    with channel factors 1.00; read as if it were sRGB (the old report), it is > 10% off."""
    albedo = np.array([0.45, 0.20, 0.08])
    root = _truth_session(tmp_path, {"model": "lambert", "albedo": albedo.tolist()})
    basis = make_basis("halfdiff", n_theta_h=5, n_theta_d=1, n_phi_d=1)
    coef = np.zeros((3, basis.n_functions))
    coef[:, 0] = rgb_matrix("linear-sRGB", "ACEScg") @ albedo  # the Lambertian term is a / pi
    fit = FittedBRDF(basis, coef, colour_space="ACEScg")
    numbers: dict = {}
    section = novel_lighting_section(root, fit, numbers)
    for env in ("sunny", "sunset"):
        assert numbers[f"novel.{env}.rel_rmse_vs_truth"] < 0.01
        np.testing.assert_allclose(numbers[f"novel.{env}.channel_factor"], 1.0, atol=2e-3)
    assert section.status == "ok"
    wrong: dict = {}
    mislabelled = FittedBRDF(basis, coef, colour_space="linear-sRGB")
    assert novel_lighting_section(root, mislabelled, wrong).status == "bad"
    assert min(wrong[f"novel.{e}.rel_rmse_vs_truth"] for e in ("sunny", "sunset")) > 0.10


def test_render_with_a_camera_uses_its_perspective_views(tmp_path):
    """`rig render --camera` renders what `render` gives with the camera's pixel views."""
    from calibrate.camera import CameraModel
    from calibrate.io import camera_doc, write_json
    from capture.video import _pixel_views
    from rig.cli import main

    size = 32
    n = render_sphere_normals(size)
    mask = np.linalg.norm(n, axis=2) > 0.5
    K = np.array([[40.0, 0, size / 2], [0, 40.0, size / 2], [0, 0, 1]])
    R = np.diag([1.0, -1.0, -1.0])  # at +Z looking toward -Z (OpenCV axes)
    cam = CameraModel(K, np.zeros(5), (size, size), R, np.array([0.0, 0.0, 0.4]))
    write_json(tmp_path / "camera.json", camera_doc(cam, pose_source="test"))
    brdf = FittedBRDF(make_basis("halfdiff", n_theta_h=5, n_theta_d=1, n_phi_d=1),
                      np.tile([0.3, 0.0, 0.2, 0.4, 0.1, 0.0], (3, 1)))  # fmt: skip
    from reconstruct.brdffile import save_brdf
    from sim.environments import make_environment

    save_brdf(tmp_path / "m.npz", brdf)
    env = make_environment("sunny", height=16, seed=0)
    write_exr(tmp_path / "env.exr", env.radiance.astype(np.float32))
    write_exr(tmp_path / "n.exr", n.astype(np.float32))
    args = ["render", "--brdf", str(tmp_path / "m.npz"), "--normals", str(tmp_path / "n.exr"),
            "--env", str(tmp_path / "env.exr"), "--env-height", "16"]  # fmt: skip
    assert main([*args, "--out", str(tmp_path / "o.exr")]) == 0
    assert main([*args, "--camera", str(tmp_path / "camera.json"),
                 "--out", str(tmp_path / "p.exr")]) == 0  # fmt: skip
    views = np.zeros(n.shape)
    views[mask] = _pixel_views(cam, mask)
    from reconstruct.envmap import Environment

    env16 = Environment(read_exr(tmp_path / "env.exr"))
    expected = render(brdf, n, env16, views)
    persp, ortho = read_exr(tmp_path / "p.exr"), read_exr(tmp_path / "o.exr")
    np.testing.assert_allclose(persp, expected, rtol=1e-5, atol=1e-6)
    assert np.max(np.abs(persp - ortho)) > 0.02 * np.max(ortho)  # the views matter
    # a camera of another size than the normal map is refused with both sizes named
    small = CameraModel(K, np.zeros(5), (16, 16), R, np.array([0.0, 0.0, 0.4]))
    write_json(tmp_path / "small.json", camera_doc(small, pose_source="test"))
    with pytest.raises(Exception, match=r"camera's image is 16x16 but the normal map is 32x32"):
        from rig.pipeline.inputs import camera_views

        camera_views(str(tmp_path / "small.json"), mask)


def test_lambertian_colour_space_of_an_image_fit_is_the_images(tmp_path):
    """`rig reconstruct --image` records the space the image declares (rig:space) and refuses
    an environment map declaring another."""
    from reconstruct.brdffile import load_brdf
    from rig.cli import main
    from sim.environments import make_environment

    n = render_sphere_normals(24)
    env = make_environment("overcast", height=8, seed=0)
    img = render(Lambert((0.5, 0.4, 0.3)), n, env)
    write_exr(tmp_path / "i.exr", img.astype(np.float32), {"rig:space": json.dumps("ACEScg")})
    write_exr(tmp_path / "n.exr", n.astype(np.float32))
    write_exr(tmp_path / "e.exr", env.radiance.astype(np.float32),
              {"rig:space": json.dumps("ACEScg")})  # fmt: skip
    args = ["reconstruct", "--image", str(tmp_path / "i.exr"), "--normals",
            str(tmp_path / "n.exr"), "--env", str(tmp_path / "e.exr"), "--env-height", "8",
            "--out", str(tmp_path / "m.npz")]  # fmt: skip
    assert main(args) == 0
    assert load_brdf(tmp_path / "m.npz").colour_space == "ACEScg"
    write_exr(tmp_path / "e.exr", env.radiance.astype(np.float32),
              {"rig:space": json.dumps("sRGB")})  # fmt: skip
    assert main(args) == 1  # one clear error: the inputs declare different spaces


def test_nonnegative_penalty_removes_negative_values_at_little_cost():
    """A single image of a rough metal under a sun: the plain sparse fit dips below zero at
    grazing pairs (2.8% of the verdict's samples, measured); with the active-set penalty of
    reconstruct.nonnegative at most 0.1% stay negative (0.00% measured) and every channel's
    residual rises by less than 0.1 point (0.01-0.04 measured)."""
    from reconstruct import CookTorrance, fit_brdf
    from reconstruct.plausibility import plausibility
    from sim.environments import make_environment

    n = render_sphere_normals(32)
    mask = np.linalg.norm(n, axis=2) > 0.5
    env = make_environment("sunny", height=16, seed=0)
    img = render(CookTorrance(0.0, (0.95, 0.7, 0.4), 0.3, "none"), n, env)
    plain = fit_brdf(img[mask], n[mask], env, rng=0, nonnegative=False)
    kept = fit_brdf(img[mask], n[mask], env, rng=0)
    assert plausibility(plain).negative_fraction > 0.01
    assert plausibility(kept).negative_fraction <= 0.001
    for a, b in zip(plain.diagnostics["channels"], kept.diagnostics["channels"], strict=True):
        assert b["residual_rel"] - a["residual_rel"] < 0.001
        assert b["nonnegative"]["negative_after"] <= 0.001 < b["nonnegative"]["negative_before"]
