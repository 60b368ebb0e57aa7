"""Forward renderer vs Mitsuba 3: agreement and cost, side by side in one run.

For each material (the Mitsuba-expressible ones: Lambert, GGX conductors, diffuse + GGX) and
synthetic environment, render a sphere with Mitsuba (reference; two seeds, to estimate its own
noise) and with `reconstruct.render` on the same map and on a coarser map (the fit resolution),
then print one markdown table: relative RMSE of ours vs Mitsuba over interior pixels, Mitsuba's
own noise on the same scale and the excess of our error over that noise (our render's own error
plus the lighting mismatch: Mitsuba interpolates the map bilinearly, we integrate texels as
constants; the next column removes most of the mismatch by handing Mitsuba 4x4-replicated
texels), wall and CPU time, and our peak traced memory.

    python bench/bench_render.py [--size 64] [--env-height 128] [--fit-height 64] [--spp 512]
"""

from __future__ import annotations

import argparse
import platform
import time
import tracemalloc
from datetime import UTC, datetime

import numpy as np

from reconstruct import CookTorrance, Lambert, render
from sim.environments import make_environment
from sim.mitsuba import mitsuba_bsdf_for, render_sphere_mitsuba

MATERIALS = {
    "lambert": Lambert((0.6, 0.5, 0.4)),
    "metal r=0.3": CookTorrance(0.0, (0.95, 0.7, 0.4), 0.3, "none"),
    "metal r=0.12": CookTorrance(0.0, (0.95, 0.7, 0.4), 0.12, "none"),
    "diffuse+ggx r=0.15": CookTorrance((0.3, 0.15, 0.1), (0.3, 0.3, 0.3), 0.15, "none"),
}


def _rel_rmse(a: np.ndarray, ref: np.ndarray) -> float:
    return float(np.sqrt(np.mean((a - ref) ** 2)) / np.sqrt(np.mean(ref**2)))


def _timed(fn):
    w, c = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w, time.process_time() - c


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=64)
    ap.add_argument("--env-height", type=int, default=128)
    ap.add_argument("--fit-height", type=int, default=64)
    ap.add_argument("--spp", type=int, default=512)
    ap.add_argument("--envs", default="sunny,studio")
    args = ap.parse_args(argv)

    c = -1 + (np.arange(args.size) + 0.5) * 2 / args.size
    x, y = np.meshgrid(c, -c)
    interior = np.sqrt(x * x + y * y) < 1 - 2.0 / args.size

    print(
        f"machine: {platform.machine()}, 2 cores (shared), python {platform.python_version()}, "
        f"{datetime.now(UTC):%Y-%m-%d %H:%M} UTC; sphere {args.size}x{args.size}, "
        f"Mitsuba scalar_rgb path/max_depth 2, {args.spp} spp x 2 seeds"
    )
    print()
    print(
        f"| env | material | ours vs Mitsuba (map {args.env_height}) | excess over noise "
        "| excess, Mitsuba on 4x4-replicated texels "
        f"| ours on map {args.fit_height} vs Mitsuba | Mitsuba noise | ours wall / CPU s "
        "| Mitsuba wall / CPU s (2 seeds) | ours peak MB |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for env_name in args.envs.split(","):
        env = make_environment(env_name, args.env_height)
        coarse = make_environment(env_name, args.fit_height)
        for name, model in MATERIALS.items():
            bsdf = mitsuba_bsdf_for(model)

            def both(bsdf=bsdf, env=env):
                return [
                    render_sphere_mitsuba(bsdf, env, size=args.size, spp=args.spp, seed=s)
                    for s in (0, 1)
                ]

            ((m0, normals), (m1, _)), mw, mc = _timed(both)
            ref = 0.5 * (m0 + m1)[interior]
            tracemalloc.start()
            ours, ow, oc = _timed(lambda model=model, env=env, nm=normals: render(model, nm, env))
            _, peak = tracemalloc.get_traced_memory()
            tracemalloc.stop()
            ours_c = render(model, normals, coarse)
            r0, _ = render_sphere_mitsuba(bsdf, env, args.size, args.spp, 0, upsample=4)
            r1, _ = render_sphere_mitsuba(bsdf, env, args.size, args.spp, 1, upsample=4)
            ref4 = 0.5 * (r0 + r1)[interior]
            noise4 = float(np.sqrt(np.mean((r0 - r1)[interior] ** 2)) / 2) / float(
                np.sqrt(np.mean(ref4**2))
            )
            err4 = _rel_rmse(ours[interior], ref4)
            excess4 = float(np.sqrt(max(err4**2 - noise4**2, 0.0)))
            scale = float(np.sqrt(np.mean(ref**2)))
            # the mean of two seeds has noise variance E[(m0 - m1)^2] / 4
            noise = float(np.sqrt(np.mean((m0 - m1)[interior] ** 2)) / 2) / scale
            err = _rel_rmse(ours[interior], ref)
            excess = float(np.sqrt(max(err**2 - noise**2, 0.0)))
            print(
                f"| {env_name} | {name} | {err:.2%} | {excess:.2%} | {excess4:.2%} "
                f"| {_rel_rmse(ours_c[interior], ref):.2%} | {noise:.2%} "
                f"| {ow:.1f} / {oc:.1f} | {mw:.1f} / {mc:.1f} | {peak / 1e6:.0f} |",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
