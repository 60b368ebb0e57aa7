"""The main job (``rig run``), from nothing to a measured material: its steps, run as `rig` commands.

capture -> process -> calibrate -> reconstruct -> report, on one session. A step whose inputs
(the files it reads, by content hash, and its options) are those of its last successful run, and
whose outputs are still the files it wrote then, is skipped as up to date; `--redo STEP` runs it
anyway. A capture resumes after its last committed frame, so after a failure or Ctrl-C the same
command carries on where it stopped.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from pathlib import Path

from capture.session import sha256_file, write_atomic
from rig.errors import RigError
from rig.pipeline.sessions import sessions_dir

STEP_NAMES = ("capture", "process", "calibrate", "reconstruct", "report")
STATE_FILE = ".rig-run.json"  # in the session folder; a cache, not part of the record
# what each step reads and writes, as globs in the session folder
STEP_INPUTS = {
    "capture": (),
    "process": ("frames/*",),
    "calibrate": ("processed/*",),
    "reconstruct": ("processed/*", "calibration/*"),
    "report": ("processed/*", "calibration/*", "reconstruct/brdf.npz", "truth/*"),
}
STEP_OUTPUTS = {
    "capture": ("frames/*",),
    "process": ("processed/*",),
    "calibrate": ("calibration/*",),
    "reconstruct": ("reconstruct/brdf.npz",),
    "report": ("reconstruct/report.html", "reconstruct/report.json"),
}


def session_root(args: argparse.Namespace) -> Path:
    return sessions_dir(args) / args.session


def brdf_path(args: argparse.Namespace) -> Path:
    return session_root(args) / "reconstruct" / "brdf.npz"


def steps(args: argparse.Namespace) -> list[tuple[str, list[str]]]:
    """The (name, argv) of each step, in order."""
    common = ["--session", args.session]
    if args.sessions_dir:
        common += ["--sessions-dir", args.sessions_dir]
    progress = ["--progress", args.progress]
    capture = ["capture", *common]
    if args.sim or not args.config:
        capture.append("--sim")
    if args.config:
        capture += ["--config", args.config]
    if args.plan:
        capture += ["--plan", args.plan]
    calibrate = ["calibrate", *common]
    if args.config:
        calibrate += ["--config", args.config]
    process = ["process", *common]
    if _redo(args, "process"):
        process.append("--force")
    return [
        ("capture", [*capture, *progress]),
        ("process", [*process, *progress]),
        ("calibrate", [*calibrate, *progress]),
        ("reconstruct", ["reconstruct", *common, "--out", str(brdf_path(args)), *progress]),
        ("report", ["report", *common, *progress]),
    ]


def _redo(args: argparse.Namespace, name: str) -> bool:
    return name in args.redo or "all" in args.redo


class ContentHashes:
    """sha256 of files, each read once per run (a file rewritten in between is read again)."""

    def __init__(self) -> None:
        self._memo: dict[tuple, str] = {}

    def of(self, path: Path) -> str:
        st = path.stat()
        key = (str(path), st.st_size, st.st_mtime_ns, st.st_ino)
        if key not in self._memo:
            self._memo[key] = sha256_file(path)
        return self._memo[key]

    def files(self, root: Path, globs) -> dict[str, str]:
        """{relative path: sha256} of the files matching ``globs`` under ``root``."""
        out = {}
        for pattern in globs:
            for p in sorted(root.glob(pattern)):
                if p.is_file() and not p.name.endswith(".part"):
                    out[p.relative_to(root).as_posix()] = self.of(p)
        return out


# options that do not change a step's result: where the session and the fit's file are (their
# content is hashed), how progress is shown, and --force (which redoes the same work)
_NOT_IN_KEY = {"--session": 1, "--sessions-dir": 1, "--out": 1, "--progress": 1, "--force": 0}


def _result_options(argv: list[str]) -> list[str]:
    out, skip = [], 0
    for a in argv:
        if skip:
            skip -= 1
        elif a in _NOT_IN_KEY:
            skip = _NOT_IN_KEY[a]
        else:
            out.append(a)
    return out


def step_key(name: str, argv: list[str], root: Path, hashes: ContentHashes) -> str:
    """A content hash of what step ``name`` depends on: its options (but not those in
    ``_NOT_IN_KEY``), the files its options name (config, plan) and the session files it reads."""
    options = _result_options(argv)
    named = {}
    for flag in ("--config", "--plan"):
        if flag in argv:
            path = Path(argv[argv.index(flag) + 1])
            named[flag] = hashes.of(path) if path.is_file() else "missing"
    doc = {"argv": options, "named": named, "inputs": hashes.files(root, STEP_INPUTS[name])}
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()


def _load_state(root: Path) -> dict:
    try:
        return json.loads((root / STATE_FILE).read_text("utf-8"))
    except (OSError, ValueError):
        return {}


def _save_state(root: Path, state: dict) -> None:
    write_atomic(root / STATE_FILE, json.dumps(state, indent=1, sort_keys=True).encode())


def up_to_date(name: str, key: str, root: Path, state: dict, hashes: ContentHashes) -> bool:
    """Whether step ``name`` last succeeded on inputs of hash ``key`` and its outputs are still
    the files it wrote then (by content)."""
    done = state.get(name)
    if not isinstance(done, dict) or done.get("key") != key or not done.get("outputs"):
        return False
    return hashes.files(root, STEP_OUTPUTS[name]) == done["outputs"]


def run(args: argparse.Namespace) -> int:
    """Every step not up to date, each through ``args.rig_main`` (`rig.cli.main`, which the CLI
    passes: a step runs as `rig STEP ...`); the exit code."""
    main = args.rig_main
    plan = steps(args)
    root = session_root(args)
    hashes = ContentHashes()
    state = _load_state(root)
    t_start = time.monotonic()
    for k, (name, argv) in enumerate(plan, 1):
        key = step_key(name, argv, root, hashes)
        if not _redo(args, name) and up_to_date(name, key, root, state, hashes):
            print(f"== rig run [{k}/{len(plan)}] {name}: up to date (--redo {name} to run it "
                  "again)", file=sys.stderr, flush=True)  # fmt: skip
            continue
        print(f"\n== rig run [{k}/{len(plan)}] {name}: rig {' '.join(argv)}",
              file=sys.stderr, flush=True)  # fmt: skip
        t0 = time.monotonic()
        code = main(argv)
        if code != 0:
            raise RigError(
                f"step {name!r} failed (exit {code}); fix what it said and rerun "
                f"`rig run --session {args.session}`: finished steps are not redone"
            )
        # the key of the inputs as they are now (a capture may have recaptured frames)
        state[name] = {
            "key": step_key(name, argv, root, hashes),
            "outputs": hashes.files(root, STEP_OUTPUTS[name]),
        }
        _save_state(root, state)
        print(f"== {name} done in {time.monotonic() - t0:.1f} s", file=sys.stderr, flush=True)
    report = root / "reconstruct" / "report.html"
    print(f"\nrig run: session {args.session!r} done in {time.monotonic() - t_start:.1f} s")
    print(f"  material: {brdf_path(args)}")
    print(f"  report:   {report.resolve().as_uri()}  (open it in a browser)")
    return 0
