"""`rig render` speed and accuracy (issue 14): the fast paths beside the exact ones, in one run.

A 1024 x 1024 normal map (a sphere filling the frame: 823,592 object pixels) under a 64 x 128
`sunny` map, for a fitted BRDF (halfdiff, fitted to a GGX metal render) and an analytic GGX
conductor (which Mitsuba renders too). Rows:

* ``rig render`` end to end (EXR in, EXR out; the default: reflectance map over normals with
  the merged environment quadrature, compiled rows for the fitted BRDF), wall and CPU;
* the exact per-pixel render, compiled rows (fitted) or the terms path (GGX), timed on
  --subset random object pixels and scaled (rows are independent: cost linear in pixels);
* the baseline before issue 14 for the fitted BRDF (numpy ``eval`` on every (pixel,
  direction) pair: the general path), timed on --baseline-subset pixels and scaled;
* relative RMSE of the ``rig render`` image against the exact render on the subset;
* against Mitsuba (GGX only): a 512 x 512 sphere, ours by default (map) and exactly, Mitsuba's
  two-seed mean, and its noise, interior pixels.

Beside each time: the physical limit on this machine, the time to read the normals and write
the image at the measured memory bandwidth (24 bytes in, 12 out per pixel), and the fraction of
the measured float64 peak the exact quadrature's flops would need (its flops / (time x peak)).

    python bench/bench_render_speed.py [--size 1024] [--subset 20000] [--baseline-subset 1500]
        [--mitsuba-size 512] [--spp 256]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from _machine import load, machine, peaks

from capture.exr import read_exr, write_exr
from reconstruct import CookTorrance, fit_brdf, render, render_sphere_normals, save_brdf
from reconstruct.fastrender import render_rows
from reconstruct.quadrature import rel_rmse
from reconstruct.render import _lighting
from rig.cli import main as rig_main
from sim.environments import make_environment

GGX = CookTorrance(0.0, (0.95, 0.7, 0.4), 0.2, "none")
#: flops per (pixel, lit direction) pair of the exact quadrature, counted in the loops
PAIR_FLOPS = {"fitted": 120, "ggx r=0.2": 60}


class _EvalOnly:
    """The BRDF through ``eval`` only: the general path every fitted BRDF took before."""

    def __init__(self, brdf):
        self.brdf = brdf

    def eval(self, wi, wo):
        return self.brdf.eval(wi, wo)


def timed(fn):
    w, c = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w, time.process_time() - c


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=1024)
    ap.add_argument("--subset", type=int, default=20_000)
    ap.add_argument("--baseline-subset", type=int, default=1500)
    ap.add_argument("--mitsuba-size", type=int, default=512)
    ap.add_argument("--spp", type=int, default=256)
    ap.add_argument("--skip", default="", help="comma list: mitsuba")
    args = ap.parse_args(argv)
    flops, bandwidth = peaks()
    print(f"machine: {machine()}; {load()}")
    print(
        f"measured peak: {flops / 1e9:.1f} GFLOP/s float64 matmul, {bandwidth / 1e9:.1f} GB/s copy"
    )
    env = make_environment("sunny", 64)
    normals = render_sphere_normals(args.size)
    mask = np.linalg.norm(normals, axis=-1) > 0.5
    obj = normals[mask]
    n_obj = obj.shape[0]
    small = render_sphere_normals(96)
    fitted = fit_brdf(render(GGX, small, env), small, env, lam="1e-4max")
    dirs, w = _lighting(env)
    lit = float(np.mean(np.sum(obj[:4000] @ dirs.T > 0, axis=1)))  # lit directions per pixel
    limit = 36.0 * normals.shape[0] * normals.shape[1] / bandwidth
    rng = np.random.default_rng(1)
    sub = np.sort(rng.choice(n_obj, min(args.subset, n_obj), replace=False))
    base = np.sort(rng.choice(n_obj, min(args.baseline_subset, n_obj), replace=False))
    print(f"\n{args.size}x{args.size} normal map, {n_obj} object pixels, 64x128 sunny map "
          f"({dirs.shape[0]} texels, {lit:.0f} lit per pixel on average); I/O limit "
          f"{limit * 1e3:.1f} ms at the measured bandwidth\n")  # fmt: skip
    print(
        "| BRDF | path | wall (s) | CPU (s) | px/s | limit: I/O time / this | exact flops / "
        "(time x peak) | rel. RMSE vs exact (subset) | how |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        write_exr(d / "normals.exr", normals)
        write_exr(d / "env.exr", np.asarray(env.radiance, np.float32))
        save_brdf(d / "fitted.npz", fitted)
        # warm the compiled loops' cache (first use after install compiles them)
        rig_main(["render", "--brdf", str(d / "fitted.npz"), "--normals", str(d / "normals.exr"),
                  "--env", str(d / "env.exr"), "--out", str(d / "warm.exr"), "--progress", "none"])  # fmt: skip
        for name, brdf in (("fitted", fitted), ("ggx r=0.2", GGX)):
            exact_flops = n_obj * lit * PAIR_FLOPS[name]
            if name == "fitted":
                out = str(d / "fitted.exr")
                argv = ["render", "--brdf", str(d / "fitted.npz"), "--normals",
                        str(d / "normals.exr"), "--env", str(d / "env.exr"), "--out", out,
                        "--progress", "none"]  # fmt: skip
                _, tw, tc = timed(lambda argv=argv: rig_main(argv))
                image = np.asarray(read_exr(out), float)[mask]
                how = "rig render"
            else:
                (image, _), tw, tc = timed(lambda b=brdf: (render(b, normals, env)[mask], None))
                how = "render() default"
            if name == "fitted":
                ref, sw, sc = timed(lambda b=brdf: render_rows(b, obj[sub], None, dirs, w))
            else:
                ref, sw, sc = timed(lambda b=brdf: render(b, obj[sub], env, reflectance_map=False))
            err = rel_rmse(image[sub], ref)
            k = n_obj / sub.size
            print(f"| {name} | {how} (map) | {tw:.2f} | {tc:.2f} | {n_obj / tw:,.0f} | "
                  f"{limit / tw:.1e} | {exact_flops / (tw * flops):.2f} | {err:.3%} | "
                  f"{'fast' if name == 'fitted' else ''} |")  # fmt: skip
            print(f"| {name} | exact per pixel{' (compiled rows)' if name == 'fitted' else ''} | "
                  f"{sw * k:.1f} | {sc * k:.1f} | {n_obj / (sw * k):,.0f} | {limit / (sw * k):.1e} "
                  f"| {exact_flops / (sw * k * flops):.2f} | 0 | {sub.size} px, scaled |")  # fmt: skip
            if name == "fitted":
                old = _EvalOnly(brdf)
                _, bw, bc = timed(
                    lambda old=old: render(old, obj[base], env, reflectance_map=False)
                )
                k = n_obj / base.size
                print(f"| {name} | before issue 14 (numpy eval per pair) | {bw * k:.0f} | "
                      f"{bc * k:.0f} | {n_obj / (bw * k):,.0f} | {limit / (bw * k):.1e} | "
                      f"{exact_flops / (bw * k * flops):.3f} | | {base.size} px, scaled |",
                      flush=True)  # fmt: skip
    if "mitsuba" in args.skip:
        return 0
    from sim.mitsuba import mitsuba_bsdf_for, render_sphere_mitsuba

    s = args.mitsuba_size
    c = -1 + (np.arange(s) + 0.5) * 2 / s
    x, y = np.meshgrid(c, -c)
    interior = np.sqrt(x * x + y * y) < 1 - 2.0 / s
    bsdf = mitsuba_bsdf_for(GGX)
    (m0, nm), mw, _ = timed(lambda: render_sphere_mitsuba(bsdf, env, s, args.spp, 0, upsample=4))
    m1, _ = render_sphere_mitsuba(bsdf, env, s, args.spp, 1, upsample=4)
    ref = 0.5 * (m0 + m1)[interior]
    # the mean of two seeds has noise variance E[(m0 - m1)^2] / 4
    noise = float(np.sqrt(np.mean((m0 - m1)[interior] ** 2)) / 2 / np.sqrt(np.mean(ref**2)))
    ours, ow, _ = timed(lambda: render(GGX, nm, env))
    exact, ew, _ = timed(lambda: render(GGX, nm, env, reflectance_map=False))
    print(f"\nMitsuba (scalar_rgb, {args.spp} spp x 2 seeds, map handed as 4x4-replicated texels), "
          f"{s}x{s} sphere, GGX r=0.2 under sunny 64x128, interior pixels\n")  # fmt: skip
    print("| render | vs Mitsuba rel. RMSE | excess over Mitsuba noise | wall (s) |")
    print("|---|---|---|---|")
    for label, img, t in (("ours, default (map)", ours, ow), ("ours, exact per pixel", exact, ew)):
        e = rel_rmse(img[interior], ref)
        print(f"| {label} | {e:.3%} | {np.sqrt(max(e**2 - noise**2, 0)):.3%} | {t:.2f} |")
    print(f"| Mitsuba (one seed) | noise of the mean {noise:.3%} | | {mw:.1f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
