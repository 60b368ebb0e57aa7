"""`rig session repair`: rebuild a session's journal from what else the session holds.

The journal says what is committed, but it is never the only record of what exists (see
capture.session). When it is missing, cut short or has a corrupted line, `repair_session`
rebuilds it from:

- the manifest (``<sha256>  <path>`` of every committed file): a listed file whose bytes still
  match is committed again; one that is missing or changed is reported lost (a changed one is
  kept in the quarantine) and captured again by the next `rig capture`;
- the plan in session.json: a frame's journal record is the plan step its name (the step id)
  names (group, block, angle, lights, exposure asked), with the exposure time from the frame's
  own metadata (the DNG ExposureTime tag); an imported image set's frames from the import's
  provenance in session.json;
- frames on disk that no record names, and frames kept in ``frames/.quarantine/`` (never the
  ``~damaged`` ones): committed when they decode and their step is in the plan and not taken yet.

A corrupted journal is kept beside the new one as ``journal.jsonl.damaged-<time>``; no file is
deleted. A rebuilt record says ``"rebuilt": "rig session repair"``.
"""

from __future__ import annotations

import json
import os
import re
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from capture.plan import plan_from_toml
from capture.raw import read_dng_tags
from capture.session import (
    DAMAGED_TAG,
    Session,
    info_problems,
    open_session,
    read_manifest,
    session_path,
    sha256_file,
    verify_frame_file,
    write_atomic,
)
from rig.errors import RigError, SessionError

REBUILT = "rig session repair"
_IMPORT_STEP = re.compile(r"^import-a0-led(\d+)$")


@dataclass
class RepairReport:
    """What `repair_session` did: records rebuilt from the manifest (frames, other files),
    frames restored from the quarantine or frames/, and what could not be rebuilt."""

    session: Path
    frames_rebuilt: int = 0
    files_rebuilt: int = 0
    restored: int = 0
    journal_lines_dropped: int = 0
    lost: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    @property
    def changed(self) -> bool:
        return bool(
            self.frames_rebuilt + self.files_rebuilt + self.restored + self.journal_lines_dropped
        )


def _tidy_journal(path: Path, report: RepairReport) -> None:
    """Keep the journal lines that are records; the old file is kept when any line is dropped."""
    journal = path / "journal.jsonl"
    if not journal.is_file():
        return
    data = journal.read_bytes()
    good, bad = [], 0
    for line in data.split(b"\n"):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
            if not isinstance(rec, dict) or "kind" not in rec:
                raise ValueError
        except ValueError:
            bad += 1
            continue
        good.append(line + b"\n")
    if (bad == 0 and data.endswith(b"\n")) or not data:
        return
    kept = path / f"journal.jsonl.damaged-{int(time.time())}"
    os.replace(journal, kept)
    write_atomic(journal, b"".join(good))
    report.journal_lines_dropped = bad
    report.notes.append(f"journal.jsonl had {bad} lines that are not records: kept as {kept.name}")


class _Records:
    """Journal records of frames rebuilt from the plan (or the import) and the file itself."""

    def __init__(self, info: dict):
        self.steps: dict[str, dict] = {}
        self.order: dict[str, int] = {}
        if info.get("plan_toml"):
            plan = plan_from_toml(str(info["plan_toml"]), where="session.json plan_toml")
            for k, step in enumerate(plan.exposures(int(info.get("channels") or 1))):
                rec = asdict(step)
                self.order[rec.pop("step_id")] = k
                self.steps[step.step_id] = rec
        imported = info.get("import") or {}
        self.sources = {sha: name for name, sha in (imported.get("files") or {}).items()}
        self.imported = bool(imported)

    def frame(self, step_id: str, path: Path) -> dict | None:
        """The record of frame ``path`` as step ``step_id``, or None when nothing names it."""
        if step_id in self.steps:
            rec = dict(self.steps[step_id])
            rec["exposure_asked_s"] = rec["exposure_s"]
            if path.suffix.lower() == ".dng":
                seconds = read_dng_tags(path).exposure_s
                if seconds:
                    rec["exposure_s"] = float(seconds)
            return rec
        m = _IMPORT_STEP.match(step_id)
        if self.imported and m:
            sha = sha256_file(path)
            rec = {"block": "import", "group": step_id, "angle_deg": 0.0,
                   "lights": f"led:{int(m.group(1))}", "source_sha256": sha}  # fmt: skip
            if sha in self.sources:
                rec["source_file"] = Path(self.sources[sha]).name
            return rec
        return None

    def rank(self, step_id: str) -> tuple[int, str]:
        m = _IMPORT_STEP.match(step_id)
        return (self.order.get(step_id, int(m.group(1)) if m else 1 << 30), step_id)


def _what(rel: str) -> dict:
    """The fields a file record carries, guessed from its path (commit_file callers' words)."""
    name = Path(rel).name
    if rel.startswith("processed/"):
        if name == "index.json":
            return {"what": "index"}
        if name.endswith("-valid.png"):
            return {"what": "valid-mask", "group": name[: -len("-valid.png")]}
        return {"what": "hdr", "group": Path(rel).stem}
    return {"what": Path(rel).stem}


def _commit_record(session: Session, rel: str, sha: str, fields: dict, kind: str) -> None:
    p = session.path / rel
    rec = {**fields, "kind": kind, "file": rel, "sha256": sha, "bytes": p.stat().st_size}
    if kind == "frame":
        rec["step"] = Path(rel).stem
        rec["committed_at"] = p.stat().st_mtime
    rec["rebuilt"] = REBUILT
    session.append_record(rec)


def repair_session(sessions_dir: str | Path, name: str) -> RepairReport:
    """Rebuild session ``name``'s journal (see the module docstring); SessionError when the
    session cannot be repaired (no sound session.json, locked), naming what to do."""
    path = session_path(sessions_dir, name)
    if not path.is_dir():
        raise SessionError(f"session {name}: no such session in {path.parent}")
    problems = info_problems(path / "session.json")
    if problems:
        raise SessionError(
            f"session {name}: {problems[0]}; repair rebuilds the journal from the plan that "
            "session.json records, so restore session.json first (from a backup or a copy of "
            "the session)"
        )
    report = RepairReport(path)
    info = json.loads((path / "session.json").read_text("utf-8"))
    try:
        records = _Records(info)
    except RigError as exc:
        raise SessionError(
            f"session {name}: the plan in session.json does not parse ({exc})"
        ) from exc
    _tidy_journal(path, report)
    session = open_session(sessions_dir, name, purpose="rig session repair", recover=False)
    with session:
        _rebuild(session, records, report)
    # a normal open now: the journal check passes, strays are kept aside, the manifest rebuilt
    with open_session(sessions_dir, name, purpose="rig session repair") as again:
        report.notes.extend(again.recovery_notes)
    return report


def _rebuild(session: Session, records: _Records, report: RepairReport) -> None:
    known = {str(r["file"]) for r in session.records if "file" in r}
    frames, files = [], []
    for rel, sha in read_manifest(session.manifest_path).items():
        if rel in known:
            continue
        p = session.path / rel
        if not p.is_file():
            report.lost.append(f"{rel} is missing")
            continue
        if sha256_file(p) != sha:
            kept = session.quarantine(p, damaged=True)
            report.lost.append(f"{rel} does not match its sha256 in the manifest (kept as {kept})")
            continue
        (frames if rel.startswith("frames/") else files).append((rel, sha))
    # frames on disk no record or manifest line names, then the quarantine (not the damaged)
    listed = {rel for rel, _ in frames} | {f.file for f in session.frames.values()}
    loose = [p for p in sorted(session.frames_dir.glob("*")) if p.is_file()]
    loose += sorted(session.quarantine_dir.glob("*")) if session.quarantine_dir.is_dir() else []
    for p in loose:
        rel = p.relative_to(session.path).as_posix()
        if rel in listed or p.name.startswith(".") or DAMAGED_TAG in p.name:
            continue
        step_id = p.stem.split("~", 1)[0]
        target = f"frames/{step_id}{p.suffix.lower()}"
        if step_id in session.frames or target in listed:
            continue  # taken again since: the copy stays where it is
        try:
            verify_frame_file(p)
        except SessionError as exc:
            report.notes.append(f"{rel} stays aside: {exc}")
            continue
        if records.frame(step_id, p) is None:
            report.notes.append(f"{rel} stays aside: no plan step is named {step_id}")
            continue
        if rel != target:
            os.replace(p, session.path / target)
        frames.append((target, sha256_file(session.path / target)))
        listed.add(target)
        report.restored += 1
    frames.sort(key=lambda item: records.rank(Path(item[0]).stem))
    for rel, sha in frames:
        step_id = Path(rel).stem
        try:
            verify_frame_file(session.path / rel)
            rec = records.frame(step_id, session.path / rel)
        except RigError as exc:
            rec, why = None, str(exc)
        else:
            why = f"no plan step is named {step_id}"
        if rec is None:
            kept = session.quarantine(session.path / rel)
            report.lost.append(f"{rel}: {why} (kept as {kept})")
            continue
        _commit_record(session, rel, sha, rec, "frame")
        report.frames_rebuilt += 1
    for rel, sha in files:
        _commit_record(session, rel, sha, _what(rel), "file")
        report.files_rebuilt += 1
    report.frames_rebuilt -= report.restored
    session.write_manifest()


__all__ = ["RepairReport", "repair_session"]
