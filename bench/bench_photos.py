"""Issue 24: real-photograph conditions on the simulated image sets (`rig sim imageset`).

For each set (shape x encoding): `rig session import` (normals by Lambertian photometric
stereo of the file's lights, per-frame masks), then

* normals: median angular error against truth/ of the import's Lambertian photometric stereo
  and of `rig calibrate normals --refine` (shape and material together);
* `rig validate --holdout 1 --materials 2` (every fold's normals from its training frames
  only), three ways (issue 24, honest folds):
  - ``file``: the Lambertian session, ``--lights given``: the file's lights as they are;
  - ``before``: the refined session, ``--lights given``: its lights.json holds the intensities
    and directions `rig calibrate normals --refine` estimated from all frames, so a held-out
    light's calibration saw its frame;
  - ``after``: the refined session, ``--lights calibrate``: every fold refines the normals and
    the training lights from its training frames only (starting from the file's lights), and
    calibrates each held-out light on the calibration pixels of its own frame (checkerboard of
    8 px blocks) with each model's own prediction, scoring the other pixels only;
  the best fitted model's median held-out relative RMSE over that of `lambertian_ps`
  (photometric stereo of the training lights, the same lights).

``--speed``: `rig validate --materials 2` wall time on 12 images of 612x512 (the issue's size).

    PYTHONPATH=$PWD python bench/bench_photos.py [--quick] [--all] [--sets 1,2] [--pixels N]
    PYTHONPATH=$PWD python bench/bench_photos.py --speed
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from capture.exr import read_exr
from rig.cli import main

SETS = [("crater", "linear16"), ("crater", "linear8"), ("crater", "srgb8"), ("sphere", "linear8")]
#: sets of the default run (``--all``: every one of `SETS`)
DEFAULT_SETS = 2


def _run(argv: list[str]) -> float:
    t = time.perf_counter()
    code = main(argv)
    if code != 0:
        raise SystemExit(f"{' '.join(argv)} exited {code}")
    return time.perf_counter() - t


def _angles(root: Path, name: str, truth: np.ndarray) -> float:
    est = read_exr(root / f"calibration/{name}")
    m = np.linalg.norm(truth, axis=2) > 0.5
    a, b = est[m], truth[m]
    c = np.linalg.norm(np.cross(a, b), axis=1)
    return float(np.median(np.degrees(np.arctan2(c, np.sum(a * b, axis=1)))))


def _validate(sessions: Path, name: str, extra: list[str]) -> tuple[dict, float]:
    dt = _run(["validate", "--session", name, "--sessions-dir", str(sessions), "--holdout", "1",
               "--materials", "2", "--no-progress", *extra])  # fmt: skip
    doc = json.loads((sessions / name / "reconstruct/validate.json").read_text())
    return {m: r["median"] for m, r in doc["models"].items()}, dt


def one_set(work: Path, shape: str, encoding: str, size: str, max_folds: int,
            pixels: int | None = None) -> dict:  # fmt: skip
    out = work / f"{shape}-{encoding}"
    sessions = work / "sessions"
    _run(["sim", "imageset", "--out", str(out), "--shape", shape, "--encoding", encoding,
          "--size", size])  # fmt: skip
    name = f"{shape}-{encoding}"
    response = "srgb" if encoding.startswith("srgb") else "linear"  # as the set was written
    _run(["session", "import", str(out), "--session", name, "--sessions-dir", str(sessions),
          "--no-progress", "--response", response])  # fmt: skip
    truth = read_exr(out / "truth/normals.exr")
    row = {"set": f"{shape} {encoding} {size}", "ps_deg": _angles(sessions / name, "normals.exr",
                                                                   truth)}  # fmt: skip
    folds = ["--max-folds", str(max_folds), *(["--pixels", str(pixels)] if pixels else [])]
    row["file"], row["file_s"] = _validate(sessions, name, [*folds, "--lights", "given"])
    refined = name + "-refined"
    shutil.copytree(sessions / name, sessions / refined)
    row["refine_s"] = _run(["calibrate", "normals", "--session", refined, "--sessions-dir",
                            str(sessions), "--refine"])  # fmt: skip
    row["refined_deg"] = _angles(sessions / refined, "normals.exr", truth)
    row["before"], row["before_s"] = _validate(sessions, refined, [*folds, "--lights", "given"])
    row["after"], row["after_s"] = _validate(sessions, refined, [*folds, "--lights", "calibrate"])
    return row


def _best(v: dict) -> tuple[str, float]:
    fitted = {m: e for m, e in v.items() if not m.startswith("lambertian")}
    m = min(fitted, key=fitted.get)
    return m, fitted[m]


def table(rows: list[dict]) -> str:
    lines = [
        "| set | Lambertian PS normals (deg) | refined (deg) | ratio | lights | off | albedo | "
        "materials:2 | lambertian_ps | best / lambertian_ps |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        for label, v in (("file, as given (PS normals per fold)", r["file"]),
                         ("before: refined from all frames (refined normals per fold)",
                          r["before"]),
                         ("after: honest, calibrated per fold (refined normals per fold)",
                          r["after"])):  # fmt: skip
            m, e = _best(v)
            lines.append(
                f"| {r['set']} | {r['ps_deg']:.2f} | {r['refined_deg']:.2f} | "
                f"{r['refined_deg'] / r['ps_deg']:.2f} | {label} | {v['off']:.2%} | "
                f"{v['albedo']:.2%} | {v['materials:2']:.2%} | {v['lambertian_ps']:.2%} | "
                f"{m} {e / v['lambertian_ps']:.2f} |"
            )
    return "\n".join(lines)


def speed(work: Path) -> str:
    out, sessions = work / "speed", work / "sessions"
    _run(["sim", "imageset", "--out", str(out), "--size", "612x512"])
    _run(["session", "import", str(out), "--session", "speed", "--sessions-dir", str(sessions),
          "--no-progress"])  # fmt: skip
    doc, dt = _validate(sessions, "speed", [])
    mode = json.loads((sessions / "speed/reconstruct/validate.json").read_text())["lights_mode"]
    return (f"rig validate --materials 2 on 12 images of 612x512 (default folds, --lights auto = "
            f"{mode}): {dt:.1f} s wall; best / lambertian_ps "
            f"{_best(doc)[1] / doc['lambertian_ps']:.2f}")  # fmt: skip


def cli() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="one set, 2 folds")
    ap.add_argument("--speed", action="store_true", help="the 612x512 timing only")
    ap.add_argument("--size", default="96x96", help="image size of the accuracy sets")
    ap.add_argument("--folds", type=int, default=4, help="validate --max-folds (default 4)")
    ap.add_argument("--all", action="store_true", help="every set (default: the first two)")
    ap.add_argument("--pixels", type=int, help="validate --pixels (default: validate's 2000)")
    ap.add_argument("--sets", help="comma-separated indices into SETS (e.g. 2,3)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        if args.speed:
            print(speed(work))
            return
        sets = SETS[:1] if args.quick else SETS if args.all else SETS[:DEFAULT_SETS]
        if args.sets:
            sets = [SETS[int(i)] for i in args.sets.split(",")]
        rows = []
        for s, e in sets:  # each set's rows as it finishes, then the whole table
            rows.append(
                one_set(work, s, e, args.size, 2 if args.quick else args.folds, args.pixels)
            )
            print("\n".join(table(rows[-1:]).splitlines()[-3:]), flush=True)
        print(table(rows))
        for r in rows:
            print(f"{r['set']}: refine {r['refine_s']:.1f} s, validate {r['file_s']:.1f} s (file), "
                  f"{r['before_s']:.1f} s (before), {r['after_s']:.1f} s (after)")  # fmt: skip


if __name__ == "__main__":
    cli()
