"""Issue 23: never lose a frame, never a silent wrong number. One test per row of the issue's
bad-input findings (each failed before the fix), on a 4-frame session of 32x48 DNGs."""

import argparse
import errno
import json
import os
import re
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from capture import Bench, open_capture_session, open_session, plan_from_toml, run_plan
from capture.exr import write_exr
from capture.image_sets import check_response, read_image_set
from capture.repair import repair_session
from capture.response import CONSISTENCY_RATIO, parse_response
from capture.session import hold_session, read_journal, read_manifest
from capture.video import read_frames, read_video, write_video
from reconstruct import Environment, make_brdf, render
from reconstruct.plausibility import RESIDUAL_LIMIT
from reconstruct.render import render_sphere_normals
from rig.cli import build_parser, main
from rig.commands.setup import _check_devices
from rig.config import load_config
from rig.errors import InputError, SessionError
from rig.pipeline.fit import implausible_exit, spatial_hint
from tests.support.cameras import FlatCamera

PLAN = '[[block]]\nname = "b"\nlights = ["off"]\nexposures_s = [0.001, 0.002, 0.004, 0.008]\n'


@pytest.fixture
def s1(tmp_path):
    plan = plan_from_toml(PLAN)
    with open_capture_session(tmp_path, "s1", plan, channels=0) as s:
        run_plan(plan, s, Bench(camera=FlatCamera()), progress=False)
    return tmp_path / "s1"


def _frames(root):
    return sorted(p.name for p in (root / "frames").rglob("*.dng"))


def _cli(root, *args):
    return main([*args, "--session", root.name, "--sessions-dir", str(root.parent)])


def test_a_lost_journal_loses_no_frame_and_repair_rebuilds_it(s1, capsys):
    """`rm journal.jsonl; rig process` deleted every frame (manifest 229 -> 0 lines)."""
    before = _frames(s1)
    original, _ = read_journal(s1 / "journal.jsonl")
    manifest = (s1 / "manifest-sha256.txt").read_text()
    (s1 / "journal.jsonl").unlink()
    assert _cli(s1, "process", "--no-progress") == 1
    err = capsys.readouterr().err
    assert "journal is missing or cut short" in err and "rig session repair --session s1" in err
    assert _frames(s1) == before and (s1 / "manifest-sha256.txt").read_text() == manifest
    assert _cli(s1, "session", "verify") == 1  # not "ok (0 frames)"
    out = capsys.readouterr().out
    assert "journal.jsonl is missing" in out and "the journal has no record of it" in out
    assert _cli(s1, "session", "repair") == 0
    assert "4 frame records" in capsys.readouterr().out
    assert _cli(s1, "session", "verify") == 0
    assert "ok (4 frames" in capsys.readouterr().out
    rebuilt, _ = read_journal(s1 / "journal.jsonl")
    keys = ("step", "file", "sha256", "bytes", "group", "block", "exposure_s", "lights")
    assert [{k: r[k] for k in keys} for r in rebuilt] == [{k: r[k] for k in keys} for r in original]
    assert (s1 / "manifest-sha256.txt").read_text() == manifest
    assert _cli(s1, "process", "--space", "camera", "--no-progress") == 0


def test_a_cut_journal_is_refused_then_repaired(s1, capsys):
    """Half the journal lines cut: `rig process` exited 0, 24 frames became 13, verify said ok."""
    lines = (s1 / "journal.jsonl").read_bytes().splitlines(keepends=True)
    (s1 / "journal.jsonl").write_bytes(b"".join(lines[:2]) + lines[2][:20])
    assert _cli(s1, "process", "--no-progress") == 1
    assert "the manifest lists 2 committed files that journal.jsonl does not" in (
        capsys.readouterr().err
    )
    assert len(_frames(s1)) == 4
    assert _cli(s1, "session", "verify") == 1
    assert _cli(s1, "session", "repair") == 0
    with open_session(s1.parent, "s1", readonly=True) as s:
        assert len(s.frames) == 4 and s.verify().ok


def test_a_stray_frame_is_kept_aside_and_restored(s1):
    """A frame on disk the journal does not list was deleted as a stray on the next open."""
    lines = (s1 / "journal.jsonl").read_bytes().splitlines(keepends=True)
    (s1 / "journal.jsonl").write_bytes(b"".join(lines[:3]))  # the crash: renamed, not journaled
    manifest = read_manifest(s1 / "manifest-sha256.txt")
    last = json.loads(lines[3])["file"]
    (s1 / "manifest-sha256.txt").write_text(
        "".join(f"{sha}  {rel}\n" for rel, sha in manifest.items() if rel != last)
    )
    with open_session(s1.parent, "s1") as s:
        assert any("kept uncommitted" in n and "rig session repair" in n for n in s.recovery_notes)
        assert len(s.frames) == 3
    assert len(_frames(s1)) == 4  # 3 committed + 1 in frames/.quarantine
    report = repair_session(s1.parent, "s1")
    assert report.restored == 1 and not report.lost
    with open_session(s1.parent, "s1", readonly=True) as s:
        assert len(s.frames) == 4 and s.verify().ok and not s.verify().notes


def test_verify_fails_on_a_corrupt_session_json(s1, capsys):
    (s1 / "session.json").write_text('{"format": "rig-session/1", "created": ')
    assert _cli(s1, "session", "verify") == 1
    assert "session.json is not valid JSON" in capsys.readouterr().out
    (s1 / "session.json").write_text('{"format": "rig-session/1", "created": "yesterday"}')
    assert _cli(s1, "session", "verify") == 1
    assert "created is 'yesterday'" in capsys.readouterr().out
    with pytest.raises(SessionError, match=r"restore session\.json first"):
        repair_session(s1.parent, "s1")
    (s1 / "session.json").unlink()  # it said "no such session" with the frames still there
    assert _cli(s1, "session", "verify") == 1
    assert "holds a journal or frames but no session.json" in capsys.readouterr().err
    assert _cli(s1, "capture", "--sim") == 1  # never a new session over the old frames
    assert len(_frames(s1)) == 4 and not (s1 / "session.json").exists()


def test_repair_keeps_a_corrupted_journal_beside_the_new_one(s1):
    lines = (s1 / "journal.jsonl").read_bytes().splitlines(keepends=True)
    (s1 / "journal.jsonl").write_bytes(lines[0] + b"garbage\n" + b"".join(lines[1:]))
    with pytest.raises(SessionError, match="rig session repair --session s1"):
        open_session(s1.parent, "s1")
    report = repair_session(s1.parent, "s1")
    assert report.journal_lines_dropped == 1 and not report.lost
    assert [p.name.startswith("journal.jsonl.damaged-") for p in s1.glob("journal.jsonl.*")] == [
        True
    ]
    with open_session(s1.parent, "s1", readonly=True) as s:
        assert len(s.frames) == 4 and s.verify().ok


# ---------------------------------------------------------------------- --response auto
def _png_set(folder, encode, ambient=0.0, n=12):
    """8-bit untagged PNGs of a matte sphere (albedo 0.5) under n distant lights, encoded with
    ``encode``; ``ambient`` adds light the rank-3 model cannot explain."""
    rng = np.random.default_rng(2)
    el, az = rng.uniform(np.radians(25), np.radians(80), n), rng.uniform(0, 2 * np.pi, n)
    d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)
    nm = render_sphere_normals(40)
    inside = np.linalg.norm(nm, axis=2) > 0.5
    folder.mkdir(parents=True)
    for k in range(n):
        lin = np.clip(nm @ d[k], 0, None) * 2.0 * 0.5 / np.pi + ambient * inside
        code = parse_response(encode).to_code(np.clip(lin, 0, 1))
        cv2.imwrite(str(folder / f"img{k:02d}.png"), np.rint(code * 255).astype(np.uint8))
    cv2.imwrite(str(folder / "mask.png"), inside.astype(np.uint8) * 255)
    (folder / "lights.txt").write_text("".join(f"{x} {y} {z} 2\n" for x, y, z in d))
    return read_image_set(folder)


@pytest.mark.parametrize(
    ("encode", "ambient", "said"),
    [
        ("gamma:2.2", 0.0, r"gamma:2\.2 fits [0-9.]+x better than srgb"),
        ("srgb", 0.05, "neither linear nor srgb makes the images Lambertian"),
    ],
)
def test_response_auto_asks_when_the_data_test_is_not_decisive(tmp_path, encode, ambient, said):
    """`--response auto` picked linear/srgb while printing that gamma 1.6 fits 2.1x better."""
    image_set = _png_set(tmp_path / "set", encode, ambient)
    with pytest.raises(InputError, match="not decisive") as info:
        check_response(image_set, "auto")
    assert re.search(said, str(info.value)) and "--response srgb" in str(info.value)
    for given in ("srgb", encode):  # the user's answer goes through
        assert check_response(image_set, given).response.name == given


def test_response_auto_never_reports_a_better_fit_than_its_pick(tmp_path):
    for encode in ("srgb", "linear"):
        choice = check_response(_png_set(tmp_path / encode, encode), "auto")
        assert choice.response.name == encode and "data test" in choice.how
        assert not choice.warnings
        scores = choice.check["scores"]
        assert scores[encode] <= CONSISTENCY_RATIO * min(scores.values())


# ---------------------------------------------------------------------- truncated video
def test_a_truncated_video_is_an_error_naming_the_frame_counts(tmp_path):
    """`rig reconstruct --video` of a file cut to 60 of 155 kB fitted 1 frame of 6, exit 0."""
    path = tmp_path / "v.mkv"
    rng = np.random.default_rng(0)
    write_video(path, [rng.random((24, 32, 3)) for _ in range(6)], fps=5)
    assert len(list(read_video(path))) == 6
    data = path.read_bytes()
    cut = tmp_path / "cut.mkv"
    cut.write_bytes(data[: int(len(data) * 0.4)])
    with pytest.raises(InputError, match=r"of 6 frames decode .*--allow-partial") as info:
        list(read_frames(cut))
    found = int(str(info.value).split(": ")[1].split(" of ")[0])
    assert 0 < found < 6
    assert len(list(read_frames(cut, allow_partial=True))) == found


# ------------------------------------------------------------------ residual plausibility
def test_a_fit_that_cannot_explain_its_image_is_not_called_plausible(tmp_path, capsys):
    """A third of the object at -0.5 fitted to a residual of 58% and was called plausible (negative
    radiance is refused now): a third of the object at 3.0, far from what the lighting gives."""
    rng = np.random.default_rng(0)
    env = rng.random((8, 16, 3)).astype(np.float32) ** 3 * 4
    normals = render_sphere_normals(20).astype(np.float32)
    image = render(make_brdf("lambert", albedo=(0.5, 0.4, 0.3)), normals, Environment(env))
    inside = np.linalg.norm(normals, axis=2) > 0.5
    rows = np.nonzero(inside.any(axis=1))[0]
    image[rows[: len(rows) // 3]] = np.where(inside[rows[: len(rows) // 3], :, None], 3.0, 0.0)
    for name, data in (("env", env), ("normals", normals), ("image", image)):
        write_exr(tmp_path / f"{name}.exr", data.astype(np.float32))
    args = ["reconstruct", "--image", str(tmp_path / "image.exr"), "--normals",
            str(tmp_path / "normals.exr"), "--env", str(tmp_path / "env.exr"),
            "--basis-param", "n_theta_h=6", "--out", str(tmp_path / "m.npz")]  # fmt: skip
    assert main(args) == 1
    captured = capsys.readouterr()
    assert "NOT PLAUSIBLE" in captured.out
    assert re.search(r"fit residual \d+% > 20%: the model cannot explain the data", captured.err)
    assert (tmp_path / "m.npz").is_file()  # kept for inspection


def test_a_session_fit_left_with_a_large_residual_names_the_spatially_varying_fit(capsys):
    """A textured imported set fitted with one material exited 1 on the residual rule, and the
    message named the normals and the lighting but not the fit that explains texture."""

    def report(residual):
        return SimpleNamespace(plausible=False, residual_rel=residual,
                               problems=lambda: f"fit residual {residual:.0%} > 20%")  # fmt: skip

    session = SimpleNamespace(session="figure")
    hint = spatial_hint(report(RESIDUAL_LIMIT + 0.05), session)
    assert "--session figure --spatial albedo" in hint
    assert implausible_exit(report(0.31), Path("m.npz"), hint) == 1
    assert "rig reconstruct --session figure --spatial albedo" in capsys.readouterr().err
    # nothing to say when the residual is fine, or when no session was fitted (one image)
    assert spatial_hint(report(RESIDUAL_LIMIT - 0.01), session) == ""
    assert spatial_hint(report(0.31), SimpleNamespace(image="i.exr")) == ""


# ------------------------------------------------------------------------------- locks
def test_a_held_session_locks_out_other_processes_but_not_its_own_steps(s1):
    """Two `rig run --redo reconstruct` of one session ran at once: no lock (capture had one)."""
    code = (
        "import sys; from capture import open_session; "
        f"open_session({str(s1.parent)!r}, 's1', purpose='rig run')"
    )
    with hold_session(s1.parent, "s1", "rig run"):
        with open_session(s1.parent, "s1", purpose="rig process") as s:  # a step of the run
            assert len(s.frames) == 4
        done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                              timeout=120)  # fmt: skip
        assert done.returncode == 1 and "is in use by pid" in done.stderr
        assert "(rig run)" in done.stderr
    with open_session(s1.parent, "s1", purpose="rig process"):
        pass  # released


# ---------------------------------------------------------------- names, folders, options
def _leaves(parser, path=()):
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        yield path, parser
        return
    for name, sub in subs[0].choices.items():
        yield from _leaves(sub, (*path, name))


EXTRA = {("session", "import"): ["DIR"], ("session", "export"): ["--out", "OUT"]}


def test_every_command_with_a_session_refuses_a_name_that_escapes(tmp_path, capsys):
    """`rig reconstruct --session ../x` (and report, validate) wrote outside the sessions folder."""
    commands = [p for p, leaf in _leaves(build_parser())
                if any("--session" in a.option_strings for a in leaf._actions)]  # fmt: skip
    assert {("reconstruct",), ("report",), ("validate",), ("run",)} <= set(commands)
    for path in commands:
        extra = [str(tmp_path / a) if a.isupper() else a for a in EXTRA.get(path, [])]
        argv = [*path, *extra, "--session", "../x", "--sessions-dir", str(tmp_path / "S")]
        assert main(argv) == 1, path
        err = capsys.readouterr().err
        assert "session name '../x' is not allowed" in err, (path, err)
        assert "Traceback" not in err and len(err.strip().splitlines()) == 1, (path, err)
    assert not (tmp_path / "x").exists() and not (tmp_path / "S").exists()


@pytest.mark.parametrize("command", [["process"], ["reconstruct"], ["capture", "--sim"], ["run"]])
def test_sessions_dir_that_is_a_file_is_said_so(tmp_path, capsys, command):
    (tmp_path / "F").write_text("x")
    assert main([*command, "--session", "s", "--sessions-dir", str(tmp_path / "F")]) == 1
    err = capsys.readouterr().err
    assert f"--sessions-dir {tmp_path / 'F'} is a file, not a folder" in err


def test_a_read_only_sessions_folder_is_said_before_any_work(s1, capsys, monkeypatch):
    """OSError [Errno 30] from reconstruct after the whole fit, from process, calibrate, report."""
    real = os.statvfs

    class ReadOnly:
        def __init__(self, st):
            self.f_flag = st.f_flag | os.ST_RDONLY

    monkeypatch.setattr(os, "statvfs", lambda p: ReadOnly(real(p)))
    before = sorted(p.name for p in s1.rglob("*"))
    for command in (["process"], ["calibrate"], ["reconstruct"], ["report"], ["run"]):
        assert _cli(s1, *command) == 1
        err = capsys.readouterr().err
        assert "cannot be written, the file system is read-only" in err, (command, err)
    assert sorted(p.name for p in s1.rglob("*")) == before


def test_out_under_a_file_and_an_oversized_plot_are_refused(tmp_path, capsys):
    """`brdf export --out I.exr/m.binary`: FileExistsError; `brdf plot --size 100000`: MemoryError."""
    (tmp_path / "I.exr").write_text("x")
    brdf = str(tmp_path / "m.npz")
    for argv in (["brdf", "export", brdf, "--format", "merl", "--out", str(tmp_path / "I.exr/m.binary")],
                 ["render", "--brdf", brdf, "--normals", "n.exr", "--env", "e.exr", "--out",
                  str(tmp_path / "I.exr/r.exr")]):  # fmt: skip
        assert main(argv) == 1
        assert f"{tmp_path / 'I.exr'} is a file, not a folder" in capsys.readouterr().err
    assert main(["brdf", "plot", brdf, "--size", "100000", "--out", str(tmp_path / "p.png")]) == 1
    assert re.search(r"needs about \d+\.\d GiB of memory", capsys.readouterr().err)


def test_report_names_a_damaged_calibration_file(s1, capsys):
    """`rig report` on a damaged calibration/*.json: json.decoder.JSONDecodeError."""
    with open_session(s1.parent, "s1") as s:
        s.commit_file("calibration/lights.json", b'{"lights": {}}', what="lights")
    (s1 / "calibration/lights.json").write_text("{ damaged")
    assert _cli(s1, "report", "--no-progress") == 1
    err = capsys.readouterr().err
    assert "calibration/lights.json" in err and "rig calibrate --session s1" in err
    assert "Traceback" not in err


def test_camera_on_the_simulated_bench_is_refused(tmp_path, capsys):
    """`rig capture --camera video:0 --session w1` wrote a simulated DNG session, exit 0."""
    argv = ["capture", "--camera", "video:0", "--session", "w1", "--sessions-dir", str(tmp_path)]
    assert main(argv) == 1
    assert "--camera video:0 selects a real camera" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_a_writer_is_locked_out_of_a_session_another_holds(s1, capsys):
    """Two `rig run --redo reconstruct` of one session ran at once (capture had a lock)."""
    with open_session(s1.parent, "s1", purpose="rig capture"):
        for command in (["reconstruct"], ["report"], ["run"]):
            assert _cli(s1, *command) == 1
            assert "is in use by pid" in capsys.readouterr().err


def test_a_rig_toml_without_lightstage_says_so(tmp_path):
    """It reported `light stage port is 'sim' in nols.toml` (no such line)."""
    (tmp_path / "nols.toml").write_text('[turntable]\nport = "sim"\n')
    checks = _check_devices(load_config(tmp_path / "nols.toml"), sim=False)
    stage = next(c for c in checks if c.name == "light stage")
    assert "has no [lightstage] section" in stage.detail and "port is" not in stage.detail


def test_an_unforeseen_file_error_is_one_line_naming_the_file(tmp_path, capsys, monkeypatch):
    def denied(*a, **k):
        raise PermissionError(errno.EACCES, "Permission denied", str(tmp_path / "x.json"))

    monkeypatch.setattr("capture.session.list_sessions", denied)  # read at call time
    assert main(["session", "ls", "--sessions-dir", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert err.strip() == (
        f"rig session: error: {tmp_path / 'x.json'}: permission denied; fix the permissions or "
        "write somewhere else"
    )
