"""MERL table against its source (issue 27): the nearest lookup and the trilinear reader.

Each smooth analytic material is tabulated at the MERL bin centres (`tabulate_merl`) and the
table evaluated at uniform random direction pairs on the hemisphere (wi and wo independent,
uniform in solid angle); the error is the relative RMSE of rho cos(theta_i) against the
source over the pairs of each theta_i band.

    python bench/bench_merl_interpolation.py [--pairs 400000]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _machine import machine

from reconstruct import CookTorrance
from reconstruct.merl import INTERPOLATIONS, tabulate_merl
from reconstruct.principled import Principled

MATERIALS = {
    "plastic r=0.45 (issue 27)": Principled(
        base_color=(0.5, 0.25, 0.1), specular_roughness=0.45, specular_ior=1.5
    ),
    "metal r=0.3": Principled(
        base_color=(0.95, 0.7, 0.4), base_metalness=1.0, specular_roughness=0.3
    ),
    "coated plastic": Principled(
        base_color=(0.2, 0.4, 0.6), specular_roughness=0.5, coat_weight=1.0, coat_roughness=0.3
    ),
    "default scene (cook_torrance a=0.25)": CookTorrance((0.45, 0.2, 0.08), (0.04,) * 3, 0.25),
}
BANDS = ((0, 80), (0, 60), (60, 80), (80, 90), (0, 90))


class ReciprocalPart:
    """(rho(wi, wo) + rho(wo, wi)) / 2 of a BRDF: what a MERL table of it holds."""

    def __init__(self, brdf):
        self.brdf = brdf

    def eval(self, wi, wo):
        return 0.5 * (self.brdf.eval(wi, wo) + self.brdf.eval(wo, wi))


# the glTF clear coat takes n.v (not reciprocal): its table is scored against its reciprocal part
MATERIALS["coated plastic, reciprocal part"] = ReciprocalPart(MATERIALS["coated plastic"])


def hemisphere(rng, n):
    z, p = rng.uniform(0, 1, n), rng.uniform(0, 2 * np.pi, n)
    s = np.sqrt(1 - z * z)
    return np.stack([s * np.cos(p), s * np.sin(p), z], -1)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=400_000)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    wi, wo = hemisphere(rng, args.pairs), hemisphere(rng, args.pairs)
    theta_i = np.degrees(np.arccos(wi[:, 2]))
    print(f"machine: {machine()}; {args.pairs} uniform random (wi, wo) pairs")
    bands = [f"theta_i {lo}-{hi}" for lo, hi in BANDS]
    print("| material | reader | " + " | ".join(bands) + " | eval time (s) |")
    print("|---" * (len(bands) + 3) + "|")
    for name, src in MATERIALS.items():
        table = tabulate_merl(src)
        ref = src.eval(wi, wo) * wi[:, 2:]
        for interp in INTERPOLATIONS:
            t0 = time.perf_counter()
            got = table.with_interpolation(interp).eval(wi, wo) * wi[:, 2:]
            dt = time.perf_counter() - t0
            errs = []
            for lo, hi in BANDS:
                s = (theta_i >= lo) & (theta_i < hi)
                errs.append(np.linalg.norm(got[s] - ref[s]) / np.linalg.norm(ref[s]))
            print(
                f"| {name} | {interp} | " + " | ".join(f"{e:.4f}" for e in errs) + f" | {dt:.2f} |"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
