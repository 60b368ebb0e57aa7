"""rig reconstruct --session: every usable frame of a processed, calibrated session (issue 6)."""

import json

import numpy as np

from calibrate.io import lights_doc
from calibrate.lights import LightCalibration
from capture.exr import write_exr
from reconstruct.bases import make_basis
from reconstruct.brdffile import load_brdf
from reconstruct.envmap import PointLights
from reconstruct.render import render_sphere_normals
from reconstruct.system import assemble
from rig.cli import main

PARAMS = {"n_theta_h": 8, "n_theta_d": 2, "n_phi_d": 1}
BASIS = make_basis("halfdiff", **PARAMS)


def make_session(root, n_leds=8):
    """A processed, calibrated session: one frame per LED (pixels exactly A x_true of the basis
    under the calibrated LED, so the fit has a known answer), one frame of two LEDs together and
    one showing the calibration board (to be skipped)."""
    el = np.repeat(np.radians([20.0, 50.0]), n_leds // 2)
    az = np.tile(np.linspace(0, 2 * np.pi, n_leds // 2, endpoint=False), 2)
    dirs = np.stack([np.cos(el) * np.sin(az), np.sin(el), np.cos(el) * np.cos(az)], axis=1)
    irr = np.tile([[2.0, 1.6, 1.2]], (n_leds, 1))
    x_true = np.zeros(BASIS.n_functions)
    x_true[0], x_true[[3, 5, 9]] = 0.3, [0.5, 0.2, 0.1]
    nm = render_sphere_normals(20)
    mask = np.linalg.norm(nm, axis=2) > 0.5
    (root / "processed").mkdir(parents=True)
    (root / "calibration").mkdir()
    (root / "session.json").write_text("{}")
    write_exr(root / "calibration" / "normals.exr", nm.astype(np.float32))
    cal = LightCalibration(
        dirs, None, dirs, irr, np.zeros(3), np.ones(n_leds, bool), np.zeros((n_leds, 2)), None
    )
    (root / "calibration" / "lights.json").write_text(json.dumps(lights_doc(cal)))
    groups = {}

    def frame(name, leds, **extra):
        lights = PointLights(dirs[leds], irr[leds])
        img = np.zeros(nm.shape)
        img[mask] = (assemble(BASIS, nm[mask], None, lights) @ x_true).T
        write_exr(root / "processed" / f"{name}.exr", img.astype(np.float32))
        groups[name] = {"file": f"processed/{name}.exr", "angle_deg": 0.0, "environment": False,
                        "board_view": None, **extra}  # fmt: skip

    for k in range(n_leds):
        frame(f"lights-a0-led{k:02d}", [k], lights=f"led:{k}")
    frame("lights-a0-leds0_1", [0, 1], lights="leds:0,1")
    frame("camera-v3-a0", [2, 3], lights="leds:2,3", board_view=3)
    (root / "processed" / "index.json").write_text(json.dumps({"groups": groups}))
    return x_true


def test_session_fit_uses_every_usable_frame_and_writes_the_session_brdf(tmp_path, capsys):
    x_true = make_session(tmp_path / "s1")
    params = [a for k, v in PARAMS.items() for a in ("--basis-param", f"{k}={v}")]
    argv = ["reconstruct", "--session", "s1", "--sessions-dir", str(tmp_path), *params,
            "--lambda", "1e-7max"]  # fmt: skip
    assert main(argv) == 0
    out = capsys.readouterr().out
    path = tmp_path / "s1" / "reconstruct" / "brdf.npz"  # the default place, and it says so
    assert f"Wrote {path}." in out
    assert "Multi-frame: 9 frames" in out and "stacked mode in this process because" in out
    fitted = load_brdf(path)
    assert fitted.settings["input"]["frames_used"] == 9
    assert fitted.settings["input"]["skipped"] == {"calibration board in view": 1}
    # the pixels are exactly A x_true: the calibrated lights were applied to every frame
    np.testing.assert_allclose(fitted.coefficients, np.stack([x_true] * 3), atol=1e-3)
    # streamed mode (normal equations frame by frame) gives the same fit
    streamed = tmp_path / "streamed.npz"
    assert main([*argv, "--mode", "streamed", "--no-dask", "--out", str(streamed)]) == 0
    assert "streamed mode in this process" in capsys.readouterr().out
    np.testing.assert_allclose(load_brdf(streamed).coefficients, fitted.coefficients, atol=1e-6)


def test_session_fit_with_the_multi_frame_default_basis(tmp_path, capsys):
    make_session(tmp_path / "s1")
    argv = ["reconstruct", "--session", "s1", "--sessions-dir", str(tmp_path), "--basis", "auto",
            "--lambda", "1e-4max"]  # fmt: skip
    code = main(argv)
    # the session's LEDs go all round (azimuth 0-270 deg, some behind the object), so the
    # frames reach grazing theta_d and the rule takes the theta_d hats of a backlit dome
    fitted = load_brdf(tmp_path / "s1" / "reconstruct" / "brdf.npz")
    # 9 frames of 208 pixels for 225 functions: some values may come out negative, so the
    # verdict refuses the fit (exit 1, file kept) and says why
    verdict = fitted.diagnostics["plausibility"]
    assert code == (0 if verdict["plausible"] else 1)
    if code:
        assert "not physically plausible: " + verdict["problems"] in capsys.readouterr().err
    assert fitted.basis.name == "halfdiff_td"
    assert (fitted.basis.theta_d, fitted.basis.n_theta_d, fitted.basis.n_phi_d) == ("hat", 7, 2)
    assert (fitted.basis.n_theta_h, fitted.basis.theta_d_min_deg) == (16, 90.0 / 7)
    # the file records what its frames observed (issue 22): all 9 frames, theta_d past 60 deg
    cov = fitted.settings["coverage"]
    assert cov["frames"] == 9 and cov["theta_d_observed_deg"][1] > 60
    assert fitted.diagnostics["residual_rel"] < 0.05
    capsys.readouterr()
    assert main([*argv, "--basis-param", "n_theta_h=8"]) != 0
    assert "--basis-param: not allowed with --basis auto" in capsys.readouterr().err


def test_session_errors_name_the_problem(tmp_path, capsys):
    assert main(["reconstruct", "--session", "nope", "--sessions-dir", str(tmp_path)]) != 0
    assert "session 'nope': no session at" in capsys.readouterr().err
    make_session(tmp_path / "s2", n_leds=4)
    assert main(["reconstruct", "--video", "v.mkv", "--normals", "n.exr"]) != 0
    assert "--video needs --out" in capsys.readouterr().err
