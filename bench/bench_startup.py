"""Start-up of the `rig` command (issue 21): what a command costs before it does its work.

Each row runs ``python ...`` as a new process from the repository root (this tree first on the
path), --repeat times, and prints the median wall time and the peak resident memory
(``/usr/bin/time -f %M``): the bare interpreter, ``import numpy``, ``rig --help`` and
``rig CMD --help`` of every command ``rig --help`` lists. With ``--before DIR`` (another
tree, e.g. ``git archive`` of an older commit) every row is measured for that tree too, the two
interleaved, in the same run. The last table is ``rig render`` of a 1024 x 1024 normal map (a
sphere filling the frame, 823,592 object pixels) under a 64 x 128 `sunny` map with a fitted
BRDF: as a new process, and in one process that calls `rig.cli.main` 1 + --repeat times (the
first call pays the imports and the loading of the compiled loops; the later calls are the
render in process). Target: the new process within 1.3x of the one in process.

    python bench/bench_startup.py [--repeat 5] [--size 1024] [--before DIR] [--no-render]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from _machine import load, machine

from capture.exr import write_exr
from reconstruct.brdf import CookTorrance
from reconstruct.brdffile import save_brdf
from reconstruct.fit import fit_brdf
from reconstruct.render import render, render_sphere_normals
from rig.cli import build_parser
from sim.environments import make_environment

ROOT = Path(__file__).resolve().parents[1]
GGX = CookTorrance(0.0, (0.95, 0.7, 0.4), 0.2, "none")


IN_PROCESS = """
import contextlib, io, json, sys, time
from rig.cli import main
times = []
for _ in range(int(sys.argv[1])):
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()):
        main(sys.argv[2:])
    times.append(time.perf_counter() - t0)
print(json.dumps(times))
"""


def run(argv: list[str], tree: Path = ROOT) -> tuple[float, int, str]:
    """(wall s, peak RSS MiB, stdout) of one new process ``python argv...`` run from ``tree``
    with ``tree`` first on the path."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    cmd = ["/usr/bin/time", "-f", "%M", sys.executable, *argv]
    t0 = time.perf_counter()
    done = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True, check=True)
    wall = time.perf_counter() - t0
    return wall, int(done.stderr.strip().splitlines()[-1]) // 1024, done.stdout


def median_runs(argv: list[str], trees: list[Path], repeat: int) -> list[tuple[float, int]]:
    """Per tree (median wall, max RSS) of ``repeat`` new processes, the trees interleaved."""
    runs: list[list] = [[] for _ in trees]
    for _ in range(repeat):
        for k, tree in enumerate(trees):
            runs[k].append(run(argv, tree))
    return [(statistics.median(r[0] for r in rs), max(r[1] for r in rs)) for rs in runs]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--size", type=int, default=1024)
    ap.add_argument("--no-render", action="store_true", help="the --help rows only")
    ap.add_argument("--before", type=Path, metavar="DIR",
                    help="another tree of rig (e.g. `git archive` of an older commit): every row "
                    "for it too, interleaved with this tree's, in the same run")  # fmt: skip
    args = ap.parse_args(argv)
    trees = [ROOT] + ([args.before.resolve()] if args.before else [])
    names = ["this tree"] + (["before"] if args.before else [])
    print(f"machine: {machine()}; {load()}")
    print(f"median of {args.repeat} new processes each; trees: " +
          ", ".join(f"{n} = {t}" for n, t in zip(names, trees, strict=True)) + "\n")  # fmt: skip
    head = " | ".join(f"{n}: wall (s) | {n}: RSS (MiB)" for n in reversed(names))
    print(f"| what | {head} |")
    print("|---|" + "---|---|" * len(trees))
    rows = [("interpreter", ["-c", "pass"]), ("import numpy", ["-c", "import numpy"]),
            ("rig --help", ["-m", "rig", "--help"])]  # fmt: skip
    commands = next(a.choices for a in build_parser(None)._actions if a.dest == "command")
    rows += [(f"rig {c} --help", ["-m", "rig", c, "--help"]) for c in commands]
    for name, cmd in rows:
        got = median_runs(cmd, trees, args.repeat)
        cells = " | ".join(f"{w:.3f} | {m}" for w, m in reversed(got))
        print(f"| {name} | {cells} |", flush=True)
    if args.no_render:
        print(f"\n{load()}")
        return 0
    env = make_environment("sunny", 64)
    normals = render_sphere_normals(args.size)
    small = render_sphere_normals(96)
    fitted = fit_brdf(render(GGX, small, env), small, env, lam="1e-4max")
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        write_exr(d / "normals.exr", normals)
        write_exr(d / "env.exr", np.asarray(env.radiance, np.float32))
        save_brdf(d / "fitted.npz", fitted)
        cmd = ["render", "--brdf", str(d / "fitted.npz"), "--normals", str(d / "normals.exr"),
               "--env", str(d / "env.exr"), "--out", str(d / "out.exr"), "--progress", "none"]  # fmt: skip
        for tree in trees:  # fills each tree's compiled-loop cache (numba, __pycache__)
            run(["-m", "rig", *cmd], tree)
        new = median_runs(["-m", "rig", *cmd], trees, args.repeat)
        inproc = [json.loads(run(["-c", IN_PROCESS, str(1 + args.repeat), *cmd], t)[2])
                  for t in trees]  # fmt: skip
        imp = median_runs(["-c", "import rig.pipeline.render"], trees, args.repeat)
    pixels = f"{args.size}x{args.size}"
    later = [statistics.median(t[1:]) for t in inproc]
    print(
        f"\n| rig render {pixels} | " + " | ".join(f"{n}: wall (s)" for n in reversed(names)) + " |"
    )
    print("|---|" + "---|" * len(trees))
    for what, vals in (("new process, `python -m rig render ...`", [w for w, _ in new]),
                       ("in process, first call (imports, compiled loops loaded)", [t[0] for t in inproc]),
                       ("in process (rig.cli.main), later calls: median", later),
                       ("`import rig.pipeline.render`, new process", [w for w, _ in imp]),
                       ("new process / in process", [w / t for (w, _), t in zip(new, later, strict=True)])):  # fmt: skip
        print(f"| {what} | " + " | ".join(f"{v:.3f}" for v in reversed(vals)) + " |")
    print(
        "\nnew process peak RSS (MiB): "
        + ", ".join(f"{n} {m}" for n, (_, m) in zip(names, new, strict=True))
    )
    print(f"target: new process <= 1.3x in process; {load()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
