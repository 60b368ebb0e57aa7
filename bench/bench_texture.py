"""The exported albedo texture of a spatially varying fit against the simulator's truth (issue 12).

Usage: python bench/bench_texture.py --brdf SESSION/reconstruct/brdf.npz --scene SCENE.toml
       [--truth SESSION/truth] [--height 256]

The texture `rig brdf export --format mitsuba|gltf` writes (`rig.exporters.texture`: the fitted
albedo maps resampled with the session's calibrated normals and turntable axis) is compared, at
every seen texel, with the simulator's albedo at that object direction (`SimScene.albedo_at` of
the object at turntable angle 0: the texture's object frame): per texel ||a - a_true|| /
||a_true|| (RGB, linear sRGB, unscaled), median and 90th percentile, also weighted by texel solid
angle. With --truth the simulator's own camera-grid albedo maps go through the same resampling:
that error is the resampling and geometry part alone (calibrated normals and axis, n . v merge).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from capture.exr import read_exr
from reconstruct.sphere_texture import resample_views, texel_directions
from rig.exporters.texture import (
    TEXTURE_HEIGHT,
    normals_of_view,
    spatial_albedo_texture,
    turntable_geometry,
)


def _scene(path: str):
    from rig.config import load_config
    from sim.scene import load_scene

    return load_scene(path, load_config(None).lightstage.led_positions)


def _errors(values, seen, truth, height):
    err = np.linalg.norm(values - truth, axis=-1) / np.maximum(
        np.linalg.norm(truth, axis=-1), 1e-12
    )
    theta = np.pi * (np.arange(height) + 0.5) / height
    area = np.broadcast_to(np.sin(theta)[:, None], seen.shape)[seen]
    e = err[seen]
    order = np.argsort(e)
    cdf = np.cumsum(area[order]) / area.sum()
    weighted = e[order][np.searchsorted(cdf, 0.5)]
    return np.median(e), np.percentile(e, 90), weighted


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--brdf", required=True)
    ap.add_argument("--scene", required=True, help="the simulated scene TOML of the capture")
    ap.add_argument("--truth", help="the session's truth/ folder (resampling error alone)")
    ap.add_argument("--height", type=int, default=TEXTURE_HEIGHT)
    args = ap.parse_args(argv)
    scene = _scene(args.scene)
    if scene.shape != "sphere":
        raise SystemExit(f"{args.scene}: the texture parametrises a sphere, not a {scene.shape}")
    tex = spatial_albedo_texture(args.brdf, height=args.height)
    if tex is None:
        raise SystemExit(f"{args.brdf}: no spatial maps (fitted with --spatial off?)")
    d = texel_directions(args.height, 2 * args.height)
    truth = scene.albedo_at(d.reshape(-1, 3) * scene.radius, 0.0).reshape(d.shape)
    area = np.sin(np.pi * (np.arange(args.height) + 0.5) / args.height)[:, None] * np.ones(
        2 * args.height
    )
    print(f"{tex.source}")
    print(
        f"seen texels: {tex.seen.mean():.1%} (by solid angle {area[tex.seen].sum() / area.sum():.1%})"
    )
    med, p90, w = _errors(tex.albedo, tex.seen, truth, args.height)
    print(f"fitted maps -> texture vs truth: median {med:.2%}, p90 {p90:.2%}, "
          f"solid-angle median {w:.2%}")  # fmt: skip
    if args.truth:
        calib = Path(args.brdf).resolve().parent.parent / "calibration"
        axis, scale, _ = turntable_geometry(calib)
        from rig.pipeline.spatial import load_spatial

        sm = load_spatial(args.brdf)
        views = []
        for name in sm.albedo:
            angle = sm.angles[name]
            normals = read_exr(normals_of_view(calib, angle)).astype(float)
            views.append(
                (normals, read_exr(Path(args.truth) / f"albedo-{angle:.2f}deg.exr"), angle)
            )
        ref = resample_views(views, axis, args.height, scale=scale)
        med, p90, w = _errors(ref.values, ref.seen, truth, args.height)
        print(f"true maps -> texture vs truth (resampling + geometry): median {med:.2%}, "
              f"p90 {p90:.2%}, solid-angle median {w:.2%}")  # fmt: skip
        exact = [
            (read_exr(Path(args.truth) / f"normals-{a:.2f}deg.exr"), v, a) for _, v, a in views
        ]
        ref = resample_views(exact, [0.0, 1.0, 0.0], args.height)
        med, p90, w = _errors(ref.values, ref.seen, truth, args.height)
        print(f"true maps, true normals, true axis (resampling alone): median {med:.2%}, "
              f"p90 {p90:.2%}, solid-angle median {w:.2%}")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
