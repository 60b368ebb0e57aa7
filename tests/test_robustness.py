"""Issue 23: never lose a frame, never a silent wrong number. One test per row of the issue's
bad-input findings (each failed before the fix), on a 4-frame session of 32x48 DNGs."""

import json

import numpy as np
import pytest

from capture import Bench, open_capture_session, open_session, plan_from_toml, run_plan
from capture.repair import repair_session
from capture.session import read_journal, read_manifest
from rig.cli import main
from rig.devices.roles import Exposure
from rig.errors import SessionError
from sim.dng import write_dng

PLAN = '[[block]]\nname = "b"\nlights = ["off"]\nexposures_s = [0.001, 0.002, 0.004, 0.008]\n'


class FlatCamera:
    def expose(self, exposure_s, dest):
        write_dng(
            dest,
            np.full((32, 48), 512 + int(1e6 * exposure_s), np.uint16),
            black_level=512,
            white_level=16383,
            color_matrix=np.eye(3),
            as_shot_neutral=np.ones(3),
            exposure_s=exposure_s,
        )
        return Exposure(dest, exposure_s)

    def close(self):
        pass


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
