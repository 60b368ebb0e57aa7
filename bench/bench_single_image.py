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

    python bench/bench_single_image.py [--size 64] [--env-height 64] [--spp 256] [--old]
"""

from __future__ import annotations

import argparse
import contextlib
import io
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
from reconstruct.hybrid import fit_base
from reconstruct.metrics import negative_fraction_merl
from reconstruct.principled import Principled
from rig.cli import main as rig_main
from sim.environments import make_environment


@dataclass(frozen=True)
class RetroFabric(_Isotropic):
    """A retro-reflective fabric: Lambertian plus a back-scattering lobe around wi = wo,
    k exp((wi.wo - 1) / s^2) (reciprocal: a function of wi.wo), and a weak forward sheen."""

    diffuse: tuple = (0.35, 0.08, 0.06)
    retro: float = 0.35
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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=64)
    ap.add_argument("--env-height", type=int, default=64)
    ap.add_argument("--spp", type=int, default=256)
    ap.add_argument("--fit-env", default="sunny")
    ap.add_argument("--novel", default="sunset,studio")
    ap.add_argument("--materials", default=None, help="comma-separated subset")
    ap.add_argument("--old", action="store_true", help="also the previous default (halfdiff)")
    ap.add_argument(
        "--basis-param",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="passed to rig reconstruct (e.g. n_theta_d=4: theta_d hats)",
    )
    args = ap.parse_args(argv)
    novel = args.novel.split(",")
    envs = {k: make_environment(k, height=args.env_height, seed=0)
            for k in [args.fit_env, *novel]}  # fmt: skip
    normals = render_sphere_normals(args.size)
    c = -1 + (np.arange(args.size) + 0.5) * 2 / args.size
    x, y = np.meshgrid(c, -c)
    interior = np.sqrt(x * x + y * y) < 1 - 2.0 / args.size
    mask = np.linalg.norm(normals, axis=2) > 0.5
    names = list(ANALYTIC) + list(MITSUBA)
    if args.materials:
        names = [n for n in names if n in args.materials.split(",")]
    print(f"machine: {machine()}; sphere {args.size}x{args.size}, maps {args.env_height}x"
          f"{2 * args.env_height}, Mitsuba {args.spp} spp (maps replicated 4x4); fit from one "
          f"image under {args.fit_env!r}, scored unscaled under {', '.join(novel)}; "
          f"rig reconstruct basis params {args.basis_param or 'default'}")  # fmt: skip
    head = (f"| material | exit | MERL neg | fit {' / '.join(novel)} | peer {' / '.join(novel)} "
            f"|{' old exit | old neg | old ' + ' / '.join(novel) + ' |' if args.old else ''} "
            "theta_d seen | hybrid's base | truth noise | time |")  # fmt: skip
    print(head)
    print("|" + "---|" * (head.count("|") - 1))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        write_exr(d / "env.exr", envs[args.fit_env].radiance.astype(np.float32))
        write_exr(d / "n.exr", normals.astype(np.float32))
        for name in names:
            if name in MITSUBA:
                from sim.mitsuba import render_sphere_mitsuba

                truth = {k: render_sphere_mitsuba(MITSUBA[name], env, size=args.size,
                                                  spp=args.spp, seed=0, upsample=4)[0]
                         for k, env in envs.items()}  # fmt: skip
                again = render_sphere_mitsuba(MITSUBA[name], envs[novel[0]], size=args.size,
                                              spp=args.spp, seed=1, upsample=4)[0]  # fmt: skip
                noise = rel(again, truth[novel[0]], interior) / np.sqrt(2)  # per image
            else:
                truth = {k: render(ANALYTIC[name], normals, env) for k, env in envs.items()}
                noise = 0.0
            t0 = time.perf_counter()
            extra = [a for kv in args.basis_param for a in ("--basis-param", kv)]
            rc, fit, err = cli_fit(d, truth[args.fit_env], normals, envs[args.fit_env], extra)
            dt = time.perf_counter() - t0
            errs, neg = [float("nan")] * len(novel), float("nan")
            if fit is not None:
                neg = negative_fraction_merl(fit)
                for i, k in enumerate(novel):
                    got = np.zeros_like(truth[k])
                    got[mask] = render(fit, normals[mask], envs[k])
                    errs[i] = rel(got, truth[k], interior)
            base = fit_base(
                truth[args.fit_env][mask],
                normals[mask],
                envs[args.fit_env],
                rng=0,
                parameters="all",
            )
            peer = [rel(render(base.material, normals, envs[k]), truth[k], interior)
                    for k in novel]  # fmt: skip
            old = ""
            if args.old:
                orc, ofit, _ = cli_fit(d, truth[args.fit_env], normals, envs[args.fit_env],
                                       ("--basis", "halfdiff"))  # fmt: skip
                oe = []
                for k in novel:
                    got = np.zeros_like(truth[k])
                    got[mask] = render(ofit, normals[mask], envs[k])
                    oe.append(rel(got, truth[k], interior))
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
