"""Validation folds of a session (``rig validate``): fit on all lights but K, predict the K
held-out lights' frames unscaled, beside the Lambertian photometric-stereo baselines; the
record goes to ``<session>/reconstruct/validate.json`` (issue 12)."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from reconstruct.bases import make_basis
from reconstruct.envmap import NearLights, PointLights
from reconstruct.metrics import rel_rmse
from reconstruct.svbrdf import (
    MAX_MATERIALS,
    _homogeneous,
    fit_spatial,
    heldout_error,
    lambert_shading,
    lambertian_albedo,
    measured_frames,
    parse_spatial,
    photometric_stereo,
    predict_frames,
    spatial_rows,
)
from rig.errors import ConfigError
from rig.pipeline.defaults import VALIDATE_FILE
from rig.pipeline.frames import frames_from_session
from rig.pipeline.sessions import sessions_dir
from rig.pipeline.spatial import view_keys
from rig.progress import progress_bar

#: lambda fractions ``rig validate`` chooses from inside each fold (on its training frames)
VALIDATE_LAMBDA_GRID = (1e-3, 1e-4, 1e-5, 1e-6)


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
    results = {m: {} for m in (*models, "lambertian_ps", "lambertian_normals")}
    for n_done, held_lights in enumerate(folds):
        if progress is not None and n_done:
            progress(1)
        held = [i for i, lt in enumerate(lights) if lt in held_lights]
        train = [i for i in range(len(lights)) if i not in held]
        tr = rows.restrict(train)
        measured = measured_frames(rows, held)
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
                results[m][i] = rel_rmse(p, measured[i])
        for v in tr.views:
            pix = measured_frames(tr, tr.frames[v])
            tr_idx = list(tr.frames[v])
            pts = rows.points[v]
            single = [i for i in tr_idx if isinstance(rows.lightings[i], PointLights | NearLights)
                      and len(rows.lightings[i].directions) == 1]  # fmt: skip
            normals = {"lambertian_normals": rows.normals[v]}
            if len(single) >= 3:
                normals["lambertian_ps"] = photometric_stereo(
                    [pix[i] for i in single], [rows.lightings[i] for i in single], pts
                )
            for name, nrm in normals.items():
                shade = {i: lambert_shading(nrm, rows.lightings[i], pts) for i in rows.frames[v]}
                a = lambertian_albedo([pix[i] for i in tr_idx], [shade[i] for i in tr_idx])
                for i in rows.frames[v]:
                    if i in held:
                        results[name][i] = rel_rmse(a * shade[i], measured[i])
    return results


def validate_session(args: argparse.Namespace) -> tuple[dict, Path]:
    """Run the folds of ``rig validate`` on ``args.session`` and write the record; (the record,
    its path)."""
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
    return doc, path


__all__ = [
    "VALIDATE_FILE",
    "holdout_folds",
    "light_keys",
    "validate_rows",
    "validate_session",
]
