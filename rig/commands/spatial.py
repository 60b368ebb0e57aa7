"""Spatially varying fits at the command line: ``rig reconstruct --session S --spatial ...``,
their files, and ``rig validate --session S [--holdout K]`` (issue 12).

The numerics are `reconstruct.svbrdf`; this module reads the session's frames
(`rig.commands.reconstruct_sources.frames_from_session`), writes and reads the maps (EXR, beside
the BRDF file) and prints. Files (docs/formats.md, "spatially varying BRDF"): the BRDF file
(``brdf.npz``, format unchanged) holds the pixel-average material, so every tool that reads one
BRDF still works, and ``settings["spatial"]`` points at the rest: one BRDF file per basis
material (``brdf.material-K.npz``), per view an albedo EXR (RGB, the BRDF's colour space) and
one weight EXR per material (Y), in the camera's pixel grid (0 outside the fitted pixels).
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rig.errors import ConfigError, FormatError, InputError

SPATIAL_FORMAT = "rig-svbrdf"
SPATIAL_VERSION = 1
#: pixels per chunk when the maps are completed at every object pixel
MAP_CHUNK_PIXELS = 4000
#: ``rig validate`` runs at most this many folds (each holds out --holdout lights)
DEFAULT_MAX_FOLDS = 8
VALIDATE_FILE = "reconstruct/validate.json"
#: lambda fractions ``rig validate`` chooses from inside each fold (on its training frames)
VALIDATE_LAMBDA_GRID = (1e-3, 1e-4, 1e-5, 1e-6)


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
    from capture.exr import write_exr
    from reconstruct.brdffile import save_brdf
    from reconstruct.fit import FittedBRDF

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
    from capture.exr import read_exr
    from reconstruct.brdffile import load_brdf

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
    from reconstruct.colourspace import convert_rgb
    from reconstruct.render import render
    from reconstruct.svbrdf import render_spatial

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
# rig reconstruct --session --spatial


def _materials_as_brdfs(fit, space: str, settings: dict) -> list:
    from reconstruct.fit import FittedBRDF

    return [FittedBRDF(fit.basis, fit.materials[k], {**settings, "material": k + 1},
                       {}, colour_space=space) for k in range(fit.n_materials)]  # fmt: skip


def _full_maps(inp, fit, angles) -> dict:
    """{angle: (albedo (H, W, C), weights (H, W, K))} at every fitted object pixel of each view,
    from the view's point-light frames (all its frames when it has fewer than 3: environment
    frames cost a full map of directions per pixel), in chunks of `MAP_CHUNK_PIXELS`."""
    from reconstruct.svbrdf import maps_given_materials, spatial_rows
    from rig.commands.reconstruct_sources import SessionFrames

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
    from reconstruct.fit import FittedBRDF
    from reconstruct.svbrdf import (
        fit_spatial,
        model_label,
        parse_spatial,
        pixel_coefficients,
        select_spatial,
        spatial_rows,
    )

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
        from reconstruct.sparsa import parse_lambda
        from reconstruct.svbrdf import choose_fraction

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
        _convergence_plot(fit.history, Path(out).with_name(Path(out).stem + ".convergence.png"))
    print(f"Fitted a spatially varying material ({model_label(K)}: albedo map + {K} material(s) "
          f"in basis {basis.name!r}) to {rows.n_frames} frames of {inp.description['source']}; "
          f"lambda {fraction:g} lambda_max; objective {fit.history[0]:.4g} -> "
          f"{fit.history[-1]:.4g} in {len(fit.history)} iteration(s). Wrote {out} (maps beside "
          "it).")  # fmt: skip
    return 0


def _convergence_plot(history, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4, 3), dpi=100)
    ax.semilogy(np.arange(1, len(history) + 1), history, "o-")
    ax.set_xlabel("alternation (weights | materials)")
    ax.set_ylabel("objective")
    ax.set_title("spatially varying fit")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


# ---------------------------------------------------------------------------------------------
# rig validate


def light_keys(frames) -> list:
    """Each frame's light (its LED pattern, or 'environment'): a light held out is held out at
    every turntable angle."""
    entries = getattr(frames, "entries", None)
    if entries is None:
        return list(range(len(frames)))
    return [("environment",) if e["kind"] == "environment" else tuple(e["leds"]) for e in entries]


def holdout_folds(lights: list, holdout: int, max_folds: int) -> list[list]:
    """Folds of ``holdout`` distinct lights each: the lights in order dealt into groups of
    ``holdout``; at most ``max_folds`` groups, evenly spaced over them."""
    order = list(dict.fromkeys(lights))
    if not 1 <= holdout < len(order):
        raise ConfigError(
            f"validate: --holdout {holdout} is not allowed; the session has {len(order)} lights "
            f"(allowed 1..{len(order) - 1})"
        )
    groups = [order[i : i + holdout] for i in range(0, len(order) - holdout + 1, holdout)]
    pick = np.unique(np.round(np.linspace(0, len(groups) - 1, min(max_folds, len(groups)))))
    return [groups[int(i)] for i in pick]


def validate_rows(rows, lights: list, folds: list, models=("off", "albedo"), progress=None) -> dict:
    """Held-out relative RMSE (unweighted, unscaled) of every held-out frame for each model
    (fit on the fold's training frames only, lambda chosen on them) and the Lambertian
    baselines (photometric-stereo normals from the training frames; the given normals)."""
    from reconstruct.envmap import NearLights, PointLights
    from reconstruct.metrics import rel_rmse
    from reconstruct.svbrdf import (
        _homogeneous,
        fit_spatial,
        heldout_error,
        lambert_shading,
        lambertian_albedo,
        measured_frames,
        parse_spatial,
        photometric_stereo,
        predict_frames,
        valid_frames,
    )

    results = {m: {} for m in (*models, "lambertian_ps", "lambertian_normals")}
    for n_done, held_lights in enumerate(folds):
        if progress is not None and n_done:
            progress(1)
        held = [i for i, lt in enumerate(lights) if lt in held_lights]
        train = [i for i in range(len(lights)) if i not in held]
        tr = rows.restrict(train)
        measured = measured_frames(rows, held)
        ok = valid_frames(rows, held)  # each frame scored on its own valid pixels
        chosen = {}
        for m in sorted(models, key=lambda m: parse_spatial(m)[1]):
            _, K = parse_spatial(m)
            if K <= 1:  # lambda by held-out frames inside the training set
                errs = [heldout_error(tr, K, g, 3) for g in VALIDATE_LAMBDA_GRID]
                chosen[K] = VALIDATE_LAMBDA_GRID[int(np.argmin(errs))]
            # K >= 2 materials take the albedo model's lambda (as `select_spatial` does)
            g = chosen.get(K, chosen.get(1, VALIDATE_LAMBDA_GRID[1]))
            fit = _homogeneous(tr, g) if K == 0 else fit_spatial(tr, K, lambda_fraction=g)
            for i, p in predict_frames(rows, fit, held).items():
                results[m][i] = rel_rmse(p[ok[i]], measured[i][ok[i]])
        for v in tr.views:
            pix = measured_frames(tr, tr.frames[v])
            tr_ok = valid_frames(tr, tr.frames[v])
            tr_idx = list(tr.frames[v])
            pts = rows.points[v]
            single = [i for i in tr_idx if isinstance(rows.lightings[i], PointLights | NearLights)
                      and len(rows.lightings[i].directions) == 1]  # fmt: skip
            normals = {"lambertian_normals": rows.normals[v]}
            if len(single) >= 3:
                normals["lambertian_ps"] = photometric_stereo(
                    [pix[i] for i in single],
                    [rows.lightings[i] for i in single],
                    pts,
                    valid=[tr_ok[i] for i in single],
                )
            for name, nrm in normals.items():
                shade = {i: lambert_shading(nrm, rows.lightings[i], pts) for i in rows.frames[v]}
                a = lambertian_albedo([pix[i] for i in tr_idx], [shade[i] for i in tr_idx],
                                      [tr_ok[i] for i in tr_idx])  # fmt: skip
                for i in rows.frames[v]:
                    if i in held:
                        results[name][i] = rel_rmse((a * shade[i])[ok[i]], measured[i][ok[i]])
    return results


def cmd_validate(args: argparse.Namespace) -> int:
    from reconstruct.bases import make_basis
    from reconstruct.svbrdf import MAX_MATERIALS, spatial_rows
    from rig.commands import sessions_dir
    from rig.commands.reconstruct_sources import frames_from_session

    if args.max_folds < 1:
        raise ConfigError(f"validate: --max-folds {args.max_folds} is not allowed; use >= 1")
    if not 1 <= args.materials <= MAX_MATERIALS:
        raise ConfigError(
            f"validate: --materials {args.materials} is not allowed; use 1..{MAX_MATERIALS}"
        )
    inp = frames_from_session(args)
    frames = inp.frames
    basis = make_basis(args.basis)
    lights = light_keys(frames)
    folds = holdout_folds(lights, args.holdout, args.max_folds)
    rows = spatial_rows(frames, basis, view_keys(frames))
    models = ["off", "albedo", *([f"materials:{args.materials}"] if args.materials > 1 else [])]
    from rig.progress import progress_bar

    with progress_bar(mode=args.progress, total=len(folds), desc="validate folds",
                      unit="fold") as bar:  # fmt: skip
        res = validate_rows(rows, lights, folds, tuple(models), progress=bar.update)
        bar.update(1)
    names = rows.names
    n_lights = len(dict.fromkeys(lights))
    doc = {
        "session": args.session,
        "holdout": args.holdout,
        "folds": len(folds),
        "lights": n_lights,
        "lights_held_out": sum(len(f) for f in folds),
        "what": (
            f"{len(folds)} folds, each holding out {args.holdout} light(s) at every turntable "
            f"angle ({sum(len(f) for f in folds)} of {n_lights} lights held out once); each "
            "model fitted on the rest (lambda chosen on the training frames), held-out "
            "frames predicted unscaled"
        ),
        "colour_space": inp.colour_space,
        "models": {
            m: {
                "frames": {names[i]: e for i, e in sorted(r.items())},
                "median": float(np.median(list(r.values()))) if r else math.nan,
                "max": float(np.max(list(r.values()))) if r else math.nan,
            }
            for m, r in res.items()
        },
    }
    path = sessions_dir(args) / args.session / VALIDATE_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=2, sort_keys=True), encoding="utf-8")
    print(doc["what"] + ".")
    for m, r in doc["models"].items():
        print(f"  {m:20s} held-out relative RMSE median {r['median']:.2%}, max {r['max']:.2%} "
              f"over {len(r['frames'])} frames")  # fmt: skip
    print(f"Wrote {path}.")
    return 0


def register(subparsers) -> None:
    from reconstruct.bases import BASES, DEFAULT_BASIS
    from rig.commands.reconstruct_sources import DEFAULT_FRAME_PIXELS
    from rig.progress import add_progress_option

    p = subparsers.add_parser(
        "validate",
        help="leave-K-lights-out relighting error beside Lambertian photometric stereo",
        description="Fit on all lights but K, predict the K held-out lights' frames unscaled; "
        "per held-out frame, beside the Lambertian photometric-stereo baseline. Writes "
        f"<session>/{VALIDATE_FILE}.",
    )
    p.add_argument("--session", required=True, help="a processed, calibrated session")
    p.add_argument("--sessions-dir", metavar="DIR", help="folder of sessions")
    p.add_argument("--holdout", type=int, default=1, help="lights held out per fold (default 1)")
    p.add_argument("--max-folds", type=int, default=DEFAULT_MAX_FOLDS,
                   help=f"folds at most (default {DEFAULT_MAX_FOLDS}), spread over the lights")  # fmt: skip
    p.add_argument("--materials", type=int, default=1,
                   help="also validate materials:K with this K (default 1: only off and albedo)")  # fmt: skip
    p.add_argument("--basis", default=DEFAULT_BASIS, choices=sorted(BASES),
                   help=f"basis of the fitted materials (default {DEFAULT_BASIS})")  # fmt: skip
    p.add_argument("--pixels", type=int, default=DEFAULT_FRAME_PIXELS,
                   help=f"random object pixels per frame (default {DEFAULT_FRAME_PIXELS})")  # fmt: skip
    p.add_argument("--seed", type=int, default=0, help="pixel sampling seed (default 0)")
    p.add_argument("--env-height", type=int, default=64, help="environment height (default 64)")
    add_progress_option(p)
    p.set_defaults(func=cmd_validate)


__all__ = [
    "SPATIAL_FORMAT",
    "SPATIAL_VERSION",
    "SpatialMaterial",
    "cmd_validate",
    "holdout_folds",
    "light_keys",
    "load_spatial",
    "save_spatial",
    "spatial_fit_and_save",
    "validate_rows",
    "view_keys",
]
