"""Spatially varying fits on a simulated session against the simulator's truth (issue 12).

Usage: python bench/bench_svbrdf.py --brdf SESSION/reconstruct/brdf.npz --truth SESSION/truth

Albedo: the fitted albedo map (`rig reconstruct --session S --spatial ...`, converted from the
fit's colour space to the truth's through colour-science) against the simulator's albedo map at
the same pixel centres, per pixel relative error ||a_fit - a_true|| / ||a_true|| (RGB), median
and 90th percentile over the fitted pixels, overall and per truth region (0 base, 1 inlay).
Unscaled: no factor is fitted. Held-out relighting figures come from `rig validate`.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from capture.exr import read_exr
from reconstruct.colourspace import convert_rgb
from rig.pipeline.spatial import load_spatial


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--brdf", required=True)
    ap.add_argument("--truth", required=True, help="the session's truth/ folder")
    args = ap.parse_args(argv)
    sm = load_spatial(args.brdf)
    if sm is None:
        raise SystemExit(f"{args.brdf}: no spatial maps (fitted with --spatial off?)")
    truth = json.loads((Path(args.truth) / "scene.json").read_text())
    space = truth["object"]["colour_space"]
    print(f"model {sm.manifest['model']}, fit space {sm.mean.colour_space} -> truth {space}")
    for name, albedo in sm.albedo.items():
        angle = sm.angles[name]
        t = read_exr(Path(args.truth) / f"albedo-{angle:.2f}deg.exr")
        region = read_exr(Path(args.truth) / f"region-{angle:.2f}deg.exr")[..., 0]
        fitted = np.linalg.norm(albedo, axis=2) > 0
        a = convert_rgb(albedo[fitted].astype(float), sm.mean.colour_space, space)
        ref = t[fitted].astype(float)
        err = np.linalg.norm(a - ref, axis=1) / np.maximum(np.linalg.norm(ref, axis=1), 1e-12)
        reg = region[fitted]
        print(
            f"view {name}: {fitted.sum()} pixels; albedo error median {np.median(err):.2%}, "
            f"p90 {np.percentile(err, 90):.2%}"
        )
        for r, label in ((0, "base"), (1, "inlay")):
            sel = reg == r
            if sel.any():
                ratio = np.median(a[sel] / np.maximum(ref[sel], 1e-12), axis=0)
                print(
                    f"  {label}: {sel.sum()} px, median {np.median(err[sel]):.2%}, p90 "
                    f"{np.percentile(err[sel], 90):.2%}, median ratio R/G/B "
                    + " / ".join(f"{x:.3f}" for x in ratio)
                )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
