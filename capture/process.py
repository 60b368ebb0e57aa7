"""`rig process`: the HDR image of every exposure group of a session.

For each group (the frames of one exposure bracket, ``group`` in the journal: one plan step at one
turntable angle, one light pattern, one board view) the raw frames are decoded (capture.raw),
merged (capture.hdr, noise-optimal when the sensor's noise is known), converted to the output
colour space (capture.colour, from the DNG's ColorMatrix1 / AsShotNeutral) and written as

    processed/<group>.exr        float32 RGB, linear, in "white levels per second": X / t with
                                 X = (DN - black) / (white - black) of the camera (relative
                                 radiance; the same scale for every group of the session)
    processed/index.json         one entry per group: file, block, angle_deg, lights, board_view,
                                 environment, exposures_s, frames, saturated_pixels, space, method

Both are committed to the session (journal + manifest). The EXR header carries the same fields as
string attributes (``rig:`` prefix, JSON values). A group whose source frames have not changed
since it was last processed, and whose EXR still matches its journal record, is skipped; an
index that would not change is not rewritten.

What is read is checked first: every committed frame against its journal record (size and
sha256; a missing or damaged frame is refused, naming it and the command that recaptures it), and
every decoded frame for what a sensor cannot produce: no pixel above the black level (an all-black
frame), or more than ``MAX_IMPOSSIBLE_FRACTION`` of its pixels below the black level by more than
``NEGATIVE_SIGMAS`` read-noise deviations (negative radiance beyond noise).

The sensor noise model comes from session.json ``sensor`` (``gain_dn_per_e``, ``read_noise_dn``;
the simulated bench records it) or the caller; without it the merge falls back to ``exposure``
weights (optimal under shot noise alone) and says so.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections import deque
from collections.abc import Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import partial

import numpy as np

from capture.colour import SPACES, camera_to_rgb
from capture.exr import write_exr
from capture.hdr import WEIGHTINGS, NoiseModel, merge_exposures
from capture.raw import read_raw
from capture.session import Session, frames_by_group
from rig.errors import ConfigError, InputError
from rig.progress import progress_bar

UNITS = "camera white levels per second (relative radiance)"
# Gaussian read noise puts a pixel 6 deviations below black with probability 1e-9; a real sensor's
# dead or stuck pixels are up to ~1e-4 of the array. More than that is not noise.
NEGATIVE_SIGMAS = 6.0
MAX_IMPOSSIBLE_FRACTION = 1e-4
UNKNOWN_READ_NOISE = 0.01  # of the white level, when the sensor's read noise is not recorded


@dataclass(frozen=True)
class ProcessReport:
    """What :func:`process_session` did: groups written, skipped (unchanged) and notes."""

    written: tuple[str, ...]
    skipped: tuple[str, ...]
    method: str
    space: str
    notes: tuple[str, ...]


def noise_from_info(info: Mapping[str, object]) -> tuple[float, float] | None:
    """(gain DN/e-, read noise DN) from session.json's ``sensor`` table, if recorded."""
    sensor = info.get("sensor")
    if not isinstance(sensor, Mapping):
        return None
    try:
        return float(sensor["gain_dn_per_e"]), float(sensor["read_noise_dn"])
    except (KeyError, TypeError, ValueError):
        return None


def process_session(
    session: Session,
    *,
    space: str = "ACEScg",
    method: str | None = None,
    demosaic: str = "bilinear",
    noise: tuple[float, float] | None = None,
    force: bool = False,
    progress: bool = True,
    workers: int | None = None,
) -> ProcessReport:
    """Write ``processed/<group>.exr`` for every exposure group of ``session`` (see module doc).

    ``noise``: (gain in DN per electron, read noise in DN), else from session.json; ``method``:
    an HDR weighting (default noise-optimal when the noise is known, else exposure);
    ``workers``: groups processed at once (default: one per core, at most 2; the outputs do not
    depend on it).
    """
    if space not in SPACES:
        raise ConfigError(f"colour space {space!r} is unknown; valid: {', '.join(SPACES)}")
    notes: list[str] = []
    noise = noise or noise_from_info(session.info())
    if method is None:
        method = "noise-optimal" if noise else "exposure"
        if noise is None:
            notes.append(
                "the sensor noise is not recorded in session.json: merged with 'exposure' "
                "weights instead of noise-optimal ones"
            )
    if method not in WEIGHTINGS:
        raise ConfigError(f"HDR method {method!r} is unknown; valid: {', '.join(WEIGHTINGS)}")
    groups = frames_by_group(session.frame_records())
    if not groups:
        raise InputError(f"session {session.name}: no committed frames to process")
    workers = _workers(workers, sum(len(f) for f in groups.values()))
    with ThreadPoolExecutor(max_workers=workers) as pool:  # sha256 releases the GIL
        for frame, problem in zip(
            session.frames.values(),
            pool.map(session.frame_problem, session.frames.values()),
            strict=True,
        ):
            if problem:
                raise InputError(
                    f"session {session.name}: {problem}, so it cannot be processed; "
                    f"`rig capture --session {session.name}` (with the flags the capture used) "
                    f"captures {frame.step} again, then rerun `rig process --session {session.name}`"
                )
    index_rel = "processed/index.json"
    index_path = session.path / index_rel
    index: dict[str, dict] = {}
    if index_rel in session.files and session.file_problem(index_rel) is None:
        index = json.loads(index_path.read_text("utf-8")).get("groups", {})
    elif index_rel in session.files:
        notes.append(f"{session.file_problem(index_rel)}: every group is processed again")
    written, skipped = [], []
    todo = []
    for group, frames in groups.items():
        rel = f"processed/{group}.exr"
        old = index.get(group)
        if (
            not force
            and old is not None
            and old.get("sources") == [f.sha256 for f in frames]
            and old.get("space") == space
            and old.get("method") == method
            and rel in session.files
        ):
            damaged = session.file_problem(rel)
            if damaged is None:
                skipped.append(group)
                continue
            notes.append(f"{damaged}: processed again")
        todo.append((group, frames))
    workers = _workers(workers, len(todo))
    job = partial(
        _process_group, root=session.path, space=space, method=method, demosaic=demosaic,
        noise=noise,
    )  # fmt: skip
    bar = progress_bar(
        mode=progress, total=len(groups), initial=len(skipped), desc=f"process {session.name}",
        unit="group",
    )  # fmt: skip
    # groups are independent: `workers` threads decode, merge and write them (numpy, OpenCV,
    # LibRaw and the EXR encoder release the GIL); this thread records each in plan order, so the
    # journal and index.json are the same whatever the number of workers
    with bar, ThreadPoolExecutor(max_workers=workers) as pool:
        pending: deque = deque()
        for item in todo:
            pending.append((item[0], pool.submit(job, *item)))
            if len(pending) > workers:
                _record(session, index, written, *pending.popleft())
                bar.update(1)
        while pending:
            _record(session, index, written, *pending.popleft())
            bar.update(1)
    doc = json.dumps({"units": UNITS, "groups": index}, indent=1, sort_keys=True).encode()
    unchanged = (
        index_rel in session.files
        and session.files[index_rel]["sha256"] == hashlib.sha256(doc).hexdigest()
        and session.file_problem(index_rel) is None
    )
    if not unchanged:  # a rewrite with the same bytes would still look like new work downstream
        session.commit_file(index_rel, doc, what="index")
    return ProcessReport(tuple(written), tuple(skipped), method, space, tuple(notes))


def _workers(workers: int | None, jobs: int) -> int:
    if workers is None:
        workers = min(2, os.cpu_count() or 1)
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ConfigError(f"process: workers={workers!r} is not allowed; expected an integer >= 1")
    return max(1, min(workers, jobs))


def check_frame_signal(rgb: np.ndarray, read_noise: float | None, name: str) -> None:
    """Refuse a decoded frame a sensor cannot produce (see the module docstring).

    ``rgb``: (H, W, 3) ``(DN - black) / (white - black)``; ``read_noise``: the read noise as a
    fraction of ``white - black`` (None: unknown, ``UNKNOWN_READ_NOISE`` is assumed).
    """
    n = rgb.size
    above = int(np.count_nonzero(rgb > 0))
    if above == 0:
        raise InputError(
            f"{name}: all-black frame: none of its {n} pixel values is above the black level "
            "(a sensor's read noise alone puts half of them above it); the lens cap was on or "
            "the camera returned an empty frame"
        )
    sigma = read_noise if read_noise else UNKNOWN_READ_NOISE
    below = int(np.count_nonzero(rgb < -NEGATIVE_SIGMAS * sigma))
    if below > MAX_IMPOSSIBLE_FRACTION * n:
        raise InputError(
            f"{name}: negative radiance beyond noise: {below} of {n} pixel values are more than "
            f"{NEGATIVE_SIGMAS:g} read-noise deviations ({NEGATIVE_SIGMAS * sigma:.3g} of the "
            f"white level) below black (at most {MAX_IMPOSSIBLE_FRACTION * n:.0f} allowed); "
            "the black level in the raw file is wrong or the frame is damaged"
        )


def _record(session: Session, index: dict, written: list, group: str, future) -> None:
    entry = future.result()
    session.record_file(entry["file"], group=group, what="hdr")
    index[group] = entry
    written.append(group)


def _process_group(group, frames, *, root, space, method, demosaic, noise) -> dict:
    """Decode, merge, convert and write one group's EXR; returns its index entry (not recorded)."""
    rel = f"processed/{group}.exr"
    images = [read_raw(root / f.file, method=demosaic) for f in frames]
    for im, f in zip(images, frames, strict=True):
        scale = im.white_level - max(im.black_level)
        try:
            check_frame_signal(
                im.rgb, noise[1] / scale if noise else None, f"frame {f.file} ({f.step})"
            )
        except InputError as exc:
            raise InputError(
                f"{exc}; delete {f.file} and rerun `rig capture --session {root.name}` (with the "
                "flags the capture used): it captures the frame again"
            ) from exc
    times = [
        img.exposure_s if img.exposure_s else float(f.record["exposure_s"])
        for img, f in zip(images, frames, strict=True)
    ]
    model = None
    if noise is not None:
        scale = images[0].white_level - max(images[0].black_level)
        model = NoiseModel(noise[0], noise[1], scale)
    hdr = merge_exposures(
        np.stack([im.rgb for im in images]),
        times,
        np.stack([im.saturated for im in images]),
        method=method,
        noise=model,
    )
    tags = images[0].tags
    del images
    if space != "camera":
        if tags is None or tags.color_matrix1 is None or tags.as_shot_neutral is None:
            raise InputError(
                f"{frames[0].file}: no ColorMatrix1/AsShotNeutral tags to convert to {space}; "
                "process with --space camera"
            )
        rgb = camera_to_rgb(hdr.radiance, tags.color_matrix1, tags.as_shot_neutral, space)
    else:
        rgb = hdr.radiance
    rec = frames[0].record
    entry = {
        "file": rel,
        "block": rec.get("block"),
        "angle_deg": rec.get("angle_deg"),
        "lights": rec.get("lights"),
        "board_view": rec.get("board_view"),
        "environment": rec.get("environment"),
        "exposures_s": list(hdr.exposures_s),
        "frames": [f.file for f in frames],
        "sources": [f.sha256 for f in frames],
        "saturated_pixels": int((~hdr.valid).sum()),
        "space": space,
        "method": method,
        "units": UNITS,
    }
    meta = {f"rig:{k}": json.dumps(v) for k, v in entry.items() if k != "sources"}
    write_exr(root / rel, rgb, meta)
    return entry


__all__ = [
    "MAX_IMPOSSIBLE_FRACTION",
    "NEGATIVE_SIGMAS",
    "UNITS",
    "ProcessReport",
    "check_frame_signal",
    "noise_from_info",
    "process_session",
]
