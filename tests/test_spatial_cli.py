"""rig reconstruct --session --spatial, rig render of its maps, rig validate (issue 12), on the
exact one-material session of tests/test_reconstruct_session.py."""

from __future__ import annotations

import json

import numpy as np

from capture.exr import read_exr, write_exr
from reconstruct.brdf import Lambert
from reconstruct.envmap import Environment
from reconstruct.render import render
from rig.cli import main
from tests.test_reconstruct_session import PARAMS, make_session

BASIS_ARGS = [f"--basis-param={k}={v}" for k, v in PARAMS.items()]


def test_albedo_maps_written_beside_the_brdf_file_render_and_validate(tmp_path, capsys):
    make_session(tmp_path / "s1")  # albedo 0.3 (the basis' Lambertian coefficient) everywhere
    argv = ["reconstruct", "--session", "s1", "--sessions-dir", str(tmp_path), "--basis",
            "halfdiff", *BASIS_ARGS, "--spatial", "albedo", "--lambda", "1e-7max",
            "--progress", "none"]  # fmt: skip
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "spatially varying material (albedo" in out
    rec = tmp_path / "s1" / "reconstruct"
    doc = json.loads(str(np.load(rec / "brdf.npz")["settings"]))["spatial"]
    assert doc["format"] == "rig-svbrdf" and doc["version"] == 1 and doc["n_materials"] == 1
    assert doc["views"][0]["albedo"] == "brdf.albedo-a0.exr"
    albedo = read_exr(rec / "brdf.albedo-a0.exr")
    inside = np.linalg.norm(albedo, axis=2) > 0
    assert inside.sum() > 150
    np.testing.assert_allclose(albedo[inside], 0.3, rtol=1e-4)  # float32 file, exact data
    assert np.all(read_exr(rec / "brdf.weights-1-a0.exr")[inside] == 1.0)
    assert (rec / "brdf.material-1.npz").is_file()
    assert not (rec / "brdf.convergence.png").exists()  # K = 1 is one solve, not an alternation

    # rig render: the maps' material on the session's normals equals the homogeneous truth
    nm = read_exr(tmp_path / "s1" / "calibration" / "normals.exr")
    env = np.full((8, 16, 3), 0.5, np.float32)
    write_exr(tmp_path / "env.exr", env)
    images = {}
    for name, brdf in (("maps", rec / "brdf.npz"), ("mean", rec / "brdf.material-1.npz")):
        assert main(["render", "--brdf", str(brdf), "--normals",
                     str(tmp_path / "s1" / "calibration" / "normals.exr"), "--env",
                     str(tmp_path / "env.exr"), "--out", str(tmp_path / f"{name}.exr"),
                     "--progress", "none"]) == 0  # fmt: skip
        images[name] = read_exr(tmp_path / f"{name}.exr")
    # the maps add the albedo's Lambertian term (0.3 everywhere) to the material's own render
    lambert = render(Lambert(albedo=(0.3, 0.3, 0.3)), nm, Environment(env))
    np.testing.assert_allclose(images["maps"][inside], (images["mean"] + lambert)[inside],
                               rtol=2e-4)  # fmt: skip
    outside = (np.linalg.norm(nm, axis=2) >= 0.5) & ~inside  # the silhouette margin: mean BRDF
    assert outside.any() and np.all(images["maps"][outside] > 0)

    assert main(["validate", "--session", "s1", "--sessions-dir", str(tmp_path), "--basis",
                 "halfdiff", "--holdout", "2", "--max-folds", "2"]) == 0  # fmt: skip
    val = json.loads((rec / "validate.json").read_text())
    assert val["folds"] == 2 and val["lights_held_out"] == 4
    models = val["models"]
    assert set(models) == {"off", "albedo", "lambertian_ps", "lambertian_normals"}
    assert all(len(m["frames"]) == 4 for m in models.values())
    # glossy data: both fits relight the held-out LEDs better than Lambertian photometric stereo
    ps = models["lambertian_ps"]["median"]
    assert 1.5 * models["albedo"]["median"] < ps and 1.5 * models["off"]["median"] < ps


def test_spatial_needs_a_session(tmp_path, capsys):
    code = main(["reconstruct", "--image", "x.exr", "--normals", "n.exr", "--env", "e.exr",
                 "--out", str(tmp_path / "m.npz"), "--spatial", "albedo"])  # fmt: skip
    assert code != 0
    assert "--spatial needs --session" in capsys.readouterr().err


def test_validate_refuses_bad_folds_and_holdout(tmp_path, capsys):
    make_session(tmp_path / "s1")
    base = ["validate", "--session", "s1", "--sessions-dir", str(tmp_path)]
    assert main([*base, "--max-folds", "0"]) != 0
    assert "--max-folds 0 is not allowed" in capsys.readouterr().err
    assert main([*base, "--holdout", "9"]) != 0
    assert "--holdout 9 is not allowed; the session has 9 lights" in capsys.readouterr().err
