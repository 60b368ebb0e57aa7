"""Principled projection error (issue 17) for the materials of the accuracy tables.

For each material of bench_reconstruct_accuracy.MATERIALS: project (a) the analytic material
itself and (b) the sparse fit of it ("measured": `reconstruct.fit_brdf`, default basis,
lambda auto, from one noise-free `reconstruct.render` image of a sphere under the fit
environment) onto `reconstruct.principled`. Errors: relative RMSE of rho cos over the
hemisphere quadrature, and of sphere renders under the report's novel environments
(rig.pipeline.novel.NOVEL_ENVIRONMENTS), principled against its source. Last column:
the exported Mitsuba XML (principled BSDF) rendered by Mitsuba (16 px, 2 x 2048 spp, texels
replicated 4 x 4) against `reconstruct.render` of the principled material supersampled to
Mitsuba's pixel footprint, under 'sunset', i.e. what the Mitsuba export adds on top of the
projection, with the Monte Carlo noise of the mean.

    python bench/bench_principled.py [--size 64] [--env-height 64] [--materials ...]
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
from bench_reconstruct_accuracy import MATERIALS

from reconstruct import fit_brdf, render, render_sphere_normals
from reconstruct.principled import environment_errors, project_principled
from rig.exporters import write_material
from rig.pipeline.novel import NOVEL_ENVIRONMENTS
from sim.environments import make_environment


def mitsuba_export_error(material, env, size=16, spp=2048) -> tuple[float, float]:
    """(relative RMSE, Monte Carlo noise of the mean) of the exported XML rendered by Mitsuba
    (two seeds) against `reconstruct.render` supersampled 4 x 4 to Mitsuba's pixel footprint."""
    from sim.mitsuba import _mi, render_sphere_mitsuba

    mi = _mi()
    with tempfile.TemporaryDirectory() as d:
        path = write_material(material, "mitsuba", Path(d) / "m.xml")
        bsdf = mi.load_file(str(path)).shapes()[0].bsdf()
    m0, _ = render_sphere_mitsuba(bsdf, env, size=size, spp=spp, seed=0, upsample=4)
    m1, _ = render_sphere_mitsuba(bsdf, env, size=size, spp=spp, seed=1, upsample=4)
    fine = render(material, render_sphere_normals(4 * size), env)
    ours = fine.reshape(size, 4, size, 4, 3).mean(axis=(1, 3))
    c = -1 + (np.arange(size) + 0.5) * 2 / size
    x, y = np.meshgrid(c, -c)
    inside = np.hypot(x, y) < 1 - 2.0 / size
    ref = np.linalg.norm(ours[inside])
    err = np.linalg.norm(0.5 * (m0 + m1)[inside] - ours[inside]) / ref
    return float(err), float(0.5 * np.linalg.norm(m0[inside] - m1[inside]) / ref)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=64)
    ap.add_argument("--env-height", type=int, default=64)
    ap.add_argument("--fit-env", default="studio")
    ap.add_argument("--materials", default=",".join(MATERIALS))
    args = ap.parse_args(argv)
    novel = {k: make_environment(k, height=32, seed=0) for k in NOVEL_ENVIRONMENTS}
    fit_env = make_environment(args.fit_env, height=args.env_height, seed=0)
    normals = render_sphere_normals(args.size)
    print(
        f"machine: {machine()}; sparse fits from one {args.size}x{args.size} sphere under "
        f"{args.fit_env!r} ({args.env_height}x{2 * args.env_height}); novel: "
        f"{', '.join(novel)} (48 px spheres, maps 32x64)"
    )
    head = " | ".join(
        [
            "material",
            "source",
            "hemisphere",
            *novel,
            "mitsuba export (sunset; noise)",
            "principled parameters",
            "projection time (s)",
        ]
    )
    print(f"| {head} |")
    print("|" + "---|" * (6 + len(novel) - 1))
    for name in args.materials.split(","):
        true = MATERIALS[name]
        image = render(true, normals, fit_env)
        sources = {"analytic": true, "sparse fit": fit_brdf(image, normals, fit_env, rng=0)}
        for label, src in sources.items():
            t = time.perf_counter()
            fit = project_principled(src)
            dt = time.perf_counter() - t
            errs = environment_errors(src, fit.material, novel)
            mi_err, mi_noise = mitsuba_export_error(fit.material, novel["sunset"])
            m = fit.material
            params = (
                f"base ({', '.join(f'{c:.3f}' for c in m.base_color)}), metal "
                f"{m.base_metalness:.2f}, spec {m.specular_weight:.2f}, r "
                f"{m.specular_roughness:.3f}, ior {m.specular_ior:.2f}, coat "
                f"{m.coat_weight:.2f}/{m.coat_roughness:.2f}"
            )
            cells = [
                name,
                label,
                f"{fit.hemisphere_rel_rmse:.3f}",
                *(f"{errs[k]:.3f}" for k in novel),
                f"{mi_err:.3f} ({mi_noise:.3f})",
                params,
                f"{dt:.1f}",
            ]
            print("| " + " | ".join(cells) + " |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
