"""Issue 22: one image, every material, never refused: the single-image fit on a material suite.

For each material (analytic: rough and sharp dielectrics of `reconstruct.principled` (real Fresnel
through its Schlick F0 from the IOR), a tinted conductor, a retro-reflective fabric; rendered by
Mitsuba 3: `roughplastic` (a dielectric coat over a diffuse base, full Fresnel) rough and sharp,
`roughconductor` with the measured complex IOR of Cu and Au, `principled` with a clear coat)
an orthographic sphere under the fit map (a natural map with a sun) is fitted from that ONE
image by `rig reconstruct --image` (in process, the CLI's defaults: the ``principled_residual``
basis), then rendered by `reconstruct.render` under two other maps and compared with the truth
rendered there (Mitsuba for the Mitsuba materials), relative RMSE over interior pixels, unscaled.
Columns: the CLI's exit code (refused = non-zero), the negative fraction on the MERL grid
(`reconstruct.metrics.negative_fraction_merl`), the novel-map errors, the same for the
9-parameter principled least-squares peer (`reconstruct.hybrid.fit_base` alone on the same
image) and, with ``--old``, the previous default (``--basis halfdiff``, the penalty refit).

Truths converged: Mitsuba at ``--spp`` (novel maps: the mean of two renders; "truth noise" the
RMSE of that mean), cached under ``--cache``; the analytic truths and every scored render by
`reference_render` (pixel footprint, the sun as sub-texels).

    python bench/bench_single_image.py [--size 64] [--env-height 64] [--spp 4096] [--old]
                                       [--centre] [--cache DIR|none] [--materials A,B]
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import io
import json
import os
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine

from capture.exr import write_exr
from reconstruct import CookTorrance, render, render_sphere_normals
from reconstruct.brdf import _Isotropic
from reconstruct.brdffile import load_brdf
from reconstruct.envmap import Environment
from reconstruct.hybrid import fit_base
from reconstruct.metrics import negative_fraction_merl
from reconstruct.principled import Principled
from reconstruct.quadrature import BRIGHT_TEXEL, SUB_TEXELS, reference_lighting
from rig.cli import main as rig_main
from sim.environments import make_environment


@dataclass(frozen=True)
class RetroFabric(_Isotropic):
    """A retro-reflective fabric: Lambertian plus a back-scattering lobe around wi = wo,
    k exp((wi.wo - 1) / s^2) / (pi s^2) (reciprocal: a function of wi.wo; it reflects ~2 k cos
    theta_o). k = 0.25: directional albedo <= 0.85 (with k = 0.35, the earlier value, the
    red channel's reached 1.05 at normal view: an implausible input, whose faithful fit the
    plausibility gate refuses)."""

    diffuse: tuple = (0.35, 0.08, 0.06)
    retro: float = 0.25
    width: float = 0.25

    def terms(self, ci, co, dot):
        lobe = np.exp((dot - 1.0) / self.width**2) / (np.pi * self.width**2)
        return [(1.0 / np.pi, self.diffuse), (lobe, (self.retro,) * 3)]


ANALYTIC = {
    "dielectric rough (ior 1.5)": Principled(base_color=(0.55, 0.25, 0.1), specular_roughness=0.5),
    "dielectric sharp (ior 1.5)": Principled(base_color=(0.1, 0.2, 0.45), specular_roughness=0.2),
    "dielectric sharp (ior 1.7)": Principled(
        base_color=(0.05, 0.05, 0.05), specular_roughness=0.15, specular_ior=1.7
    ),
    "conductor (Schlick tint)": CookTorrance(0.0, (0.95, 0.64, 0.54), 0.15, "schlick"),
    "retro-reflective fabric": RetroFabric(),
}
MITSUBA = {
    "mi roughplastic a=0.3": {"type": "roughplastic", "distribution": "ggx", "alpha": 0.3,
                              "int_ior": 1.49, "diffuse_reflectance": {"type": "rgb",
                              "value": [0.5, 0.2, 0.1]}},
    "mi roughplastic a=0.05": {"type": "roughplastic", "distribution": "ggx", "alpha": 0.05,
                               "int_ior": 1.49, "diffuse_reflectance": {"type": "rgb",
                               "value": [0.1, 0.25, 0.5]}},
    "mi roughconductor Cu a=0.15": {"type": "roughconductor", "distribution": "ggx",
                                    "alpha": 0.15, "material": "Cu"},
    "mi roughconductor Au a=0.05": {"type": "roughconductor", "distribution": "ggx",
                                    "alpha": 0.05, "material": "Au"},
    "mi principled + clearcoat": {"type": "principled", "base_color": {"type": "rgb",
                                  "value": [0.6, 0.1, 0.1]}, "roughness": 0.5, "metallic": 0.0,
                                  "clearcoat": 1.0, "clearcoat_gloss": 0.8},
}  # fmt: skip


def rel(a, ref, mask) -> float:
    return float(np.linalg.norm(a[mask] - ref[mask]) / np.linalg.norm(ref[mask]))


# ---------------------------------------------------------------------------------------------
# converged reference renders: what a camera pixel integrates, to well below the errors scored

#: sub-pixels a side of the reference renders (a pixel integrates its footprint on the sphere)
SUB_PIXELS = 4
REFINE = 0.05  # 2 x 2 sub-pixels spread more than this: SUB_PIXELS x SUB_PIXELS


def footprint_normals(size: int, sub: int = SUB_PIXELS) -> np.ndarray:
    """Unit-sphere normals (size sub, size sub, 3) at the sub-pixel centres (0 outside)."""
    return render_sphere_normals(size * sub)


def reference_render(brdf, env: Environment, size: int, sub: int = SUB_PIXELS) -> np.ndarray:
    """(size, size, 3) orthographic sphere image of ``brdf`` under ``env``: each pixel the mean
    of its footprint (as a camera pixel and Mitsuba's box filter integrate): 2 x 2 sub-pixels,
    and ``sub`` x ``sub`` where those 4 differ by more than `REFINE` of their mean (a sharp
    highlight); every sub-pixel under `reconstruct.quadrature.reference_lighting` (the sun as
    sub-texels, dim texels merged)."""
    lights = reference_lighting(env)

    def footprint(k, rows):  # (len(rows), k * k, 3) sub-pixel radiance of pixel indices rows
        n = footprint_normals(size, k).reshape(size, k, size, k, 3).transpose(0, 2, 1, 3, 4)
        n = n.reshape(size * size, k * k, 3)[rows].reshape(-1, 3)
        inside = np.linalg.norm(n, axis=1) > 0.5
        out = np.zeros(n.shape)
        out[inside] = render(brdf, n[inside], lights)
        return out.reshape(len(rows), k * k, 3)

    every = np.arange(size * size)
    two = footprint(2, every)
    img = two.mean(axis=1)
    mean = np.maximum(img.sum(axis=1), 1e-300)
    refine = np.flatnonzero((two.sum(axis=2).max(1) - two.sum(axis=2).min(1)) > REFINE * mean)
    if refine.size:
        img[refine] = footprint(sub, refine).mean(axis=1)
    return img.reshape(size, size, 3)


def _cache_dir() -> Path:
    root = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(root) / "rig" / "bench_single_image"


def cached(key: dict, make, cache: Path | None):
    """``make()`` (an array), stored under ``cache`` by a hash of ``key`` (None: not stored)."""
    if cache is None:
        return make()
    name = hashlib.sha256(json.dumps(key, sort_keys=True, default=str).encode()).hexdigest()[:24]
    path = cache / f"{name}.npy"
    if path.exists():
        return np.load(path, allow_pickle=False)
    out = make()
    cache.mkdir(parents=True, exist_ok=True)
    np.save(path.with_suffix(".tmp.npy"), out)
    os.replace(path.with_suffix(".tmp.npy"), path)
    return out


def cli_fit(d: Path, image, normals, env, extra=()):
    write_exr(d / "i.exr", image.astype(np.float32))
    out = d / "m.npz"
    if out.exists():
        out.unlink()
    err = io.StringIO()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
        rc = rig_main(["reconstruct", "--image", str(d / "i.exr"), "--normals",
                       str(d / "n.exr"), "--env", str(d / "env.exr"), "--out", str(out),
                       "--progress", "none", "--seed", "0", *extra])  # fmt: skip
    return rc, (load_brdf(out) if out.exists() else None), err.getvalue().strip()


def truths_for(name, envs, args, size, interior, cache):
    """{map: truth image}, the truth's own noise (relative RMSE of the novel-map truths used:
    the mean of two independent Mitsuba renders; 0 for the analytic materials, whose reference
    render is deterministic)."""
    if name in MITSUBA:
        from sim.mitsuba import render_sphere_mitsuba

        def mi(k, seed):
            key = {"bsdf": MITSUBA[name], "map": k, "height": args.env_height, "size": size,
                   "spp": args.spp, "seed": seed, "upsample": 4}  # fmt: skip
            return cached(key, lambda: render_sphere_mitsuba(
                MITSUBA[name], envs[k], size=size, spp=args.spp, seed=seed, upsample=4)[0],
                cache)  # fmt: skip

        truth, noise = {args.fit_env: mi(args.fit_env, 0)}, 0.0
        for k in envs:
            if k == args.fit_env:
                continue
            a, b = mi(k, 0), mi(k, 1)
            truth[k] = 0.5 * (a + b)
            noise = max(noise, rel(a, b, interior) / 2)  # per image / sqrt 2: the mean's
        return truth, noise
    truth = {}
    for k, env in envs.items():
        key = {"brdf": repr(ANALYTIC[name]), "map": k, "height": args.env_height, "size": size,
               "sub": SUB_PIXELS, "bright": BRIGHT_TEXEL, "sub_texels": SUB_TEXELS,
               "refine": REFINE, "lights": "reference_lighting 1e-4 (2)"}  # fmt: skip
        truth[k] = cached(key, lambda env=env: reference_render(ANALYTIC[name], env, size), cache)
    return truth, 0.0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=64)
    ap.add_argument("--env-height", type=int, default=64)
    ap.add_argument("--spp", type=int, default=4096)
    ap.add_argument("--fit-env", default="sunny")
    ap.add_argument("--novel", default="sunset,studio")
    ap.add_argument("--materials", default=None, help="comma-separated subset")
    ap.add_argument("--old", action="store_true", help="also the previous default (halfdiff)")
    ap.add_argument("--centre", action="store_true",
                    help="also score the fit by a pixel-centre render (one term per texel)")  # fmt: skip
    ap.add_argument("--cache", default=str(_cache_dir()),
                    help="folder of the cached truth renders ('none': render every time)")  # fmt: skip
    ap.add_argument(
        "--basis-param",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="passed to rig reconstruct (e.g. n_theta_d=4: theta_d hats)",
    )
    args = ap.parse_args(argv)
    cache = None if args.cache == "none" else Path(args.cache)
    novel = args.novel.split(",")
    envs = {k: make_environment(k, height=args.env_height, seed=0)
            for k in [args.fit_env, *novel]}  # fmt: skip
    normals = render_sphere_normals(args.size)
    c = -1 + (np.arange(args.size) + 0.5) * 2 / args.size
    x, y = np.meshgrid(c, -c)
    interior = np.sqrt(x * x + y * y) < 1 - 2.0 / args.size
    # the fit sees the pixels whose whole footprint is on the sphere (a silhouette pixel is
    # partly background in every truth, but its normal map says "inside"); scored: interior
    normals[np.sqrt(x * x + y * y) >= 1 - np.sqrt(2) / args.size] = 0.0
    mask = np.linalg.norm(normals, axis=2) > 0.5
    names = list(ANALYTIC) + list(MITSUBA)
    if args.materials:
        names = [n for n in names if n in args.materials.split(",")]
    print(f"machine: {machine()}; sphere {args.size}x{args.size}, maps {args.env_height}x"
          f"{2 * args.env_height}; truths: Mitsuba {args.spp} spp (maps replicated 4x4; novel "
          f"maps: mean of 2 renders), analytic by the reference render ({SUB_PIXELS}x"
          f"{SUB_PIXELS} sub-pixels where 2x2 spread > {REFINE:g}, texels above {BRIGHT_TEXEL:g} "
          f"of the power split {SUB_TEXELS}x{SUB_TEXELS}, dim ones merged at 1e-4); fit from one image under {args.fit_env!r} (the truth "
          f"there), scored unscaled under {', '.join(novel)} by the same reference render; "
          f"rig reconstruct basis params {args.basis_param or 'default'}")  # fmt: skip
    head = (f"| material | exit | MERL neg | fit {' / '.join(novel)} | peer {' / '.join(novel)} "
            f"|{' old exit | old neg | old ' + ' / '.join(novel) + ' |' if args.old else ''} "
            f"fit, pixel-centre render {' / '.join(novel)} | theta_d seen | hybrid's base | "
            "truth noise | time |")  # fmt: skip
    print(head)
    print("|" + "---|" * (head.count("|") - 1))
    rows = []

    def score(brdf):
        ref = [rel(reference_render(brdf, envs[k], args.size), truth[k], interior) for k in novel]
        centre = []
        for k in novel if args.centre else ():
            got = np.zeros_like(truth[k])
            got[mask] = render(brdf, normals[mask], envs[k])
            centre.append(rel(got, truth[k], interior))
        return ref, centre or [float("nan")] * len(novel)

    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        write_exr(d / "env.exr", envs[args.fit_env].radiance.astype(np.float32))
        write_exr(d / "n.exr", normals.astype(np.float32))
        for name in names:
            truth, noise = truths_for(name, envs, args, args.size, interior, cache)
            t0 = time.perf_counter()
            extra = [a for kv in args.basis_param for a in ("--basis-param", kv)]
            rc, fit, err = cli_fit(d, truth[args.fit_env], normals, envs[args.fit_env], extra)
            dt = time.perf_counter() - t0
            errs, centre = [float("nan")] * len(novel), [float("nan")] * len(novel)
            neg = float("nan")
            if fit is not None:
                neg = negative_fraction_merl(fit)
                errs, centre = score(fit)
            base = fit_base(
                truth[args.fit_env][mask],
                normals[mask],
                envs[args.fit_env],
                rng=0,
                parameters="all",
            )
            peer = [rel(reference_render(base.material, envs[k], args.size), truth[k], interior)
                    for k in novel]  # fmt: skip
            old = ""
            if args.old:
                orc, ofit, _ = cli_fit(d, truth[args.fit_env], normals, envs[args.fit_env],
                                       ("--basis", "halfdiff"))  # fmt: skip
                oe = score(ofit)[0]
                old = (f" {orc} | {negative_fraction_merl(ofit):.2%} | "
                       f"{' / '.join(f'{100 * e:.1f}%' for e in oe)} |")  # fmt: skip
            td = fit.settings["coverage"]["theta_d_observed_deg"] if fit is not None else [0, 0]
            m = (
                fit.basis.material
                if fit is not None and hasattr(fit.basis, "material")
                else base.material
            )
            rows.append((rc, neg, errs, peer))
            print(f"| {name} | {rc} | {neg:.2%} | {' / '.join(f'{100 * e:.1f}%' for e in errs)} "
                  f"| {' / '.join(f'{100 * e:.1f}%' for e in peer)} |{old} "
                  f"{' / '.join(f'{100 * e:.1f}%' for e in centre)} | "
                  f"{td[0]:.0f}-{td[1]:.0f} deg | metal {m.base_metalness:.2f}, r "
                  f"{m.specular_roughness:.2f}, ior {m.specular_ior:.2f}, coat "
                  f"{m.coat_weight:.2f} | {100 * noise:.1f}% | {dt:.0f} s |", flush=True)  # fmt: skip
            if rc != 0:
                print(f"  refused: {err}", flush=True)
    fit_e = [e for r in rows for e in r[2]]
    peer_e = [e for r in rows for e in r[3]]
    print(f"\nrefused {sum(r[0] != 0 for r in rows)} of {len(rows)}; MERL negative at most "
          f"{max(r[1] for r in rows):.2%}; novel-map error over materials x maps: worst "
          f"{100 * max(fit_e):.1f}%, median {100 * np.median(fit_e):.1f}%; principled peer: "
          f"worst {100 * max(peer_e):.1f}%, median {100 * np.median(peer_e):.1f}%")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
