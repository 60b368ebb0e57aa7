"""Start-up of the `rig` command (issue 21): what a command costs before it does its work.

Each row runs ``python -m rig ...`` as a new process from the repository root (this tree first
on the path), --repeat times, and prints the median wall time and the peak resident memory
(``/usr/bin/time -f %M``); beside them the bare interpreter and ``import numpy``, the floor every
command that builds a numeric option (``--basis``) stands on. The last rows are ``rig render``
of a 1024 x 1024 normal map (a sphere filling the frame, 823,592 object pixels) under a 64 x 128
`sunny` map with a fitted BRDF: as a new process, and the same call of `rig.cli.main` in this
process once it has rendered once (imports done, compiled loops cached). Target: the new process
within 1.3x of the one in process.

    python bench/bench_startup.py [--repeat 5] [--size 1024]
"""

from __future__ import annotations

import argparse
import contextlib
import io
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
from rig.cli import main as rig_main
from sim.environments import make_environment

ROOT = Path(__file__).resolve().parents[1]
GGX = CookTorrance(0.0, (0.95, 0.7, 0.4), 0.2, "none")


def run(argv: list[str]) -> tuple[float, int]:
    """(wall s, peak RSS MiB) of one new process ``python argv...`` from the repository root."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    cmd = ["/usr/bin/time", "-f", "%M", sys.executable, *argv]
    t0 = time.perf_counter()
    done = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, check=True)
    wall = time.perf_counter() - t0
    return wall, int(done.stderr.strip().splitlines()[-1]) // 1024


def median_run(argv: list[str], repeat: int) -> tuple[float, int]:
    runs = [run(argv) for _ in range(repeat)]
    return statistics.median(r[0] for r in runs), max(r[1] for r in runs)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--size", type=int, default=1024)
    ap.add_argument("--no-render", action="store_true", help="the --help rows only")
    args = ap.parse_args(argv)
    print(f"machine: {machine()}; {load()}")
    print(f"median of {args.repeat} new processes each\n")
    print("| what | command | wall (s) | peak RSS (MiB) |")
    print("|---|---|---|---|")
    rows = [
        ("interpreter", ["-c", "pass"]),
        ("import numpy", ["-c", "import numpy"]),
        ("rig --help", ["-m", "rig", "--help"]),
        ("rig reconstruct --help", ["-m", "rig", "reconstruct", "--help"]),
        ("rig render --help", ["-m", "rig", "render", "--help"]),
        ("rig capture --help", ["-m", "rig", "capture", "--help"]),
        ("rig devices --help", ["-m", "rig", "devices", "--help"]),
        ("rig report --help", ["-m", "rig", "report", "--help"]),
    ]
    for name, cmd in rows:
        wall, rss = median_run(cmd, args.repeat)
        print(f"| {name} | `python {' '.join(cmd)}` | {wall:.3f} | {rss} |")
    if args.no_render:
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
        with contextlib.redirect_stdout(io.StringIO()):
            t0 = time.perf_counter()
            rig_main(cmd)  # warm: this process's imports and the compiled loops' cache
            t_first = time.perf_counter() - t0
            inproc = []
            for _ in range(args.repeat):
                t0 = time.perf_counter()
                rig_main(cmd)
                inproc.append(time.perf_counter() - t0)
        wall, rss = median_run(["-m", "rig", *cmd], args.repeat)
    t_in = statistics.median(inproc)
    pixels = f"{args.size}x{args.size}"
    print(f"| rig render {pixels}, new process | `python -m rig render ...` | {wall:.3f} | {rss} |")
    print(
        f"| rig render {pixels}, in process, first call (modules imported) | - | {t_first:.3f} | - |"
    )
    print(f"| rig render {pixels}, in process (rig.cli.main), later calls | - | {t_in:.3f} | - |")
    imp, _ = median_run(["-c", "import rig.pipeline.render"], args.repeat)
    print(f"| import rig.pipeline.render, new process | - | {imp:.3f} | - |")
    print(f"\nnew process / in process: {wall / t_in:.2f}x (target <= 1.3x)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
