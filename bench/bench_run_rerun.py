"""`rig run` again on a finished session, and the disk estimate against the session's real size.

Times ``rig run --sim --session NAME`` (fresh interpreters, wall and CPU of the child) on a session
that a previous `rig run` finished, checks every step said "up to date", and compares the one disk
estimate (`rig doctor` and `rig capture --dry-run` print it) with the bytes the session holds. Run
from the repository root, after a `rig run --sim --session s1` in the same folder:

    python bench/bench_run_rerun.py --sessions-dir sessions --session s1 [--rounds 3]
"""

from __future__ import annotations

import argparse
import resource
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(1, str(Path(__file__).resolve().parent.parent))

from _machine import machine


def rerun(sessions: Path, name: str) -> tuple[float, float, int]:
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-m", "rig", "run", "--sim", "--session", name,
         "--sessions-dir", str(sessions), "--progress", "plain"],
        capture_output=True, text=True, timeout=3600,
    )  # fmt: skip
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        raise SystemExit(f"rig run failed:\n{done.stderr}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, done.stderr.count(": up to date")


def main() -> None:
    from capture import dry_run, load_plan
    from rig.config import load_config
    from rig.pipeline.capture import sim_frame_bytes

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sessions-dir", type=Path, default=Path("sessions"))
    ap.add_argument("--session", default="s1")
    ap.add_argument("--rounds", type=int, default=3)
    a = ap.parse_args()
    print(machine())
    for k in range(a.rounds):
        wall, cpu, skipped = rerun(a.sessions_dir, a.session)
        print(f"rerun {k + 1}: wall {wall:.2f} s, CPU {cpu:.2f} s, {skipped} of 5 steps up to date")
    config = load_config(None)
    report = dry_run(load_plan(None), channels=config.lightstage.channels,
                     frame_bytes=sim_frame_bytes(config, None))  # fmt: skip
    root = a.sessions_dir / a.session
    real = sum(p.stat().st_size for p in root.rglob("*") if p.is_file())
    print(f"disk: estimate {report.bytes_needed / 1e6:.1f} MB, session {real / 1e6:.1f} MB "
          f"({100 * (report.bytes_needed / real - 1):+.1f}%)")  # fmt: skip


if __name__ == "__main__":
    main()
