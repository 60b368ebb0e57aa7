"""Issue 24: refined normals against Lambertian photometric stereo on the simulated image sets.

For each set (shape x encoding, `rig sim imageset`): `rig session import` (normals by Lambertian
photometric stereo of the file's lights), then `rig calibrate normals --refine` on a copy, and
the median angular error of both normal maps against truth/normals.exr, with the refined
lights' errors against truth/ (mean direction error, largest relative intensity error after the
one global scale). ``--before``: the same with `calibrate.refine` as it was on main ``BEFORE``
(read from git, the CLI path unchanged), in the same run.

    PYTHONPATH=$PWD python bench/bench_refine.py [--before] [--sets sphere:linear8,...]
"""

from __future__ import annotations

import argparse
import importlib.util
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import capture.image_sets as image_sets
from calibrate.io import read_lights
from capture.exr import read_exr
from rig.cli import main

SETS = ("sphere:linear8", "sphere:srgb8", "crater:linear8", "crater:srgb8")
#: main before issue 24's sphere fix (the refinement of the photos session)
BEFORE = "c4552a2"


def _run(argv: list[str]) -> float:
    t = time.perf_counter()
    code = main(argv)
    if code != 0:
        raise SystemExit(f"{' '.join(argv)} exited {code}")
    return time.perf_counter() - t


def _median_deg(est: np.ndarray, truth: np.ndarray) -> float:
    m = np.linalg.norm(truth, axis=2) > 0.5
    a, b = est[m], truth[m]
    c = np.linalg.norm(np.cross(a, b), axis=1)
    return float(np.median(np.degrees(np.arctan2(c, np.sum(a * b, axis=1)))))


def _lights(session: Path, out: Path) -> tuple[float, float]:
    cal, _ = read_lights(session / "calibration/lights.json")
    true_d = np.loadtxt(out / "truth/light_directions.txt")
    true_e = np.loadtxt(out / "truth/light_intensities.txt").mean(axis=1)
    d = np.asarray(cal.directions, float)
    e = np.asarray(cal.irradiance, float).mean(axis=1)
    deg = np.degrees(np.arccos(np.clip(np.sum(d * true_d, axis=1), -1, 1)))
    rel = (e / true_e) / np.mean(e / true_e)  # one global scale is left (relative lights)
    return float(deg.mean()), float(np.max(np.abs(rel - 1)))


def _old_refine():
    """`refine_normals` of `BEFORE`'s calibrate/refine.py, loaded from git."""
    root = Path(__file__).resolve().parents[1]
    src = subprocess.run(["git", "show", f"{BEFORE}:calibrate/refine.py"], cwd=root, check=True,
                         capture_output=True, text=True).stdout  # fmt: skip
    path = Path(tempfile.mkdtemp()) / "refine_before.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("refine_before", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["refine_before"] = mod
    spec.loader.exec_module(mod)
    return mod.refine_normals


def one_set(work: Path, shape: str, encoding: str, size: str, versions: dict) -> list[dict]:
    out, sessions = work / f"{shape}-{encoding}", work / "sessions"
    _run(["sim", "imageset", "--out", str(out), "--shape", shape, "--encoding", encoding,
          "--size", size])  # fmt: skip
    name = f"{shape}-{encoding}"
    response = "srgb" if encoding.startswith("srgb") else "linear"  # as the set was written
    _run(["session", "import", str(out), "--session", name, "--sessions-dir", str(sessions),
          "--no-progress", "--response", response])  # fmt: skip
    truth = read_exr(out / "truth/normals.exr")
    ps = _median_deg(read_exr(sessions / name / "calibration/normals.exr"), truth)
    rows = []
    for label, refine in versions.items():
        copy = f"{name}-{label}"
        shutil.copytree(sessions / name, sessions / copy)
        image_sets.refine_normals = refine  # the CLI path unchanged, the refinement swapped
        dt = _run(["calibrate", "normals", "--session", copy, "--sessions-dir", str(sessions),
                   "--refine"])  # fmt: skip
        deg = _median_deg(read_exr(sessions / copy / "calibration/normals.exr"), truth)
        d_err, e_err = _lights(sessions / copy, out)
        rows.append({"set": f"{shape} {encoding} {size}", "version": label, "ps": ps,
                     "refined": deg, "dir": d_err, "int": e_err, "s": dt})  # fmt: skip
    return rows


def table(rows: list[dict]) -> str:
    lines = ["| set | refinement | Lambertian PS (deg) | refined (deg) | ratio | light dir. err "
             "(deg, mean) | intensity err (max) | refine (s) |",
             "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for r in rows:
        lines.append(f"| {r['set']} | {r['version']} | {r['ps']:.2f} | {r['refined']:.2f} | "
                     f"**{r['refined'] / r['ps']:.2f}** | {r['dir']:.2f} | {r['int']:.1%} | "
                     f"{r['s']:.0f} |")  # fmt: skip
    return "\n".join(lines)


def cli() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sets", default=",".join(SETS), help="shape:encoding,... (default: all)")
    ap.add_argument("--size", default="96x96", help="image size (default 96x96)")
    ap.add_argument("--before", action="store_true", help=f"also the refinement of {BEFORE}")
    args = ap.parse_args()
    versions = {"this": image_sets.refine_normals}
    if args.before:
        versions = {BEFORE: _old_refine(), **versions}
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for item in args.sets.split(","):
            shape, encoding = item.split(":")
            rows += one_set(Path(tmp), shape, encoding, args.size, versions)
    print(table(rows))


if __name__ == "__main__":
    cli()
