"""Real photographs (issue 24): the simulated image set (sim.imageset), per-frame validity in the
spatial fit and validation, relative radiometry, and shape and material together
(calibrate.refine)."""

import json
import math

import cv2
import numpy as np
import pytest
from scipy.optimize import nnls
from scipy.spatial.transform import Rotation

from calibrate.refine import angle_deg, lambertian_light_scales, lambertian_start, refine_normals
from capture.exr import read_exr
from capture.response import metadata_encoding
from reconstruct.brdf import Lambert
from reconstruct.brdffile import load_brdf
from reconstruct.envmap import PointLights
from reconstruct.multiframe.frames import Frame
from reconstruct.plausibility import plausibility
from reconstruct.render import render_sphere_normals
from reconstruct.svbrdf import batched_nnls, fit_spatial, spatial_rows
from rig.cli import main
from rig.pipeline.validate import (
    FramesWithNormals,
    calibrate_light,
    fold_lights_ps,
    fold_lights_refined,
    lambertian_predictor,
    normals_source,
    pixel_split,
    validate_rows,
)
from sim.imageset import cast_shadows, encode, render_set
from tests.support.photos import SMALL, measured_samples
from tests.support.photos import dome as _dome


# ------------------------------------------------------------------------- the simulated set
def test_cast_shadow_of_a_wall_matches_its_closed_form():
    """A wall of height H at column c0 on a flat floor, lit from +x at elevation e: a floor
    pixel d px in front of the wall is shadowed exactly when d tan(e) < H."""
    H, c0 = 10.0, 40
    height = np.zeros((8, 64))
    height[:, c0:] = H
    mask = np.ones_like(height, bool)
    for e_deg in (20.0, 45.0, 70.0):
        e = math.radians(e_deg)
        lit = cast_shadows(height, mask, np.array([[math.cos(e), 0.0, math.sin(e)]]),
                           step_px=0.05, bias_px=1e-6)[0]  # fmt: skip
        d = c0 - np.arange(c0)  # distance to the wall's face, px
        expect = d * math.tan(e) >= H
        away = np.abs(d * math.tan(e) - H) > 0.2  # off the boundary by more than the step
        np.testing.assert_array_equal(lit[4, :c0][away], expect[away])
        assert lit[:, c0:].all()  # the wall's top sees the light


def test_imageset_files_state_wrong_lights_and_the_truth_is_kept(tmp_path):
    """The DiLiGenT files of `rig sim imageset` state directions 1-2 deg off and intensities
    of ones while the truth (truth/) is off by up to 20%; the sRGB variant is tagged sRGB and
    decodes to the same clipped, quantised linear values within a code step."""
    out = tmp_path / "set"
    assert main(["sim", "imageset", "--out", str(out), "--size", "40x32", "--lights", "6",
                 "--encoding", "srgb8"]) == 0  # fmt: skip
    names = (out / "filenames.txt").read_text().split()
    assert len(names) == 6 and (out / "mask.png").is_file()
    assert metadata_encoding(out / names[0]) == "srgb"
    file_d = np.loadtxt(out / "light_directions.txt")
    true_d = np.loadtxt(out / "truth/light_directions.txt")
    err = np.degrees(np.arccos(np.clip(np.sum(file_d * true_d, axis=1), -1, 1)))
    assert np.all((err > 0.99) & (err < 2.01))
    np.testing.assert_array_equal(np.loadtxt(out / "light_intensities.txt"), np.ones((6, 3)))
    true_i = np.loadtxt(out / "truth/light_intensities.txt")
    rel = true_i / true_i.mean(axis=0)
    assert 0.05 < np.abs(rel - 1).max() < 0.5
    s = render_set("crater", 40, 32, 6, 0)
    code = cv2.imread(str(out / names[0]), cv2.IMREAD_UNCHANGED)[..., ::-1] / 255.0
    lin = np.where(code <= 0.04045, code / 12.92, ((code + 0.055) / 1.055) ** 2.4)
    ref = np.clip(s.images[0], 0, 1)
    assert np.abs(lin - ref).max() < 0.01
    doc = json.loads((out / "truth/materials.json").read_text())
    assert doc["cast_shadow_fraction"] > 0.05 and doc["clipped_fraction"] > 0


# -------------------------------------------------------------------- per-frame validity
def test_batched_nnls_is_scipy_nnls():
    rng = np.random.default_rng(0)
    M, b = rng.normal(size=(50, 20, 5)), rng.normal(size=(50, 20))
    z = batched_nnls(np.einsum("pmi,pmj->pij", M, M), np.einsum("pmi,pm->pi", M, b))
    ref = np.stack([nnls(M[p], b[p])[0] for p in range(50)])
    np.testing.assert_allclose(z, ref, atol=1e-9)


def test_spatial_fit_ignores_samples_of_weight_zero_in_their_frame_only():
    """Frames of one view with different valid pixels: garbage values at weight 0 (clipped
    highlights, cast shadows) change nothing, so the albedo model recovers a Lambertian
    object's albedo map exactly; before, such frames stopped the fit."""
    nm = render_sphere_normals(24)
    inside = np.linalg.norm(nm, axis=2) > 0.5
    n = nm[inside]
    rng = np.random.default_rng(1)
    albedo = rng.uniform(0.2, 0.8, (len(n), 3))
    frames = []
    for k, d in enumerate(_dome(8, 3)):
        lt = PointLights(d[None], np.array([[1.0, 1.0, 1.0]]))
        img = albedo / np.pi * np.clip(n @ d, 0, None)[:, None]
        bad = rng.random(len(n)) < 0.3
        frames.append(Frame(np.where(bad[:, None], 1e3, img), n, lt,
                            weight=np.where(bad, 0.0, 1.0), name=f"f{k}"))  # fmt: skip
    fit = fit_spatial(spatial_rows(frames, SMALL), 1, lambda_fraction=1e-4)
    lit = np.any([(f.weight > 0) & (n @ d > 0) for f, d in zip(frames, _dome(8, 3), strict=True)],
                 axis=0)  # fmt: skip
    assert lit.mean() > 0.9
    np.testing.assert_allclose(fit.albedo[0][lit], albedo[lit], rtol=1e-4, atol=1e-6)


@pytest.fixture(scope="module")
def eight_bit_session(tmp_path_factory):
    """An 8-bit linear crater set (cast shadows, clipped highlights) imported as a session."""
    root = tmp_path_factory.mktemp("photos")
    assert main(["sim", "imageset", "--out", str(root / "set"), "--size", "40x40", "--lights",
                 "6", "--encoding", "linear8"]) == 0  # fmt: skip
    # untagged 8-bit PNGs: the response is said (auto refuses an undecided data test, issue 23)
    assert main(["session", "import", str(root / "set"), "--session", "c8", "--sessions-dir",
                 str(root / "S"), "--no-progress", "--response", "linear"]) == 0  # fmt: skip
    return root


def test_validate_runs_on_an_8_bit_set_with_shadows_and_clipping(eight_bit_session, capsys):
    """`rig validate --holdout 1` on an imported 8-bit set whose frames have different valid
    pixels (clipped highlights, near-black cast shadows): the failing case of issue 24. The
    normals came from photometric stereo of the set, so every fold recomputes them from its
    training frames and validate.json says so."""
    S = eight_bit_session / "S"
    groups = json.loads((S / "c8/processed/index.json").read_text())["groups"]
    assert sum(g["clipped_pixels"] for g in groups.values()) > 0
    assert sum(g["shadowed_pixels"] + g["near_black_pixels"] for g in groups.values()) > 0
    capsys.readouterr()
    assert main(["validate", "--session", "c8", "--sessions-dir", str(S), "--holdout", "1",
                 "--max-folds", "1", "--pixels", "250", "--no-progress"]) == 0  # fmt: skip
    doc = json.loads((S / "c8/reconstruct/validate.json").read_text())
    assert doc["normals_source"] == "ps"
    assert "training frames" in doc["models"]["albedo"]["normals"]
    for m in ("off", "albedo", "lambertian_ps"):
        assert len(doc["models"][m]["frames"]) == 1
        assert all(np.isfinite(e) and e < 1.0 for e in doc["models"][m]["frames"].values())


def test_reconstruct_of_a_relative_set_exits_0_and_says_so(eight_bit_session, capsys):
    S = eight_bit_session / "S"
    lights = json.loads((S / "c8/calibration/lights.json").read_text())
    assert lights["intensity_scale"] == "relative"
    capsys.readouterr()
    assert main(["reconstruct", "--session", "c8", "--sessions-dir", str(S), "--spatial", "albedo",
                 "--no-progress"]) == 0  # fmt: skip
    out = capsys.readouterr().out
    assert "relative scale" in out and "energy conservation is not checked" in out
    assert load_brdf(S / "c8/reconstruct/brdf.npz").settings["radiometry"] == "relative"


# ---------------------------------------------------------------------- relative radiometry
def test_relative_plausibility_checks_shape_and_warns_about_energy():
    bright, hot = Lambert(albedo=(1.0, 1.0, 1.0)), Lambert(albedo=(2.5, 2.5, 2.5))
    absolute, relative = plausibility(hot), plausibility(hot, relative=True)
    assert not absolute.plausible and "gains energy" in absolute.problems()
    assert relative.plausible and "relative scale" in relative.warnings()
    assert plausibility(bright).warnings() == ""


def test_reference_albedo_makes_relative_intensities_absolute(tmp_path, capsys):
    """A Lambertian sphere of albedo 0.6 lit by irradiance 2.0 whose file says 1: with
    --reference-albedo 0.6 lights.json holds 2.0 (to the 16-bit quantisation) and is absolute."""
    nm = render_sphere_normals(40)
    inside = np.linalg.norm(nm, axis=2) > 0.5
    d = _dome(6, 4)
    root = tmp_path / "set"
    root.mkdir()
    for k, dk in enumerate(d):
        img = 2.0 * 0.6 / np.pi * np.clip(nm @ dk, 0, None)[..., None] * np.ones(3)
        cv2.imwrite(str(root / f"{k:03d}.png"), encode(img[None], "linear16")[0][..., ::-1])
    (root / "filenames.txt").write_text("".join(f"{k:03d}.png\n" for k in range(6)))
    np.savetxt(root / "light_directions.txt", d)
    np.savetxt(root / "light_intensities.txt", np.ones((6, 3)))
    cv2.imwrite(str(root / "mask.png"), inside.astype(np.uint8) * 255)
    assert main(["session", "import", str(root), "--session", "ref", "--sessions-dir",
                 str(tmp_path / "S"), "--no-progress", "--reference-albedo", "0.6"]) == 0  # fmt: skip
    lights = json.loads((tmp_path / "S/ref/calibration/lights.json").read_text())
    assert lights["intensity_scale"] == "absolute"
    np.testing.assert_allclose(lights["lights"]["irradiance"], 2.0, rtol=2e-3)
    assert main(["session", "import", str(root), "--session", "bad", "--sessions-dir",
                 str(tmp_path / "S"), "--reference-albedo", "1.7"]) == 1  # fmt: skip
    assert "--reference-albedo '1.7'" in capsys.readouterr().err
    assert not (tmp_path / "S/bad").exists()


# ----------------------------------------------------------------- shape and material together
def test_light_scales_of_a_lambertian_set_are_recovered_exactly():
    """f_k I_kp = d_k . g_p: the eigenvector solution gives the relative intensities of noise-free
    Lambertian data to rounding, where alternation would only approach them."""
    rng = np.random.default_rng(2)
    n = rng.normal(size=(500, 3))
    n[:, 2] = np.abs(n[:, 2]) + 1.0
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    d = _dome(10, 5)
    e = rng.uniform(0.8, 1.2, 10)
    I = rng.uniform(0.2, 0.9, (500, 1)) * np.clip(n @ d.T, 0, None) * e[None]
    f = lambertian_light_scales(I, I > 0, d)
    np.testing.assert_allclose(1.0 / f / np.mean(1.0 / f), e / e.mean(), rtol=1e-8)


def test_refined_normals_beat_lambertian_photometric_stereo_on_a_glossy_set():
    """The simulated glossy crater (intensities off by up to 20%, directions 1-2 deg, clipped
    highlights, cast shadows): refined normals' median angular error is at most half that of
    Lambertian photometric stereo with the file's lights (the issue's target)."""
    s = render_set("crater", 40, 40, 10, 0)
    I, valid = measured_samples(s, "linear16")
    truth = s.normals[s.mask]
    ps, _, _ = lambertian_start(I, valid, s.file_directions, s.file_intensities,
                                refine_intensities=False)  # fmt: skip
    r = refine_normals(I, valid, s.file_directions, s.file_intensities, SMALL, iterations=2)
    e_ps = np.median(angle_deg(ps, truth))
    e_ref = np.median(angle_deg(r.normals, truth))
    assert e_ref <= 0.5 * e_ps, (e_ref, e_ps)


def test_calibrate_normals_refine_on_an_imported_set(eight_bit_session, capsys):
    """`rig calibrate normals --refine` writes the refined normals, keeps the Lambertian ones
    (before / after) and the given lights beside the refined ones; `rig validate` then refines
    in every fold (last in this file: it changes the shared session)."""
    S = eight_bit_session / "S"
    before = read_exr(S / "c8/calibration/normals.exr")
    capsys.readouterr()
    assert main(["calibrate", "normals", "--session", "c8", "--sessions-dir", str(S),
                 "--refine", "--materials", "1"]) == 0  # fmt: skip
    assert "normals: refined at" in capsys.readouterr().out
    assert (S / "c8/calibration/normals-refine.png").stat().st_size > 1000  # before / after
    np.testing.assert_array_equal(read_exr(S / "c8/calibration/normals-lambertian.exr") != 0,
                                  before != 0)  # fmt: skip
    after = read_exr(S / "c8/calibration/normals.exr")
    inside = np.linalg.norm(before, axis=2) > 0.5
    assert np.median(angle_deg(after[inside], before[inside])) > 0.05
    lights = json.loads((S / "c8/calibration/lights.json").read_text())
    assert lights["irradiance_given"] == np.ones((6, 3)).tolist()
    assert lights["lights"]["irradiance"] != lights["irradiance_given"]
    info = json.loads((S / "c8/session.json").read_text())
    assert normals_source(info) == "refine"


# ------------------------------------------------------ honest folds: per-fold light calibration
def test_a_held_out_light_is_calibrated_exactly_from_its_calibration_pixels():
    """A Lambertian frame lit by intensity (1.3, 0.9, 1.1) from 2 deg off the given direction:
    `calibrate_light` with the model's own prediction recovers both (closed-form intensity per
    channel, Gauss-Newton direction), and keeps the given light when too few pixels are lit."""
    nm = render_sphere_normals(32)
    n = nm[np.linalg.norm(nm, axis=2) > 0.5]
    albedo = np.random.default_rng(3).uniform(0.2, 0.8, (len(n), 3))
    given = _dome(1, 6)[0]
    tilt = np.cross(given, [0.0, 0.0, 1.0])
    true_d = Rotation.from_rotvec(np.radians(2.0) * tilt / np.linalg.norm(tilt)).apply(given)
    e = np.array([1.3, 0.9, 1.1])
    predict = lambertian_predictor(albedo, n)
    use = np.arange(len(n))
    measured = e * predict(true_d, use)
    fit = calibrate_light(lambda d: predict(d, use), measured, given)
    assert fit.fitted and fit.pixels > 100
    assert float(angle_deg(fit.direction, true_d)) < 1e-3
    np.testing.assert_allclose(fit.intensity, e, rtol=1e-5)
    few = use[:5]
    kept = calibrate_light(lambda d: predict(d, few), measured[few], given, given=np.ones(3))
    assert not kept.fitted and kept.intensity.tolist() == [1.0, 1.0, 1.0]


def _crater_frames(garbage=None):
    """Frames of a small simulated crater (6 lights, the file's lights); ``garbage`` (frame,
    (P,) bool): those pixels of that frame replaced by noise, still valid."""
    s = render_set("crater", 28, 28, 6, 0)
    I = np.clip(s.images[:, s.mask], 0.0, 1.0)
    valid = np.all(I < 1.0, axis=2) & (I.mean(axis=2) > 0.002)
    if garbage is not None:
        k, where = garbage
        I = I.copy()
        I[k, where] = np.random.default_rng(9).uniform(0.0, 2.0, (int(where.sum()), 3))
    frames = [Frame(I[k], s.normals[s.mask],
                    PointLights(s.file_directions[k : k + 1], s.file_intensities[k : k + 1]),
                    weight=valid[k].astype(float), name=f"light {k}") for k in range(6)]  # fmt: skip
    return frames, np.argwhere(s.mask)


def _honest_folds(frames, split, fold_lights):
    keys = [0] * len(frames)
    rows = spatial_rows(frames, SMALL, keys)
    record = []
    res = validate_rows(
        rows, list(range(6)), [[2]], ("off", "albedo"), fold_normals=fold_lights,
        rebuild=lambda nm, lt: spatial_rows(FramesWithNormals(frames, keys, nm, lt), SMALL, keys),
        split={0: split}, record=record,
    )  # fmt: skip
    return res, record[0]


def _same_fold(a, b) -> bool:
    same = a["held"] == b["held"] and a["training_lights"].keys() == b["training_lights"].keys()
    for i, lt in a["training_lights"].items():
        other = b["training_lights"][i]
        same &= np.array_equal(lt.irradiance, other.irradiance)
        same &= np.array_equal(lt.directions, other.directions)
    for m, fit in a["fits"].items():
        same &= np.array_equal(fit.materials, b["fits"][m].materials)
        same &= np.array_equal(fit.albedo[0], b["fits"][m].albedo[0])
        same &= np.array_equal(fit.weights[0], b["fits"][m].weights[0])
    return bool(same) and a["held_lights"] == b["held_lights"]


@pytest.mark.parametrize("refined", [False, True], ids=["ps", "refined"])
def test_scored_pixels_of_a_held_out_frame_change_no_fit_and_no_light_calibration(refined):
    """Honest folds (`--lights calibrate`): garbage in the scored pixels of the held-out frame
    leaves every fitted model, the training lights' calibration and every model's held-out
    light calibration bit for bit the same (only the scores change); garbage in its
    calibration pixels does change the held-out light's calibration (the check can fail)."""
    frames, coords = _crater_frames()
    split = pixel_split(coords, 4)
    assert 0.4 < split.mean() < 0.6
    fold_lights = ((lambda tr: fold_lights_refined(tr, SMALL, n_materials=1, iterations=1))
                   if refined else fold_lights_ps)  # fmt: skip
    res, rec = _honest_folds(frames, split, fold_lights)
    assert rec["training_lights"] and set(rec["training_lights"]) == {0, 1, 3, 4, 5}
    models = ("off", "albedo", "lambertian_ps", "lambertian_normals")
    assert all(rec["held_lights"][m][2]["fitted"] for m in models)
    garbage, rec_g = _honest_folds(_crater_frames((2, ~split))[0], split, fold_lights)
    assert _same_fold(rec, rec_g)
    assert all(garbage[m][2] > 1.2 * res[m][2] for m in models)  # the scores do change
    _, rec_c = _honest_folds(_crater_frames((2, split))[0], split, fold_lights)
    assert all(rec_c["held_lights"][m][2] != rec["held_lights"][m][2] for m in models)
    assert _same_fold({**rec, "held_lights": {}}, {**rec_c, "held_lights": {}})


def test_validate_calibrates_lights_per_fold_and_records_it(eight_bit_session, capsys):
    """`rig validate` on the (refined) imported set: auto calibrates the lights of a relative
    set in every fold, from the lights as given (not the refined ones, which saw every frame),
    and validate.json says per model where its normals and lights came from and how the pixels
    were split; `--lights given` keeps the old folds (every valid pixel scored)."""
    S = eight_bit_session / "S"
    if "irradiance_given" not in (S / "c8/calibration/lights.json").read_text():  # run alone
        assert main(["calibrate", "normals", "--session", "c8", "--sessions-dir", str(S),
                     "--refine", "--materials", "1"]) == 0  # fmt: skip
    base = ["validate", "--session", "c8", "--sessions-dir", str(S), "--max-folds", "1",
            "--pixels", "250", "--normals", "ps", "--no-progress"]  # fmt: skip
    capsys.readouterr()
    assert main(base) == 0
    assert "lights: calibrate" in capsys.readouterr().out
    doc = json.loads((S / "c8/reconstruct/validate.json").read_text())
    assert doc["lights_mode"] == "calibrate" and "irradiance_given" in doc["lights_start"]
    split = doc["pixel_split"]
    assert split["block_px"] == 8 and "checkerboard" in split["rule"]
    assert sum(split["views"]["0.0"].values()) == 250
    given = np.asarray(json.loads((S / "c8/calibration/lights.json").read_text())
                       ["irradiance_given"])  # fmt: skip
    (held,) = doc["fold_lights"][0]["held_out"]
    assert len(doc["fold_lights"][0]["training_lights"]) == 5
    for m in ("off", "albedo", "lambertian_ps", "lambertian_normals"):
        r = doc["models"][m]
        assert "training frames" in r["light_calibration"]["training"]
        assert "calibration pixels of its own frame" in r["light_calibration"]["held_out"]
        assert "normals" in r and set(r["frames"]) == {held}
        cal = r["held_out_lights"][held]
        assert cal["fitted"] and cal["scored_pixels"] + cal["calibration_pixels"] <= 250
        assert not np.allclose(cal["irradiance"], given[0])
    assert main([*base, "--lights", "given"]) == 0
    doc = json.loads((S / "c8/reconstruct/validate.json").read_text())
    assert doc["lights_mode"] == "given" and "every valid pixel" in doc["pixel_split"]["scored"]
    assert "held_out_lights" not in doc["models"]["albedo"]
