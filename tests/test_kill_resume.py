"""Kill-and-resume: SIGKILL `rig capture --sim` at 20 seeded random moments, resume each time.

Afterwards every planned frame is present exactly once, the journal parses to its last byte, the
manifest verifies, nothing is left in flight and every frame decodes (no half-written frame).

Every victim is a fresh interpreter (`python -m rig capture`, ``sys.executable``): this test
process is never forked, since a fork copies threads' locks but not the threads (Dask's cluster,
tqdm's monitor, compiled loops' pools), and the child can hang on one forever. Every wait on a
child has a deadline (``DEADLINE_S``).
"""

import re
import signal
import subprocess
import sys
import time
from importlib import resources

import numpy as np
import pytest

from capture import load_plan, open_session
from capture.session import read_journal

PLAN = """
name = "kill"
[[block]]
name = "k"
angles_deg = [0, 20, 40]
lights = ["led:0", "led:1", "leds:2,3", "led:5"]
exposures_s = [0.01, 0.04, 0.002]
[[block]]
name = "env"
lights = ["environment"]
exposures_s = [0.001, 0.004]
"""
KILLS = 20


def _committed(journal) -> int:
    """Frames journaled so far (a torn last line is not counted)."""
    return sum(r["kind"] == "frame" for r in read_journal(journal)[0])


def small_scene(tmp_path):
    """The default scene at 160x120 with light supersampling, so a frame takes milliseconds."""
    text = resources.files("sim").joinpath("defaults/scene.toml").read_text("utf-8")
    subs = {
        r"^width = \d+": "width = 160",
        r"^height = \d+": "height = 120",
        r"^fx = [\d.]+": "fx = 220.0",
        r"^fy = [\d.]+": "fy = 220.0",
        r"^cx = [\d.]+": "cx = 80.6",
        r"^cy = [\d.]+": "cy = 59.4",
        r"^supersample_edge = \d+": "supersample_edge = 1",
        r"^supersample_board = \d+": "supersample_board = 1",
        r"^supersample_chrome = \d+": "supersample_chrome = 2",
        r"^texels_per_square = \d+": "texels_per_square = 8",
        r"^height = 128": "height = 32",
    }
    for pattern, repl in subs.items():
        text, n = re.subn(pattern, repl, text, count=1, flags=re.M)
        assert n == 1, pattern
    path = tmp_path / "scene.toml"
    path.write_text(text)
    return path


DEADLINE_S = 300.0  # the longest any child may take to reach a state we wait for


def _spawn(cmd):
    return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def _wait_until(proc, condition, what: str) -> None:
    """Poll ``condition()`` until it holds or ``proc`` ends; fail after DEADLINE_S."""
    deadline = time.monotonic() + DEADLINE_S
    while proc.poll() is None and not condition():
        if time.monotonic() > deadline:
            proc.kill()
            proc.wait(timeout=30)
            pytest.fail(f"child pid {proc.pid}: {what} did not happen within {DEADLINE_S:g} s")
        time.sleep(0.002)


def _kill(proc):
    """SIGKILL ``proc`` if it still runs; returns the signal that ended it, 0 for a clean exit."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGKILL)
    code = proc.wait(timeout=30)
    return -code if code < 0 else (1000 + code if code else 0)


def _holds_lock(lock, pid):
    try:
        return lock.read_text().startswith(f"pid {pid} ")
    except OSError:
        return False


@pytest.mark.slow
def test_sigkill_at_random_moments_then_resume(tmp_path):
    plan_path = tmp_path / "plan.toml"
    plan_path.write_text(PLAN)
    planned = [e.step_id for e in load_plan(plan_path).exposures(24)]
    sessions = tmp_path / "sessions"
    cmd = [
        sys.executable, "-m", "rig", "capture", "--sim", "--session", "k", "--no-progress",
        "--plan", str(plan_path), "--scene", str(small_scene(tmp_path)),
        "--sessions-dir", str(sessions),
    ]  # fmt: skip
    rng = np.random.default_rng(20261212)
    lock = sessions / "k" / ".lock"
    journal = sessions / "k" / "journal.jsonl"
    committed_before = []
    for _ in range(KILLS):
        proc = _spawn(cmd)
        # a random moment after the capture has locked its session (the frames are flowing):
        # once 0-2 more frames are committed, then a random fraction of a frame's time, so the
        # kills spread over the whole plan however fast this machine captures
        _wait_until(proc, lambda p=proc: _holds_lock(lock, p.pid), "locking the session")
        target = _committed(journal) + int(rng.integers(0, 3))
        _wait_until(proc, lambda t=target: _committed(journal) >= t, f"{target} frames")
        time.sleep(rng.uniform(0.0, 0.01))  # with 0.1 s an idle machine finished the plan first
        status = _kill(proc)
        assert status in (signal.SIGKILL, 0), status  # killed, or ended on its own successfully
        records, _ = read_journal(journal)
        committed_before.append(len({r["step"] for r in records if r["kind"] == "frame"}))
    # the kills landed in the middle of the capture, not only before or after it
    mid = sum(0 < n < len(planned) for n in committed_before)
    assert mid >= 5, committed_before
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr

    root = sessions / "k"
    frames = sorted(p.name for p in (root / "frames").iterdir() if p.name != ".quarantine")
    assert frames == sorted(f"{s}.dng" for s in planned)  # each planned frame exactly once
    # a kill between a frame's rename and its journal line leaves that frame uncommitted: it is
    # kept aside (issue 23: never deleted), under its own step's name, and the step is retaken
    quarantine = root / "frames" / ".quarantine"
    kept = sorted(p.name for p in quarantine.iterdir()) if quarantine.is_dir() else []
    assert all(re.sub(r"~\d+(?=\.dng$)", "", k) in frames for k in kept), kept
    records, valid = read_journal(journal)
    assert valid == journal.stat().st_size  # the journal parses to its last byte
    live: dict[str, int] = {}
    for r in records:
        if r["kind"] == "frame":
            live[r["step"]] = live.get(r["step"], 0) + 1
        elif r["kind"] == "void":
            live[r["step"]] -= 1
    assert live == dict.fromkeys(planned, 1)
    assert not any((root / ".incoming").iterdir())
    with open_session(sessions, "k") as s:
        report = s.verify(decode=True)  # sha256 of every frame + rawpy decodes each
        assert report.ok, report.problems
        assert report.frames == len(planned)
        assert s.info()["state"] == "complete"
    lines = (root / "manifest-sha256.txt").read_text().splitlines()
    assert sorted(line.split("  ")[1] for line in lines) == sorted(
        f"frames/{s}.dng" for s in planned
    )


def test_ctrl_c_stops_after_the_frame_in_flight_and_says_how_to_resume(tmp_path):
    plan_path = tmp_path / "plan.toml"
    plan_path.write_text(PLAN)
    sessions = tmp_path / "sessions"
    cmd = [
        sys.executable, "-m", "rig", "capture", "--sim", "--session", "c", "--no-progress",
        "--plan", str(plan_path), "--scene", str(small_scene(tmp_path)),
        "--sessions-dir", str(sessions),
    ]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    journal = sessions / "c" / "journal.jsonl"
    _wait_until(proc, lambda: journal.exists() and journal.stat().st_size > 0, "a first frame")
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "stopping after the frame in flight" in err
    assert "resume with `rig capture --session c --plan" in err and "Traceback" not in err
    records, _ = read_journal(journal)
    n = len(records)
    assert 0 < n < 38
    with open_session(sessions, "c") as s:
        assert s.verify().ok and len(s.frames) == n
        assert s.recovery_notes == []  # it stopped cleanly: nothing in flight was left behind
