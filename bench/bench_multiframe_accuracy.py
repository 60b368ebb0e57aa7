"""Issue 6, accuracy gain: light-stage multi-frame fits vs a single-image fit, predicted under
novel lighting.

Spheres (orthographic, DESIGN.md camera) of the glossy materials of the single-image benchmark
(issue 2: a rough metal and a rough plastic at two roughnesses each, plus the Lambertian) are
"captured" two ways and fitted with the same basis and lambda rule:

* single image: one frame under the ``sunny`` environment (`reconstruct.fit.fit_brdf`);
* light stage: one frame per LED of the default bench (24 LEDs, three rings at 15/40/65 deg on
  the 1 m dome, as distant point lights; `reconstruct.multiframe.fit_frames`).

Both are then rendered under two environments neither fit saw (``studio`` and ``overcast``)
and compared with the renderer's image of the true material there (relative RMSE over the
sphere's pixels and channels, ||pred - truth|| / ||truth||). Frames and truth are rendered by
`reconstruct.render` (checked against Mitsuba 3 in tests/test_render.py).

Run: python bench/bench_multiframe_accuracy.py [--size 64] [--env-height 32] [--noise 0.0]
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from datetime import UTC, datetime

import numpy as np

from reconstruct.bases import make_basis
from reconstruct.brdf import make_brdf
from reconstruct.envmap import PointLights
from reconstruct.fit import fit_brdf
from reconstruct.multiframe import Frame, fit_frames
from reconstruct.render import render, render_sphere_normals
from reconstruct.system import assemble
from rig.config import load_config
from sim.environments import make_environment

MATERIALS = {
    "lambert": ("lambert", {"albedo": (0.7, 0.5, 0.3)}),
    "metal r=0.15": (
        "cook_torrance",
        {"specular": (0.95, 0.64, 0.54), "roughness": 0.15, "fresnel": "none"},
    ),
    "metal r=0.35": (
        "cook_torrance",
        {"specular": (0.95, 0.64, 0.54), "roughness": 0.35, "fresnel": "none"},
    ),
    "plastic r=0.1": (
        "cook_torrance",
        {"diffuse": (0.5, 0.1, 0.1), "specular": (0.04, 0.04, 0.04), "roughness": 0.1},
    ),
    "plastic r=0.3": (
        "cook_torrance",
        {"diffuse": (0.5, 0.1, 0.1), "specular": (0.04, 0.04, 0.04), "roughness": 0.3},
    ),
}
BASES = {
    "halfdiff (default)": ("halfdiff", {}),
    "halfdiff td4 pd2": ("halfdiff", {"n_theta_h": 24, "n_theta_d": 4, "n_phi_d": 2}),
}
FIT_ENV, NOVEL_ENVS = "sunny", ("studio", "overcast")


def led_lights(irradiance: float = 3.0) -> list[PointLights]:
    """One PointLights per LED of the default bench, as seen from the object at the origin."""
    pos = load_config(None).lightstage.led_positions
    return [PointLights(p[None], np.full((1, 3), irradiance)) for p in pos]


def rel_rmse(pred: np.ndarray, truth: np.ndarray) -> float:
    return float(np.linalg.norm(pred - truth) / np.linalg.norm(truth))


def predict(basis, coefficients, normals, env) -> np.ndarray:
    A = assemble(basis, normals, None, env)
    return np.einsum("cpj,cj->pc", A, coefficients)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=64, help="sphere image size in pixels")
    ap.add_argument("--env-height", type=int, default=32, help="environment height (texels)")
    ap.add_argument("--noise", type=float, default=0.0, help="relative Gaussian noise per pixel")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    nm = render_sphere_normals(args.size)
    mask = np.linalg.norm(nm, axis=2) > 0.5
    normals = nm[mask]
    fit_env = make_environment(FIT_ENV, args.env_height)
    novel = {n: make_environment(n, args.env_height) for n in NOVEL_ENVS}
    leds = led_lights()

    def noisy(img):
        return img * (1 + args.noise * rng.normal(size=img.shape)) if args.noise else img

    rows = []
    for mname, (model, params) in MATERIALS.items():
        brdf = make_brdf(model, **params)
        truth = {n: render(brdf, normals, env) for n, env in novel.items()}
        single_img = noisy(render(brdf, nm, fit_env))
        frames = [Frame.from_image(noisy(render(brdf, nm, L)), nm, L) for L in leds]
        for bname, (basis_name, bparams) in BASES.items():
            basis = make_basis(basis_name, **bparams)
            t = time.perf_counter()
            single = fit_brdf(single_img, nm, fit_env, basis=basis, lam="auto", rng=0)
            t_single = time.perf_counter() - t
            t = time.perf_counter()
            multi = fit_frames(frames, basis, lam="auto", tol=1e-4)
            t_multi = time.perf_counter() - t
            errs_s = [rel_rmse(predict(basis, single.coefficients, normals, e), truth[n])
                      for n, e in novel.items()]  # fmt: skip
            errs_m = [rel_rmse(predict(basis, multi.coefficients, normals, e), truth[n])
                      for n, e in novel.items()]  # fmt: skip
            rows.append((mname, bname, *errs_s, *errs_m, multi.lambda_fraction,
                         multi.choice.mode, t_single, t_multi))  # fmt: skip
            print(f"  {mname:14s} {bname:20s} single {errs_s} multi {errs_m}", file=sys.stderr)

    n_pix = int(mask.sum())
    print(f"# issue 6 accuracy: {platform.machine()}, {__import__('os').cpu_count()} cores, "
          f"python {platform.python_version()}, {datetime.now(UTC):%Y-%m-%d %H:%M} UTC")  # fmt: skip
    print(f"# sphere {args.size}x{args.size} ({n_pix} px), env {args.env_height}x"
          f"{2 * args.env_height}, fit env {FIT_ENV}, {len(leds)} LED frames, noise {args.noise}")  # fmt: skip
    h = (f"| material | basis | single image: {NOVEL_ENVS[0]} | single: {NOVEL_ENVS[1]} | "
         f"{len(leds)} LEDs: {NOVEL_ENVS[0]} | {len(leds)} LEDs: {NOVEL_ENVS[1]} | "
         "lambda (x max) | mode | fit time single / multi (s) |")  # fmt: skip
    print(h)
    print("|" + "---|" * 9)
    for r in rows:
        print(f"| {r[0]} | {r[1]} | {r[2]:.1%} | {r[3]:.1%} | {r[4]:.1%} | {r[5]:.1%} | "
              f"{r[6]:g} | {r[7]} | {r[8]:.2f} / {r[9]:.2f} |")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
