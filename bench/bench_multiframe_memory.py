"""Issue 6, memory: peak memory and time per frame of the streamed normal equations.

A lazy source of frames (`FrameSource`: each frame is made when the accumulation asks for it,
as a session or a video would read it) feeds `reconstruct.multiframe.accumulate` with 1, 10,
100 and 1,000 frames. Each frame: a sphere of --size pixels (orthographic) under the ``studio``
environment turned by a different turntable angle (lighting from `Environment.rotated_y`), pixels
of a Lambertian closed form; the default basis. Peak memory is measured with tracemalloc (numpy
reports its buffers to it) around the accumulation alone, beside the bytes the stacked A would
need (what the stacked mode would hold).

Run: python bench/bench_multiframe_memory.py [--size 48] [--env-height 16] [--frames 1,10,100,1000]
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
import tracemalloc
from datetime import UTC, datetime

import numpy as np

from reconstruct.bases import make_basis
from reconstruct.multiframe import Frame, accumulate, stacked_bytes
from reconstruct.render import render_sphere_normals
from sim.environments import make_environment


class TurntableFrames:
    """n frames of a Lambertian sphere under an environment turned 360/n deg per frame."""

    def __init__(self, n: int, size: int, env_height: int, albedo=(0.6, 0.5, 0.4)):
        self.n, self.size, self.env_height, self.albedo = n, size, env_height, albedo
        self._env = None
        self._normals = None

    def __len__(self) -> int:
        return self.n

    def __getstate__(self):
        return {k: v for k, v in self.__dict__.items() if not k.startswith("_")}

    def __setstate__(self, state):
        self.__dict__.update(state, _env=None, _normals=None)

    def load(self, i: int) -> Frame:
        if self._env is None:
            self._env = make_environment("studio", self.env_height)
            nm = render_sphere_normals(self.size)
            self._normals = nm[np.linalg.norm(nm, axis=2) > 0.5]
        env = self._env.rotated_y(2 * np.pi * i / max(self.n, 1))
        cos = np.clip(self._normals @ env.directions.T, 0.0, None)  # (P, D)
        pixels = (cos @ env.weighted) * (np.asarray(self.albedo) / np.pi)
        return Frame(pixels, self._normals, env, name=f"angle {i}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=48)
    ap.add_argument("--env-height", type=int, default=16)
    ap.add_argument("--frames", default="1,10,100,1000")
    args = ap.parse_args(argv)
    basis = make_basis("halfdiff")
    counts = [int(c) for c in args.frames.split(",")]
    # warm-up: numba loads (or compiles) the compiled loops on first use; not part of a frame
    accumulate(TurntableFrames(1, args.size, args.env_height), basis)
    rows = []
    for n in counts:
        src = TurntableFrames(n, args.size, args.env_height)
        src.load(0)  # build the shared environment and normals outside the measurement
        tracemalloc.start()
        t = time.perf_counter()
        ne = accumulate(src, basis)
        dt = time.perf_counter() - t
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        need = stacked_bytes(ne.n_rows, basis.n_functions, ne.n_channels, np.float64)
        rows.append((n, ne.n_rows, peak, need, dt, dt / n))
        print(f"  {n} frames: peak {peak / 2**20:.1f} MiB, {dt / n * 1e3:.1f} ms/frame",
              file=sys.stderr)  # fmt: skip
    print(f"# issue 6 memory: {platform.machine()}, {os.cpu_count()} cores, python "
          f"{platform.python_version()}, {datetime.now(UTC):%Y-%m-%d %H:%M} UTC, "
          f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', 'unset')}")  # fmt: skip
    print(f"# sphere {args.size}x{args.size}, env {args.env_height}x{2 * args.env_height}, "
          f"basis halfdiff J={basis.n_functions}, batches of 8 frames")  # fmt: skip
    print("| frames | rows | streamed peak (MiB) | stacked A would need (MiB) | total (s) | per frame (ms) |")  # fmt: skip
    print("|---|---|---|---|---|---|")
    for n, r, peak, need, dt, per in rows:
        print(f"| {n:,} | {r:,} | {peak / 2**20:.2f} | {need / 2**20:,.1f} | {dt:.2f} | {per * 1e3:.1f} |")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
