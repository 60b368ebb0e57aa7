"""Image sets in and out of sessions (`rig session import|export`), camera responses, per-frame
masks of clipped and near-black pixels (capture.image_sets, capture.response, capture.images)."""

import json
import struct
import zlib
from argparse import Namespace

import cv2
import numpy as np
import pytest

from capture.exr import read_exr, write_exr
from capture.response import (
    CLIP_FRACTION,
    NEAR_BLACK_STEPS,
    Response,
    lambertian_consistency,
    metadata_encoding,
    parse_response,
    pixel_validity,
    recover_response,
)
from reconstruct.render import render_sphere_normals
from rig.cli import main
from rig.errors import ConfigError, InputError

SIZE = 48  # sphere image, px
PARAMS = ["--basis", "halfdiff", "--basis-param", "n_theta_h=6", "--basis-param", "n_theta_d=2",
          "--basis-param", "n_phi_d=1", "--lambda", "1e-6max", "--pixels", "600"]  # fmt: skip


def _dome(n, seed=0):
    """n unit directions toward lights in the upper front hemisphere (z > 0.3)."""
    rng = np.random.default_rng(seed)
    el = rng.uniform(np.radians(25), np.radians(80), n)
    az = rng.uniform(0, 2 * np.pi, n)
    return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)


def _lambert_set(directions, intensities, albedo=(0.6, 0.5, 0.4), size=SIZE):
    """Linear images (N, H, W, 3) of a Lambertian sphere (rho = albedo / pi) under distant
    lights of per-channel irradiance ``intensities``, and its normals."""
    nm = render_sphere_normals(size)
    shade = np.clip(np.einsum("hwc,nc->nhw", nm, directions), 0, None)
    img = shade[..., None] * np.asarray(intensities)[:, None, None, :] * np.asarray(albedo) / np.pi
    return img, nm


def _write_png_set(folder, images, nm, response, *, lights_lines, srgb_chunk=False):
    """8-bit PNGs of ``images`` (linear, [0, 1]) encoded with ``response``, mask.png and
    lights.txt (``lights_lines``)."""
    folder.mkdir(parents=True)
    for k, im in enumerate(images):
        code = np.rint(np.clip(response.to_code(np.clip(im, 0, 1)), 0, 1) * 255).astype(np.uint8)
        path = folder / f"img{k:02d}.png"
        cv2.imwrite(str(path), code[..., ::-1])
        if srgb_chunk:
            _add_png_chunk(path, b"sRGB", b"\x00")
    cv2.imwrite(str(folder / "mask.png"), (np.linalg.norm(nm, axis=2) > 0.5).astype(np.uint8) * 255)
    (folder / "lights.txt").write_text(
        "# x y z intensity\n" + "".join(f"{l}\n" for l in lights_lines)
    )


def _add_png_chunk(path, kind, body):
    data = path.read_bytes()
    chunk = struct.pack(">I", len(body)) + kind + body
    chunk += struct.pack(">I", zlib.crc32(kind + body) & 0xFFFFFFFF)
    ihdr_end = 8 + 8 + 13 + 4
    path.write_bytes(data[:ihdr_end] + chunk + data[ihdr_end:])


# ------------------------------------------------------------------------------- responses
def test_srgb_and_gamma_are_exact_inverses_and_srgb_is_the_iec_curve():
    c = np.linspace(0, 1, 4097)[:, None].repeat(3, axis=1)
    for name in ("srgb", "gamma:2.2", "gamma:1.8", "linear"):
        r = parse_response(name)
        np.testing.assert_allclose(r.to_code(r.to_linear(c)), c, rtol=0, atol=1e-12)
        assert parse_response(r.name).name == r.name
    # IEC 61966-2-1: the knee 0.04045 -> 0.0031308 (linear part c / 12.92), 0.5 -> 0.214041,
    # 1 -> 1, the power part ((c + 0.055) / 1.055)^2.4
    srgb = parse_response("srgb")
    np.testing.assert_allclose(srgb.to_linear(np.array([0.04045, 0.5, 1.0])),
                               [0.04045 / 12.92, (0.555 / 1.055) ** 2.4, 1.0], rtol=1e-15)  # fmt: skip
    assert srgb.to_linear(np.array([0.04045]))[0] == pytest.approx(0.0031308, abs=1e-7)
    np.testing.assert_allclose(parse_response("gamma:2.2").to_linear(c), c**2.2, rtol=1e-12)
    odd = Response.from_dict(json.loads(json.dumps(parse_response("gamma:2.123456789").to_dict())))
    assert odd.gamma == 2.123456789  # recorded exactly, not as its 6-digit name
    for bad in ("gamma:0", "gamma:-1", "gamma:x", "log"):
        with pytest.raises(ConfigError, match="response"):
            parse_response(bad)


def test_debevec_recovers_a_known_response_from_a_bracket():
    """An 8-bit camera with response L = c^2.2, eight exposures one stop apart of a random
    scene: Debevec's curve, normalised at code 128, within 2% (log) of the truth over codes
    30-230 (measured 0.7%; its smoothness prior bends the ends, 18% off at codes 10 and 245,
    where few pixels constrain it). The table round trips through its dict."""
    rng = np.random.default_rng(3)
    radiance = np.exp(rng.uniform(np.log(0.02), np.log(1.0), size=(48, 64, 3)))
    times = [2.0**k for k in range(-6, 2)]
    true = parse_response("gamma:2.2")
    bracket = [
        np.rint(true.to_code(np.clip(radiance * t * 4, 0, 1)) * 255).astype(np.uint8) for t in times
    ]
    r = recover_response(bracket, times, "debevec")
    assert r.kind == "table" and r.table.shape == (256, 3) and r.table[255].tolist() == [1, 1, 1]
    c = np.arange(30, 231)
    truth = (c / 255.0) ** 2.2 / (128 / 255.0) ** 2.2
    err = np.abs(np.log(r.table[c] / r.table[128]) - np.log(truth)[:, None])
    assert err.max() < 0.02
    back = Response.from_dict(json.loads(json.dumps(r.to_dict())))
    np.testing.assert_array_equal(back.table, r.table)
    codes = np.arange(256)[:, None].repeat(3, axis=1) / 255.0
    np.testing.assert_allclose(
        back.to_code(back.to_linear(codes))[30:231], codes[30:231], atol=1e-9
    )
    with pytest.raises(InputError, match="8-bit RGB images only"):
        recover_response([b.astype(np.uint16) for b in bracket], times, "debevec")
    with pytest.raises(InputError, match="must be > 0 and differ"):
        recover_response(bracket[:2], [0.1, 0.1], "robertson")


def test_clipped_and_near_black_pixels_are_found_per_frame():
    code = np.array([[[1.0, 0.2, 0.2], [0.5, 0.5, 0.5]], [[1 / 255, 0, 1 / 255], [2 / 255, 0, 0]]])
    clipped, black = pixel_validity(code, 8)
    assert clipped.tolist() == [[True, False], [False, False]]
    # below NEAR_BLACK_STEPS (2) codes in every channel; code 2 is signal
    assert black.tolist() == [[False, False], [True, False]]
    assert NEAR_BLACK_STEPS == 2.0 and CLIP_FRACTION == 0.99
    clipped, black = pixel_validity(code * 1e3, None)  # float EXR: never clipped or quantised
    assert not clipped.any() and not black.any()


def test_png_and_exif_metadata_say_srgb(tmp_path):
    img = np.full((4, 4, 3), 100, np.uint8)
    cv2.imwrite(str(tmp_path / "plain.png"), img)
    assert metadata_encoding(tmp_path / "plain.png") is None
    for kind, body, want in (
        (b"sRGB", b"\x00", "srgb"),
        (b"gAMA", struct.pack(">I", 45455), "gamma:2.2"),
    ):
        path = tmp_path / f"{kind.decode()}.png"
        cv2.imwrite(str(path), img)
        _add_png_chunk(path, kind, body)
        assert metadata_encoding(path) == want
        assert cv2.imread(str(path)) is not None  # still a valid PNG
    cv2.imwrite(str(tmp_path / "a.jpg"), img)
    assert metadata_encoding(tmp_path / "a.jpg") == "srgb"  # JFIF: sRGB


def test_lambertian_data_test_tells_encoded_from_linear():
    """12 lights on a matte sphere: the sRGB-encoded 8-bit set is most Lambertian after sRGB
    (or a gamma near 2.2) decoding, the linear set as it is."""
    d = _dome(12)
    images, nm = _lambert_set(d, np.full((12, 3), 2.0))
    mask = np.linalg.norm(nm, axis=2) > 0.5
    lights = d * 2.0
    for enc, want in (("srgb", {"srgb", "gamma:2.2", "gamma:2.4"}), ("linear", {"linear"})):
        r = parse_response(enc)
        codes = np.rint(r.to_code(np.clip(images, 0, 1)) * 255) / 255
        c = codes[:, mask]
        valid = np.all(c > 2 / 255, axis=2) & np.all(c < 0.99, axis=2)
        check = lambertian_consistency(c, lights, valid)
        assert check.best in want, check.scores
        other = "linear" if enc == "srgb" else "srgb"
        assert check.worse_than_best(other) > 1.5, check.scores


# ------------------------------------------------------------------- a simulated session
N_LEDS = 12
RADIUS_M = 0.045


@pytest.fixture(scope="module")
def sim_session(tmp_path_factory):
    """A processed, calibrated session of the simulated kind, written through the session store
    (journal, manifest): a glossy Cook-Torrance sphere (48 px) rendered under 12 LEDs on a 1 m
    dome in the near field (calibrated positions, points.exr: each pixel its own direction and
    1/r^2), a perspective camera (camera.json, per-pixel views), plus a two-LED frame and an
    environment frame that DiLiGenT cannot hold."""
    from calibrate import LightCalibration
    from calibrate.camera import CameraModel
    from calibrate.io import camera_doc, lights_doc, write_json
    from capture.session import open_session
    from capture.video import _pixel_views
    from reconstruct.brdf import make_brdf
    from reconstruct.envmap import NearLights
    from reconstruct.render import render

    root = tmp_path_factory.mktemp("sim")
    dirs = _dome(N_LEDS, seed=5)
    positions = 1.0 * dirs
    irr = np.tile([[2.0, 1.7, 1.4]], (N_LEDS, 1)) * np.linspace(0.8, 1.2, N_LEDS)[:, None]
    nm = render_sphere_normals(SIZE)
    mask = np.linalg.norm(nm, axis=2) > 0.5
    points = np.where(mask[..., None], RADIUS_M * nm, 0.0)
    f = 0.09 / SIZE
    camera = CameraModel([[1 / f, 0, SIZE / 2 - 0.5], [0, 1 / f, SIZE / 2 - 0.5], [0, 0, 1]],
                         np.zeros(5), (SIZE, SIZE), np.diag([1.0, -1.0, -1.0]), [0, 0, 1.0])  # fmt: skip
    views = _pixel_views(camera, mask)
    brdf = make_brdf("cook_torrance", diffuse=(0.35, 0.25, 0.15), specular=0.3, roughness=0.25)
    with open_session(root, "sim", create=True) as s:
        calib, proc = s.path / "calibration", s.path / "processed"
        proc.mkdir()
        write_json(calib / "camera.json", camera_doc(camera, pose_source="assumed"))
        s.record_file("calibration/camera.json")
        cal = LightCalibration(dirs, positions, dirs, irr, np.zeros(3), np.ones(N_LEDS, bool),
                               np.zeros((N_LEDS, 2)), None)  # fmt: skip
        write_json(calib / "lights.json", lights_doc(cal))
        s.record_file("calibration/lights.json")
        write_exr(calib / "normals.exr", nm.astype(np.float32))
        write_exr(calib / "points.exr", points.astype(np.float32))
        s.record_file("calibration/normals.exr")
        s.record_file("calibration/points.exr")
        groups = {}

        def frame(name, leds, **extra):
            img = np.zeros(nm.shape)
            img[mask] = render(brdf, nm[mask], NearLights(positions[leds], irr[leds], np.zeros(3)),
                               views, points=points[mask])  # fmt: skip
            write_exr(proc / f"{name}.exr", img.astype(np.float32))
            s.record_file(f"processed/{name}.exr")
            groups[name] = {"file": f"processed/{name}.exr", "angle_deg": 0.0, "board_view": None,
                            "environment": False, "space": "ACEScg", **extra}  # fmt: skip

        for k in range(N_LEDS):
            frame(f"lights-a0-led{k:02d}", [k], lights=f"led:{k}")
        frame("lights-a0-leds0_1", [0, 1], lights="leds:0,1")
        frame("env-a0", [2], lights="environment", environment=True)
        s.commit_file("processed/index.json", json.dumps({"groups": groups}).encode())
    return root


def _fit(sessions, name, *, distant=False):
    """The multi-frame fit `rig reconstruct --session` runs (PARAMS), optionally with the
    session's LEDs taken as distant lights (what a DiLiGenT set holds)."""
    from reconstruct.bases import make_basis
    from reconstruct.multiframe import fit_frames
    from rig.pipeline.frames import frames_from_session

    args = Namespace(session=name, sessions_dir=str(sessions), pixels=600, seed=0, env_height=None)
    inp = frames_from_session(args)
    if distant:  # the frames and lighting a DiLiGenT set can hold: single LEDs, distant
        inp.frames.lights["positions"] = None
        inp.frames.entries = [e for e in inp.frames.entries if len(e["leds"]) == 1]
    basis = make_basis("halfdiff", n_theta_h=6, n_theta_d=2, n_phi_d=1)
    return fit_frames(inp.frames, basis, lam="1e-6max", mode="stacked").brdf, inp


def test_diligent_round_trip_fits_the_same_brdf(sim_session, tmp_path, capsys):
    """Session -> `rig session export --format diligent` (float EXR) -> `rig session import`
    fits the same BRDF to 1e-6. DiLiGenT holds distant lights only, so the reference is the
    same frames of the original session fitted with the same distant lighting (each LED's
    direction and irradiance at the object centre): the LED positions (near field), the two-LED
    frame and the environment frame are not round-tripped and the export says so. What is
    round-tripped exactly: the images (bit for bit), directions and per-channel intensities
    (17 digits), the normals and mask, the camera (rig-export.json) and the colour space."""
    out = tmp_path / "dil"
    assert main(["session", "export", "--session", "sim", "--sessions-dir", str(sim_session),
                 "--format", "diligent", "--out", str(out)]) == 0  # fmt: skip
    cap = capsys.readouterr()
    assert "exported 12 frames" in cap.out and "1 x light pattern 'leds:0,1'" in cap.out
    assert "1 x environment lighting" in cap.out and "near field" in cap.err
    names = (out / "filenames.txt").read_text().split()
    assert names == [f"{k:03d}.exr" for k in range(1, 13)]
    np.testing.assert_array_equal(
        read_exr(out / "001.exr"), read_exr(sim_session / "sim/processed/lights-a0-led00.exr")
    )
    back = tmp_path / "sessions"
    assert main(["session", "import", str(out), "--session", "back", "--sessions-dir", str(back),
                 "--no-progress", "--shadow-fraction", "0"]) == 0  # fmt: skip
    assert "diligent layout" in capsys.readouterr().out
    info = json.loads((back / "back/session.json").read_text())["import"]
    assert info["layout"] == "diligent" and info["response"]["name"] == "linear"
    assert set(info["files"]) >= {"filenames.txt", "light_directions.txt", "mask.png", "001.exr"}
    from capture.session import sha256_file

    assert info["files"]["light_intensities.txt"] == sha256_file(out / "light_intensities.txt")
    ref, ref_inp = _fit(sim_session, "sim", distant=True)
    got, got_inp = _fit(back, "back")
    assert got_inp.colour_space == ref_inp.colour_space == "ACEScg"
    assert got_inp.description["perspective"] and not got_inp.description["near_field_leds"]
    assert len(got_inp.frames) == len(ref_inp.frames) == N_LEDS
    # float EXR, no shadow mask: nothing clipped or masked
    assert got_inp.frames.entries[0]["valid"] is None
    scale = np.abs(ref.coefficients).max()
    np.testing.assert_allclose(got.coefficients, ref.coefficients, rtol=0, atol=1e-6 * scale)
    # and the near-field fit of the original is another fit: that part is not round-tripped
    near, _ = _fit(sim_session, "sim")
    assert np.abs(near.coefficients - ref.coefficients).max() > 1e-3 * scale


def test_png16_export_is_quantised_to_a_65535th_of_the_peak(sim_session, tmp_path):
    out = tmp_path / "dil16"
    assert main(["session", "export", "--session", "sim", "--sessions-dir", str(sim_session),
                 "--out", str(out), "--images", "png16"]) == 0  # fmt: skip
    side = json.loads((out / "rig-export.json").read_text())
    peak = side["peak"]
    code = cv2.imread(str(out / "001.png"), cv2.IMREAD_UNCHANGED)
    assert code.dtype == np.uint16 and code.max() <= 65535
    ref = read_exr(sim_session / "sim/processed/lights-a0-led00.exr").astype(float)
    assert np.abs(code[..., ::-1] / 65535 * peak - ref).max() <= 0.5 * peak / 65535 * (1 + 1e-6)
    intens = np.loadtxt(out / "light_intensities.txt")
    from calibrate.io import read_lights

    cal, _ = read_lights(sim_session / "sim/calibration/lights.json")
    np.testing.assert_allclose(intens * peak, cal.irradiance, rtol=1e-15)
    sessions = tmp_path / "s"
    assert main(["session", "import", str(out), "--session", "b16", "--sessions-dir",
                 str(sessions), "--no-progress"]) == 0  # fmt: skip
    entry = json.loads((sessions / "b16/processed/index.json").read_text())["groups"]
    assert entry["import-a0-led000"]["response"] == "linear"  # 16 bit, no tag: DiLiGenT's way


def test_png16_export_scales_by_the_object_not_a_highlight_in_view(sim_session, tmp_path):
    """A highlight 100x the object's brightest pixel outside the mask (a chrome ball's) used to
    set the scale and leave the object a few hundred codes; the object spans the codes now."""
    import shutil

    root = tmp_path / "sessions"
    shutil.copytree(sim_session / "sim", root / "sim")
    path = root / "sim/processed/lights-a0-led00.exr"
    img = read_exr(path).astype(np.float32)
    mask = np.linalg.norm(read_exr(root / "sim/calibration/normals.exr"), axis=2) >= 0.5
    object_peak = max(float(read_exr(p)[mask].max()) for p in (root / "sim/processed").glob(
        "lights-a0-led*.exr"))  # fmt: skip
    img[0, 0] = 100 * object_peak  # a corner pixel, off the sphere
    write_exr(path, img)
    out = tmp_path / "dil16"
    assert main(["session", "export", "--session", "sim", "--sessions-dir", str(root),
                 "--out", str(out), "--images", "png16"]) == 0  # fmt: skip
    side = json.loads((out / "rig-export.json").read_text())
    assert side["peak"] == pytest.approx(object_peak, rel=1e-6)
    codes = [cv2.imread(str(out / f"{k:03d}.png"), cv2.IMREAD_UNCHANGED)[mask].max()
             for k in range(1, N_LEDS + 1)]  # fmt: skip
    assert max(codes) == 65535
    assert cv2.imread(str(out / "001.png"), cv2.IMREAD_UNCHANGED)[0, 0].max() == 65535  # clipped


# -------------------------------------------------------------------------- plain layout
def _plain_set(folder, *, response="srgb", intensity_form="rgb", saturate=False, **kw):
    d = _dome(12, seed=2)
    intens = np.tile([[2.0, 1.8, 1.6]], (12, 1)) * np.linspace(0.7, 1.3, 12)[:, None]
    if intensity_form == "one":
        intens = intens[:, :1].repeat(3, axis=1)
    images, nm = _lambert_set(d, intens * (4.0 if saturate else 1.0))
    tail = {"rgb": lambda i: " ".join(f"{v:.17g}" for v in i), "one": lambda i: f"{i[0]:.17g}",
            "none": lambda i: ""}[intensity_form]  # fmt: skip
    lines = [
        " ".join(f"{v:.17g}" for v in dk) + " " + tail(ik) for dk, ik in zip(d, intens, strict=True)
    ]
    _write_png_set(folder, images, nm, parse_response(response), lights_lines=lines, **kw)
    return d, intens, images, nm


def test_plain_layout_with_a_lights_file_and_intensities(tmp_path, capsys):
    """Images in name order, lights.txt with 'x y z R G B' or 'x y z I' per line: the session's
    lights are those directions and intensities, its frames the sRGB-decoded codes, and the fit
    recovers the sphere's albedo."""
    for form in ("rgb", "one"):
        d, intens, _, _ = _plain_set(tmp_path / form, intensity_form=form)
        assert main(["session", "import", str(tmp_path / form), "--session", form,
                     "--sessions-dir", str(tmp_path / "S"), "--response", "srgb",
                     "--no-progress"]) == 0  # fmt: skip
        doc = json.loads((tmp_path / "S" / form / "calibration/lights.json").read_text())
        np.testing.assert_allclose(doc["lights"]["directions"], d, rtol=0, atol=1e-15)
        np.testing.assert_allclose(doc["lights"]["irradiance"], intens, rtol=1e-15)
        assert doc["lights"]["positions_m"] is None  # distant lights
    capsys.readouterr()
    frame = read_exr(tmp_path / "S/rgb/processed/import-a0-led003.exr")
    code = cv2.imread(str(tmp_path / "rgb/img03.png"))[..., ::-1] / 255.0
    np.testing.assert_array_equal(frame, parse_response("srgb").to_linear(code).astype(np.float32))
    assert main(["reconstruct", "--session", "rgb", "--sessions-dir", str(tmp_path / "S"),
                 *PARAMS]) == 0  # fmt: skip
    from reconstruct.brdffile import load_brdf

    fitted = load_brdf(tmp_path / "S/rgb/reconstruct/brdf.npz")
    wi = np.array([[0.3, 0.2, np.sqrt(1 - 0.13)]])
    rho = fitted.eval(wi, np.array([[0.0, 0.0, 1.0]]))
    # 8-bit quantisation and photometric-stereo normals at import: within 3% of albedo / pi
    np.testing.assert_allclose(np.ravel(rho) * np.pi, [0.6, 0.5, 0.4], rtol=0.03)


def _import(folder, sessions, name, *extra):
    return main(["session", "import", str(folder), "--session", name, "--sessions-dir",
                 str(sessions), "--no-progress", *extra])  # fmt: skip


def test_an_srgb_set_imported_as_linear_is_warned_about(tmp_path, capsys):
    """The data test flags sRGB-encoded 8-bit images declared linear (no tag in the files): the
    import warns and records it; the file's sRGB chunk is reported as well; a linear set
    declared linear gets no warning, and ``auto`` picks each set's own response."""
    from capture.image_sets import check_response, read_image_set

    _plain_set(tmp_path / "enc")
    _plain_set(tmp_path / "lin", response="linear")
    _plain_set(tmp_path / "tag", srgb_chunk=True)
    assert _import(tmp_path / "enc", tmp_path / "S", "enc", "--response", "linear") == 0
    err = capsys.readouterr().err
    assert "warning: response linear: the images fit a Lambertian model" in err
    assert "import with --response srgb" in err or "import with --response gamma:2.2" in err
    info = json.loads((tmp_path / "S/enc/session.json").read_text())["import"]
    assert info["response"]["name"] == "linear" and len(info["warnings"]) == 1
    assert (
        info["response_check"]["scores"]["linear"] > 1.5 * info["response_check"]["scores"]["srgb"]
    )

    def check(name, spec):
        return check_response(read_image_set(tmp_path / name), spec)

    assert check("lin", "linear").warnings == []
    tagged = check("tag", "linear")
    assert any("img00.png says it is encoded (srgb)" in w for w in tagged.warnings)
    assert check("tag", "auto").how == "the file says srgb"
    for name, want in (("enc", "srgb"), ("lin", "linear")):
        auto = check(name, "auto")
        assert auto.response.name == want and "data test" in auto.how and not auto.warnings


def test_clipped_and_near_black_pixels_are_masked_and_left_out_of_the_fit(tmp_path, capsys):
    """A set lit 4x too brightly clips in 8 bits: each frame's mask (processed/*-valid.png)
    marks its clipped, near-black and shadowed pixels, and the frames the fit reads give them
    weight 0 (the frame keeps every pixel of the view: frames differ in their valid pixels)."""
    from capture.image_sets import shadow_masks
    from rig.pipeline.frames import frames_from_session

    _plain_set(tmp_path / "hot", saturate=True)
    assert _import(tmp_path / "hot", tmp_path / "S", "hot", "--response", "srgb") == 0
    root = tmp_path / "S/hot"
    groups = json.loads((root / "processed/index.json").read_text())["groups"]
    code = cv2.imread(str(tmp_path / "hot/img05.png"))[..., ::-1] / 255.0
    clipped, black = pixel_validity(code, 8)
    valid = cv2.imread(str(root / groups["import-a0-led005"]["valid"]), cv2.IMREAD_GRAYSCALE)
    mask = cv2.imread(str(tmp_path / "hot/mask.png"), cv2.IMREAD_GRAYSCALE) > 127
    srgb = parse_response("srgb")
    codes = [
        cv2.imread(str(p))[..., ::-1] / 255.0 for p in sorted((tmp_path / "hot").glob("img*.png"))
    ]
    other = np.stack([~np.logical_or(*pixel_validity(c, 8)) for c in codes])
    shadow = shadow_masks(np.stack([srgb.to_linear(c).mean(axis=2) for c in codes]), other, mask)
    np.testing.assert_array_equal(valid == 255, ~(clipped | black | shadow[5]))
    assert shadow[5].any() and not (shadow[5] & ~mask).any()
    assert groups["import-a0-led005"]["clipped_pixels"] == int((clipped & mask).sum()) > 50
    assert sum(g["near_black_pixels"] for g in groups.values()) > 0
    args = Namespace(session="hot", sessions_dir=str(tmp_path / "S"), pixels=None, seed=0,
                     env_height=None)  # fmt: skip
    inp = frames_from_session(args)
    frame = inp.frames.load(5)
    top = parse_response("srgb").to_linear(np.array([CLIP_FRACTION]))[0]
    used = frame.weight > 0
    assert frame.pixels[used].max() < top  # no clipped value reaches the fit
    assert frame.pixels[~used].max() >= top  # the clipped ones are there with weight 0
    assert frame.n_pixels == int(_fit_mask(root).sum())
    assert int(used.sum()) == int((valid == 255)[_fit_mask(root)].sum())
    assert "2 x" not in capsys.readouterr().err


def _fit_mask(root):
    from rig.pipeline.frames import fit_mask

    return fit_mask(np.linalg.norm(read_exr(root / "calibration/normals.exr"), axis=2) >= 0.5)


@pytest.fixture(scope="module")
def diligent_set(sim_session, tmp_path_factory):
    out = tmp_path_factory.mktemp("dil") / "set"
    assert main(["session", "export", "--session", "sim", "--sessions-dir", str(sim_session),
                 "--out", str(out), "--images", "png16"]) == 0  # fmt: skip
    return out


def _damaged(diligent_set, tmp_path, damage):
    import shutil

    folder = tmp_path / "bad"
    shutil.copytree(diligent_set, folder)
    damage(folder)
    return folder


def _drop_line(name, k=0):
    def damage(folder):
        lines = (folder / name).read_text().splitlines(keepends=True)
        (folder / name).write_text("".join(lines[:k] + lines[k + 1 :]))

    return damage


def _scale_line(folder):
    lines = (folder / "light_directions.txt").read_text().splitlines()
    lines[3] = " ".join(str(1.1 * float(v)) for v in lines[3].split())
    (folder / "light_directions.txt").write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        (
            lambda f: (f / "light_intensities.txt").unlink(),
            r"light_intensities.txt: missing \(one R G B intensity per image\)",
        ),
        (lambda f: (f / "005.png").unlink(), r"005.png: missing \(listed in filenames.txt\)"),
        (
            _drop_line("light_directions.txt"),
            r"light_directions.txt: 11 lines for the 12 images of filenames.txt",
        ),
        (
            lambda f: cv2.imwrite(str(f / "mask.png"), np.zeros((10, 12), np.uint8)),
            r"001.png: image is 48x48 px, the mask mask.png 12x10; every image must have the mask's size",
        ),
        (_scale_line, r"line 4: light direction .* has length 1\.1; expected a unit vector"),
        (
            lambda f: (f / "light_intensities.txt").write_text("1 2\n" * 12),
            r"line 1 has 2 values; expected 1 or 3",
        ),
        (
            lambda f: cv2.imwrite(str(f / "003.png"), np.zeros((48, 48, 3), np.uint8)),
            r"003.png: 8-bit, 001.png 16-bit; one bit depth per set",
        ),
        (lambda f: (f / "007.png").write_bytes(b"not a png"), r"007.png: OpenCV cannot decode it"),
    ],
    ids=[
        "missing-file",
        "missing-image",
        "count",
        "mask-size",
        "non-unit",
        "columns",
        "bits",
        "undecodable",
    ],
)
def test_bad_input_gets_one_clear_error_and_nothing_is_written(
    diligent_set, tmp_path, capsys, damage, message
):
    import re

    folder = _damaged(diligent_set, tmp_path, damage)
    sessions = tmp_path / "S"
    assert _import(folder, sessions, "x") == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and re.search(message, err[0]), err
    assert not sessions.exists() or not any(sessions.iterdir())


def test_a_failure_while_writing_leaves_no_session(diligent_set, tmp_path, monkeypatch, capsys):
    import capture.image_sets

    real, calls = capture.image_sets.write_exr, []

    def failing(*a, **k):
        calls.append(1)
        if len(calls) == 4:
            raise OSError(28, "No space left on device")
        return real(*a, **k)

    monkeypatch.setattr(capture.image_sets, "write_exr", failing)  # the writes of the import
    sessions = tmp_path / "S"
    assert _import(diligent_set, sessions, "x") == 1  # one line, no traceback (rig.cli)
    assert "the disk is full; free space and rerun" in capsys.readouterr().err
    assert len(calls) == 4 and not any(sessions.iterdir())
    monkeypatch.undo()
    assert _import(diligent_set, sessions, "x") == 0  # the same import then goes through
    assert _import(diligent_set, sessions, "x") == 1
    assert "exists already" in capsys.readouterr().err


def _chrome_ball(directions, size=64, centre=(30.3, 33.6), radius=22.0, sigma=0.8):
    """Orthographic chrome-ball images: a dim ball with a Gaussian highlight where it mirrors
    each light into the camera at +Z (normal = the half vector of the light and (0, 0, 1))."""
    rows, cols = np.mgrid[0:size, 0:size]
    ball = np.hypot(cols - centre[0], rows - centre[1]) < radius
    images = []
    for d in directions:
        h = d + np.array([0.0, 0.0, 1.0])
        h = h / np.linalg.norm(h)
        u, v = centre[0] + radius * h[0], centre[1] - radius * h[1]
        spot = np.exp(-((cols - u) ** 2 + (rows - v) ** 2) / (2 * sigma**2))
        images.append(np.repeat((np.where(ball, 0.02, 0.0) + 0.9 * spot * ball)[..., None], 3, 2))
    return images, ball


def test_chrome_ball_images_give_the_lights_and_rig_calibrate_runs_on_imports(tmp_path, capsys):
    """A plain set with chrome/ (one ball image per light and the ball's mask) and no light
    directions: they come from the highlights (orthographic mirror), within 0.5 deg of the
    truth (measured 0.18 deg: the ball radius from the mask's pixel count, the centroid of an
    8-bit sRGB spot cut by the ball's edge); `rig calibrate` on the imported session
    recomputes them and the photometric-stereo normals; the steps it cannot run say why."""
    from capture.response import Response

    d, intens, _, _ = _plain_set(tmp_path / "set", intensity_form="one")
    (tmp_path / "set/lights.txt").write_text("".join(f"{i[0]:.17g}\n" for i in intens))
    images, ball = _chrome_ball(d)
    srgb = Response("srgb")
    (tmp_path / "set/chrome").mkdir()
    for k, im in enumerate(images):
        code = np.rint(srgb.to_code(im) * 255).astype(np.uint8)
        cv2.imwrite(str(tmp_path / f"set/chrome/ball{k:02d}.png"), code[..., ::-1])
    cv2.imwrite(str(tmp_path / "set/chrome/mask.png"), ball.astype(np.uint8) * 255)
    sessions = tmp_path / "S"
    assert _import(tmp_path / "set", sessions, "c1", "--response", "srgb") == 0
    doc = json.loads((sessions / "c1/calibration/lights.json").read_text())
    got = np.asarray(doc["lights"]["directions"])
    err = np.degrees(np.arccos(np.clip(np.sum(got * d, axis=1), -1, 1)))
    assert err.max() < 0.5, err
    np.testing.assert_allclose(doc["lights"]["irradiance"], intens, rtol=1e-15)
    capsys.readouterr()
    argv = ["calibrate", "--session", "c1", "--sessions-dir", str(sessions)]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "12 of 12 highlights found on the chrome ball" in out
    assert "normals: normals.exr by photometric stereo of 12 frames" in out
    again = json.loads((sessions / "c1/calibration/lights.json").read_text())["lights"]
    np.testing.assert_allclose(again["directions"], got, atol=1e-12)  # the import's own route
    assert main([*argv[:1], "camera", *argv[1:]]) == 1
    assert "camera: session c1 is an imported image set" in capsys.readouterr().err
    assert main(["process", "--session", "c1", "--sessions-dir", str(sessions)]) == 0
    assert "imported image set: its images were linearised" in capsys.readouterr().out
    assert main(["session", "verify", "--session", "c1", "--sessions-dir", str(sessions)]) == 0


def test_every_image_type_reads_the_same_codes(tmp_path):
    """8-bit PNG, TIFF, TGA (Pillow), 16-bit PNG and TIFF, float EXR: code values in [0, 1]
    (integer / (2^bits - 1)), RGB order kept, grey repeated to three channels; JPEG within its
    compression; anything else is refused by name."""
    from PIL import Image

    from capture.images import read_image

    rng = np.random.default_rng(1)
    rgb8 = rng.integers(0, 256, (6, 7, 3), dtype=np.uint8)
    rgb16 = rng.integers(0, 65536, (6, 7, 3), dtype=np.uint16)
    for name in ("a.png", "a.tif"):
        cv2.imwrite(str(tmp_path / name), rgb8[..., ::-1])
        img = read_image(tmp_path / name)
        assert img.bits == 8
        np.testing.assert_array_equal(img.code, rgb8 / 255.0)
    Image.fromarray(rgb8).save(tmp_path / "a.tga")
    np.testing.assert_array_equal(read_image(tmp_path / "a.tga").code, rgb8 / 255.0)
    for name in ("b.png", "b.tif"):
        cv2.imwrite(str(tmp_path / name), rgb16[..., ::-1])
        img = read_image(tmp_path / name)
        assert img.bits == 16
        np.testing.assert_array_equal(img.code, rgb16 / 65535.0)
    cv2.imwrite(str(tmp_path / "g.png"), rgb8[..., 0])
    np.testing.assert_array_equal(read_image(tmp_path / "g.png").code[..., 2], rgb8[..., 0] / 255)
    smooth = np.repeat(np.linspace(40, 200, 7, dtype=np.uint8)[None, :, None], 6, 0).repeat(3, 2)
    cv2.imwrite(str(tmp_path / "a.jpg"), smooth, [cv2.IMWRITE_JPEG_QUALITY, 100])
    assert np.abs(read_image(tmp_path / "a.jpg").code - smooth / 255).max() <= 3 / 255
    write_exr(tmp_path / "a.exr", rgb16.astype(np.float32) / 7.0)
    img = read_image(tmp_path / "a.exr")
    assert img.bits is None
    np.testing.assert_array_equal(img.code, rgb16.astype(np.float32) / np.float32(7.0))
    (tmp_path / "a.bmp").write_bytes(b"BM")
    with pytest.raises(InputError, match=r"\.bmp is not an image type rig reads; valid: \.png"):
        read_image(tmp_path / "a.bmp")


def test_a_published_diligent_folder_maps_to_rig_frames(tmp_path, capsys):
    """A folder as DiLiGenT publishes it (16-bit PNGs, no rig sidecar), built from the dataset's
    own convention: pixel (row i, col j) of a sphere has the normal x = (j - c) / r (right),
    y = (c - i) / r (up), z toward the camera. The import keeps the directions as they are
    (DiLiGenT's frame is rig's world frame), takes 16-bit untagged PNGs as linear, and its
    photometric-stereo normals (when Normal_gt.mat is left out) agree with Normal_gt within
    0.5 deg (measured median 0.002, max 0.016 deg: 16-bit quantisation); a flipped axis would be
    off by twice its angle."""
    import scipy.io

    size, n = 40, 10
    c, r = (size - 1) / 2, size / 2 - 1
    i, j = np.mgrid[0:size, 0:size]
    x, y = (j - c) / r, (c - i) / r
    inside = x**2 + y**2 < 0.95
    normal = np.where(
        inside[..., None], np.dstack([x, y, np.sqrt(np.clip(1 - x**2 - y**2, 0, 1))]), 0
    )
    d = _dome(n, seed=9)
    intens = np.tile([[0.9, 1.0, 1.1]], (n, 1)) * np.linspace(0.8, 1.2, n)[:, None]
    folder = tmp_path / "ballPNG"
    folder.mkdir()
    names = []
    for k in range(n):
        img = np.clip(normal @ d[k], 0, None)[..., None] * intens[k] * 0.5
        names.append(f"{k + 1:03d}.png")
        code = np.rint(np.clip(img, 0, 1) * 65535).astype(np.uint16)
        cv2.imwrite(str(folder / names[-1]), code[..., ::-1])
    (folder / "filenames.txt").write_text("\n".join(names) + "\n")
    np.savetxt(folder / "light_directions.txt", d, fmt="%.6f")
    np.savetxt(folder / "light_intensities.txt", intens, fmt="%.6f")
    cv2.imwrite(str(folder / "mask.png"), inside.astype(np.uint8) * 255)
    sessions = tmp_path / "S"
    assert _import(folder, sessions, "ball") == 0
    out = capsys.readouterr().out
    assert "diligent layout" in out and "response linear (16-bit images without an encoding" in out
    doc = json.loads((sessions / "ball/calibration/lights.json").read_text())["lights"]
    dirs = np.loadtxt(folder / "light_directions.txt")
    np.testing.assert_allclose(doc["directions"], dirs / np.linalg.norm(dirs, axis=1)[:, None])
    got = read_exr(sessions / "ball/calibration/normals.exr")[inside]
    err = np.degrees(np.arccos(np.clip(np.sum(got * normal[inside], axis=1), -1, 1)))
    assert np.median(err) < 0.5, np.median(err)
    scipy.io.savemat(str(folder / "Normal_gt.mat"), {"Normal_gt": normal})
    assert _import(folder, sessions, "ball-gt") == 0
    np.testing.assert_array_equal(
        read_exr(sessions / "ball-gt/calibration/normals.exr"), normal.astype(np.float32)
    )
