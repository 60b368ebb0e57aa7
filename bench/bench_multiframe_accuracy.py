"""Issue 6, accuracy gain: light-stage multi-frame fits vs a single-image fit, predicted under
novel lighting.

Spheres (orthographic, DESIGN.md camera) of the glossy materials of the single-image benchmark
(issue 2: a rough metal and a rough plastic at two roughnesses each, plus the Lambertian) are
"captured" two ways and fitted with the same basis and lambda rule:

* single image: one frame under the ``sunny`` environment (`reconstruct.fit.fit_brdf`);
* light stage: one frame per LED, as distant point lights (`reconstruct.multiframe.fit_frames`),
  for two stages: the default bench (24 LEDs, three rings at 15/40/65 deg elevation) and a
  denser dome that also lights from below the horizon (96 LEDs: 8 rings from -30 to 80 deg x
  12 azimuths).

The single-image fit always uses the single-image default basis. The light-stage fits use
``--basis``: ``default`` (that same basis), ``auto`` (the multi-frame default,
`reconstruct.multiframe.frames_basis`, chosen per stage by how widely its frames observe
theta_d) or ``both`` (one row each, in one run).

Both are then rendered under two environments neither fit saw (``studio`` and ``overcast``)
and compared with the renderer's image of the true material there (relative RMSE over the
sphere's pixels and channels, ||pred - truth|| / ||truth||). Frames and truth are rendered by
`reconstruct.render` (checked against Mitsuba 3 in tests/test_render.py).

Run: python bench/bench_multiframe_accuracy.py [--size 64] [--env-height 32] [--noise 0.0]
     [--basis default|auto|both] [--materials "metal r=0.15,plastic r=0.1"]
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from datetime import UTC, datetime

import numpy as np

from capture.plancheck import REFERENCE_MATERIALS
from reconstruct.bases import make_basis
from reconstruct.brdf import make_brdf
from reconstruct.envmap import PointLights
from reconstruct.fit import fit_brdf
from reconstruct.multiframe import Frame, assemble_rows, fit_frames, frames_basis
from reconstruct.render import render, render_sphere_normals
from rig.config import load_config
from sim.environments import make_environment

MATERIALS = REFERENCE_MATERIALS  # the plan check's reference materials (issue 13): one list
BASIS_CHOICES = ("default", "auto", "both")
FIT_ENV, NOVEL_ENVS = "sunny", ("studio", "overcast")


def led_lights(irradiance: float = 3.0) -> list[PointLights]:
    """One PointLights per LED of the default bench, as seen from the object at the origin."""
    pos = load_config(None).lightstage.led_positions
    return [PointLights(p[None], np.full((1, 3), irradiance)) for p in pos]


def dome_lights(irradiance: float = 3.0) -> list[PointLights]:
    """96 LEDs: 8 rings at -30..80 deg elevation x 12 azimuths (30 deg apart)."""
    el = np.repeat(np.radians(np.linspace(-30.0, 80.0, 8)), 12)
    az = np.tile(np.radians(np.arange(12) * 30.0), 8)
    d = np.stack([np.cos(el) * np.sin(az), np.sin(el), np.cos(el) * np.cos(az)], axis=1)
    return [PointLights(x[None], np.full((1, 3), irradiance)) for x in d]


def rel_rmse(pred: np.ndarray, truth: np.ndarray) -> float:
    return float(np.linalg.norm(pred - truth) / np.linalg.norm(truth))


def predict(basis, coefficients, normals, env) -> np.ndarray:
    A = assemble_rows(basis, normals, None, env)
    return np.einsum("cpj,cj->pc", A, coefficients)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=64, help="sphere image size in pixels")
    ap.add_argument("--env-height", type=int, default=32, help="environment height (texels)")
    ap.add_argument("--noise", type=float, default=0.0, help="relative Gaussian noise per pixel")
    ap.add_argument("--basis", choices=BASIS_CHOICES, default="both",
                    help="light-stage basis: the single-image default, the multi-frame auto "
                    "choice, or both")  # fmt: skip
    ap.add_argument("--materials", default=",".join(MATERIALS),
                    help="comma-separated subset of: " + ", ".join(MATERIALS))  # fmt: skip
    ap.add_argument("--novel", default=",".join(NOVEL_ENVS),
                    help="comma-separated prediction environments (not the fit's, sunny)")  # fmt: skip
    args = ap.parse_args(argv)
    novel_envs = tuple(n.strip() for n in args.novel.split(",") if n.strip())
    if not novel_envs or FIT_ENV in novel_envs:
        ap.error(f"--novel: {args.novel!r}; give environments other than {FIT_ENV!r}")
    names = [m.strip() for m in args.materials.split(",") if m.strip()]
    unknown = [m for m in names if m not in MATERIALS]
    if unknown or not names:
        ap.error(f"--materials: unknown {unknown}; valid: {', '.join(MATERIALS)}")
    kinds = ["default", "auto"] if args.basis == "both" else [args.basis]
    rng = np.random.default_rng(0)
    nm = render_sphere_normals(args.size)
    mask = np.linalg.norm(nm, axis=2) > 0.5
    normals = nm[mask]
    fit_env = make_environment(FIT_ENV, args.env_height)
    novel = {n: make_environment(n, args.env_height) for n in novel_envs}
    stages = {"24 LEDs": led_lights(), "96 LEDs": dome_lights()}
    default = make_basis("halfdiff")
    chosen: dict[str, str] = {}

    def noisy(img):
        return img * (1 + args.noise * rng.normal(size=img.shape)) if args.noise else img

    def describe(basis) -> str:
        p = ", ".join(f"{k}={v}" for k, v in basis.params.items() if k.startswith("n_") or
                      k in ("theta_d", "cos_floor"))  # fmt: skip
        return f"{basis.name} ({p})"

    rows = []
    for mname in names:
        model, params = MATERIALS[mname]
        brdf = make_brdf(model, **params)
        truth = {n: render(brdf, normals, env) for n, env in novel.items()}
        t = time.perf_counter()
        single = fit_brdf(noisy(render(brdf, nm, fit_env)), nm, fit_env, basis=default,
                          lam="auto", rng=0)  # fmt: skip
        t_single = time.perf_counter() - t
        single_errs = [rel_rmse(predict(default, single.coefficients, normals, e), truth[n])
                       for n, e in novel.items()]  # fmt: skip
        frames = {s: [Frame.from_image(noisy(render(brdf, nm, L)), nm, L) for L in leds]
                  for s, leds in stages.items()}  # fmt: skip
        for kind in kinds:
            errs, times = list(single_errs), [t_single]
            for sname, fr in frames.items():
                basis = default if kind == "default" else frames_basis(fr)
                chosen[f"{kind}, {sname}"] = describe(basis)
                t = time.perf_counter()
                multi = fit_frames(fr, basis, lam="auto", tol=1e-4)
                times.append(time.perf_counter() - t)
                errs += [rel_rmse(predict(basis, multi.coefficients, normals, e), truth[n])
                         for n, e in novel.items()]  # fmt: skip
            rows.append((mname, kind, errs, times))
            print(f"  {mname:14s} {kind:8s} {np.round(errs, 4)} {np.round(times, 1)}",
                  file=sys.stderr, flush=True)  # fmt: skip

    n_pix = int(mask.sum())
    print(f"# issue 6 accuracy: {platform.machine()}, {__import__('os').cpu_count()} cores, "
          f"python {platform.python_version()}, {datetime.now(UTC):%Y-%m-%d %H:%M} UTC")  # fmt: skip
    print(f"# sphere {args.size}x{args.size} ({n_pix} px), env {args.env_height}x"
          f"{2 * args.env_height}, fit env {FIT_ENV}, noise {args.noise}; relative RMSE under "
          "novel lighting")  # fmt: skip
    print(f"# single image: {describe(default)}")
    for key, desc in chosen.items():
        print(f"# light stage basis ({key}): {desc}")
    cols = [f"{cap}: {env}" for cap in ("single image", *stages) for env in novel_envs]
    print("| material | light-stage basis | " + " | ".join(cols)
          + " | fit time single / 24 / 96 (s) |")  # fmt: skip
    print("|" + "---|" * (3 + len(cols)))
    for m, b, errs, times in rows:
        cells = " | ".join(f"{e:.1%}" for e in errs)
        print(f"| {m} | {b} | {cells} | " + " / ".join(f"{t:.1f}" for t in times) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
