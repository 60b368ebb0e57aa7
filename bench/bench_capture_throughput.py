"""Capture throughput on the simulated bench: frames per second split into device, camera, commit.

Runs a plan (default: the embedded default plan) with capture.executor.run_plan on
sim.bench.make_sim_bench into a temporary session, and prints the timing split of RunReport:
device = turntable moves, light changes, operator requests (the real drivers talking the real
protocol to the simulated devices, in process, on the simulator's virtual clock, so motion itself
takes no wall time); camera = SimCamera rendering + sensor model + DNG writing; commit = fsync,
rawpy verification, sha256, rename, journal + manifest fsync. Run:

    python bench/bench_capture_throughput.py [--plan P.toml] [--scene S.toml]
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time

from capture import Bench, load_plan, open_capture_session, run_plan
from rig.config import load_config
from sim.bench import make_sim_bench
from sim.clock import RealClock
from sim.scene import load_scene


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--plan", help="plan TOML (default: the embedded default plan)")
    ap.add_argument("--scene", help="simulated scene TOML (default scene if omitted)")
    ap.add_argument(
        "--real-clock",
        action="store_true",
        help="simulated devices on the wall clock (moves take their real time at 90 deg/s)",
    )
    args = ap.parse_args()
    config = load_config(None)
    plan = load_plan(args.plan)
    scene = load_scene(args.scene, led_positions=config.lightstage.led_positions)
    clock = RealClock() if args.real_clock else None
    sb = make_sim_bench(config=config, scene=scene, seed=0, clock=clock)
    bench = Bench(camera=sb.camera, turntable=sb.turntable, lights=sb.lights, operator=sb.operator)
    with tempfile.TemporaryDirectory() as tmp:
        with open_capture_session(tmp, "bench", plan, channels=bench.channels) as session:
            t0, c0 = time.perf_counter(), time.process_time()
            r = run_plan(plan, session, bench, progress=False)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    sb.close()
    n = r.taken
    print(f"plan {plan.name!r}: {n} frames of {scene.width}x{scene.height}, "
          f"{platform.machine()}, python {platform.python_version()}")  # fmt: skip
    print("| part | total s | share | ms / frame |")
    print("|---|---|---|---|")
    for name, t in (("device", r.device_s), ("camera", r.camera_s), ("commit", r.commit_s)):
        print(f"| {name} | {t:.2f} | {100 * t / wall:.0f}% | {1000 * t / n:.1f} |")
    print(f"| all (wall) | {wall:.2f} | 100% | {1000 * wall / n:.1f} |")
    print(f"throughput: {n / wall:.2f} frames/s; CPU {cpu:.1f} s of this process for {wall:.1f} s "
          f"wall (load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores); "
          f"{'real' if args.real_clock else 'virtual'} device clock")  # fmt: skip


if __name__ == "__main__":
    main()
