"""Bad inputs, as a new user would make them: a finished simulated session copied and damaged, and
files, names, folders and options gone wrong, each run through the `rig` command (a fresh
interpreter per command). Prints one table row per case and the totals (issue 23):

- LOST: a raw frame that was on disk before the case is gone afterwards (from frames/ and its
  quarantine), beyond what the case itself deleted;
- SILENT: exit 0 where the input is wrong (or exit 1 without the words that say what is wrong
  when the case expects a result);
- TRACEBACK: a Python traceback, or the command killed (a signal, the memory limit);
- UNCLEAR: an error that does not say what the case looks for (the file, the problem, the fix);
- ok: the error names the thing, the problem and what to do, or the repair works.

    python bench/bad_inputs.py --work /tmp/bad [--only 1,2,3] [--list]

The base session is made once in WORK/base (`rig run --sim`, the default plan: a few minutes)
and every case works on a copy (big files hard-linked and replaced, never written in place).
Read-only folders and a full disk are made in a private mount namespace (`unshare -rm`: a bind
mount remounted read-only, a 3 MB tmpfs); those cases are skipped where unshare is refused.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import shutil
import subprocess
import sys
import textwrap
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(1, str(Path(__file__).resolve().parent.parent))

from _machine import machine

REPO = Path(__file__).resolve().parent.parent
NAME = "s1"
MEMORY_LIMIT = (
    6 << 30
)  # bytes of address space a command may take (a blow-up is killed, not the box)
TIMEOUT_S = 1800


@dataclass
class Case:
    """One bad input: ``setup(ws)`` damages the case's copy and returns the commands to run
    (argv lists after ``rig``; a str item ``"&"`` runs the next command in the background);
    ``expect``: "error" (exit != 0 naming ``say``), "ok" (exit 0 and ``say`` in the output);
    ``deleted``: raw frames the case removes itself."""

    group: str
    what: str
    setup: Callable
    expect: str
    say: str
    mount: str = ""  # "ro": the sessions folder read-only; "full": a 3 MB sessions folder
    id: int = 0


@dataclass
class Workspace:
    root: Path  # the case's folder (the command's cwd)
    base: Path  # the base session folder
    files: Path  # shared inputs (images, videos, image sets)
    deleted: set = field(default_factory=set)  # names of base frames the case removes
    target: str = NAME  # the session whose frames are watched

    @property
    def sessions(self) -> Path:
        return self.root / "S"

    @property
    def s1(self) -> Path:
        return self.sessions / self.target

    def d(self) -> list[str]:
        return ["--sessions-dir", str(self.sessions)]

    def on(self, *argv: str) -> list[str]:
        """argv + --session s1 --sessions-dir S."""
        return [*argv, "--session", NAME, *self.d()]


# ------------------------------------------------------------------------------ damage helpers
def _replace(path: Path, data: bytes) -> None:
    """New bytes under ``path`` (a new inode: a hard-linked base is never changed)."""
    path.unlink(missing_ok=True)
    path.write_bytes(data)


def truncate(path: Path, fraction: float = 0.5) -> None:
    data = path.read_bytes()
    _replace(path, data[: int(len(data) * fraction)])


def corrupt(path: Path) -> None:
    data = bytearray(path.read_bytes())
    mid = len(data) // 2
    data[mid : mid + 64] = bytes(b ^ 0xFF for b in data[mid : mid + 64])
    _replace(path, bytes(data))


def frames(session: Path) -> list[Path]:
    return sorted(p for p in (session / "frames").glob("*") if p.is_file())


def first_frame(ws: Workspace, k: int = 5) -> Path:
    path = frames(ws.s1)[k]
    return path


def journal_lines(ws: Workspace) -> list[bytes]:
    return (ws.s1 / "journal.jsonl").read_bytes().splitlines(keepends=True)


def copy_session(base: Path, dest: Path) -> None:
    """Hard-link files over 1 MB, copy the rest (journal, manifest and JSON are appended to)."""
    for src in base.rglob("*"):
        rel = src.relative_to(base)
        if src.is_dir():
            (dest / rel).mkdir(parents=True, exist_ok=True)
            continue
        (dest / rel).parent.mkdir(parents=True, exist_ok=True)
        if src.stat().st_size > 1 << 20:
            os.link(src, dest / rel)
        else:
            shutil.copy2(src, dest / rel)


# ------------------------------------------------------------------------------------ cases
def _session(fn):
    """A case on a copy of the base session: ``fn(ws)`` damages it and returns the commands."""

    def setup(ws: Workspace):
        copy_session(ws.base, ws.s1)
        return fn(ws)

    return setup


def _plain(fn):
    def setup(ws: Workspace):
        ws.sessions.mkdir(parents=True, exist_ok=True)
        return fn(ws)

    return setup


def _rm_journal(ws):
    (ws.s1 / "journal.jsonl").unlink()


def _cut_journal(ws):
    lines = journal_lines(ws)
    _replace(ws.s1 / "journal.jsonl", b"".join(lines[: len(lines) // 2]))


def _delete_frame(ws):
    p = first_frame(ws)
    ws.deleted.add(p.name)
    p.unlink()


def _write_json(path: Path, text: str) -> None:
    path.unlink(missing_ok=True)
    path.write_text(text)


def cases() -> list[Case]:
    out: list[Case] = []

    def add(group, what, setup, expect, say, mount=""):
        out.append(Case(group, what, setup, expect, say, mount))

    S = _session
    # --- the session store -------------------------------------------------------------
    add("store", "journal.jsonl deleted; rig process",
        S(lambda ws: (_rm_journal(ws), [ws.on("process")])[1]),
        "error", r"journal is missing or cut short.*rig session repair")  # fmt: skip
    add("store", "journal.jsonl deleted; rig session verify",
        S(lambda ws: (_rm_journal(ws), [ws.on("session", "verify")])[1]),
        "error", r"journal\.jsonl is missing")  # fmt: skip
    add("store", "journal.jsonl deleted; rig session repair, then verify",
        S(lambda ws: (_rm_journal(ws), [ws.on("session", "repair"),
                                         ws.on("session", "verify")])[1]),
        "ok", r"ok \(146 frames")  # fmt: skip
    add("store", "journal.jsonl deleted; rig capture (resume)",
        S(lambda ws: (_rm_journal(ws), [ws.on("capture", "--sim", "--no-progress")])[1]),
        "error", r"rig session repair")  # fmt: skip
    add("store", "half the journal lines cut; rig process",
        S(lambda ws: (_cut_journal(ws), [ws.on("process")])[1]),
        "error", r"journal is missing or cut short")  # fmt: skip
    add("store", "half the journal lines cut; rig session verify",
        S(lambda ws: (_cut_journal(ws), [ws.on("session", "verify")])[1]),
        "error", r"the journal has no record of it")  # fmt: skip
    add("store", "half the journal lines cut; rig session repair, then verify",
        S(lambda ws: (_cut_journal(ws), [ws.on("session", "repair"),
                                          ws.on("session", "verify")])[1]),
        "ok", r"ok \(146 frames")  # fmt: skip

    def garbage_line(ws):
        lines = journal_lines(ws)
        _replace(
            ws.s1 / "journal.jsonl", b"".join(lines[:10]) + b"garbage\n" + b"".join(lines[10:])
        )
        return [ws.on("process")]

    add("store", "a garbage line inside the journal; rig process", S(garbage_line),
        "error", r"line 11 is not a journal record.*rig session repair")  # fmt: skip

    def garbage_repair(ws):
        garbage_line(ws)
        return [ws.on("session", "repair"), ws.on("session", "verify")]

    add("store", "a garbage line inside the journal; repair, then verify", S(garbage_repair),
        "ok", r"ok \(146 frames")  # fmt: skip

    def torn_tail(ws):
        with open(ws.s1 / "journal.jsonl", "ab") as f:
            f.write(b'{"kind": "frame", "st')
        return [ws.on("process")]

    add("store", "a torn last journal line (crash mid-append); rig process", S(torn_tail),
        "ok", r"processed|up to date|unchanged")  # fmt: skip
    add("store", "manifest deleted; rig session verify",
        S(lambda ws: ((ws.s1 / "manifest-sha256.txt").unlink(), [ws.on("session", "verify")])[1]),
        "error", r"manifest: .* is missing or has another sha256")  # fmt: skip
    add("store", "manifest deleted; rig process (rebuilds it), then verify",
        S(lambda ws: ((ws.s1 / "manifest-sha256.txt").unlink(),
                      [ws.on("process"), ws.on("session", "verify")])[1]),
        "ok", r"ok \(146 frames")  # fmt: skip
    add("store", "session.json not JSON; rig session verify",
        S(lambda ws: (_write_json(ws.s1 / "session.json", '{"format": '), [ws.on("session", "verify")])[1]),
        "error", r"session\.json is not valid JSON")  # fmt: skip
    add("store", "session.json not JSON; rig process",
        S(lambda ws: (_write_json(ws.s1 / "session.json", '{"format": '), [ws.on("process")])[1]),
        "error", r"session\.json is unreadable")  # fmt: skip
    add("store", "session.json of another format; rig process",
        S(lambda ws: (_write_json(ws.s1 / "session.json", '{"format": "x/9", "created": 1}'),
                      [ws.on("process")])[1]),
        "error", r"format 'x/9' is not 'rig-session/1'")  # fmt: skip
    add("store", "session.json with a wrong field type; rig session verify",
        S(lambda ws: (_write_json(ws.s1 / "session.json", json.dumps(
            {**json.loads((ws.base / "session.json").read_text()), "planned_frames": "many"})),
            [ws.on("session", "verify")])[1]),
        "error", r"planned_frames is 'many', not a count")  # fmt: skip
    add("store", "session.json deleted; rig session verify",
        S(lambda ws: ((ws.s1 / "session.json").unlink(), [ws.on("session", "verify")])[1]),
        "error", r"no session\.json.*restore session\.json")  # fmt: skip
    add("store", "a raw frame deleted; rig session verify",
        S(lambda ws: (_delete_frame(ws), [ws.on("session", "verify")])[1]),
        "error", r"frames/.*\.dng is missing .*rig capture --session s1")  # fmt: skip
    add("store", "a raw frame deleted; rig process",
        S(lambda ws: (_delete_frame(ws), [ws.on("process", "--force")])[1]),
        "error", r"is missing.*rig capture --session s1")  # fmt: skip
    add("store", "a raw frame truncated to half; rig process",
        S(lambda ws: (truncate(first_frame(ws)), [ws.on("process", "--force")])[1]),
        "error", r"has \d+ bytes, the journal says \d+.*rig capture --session s1")  # fmt: skip
    add("store", "a raw frame with flipped bytes; rig session verify",
        S(lambda ws: (corrupt(first_frame(ws)), [ws.on("session", "verify")])[1]),
        "error", r"does not match its sha256")  # fmt: skip
    add("store", "a raw frame with flipped bytes; rig capture (resume) takes it again",
        S(lambda ws: (corrupt(first_frame(ws)), [ws.on("capture", "--sim", "--no-progress"),
                                                 ws.on("session", "verify")])[1]),
        "ok", r"ok \(146 frames")  # fmt: skip

    def stray(ws):
        shutil.copyfile(first_frame(ws), ws.s1 / "frames" / "extra-a0-x-e0.dng")
        return [ws.on("process"), ws.on("session", "verify")]

    add("store", "a stray raw file in frames/; rig process, then verify", S(stray),
        "ok", r"kept uncommitted extra-a0-x-e0\.dng aside|files kept aside")  # fmt: skip
    add("store", "frames/ deleted; rig session verify",
        S(lambda ws: ([ws.deleted.add(p.name) for p in frames(ws.s1)],
                      shutil.rmtree(ws.s1 / "frames"), [ws.on("session", "verify")])[2]),
        "error", r"is missing")  # fmt: skip

    def bad_calibration(rel, command, say):
        def fn(ws):
            _write_json(ws.s1 / rel, "{ not json")
            return [ws.on(*command)]

        return S(fn), say

    for rel, command in (("calibration/lights.json", ("report", "--no-progress")),
                         ("calibration/camera.json", ("report", "--no-progress")),
                         ("calibration/lights.json", ("reconstruct", "--no-progress"))):  # fmt: skip
        setup, _ = bad_calibration(rel, command, "")
        add("store", f"{rel} damaged (not JSON); rig {command[0]}", setup, "error",
            re.escape(rel) + r".*(does not match|not valid JSON|damaged|rebuild)")  # fmt: skip
    add("store", "calibration/normals.exr truncated; rig reconstruct",
        S(lambda ws: (truncate(ws.s1 / "calibration/normals.exr"),
                      [ws.on("reconstruct", "--no-progress")])[1]),
        "error", r"calibration/normals\.exr.*rig calibrate --session s1")  # fmt: skip
    add("store", "processed/index.json deleted; rig reconstruct",
        S(lambda ws: ((ws.s1 / "processed/index.json").unlink(),
                      [ws.on("reconstruct", "--no-progress")])[1]),
        "error", r"processed/index\.json.*rig process --session s1")  # fmt: skip

    def bad_hdr(ws):
        corrupt(sorted((ws.s1 / "processed").glob("lights-*.exr"))[0])
        return [ws.on("reconstruct", "--no-progress")]

    add("store", "a processed HDR image corrupted; rig reconstruct", S(bad_hdr),
        "error", r"processed/.*\.exr.*rig process --session s1")  # fmt: skip

    def bad_brdf(ws):
        truncate(ws.s1 / "reconstruct/brdf.npz")
        return [ws.on("report", "--no-progress")]

    add("store", "reconstruct/brdf.npz truncated; rig report", S(bad_brdf),
        "error", r"brdf\.npz.*(rig reconstruct --session s1|not a readable|damaged|truncated)")  # fmt: skip

    # --- session names -----------------------------------------------------------------
    P = _plain
    for command in (("capture", "--sim"), ("process",), ("calibrate",), ("reconstruct",),
                    ("report",), ("validate",), ("run", "--sim"), ("session", "verify"),
                    ("session", "show"), ("session", "repair"),
                    ("session", "export", "--out", "out")):  # fmt: skip
        add("names", f"--session ../x; rig {' '.join(command)}",
            S(lambda ws, c=command: [[*c, "--session", "../x", *ws.d()]]),
            "error", r"session name '\.\./x' is not allowed")  # fmt: skip
    add("names", "--session ../x; rig session import",
        P(lambda ws: [["session", "import", str(ws.files / "pngset"), "--session", "../x",
                       "--response", "srgb", *ws.d()]]),
        "error", r"session name '\.\./x' is not allowed")  # fmt: skip
    add("names", "--session a/b; rig reconstruct",
        S(lambda ws: [["reconstruct", "--session", "a/b", *ws.d()]]),
        "error", r"session name 'a/b' is not allowed")  # fmt: skip
    add("names", "--session '' ; rig process",
        S(lambda ws: [["process", "--session", "", *ws.d()]]),
        "error", r"session name '' is not allowed")  # fmt: skip
    add("names", "--session nope (no such session); rig reconstruct",
        S(lambda ws: [["reconstruct", "--session", "nope", *ws.d()]]),
        "error", r"nope.*(no such session|no session at|not processed)")  # fmt: skip

    # --- folders and output paths --------------------------------------------------------
    def sessions_file(command):
        def fn(ws):
            ws.root.mkdir(parents=True, exist_ok=True)
            (ws.root / "F").write_text("a file")
            return [[*command, "--session", NAME, "--sessions-dir", str(ws.root / "F")]]

        return fn

    for command in (("capture", "--sim"), ("process",), ("reconstruct",), ("run", "--sim")):
        add("paths", f"--sessions-dir is a file; rig {command[0]}", sessions_file(command),
            "error", r"--sessions-dir .*F is a file, not a folder")  # fmt: skip
    for command in (("process", "--force"), ("calibrate",), ("reconstruct", "--no-progress"),
                    ("report", "--no-progress"), ("capture", "--sim", "--no-progress")):  # fmt: skip
        add("paths", f"read-only sessions folder; rig {command[0]}",
            S(lambda ws, c=command: [ws.on(*c)]), "error", r"read-only", mount="ro")  # fmt: skip
    add("paths", "read-only sessions folder; rig session import",
        P(lambda ws: [["session", "import", str(ws.files / "pngset"), "--session", "imp",
                       "--response", "srgb", *ws.d()]]),
        "error", r"read-only", mount="ro")  # fmt: skip
    add("paths", "a 3 MB sessions folder; rig capture --sim",
        P(lambda ws: [["capture", "--sim", "--session", "big", *ws.d(), "--no-progress"]]),
        "error", r"(MB free|MB are free|disk is full)", mount="full")  # fmt: skip

    def export_into_file(ws):
        (ws.root / "I.exr").write_text("a file")
        return [
            [
                "brdf",
                "export",
                str(ws.s1 / "reconstruct/brdf.npz"),
                "--format",
                "merl",
                "--out",
                str(ws.root / "I.exr" / "m.binary"),
            ]
        ]

    add("paths", "brdf export --out under a file (I.exr/m.binary)", S(export_into_file),
        "error", r"I\.exr.*(is a file|not a folder)")  # fmt: skip

    def render_into_file(ws):
        (ws.root / "I.exr").write_text("a file")
        return [
            [
                "render",
                "--brdf",
                str(ws.s1 / "reconstruct/brdf.npz"),
                "--normals",
                str(ws.files / "normals.exr"),
                "--env",
                str(ws.files / "env.exr"),
                "--out",
                str(ws.root / "I.exr" / "r.exr"),
                "--no-progress",
            ]
        ]

    add("paths", "render --out under a file", S(render_into_file),
        "error", r"I\.exr.*(is a file|not a folder)")  # fmt: skip
    add("paths", "report --out under a file",
        S(lambda ws: ((ws.root / "I.exr").write_text("x"),
                      [ws.on("report", "--no-progress", "--out", str(ws.root / "I.exr" / "r.html"))])[1]),
        "error", r"I\.exr.*(is a file|not a folder)")  # fmt: skip
    add("paths", "report --out outside the session (../r.html)",
        S(lambda ws: [ws.on("report", "--no-progress", "--out", str(ws.root / "r.html"))]),
        "ok", r"wrote .*r\.html")  # fmt: skip
    for size, what in ((100000, "100000"), (20000, "20000")):
        add("paths", f"brdf plot --size {what}",
            S(lambda ws, s=size: [["brdf", "plot", str(ws.s1 / "reconstruct/brdf.npz"), "--size",
                                   str(s), "--out", str(ws.root / "p.png")]]),
            "error", r"GiB of memory")  # fmt: skip

    # --- input files -----------------------------------------------------------------------
    img = ["--normals", "{f}/normals.exr", "--env", "{f}/env.exr", "--basis-param", "n_theta_h=6",
           "--no-progress"]  # fmt: skip

    def image_case(image, extra=()):
        def fn(ws):
            args = [a.format(f=ws.files) for a in img]
            return [["reconstruct", "--image", str(ws.files / image), *args, *extra,
                     "--out", str(ws.root / "m.npz")]]  # fmt: skip

        return P(fn)

    add("inputs", "reconstruct --image: no such file", image_case("missing.exr"),
        "error", r"missing\.exr")  # fmt: skip
    add("inputs", "reconstruct --image: not an EXR", image_case("junk.exr"),
        "error", r"junk\.exr.*not a readable")  # fmt: skip
    add("inputs", "reconstruct --image: NaN pixel", image_case("nan.exr"),
        "error", r"nan\.exr.*NaN")  # fmt: skip
    add("inputs", "reconstruct --image: wrong size", image_case("small.exr"),
        "error", r"small\.exr.*must match")  # fmt: skip
    add("inputs", "reconstruct --image: a third of the object at -0.5", image_case("negative.exr"),
        "error", r"negative\.exr.*negative")  # fmt: skip
    add("inputs", "reconstruct --image: a third of the object at 3.0 (residual)",
        image_case("outlier.exr"), "error", r"fit residual \d+% > 20%")  # fmt: skip
    add("inputs", "reconstruct --image: --lambda lots", image_case("image.exr", ("--lambda", "lots")),
        "error", r"lambda")  # fmt: skip

    def video_case(name, extra=()):
        def fn(ws):
            v = ws.files / "clip"
            return [["reconstruct", "--video", str(v / name), "--normals", str(v / "normals.exr"),
                     "--camera", str(v / "camera.json"), "--probe", str(v / "probes.json"),
                     "--out", str(ws.root / "m.npz"), "--no-progress", *extra]]  # fmt: skip

        return P(fn)

    add("inputs", "reconstruct --video truncated to 40%", video_case("cut.mkv"),
        "error", r"cut\.mkv: \d+ of \d+ frames decode.*--allow-partial")  # fmt: skip
    add("inputs", "reconstruct --video: not a video", video_case("junk.mkv"),
        "error", r"junk\.mkv.*not a readable video")  # fmt: skip
    add("inputs", "reconstruct --video: no such file", video_case("none.mkv"),
        "error", r"none\.mkv.*no such")  # fmt: skip

    def import_case(folder, extra=("--response", "srgb")):
        return P(lambda ws: [["session", "import", str(ws.files / folder), "--session", "imp",
                              *extra, *ws.d(), "--no-progress"]])  # fmt: skip

    add("inputs", "session import --response auto: untagged 8-bit sRGB, not Lambertian",
        import_case("pngset", ("--response", "auto")), "error", r"not decisive.*--response")  # fmt: skip
    add("inputs", "session import: a truncated PNG", import_case("pngcut"),
        "error", r"img05\.png.*cannot decode")  # fmt: skip
    add("inputs", "session import: lights.txt one line short", import_case("pngshort"),
        "error", r"lights\.txt: 11 lights for the 12 images")  # fmt: skip
    add("inputs", "session import: --response gamma:-1", import_case("pngset", ("--response", "gamma:-1")),
        "error", r"gamma must be a number > 0")  # fmt: skip
    add("inputs", "session import: into an existing session",
        S(lambda ws: [["session", "import", str(ws.files / "pngset"), "--session", NAME,
                       "--response", "srgb", *ws.d()]]),
        "error", r"exists already")  # fmt: skip
    add("inputs", "session import: no such folder", import_case("nothing"),
        "error", r"nothing")  # fmt: skip

    def imported_cut(ws):
        done = run(["session", "import", str(ws.files / "pngok"), "--session", "imp", "--response",
                    "srgb", *ws.d(), "--no-progress"], ws.root)  # fmt: skip
        assert done.returncode == 0, done.stderr
        ws.target = "imp"
        lines = (ws.s1 / "journal.jsonl").read_bytes().splitlines(keepends=True)
        _replace(ws.s1 / "journal.jsonl", b"".join(lines[: len(lines) // 2]))
        return [["session", "verify", "--session", "imp", *ws.d()],
                ["session", "repair", "--session", "imp", *ws.d()],
                ["session", "verify", "--session", "imp", *ws.d()]]  # fmt: skip

    add("inputs", "an imported session, half its journal cut; verify, repair, verify",
        P(imported_cut), "ok", r"ok \(12 frames")  # fmt: skip

    # --- configuration and options ---------------------------------------------------------
    def config_case(text, command):
        def fn(ws):
            ws.root.mkdir(parents=True, exist_ok=True)
            (ws.root / "rig.toml").write_text(text)
            return [[*command, "--config", str(ws.root / "rig.toml")]]

        return P(fn)

    add("config", "rig.toml without [lightstage]; rig doctor",
        config_case('[turntable]\nport = "sim"\n', ("doctor",)),
        "error", r"\[lightstage\]")  # fmt: skip
    add("config", "rig.toml not TOML; rig capture",
        config_case("[turntable\n", ("capture", "--session", "c", "--dry-run")),
        "error", r"rig\.toml.*line 1")  # fmt: skip
    add("config", "rig.toml unknown key; rig capture --dry-run",
        config_case('[turntable]\nprot = "sim"\n', ("capture", "--session", "c", "--dry-run")),
        "error", r"prot")  # fmt: skip

    def plan_case(text):
        def fn(ws):
            ws.root.mkdir(parents=True, exist_ok=True)
            (ws.root / "plan.toml").write_text(text)
            return [["capture", "--sim", "--session", "c", "--plan", str(ws.root / "plan.toml"),
                     *ws.d(), "--no-progress"]]  # fmt: skip

        return P(fn)

    add("config", "plan.toml not TOML", plan_case("[[block]\n"), "error", r"plan.*line 1")
    add("config", "plan.toml: an angle past the turntable's limits",
        plan_case('[[block]]\nname = "a"\nangles_deg = [190]\n'), "error", r"190 deg is outside")  # fmt: skip
    add("config", "plan.toml: LED 40 of the 24-LED stage",
        plan_case('[[block]]\nname = "a"\nlights = ["led:40"]\n'), "error", r"LED 40")  # fmt: skip
    add("config", "capture --camera video:0 without --config (the simulated bench)",
        P(lambda ws: [["capture", "--camera", "video:0", "--session", "w1", *ws.d(),
                       "--no-progress"]]),
        "error", r"--camera video:0")  # fmt: skip
    add("config", "capture --camera bogus:1 --config rig.toml",
        config_case((REPO / "rig/defaults/bench.toml").read_text(),
                    ("capture", "--camera", "bogus:1", "--session", "c", "--no-progress")),
        "error", r"bogus")  # fmt: skip
    add("config", "reconstruct --lambda -1 on a session",
        S(lambda ws: [ws.on("reconstruct", "--lambda", "-1", "--no-progress")]),
        "error", r"lambda")  # fmt: skip
    add("config", "process --method bogus", S(lambda ws: [ws.on("process", "--method", "bogus")]),
        "error", r"invalid choice: 'bogus'")  # fmt: skip

    # --- two writers -----------------------------------------------------------------------
    add("locks", "two rig run --redo reconstruct of one session at once",
        S(lambda ws: ["&", ws.on("run", "--sim", "--redo", "reconstruct", "--no-progress"),
                      ws.on("run", "--sim", "--redo", "reconstruct", "--no-progress")]),
        "error", r"in use by pid")  # fmt: skip
    add("locks", "rig reconstruct while rig run --redo reconstruct runs",
        S(lambda ws: ["&", ws.on("run", "--sim", "--redo", "reconstruct", "--no-progress"),
                      ws.on("reconstruct", "--no-progress")]),
        "error", r"in use by pid")  # fmt: skip
    add("locks", "rig report while rig run --redo report runs",
        S(lambda ws: ["&", ws.on("run", "--sim", "--redo", "report", "--no-progress"),
                      ws.on("report", "--no-progress")]),
        "error", r"in use by pid")  # fmt: skip
    for k, c in enumerate(out, start=1):
        c.id = k
    return out


# ------------------------------------------------------------------------------- input files
def make_files(files: Path) -> None:
    """Images, a video clip and image sets the input cases read (made once)."""
    import cv2
    import numpy as np

    from capture.exr import write_exr
    from capture.response import parse_response
    from reconstruct import Environment, make_brdf, render, render_sphere_normals

    if (files / "done").exists() and (files / "pngok").exists():
        return
    shutil.rmtree(files, ignore_errors=True)
    files.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    env = (rng.random((8, 16, 3)) ** 3 * 4).astype(np.float32)
    normals = render_sphere_normals(20).astype(np.float32)
    image = render(make_brdf("lambert", albedo=(0.5, 0.4, 0.3)), normals, Environment(env))
    inside = np.linalg.norm(normals, axis=2) > 0.5
    rows = np.nonzero(inside.any(axis=1))[0][:7]
    write_exr(files / "env.exr", env)
    write_exr(files / "normals.exr", normals)
    write_exr(files / "image.exr", image.astype(np.float32))
    for name, value in (("negative", -0.5), ("outlier", 3.0)):
        bad = image.copy()
        bad[rows] = np.where(inside[rows, :, None], value, 0.0)
        write_exr(files / f"{name}.exr", bad.astype(np.float32))
    nan = image.copy()
    nan[10, 10] = np.nan
    write_exr(files / "nan.exr", nan.astype(np.float32))
    write_exr(files / "small.exr", np.ones((10, 10, 3), np.float32))
    (files / "junk.exr").write_bytes(b"nope")
    # a video of the simulated bench, then cut to 40% of its bytes
    run(["sim", "video", "--out", str(files / "clip")], files)
    video = next((files / "clip").glob("*.mkv"))
    data = video.read_bytes()
    (files / "clip" / "cut.mkv").write_bytes(data[: int(len(data) * 0.4)])
    (files / "clip" / "junk.mkv").write_bytes(b"not a video" * 100)
    # untagged 8-bit sRGB PNGs of a sphere with ambient light (not rank-3 Lambertian)
    d = rng.normal(size=(12, 3))
    d[:, 2] = np.abs(d[:, 2]) + 0.8
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    nm = render_sphere_normals(40)
    mask = np.linalg.norm(nm, axis=2) > 0.5
    for folder in ("pngset", "pngcut", "pngshort", "pngok"):
        (files / folder).mkdir()
        for k in range(12):
            ambient = 0.0 if folder == "pngok" else 0.05  # pngok: a clean Lambertian set
            lin = np.clip(nm @ d[k], 0, None) * 2.0 * 0.457 / np.pi + ambient * mask
            code = parse_response("srgb").to_code(np.clip(lin, 0, 1))
            rgb = np.repeat(np.rint(code * 255).astype(np.uint8)[..., None], 3, axis=2)
            cv2.imwrite(str(files / folder / f"img{k:02d}.png"), rgb)
        cv2.imwrite(str(files / folder / "mask.png"), mask.astype(np.uint8) * 255)
        n = 11 if folder == "pngshort" else 12
        lines = "".join(f"{x} {y} {z} 2\n" for x, y, z in d[:n])
        (files / folder / "lights.txt").write_text(lines)
    truncate(files / "pngcut" / "img05.png", 0.3)
    (files / "done").write_text("")


# ------------------------------------------------------------------------------------ running
def _limit():
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_LIMIT, MEMORY_LIMIT))


def _argv(argv: list[str], mount: str, sessions: Path) -> list[str]:
    cmd = [sys.executable, "-m", "rig", *argv]
    if not mount:
        return cmd
    # a private mount namespace: the sessions folder read-only, or a 3 MB tmpfs
    s = str(sessions)
    how = (f"mount --bind {s} {s} && mount -o remount,bind,ro {s} {s}" if mount == "ro"
           else f"mount -t tmpfs -o size=3m tmpfs {s}")  # fmt: skip
    quoted = " ".join(f"'{a}'" for a in cmd)
    return ["unshare", "-rm", "sh", "-c", f"{how} && exec {quoted}"]


def run(argv: list[str], cwd: Path, mount: str = "", sessions: Path | None = None,
        background: bool = False):  # fmt: skip
    env = dict(os.environ, PYTHONPATH=str(REPO), RIG_PROGRESS="none")
    cmd = _argv(argv, mount, sessions or cwd)
    if background:
        return subprocess.Popen(cmd, cwd=cwd, env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, preexec_fn=_limit)  # fmt: skip
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=TIMEOUT_S, preexec_fn=_limit)  # fmt: skip


def frame_hashes(session: Path, cache: dict) -> dict[str, str]:
    """sha256 of every raw file in frames/ and frames/.quarantine/ (cached by inode)."""
    from capture.session import sha256_file

    out = {}
    for p in (session / "frames").rglob("*") if (session / "frames").is_dir() else []:
        if p.is_file():
            st = p.stat()
            key = (st.st_ino, st.st_size, st.st_mtime_ns)
            if key not in cache:
                cache[key] = sha256_file(p)
            out[p.name] = cache[key]
    return out


@dataclass
class Result:
    case: Case
    verdict: str
    code: int
    message: str
    seconds: float


def run_case(case: Case, work: Path, base: Path, files: Path, cache: dict) -> Result:
    root = work / "cases" / f"{case.id:02d}"
    shutil.rmtree(root, ignore_errors=True)
    root.mkdir(parents=True)
    ws = Workspace(root, base, files)
    commands = case.setup(ws)
    before = set(frame_hashes(ws.s1, cache).values()) if ws.s1.is_dir() else set()
    gone = {
        cache_sha for name, cache_sha in frame_hashes(base, cache).items() if name in ws.deleted
    }
    t0 = time.perf_counter()
    outputs, background, code = [], None, 0
    pending_bg = False
    for argv in commands:
        if argv == "&":
            pending_bg = True
            continue
        if pending_bg:
            background = run(argv, root, case.mount, ws.sessions, background=True)
            pending_bg = False
            time.sleep(8.0)  # let it take the lock (interpreter start on a loaded machine)
            continue
        done = run(argv, root, case.mount, ws.sessions)
        outputs.append((done.returncode, done.stdout, done.stderr))
        code = done.returncode
    if background is not None:
        out, err = background.communicate(timeout=TIMEOUT_S)
        outputs.append((background.returncode, out, err))
    seconds = time.perf_counter() - t0
    text = "\n".join(o + e for _, o, e in outputs)
    last_out, last_err = outputs[-2 if background is not None else -1][1:]
    after = set(frame_hashes(ws.s1, cache).values()) if ws.s1.is_dir() else set()
    lost = (before - gone) - after
    killed = any(c not in (0, 1, 2) for c, _, _ in outputs)
    said = re.search(case.say, last_out + last_err, re.S) is not None
    if lost:
        verdict = "LOST"
    elif "Traceback (most recent call last)" in text or killed:
        verdict = "TRACEBACK"
    elif case.expect == "error":
        verdict = "SILENT" if code == 0 else ("ok" if said else "UNCLEAR")
    else:
        verdict = "ok" if code == 0 and said else ("SILENT" if code == 0 else "UNCLEAR")
    err_lines = [ln for ln in last_err.splitlines() if ln.strip()]
    said_rig = [ln for ln in err_lines if ln.startswith("rig ")]
    message = (said_rig or err_lines or last_out.strip().splitlines() or [""])[-1]
    if code == 0 and last_out.strip():
        message = last_out.strip().splitlines()[-1]
    hits = [ln for ln in (last_err + last_out).splitlines() if re.search(case.say, ln)]
    if said and hits:  # the line that says what the case looks for
        message = hits[0]
    if lost:
        message = f"{len(lost)} frames lost; " + message
    if background is not None and background.returncode != 0 and verdict == "ok":
        verdict = "UNCLEAR"  # the first writer must finish its work
        message = "the first command failed: " + (outputs[-1][2].strip().splitlines() or [""])[-1]
    shutil.rmtree(root, ignore_errors=True)
    return Result(case, verdict, code, message, seconds)


def build_base(work: Path) -> Path:
    base = work / "base" / "S" / NAME
    if (base / "reconstruct" / "report.html").is_file():
        return base
    shutil.rmtree(work / "base", ignore_errors=True)
    (work / "base").mkdir(parents=True)
    print("building the base session (rig run --sim, the default plan) ...", file=sys.stderr)
    done = run(["run", "--sim", "--session", NAME, "--sessions-dir", "S", "--no-progress"],
               work / "base")  # fmt: skip
    if done.returncode != 0:
        raise SystemExit(f"rig run failed:\n{done.stderr[-3000:]}")
    return base


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--work", type=Path, default=Path("/tmp/rig-bad-inputs"))
    ap.add_argument("--only", help="comma-separated case numbers")
    ap.add_argument("--list", action="store_true", help="list the cases and stop")
    a = ap.parse_args()
    all_cases = cases()
    if a.list:
        for c in all_cases:
            print(f"{c.id:3d} {c.group:<7} {c.what}")
        return
    only = {int(k) for k in a.only.split(",")} if a.only else None
    work = a.work.resolve()
    base = build_base(work)
    make_files(work / "files")
    print(machine())
    print(f"base session: {base} ({len(frames(base))} raw frames)\n")
    print("| # | group | bad input; command | exit | verdict | what rig said |")
    print("|---|---|---|---|---|---|")
    totals: dict[str, int] = {}
    cache: dict = {}
    for c in all_cases:
        if only and c.id not in only:
            continue
        if c.mount and shutil.which("unshare") is None:
            print(f"| {c.id} | {c.group} | {c.what} | - | skipped | no unshare |")
            continue
        r = run_case(c, work, base, work / "files", cache)
        totals[r.verdict] = totals.get(r.verdict, 0) + 1
        msg = textwrap.shorten(r.message.replace("|", "/"), 230)
        print(f"| {c.id} | {c.group} | {c.what} | {r.code} | {r.verdict} | {msg} |", flush=True)
    n = sum(totals.values())
    print(
        f"\n{n} cases: {totals.get('ok', 0)} ok, {totals.get('LOST', 0)} data lost, "
        f"{totals.get('SILENT', 0)} silent wrong, {totals.get('TRACEBACK', 0)} tracebacks, "
        f"{totals.get('UNCLEAR', 0)} unclear"
    )


if __name__ == "__main__":
    main()
