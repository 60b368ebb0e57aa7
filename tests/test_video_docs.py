"""docs/getting-started.md "A video instead of stills": its commands, run as written, fit the
simulated bench's clip end to end; and an 8-bit sRGB video goes through the camera response
and the per-frame masks of the image sets (capture.video, capture.response)."""

import re
import shlex
from pathlib import Path

import numpy as np

from rig.cli import main

DOC = Path(__file__).resolve().parents[1] / "docs" / "getting-started.md"


def _video_commands() -> list[str]:
    text = DOC.read_text("utf-8")
    section = text.split("## A video instead of stills", 1)[1].split("\n## ", 1)[0]
    block = re.search(r"```sh\n(.*?)```", section, re.S).group(1)
    return [line for line in block.splitlines() if line.strip()]


def test_the_documented_video_commands_fit_the_bench(tmp_path, monkeypatch, capsys):
    """Each line of the block is a `rig` command; run in a fresh folder they write the clip and
    a plausible fit of all six frames, in the clip's linear space, from the ball's lighting.
    How well it predicts novel lighting is measured by bench/bench_video_vs_stills.py."""
    from reconstruct.brdffile import load_brdf

    monkeypatch.chdir(tmp_path)
    commands = _video_commands()
    assert [c.split()[:2] for c in commands] == [["rig", "sim"], ["rig", "reconstruct"]]
    for line in commands:
        assert main(shlex.split(line)[1:]) == 0, line
    out = capsys.readouterr().out
    assert "Multi-frame: 6 frames" in out and "plausible" in out
    # a verdict against its frames and, beside the clip's truth, against the true material
    verdict = next(ln for ln in out.splitlines() if ln.startswith("Verdict: "))
    assert "frames vs the fit" in verdict and "vs the true material, unscaled" in verdict
    fitted = load_brdf(tmp_path / "clip" / "brdf.npz")
    assert fitted.settings["input"]["frames_used"] == 6
    assert fitted.settings["input"]["perspective"] is True
    assert (tmp_path / "clip" / "truth" / "scene.json").is_file()


def test_an_srgb8_video_is_linearised_by_the_response_and_clipped_pixels_left_out(tmp_path):
    """Frames of a bright ramp written as an 8-bit sRGB video: decoded with --response's curve
    (gamma:2.2 here, not sRGB: the codes come back as c^2.2), and the object's pixels at full
    scale are not in the frames the fit reads."""
    from capture.image_sets import response_from_spec
    from capture.video import VideoFrames, read_video, write_video

    h, w = 16, 24
    ramp = np.linspace(0.05, 1.6, w)[None, :, None] * np.ones((h, w, 3))
    write_video(tmp_path / "v.mp4", [np.clip(ramp, 0, 1)] * 2, encoding="srgb8")
    gamma = response_from_spec("gamma:2.2")
    frames = list(read_video(tmp_path / "v.mp4", response=gamma))
    assert frames[0].bits == 8 and frames[0].response is gamma
    srgb = list(read_video(tmp_path / "v.mp4"))
    code = srgb[0].response.to_code(srgb[0].image.astype(float))  # the decoded 8-bit codes
    np.testing.assert_allclose(frames[0].image, code**2.2, rtol=1e-5, atol=1e-6)
    normals = np.zeros((h, w, 3))
    normals[..., 2] = 1.0
    mask = np.ones((h, w), bool)
    env = np.ones((4, 8, 3), np.float32)
    source = VideoFrames(str(tmp_path / "v.mp4"), [0], [env], normals[mask], mask, None,
                         response=gamma)  # fmt: skip
    frame = source.load(0)
    clipped = np.any(code >= 0.99, axis=2)
    assert 0 < clipped.sum() < mask.sum()
    assert frame.n_pixels == int((~clipped & ~np.all(code < 2 / 255, axis=2)).sum())
    assert frame.pixels.max() < 0.99**2.2


def test_a_folder_of_webcam_png_frames_is_read_through_the_response(tmp_path):
    """`rig capture --camera video:0` commits 8-bit PNG frames: a folder of them is a frame
    sequence for --video, decoded with sRGB by default (or the given response)."""
    import cv2

    from capture.image_sets import response_from_spec
    from capture.video import read_frames

    codes = [np.full((4, 5, 3), 40 * (k + 1), np.uint8) for k in range(3)]
    for k, c in enumerate(codes):
        cv2.imwrite(str(tmp_path / f"spin-f{k:04d}.png"), c)
    frames = list(read_frames(tmp_path, step=2))
    assert [f.index for f in frames] == [0, 2] and frames[0].bits == 8
    srgb = response_from_spec("srgb")
    np.testing.assert_allclose(frames[1].image, srgb.to_linear(codes[2] / 255.0), rtol=1e-6)
    lin = list(read_frames(tmp_path, response=response_from_spec("linear")))
    np.testing.assert_allclose(lin[0].image, codes[0] / 255.0, rtol=1e-6)


def test_response_is_refused_where_it_would_be_ignored(capsys):
    assert main(["reconstruct", "--session", "s1", "--response", "srgb"]) == 1
    err = capsys.readouterr().err
    assert "--response applies to --video only; --session frames are linear already" in err
