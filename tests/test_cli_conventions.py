"""What every command shares: complete help, progress that suits its output, file modes that
honour the umask, and inputs no camera can produce refused with the pixel counts."""

from __future__ import annotations

import argparse
import io
import os
import re

import numpy as np
import pytest

from rig.cli import build_parser, main
from rig.progress import PlainProgress, end_bars, progress_bar, resolve


def _parsers(parser, name="rig"):
    yield name, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub_name, sub in action.choices.items():
                yield from _parsers(sub, f"{name} {sub_name}")


def test_help_is_complete_and_free_of_internal_references():
    problems = []
    for name, parser in _parsers(build_parser()):
        desc = (parser.description or "").strip()
        if not desc or desc.endswith(":") or not desc.endswith("."):
            problems.append(f"{name}: description {desc[-40:]!r} is not a full sentence")
        titles = [g.title or "" for g in parser._action_groups]
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                continue
            if not action.help:
                problems.append(f"{name}: {action.option_strings or action.dest} has no help")
        text = parser.format_help() + " ".join(titles)
        if re.search(r"\(issue \d+\)|issue \d+\b", text):
            problems.append(f"{name}: mentions an issue number")
    assert problems == []


LONG_COMMANDS = [
    ["capture", "--session", "s"],
    ["process", "--session", "s"],
    ["calibrate", "--session", "s"],
    ["reconstruct", "--out", "x.npz"],
    ["render", "--brdf", "b", "--normals", "n", "--env", "e", "--out", "o"],
    ["report", "--session", "s"],
    ["run", "--session", "s"],
    ["validate", "--session", "s"],
]


@pytest.mark.parametrize("argv", LONG_COMMANDS, ids=lambda a: a[0])
def test_every_long_command_takes_progress_and_no_progress(argv):
    parser = build_parser()
    for mode in ("auto", "bar", "plain", "none"):
        assert parser.parse_args([*argv, "--progress", mode]).progress == mode
    assert parser.parse_args([*argv, "--no-progress"]).progress == "none"
    assert parser.parse_args(argv).progress == "auto"


def test_auto_progress_is_plain_lines_when_stderr_is_not_a_terminal(capsys):
    assert resolve("auto") == "plain"  # pytest's stderr is a file, as a log is
    bar = progress_bar(range(20), mode="auto", desc="process s1", unit="group")
    assert isinstance(bar, PlainProgress)
    assert list(bar) == list(range(20))
    err = capsys.readouterr().err
    assert "\r" not in err and "\x1b" not in err  # no carriage returns or cursor codes
    lines = err.splitlines()
    # a line when it starts, then one at each tenth of the work: 2/20, 4/20, ... 20/20
    assert lines == [f"process s1: {n}/20 group" for n in (1, *range(2, 21, 2))]


def test_no_progress_prints_nothing(capsys):
    for _ in progress_bar(range(5), mode="none", desc="x"):
        pass
    assert capsys.readouterr().err == ""


def test_an_error_never_shares_a_line_with_a_bar(tmp_path, capsys):
    # a drawn bar is ended before the error is printed
    stream = io.StringIO()
    bar = progress_bar(total=10, mode="bar", desc="work", file=stream)
    bar.update(3)
    end_bars()
    assert stream.getvalue().endswith("\n") or stream.getvalue().endswith("\r")
    (tmp_path / "s").mkdir()
    code = main(["report", "--session", "s", "--sessions-dir", str(tmp_path), "--progress", "bar"])
    assert code == 1
    err = capsys.readouterr().err
    before, _, _ = err.partition("rig report: error:")
    assert before == "" or before.endswith("\n") or before.endswith("\r"), repr(err)


@pytest.mark.parametrize("umask", [0o022, 0o077, 0o002])
def test_brdf_files_and_exports_take_the_umask(tmp_path, umask):
    from reconstruct import make_brdf
    from reconstruct.bases import make_basis
    from reconstruct.brdffile import export_merl, save_brdf
    from reconstruct.fit import FittedBRDF

    old = os.umask(umask)
    try:
        basis = make_basis("halfdiff", n_theta_h=4, n_theta_d=1, n_phi_d=1)
        fitted = FittedBRDF(basis, np.full((3, basis.n_functions), 0.1), {}, {})
        save_brdf(tmp_path / "m.npz", fitted)
        export_merl(make_brdf("lambert", albedo=(0.5, 0.5, 0.5)), tmp_path / "m.binary")
        (tmp_path / "plain.txt").write_text("x")  # what an ordinary open() gives
    finally:
        os.umask(old)
    want = (tmp_path / "plain.txt").stat().st_mode & 0o777
    assert want == 0o666 & ~umask
    for name in ("m.npz", "m.binary"):
        assert (tmp_path / name).stat().st_mode & 0o777 == want, name
    assert not list(tmp_path.glob("*.part"))


def test_a_file_that_is_not_an_npz_is_named_as_such(tmp_path, capsys):
    from capture.exr import write_exr

    fake = tmp_path / "m.npz"
    write_exr(tmp_path / "i.exr", np.ones((4, 4, 3), np.float32))
    fake.write_bytes((tmp_path / "i.exr").read_bytes())
    assert main(["brdf", "plot", str(fake), "--out", str(tmp_path / "p.png")]) == 1
    err = capsys.readouterr().err
    assert f"{fake}: not a rig BRDF file" in err and "pickle" not in err


@pytest.fixture(scope="module")
def lit_sphere(tmp_path_factory):
    from capture.exr import write_exr
    from reconstruct import Environment, make_brdf, render, render_sphere_normals

    d = tmp_path_factory.mktemp("img")
    env = np.full((8, 16, 3), 1.0, np.float32)
    normals = render_sphere_normals(20).astype(np.float32)
    image = render(make_brdf("lambert", albedo=(0.5, 0.4, 0.3)), normals, Environment(env))
    write_exr(d / "env.exr", env)
    write_exr(d / "normals.exr", normals)
    mask = np.linalg.norm(normals, axis=2) >= 0.5
    return d, image, int(mask.sum())


@pytest.mark.parametrize(
    "make, says",
    [
        (lambda img: -img, "negative radiance beyond noise: {n3} of {n3} object pixel values"),
        (lambda img: np.zeros_like(img), "all-black: none of its {n3} object pixel values"),
    ],
    ids=["negative", "black"],
)
def test_reconstruct_refuses_an_image_no_camera_makes(lit_sphere, tmp_path, capsys, make, says):
    from capture.exr import write_exr

    d, image, n = lit_sphere
    write_exr(tmp_path / "bad.exr", make(image).astype(np.float32))
    argv = ["reconstruct", "--image", str(tmp_path / "bad.exr"), "--normals",
            str(d / "normals.exr"), "--env", str(d / "env.exr"), "--out", str(tmp_path / "m.npz"),
            "--basis-param", "n_theta_h=4", "--progress", "none"]  # fmt: skip
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert says.format(n3=3 * n) in err and str(tmp_path / "bad.exr") in err
    assert not (tmp_path / "m.npz").exists()
