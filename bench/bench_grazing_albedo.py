"""Directional albedo of a session's fitted BRDF at grazing views, against the simulator's truth
(issue 22), and the report's novel-lighting errors.

    python bench/bench_grazing_albedo.py SESSION_DIR [SESSION_DIR ...] [--brdf FILE.npz]

For each view angle theta_o (0, 30, 60, 75 deg) and channel: the directional albedo
a(wo) = integral over the hemisphere of rho(wi, wo) cos(theta_i) dwi, evaluated with each
BRDF's own ``eval`` on a Gauss-Legendre x midpoint quadrature (`hemisphere_quadrature`, 256 x
512 nodes: the truth's GGX lobe at roughness 0.25 converges to 1e-5 there), for the fitted file
(``reconstruct/brdf.npz``, in its own colour space) and the true material of ``truth/scene.json``
converted to the file's space (albedo is linear in rho: the conversion of the albedo is exact).
No scale is fitted. The novel-lighting errors are the report's (``reconstruct/report.json``,
unscaled, in the truth's space), or computed as the report does (`novel_lighting_error` on its
160 px sphere under its 32-row maps) for a ``--brdf`` file other than the session's; the coverage
the file records is printed beside them.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(1, str(Path(__file__).resolve().parent.parent))

from _machine import machine

from reconstruct.brdf import make_brdf
from reconstruct.brdffile import load_brdf
from reconstruct.colourspace import convert_rgb
from reconstruct.frames import from_spherical
from reconstruct.metrics import novel_lighting_error
from reconstruct.plausibility import hemisphere_quadrature
from rig.report.maps import REPORT_ENV_HEIGHT, SPHERE_SIZE
from sim.environments import make_environment

VIEWS_DEG = (0.0, 30.0, 60.0, 75.0)
NOVEL = ("sunny", "sunset", "studio")
#: the issue's bounds: albedo within 2% per channel, novel lighting <= 2%
ALBEDO_BOUND = 0.02
NOVEL_BOUND = 0.02


def directional_albedo(brdf, views_deg=VIEWS_DEG, n_theta: int = 256, n_phi: int = 512):
    """(V, C) directional albedo at view angles ``views_deg`` (azimuth 0) of ``brdf.eval``."""
    wi, w = hemisphere_quadrature(n_theta, n_phi)
    out = []
    for t in np.radians(np.asarray(views_deg, float)):
        wo = np.broadcast_to(from_spherical(t, 0.0), wi.shape)
        out.append(w @ np.asarray(brdf.eval(wi, wo), float))
    return np.asarray(out)


def session_table(root: Path, brdf: Path | None = None) -> tuple[list[str], bool]:
    fitted = load_brdf(brdf or root / "reconstruct" / "brdf.npz")
    truth_doc = json.loads((root / "truth" / "scene.json").read_text("utf-8"))["object"]
    mat = dict(truth_doc["material"])
    truth = make_brdf(mat.pop("model"), **mat)
    truth_space = truth_doc.get("colour_space", "linear-sRGB")
    a_fit = directional_albedo(fitted)
    a_true = convert_rgb(directional_albedo(truth), truth_space, fitted.colour_space)
    rel = a_fit / a_true - 1.0
    s = fitted.settings
    cov = s.get("coverage") or {}
    lines = [
        f"session {root}" + (f" (BRDF {brdf})" if brdf else "") + f": basis {s.get('basis')} "
        f"({fitted.basis.n_functions} functions), {s.get('frames', '?')} frames; the file's "
        f"colour space {fitted.colour_space}; observed theta_d "
        + (
            "not recorded"
            if "theta_d_observed_deg" not in cov
            else "{:.1f}-{:.1f} deg".format(*cov.get("theta_d_observed_deg", [0, 0]))
        ),
        "",
        "| view theta_o | fit albedo R / G / B | true albedo R / G / B | fit / truth - 1, R / G / B |",
        "|---|---|---|---|",
    ]
    for v, af, at, r in zip(VIEWS_DEG, a_fit, a_true, rel, strict=True):
        lines.append(
            f"| {v:g} deg | {' / '.join(f'{x:.4f}' for x in af)} | "
            f"{' / '.join(f'{x:.4f}' for x in at)} | {' / '.join(f'{100 * x:+.1f}%' for x in r)} |"
        )
    report = root / "reconstruct" / "report.json"
    if brdf is None and report.is_file():
        numbers = json.loads(report.read_text("utf-8"))
        novel = {m: numbers.get(f"novel.{m}.rel_rmse_vs_truth") for m in NOVEL}
        how = "the report's"
    else:
        novel = {m: novel_lighting_error(fitted, truth, make_environment(
            m, height=REPORT_ENV_HEIGHT, seed=0), size=SPHERE_SIZE, space=truth_space).rel_rmse
            for m in NOVEL}  # fmt: skip
        how = "as the report computes them"
    lines.append("")
    lines.append(
        f"novel lighting ({how}, unscaled): "
        + ", ".join(f"{m} " + ("n/a" if e is None else f"{100 * e:.1f}%") for m, e in novel.items())
    )
    worst_albedo = float(np.max(np.abs(rel)))
    worst_novel = max((e for e in novel.values() if e is not None), default=float("nan"))
    ok = worst_albedo <= ALBEDO_BOUND and worst_novel <= NOVEL_BOUND
    lines.append(
        f"worst albedo error {100 * worst_albedo:.1f}% (bound {100 * ALBEDO_BOUND:g}%), worst "
        f"novel-lighting error {100 * worst_novel:.1f}% (bound {100 * NOVEL_BOUND:g}%): "
        + ("met" if ok else "MISSED")
    )
    return lines, ok


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("sessions", nargs="+", type=Path, help="session folders (sessions/s1)")
    p.add_argument("--brdf", type=Path, help="a BRDF file to judge instead of the session's")
    args = p.parse_args(argv)
    print(machine())
    ok = True
    for root in args.sessions:
        lines, met = session_table(root, args.brdf)
        print()
        print("\n".join(lines))
        ok &= met
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
