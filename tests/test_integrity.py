"""Nothing wrong passes silently: a file of a small simulated session deleted, corrupted or
truncated at each step, and frames no sensor can produce.

Each case checks the message (which file, what is wrong, the command that repairs it), the exit
status, that nothing else captured is lost, and that the named command restores a session that
verifies. The session is the kill/resume test's: 38 frames of a 160 x 120 scene (a few seconds).
"""

from __future__ import annotations

import re
import shutil

import numpy as np
import pytest
from test_kill_resume import PLAN, small_scene

from capture.raw import read_dng_tags, read_mosaic
from capture.session import open_session
from rig.cli import main
from sim.dng import write_dng

NAME = "s1"


@pytest.fixture(scope="module")
def pristine(tmp_path_factory):
    """A captured and processed small session (built once; each test works on a copy)."""
    root = tmp_path_factory.mktemp("pristine")
    (root / "plan.toml").write_text(PLAN)
    scene = small_scene(root)
    capture = ["capture", "--sim", "--plan", str(root / "plan.toml"), "--scene", str(scene)]
    sessions = root / "sessions"
    common = ["--session", NAME, "--sessions-dir", str(sessions), "--progress", "none"]
    assert main([*capture, *common]) == 0
    assert main(["process", *common]) == 0
    return root, capture


class Bench:
    """A copy of the pristine session and the commands on it."""

    def __init__(self, tmp_path, pristine, capfd):
        src, self.capture_argv = pristine
        self.sessions = tmp_path / "sessions"
        shutil.copytree(src / "sessions", self.sessions)
        self.path = self.sessions / NAME
        self.capfd = capfd
        capfd.readouterr()

    def rig(self, *argv: str) -> tuple[int, str, str]:
        common = ["--session", NAME, "--sessions-dir", str(self.sessions), "--progress", "none"]
        code = main([*argv, *common])
        out, err = self.capfd.readouterr()
        return code, out, err

    def capture(self):
        return self.rig(*self.capture_argv)

    def verify(self) -> tuple[int, str]:
        code = main(["session", "verify", "--session", NAME, "--sessions-dir", str(self.sessions)])
        out, err = self.capfd.readouterr()
        return code, out + err

    def snapshot(self, folder: str) -> dict[str, bytes]:
        files = sorted((self.path / folder).iterdir())  # not frames/.quarantine/
        return {p.name: p.read_bytes() for p in files if p.is_file()}

    def frame(self, k: int = 5) -> str:
        """The relative path of the k-th committed frame."""
        with open_session(self.sessions, NAME, readonly=True) as s:
            return list(s.frames.values())[k].file


@pytest.fixture
def bench(tmp_path, pristine, capfd):
    return Bench(tmp_path, pristine, capfd)


def damage(path, how: str) -> str:
    """Delete, corrupt (same size, bytes flipped in the middle) or truncate (to half) a file;
    returns what the session should say about it."""
    size = path.stat().st_size
    if how == "delete":
        path.unlink()
        return "is missing"
    if how == "corrupt":
        data = bytearray(path.read_bytes())
        data[size // 2 : size // 2 + 16] = bytes(b ^ 0xFF for b in data[size // 2 : size // 2 + 16])
        path.write_bytes(bytes(data))
        return "does not match its sha256"
    with open(path, "r+b") as f:
        f.truncate(size // 2)
    return f"has {size // 2} bytes, the journal says {size}"


HOW = ("delete", "corrupt", "truncate")


@pytest.mark.parametrize("how", HOW)
def test_capture_resume_recaptures_a_damaged_frame_and_says_which(bench, how):
    rel = bench.frame()
    others = {k: v for k, v in bench.snapshot("frames").items() if k != rel.split("/")[1]}
    said = damage(bench.path / rel, how)
    code, report = bench.verify()
    assert code == 1 and f"{rel} {said}" in report
    code, out, err = bench.capture()
    assert code == 0, err
    step = rel.split("/")[1].removesuffix(".dng")
    assert f"rig capture: re-capturing {step}: {rel} {said}" in err
    assert "captured 1 frames (37 already there)" in out
    after = bench.snapshot("frames")
    assert {k: after[k] for k in others} == others  # nothing else captured was touched
    assert bench.verify()[0] == 0


@pytest.mark.parametrize("how", HOW)
def test_process_refuses_a_damaged_frame_and_names_the_recapture(bench, how):
    rel = bench.frame()
    processed = bench.snapshot("processed")
    said = damage(bench.path / rel, how)
    for force in ([], ["--force"]):
        code, _, err = bench.rig("process", *force)
        assert code == 1
        assert f"frame {rel} {said}" in err and "cannot be processed" in err
        assert f"`rig capture --session {NAME}`" in err and "Traceback" not in err
    assert bench.snapshot("processed") == processed  # nothing processed was lost or rewritten
    # the named repair: capture again (it re-takes the frame), then process
    assert bench.capture()[0] == 0
    code, out, err = bench.rig("process")
    assert code == 0, err
    assert "processed 1 groups (12 unchanged)" in out
    assert bench.verify()[0] == 0


@pytest.mark.parametrize("how", HOW)
def test_process_rebuilds_a_damaged_output_it_would_skip(bench, how):
    rel = "processed/k-a20-led00.exr"
    said = damage(bench.path / rel, how)
    journal = (bench.path / "journal.jsonl").read_bytes()
    code, out, err = bench.rig("process")
    assert code == 0, err
    assert f"rig process: {rel} {said}" in err and "processed again" in err
    assert "processed 1 groups (12 unchanged)" in out
    # one new record, the rebuilt EXR's; index.json has the same bytes and is not rewritten
    new = (bench.path / "journal.jsonl").read_bytes()[len(journal) :].splitlines()
    assert len(new) == 1 and rel.encode() in new[0]
    assert bench.verify()[0] == 0


def test_process_rewrites_nothing_when_nothing_changed(bench):
    journal = (bench.path / "journal.jsonl").read_bytes()
    index = (bench.path / "processed" / "index.json").stat()
    code, out, _ = bench.rig("process")
    assert code == 0 and "processed 0 groups (13 unchanged)" in out
    assert (bench.path / "journal.jsonl").read_bytes() == journal
    again = (bench.path / "processed" / "index.json").stat()
    assert (again.st_ino, again.st_mtime_ns) == (index.st_ino, index.st_mtime_ns)


@pytest.mark.parametrize("how", HOW)
@pytest.mark.parametrize("command", ["calibrate", "reconstruct"])
def test_later_steps_name_the_damaged_file_and_its_rebuild(bench, how, command):
    rel = "processed/k-a0-led01.exr"
    said = damage(bench.path / rel, how)
    code, out, err = bench.rig(command)
    assert code == 1
    assert f"{rel} {said}" in err and f"rebuild it with `rig process --session {NAME}`" in err
    # one line from rig, and none of OpenEXR's own complaints on either stream
    assert len(err.strip().splitlines()) == 1, err
    assert "EXR_ERR" not in out + err and "Warning" not in out + err
    code, _, _ = bench.rig("process")  # the named repair
    assert code == 0 and bench.verify()[0] == 0


def test_a_truncated_exr_outside_a_session_gives_one_line(tmp_path, bench, capfd):
    from capture.exr import read_exr
    from rig.errors import InputError

    exr = tmp_path / "t.exr"
    exr.write_bytes((bench.path / "processed" / "k-a0-led01.exr").read_bytes()[:3000])
    capfd.readouterr()
    with pytest.raises(InputError, match="not a readable OpenEXR file"):
        read_exr(exr)
    out, err = capfd.readouterr()
    assert out == "" and err == ""  # the library's own messages are captured (logged at -vv)


def _replace_frame(bench, rel: str, mosaic_of) -> None:
    """Commit a new frame for ``rel``'s step (as the camera would deliver it), its mosaic made by
    ``mosaic_of(mosaic, black, white)`` and its tags those of the original."""
    path = bench.path / rel
    raw, tags = read_mosaic(path), read_dng_tags(path)
    mosaic = mosaic_of(raw.mosaic.copy(), int(raw.black.max()), int(raw.white))
    step = path.stem
    with open_session(bench.sessions, NAME) as s:
        record = dict(s.frames[step].record)
        s._append({"kind": "void", "step": step, "reason": "test: replaced"})
        src = s.incoming_path(step)
        write_dng(src, mosaic, black_level=int(raw.black.max()), white_level=int(raw.white),
                  color_matrix=tags.color_matrix1, as_shot_neutral=tags.as_shot_neutral,
                  exposure_s=tags.exposure_s)  # fmt: skip
        s.commit_frame(step, src, {k: record[k] for k in ("group", "exposure_s", "block")})


def _all_black(mosaic, black, white):
    return np.zeros_like(mosaic)  # no site above the black level: a lens cap, an empty read


def _negative(mosaic, black, white):
    mosaic[: mosaic.shape[0] // 4] = black - 100  # a quarter of the frame 100 DN below black
    return mosaic


@pytest.mark.parametrize(
    "make, says",
    [
        (_all_black, "all-black frame: none of its 57600 pixel values is above the black level"),
        # 30 of 120 rows x 160 x RGB, and the interpolated row at the edge (bilinear demosaic)
        (
            _negative,
            r"negative radiance beyond noise: 14(400|640|880) of 57600 pixel values are "
            r"more than 6 read-noise deviations",
        ),
    ],
)
def test_process_refuses_a_frame_no_sensor_makes(bench, make, says):
    rel = bench.frame()
    _replace_frame(bench, rel, make)
    processed = bench.snapshot("processed")
    code, _, err = bench.rig("process")
    assert code == 1 and f"frame {rel}" in err and re.search(says, err), err
    assert f"delete {rel} and rerun `rig capture --session {NAME}`" in err
    assert bench.snapshot("processed") == processed
    # the way out the docs give: delete the frame and resume the capture, which takes it again
    (bench.path / rel).unlink()
    assert bench.capture()[0] == 0
    assert bench.rig("process")[0] == 0 and bench.verify()[0] == 0


def test_the_lock_names_the_command_it_blocks(bench):
    from rig.errors import SessionError

    with open_session(bench.sessions, NAME, purpose="rig capture"):
        with pytest.raises(SessionError) as exc:
            open_session(bench.sessions, NAME, purpose="rig process")
    assert "(rig capture); `rig process` cannot run on it at the same time" in str(exc.value)
