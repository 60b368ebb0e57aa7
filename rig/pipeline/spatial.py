"""The spatial material store and the spatially varying fit of a session
(``rig reconstruct --session S --spatial ...``, issue 12).

The numerics are `reconstruct.svbrdf`; this module fits the session's frames
(`rig.pipeline.frames.SessionFrames`), writes and reads the maps (EXR, beside the BRDF file) and
renders a BRDF file that has them. Files (docs/formats.md, "spatially varying BRDF"): the BRDF
file (``brdf.npz``, format unchanged) holds the pixel-average material, so every tool that reads
one BRDF still works, and ``settings["spatial"]`` points at the rest: one BRDF file per basis
material (``brdf.material-K.npz``), per view an albedo EXR (RGB, the BRDF's colour space) and one
weight EXR per material (Y), in the camera's pixel grid (0 outside the fitted pixels).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from capture.exr import read_exr, write_exr
from reconstruct.brdffile import load_brdf, save_brdf
from reconstruct.colourspace import convert_rgb
from reconstruct.fit import FittedBRDF
from reconstruct.render import render
from reconstruct.sparsa import parse_lambda
from reconstruct.svbrdf import (
    choose_fraction,
    fit_spatial,
    maps_given_materials,
    model_label,
    parse_spatial,
    pixel_coefficients,
    render_spatial,
    select_spatial,
    spatial_rows,
)
from rig.errors import ConfigError, FormatError, InputError
from rig.pipeline.frames import SessionFrames
from rig.pipeline.plots import convergence_plot

SPATIAL_FORMAT = "rig-svbrdf"

SPATIAL_VERSION = 1

#: pixels per chunk when the maps are completed at every object pixel
MAP_CHUNK_PIXELS = 4000


def _view_name(angle) -> str:
    return f"a{float(angle):g}"


def view_keys(frames) -> list:
    """Each frame's view (pixel grid): its turntable angle for a session, else one view."""
    entries = getattr(frames, "entries", None)
    if entries is None:
        return [0.0] * len(frames)
    return [float(e["angle"]) for e in entries]


# ---------------------------------------------------------------------------------------------
# files


@dataclass(frozen=True, eq=False)
class SpatialMaterial:
    """A spatially varying BRDF read back: ``mean`` (the BRDF file's own pixel-average
    `FittedBRDF`), ``materials`` (K `FittedBRDF`), per view name ``albedo`` (H, W, 3) and
    ``weights`` (H, W, K) float32, ``angles`` {view name: turntable angle}, the manifest."""

    mean: object
    materials: tuple
    albedo: dict
    weights: dict
    angles: dict
    manifest: dict


def save_spatial(out, fitted_mean, materials, maps: dict, manifest_extra: dict) -> Path:
    """Write the BRDF file ``out`` (the mean material, ``settings["spatial"]`` the manifest),
    the K material files and the maps ``{angle: (albedo (H, W, 3), weights (H, W, K))}``."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    stem = out.stem
    space = fitted_mean.colour_space
    mat_files = []
    for k, m in enumerate(materials, start=1):
        name = f"{stem}.material-{k}.npz"
        save_brdf(out.parent / name, m)
        mat_files.append(name)
    views = []
    for angle, (albedo, weights) in maps.items():
        v = _view_name(angle)
        meta = {"rig:space": json.dumps(space), "angle_deg": repr(float(angle))}
        a_name = f"{stem}.albedo-{v}.exr"
        write_exr(out.parent / a_name, albedo.astype(np.float32), meta)
        w_names = []
        for k in range(weights.shape[2]):
            w_name = f"{stem}.weights-{k + 1}-{v}.exr"
            write_exr(out.parent / w_name, weights[..., k].astype(np.float32), meta)
            w_names.append(w_name)
        views.append({"angle_deg": float(angle), "albedo": a_name, "weights": w_names,
                      "size": [int(albedo.shape[1]), int(albedo.shape[0])]})  # fmt: skip
    manifest = {
        "format": SPATIAL_FORMAT,
        "version": SPATIAL_VERSION,
        "colour_space": space,
        "units": {
            "albedo": "reflectance (rho = albedo / pi)",
            "weights": "1",
            "materials": "1/sr",
        },
        "materials": mat_files,
        "views": views,
        **manifest_extra,
    }
    mean = FittedBRDF(fitted_mean.basis, fitted_mean.coefficients,
                      {**fitted_mean.settings, "spatial": manifest}, fitted_mean.diagnostics,
                      colour_space=space)  # fmt: skip
    return save_brdf(out, mean)


def load_spatial(path) -> SpatialMaterial | None:
    """The spatially varying material of a BRDF file, or None when the file has no maps."""
    path = Path(path)
    mean = load_brdf(path)
    man = mean.settings.get("spatial")
    if not man:
        return None
    if man.get("format") != SPATIAL_FORMAT or man.get("version") != SPATIAL_VERSION:
        raise FormatError(
            f"{path}: spatial manifest {man.get('format')!r} version {man.get('version')!r} is "
            f"not supported; this rig reads {SPATIAL_FORMAT!r} version {SPATIAL_VERSION}"
        )
    materials = []
    for name in man["materials"]:
        m = load_brdf(path.parent / name)
        if m.colour_space != mean.colour_space:
            raise FormatError(f"{path.parent / name}: colour space {m.colour_space}, the BRDF "
                              f"file's is {mean.colour_space}; they must agree")  # fmt: skip
        materials.append(m)
    albedo, weights, angles = {}, {}, {}
    for v in man["views"]:
        name = _view_name(v["angle_deg"])
        a = read_exr(path.parent / v["albedo"])
        ws = [read_exr(path.parent / w) for w in v["weights"]]
        if a.shape[:2] != tuple(v["size"][::-1]) or any(w.shape != a.shape[:2] for w in ws):
            raise FormatError(f"{path}: the maps of view {name} are not {v['size']} pixels")
        albedo[name] = a
        weights[name] = np.stack(ws, axis=2)
        angles[name] = float(v["angle_deg"])
    return SpatialMaterial(mean, tuple(materials), albedo, weights, angles, man)


def render_spatial_file(args, normals: np.ndarray, lighting, views, space: str):
    """``rig render`` of a BRDF file with maps: the view's albedo and weights on the normal map
    (`reconstruct.svbrdf.render_spatial`: a sum of per-component renders), the file's mean
    material where the maps have no pixel; None for a BRDF file without maps."""
    if not str(args.brdf).endswith(".npz"):
        return None
    sm = load_spatial(args.brdf)
    if sm is None:
        return None
    size = normals.shape[:2]
    names = [n for n in sm.albedo if sm.albedo[n].shape[:2] == size]
    if getattr(args, "view", None) is not None:
        names = [n for n in names if sm.angles[n] == float(args.view)]
    if not names:
        have = ", ".join(
            f"{sm.angles[n]:g} deg ({sm.albedo[n].shape[1]}x{sm.albedo[n].shape[0]})"
            for n in sm.albedo
        )
        at = f" at {args.view:g} deg" if getattr(args, "view", None) is not None else ""
        raise InputError(f"{args.brdf}: no maps of {size[1]}x{size[0]} pixels{at}; views: {have}")
    name = names[0]
    inside = np.linalg.norm(normals, axis=-1) >= 0.5
    mapped = inside & ((np.abs(sm.albedo[name]).sum(axis=2) > 0)
                       | (sm.weights[name].sum(axis=2) > 0))  # fmt: skip
    out = np.zeros((*size, 3))
    rest = inside & ~mapped
    kw = {}
    if rest.any():
        out[rest] = render(sm.mean.in_space(space), normals[rest], lighting,
                           None if views is None else views[rest], **kw)  # fmt: skip
    albedo = convert_rgb(sm.albedo[name][mapped].astype(float), sm.mean.colour_space, space)
    out[mapped] = render_spatial(albedo, sm.weights[name][mapped], [m.in_space(space) for m in
                                 sm.materials], normals[mapped], lighting,
                                 None if views is None else views[mapped])  # fmt: skip
    return out


# ---------------------------------------------------------------------------------------------
# the spatially varying fit


def _materials_as_brdfs(fit, space: str, settings: dict) -> list:
    return [FittedBRDF(fit.basis, fit.materials[k], {**settings, "material": k + 1},
                       {}, colour_space=space) for k in range(fit.n_materials)]  # fmt: skip


def _full_maps(inp, fit, angles) -> dict:
    """{angle: (albedo (H, W, C), weights (H, W, K))} at every fitted object pixel of each view,
    from the view's point-light frames (all its frames when it has fewer than 3: environment
    frames cost a full map of directions per pixel), in chunks of `MAP_CHUNK_PIXELS`."""
    frames = inp.frames
    out = {}
    for a in angles:
        mask = frames._normals(a)[0]
        at = [e for e in frames.entries if float(e["angle"]) == a]
        leds = [e for e in at if e["kind"] == "leds"]
        use = leds if len(leds) >= 3 else at
        n = int(mask.sum())
        albedo = np.zeros((n, fit.albedo[a].shape[1]))
        weights = np.zeros((n, fit.n_materials))
        for s in range(0, n, MAP_CHUNK_PIXELS):
            keep = np.arange(s, min(n, s + MAP_CHUNK_PIXELS))
            sub = SessionFrames(frames.root, use, frames.normal_files, frames.lights,
                                frames.env_path, frames.views, frames.env_height, {a: keep},
                                frames.noise)  # fmt: skip
            rows = spatial_rows(sub, fit.basis, [a] * len(use))
            al, w = maps_given_materials(rows, fit)
            albedo[keep], weights[keep] = al[a], w[a]
        amap = np.zeros((*mask.shape, albedo.shape[1]), np.float32)
        wmap = np.zeros((*mask.shape, fit.n_materials), np.float32)
        amap[mask], wmap[mask] = albedo, weights
        out[a] = (amap, wmap)
    return out


def spatial_fit_and_save(inp, args, basis) -> int | None:
    """The spatial part of ``rig reconstruct --session``: None when the homogeneous fit is to
    run (``--spatial off``, or ``auto`` choosing it: the reason is printed), else the exit code
    after fitting and saving the spatially varying material."""
    kind, K = parse_spatial(args.spatial)
    if kind == "off":
        return None
    frames = inp.frames
    keys = view_keys(frames)
    rows = spatial_rows(frames, basis, keys)
    choice = None
    fraction = None
    if kind == "auto":
        choice = select_spatial(rows)
        print(f"Spatial model (--spatial auto): {choice.label}; {choice.reason}.")
        if choice.n_materials == 0:
            return None
        K, fraction = choice.n_materials, choice.lambda_fraction
    if fraction is None:
        lam_kind, lam_value = parse_lambda(args.lam)
        if lam_kind == "fraction":
            fraction = lam_value
        elif lam_kind == "auto":
            fraction, _ = choose_fraction(rows)
        else:
            raise ConfigError(
                f"--spatial: --lambda {args.lam} is absolute; a spatial fit takes 'auto' or a "
                "fraction of lambda_max ('1e-4max')"
            )
    fit = fit_spatial(rows, K, lambda_fraction=fraction)
    space = inp.colour_space
    maps = _full_maps(inp, fit, rows.views) if hasattr(frames, "entries") else {}
    coef = np.concatenate([pixel_coefficients(fit.albedo[v], fit.weights[v], fit.materials, basis)
                           for v in rows.views]).mean(axis=0)  # fmt: skip
    settings = {"basis": basis.name, "basis_params": basis.params, "input": inp.description,
                "lambda_fraction": fraction, "frames": rows.n_frames, "seed": args.seed,
                "pixels": int(sum(rows.b[v].shape[1] * rows.b[v].shape[2] for v in rows.views))}  # fmt: skip
    mean = FittedBRDF(basis, coef, settings, {"spatial_history": list(fit.history)},
                      colour_space=space)  # fmt: skip
    extra = {"model": model_label(K), "n_materials": K, "history": list(fit.history),
             "lambda_fraction": fraction, "fit": fit.settings,
             "choice": None if choice is None else {"errors": choice.errors,
                                                    "reason": choice.reason}}  # fmt: skip
    out = save_spatial(args.out, mean, _materials_as_brdfs(fit, space, settings), maps, extra)
    if len(fit.history) > 1:  # K >= 2: the alternation's objective (K = 1 is one solve)
        convergence_plot(fit.history, Path(out).with_name(Path(out).stem + ".convergence.png"))
    print(f"Fitted a spatially varying material ({model_label(K)}: albedo map + {K} material(s) "
          f"in basis {basis.name!r}) to {rows.n_frames} frames of {inp.description['source']}; "
          f"lambda {fraction:g} lambda_max; objective {fit.history[0]:.4g} -> "
          f"{fit.history[-1]:.4g} in {len(fit.history)} iteration(s). Wrote {out} (maps beside "
          "it).")  # fmt: skip
    return 0


__all__ = [
    "SPATIAL_FORMAT",
    "SPATIAL_VERSION",
    "SpatialMaterial",
    "load_spatial",
    "render_spatial_file",
    "save_spatial",
    "spatial_fit_and_save",
    "view_keys",
]
