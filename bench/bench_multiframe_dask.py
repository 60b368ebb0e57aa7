"""Issue 6, scale: the normal-equation accumulation on a Dask LocalCluster vs single process.

The same lazy turntable frames as bench_multiframe_memory.py (sphere under the ``studio``
environment turned per frame, default basis), accumulated (1) in this process by
`multiframe.accumulate`, (2) on a `distributed.LocalCluster` of 1 worker and (3) of 2 workers
(processes, one thread each, the frames loaded by the workers themselves), in one run. Reported:
wall time, frames/s and the largest relative difference of A^T A, A^T b, b^T b from the
single-process result (target: equal to 1e-10 relative; the same batches are summed along the
same tree, so it is expected to be exactly 0). Cluster start-up is timed separately.

Run: python bench/bench_multiframe_dask.py [--frames 64] [--size 48] [--env-height 16]
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_multiframe_memory import TurntableFrames

from reconstruct.bases import make_basis
from reconstruct.distributed import accumulate_dask, dask_client
from reconstruct.multiframe import accumulate


def rel_diff(a, b) -> float:
    return max(
        float(np.abs(x - y).max() / np.abs(y).max())
        for x, y in ((a.ata, b.ata), (a.atb, b.atb), (a.btb, b.btb))
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=64)
    ap.add_argument("--size", type=int, default=48)
    ap.add_argument("--env-height", type=int, default=16)
    ap.add_argument("--batch", type=int, default=4, help="frames per Dask task")
    args = ap.parse_args(argv)
    basis = make_basis("halfdiff")
    src = TurntableFrames(args.frames, args.size, args.env_height)
    t = time.perf_counter()
    ref = accumulate(src, basis, batch_size=args.batch)
    rows = [("single process", 0.0, time.perf_counter() - t, 0.0)]
    for workers in (1, 2):
        t0 = time.perf_counter()
        with dask_client(n_workers=workers) as client:
            client.wait_for_workers(workers)
            t1 = time.perf_counter()
            got = accumulate_dask(src, basis, client=client, batch_size=args.batch)
            t2 = time.perf_counter()
        rows.append(
            (f"Dask LocalCluster, {workers} worker(s)", t1 - t0, t2 - t1, rel_diff(got, ref))
        )
        print(f"  {workers} workers: {t2 - t1:.1f} s", file=sys.stderr)
    print(f"# issue 6 Dask: {platform.machine()}, {os.cpu_count()} cores, python "
          f"{platform.python_version()}, {datetime.now(UTC):%Y-%m-%d %H:%M} UTC, "
          f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', 'unset')}")  # fmt: skip
    print(f"# {args.frames} frames, sphere {args.size}x{args.size}, env {args.env_height}x"
          f"{2 * args.env_height}, basis halfdiff J={basis.n_functions}, {args.batch} frames/task")  # fmt: skip
    print("| run | cluster start (s) | accumulation (s) | frames/s | max relative difference |")
    print("|---|---|---|---|---|")
    for name, start, dt, diff in rows:
        print(f"| {name} | {start:.1f} | {dt:.1f} | {args.frames / dt:.1f} | {diff:.1e} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
