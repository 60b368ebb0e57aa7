"""Wall and CPU time of the main job's first two steps, `rig capture --sim` and `rig process`,
for several source trees side by side in one run (a baseline checkout beside the current one).

Each tree runs as fresh interpreters (``python -m rig ...`` with the tree first on PYTHONPATH, so
the same venv runs that tree's code) on the default plan into a temporary sessions folder; the
rounds alternate between trees so that a machine whose load changes treats them alike. CPU is the
children's user + system time (resource.getrusage), so it includes every thread. Also checks that
the trees made the same frames (same step ids) and that their HDR images agree. Run:

    git archive <baseline-commit> | tar -x -C /tmp/base
    python bench/bench_capture_pipeline.py --tree baseline=/tmp/base --tree current=. [--rounds 1]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _run(tree: Path, args: list[str]) -> tuple[float, float, str]:
    env = dict(os.environ, PYTHONPATH=str(tree))
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-m", "rig", *args], env=env, cwd=tree, capture_output=True, text=True
    )
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        raise SystemExit(f"{tree}: rig {' '.join(args)} failed:\n{done.stderr}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, done.stdout.strip().splitlines()[-1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tree", action="append", required=True, metavar="NAME=DIR")
    ap.add_argument("--rounds", type=int, default=1)
    args = ap.parse_args()
    trees = {}
    for spec in args.tree:
        name, _, path = spec.partition("=")
        trees[name] = Path(path).resolve()
    rows: dict[str, list[tuple[float, float, float, float]]] = {n: [] for n in trees}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            for name, tree in trees.items():
                sessions = Path(tmp) / f"{name}-{r}"
                common = ["--session", "s1", "--sessions-dir", str(sessions), "--no-progress"]
                cw, cc, cline = _run(tree, ["capture", "--sim", *common])
                pw, pc, pline = _run(tree, ["process", *common])
                rows[name].append((cw, cc, pw, pc))
                print(f"round {r} {name}: {cline}\n    {pline}", file=sys.stderr)
        # same frames, and HDR images that agree (the simulator's noise is seeded)
        import capture.exr as exr  # this tree's reader; the files are plain EXR

        first = next(iter(trees))
        ref = Path(tmp) / f"{first}-0" / "s1"
        ref_frames = sorted(p.name for p in (ref / "frames").iterdir())
        agree = []
        for name in trees:
            root = Path(tmp) / f"{name}-0" / "s1"
            frames = sorted(p.name for p in (root / "frames").iterdir())
            groups = json.loads((root / "processed" / "index.json").read_text())["groups"]
            diffs = []
            for entry in groups.values():
                a = exr.read_exr(root / entry["file"])
                b = exr.read_exr(ref / entry["file"])
                diffs.append(float(np.max(np.abs(a - b)) / max(float(np.max(np.abs(b))), 1e-30)))
            agree.append((name, frames == ref_frames, len(frames), len(groups), max(diffs)))
    print(f"{platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()}, "
          f"load average {os.getloadavg()[0]:.1f} at the end")  # fmt: skip
    print("| tree | capture wall s | capture CPU s | process wall s | process CPU s |")
    print("|---|---|---|---|---|")
    for name, rs in rows.items():
        m = np.median(np.array(rs), axis=0)
        print(f"| {name} | {m[0]:.1f} | {m[1]:.1f} | {m[2]:.1f} | {m[3]:.1f} |")
    print()
    print("| tree | same frames as the first tree | frames | HDR groups | max rel. difference |")
    print("|---|---|---|---|---|")
    for name, same, nf, ng, d in agree:
        print(f"| {name} | {same} | {nf} | {ng} | {d:.2e} |")


if __name__ == "__main__":
    main()
