"""Issue 27: the RGL .bsdf export rendered by Mitsuba 3, and the principled projection of MERL
tables of rig's own principled materials (canonical parameters held).

Table 1: each BRDF written as an RGL tensor file (`rig.exporters.rgl`, 64 x 64 vertices, 24
incident elevations, NDF GGX from the principled projection's roughness or the model's own)
and rendered by Mitsuba's ``measured`` BSDF on a unit sphere (`sim.mitsuba`, 2 seeds) against
`reconstruct.render` of the same BRDF (the `rig render` renderer) supersampled 4 x 4 to
Mitsuba's pixel footprint, the map's texels replicated 4 x 4 for Mitsuba (so both integrate
the same piecewise-constant lighting, as bench_principled.py does), interior pixels; the
relative RMSE, the Monte Carlo noise of the two-seed mean, and the RMSE with that noise taken
out in quadrature. Table 2: `tabulate_merl` of principled materials, projected with the
default quadrature and starts (`project_principled`); relative RMSE of rho cos, the free fit's,
the held set, the parameters and the largest relative parameter error against the truth.

    python bench/bench_measured_exports.py [--spp 1024] [--size 24] [--session-brdf PATH]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _machine import machine

from reconstruct.brdffile import load_brdf
from reconstruct.merl import tabulate_merl
from reconstruct.principled import Principled, project_principled
from reconstruct.render import render, render_sphere_normals
from rig.exporters.rgl import rgl_for, rgl_tables, write_rgl
from sim.environments import make_environment

PLASTIC = Principled(base_color=(0.5, 0.25, 0.1), specular_roughness=0.45, specular_ior=1.5)
METAL = Principled(base_color=(0.9, 0.6, 0.3), base_metalness=1.0, specular_roughness=0.5)
PROJECTED = {
    "plastic r=0.45 (issue)": PLASTIC,
    "plastic r=0.3": Principled(base_color=(0.2, 0.5, 0.3), specular_roughness=0.3),
    "gold r=0.3": Principled(
        base_color=(1.0, 0.77, 0.34), base_metalness=1.0, specular_roughness=0.3
    ),
    "metal r=0.5": METAL,
    "coated plastic c=0.6 r=0.3": Principled(
        base_color=(0.2, 0.4, 0.6), specular_roughness=0.6, coat_weight=0.6, coat_roughness=0.3
    ),
    "coated metal c=0.8 r=0.15": Principled(
        base_color=(0.9, 0.6, 0.3),
        base_metalness=1.0,
        specular_roughness=0.5,
        coat_weight=0.8,
        coat_roughness=0.15,
    ),
    "coated plastic c=1 r=0.2": Principled(
        base_color=(0.2, 0.4, 0.6), specular_roughness=0.6, coat_weight=1.0, coat_roughness=0.2
    ),
}
KEYS = (
    "base_metalness",
    "specular_weight",
    "specular_ior",
    "specular_roughness",
    "coat_weight",
    "coat_roughness",
)


def mitsuba_vs_rig(path, brdf, env, size, spp, variant="scalar_rgb"):
    from sim.mitsuba import render_sphere_mitsuba

    bsdf = {"type": "measured", "filename": str(path)}
    k = 4  # texels replicated 4 x 4 for Mitsuba, ours supersampled 4 x 4 (bench_principled)
    m0, _ = render_sphere_mitsuba(
        bsdf, env, size=size, spp=spp, seed=0, upsample=k, variant=variant
    )
    m1, _ = render_sphere_mitsuba(
        bsdf, env, size=size, spp=spp, seed=1, upsample=k, variant=variant
    )
    fine = render(brdf, render_sphere_normals(k * size), env)
    ours = fine.reshape(size, k, size, k, 3).mean(axis=(1, 3))
    c = -1 + (np.arange(size) + 0.5) * 2 / size
    x, y = np.meshgrid(c, -c)
    inside = np.hypot(x, y) < 1 - 2.0 / size
    ref = np.linalg.norm(ours[inside])
    err = np.linalg.norm(0.5 * (m0 + m1)[inside] - ours[inside]) / ref
    noise = 0.5 * np.linalg.norm((m0 - m1)[inside]) / ref
    return err, noise, float(np.sqrt(max(err**2 - noise**2, 0.0)))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spp", type=int, default=1024)
    ap.add_argument("--size", type=int, default=24)
    ap.add_argument("--session-brdf", default=None)
    ap.add_argument("--skip-projection", action="store_true")
    args = ap.parse_args(argv)
    print(f"machine: {machine()}")
    sources = {
        "GGX plastic (analytic)": (PLASTIC, rgl_tables(PLASTIC, 0.45**2)),
        "MERL-format metal (table)": None,
        "MERL-format plastic (table)": None,
    }
    t_metal, t_plastic = tabulate_merl(METAL), tabulate_merl(PLASTIC)
    sources["MERL-format metal (table)"] = (t_metal, rgl_tables(t_metal, 0.25))
    sources["MERL-format plastic (table)"] = (t_plastic, rgl_tables(t_plastic, 0.45**2))
    if args.session_brdf:
        b = load_brdf(args.session_brdf)
        fit = project_principled(b, theta_d_max_deg=48.0)
        sources["default session fit (rgl_for)"] = (
            b.in_space("linear-sRGB"),
            rgl_for(b, fit.material),
        )
    envs = {k: make_environment(k, height=32, seed=0) for k in ("overcast", "sunset")}
    print(
        f"\nTable 1: Mitsuba `measured` vs reconstruct.render, {args.size} px, 2 x {args.spp} spp, maps 32x64"
    )
    print("| BRDF | variant | environment | rel RMSE | noise of mean | RMSE without noise |")
    print("|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as d:
        for name, (brdf, tables) in sources.items():
            path = write_rgl(Path(d) / "m.bsdf", tables)
            for env_name, env in envs.items():
                err, noise, net = mitsuba_vs_rig(path, brdf, env, args.size, args.spp)
                print(f"| {name} | scalar_rgb | {env_name} | {err:.4f} | {noise:.4f} | {net:.4f} |")
    if args.skip_projection:
        return 0
    print("\nTable 2: principled projection of MERL tables (default quadrature and starts)")
    print(
        "| material | error | free error | held set | parameters | max rel param error | time (s) |"
    )
    print("|---|---|---|---|---|---|---|")
    for name, truth in PROJECTED.items():
        t0 = time.perf_counter()
        fit = project_principled(tabulate_merl(truth))
        dt = time.perf_counter() - t0
        m = fit.material
        errs = [np.max(np.abs(np.array(m.base_color) / np.array(truth.base_color) - 1))]
        for k in ("specular_roughness", "specular_ior"):
            errs.append(abs(getattr(m, k) / getattr(truth, k) - 1))
        if truth.coat_weight > 0:
            errs += [
                abs(m.coat_weight / truth.coat_weight - 1),
                abs(m.coat_roughness / truth.coat_roughness - 1),
            ]
        text = (
            "base ("
            + ", ".join(f"{c:.3f}" for c in m.base_color)
            + "), "
            + ", ".join(
                f"{k.replace('specular_', '').replace('base_', '')} {getattr(m, k):.3f}"
                for k in KEYS
            )
        )
        print(
            f"| {name} | {fit.hemisphere_rel_rmse:.4f} | {fit.free_rel_rmse:.4f} | "
            f"{fit.settings['held_set']} | {text} | {max(errs):.3f} | {dt:.1f} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
