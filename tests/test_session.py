"""The session store: atomic commits, journal and manifest, locking, recovery, disk faults."""

import errno
import hashlib
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from capture import list_sessions, open_session, session_path
from capture.session import read_journal
from rig.errors import SessionError
from sim.dng import write_dng


def _dng(path, value=1000):
    mosaic = np.full((32, 48), value, np.uint16)
    mosaic[::2, ::2] += 7  # something per-site
    write_dng(
        path,
        mosaic,
        black_level=512,
        white_level=16383,
        color_matrix=np.eye(3),
        as_shot_neutral=np.ones(3),
        exposure_s=0.01,
    )
    return path


def _commit(session, step, value=1000):
    src = _dng(session.incoming_path(step), value)
    return session.commit_frame(step, src, {"group": step, "exposure_s": 0.01})


@pytest.mark.parametrize("name", ["../x", "a/b", "/abs", "..", ".", "", ".hidden", "a" * 200])
def test_names_that_escape_or_are_not_plain_are_refused(tmp_path, name):
    with pytest.raises(SessionError, match=r"not allowed|escape"):
        open_session(tmp_path, name, create=True)
    assert list(tmp_path.iterdir()) == []


def test_symlink_out_of_the_sessions_folder_is_refused(tmp_path):
    (tmp_path / "sessions").mkdir()
    (tmp_path / "elsewhere").mkdir()
    (tmp_path / "sessions" / "evil").symlink_to(tmp_path / "elsewhere")
    with pytest.raises(SessionError, match="escape the sessions folder"):
        session_path(tmp_path / "sessions", "evil")


def test_commit_journal_manifest_and_verify(tmp_path):
    with open_session(tmp_path, "s1", create=True, info={"plan_name": "p"}) as s:
        for i in range(3):
            rec = _commit(s, f"step-{i}", 1000 + i)
        assert rec.file == "frames/step-2.dng"
        assert s.verify().ok
    root = tmp_path / "s1"
    assert sorted(p.name for p in (root / "frames").iterdir()) == [
        "step-0.dng",
        "step-1.dng",
        "step-2.dng",
    ]
    assert not any((root / ".incoming").iterdir())
    records, size = read_journal(root / "journal.jsonl")
    assert size == (root / "journal.jsonl").stat().st_size
    assert [r["step"] for r in records] == ["step-0", "step-1", "step-2"]
    # the manifest is in `sha256sum -c` format and matches the bytes on disk
    lines = (root / "manifest-sha256.txt").read_text().splitlines()
    assert len(lines) == 3
    for line in lines:
        sha, rel = line.split("  ")
        assert hashlib.sha256((root / rel).read_bytes()).hexdigest() == sha
    info = json.loads((root / "session.json").read_text())
    assert info["format"] == "rig-session/1" and info["plan_name"] == "p"
    assert [d["name"] for d in list_sessions(tmp_path)] == ["s1"]
    assert list_sessions(tmp_path)[0]["frames"] == 3


def test_verify_detects_a_changed_frame(tmp_path):
    with open_session(tmp_path, "s1", create=True) as s:
        _commit(s, "a")
        path = tmp_path / "s1" / "frames" / "a.dng"
        data = bytearray(path.read_bytes())
        data[-10] ^= 0xFF
        path.write_bytes(bytes(data))
        problems = s.verify().problems
    assert problems == (
        "frames/a.dng does not match its sha256 (`rig capture --session s1` captures it again)",
    )


def test_a_file_that_does_not_decode_is_never_committed(tmp_path):
    with open_session(tmp_path, "s1", create=True) as s:
        bad = s.incoming_path("x")
        bad.write_bytes(b"not a raw file at all" * 100)
        with pytest.raises(SessionError, match=r"frame x\.dng: does not decode"):
            s.commit_frame("x", bad, {})
        assert not s.is_committed("x")
        assert not (tmp_path / "s1" / "frames" / "x.dng").exists()
        assert s.verify().ok


def test_second_writer_is_locked_out_and_lock_dies_with_its_process(tmp_path):
    s = open_session(tmp_path, "s1", create=True)
    with pytest.raises(SessionError, match=f"in use by pid {os.getpid()}"):
        open_session(tmp_path, "s1")
    s.close()
    # a process that dies holding the lock (SIGKILL-like: no cleanup) releases it
    code = (
        "import os, sys; from capture import open_session; "
        f"s = open_session({str(tmp_path)!r}, 's1'); os._exit(0)"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)
    with open_session(tmp_path, "s1") as again:
        assert again.verify().ok


def test_missing_session_without_create(tmp_path):
    with pytest.raises(SessionError, match="no such session"):
        open_session(tmp_path, "nope")


def test_reopen_removes_strays_and_in_flight_files(tmp_path):
    with open_session(tmp_path, "s1", create=True) as s:
        _commit(s, "a")
        _dng(s.incoming_path("b"))  # in flight when the process died
        _dng(tmp_path / "s1" / "frames" / "c.dng")  # renamed but never journaled
    with open_session(tmp_path, "s1") as s:
        assert sorted(s.recovery_notes) == [
            "kept uncommitted c.dng aside as frames/.quarantine/c.dng "
            "(`rig session repair --session s1` restores it)",
            "removed in-flight b.dng",
        ]
        assert sorted(p.name for p in s.frames_dir.iterdir()) == [".quarantine", "a.dng"]
        assert (s.quarantine_dir / "c.dng").is_file()  # a verified frame is never deleted
        report = s.verify()
        assert report.ok and "1 files kept aside in frames/.quarantine (c.dng)" in report.notes[0]


def test_torn_last_journal_line_is_cut_and_bad_middle_line_is_corruption(tmp_path):
    with open_session(tmp_path, "s1", create=True) as s:
        _commit(s, "a")
        _commit(s, "b")
    journal = tmp_path / "s1" / "journal.jsonl"
    good = journal.read_bytes()
    journal.write_bytes(good + b'{"kind": "frame", "step": "c", "fi')
    with open_session(tmp_path, "s1") as s:
        assert list(s.frames) == ["a", "b"]
        assert s.verify().ok
    assert journal.read_bytes() == good
    lines = good.split(b"\n")
    journal.write_bytes(lines[0] + b"\n" + b"garbage\n" + lines[1] + b"\n")
    with pytest.raises(SessionError, match="line 2 is not a journal record"):
        open_session(tmp_path, "s1")


def test_reopen_reverifies_the_tail_and_recaptures_a_damaged_frame(tmp_path):
    with open_session(tmp_path, "s1", create=True) as s:
        _commit(s, "a")
        _commit(s, "b")
    (tmp_path / "s1" / "frames" / "b.dng").write_bytes(b"\0" * 100)
    with open_session(tmp_path, "s1") as s:
        assert s.is_committed("a") and not s.is_committed("b")
        assert any("re-capturing b" in n for n in s.recovery_notes)
        assert s.verify().ok
        _commit(s, "b")
    with open_session(tmp_path, "s1") as s:
        assert list(s.frames) == ["a", "b"] and s.verify().ok


def test_disk_full_on_rename_is_clear_and_loses_nothing(tmp_path, monkeypatch):
    with open_session(tmp_path, "s1", create=True) as s:
        _commit(s, "a")

        def full(*args):
            raise OSError(errno.ENOSPC, "No space left on device")

        src = _dng(s.incoming_path("b"))
        monkeypatch.setattr("capture.session.os.replace", full)
        with pytest.raises(SessionError) as err:
            s.commit_frame("b", src, {})
        monkeypatch.undo()
        msg = str(err.value)
        assert "frame b" in msg and "disk is full" in msg and "rig capture --session s1" in msg
    with open_session(tmp_path, "s1") as s:
        assert list(s.frames) == ["a"] and s.verify().ok
        _commit(s, "b")
        assert s.verify().ok


def test_disk_full_mid_journal_append_leaves_a_consistent_session(tmp_path, monkeypatch):
    real_write = os.write
    with open_session(tmp_path, "s1", create=True) as s:
        _commit(s, "a")

        def torn(fd, data):
            if fd == s._journal_fd:
                real_write(fd, data[: len(data) // 2])
                raise OSError(errno.ENOSPC, "No space left on device")
            return real_write(fd, data)

        src = _dng(s.incoming_path("b"))
        monkeypatch.setattr("capture.session.os.write", torn)
        with pytest.raises(SessionError, match="cannot write the journal: the disk is full"):
            s.commit_frame("b", src, {})
        monkeypatch.undo()
    records, _ = read_journal(tmp_path / "s1" / "journal.jsonl")
    assert [r["step"] for r in records] == ["a"]
    with open_session(tmp_path, "s1") as s:
        assert any(n.startswith("kept uncommitted b.dng aside") for n in s.recovery_notes)
        assert list(s.frames) == ["a"] and s.verify().ok


def test_commit_file_is_journaled_and_in_the_manifest(tmp_path):
    with open_session(tmp_path, "s1", create=True) as s:
        s.commit_file("calibration/camera.json", b'{"fx": 1}', what="camera")
        with pytest.raises(SessionError, match="escape"):
            s.commit_file("../outside.txt", b"x")
        assert s.verify().ok
    manifest = (tmp_path / "s1" / "manifest-sha256.txt").read_text()
    sha = hashlib.sha256(b'{"fx": 1}').hexdigest()
    assert manifest == f"{sha}  calibration/camera.json\n"
