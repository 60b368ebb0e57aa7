"""Render a BRDF file (rig `.npz`, with or without spatial maps, or MERL `.binary`) on a normal map
under an environment map (``rig render``)."""

from __future__ import annotations

import argparse
import json

import numpy as np

from capture.exr import write_exr
from reconstruct.colourspace import rgb_matrix
from reconstruct.render import render_report
from rig.errors import InputError
from rig.pipeline.inputs import camera_views, input_space, load_any_brdf, read_environment, read_rgb
from rig.pipeline.spatial import render_spatial_file
from rig.progress import progress_bar


def render_file(args: argparse.Namespace) -> str:
    """``rig render``: the BRDF file on the normal map under the environment, written to
    ``args.out`` (EXR, the map's space); the sentence that says what was rendered."""
    brdf = load_any_brdf(args.brdf)
    normals = read_rgb(args.normals, "normal map")
    if not np.all(np.isfinite(normals)):
        raise InputError(f"{args.normals}: normal map contains NaN or infinite values")
    mask = np.linalg.norm(normals, axis=-1) >= 0.5
    if not mask.any():
        raise InputError(f"{args.normals}: the mask is empty (no normal has length >= 0.5)")
    env = read_environment(args.env, args.env_height)
    _, env_space = read_rgb(args.env, "environment map", with_space=True)
    space = input_space(args, {args.env: env_space})
    if hasattr(brdf, "in_space"):  # a rig BRDF in its own space; MERL tables are linear sRGB
        brdf = brdf.in_space(space)
    elif space != "linear-sRGB":
        brdf = _Converted(brdf, rgb_matrix("linear-sRGB", space))
    views = None
    if args.camera is not None:
        views = np.zeros(normals.shape)
        views[mask] = camera_views(args.camera, mask)
    image = render_spatial_file(args, normals, env, views, space)  # None: no maps
    how = "spatially varying: a sum of per-component renders"
    if image is None:
        with progress_bar(mode=args.progress, total=int(mask.sum()), desc="render",
                          unit="px") as bar:  # fmt: skip
            image, report = render_report(brdf, normals, env, views, progress=bar.update)
        how = "exact per pixel" if report is None else report.reason
    scale = brdf_scale(brdf)
    meta = {"rig:brdf": json.dumps(str(args.brdf)), "rig:env": json.dumps(str(args.env)),
            "rig:scale": json.dumps(scale),
            "rig:space": json.dumps(space),
            "rig:camera": json.dumps(None if args.camera is None else str(args.camera))}  # fmt: skip
    write_exr(args.out, image.astype(np.float32), meta)
    view = "perspective views of " + args.camera if args.camera else "orthographic views"
    return (f"Rendered {args.brdf} on {args.normals} under {args.env} ({space}, {view}; {how}; "
            f"scale {scale}); wrote {args.out}.")  # fmt: skip


def brdf_scale(brdf) -> str:
    """``relative`` for a BRDF fitted under relative light intensities (its settings say so:
    known up to one common factor), else ``absolute``."""
    settings = getattr(brdf, "settings", None) or {}
    return "relative" if settings.get("radiometry") == "relative" else "absolute"


class _Converted:
    """A BRDF whose RGB values are mapped by a 3 x 3 matrix (a MERL table into another space)."""

    def __init__(self, brdf, matrix: np.ndarray):
        self.brdf, self.matrix = brdf, np.asarray(matrix, float)

    def eval(self, wi, wo):
        return np.asarray(self.brdf.eval(wi, wo)) @ self.matrix.T


__all__ = ["render_file"]
