"""The session store: a capture on disk that no crash, Ctrl-C, device fault or full disk corrupts.

Layout (DESIGN.md section 4)::

    <sessions>/<name>/
      session.json          what was asked (plan, rig config), replaced atomically
      journal.jsonl         append-only, one JSON record per committed step, fsynced
      manifest-sha256.txt   "<sha256>  <relative path>" per committed file (`sha256sum -c` format)
      frames/               raw files, named by step id (e.g. frames/lights-a0-led03-e0.dng)
      calibration/          camera.json, environment maps, normals, lights.json (calibrate/)
      reconstruct/          BRDF files, renders, report (reconstruct/)
      processed/            HDR images of every exposure group (capture.process)
      .incoming/            frames in flight (never committed; emptied when the session opens)
      .lock                 fcntl.flock'ed by the process writing the session

Commit order for a frame: the camera writes it into ``.incoming/``; it is flushed and fsynced,
verified (rawpy decodes it; sha256), renamed into ``frames/``, the directory fsynced, and only then
a ``{"kind": "frame", ...}`` record is appended to the journal (and fsynced) and the manifest line
written. The journal says what is committed, but it is never the only record of what exists: a
file in ``frames/`` without a journal record (a crash between the rename and the journal append)
is kept aside in ``frames/.quarantine/`` when the session is next opened (never deleted), and the
manifest is rebuilt from the journal then. A manifest that lists committed files the journal does
not know means the journal was lost or cut short: the session is not opened for writing until
`rig session repair` (capture.repair) rebuilds the journal from the manifest, the plan and the
frames' own metadata. A torn last journal line (a crash or a full disk mid-append) is cut off; a
torn line anywhere else is corruption (SessionError naming the repair).

Other files (calibration, processed images) are committed with :meth:`Session.commit_file`, which
journals a ``{"kind": "file", ...}`` record. Re-verification of a committed frame that fails (the
medium corrupted it) appends a ``{"kind": "void", "step": ...}`` record: the step is captured again
(the damaged file is kept in the quarantine as ``<name>~damaged<suffix>``).
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import json
import os
import re
import shutil
import time
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

from rig.errors import SessionError

FORMAT = "rig-session/1"
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$")
RAW_SUFFIXES = {".dng", ".cr2", ".cr3", ".nef", ".arw", ".raf", ".orf", ".rw2", ".pef", ".srw"}
IMAGE_SUFFIXES = {".png", ".tif", ".tiff", ".jpg", ".jpeg"}
TAIL_VERIFY = 3  # committed frames re-verified (decoded) when a session is reopened
QUARANTINE = "frames/.quarantine"  # uncommitted and damaged frames, kept aside (never deleted)
DAMAGED_TAG = "~damaged"  # in a quarantined name: the file failed its checksum or decode
# the command that rebuilds a damaged committed file, by the folder it lives in
REBUILD = {
    "frames/": "rig capture --session {name}",
    "processed/": "rig process --session {name}",
    "calibration/": "rig calibrate --session {name}",
    "reconstruct/": "rig reconstruct --session {name}",
}


def sha256_file(path: Path, chunk: int = 1 << 20) -> str:
    """Hex sha256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def verify_frame_file(path: Path) -> None:
    """Check that a frame decodes: rawpy for raw files, OpenCV for 8/16-bit images, OpenEXR.

    Raises SessionError naming the file and what the decoder said.
    """
    suffix = path.suffix.lower()
    try:
        if suffix in RAW_SUFFIXES:
            import rawpy

            from capture.liboutput import library_output

            with library_output(str(path)), rawpy.imread(str(path)) as raw:
                if raw.raw_image_visible.size == 0:
                    raise ValueError("no pixels")
        elif suffix in IMAGE_SUFFIXES:
            import cv2

            if cv2.imread(str(path), cv2.IMREAD_UNCHANGED) is None:
                raise ValueError("OpenCV cannot decode it")
        elif suffix == ".exr":
            from capture.exr import read_exr

            read_exr(path)
        else:
            raise ValueError(f"unknown frame type {suffix!r}")
    except SessionError:
        raise
    except Exception as exc:
        raise SessionError(f"frame {path.name}: does not decode ({exc})") from exc


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def disk_error(what: str, exc: OSError, name: str) -> SessionError:
    reason = "the disk is full" if exc.errno in (errno.ENOSPC, errno.EDQUOT) else str(exc)
    return SessionError(
        f"session {name}: cannot write {what}: {reason}; nothing committed is lost. "
        f"Free space and rerun `rig capture --session {name}` to resume"
    )


def write_atomic(path: Path, data: bytes) -> None:
    """Write bytes to a temporary name, fsync, rename over ``path``, fsync the directory."""
    tmp = path.with_name(f".{path.name}.part")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
    _fsync_dir(path.parent)


def session_path(sessions_dir: str | Path, name: str) -> Path:
    """``sessions_dir / name``, refusing any name that is not a plain folder name inside it."""
    root = Path(sessions_dir).resolve()
    if not isinstance(name, str) or not _NAME_RE.fullmatch(name) or name in (".", ".."):
        raise SessionError(
            f"session name {name!r} is not allowed; use 1-128 letters, digits, '.', '_' or '-', "
            "starting with a letter or digit (no '/' or '..')"
        )
    path = (root / name).resolve()
    if path.parent != root:
        raise SessionError(f"session name {name!r} would escape the sessions folder {root}")
    return path


@dataclass(frozen=True)
class FrameRecord:
    """A committed frame as the journal records it."""

    step: str
    file: str  # relative to the session folder
    sha256: str
    bytes: int
    record: Mapping[str, object]


@dataclass(frozen=True)
class VerifyReport:
    """Result of :meth:`Session.verify`: ``problems`` empty means every committed file is intact
    and the journal, the manifest and the frames on disk agree. ``notes``: files kept aside in
    the quarantine (not a mismatch: `rig session repair` restores what it can)."""

    session: str
    frames: int
    files: int
    problems: tuple[str, ...]
    notes: tuple[str, ...] = ()

    @property
    def ok(self) -> bool:
        return not self.problems


def read_manifest(path: Path) -> dict[str, str]:
    """``{relative path: sha256}`` of a manifest-sha256.txt (empty when there is none); lines that
    are not ``<64 hex>  <path>`` are skipped."""
    out: dict[str, str] = {}
    if not path.is_file():
        return out
    for line in path.read_text("utf-8", errors="replace").splitlines():
        sha, sep, rel = line.partition("  ")
        if sep and re.fullmatch(r"[0-9a-f]{64}", sha) and rel:
            out[rel] = sha
    return out


_INFO_TYPES = {
    "name": str,
    "plan_name": str,
    "plan_toml": str,
    "plan_sha256": str,
    "state": str,
    "bench": str,
    "config_toml": str,
}


def info_problems(path: Path) -> list[str]:
    """What is wrong with a session.json: unreadable, not JSON, not an object, a wrong format,
    or a field of the wrong type (the schema rig writes). Empty when it is sound."""
    try:
        doc = json.loads(path.read_text("utf-8"))
    except FileNotFoundError:
        return ["session.json is missing"]
    except (OSError, ValueError) as exc:
        return [f"session.json is not valid JSON ({exc})"]
    if not isinstance(doc, dict):
        return [f"session.json holds a {type(doc).__name__}, not an object"]
    out = []
    if doc.get("format") != FORMAT:
        out.append(f"session.json: format is {doc.get('format')!r}, not {FORMAT!r}")
    created = doc.get("created")
    if isinstance(created, bool) or not isinstance(created, int | float):
        out.append(f"session.json: created is {created!r}, not a time in seconds")
    planned = doc.get("planned_frames")
    if planned is not None and (
        isinstance(planned, bool) or not isinstance(planned, int) or planned < 0
    ):
        out.append(f"session.json: planned_frames is {planned!r}, not a count")
    for key, kind in _INFO_TYPES.items():
        if key in doc and doc[key] is not None and not isinstance(doc[key], kind):
            out.append(f"session.json: {key} is {doc[key]!r}, not a {kind.__name__}")
    return out


def read_journal(path: Path) -> tuple[list[dict], int]:
    """Parse journal.jsonl; returns (records, byte length of the valid prefix).

    A torn LAST line (no newline, or not a JSON record) is not part of the valid prefix; a bad
    line before the last is corruption (SessionError).
    """
    if not path.exists():
        return [], 0
    data = path.read_bytes()
    records: list[dict] = []
    pos = 0
    while pos < len(data):
        nl = data.find(b"\n", pos)
        if nl < 0:
            break  # the append did not finish
        try:
            rec = json.loads(data[pos:nl])
            if not isinstance(rec, dict) or "kind" not in rec:
                raise ValueError("not a journal record")
        except ValueError as exc:
            if nl == len(data) - 1:
                break  # a garbled final line is a torn append too
            line_no = data.count(b"\n", 0, pos) + 1
            raise SessionError(
                f"{path}: line {line_no} is not a journal record ({exc}); the journal is "
                f"corrupted: `rig session repair --session {path.parent.name}` rebuilds it from "
                "the manifest and the frames (nothing is deleted)"
            ) from exc
        records.append(rec)
        pos = nl + 1
    return records, pos


class Session:
    """An open, locked session folder. Use :func:`open_session`; close (or ``with``) when done."""

    def __init__(self, path: Path, lock_fd: int):
        self.path = path
        self.name = path.name
        self._lock_fd = lock_fd
        self._journal_fd: int | None = None
        self.records: list[dict] = []
        self.frames: dict[str, FrameRecord] = {}
        self.files: dict[str, dict] = {}
        self.recovery_notes: list[str] = []

    # -------------------------------------------------------------------------- opening
    @property
    def frames_dir(self) -> Path:
        return self.path / "frames"

    @property
    def incoming_dir(self) -> Path:
        return self.path / ".incoming"

    @property
    def journal_path(self) -> Path:
        return self.path / "journal.jsonl"

    @property
    def manifest_path(self) -> Path:
        return self.path / "manifest-sha256.txt"

    def _load(self, *, repair: bool) -> None:
        records, good = read_journal(self.journal_path)
        if repair and self.journal_path.exists() and good != self.journal_path.stat().st_size:
            with open(self.journal_path, "r+b") as f:  # cut the torn tail
                f.truncate(good)
                f.flush()
                os.fsync(f.fileno())
        self.records, self.frames, self.files = [], {}, {}
        for rec in records:
            self._apply(rec)

    def _committed_paths(self) -> dict[str, str]:
        out = {f.file: f.sha256 for f in self.frames.values()}
        out.update({path: rec["sha256"] for path, rec in self.files.items()})
        return out

    def write_manifest(self) -> None:
        """Rewrite manifest-sha256.txt from the journal (atomically)."""
        self._write_manifest()

    def _write_manifest(self) -> None:
        lines = "".join(f"{sha}  {p}\n" for p, sha in sorted(self._committed_paths().items()))
        write_atomic(self.manifest_path, lines.encode())

    def journal_gaps(self) -> list[str]:
        """Committed files the manifest lists that no journal record names (voided ones count as
        named): the journal lost lines (deleted, cut short, an older copy)."""
        known = {str(r["file"]) for r in self.records if "file" in r}
        return sorted(rel for rel in read_manifest(self.manifest_path) if rel not in known)

    @property
    def quarantine_dir(self) -> Path:
        return self.path / QUARANTINE

    def quarantine(self, p: Path, *, damaged: bool = False) -> str:
        """Move ``p`` into the quarantine under a free name; returns that name relative to the
        session."""
        q = self.quarantine_dir
        q.mkdir(parents=True, exist_ok=True)
        stem = p.stem + (DAMAGED_TAG if damaged else "")
        dest, k = q / f"{stem}{p.suffix}", 1
        while dest.exists():
            dest, k = q / f"{stem}~{k}{p.suffix}", k + 1
        os.replace(p, dest)
        _fsync_dir(q)
        return dest.relative_to(self.path).as_posix()

    def _recover(self) -> list[str]:
        """Refuse a journal that lost lines; clean in-flight files, keep stray frames aside,
        re-verify the tail, rebuild the manifest."""
        gaps = self.journal_gaps()
        if gaps:
            raise SessionError(
                f"session {self.name}: the manifest lists {len(gaps)} committed files that "
                f"journal.jsonl does not (first {gaps[0]}): the journal is missing or cut short. "
                "Nothing was changed; rebuild it with "
                f"`rig session repair --session {self.name}`, then rerun"
            )
        notes = []
        if self.incoming_dir.exists():
            for p in self.incoming_dir.iterdir():
                notes.append(f"removed in-flight {p.name}")
                if p.is_dir():
                    shutil.rmtree(p)
                else:
                    p.unlink()
        committed = {Path(f.file).name for f in self.frames.values()}
        for p in sorted(self.frames_dir.iterdir()):
            if p.name not in committed and not p.name.startswith("."):
                kept = self.quarantine(p)
                notes.append(
                    f"kept uncommitted {p.name} aside as {kept} "
                    f"(`rig session repair --session {self.name}` restores it)"
                )
        notes += self._void_damaged(list(self.frames.values())[-TAIL_VERIFY:], decode=True)
        self._write_manifest()
        return notes

    def _void_damaged(self, frames: list[FrameRecord], *, decode: bool) -> list[str]:
        notes = []
        for frame in frames:
            problem = self._check_frame(frame, decode=decode)
            if problem:
                note = f"re-capturing {frame.step}: {problem}"
                if (self.path / frame.file).is_file():
                    note += f" (the damaged file is kept as {self.quarantine(self.path / frame.file, damaged=True)})"
                notes.append(note)
                self._append({"kind": "void", "step": frame.step, "reason": problem})
        return notes

    def reverify_frames(self) -> list[str]:
        """Check every committed frame's size and sha256 against the journal; a missing or damaged
        frame is voided (journaled), so a resumed capture takes it again. Returns one note per
        voided frame, naming it and what was wrong."""
        notes = self._void_damaged(list(self.frames.values()), decode=False)
        if notes:
            self._write_manifest()
        return notes

    def frame_problem(self, frame: FrameRecord) -> str | None:
        """What is wrong with a committed frame's file (missing, wrong size, wrong sha256)."""
        problem = self._check_frame(frame, decode=False)
        return f"frame {problem}" if problem else None

    def file_problem(self, rel: str) -> str | None:
        """What is wrong with committed file ``rel`` (missing, wrong size, wrong sha256), or None
        when it matches the journal. A file the journal does not know is not checked."""
        frame = next((f for f in self.frames.values() if f.file == rel), None)
        if frame is not None:
            return self.frame_problem(frame)
        rec = self.files.get(rel)
        if rec is None:
            return None
        p = self.path / rel
        if not p.is_file():
            return f"{rel} is missing"
        if "bytes" in rec and p.stat().st_size != rec["bytes"]:
            return f"{rel} has {p.stat().st_size} bytes, the journal says {rec['bytes']}"
        if sha256_file(p) != rec["sha256"]:
            return f"{rel} does not match its sha256 in the journal"
        return None

    def rebuild_command(self, rel: str) -> str:
        """The command that rebuilds committed file ``rel``."""
        for prefix, command in REBUILD.items():
            if rel.startswith(prefix):
                return command.format(name=self.name)
        return f"rig session verify --session {self.name}"

    def check_inputs(self, rels: Iterable[str]) -> None:
        """Raise SessionError naming the first damaged committed file among ``rels`` and the
        command that rebuilds it (see :meth:`file_problem`)."""
        for rel in rels:
            problem = self.file_problem(rel)
            if problem:
                raise SessionError(
                    f"session {self.name}: {problem}; rebuild it with `{self.rebuild_command(rel)}`"
                )

    def _check_frame(self, frame: FrameRecord, *, decode: bool = True) -> str | None:
        p = self.path / frame.file
        if not p.is_file():
            return f"{frame.file} is missing"
        if p.stat().st_size != frame.bytes:
            return f"{frame.file} has {p.stat().st_size} bytes, the journal says {frame.bytes}"
        if sha256_file(p) != frame.sha256:
            return f"{frame.file} does not match its sha256"
        if decode:
            try:
                verify_frame_file(p)
            except SessionError as exc:
                return str(exc)
        return None

    # -------------------------------------------------------------------------- metadata
    def info(self) -> dict:
        """The parsed session.json."""
        try:
            return json.loads((self.path / "session.json").read_text("utf-8"))
        except (OSError, ValueError) as exc:
            raise SessionError(f"session {self.name}: session.json is unreadable ({exc})") from exc

    def update_info(self, **fields: object) -> None:
        """Merge fields into session.json (replaced atomically)."""
        info = self.info()
        info.update(fields)
        write_atomic(self.path / "session.json", json.dumps(info, indent=2).encode())

    # -------------------------------------------------------------------------- journal
    def _append(self, record: Mapping[str, object]) -> None:
        line = (json.dumps(dict(record), sort_keys=True) + "\n").encode()
        if self._journal_fd is None:
            self._journal_fd = os.open(self.journal_path, os.O_WRONLY | os.O_APPEND | os.O_CREAT)
        written = 0
        try:
            written = os.write(self._journal_fd, line)
            if written != len(line):
                raise OSError(errno.ENOSPC, "short write to the journal")
            os.fsync(self._journal_fd)
        except OSError as exc:
            if 0 < written < len(line):  # cut the torn line now (a reopen would cut it anyway)
                with contextlib.suppress(OSError):
                    size = os.fstat(self._journal_fd).st_size
                    os.ftruncate(self._journal_fd, size - written)
            raise disk_error("the journal", exc, self.name) from exc
        self._apply(record)

    def append_record(self, record: Mapping[str, object]) -> None:
        """Journal a record as it is (`rig session repair`: a record rebuilt from the manifest);
        the caller rewrites the manifest."""
        self._append(record)

    def _apply(self, record: Mapping[str, object]) -> None:
        rec = dict(record)
        self.records.append(rec)
        if rec["kind"] == "frame":
            self.frames[rec["step"]] = FrameRecord(
                rec["step"], rec["file"], rec["sha256"], rec["bytes"], rec
            )
        elif rec["kind"] == "void":
            self.frames.pop(rec["step"], None)
        elif rec["kind"] == "file":
            self.files[rec["file"]] = rec

    def _append_manifest(self, rel: str, sha: str) -> None:
        try:
            with open(self.manifest_path, "ab") as f:
                f.write(f"{sha}  {rel}\n".encode())
                f.flush()
                os.fsync(f.fileno())
        except OSError as exc:
            # the journal already holds the commit; the manifest is rebuilt from it on reopen
            raise disk_error("the manifest", exc, self.name) from exc

    # -------------------------------------------------------------------------- frames
    def is_committed(self, step_id: str) -> bool:
        return step_id in self.frames

    def incoming_path(self, step_id: str, suffix: str = ".dng") -> Path:
        """Where a camera writes the frame of ``step_id`` before it is committed."""
        self.incoming_dir.mkdir(exist_ok=True)
        return self.incoming_dir / f"{step_id}{suffix}"

    def commit_frame(self, step_id: str, src: Path, record: Mapping[str, object]) -> FrameRecord:
        """Verify ``src`` (in .incoming/), rename it to frames/<step_id><suffix>, journal it.

        ``record`` holds what the journal should say about the frame (exposure, state, timing).
        Raises SessionError (file kept out of the session) if it does not decode or a write fails.
        """
        src = Path(src)
        rel = f"frames/{step_id}{src.suffix.lower()}"
        try:
            if not src.is_file():
                raise SessionError(f"frame {step_id}: the camera produced no file at {src}")
            with open(src, "rb+") as f:
                os.fsync(f.fileno())
            verify_frame_file(src)
            sha = sha256_file(src)
            size = src.stat().st_size
            os.replace(src, self.path / rel)
            _fsync_dir(self.frames_dir)
        except OSError as exc:
            with contextlib.suppress(OSError):
                src.unlink()
            raise disk_error(f"frame {step_id}", exc, self.name) from exc
        except SessionError:
            with contextlib.suppress(OSError):
                src.unlink()
            raise
        entry = {**record, "kind": "frame", "step": step_id, "file": rel, "sha256": sha}
        entry["bytes"] = size
        entry["committed_at"] = time.time()
        self._append(entry)
        self._append_manifest(rel, sha)
        return self.frames[step_id]

    def _inside(self, rel: str) -> Path:
        path = (self.path / rel).resolve()
        if self.path.resolve() not in path.parents:
            raise SessionError(f"session {self.name}: {rel!r} would escape the session folder")
        return path

    def commit_file(self, rel: str, data: bytes, **record: object) -> None:
        """Write a non-frame file (e.g. ``calibration/camera.json``) atomically into the session
        and journal it (kind "file", with ``record``'s fields)."""
        path = self._inside(rel)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            write_atomic(path, data)
        except OSError as exc:
            raise disk_error(rel, exc, self.name) from exc
        self.record_file(rel, **record)

    def record_file(self, rel: str, **record: object) -> None:
        """Journal a file already written (atomically) at ``rel`` inside the session, e.g. by
        capture.exr.write_exr: fsync, sha256, journal record (kind "file"), manifest line."""
        path = self._inside(rel)
        if not path.is_file():
            raise SessionError(f"session {self.name}: cannot record {rel}: no such file")
        try:
            with open(path, "rb+") as f:
                os.fsync(f.fileno())
        except OSError as exc:
            raise disk_error(rel, exc, self.name) from exc
        sha = sha256_file(path)
        size = path.stat().st_size
        replaced = rel in self.files
        self._append({**record, "kind": "file", "file": rel, "sha256": sha, "bytes": size})
        if replaced:  # keep one line per file (`sha256sum -c` would fail on the old one)
            try:
                self._write_manifest()
            except OSError as exc:
                raise disk_error("the manifest", exc, self.name) from exc
        else:
            self._append_manifest(rel, sha)

    def frame_records(self) -> Iterator[FrameRecord]:
        """Committed frames in commit order."""
        return iter(self.frames.values())

    # -------------------------------------------------------------------------- checks
    def verify(self, *, decode: bool = True) -> VerifyReport:
        """Check session.json (parses, the schema), every committed file against the journal and
        the manifest (and decode frames), and the frames on disk against the journal."""
        problems = info_problems(self.path / "session.json")
        repair = f"`rig session repair --session {self.name}`"
        if not self.journal_path.exists() and (
            read_manifest(self.manifest_path) or self._frames_on_disk()
        ):
            problems.append(f"journal.jsonl is missing ({repair} rebuilds it)")
        for frame in self.frames.values():
            problem = self._check_frame(frame, decode=decode)
            if problem:
                problems.append(
                    f"{problem} (`{self.rebuild_command(frame.file)}` captures it again)"
                )
        for rel, rec in self.files.items():
            p = self.path / rel
            if not p.is_file():
                problems.append(f"{rel} is missing")
            elif sha256_file(p) != rec["sha256"]:
                problems.append(f"{rel} does not match its sha256")
            else:
                continue
            problems[-1] += f" (rebuild it with `{self.rebuild_command(rel)}`)"
        manifest = read_manifest(self.manifest_path)
        expected = self._committed_paths()
        for rel, sha in expected.items():
            if manifest.get(rel) != sha:
                problems.append(f"manifest: {rel} is missing or has another sha256")
        gaps = set(self.journal_gaps())
        for rel in sorted(set(manifest) - set(expected)):
            if rel in gaps:
                problems.append(
                    f"manifest: {rel} is listed but the journal has no record of it "
                    f"(the journal lost lines: {repair} rebuilds them)"
                )
            else:
                problems.append(f"manifest: {rel} is listed but not committed")
        committed = {Path(f.file).name for f in self.frames.values()}
        for p in self._frames_on_disk():
            if p.name not in committed:
                problems.append(
                    f"frames/{p.name} is on disk but not committed ({repair} restores it)"
                )
        notes = []
        if self.quarantine_dir.is_dir():
            kept = sorted(p.name for p in self.quarantine_dir.iterdir())
            if kept:
                notes.append(
                    f"{len(kept)} files kept aside in {QUARANTINE} ({', '.join(kept[:3])}"
                    f"{', ...' if len(kept) > 3 else ''}); {repair} restores those it can"
                )
        return VerifyReport(
            self.name, len(self.frames), len(self.files), tuple(problems), tuple(notes)
        )

    def _frames_on_disk(self) -> list[Path]:
        if not self.frames_dir.is_dir():
            return []
        return sorted(p for p in self.frames_dir.iterdir() if not p.name.startswith("."))

    # -------------------------------------------------------------------------- closing
    def close(self) -> None:
        if self._journal_fd is not None:
            os.close(self._journal_fd)
            self._journal_fd = None
        if self._lock_fd >= 0:
            os.close(self._lock_fd)  # releases the flock
            self._lock_fd = -1

    def __enter__(self) -> Session:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


_HELD: dict[str, int] = {}  # session folders this process holds through `hold_session`
_HELD_FD = -2  # a Session opened inside `hold_session`: the holder releases the lock


@contextlib.contextmanager
def hold_session(sessions_dir: str | Path, name: str, purpose: str) -> Iterator[Path]:
    """Lock session ``name`` for the whole of a command that writes it in several steps
    (`rig run`, reconstruct, report); `open_session` calls inside take the held lock. The
    session folder is made if missing (a new session); yields its path. SessionError when
    another process holds it (naming it) or the name escapes the sessions folder."""
    path = session_path(sessions_dir, name)
    key = str(path)
    if key in _HELD:  # already held by this command
        yield path
        return
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise disk_error("the session folder", exc, name) from exc
    fd = _lock(path, name, purpose)
    _HELD[key] = fd
    try:
        yield path
    finally:
        del _HELD[key]
        os.close(fd)


def _lock(path: Path, name: str, purpose: str) -> int:
    fd = os.open(path / ".lock", os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        try:
            holder = os.read(fd, 64).decode(errors="replace").strip() or "another process"
        finally:
            os.close(fd)
        raise SessionError(
            f"session {name} is in use by {holder}; `{purpose}` cannot run on it at the same "
            "time (wait for that to finish, or pick another --session)"
        ) from None
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"pid {os.getpid()} ({purpose})\n".encode(), 0)
    return fd


def open_session(
    sessions_dir: str | Path,
    name: str,
    *,
    create: bool = False,
    info: Mapping[str, object] | None = None,
    readonly: bool = False,
    purpose: str = "rig",
    recover: bool = True,
) -> Session:
    """Open (and lock) the session ``name`` under ``sessions_dir``.

    ``create``: make it if it does not exist, recording ``info`` (plan, config, ...) in
    session.json. An existing session is resumed: stray and in-flight files are removed, the last
    committed frames re-verified and the manifest rebuilt. Raises SessionError if the name escapes
    the folder, the session is locked by another process or does not exist (``create=False``).
    ``readonly``: no lock, no recovery, nothing written (for show / verify while a capture runs).
    ``purpose``: the command opening it (``rig process``), named in the lock and its message.
    ``recover=False``: lock and load only, no clean-up and no journal check (`rig session repair`).
    """
    path = session_path(sessions_dir, name)
    exists = (path / "session.json").is_file()
    if not exists and ((path / "journal.jsonl").exists() or any((path / "frames").glob("*"))):
        raise SessionError(
            f"session {name}: {path} holds a journal or frames but no session.json (the plan "
            "the frames were taken with); nothing was changed: restore session.json from a copy "
            "of the session"
        )
    if not exists and not create:
        raise SessionError(f"session {name}: no such session in {path.parent}")
    if readonly:
        session = Session(path, -1)
        session._load(repair=False)
        return session
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise disk_error("the session folder", exc, name) from exc
    fd = _HELD_FD if str(path) in _HELD else _lock(path, name, purpose)
    session = Session(path, fd)
    try:
        for sub in ("frames", "calibration", "reconstruct"):
            (path / sub).mkdir(exist_ok=True)
        if not (path / "session.json").is_file():
            doc = {"format": FORMAT, "name": name, "created": time.time(), **(info or {})}
            write_atomic(path / "session.json", json.dumps(doc, indent=2).encode())
        else:
            fmt = session.info().get("format")
            if fmt != FORMAT:
                raise SessionError(f"session {name}: format {fmt!r} is not {FORMAT!r}")
        session._load(repair=True)
        if recover:
            session.recovery_notes = session._recover()
    except OSError as exc:
        session.close()
        raise disk_error("the session", exc, name) from exc
    except BaseException:
        session.close()
        raise
    return session


def list_sessions(sessions_dir: str | Path) -> list[dict]:
    """Sessions under ``sessions_dir`` (read-only, no lock): name, frames committed, planned
    frames, plan name, created (epoch s), state."""
    root = Path(sessions_dir)
    out = []
    for p in sorted(root.iterdir()) if root.is_dir() else []:
        if not (p / "session.json").is_file():
            continue
        try:
            with open_session(root, p.name, readonly=True) as s:
                info = s.info()
                frames = len(s.frames)
        except SessionError:
            out.append({"name": p.name, "frames": None, "state": "unreadable"})
            continue
        out.append(
            {
                "name": p.name,
                "frames": frames,
                "planned": info.get("planned_frames"),
                "plan": info.get("plan_name"),
                "created": info.get("created"),
                "state": info.get("state", "?"),
            }
        )
    return out


def frames_by_group(records: Iterable[FrameRecord]) -> dict[str, list[FrameRecord]]:
    """Committed frames grouped by their exposure group (bracket), in commit order."""
    groups: dict[str, list[FrameRecord]] = {}
    for rec in records:
        groups.setdefault(str(rec.record.get("group", rec.step)), []).append(rec)
    return groups


__all__ = [
    "FORMAT",
    "FrameRecord",
    "Session",
    "VerifyReport",
    "frames_by_group",
    "hold_session",
    "info_problems",
    "list_sessions",
    "open_session",
    "read_journal",
    "read_manifest",
    "session_path",
    "sha256_file",
    "verify_frame_file",
    "write_atomic",
]
