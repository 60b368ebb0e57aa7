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
    (folder / "lights.txt").write_text("# x y z intensity\n" + "".join(f"{l}\n" for l in lights_lines))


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
    np.testing.assert_allclose(back.to_code(back.to_linear(codes))[30:231], codes[30:231], atol=1e-9)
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
    for kind, body, want in ((b"sRGB", b"\x00", "srgb"), (b"gAMA", struct.pack(">I", 45455), "gamma:2.2")):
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
