"""Issue 11: the default simulated session's material against the true one, cause by cause.

Fits the frames of a processed, calibrated default session (``rig run --sim --session S``, or
``rig capture`` + ``process`` + ``calibrate``) exactly as ``rig reconstruct --session`` does, with
one cause of error at a time switched back to how rig handled it before issue 11:

* colour space: the fit (ACEScg, the processed frames' space) compared with the simulator's
  linear-sRGB material as if both were one space (before) vs converted (after);
* near field: LEDs as distant lights from the object centre (before) vs `NearLights` from the
  calibrated positions and each pixel's surface point (after);
* weighting: every row alike, so frames count by brightness (before) vs inverse noise variance
  (after);
* perspective views: orthographic (0, 0, 1) views (before) vs the calibrated camera's rays;
* silhouette margin: pixels within 2.5 px of the outline left out (after) or fitted (before).

The session's calibration is used as it is (normals, probe map): the effect of the sphere-normal
threshold and of the probe's compact-source fix is measured by running this script on sessions
calibrated before and after them (docs/benchmarks.md).

Figures, each unscaled in one colour space: novel-lighting relative RMSE vs the true material
under the report's environments (sunny, sunset), white-furnace albedo at normal incidence as a
ratio to the truth's per channel, the per-frame fit error (median and max over the training
frames, unweighted) and the fraction of negative rho values on the MERL grid. The per-channel
least-squares factor of the novel render is printed as a diagnostic.

Run: python bench/bench_radiometry.py --session s1 [--sessions-dir sessions] [--rows all]
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _machine import machine

import rig.pipeline.frames as sources
from reconstruct.bases import DEFAULT_BASIS, make_basis
from reconstruct.brdf import make_brdf
from reconstruct.metrics import frame_errors, negative_fraction_merl, novel_lighting_error
from reconstruct.multiframe import fit_frames
from reconstruct.plausibility import plausibility
from rig.pipeline.frames import DEFAULT_FRAME_PIXELS, frames_from_session
from sim.environments import make_environment

NOVEL = ("sunny", "sunset")
MARGIN_PX = sources.SILHOUETTE_MARGIN_PX
ROWS = {
    # name: (compare in one space, near field, noise weights, perspective views, margin)
    "before (all causes)": (False, False, False, True, False),
    "colour space only fixed": (True, False, False, True, False),
    "near field only fixed": (False, True, False, True, False),
    "weighting only fixed": (False, False, True, True, False),
    "silhouette margin only": (False, False, False, True, True),
    "all fixed (rig today)": (True, True, True, True, True),
    "all but perspective views (orthographic)": (True, True, True, False, True),
    "all but near field (distant LEDs)": (True, False, True, True, True),
    "all but noise weights (uniform)": (True, True, False, True, True),
    "all but the silhouette margin": (True, True, True, True, False),
}


def session_frames(root: Path, near: bool, weights: bool, views: bool, margin: bool):
    sources.SILHOUETTE_MARGIN_PX = MARGIN_PX if margin else 0.0
    args = SimpleNamespace(sessions_dir=str(root.parent), session=root.name,
                           pixels=DEFAULT_FRAME_PIXELS, seed=0, env_height=None)  # fmt: skip
    inp = frames_from_session(args)
    frames = inp.frames
    if not near and frames.lights is not None:
        frames.lights = {**frames.lights, "positions": None}
    if not weights:
        frames.noise = None
    if not views:
        frames.views = None
    return inp, frames


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--session", required=True)
    p.add_argument("--sessions-dir", default="sessions")
    p.add_argument("--rows", default="all", help="comma-separated row names, or all")
    args = p.parse_args(argv)
    root = Path(args.sessions_dir) / args.session
    mat = dict(json.loads((root / "truth" / "scene.json").read_text())["object"]["material"])
    space = mat.pop("colour_space", "linear-sRGB")
    truth = make_brdf(mat.pop("model"), **mat)
    truth_albedo = plausibility(truth).albedo[0]
    envs = {n: make_environment(n, height=32, seed=0) for n in NOVEL}
    rows = ROWS if args.rows == "all" else {k: ROWS[k] for k in args.rows.split(",")}
    print(f"# {machine()}")
    print(f"# session {root}; truth {truth} in {space}")
    print("| case | novel sunny | novel sunset | albedo / truth (R, G, B) | per-frame median / max "
          "| pooled | negative (MERL grid) | channel factor sunny |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|")
    for name, (one_space, near, weights, views, margin) in rows.items():
        inp, frames = session_frames(root, near, weights, views, margin)
        fit = fit_frames(frames, make_basis(DEFAULT_BASIS)).brdf  # what rig reconstruct fits
        fit = replace(fit, colour_space=inp.colour_space)
        if not one_space:  # the old report: ACEScg numbers read as if they were linear sRGB
            fit = replace(fit, colour_space=space)
        novel = {n: novel_lighting_error(fit, truth, env, space=space) for n, env in envs.items()}
        albedo = plausibility(fit.in_space(space)).albedo[0] / truth_albedo
        fe = frame_errors(fit, frames)
        neg = negative_fraction_merl(fit)
        print(f"| {name} | {novel['sunny'].rel_rmse:.2%} | {novel['sunset'].rel_rmse:.2%} | "
              f"{', '.join(f'{a:.3f}' for a in albedo)} | {fe.median:.2%} / {fe.max:.2%} | "
              f"{fe.pooled:.2%} | {neg:.2%} | "
              f"{', '.join(f'{f:.3f}' for f in novel['sunny'].channel_factor)} |", flush=True)  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
