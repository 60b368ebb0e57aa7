"""The spatially varying fit of a session (``rig reconstruct --session S --spatial ...``,
issue 12): an albedo map and K basis materials fitted to the session's frames
(`reconstruct.svbrdf`), their maps completed at every object pixel of each view, saved in the
spatial material store (`rig.pipeline.spatial`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from reconstruct.fit import FittedBRDF
from reconstruct.plausibility import plausibility
from reconstruct.sparsa import parse_lambda
from reconstruct.svbrdf import (
    choose_fraction,
    fit_spatial,
    maps_given_materials,
    model_label,
    parse_spatial,
    pixel_coefficients,
    select_spatial,
    spatial_rows,
)
from rig.errors import ConfigError
from rig.pipeline.plots import convergence_plot
from rig.pipeline.spatial import save_spatial, view_keys

#: pixels per chunk when the maps are completed at every object pixel
MAP_CHUNK_PIXELS = 4000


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
            sub = frames.subset(use, {a: keep})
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
                "pixels": int(sum(rows.b[v].shape[1] * rows.b[v].shape[2] for v in rows.views)),
                "radiometry": inp.description.get("radiometry", "absolute")}  # fmt: skip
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
    if settings["radiometry"] == "relative":  # the scale is one unknown factor: say so
        print(f"Note: {plausibility(mean, relative=True).warnings()}.")
    return 0


__all__ = ["spatial_fit_and_save"]
