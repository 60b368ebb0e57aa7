"""Spatially varying fits (reconstruct.svbrdf, rig.pipeline.spatial): closed-form data."""

from __future__ import annotations

import numpy as np
import pytest

from reconstruct import svbrdf as sv
from reconstruct.bases import make_basis
from reconstruct.brdf import Lambert
from reconstruct.envmap import PointLights
from reconstruct.fit import FittedBRDF
from reconstruct.multiframe import Frame
from reconstruct.render import render, render_sphere_normals
from reconstruct.system import assemble

SIZE = 20
N_LIGHTS = 16


def _sphere():
    n = render_sphere_normals(SIZE).reshape(-1, 3)
    return n[np.linalg.norm(n, axis=1) > 0.5]


def _lights():
    out = []
    for f in range(N_LIGHTS):
        th, ph = np.radians(10 + 55 * (f % 4) / 3), 2 * np.pi * f / N_LIGHTS
        d = np.array([[np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)]])
        out.append(PointLights(d, np.array([[1.0, 0.9, 0.8]])))
    return out


@pytest.fixture(scope="module")
def two_materials():
    """Frames of a sphere built from known albedo, 0/1 weights and materials in the basis."""
    n = _sphere()
    basis = make_basis("halfdiff", n_theta_h=8, n_theta_d=1, n_phi_d=1)
    x, y = n[:, 0], n[:, 1]
    albedo = np.stack([0.3 + 0.2 * np.sin(3 * x), 0.25 + 0.1 * np.cos(2 * y), 0.2 + 0.1 * x * y], 1)
    weights = np.stack([x <= 0.1, x > 0.1], 1).astype(float)
    X = np.zeros((2, 3, basis.n_functions))
    X[0, :, 1:9] = [0.4, 0.3, 0.2, 0.1, 0.05, 0.0, 0.0, 0.0]
    X[1, :, 1:9] = np.outer([1.0, 0.8, 0.6], [2.0, 1.5, 1.0, 0.6, 0.3, 0.1, 0.0, 0.0])
    frames = []
    for i, lt in enumerate(_lights()):
        A = assemble(basis, n, None, lt)
        pix = sv.lambert_shading(n, lt) * albedo + np.einsum("cpj,kcj,pk->pc", A, X, weights)
        frames.append(Frame(pix, n, lt, name=f"f{i}"))
    return {"rows": sv.spatial_rows(frames, basis), "albedo": albedo, "weights": weights,
            "X": X, "basis": basis, "frames": frames, "normals": n}  # fmt: skip


def test_alternation_recovers_two_materials(two_materials):
    d = two_materials
    fit = sv.fit_spatial(d["rows"], 2, lambda_fraction=1e-6)
    # the data are exact in the model: albedo and the residual to SpaRSA's tolerance
    assert np.max(np.abs(fit.albedo[0] - d["albedo"])) < 1e-4
    pred = sv.predict_rows(d["rows"], 0, fit.albedo[0], fit.weights[0], fit.materials)
    assert np.linalg.norm(pred - d["rows"].b[0]) < 1e-4 * np.linalg.norm(d["rows"].b[0])
    # weights, where the frames show the materials (elsewhere they are undetermined)
    spec = np.einsum("cfpj,kcj->kp", np.abs(d["rows"].A[0]), d["X"])
    seen = spec.min(axis=0) > 1e-3 * spec.max()
    assert seen.sum() > 0.8 * seen.size
    order = np.argsort(fit.materials[:, 0, 1:9].sum(axis=1))  # the weaker material first
    assert np.max(np.abs(fit.weights[0][seen][:, order] - d["weights"][seen])) < 1e-3


def test_albedo_model_is_exact_on_one_material(two_materials):
    """K = 1: the projected Gram lasso; on data of one material it returns the albedo map."""
    d = two_materials
    frames = []
    for fr in d["frames"]:
        A = assemble(d["basis"], d["normals"], None, fr.lighting)
        pix = sv.lambert_shading(d["normals"], fr.lighting) * d["albedo"]
        pix = pix + np.einsum("cpj,cj->pc", A, d["X"][1])
        frames.append(Frame(pix, d["normals"], fr.lighting))
    fit = sv.fit_spatial(sv.spatial_rows(frames, d["basis"]), 1, lambda_fraction=1e-7)
    assert np.max(np.abs(fit.albedo[0] - d["albedo"])) < 1e-4


def test_selection_keeps_one_material_on_a_homogeneous_object(two_materials):
    d = two_materials
    gen = np.random.default_rng(3)
    frames = []
    for fr in d["frames"]:
        A = assemble(d["basis"], d["normals"], None, fr.lighting)
        clean = sv.lambert_shading(d["normals"], fr.lighting) * 0.4 + np.einsum(
            "cpj,cj->pc", A, d["X"][1]
        )
        noisy = clean * (1 + 0.01 * gen.standard_normal(clean.shape))
        frames.append(Frame(noisy, d["normals"], fr.lighting))
    choice = sv.select_spatial(sv.spatial_rows(frames, d["basis"]), fraction=1e-4)
    # one material (with or without the albedo map, whose constant the data allow); a second
    # material was tried and did not pay
    assert choice.n_materials <= 1, choice.reason
    assert set(choice.errors) >= {"off", "albedo"}


def test_render_of_spatial_material_is_the_per_pixel_brdf(two_materials):
    d = two_materials
    n = d["normals"][:25]
    albedo, weights = d["albedo"][:25], np.abs(np.sin(np.arange(50))).reshape(25, 2)
    mats = [FittedBRDF(d["basis"], d["X"][k]) for k in range(2)]
    light = d["frames"][3].lighting
    got = sv.render_spatial(albedo, weights, mats, n, light)
    coef = sv.pixel_coefficients(albedo, weights, d["X"], d["basis"])
    each = np.stack([render(FittedBRDF(d["basis"], coef[p]), n[p : p + 1], light)[0]
                     for p in range(25)])  # fmt: skip
    assert np.allclose(got, each, rtol=1e-10, atol=1e-14)
    summed = albedo * render(Lambert(albedo=(1, 1, 1)), n, light) + sum(
        weights[:, k : k + 1] * render(mats[k], n, light) for k in range(2)
    )
    assert np.allclose(got, summed, rtol=1e-12, atol=0)


def test_maps_round_trip_exactly_with_the_brdf_file(tmp_path, two_materials):
    from rig.pipeline.spatial import load_spatial, save_spatial

    d = two_materials
    gen = np.random.default_rng(1)
    albedo = gen.uniform(0, 1, (6, 8, 3)).astype(np.float32)
    weights = gen.uniform(0, 2, (6, 8, 2)).astype(np.float32)
    mats = [FittedBRDF(d["basis"], d["X"][k], colour_space="ACEScg") for k in range(2)]
    mean = FittedBRDF(d["basis"], d["X"].mean(axis=0), {"a": 1}, colour_space="ACEScg")
    out = save_spatial(tmp_path / "brdf.npz", mean, mats, {0.0: (albedo, weights),
                                                           90.0: (albedo[::-1], weights)}, {})  # fmt: skip
    sm = load_spatial(out)
    assert sm.manifest["format"] == "rig-svbrdf" and sm.manifest["version"] == 1
    assert np.array_equal(sm.albedo["a0"], albedo) and np.array_equal(sm.weights["a0"], weights)
    assert np.array_equal(sm.albedo["a90"], albedo[::-1])
    assert sm.angles == {"a0": 0.0, "a90": 90.0}
    for k in range(2):
        assert np.array_equal(sm.materials[k].coefficients, d["X"][k])
        assert sm.materials[k].colour_space == "ACEScg"
    assert np.array_equal(sm.mean.coefficients, d["X"].mean(axis=0))


@pytest.fixture(scope="module")
def lambertian_sphere():
    n = _sphere()
    basis = make_basis("halfdiff", n_theta_h=6, n_theta_d=1, n_phi_d=1)
    albedo = np.stack([0.2 + 0.5 * (n[:, 0] + 1) / 2, np.full(len(n), 0.4), 0.3 + 0.1 * n[:, 1]], 1)
    frames = [Frame(render(Lambert(albedo=(1, 1, 1)), n, lt) * albedo, n, lt, name=f"f{i}")
              for i, lt in enumerate(_lights())]  # fmt: skip
    return sv.spatial_rows(frames, basis), albedo, n


def test_lambertian_baseline_matches_its_closed_form(lambertian_sphere):
    from rig.pipeline.validate import holdout_folds, validate_rows

    rows, albedo, n = lambertian_sphere
    pix = sv.measured_frames(rows, range(rows.n_frames))
    lit = list(range(rows.n_frames))
    normals = sv.photometric_stereo([pix[i] for i in lit], list(rows.lightings))
    shades = [sv.lambert_shading(n, rows.lightings[i]) for i in lit]
    assert np.allclose(sv.lambertian_albedo([pix[i] for i in lit], shades), albedo, rtol=1e-12)
    # every pixel above the 5% shadow cut in >= 3 lights recovers its normal exactly
    assert np.max(np.linalg.norm(normals - n, axis=1)) < 1e-9
    lights = list(range(rows.n_frames))
    res = validate_rows(rows, lights, holdout_folds(lights, 1, 3), models=())
    assert len(res["lambertian_ps"]) == 3 and len(res["lambertian_normals"]) == 3
    assert max(res["lambertian_ps"].values()) < 1e-9
    assert max(res["lambertian_normals"].values()) < 1e-12


def test_validate_folds_never_see_held_out_frames(monkeypatch, lambertian_sphere):
    from rig.pipeline import validate as spatial

    rows, _, _ = lambertian_sphere
    seen = []
    real_fit, real_homog = sv.fit_spatial, sv._homogeneous

    def spy_fit(r, *a, **k):
        seen.append(set().union(*map(set, r.frames.values())))
        return real_fit(r, *a, **k)

    def spy_homog(r, *a, **k):
        seen.append(set().union(*map(set, r.frames.values())))
        return real_homog(r, *a, **k)

    monkeypatch.setattr(spatial, "fit_spatial", spy_fit)
    monkeypatch.setattr(spatial, "_homogeneous", spy_homog)
    lights = [i // 2 for i in range(rows.n_frames)]  # two frames per light
    folds = spatial.holdout_folds(lights, 2, 2)
    assert folds == [[0, 1], [6, 7]]
    calls = []
    for fold in folds:
        seen.clear()
        res = spatial.validate_rows(rows, lights, [fold], models=("off", "albedo"))
        held = {i for i, lt in enumerate(lights) if lt in fold}
        assert set(res["albedo"]) == held and set(res["off"]) == held
        assert seen and all(not (s & held) for s in seen)
        calls.append(len(seen))
    assert calls[0] == calls[1]


def test_bad_spatial_spec_names_the_choices():
    with pytest.raises(ValueError, match="materials:K"):
        sv.parse_spatial("materials:9")
    assert sv.parse_spatial("materials:1") == ("albedo", 1)
    assert sv.parse_spatial("materials:3") == ("materials", 3)


def test_report_sections_score_the_albedo_map_against_the_truth(tmp_path, two_materials):
    import json

    from capture.exr import write_exr
    from rig.pipeline.spatial import save_spatial
    from rig.report.spatial_section import spatial_sections

    d = two_materials
    truth = np.zeros((6, 8, 3), np.float32)
    truth[1:5, 2:7] = (0.4, 0.2, 0.1)
    (tmp_path / "truth").mkdir()
    write_exr(tmp_path / "truth" / "albedo-0.00deg.exr", truth)
    fitted = (truth * 1.1).astype(np.float32)  # 10% high everywhere, in the truth's space
    weights = np.zeros((6, 8, 2), np.float32)
    weights[1:5, 2:7, 0] = 1.0
    mats = [FittedBRDF(d["basis"], d["X"][k]) for k in range(2)]
    brdf = save_spatial(tmp_path / "reconstruct" / "brdf.npz", mats[0], mats,
                        {0.0: (fitted, weights)}, {"model": "materials:2", "n_materials": 2,
                                                   "history": [3.0, 2.0, 1.5]})  # fmt: skip
    doc = {"what": "2 folds", "models": {"albedo": {"frames": {"f1": 0.02, "f2": 0.04},
                                                    "median": 0.03, "max": 0.04}}}  # fmt: skip
    (tmp_path / "reconstruct" / "validate.json").write_text(json.dumps(doc))
    numbers: dict = {}
    maps, val = spatial_sections(tmp_path, brdf, numbers)
    assert numbers["spatial.a0.albedo_median_error"] == pytest.approx(0.1, rel=1e-6)
    assert numbers["validate.albedo.median"] == 0.03 and numbers["validate.albedo.max"] == 0.04
    assert [f.title for f in maps.figures] == ["albedo at 0 deg", "weights at 0 deg", "convergence"]
    assert val.table[0] == ("albedo", "median 3.00%, max 4.00% over 2 held-out frames")
