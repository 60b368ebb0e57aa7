"""Sparse BRDF fit accuracy under novel lighting, against Mitsuba 3, beside the parametric baseline.

For each material (Lambertian; GGX metals and "plastics" (diffuse + weak GGX lobe) at two
roughnesses each; the Mitsuba-expressible models of sim.mitsuba), render a sphere with Mitsuba
under the fit environment (a natural map with a sun), fit it from that one image with each basis
(`reconstruct.fit_brdf`, lambda auto by held-out pixels), render the fit with `reconstruct.render`
under two other environments and compare with Mitsuba's images there (relative RMSE over interior
pixels). The baseline is the paper's foil: the matching parametric model (Cook-Torrance GGX,
7 parameters) fitted to the same image by non-linear least squares (scipy least_squares, same
renderer as forward model), then rendered the same way. Mitsuba's own noise is shown (two seeds).

    python bench/bench_reconstruct_accuracy.py [--size 64] [--env-height 64] [--spp 256]
        [--bases "halfdiff;halfdiff:lobe_scale=none;paper"]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from scipy.optimize import least_squares

from reconstruct import CookTorrance, Lambert, fit_brdf, render
from sim.environments import make_environment
from sim.mitsuba import mitsuba_bsdf_for, render_sphere_mitsuba

MATERIALS = {
    "lambert": Lambert((0.6, 0.5, 0.4)),
    "metal r=0.1": CookTorrance(0.0, (0.95, 0.7, 0.4), 0.1, "none"),
    "metal r=0.3": CookTorrance(0.0, (0.95, 0.7, 0.4), 0.3, "none"),
    "plastic r=0.1": CookTorrance((0.5, 0.2, 0.1), (0.05, 0.05, 0.05), 0.1, "none"),
    "plastic r=0.3": CookTorrance((0.5, 0.2, 0.1), (0.05, 0.05, 0.05), 0.3, "none"),
}


from _machine import machine  # noqa: E402  (bench/ is the script's folder)


def rel_rmse(a, ref, mask) -> float:
    return float(np.sqrt(np.mean((a[mask] - ref[mask]) ** 2)) / np.sqrt(np.mean(ref[mask] ** 2)))


def parse_bases(text: str) -> list[tuple[str, str, dict]]:
    """'name:key=value,key=value;name2' -> [(label, name, params)]."""
    out = []
    for item in filter(None, (s.strip() for s in text.split(";"))):
        name, _, rest = item.partition(":")
        params = {}
        for kv in filter(None, rest.split(",")):
            k, _, v = kv.partition("=")
            try:
                params[k] = json.loads(v)
            except json.JSONDecodeError:
                params[k] = v
        out.append((item, name, params))
    return out


def fit_parametric(image, normals, env, mask, rng, n_pixels=300, max_nfev=30):
    """Cook-Torrance (diffuse RGB, specular RGB, roughness) by scipy least_squares (trf, finite
    difference Jacobian) on ``n_pixels`` random interior pixels, three roughness starts of at
    most ``max_nfev`` iterations each. Returns (model, iterations used, whether the best start
    met scipy's convergence test)."""
    idx = np.flatnonzero(mask.reshape(-1))
    idx = np.sort(rng.choice(idx, size=min(n_pixels, idx.size), replace=False))
    n = normals.reshape(-1, 3)[idx]
    b = image.reshape(-1, 3)[idx]
    scale = np.sqrt(np.mean(b**2))

    def model(p):
        return CookTorrance(tuple(p[0:3]), tuple(p[3:6]), float(p[6]), "none")

    def resid(p):
        return ((render(model(p), n, env) - b) / scale).ravel()

    best, nfev = None, 0
    for r0 in (0.05, 0.2, 0.5):  # a few starts: the roughness valley is not convex
        p0 = np.r_[np.full(3, 0.3), np.full(3, 0.3), r0]
        sol = least_squares(resid, p0, bounds=(np.r_[np.zeros(6), 0.01], np.r_[np.full(6, 2), 1]),
                            x_scale="jac", max_nfev=max_nfev)  # fmt: skip
        nfev += sol.nfev
        if best is None or sol.cost < best.cost:
            best = sol
    return model(best.x), nfev, bool(best.status > 0)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=64)
    ap.add_argument("--env-height", type=int, default=64, help="fit and render resolution")
    ap.add_argument("--spp", type=int, default=256)
    ap.add_argument("--fit-env", default="sunny")
    ap.add_argument("--novel", default="sunset,studio")
    ap.add_argument("--bases", default="halfdiff;halfdiff:lobe_scale=none;paper")
    ap.add_argument("--materials", default=",".join(MATERIALS))
    ap.add_argument("--pixels", type=int, default=None)
    ap.add_argument(
        "--baseline",
        choices=("yes", "no", "only"),
        default="yes",
        help="the NLLS baseline rows: with the sparse fits, without, or alone",
    )
    ap.add_argument("--nlls-pixels", type=int, default=300)
    ap.add_argument("--nlls-iterations", type=int, default=30, help="per start (3 starts)")
    args = ap.parse_args(argv)
    novel = args.novel.split(",")
    bases = parse_bases(args.bases)
    names = args.materials.split(",")
    envs = {k: make_environment(k, height=args.env_height, seed=0)
            for k in [args.fit_env, *novel]}  # fmt: skip
    c = -1 + (np.arange(args.size) + 0.5) * 2 / args.size
    x, y = np.meshgrid(c, -c)
    interior = np.sqrt(x * x + y * y) < 1 - 2.0 / args.size

    print(
        f"machine: {machine()}; sphere {args.size}x{args.size}, maps "
        f"{args.env_height}x{2 * args.env_height} (Mitsuba gets them replicated 4x4: the same "
        f"piecewise-constant radiance), {args.spp} spp; fit under {args.fit_env!r}, predict "
        f"{', '.join(repr(n) for n in novel)}; relative RMSE over interior pixels\n"
    )
    head = "| material | method | fit residual | " + " | ".join(f"novel {n}" for n in novel)
    print(head + " | nnz | fit time (s) |")
    print("|" + "---|" * (4 + len(novel)))
    for mat in names:
        model = MATERIALS[mat]
        bsdf = mitsuba_bsdf_for(model)
        ref = {}
        for k, env in envs.items():
            ref[k], normals = render_sphere_mitsuba(bsdf, env, args.size, args.spp, seed=1,
                                                    upsample=4)  # fmt: skip
        noise, _ = render_sphere_mitsuba(bsdf, envs[novel[0]], args.size, args.spp, seed=2,
                                         upsample=4)  # fmt: skip
        noise_rel = rel_rmse(noise, ref[novel[0]], interior) / np.sqrt(2)
        fit_mask = interior
        # the fit sees the interior pixels of the Mitsuba image
        img = np.where(fit_mask[..., None], ref[args.fit_env], 0.0)
        nrm = np.where(fit_mask[..., None], normals, 0.0)
        for label, name, params in bases if args.baseline != "only" else ():
            t = time.perf_counter()
            fitted = fit_brdf(img, nrm, envs[args.fit_env], basis=name, basis_params=params,
                              lam="auto", pixels=args.pixels, rng=0)  # fmt: skip
            dt = time.perf_counter() - t
            errs = [rel_rmse(render(fitted, normals, envs[k]), ref[k], interior) for k in novel]
            nnz = "/".join(map(str, fitted.nnz))
            print(f"| {mat} | {label} | {fitted.diagnostics['residual_rel']:.3f} | "
                  + " | ".join(f"{e:.3f}" for e in errs) + f" | {nnz} | {dt:.1f} |", flush=True)  # fmt: skip
        if args.baseline == "no":
            print(f"| {mat} | (Mitsuba noise, per image) | | {noise_rel:.4f} | | | |", flush=True)
            continue
        t = time.perf_counter()
        par, nfev, conv = fit_parametric(img, nrm, envs[args.fit_env], fit_mask,
                                         np.random.default_rng(0), args.nlls_pixels,
                                         args.nlls_iterations)  # fmt: skip
        dt = time.perf_counter() - t
        own = rel_rmse(render(par, normals, envs[args.fit_env]), ref[args.fit_env], interior)
        errs = [rel_rmse(render(par, normals, envs[k]), ref[k], interior) for k in novel]
        print(f"| {mat} | baseline: Cook-Torrance NLLS | {own:.3f} | "
              + " | ".join(f"{e:.3f}" for e in errs) + f" | 7 params ({nfev} it., {'converged' if conv else 'iteration cap'}) | {dt:.1f} |")  # fmt: skip
        print(f"| {mat} | (Mitsuba noise, per image) | | {noise_rel:.4f} | | | |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
