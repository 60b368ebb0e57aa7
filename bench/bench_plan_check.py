"""Issue 13: `rig plan check`'s predicted novel-lighting error against the measured one.

For each plan (the default bench and variants: fewer turntable angles, LED-only, env-only, one
ring, the 96-LED dome of bench_multiframe_accuracy, the default plus the check's top
suggestion), on the default bench's geometry (near-field LEDs at their positions, the sunny
environment, an orthographic sphere):

* predicted: `rig plan check`'s prediction (`capture.plancheck.Evaluator`: SpaRSA at
  `PREDICTION_LAMBDA`,
  800 sampled pixels a frame carrying the noise of the measured fit's pixel count, seed 0);
* measured: the real multi-frame fit (`reconstruct.multiframe.fit_frames`, SpaRSA, lambda
  'auto', the auto basis) on frames rendered on every pixel of a ``--size`` sphere with the
  sensor noise model (another seed), rendered under the same novel environments and compared
  with the truth on every pixel of a 32 x 32 sphere (relative RMSE, unscaled).

Prints a table per plan x material (studio / overcast), Spearman's rank correlation of
predicted vs measured over all cells, the largest predicted / measured ratio, and the wall time
of `rig plan check` on the default plan (the CLI, in process).

Run: python bench/bench_plan_check.py [--size 40] [--materials ...] [--plans ...]
     python bench/bench_plan_check.py --cli-only   (the time of `rig plan check` only)

Issue 22 (`--speed`): `rig plan check` (a subprocess, `python -m rig plan check --json`) timed
beside a fixed numpy workload (`numpy_workload`: three 2048 x 2048 float64 matrix products,
numpy's BLAS threads), one right before and one right after each check, on the plan with a
theta_d gap of bench/fixtures (the default bench and plan of main c4552a2) and on the current
default; ``--before TREE`` runs the same checks with TREE (e.g. an export of c4552a2) first on
the path, in the same run. Then the top suggestion's predicted novel error on the gap plan: the
worst (material, environment) of the plan, before and with the suggestion, and their ratio.

     python bench/bench_plan_check.py --speed [--before /tmp/c4552a2] [--repeat 2]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _machine import load, machine

from capture import plancheck
from capture.plan import parse_plan
from capture.plancheck import (
    PREDICTION_ENVIRONMENTS,
    REFERENCE_MATERIALS,
    Evaluator,
    plan_frames,
    sphere_pixels,
)
from rig.config import load_config, ring_positions
from sim.environments import make_environment

ENV = {
    "name": "environment",
    "angles_deg": [0.0, 90.0],
    "lights": ["environment"],
    "exposures_s": [0.004, 0.0005, 0.0000625, 0.0000078125],
}
LEDS = {
    "name": "lights",
    "angles_deg": [0.0],
    "lights": ["each"],
    "exposures_s": [0.032, 0.004, 0.0005, 0.0000625],
}
TURNED = {"name": "turned", "angles_deg": [90.0], "lights": ["each"], "exposures_s": [0.032]}
TURNED_AT = {"angles_deg": [90.0], "exposures_s": [0.032]}


def _plan(*blocks) -> object:
    return parse_plan({"name": "p", "block": list(blocks)})


def _ring(leds, name="ring"):
    return {**LEDS, "name": name, "lights": [f"led:{k}" for k in leds]}


def dome_positions() -> np.ndarray:
    """96 LEDs at 1 m: 8 rings at -30..80 deg elevation x 12 azimuths (bench_multiframe_accuracy)."""
    el = np.repeat(np.radians(np.linspace(-30.0, 80.0, 8)), 12)
    az = np.tile(np.radians(np.arange(12) * 30.0), 8)
    return np.stack([np.cos(el) * np.sin(az), np.sin(el), np.cos(el) * np.cos(az)], axis=1)


def plans(bench_leds: np.ndarray) -> dict:
    """name -> (plan, LED positions)."""

    def arc(elevation_deg, azimuths=(120, 150, 180, 210, 240)):
        return np.concatenate([ring_positions(elevation_deg, 1, a, a, 1.0) for a in azimuths])

    def with_arc(elevation_deg, azimuths=(120, 150, 180, 210, 240)):
        blocks = (
            _ring(range(24), "lights"),
            {**_ring(range(24), "turned"), **TURNED_AT},
            ENV,
            _ring(range(24, 24 + len(azimuths)), "extra"),
        )
        return _plan(*blocks), np.concatenate([bench_leds, arc(elevation_deg, azimuths)])

    return {
        "default (24 LEDs x 2 angles + env)": (_plan(LEDS, TURNED, ENV), bench_leds),
        "one angle (24 LEDs + env)": (_plan(LEDS, {**ENV, "angles_deg": [0.0]}), bench_leds),
        "LED-only (24 LEDs)": (_plan(LEDS), bench_leds),
        "env-only (sunny)": (_plan(ENV), bench_leds),
        "ring 40 deg only (8 LEDs)": (_plan(_ring(range(8, 16))), bench_leds),
        "ring 15 deg + env": (_plan(_ring(range(0, 8)), ENV), bench_leds),
        "12 LEDs (every other) + env": (_plan(_ring(range(0, 24, 2)), ENV), bench_leds),
        "96-LED dome": (_plan(LEDS), dome_positions()),
        "default + 5 LEDs at el 30, az 120-240 (the top suggestion)": with_arc(30.0),
        "default + 5 LEDs at el -30, az 120-240 (mirror image of the top suggestion)": with_arc(
            -30.0
        ),
        "default + ring of 12 LEDs at el 0": with_arc(0.0, range(0, 360, 30)),
        "default + 5 LEDs at el 0, az 120-240": with_arc(0.0),
    }


def spearman(a, b) -> float:
    ra = np.argsort(np.argsort(a)).astype(float)
    rb = np.argsort(np.argsort(b)).astype(float)
    return float(np.corrcoef(ra, rb)[0, 1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=40, help="measured sphere size (pixels)")
    ap.add_argument("--materials", default=",".join(REFERENCE_MATERIALS))
    ap.add_argument("--plans", default="", help="comma-separated plan-name prefixes (default all)")
    ap.add_argument("--skip-cli", action="store_true", help="do not time `rig plan check`")
    ap.add_argument("--cli-only", action="store_true", help="only time `rig plan check`")
    ap.add_argument(
        "--solver",
        default="sparsa",
        choices=("sparsa", "frames", "auto", "ridge"),
        help="the prediction's solver (capture.plancheck.Evaluator)",
    )
    ap.add_argument(
        "--predict-only",
        action="store_true",
        help="print the predictions only (measured columns: -)",
    )
    ap.add_argument(
        "--gap-bench",
        action="store_true",
        help="the LEDs of bench/fixtures/gap_bench.toml (main c4552a2's default bench)",
    )
    ap.add_argument("--lam", default=None, help="the prediction's lambda, e.g. 1e-7max")
    ap.add_argument("--speed", action="store_true", help="issue 22: time and suggestion table")
    ap.add_argument("--before", default=None, help="--speed: a source tree to compare with")
    ap.add_argument("--repeat", type=int, default=1, help="--speed: runs per tree and plan")
    args = ap.parse_args(argv)
    if args.speed:
        return speed(args.before, args.repeat)
    if args.cli_only:
        return time_cli()
    mats = [m.strip() for m in args.materials.split(",") if m.strip()]
    novel = {n: make_environment(n, 16) for n in PREDICTION_ENVIRONMENTS}
    sunny = make_environment("sunny", 16)
    bench = load_config(str(FIXTURES / "gap_bench.toml") if args.gap_bench else None)
    bench = bench.lightstage.led_positions
    if args.lam:  # the prediction's lambda (the measured fit keeps its held-out rule)
        plancheck.PREDICTION_LAMBDA = args.lam
    chosen = {
        k: v
        for k, v in plans(bench).items()
        if not args.plans or any(k.startswith(p.strip()) for p in args.plans.split(","))
    }
    full = sphere_pixels(args.size, None)
    predictor = Evaluator(novel, materials=mats, pixels_fitted=len(full), solver=args.solver)
    measurer = Evaluator(novel, materials=mats, solver="auto", seed=1)
    rows = []
    print(f"# {machine()}", flush=True)
    for name, (plan, leds) in chosen.items():
        t = time.perf_counter()
        planned = plan_frames(plan, leds, environment=sunny)
        pred = predictor.predict(planned)
        tp = time.perf_counter() - t
        t = time.perf_counter()
        meas = None
        if not args.predict_only:
            meas = measurer.predict(plan_frames(plan, leds, normals=full, environment=sunny))
        tm = time.perf_counter() - t
        for m in mats:
            p = pred.errors[m]
            q = meas.errors[m] if meas else {e: float("nan") for e in novel}
            rows.append((name, m, p, q))
            cells = " | ".join(f"{p[e]:.2%} / {q[e]:.2%}" for e in novel)
            print(
                f"| {name} | {m} | {cells} | {pred.basis['name']} | {tp:.1f} / {tm:.1f} |",
                flush=True,
            )
    if args.predict_only:
        return 0
    P = np.array([r[2][e] for r in rows for e in novel])
    M = np.array([r[3][e] for r in rows for e in novel])
    ratio = np.maximum(P / M, M / P)
    print(
        f"# {len(P)} cells: Spearman rank correlation {spearman(P, M):.3f}; predicted/measured "
        f"within 2x: {int(np.sum(ratio <= 2))} of {len(P)}; largest ratio {ratio.max():.2f}"
    )
    glossy = np.array([r[1] != "lambert" for r in rows for _ in novel])
    print(
        f"# without the Lambertian (errors ~0.1%): Spearman {spearman(P[glossy], M[glossy]):.3f}, "
        f"within 2x {int(np.sum(ratio[glossy] <= 2))} of {int(glossy.sum())}"
    )
    return 0 if args.skip_cli else time_cli()


def time_cli() -> int:
    """Wall and CPU time of `rig plan check` on the default plan (in process), with the load."""
    import os

    from rig.cli import main as rig

    print(f"# {machine()}; load average before {os.getloadavg()[0]:.2f}", flush=True)
    t, c = time.perf_counter(), time.process_time()
    rig(["plan", "check"])
    print(
        f"# `rig plan check` (default plan, in process): {time.perf_counter() - t:.1f} s wall, "
        f"{time.process_time() - c:.1f} s CPU; load average after {os.getloadavg()[0]:.2f}"
    )
    return 0


FIXTURES = Path(__file__).resolve().parent / "fixtures"
GAP = ("--config", str(FIXTURES / "gap_bench.toml"), "--plan", str(FIXTURES / "gap_plan.toml"))
TREE = Path(__file__).resolve().parents[1]


def numpy_workload(n: int = 2048, products: int = 3) -> float:
    """Wall time (s) of ``products`` n x n float64 matrix products (numpy's BLAS threads)."""
    rng = np.random.default_rng(0)
    a, b = rng.random((n, n)), rng.random((n, n))
    t = time.perf_counter()
    for _ in range(products):
        a @ b
    return time.perf_counter() - t


def run_check(tree: Path, files: tuple[str, ...]) -> tuple[float, float, dict]:
    """(wall s, CPU s of the child, --json document) of `python -m rig plan check` with
    ``tree`` first on the path."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    before = os.times()
    t = time.perf_counter()
    out = subprocess.run(
        [sys.executable, "-m", "rig", "plan", "check", *files, "--json"],
        env=env, cwd=tree, capture_output=True, text=True, check=True,
    )  # fmt: skip
    wall = time.perf_counter() - t
    after = os.times()
    cpu = (after.children_user - before.children_user) + (
        after.children_system - before.children_system
    )
    return wall, cpu, json.loads(out.stdout)


def top_gain(doc: dict) -> tuple[str, str, float, float, str]:
    """(material, environment, predicted error of the plan, with its top suggestion, label) at
    the plan's worst predicted (material, environment)."""
    errs = doc["predicted_novel_error"]
    m, e = max(((m, e) for m in errs for e in errs[m]), key=lambda k: errs[k[0]][k[1]])
    if not doc["suggestions"]:
        return m, e, errs[m][e], float("nan"), "(none)"
    top = doc["suggestions"][0]
    return m, e, errs[m][e], top["predicted_novel_error"][m][e], top["label"]


def speed(before: str | None, repeat: int) -> int:
    """The issue-22 table (module doc)."""
    trees = [("after (this tree)", TREE)]
    if before:
        trees.insert(0, (f"before ({before})", Path(before).resolve()))
    print(f"# {machine()}; {load()}", flush=True)
    for _, tree in trees:  # warm-up: numba's caches of each tree compiled before timing
        run_check(tree, (*GAP, "--suggestions", "0", "--pixels", "50"))
    print("| tree | plan | numpy before (s) | plan check wall (s) | CPU (s) | numpy after (s) | "
          "ratio (check / mean numpy) | load |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|")
    docs = {}
    for _ in range(repeat):
        for name, tree in trees:
            for plan, files in (("gap (c4552a2 default)", GAP), ("default", ())):
                if plan == "default" and tree != TREE:
                    continue
                n0 = numpy_workload()
                wall, cpu, doc = run_check(tree, files)
                n1 = numpy_workload()
                docs.setdefault((name, plan), doc)
                print(
                    f"| {name} | {plan} | {n0:.2f} | {wall:.2f} | {cpu:.2f} | {n1:.2f} | "
                    f"{wall / (0.5 * (n0 + n1)):.2f} | {os.getloadavg()[0]:.1f} |",
                    flush=True,
                )
    print()
    print("| tree | plan | worst predicted (material, environment) | plan | with top suggestion | "
          "ratio | top suggestion |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    for (name, plan), doc in docs.items():
        m, e, base, top, label = top_gain(doc)
        print(f"| {name} | {plan} | {m}, {e} | {base:.2%} | {top:.2%} | {base / top:.2f}x | "
              f"{label} |")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
