"""Issue 14: why a Dask worker was slower than one plain process, cause by cause, in one run.

The turntable frames of bench_multiframe_dask.py (lazy: workers load their own frames), the
default basis, accumulated (1) in this process with the compiled loop on one thread and on
every core, (2) on `reconstruct.distributed.dask_client` LocalClusters as before issue 14
(Dask's profiler on, workers' compiled loops left at one thread per core) and with each fix
alone and both (profiler off, ``RIG_NUM_THREADS`` = threads per worker), 1 and 2 workers,
(3) 2 workers started as on a cluster (``dask scheduler`` / ``dask worker --no-nanny``
subprocesses: no nanny), (4) frames loaded here and scattered (serialisation of the frames).
Every result is compared with the single-process accumulation (max relative difference).

    python bench/bench_dask_workers.py [--frames 256] [--size 48] [--env-height 16]
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np
from _machine import load, machine, peaks
from bench_multiframe_dask import rel_diff
from bench_multiframe_memory import TurntableFrames

from reconstruct.bases import make_basis
from reconstruct.distributed import accumulate_dask, dask_client
from reconstruct.multiframe import accumulate
from reconstruct.render import render_sphere_normals


@contextmanager
def threads_env(n: int | None):
    old = os.environ.get("RIG_NUM_THREADS")
    if n is None:
        os.environ.pop("RIG_NUM_THREADS", None)
    else:
        os.environ["RIG_NUM_THREADS"] = str(n)
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("RIG_NUM_THREADS", None)
        else:
            os.environ["RIG_NUM_THREADS"] = old


@contextmanager
def cli_cluster(workers: int):
    """``dask scheduler`` and ``dask worker --no-nanny`` processes on 127.0.0.1."""
    from distributed import Client

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    addr = f"tcp://127.0.0.1:{port}"
    dask = str(Path(sys.executable).with_name("dask"))
    path = os.pathsep.join([str(Path(__file__).resolve().parent), os.environ.get("PYTHONPATH", "")])
    env = dict(os.environ, RIG_NUM_THREADS="1", PYTHONPATH=path,
               DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED="False")  # fmt: skip
    procs = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", str(port),
                               "--no-dashboard"], env=env, stderr=subprocess.DEVNULL)]  # fmt: skip
    try:
        time.sleep(2.0)
        for _ in range(workers):
            procs.append(subprocess.Popen([dask, "worker", addr, "--no-nanny", "--nthreads", "1",
                                           "--host", "127.0.0.1", "--no-dashboard"], env=env,
                                          stderr=subprocess.DEVNULL))  # fmt: skip
        with Client(addr, timeout=30) as client:
            client.wait_for_workers(workers, timeout=60)
            yield client
    finally:
        for p in procs[::-1]:
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:  # a worker without a nanny can hang on SIGTERM
                p.kill()
                p.wait()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=256)
    ap.add_argument("--size", type=int, default=48)
    ap.add_argument("--env-height", type=int, default=16)
    ap.add_argument("--batch", type=int, default=16, help="frames per Dask task")
    args = ap.parse_args(argv)
    basis = make_basis("halfdiff")
    src = TurntableFrames(args.frames, args.size, args.env_height)
    print(f"machine: {machine()}; {load()}")
    print(f"{args.frames} frames, sphere {args.size}x{args.size}, env {args.env_height}x"
          f"{2 * args.env_height}, halfdiff J={basis.n_functions}, {args.batch} frames/task\n")  # fmt: skip
    # the physical limit: each frame's normal equations alone are 2 P J^2 flops (A^T A of its
    # P x J rows), a lower bound on the work, so flops / (time x peak) bounds the fraction below
    flops_peak, _ = peaks()
    pixels = int((np.linalg.norm(render_sphere_normals(args.size), axis=2) > 0.5).sum())
    gram_flops = args.frames * 2.0 * pixels * basis.n_functions**2
    print(f"measured peak {flops_peak / 1e9:.1f} GFLOP/s (float64 matmul); normal equations "
          f"{gram_flops / 1e9:.2f} GFLOP ({pixels} pixels a frame)\n")  # fmt: skip
    print("| run | workers | accumulation (s) | frames/s | vs 1 plain process (1 thread) "
          "| max relative difference | A^T A flops / (wall x peak) |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    rows = []

    def row(name, workers, dt, diff):
        base = rows[0][2] if rows else dt
        rows.append((name, workers, dt))
        print(f"| {name} | {workers} | {dt:.1f} | {args.frames / dt:.1f} | {base / dt:.2f}x "
              f"| {diff:.1e} | {gram_flops / (dt * flops_peak):.2%} |", flush=True)  # fmt: skip

    accumulate(TurntableFrames(2, args.size, args.env_height), basis)  # compile before timing
    with threads_env(1):
        t = time.perf_counter()
        ref = accumulate(src, basis, batch_size=args.batch)
        row("plain process, RIG_NUM_THREADS=1", "", time.perf_counter() - t, 0.0)
    with threads_env(None):
        t = time.perf_counter()
        got = accumulate(src, basis, batch_size=args.batch)
        row("plain process, compiled loop on every core", "", time.perf_counter() - t,
            rel_diff(got, ref))  # fmt: skip
    variants = [
        ("LocalCluster as before (profiler on, loops one thread per core)", True, os.cpu_count()),
        ("LocalCluster, profiler off only", False, os.cpu_count()),
        ("LocalCluster, loops on 1 thread only", True, 1),
        ("LocalCluster, both fixes (the default now)", False, 1),
    ]
    for name, profile, loops in variants:
        for workers in (1, 2):
            with dask_client(n_workers=workers, profile=profile, loop_threads=loops) as client:
                client.wait_for_workers(workers)
                t = time.perf_counter()
                got = accumulate_dask(src, basis, client=client, batch_size=args.batch)
                row(name, workers, time.perf_counter() - t, rel_diff(got, ref))
    with cli_cluster(2) as client:
        t = time.perf_counter()
        got = accumulate_dask(src, basis, client=client, batch_size=args.batch)
        row("dask scheduler + 2 x dask worker --no-nanny (no nanny, both fixes)", 2,
            time.perf_counter() - t, rel_diff(got, ref))  # fmt: skip
    frames = [src.load(i) for i in range(len(src))]
    with dask_client(n_workers=2) as client:
        client.wait_for_workers(2)
        t = time.perf_counter()
        got = accumulate_dask(frames, basis, client=client, batch_size=args.batch)
        row("LocalCluster, frames loaded here and scattered", 2, time.perf_counter() - t,
            rel_diff(got, ref))  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
