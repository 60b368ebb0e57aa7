"""Validation folds of a session (``rig validate``): fit on all lights but K, predict the K
held-out lights' frames unscaled, beside the Lambertian photometric-stereo baselines; the
record goes to ``<session>/reconstruct/validate.json`` (issue 12)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from calibrate.refine import refine_normals
from capture.exr import read_exr
from reconstruct.bases import make_basis
from reconstruct.envmap import NearLights, PointLights
from reconstruct.metrics import rel_rmse
from reconstruct.multiframe.frames import get_frame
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
    valid_frames,
)
from rig.errors import ConfigError
from rig.pipeline.defaults import VALIDATE_FILE
from rig.pipeline.frames import frames_from_session
from rig.pipeline.sessions import sessions_dir
from rig.pipeline.spatial import view_keys
from rig.progress import progress_bar

#: lambda fractions ``rig validate`` chooses from inside each fold (on its training frames)
VALIDATE_LAMBDA_GRID = (1e-3, 1e-4, 1e-5, 1e-6)
#: refinement iterations inside each fold (``--normals refine``)
REFINE_ITERATIONS = 2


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


def fold_normals_ps(tr) -> dict:
    """{view: (P_v, 3)} Lambertian photometric stereo (robust to shadows by its threshold, each
    sample only where valid) of the training rows' single-light frames."""
    out = {}
    for v in tr.views:
        idx = [i for i in tr.frames[v] if _single(tr.lightings[i])]
        if len(idx) < 3:
            out[v] = tr.normals[v]
            continue
        pix, ok = measured_frames(tr, idx), valid_frames(tr, idx)
        out[v] = photometric_stereo([pix[i] for i in idx], [tr.lightings[i] for i in idx],
                                    tr.points[v], valid=[ok[i] for i in idx])  # fmt: skip
    return out


def fold_normals_refined(tr, basis, n_materials: int = 2, iterations: int = REFINE_ITERATIONS):
    """{view: (P_v, 3)} normals refined with the material (`calibrate.refine.refine_normals`)
    from the training rows' distant single-light frames, the session's light intensities kept;
    views with near-field lights or fewer than 3 such frames: photometric stereo."""
    out = fold_normals_ps(tr)
    for v in tr.views:
        idx = [i for i in tr.frames[v] if _single(tr.lightings[i])
               and isinstance(tr.lightings[i], PointLights)]  # fmt: skip
        if len(idx) < 3:
            continue
        pix, ok = measured_frames(tr, idx), valid_frames(tr, idx)
        d = np.concatenate([tr.lightings[i].directions for i in idx])
        e = np.concatenate([tr.lightings[i].irradiance for i in idx])
        r = refine_normals(np.stack([pix[i] for i in idx]), np.stack([ok[i] for i in idx]), d, e,
                           basis, n_materials=n_materials, iterations=iterations,
                           refine_intensities=False)  # fmt: skip
        out[v] = r.normals
    return out


def _single(lighting) -> bool:
    return isinstance(lighting, PointLights | NearLights) and len(lighting.directions) == 1


class FramesWithNormals:
    """A frame source whose frames take other normals: ``normals[view key]`` (P_v, 3) in the
    order of the source's (subsampled) pixels."""

    def __init__(self, source, keys, normals: dict):
        self.source, self.keys, self.normals = source, list(keys), normals

    def __len__(self) -> int:
        return len(self.source)

    def load(self, i: int):
        fr = get_frame(self.source, i)
        return dataclasses.replace(fr, normals=self.normals[self.keys[i]])


def validate_rows(rows, lights: list, folds: list, models=("off", "albedo"), progress=None,
                  fold_normals=None, rebuild=None) -> dict:  # fmt: skip
    """Held-out relative RMSE (unweighted, unscaled, on each frame's valid pixels) of every
    held-out frame for each model (fit on the fold's training frames only, lambda chosen on
    them) and the Lambertian baselines (photometric-stereo normals from the training frames; the
    given normals). ``fold_normals(training rows) -> {view: normals}`` with ``rebuild(normals)
    -> rows``: every model of a fold takes normals computed from its training frames only (the
    session's own normals, from all frames, would have seen the held-out ones)."""
    results = {m: {} for m in (*models, "lambertian_ps", "lambertian_normals")}
    base = rows
    for n_done, held_lights in enumerate(folds):
        if progress is not None and n_done:
            progress(1)
        held = [i for i, lt in enumerate(lights) if lt in held_lights]
        train = [i for i in range(len(lights)) if i not in held]
        rows = base
        if fold_normals is not None:
            rows = rebuild(fold_normals(base.restrict(train)))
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
            single = [i for i in tr_idx if _single(rows.lightings[i])]
            normals = {"lambertian_normals": base.normals[v]}
            if len(single) >= 3:
                normals["lambertian_ps"] = photometric_stereo(
                    [pix[i] for i in single], [rows.lightings[i] for i in single], pts,
                    valid=[tr_ok[i] for i in single],
                )  # fmt: skip
            for name, nrm in normals.items():
                shade = {i: lambert_shading(nrm, rows.lightings[i], pts) for i in rows.frames[v]}
                a = lambertian_albedo([pix[i] for i in tr_idx], [shade[i] for i in tr_idx],
                                      [tr_ok[i] for i in tr_idx])  # fmt: skip
                for i in rows.frames[v]:
                    if i in held:
                        results[name][i] = rel_rmse((a * shade[i])[ok[i]], measured[i][ok[i]])
    return results


def normals_source(info: dict, choice: str = "auto", method: str = "") -> str:
    """Where the models' normals come from in the folds: ``session`` (the session's normal map:
    given with an imported set, or a sphere fit / calibration of its own), ``ps`` (photometric
    stereo of the fold's training frames) or ``refine`` (refined with the material, the same);
    ``auto``: the session's normals unless they came from photometric stereo of its own frames,
    then that method again per fold. ``method``: the normal map's own ``rig:method`` (a bench
    session's `rig calibrate normals`: ``sphere`` or ``photometric``)."""
    if choice != "auto":
        return choice
    how = str((info.get("import") or {}).get("normals", "")) + " " + str(method)
    if "refined" in how:
        return "refine"
    if "photometric" in how:
        return "ps"
    return "session"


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
    keys = view_keys(frames)
    rows = spatial_rows(frames, basis, keys)
    models = ["off", "albedo", *([f"materials:{args.materials}"] if args.materials > 1 else [])]
    info = json.loads((sessions_dir(args) / args.session / "session.json").read_text("utf-8"))
    nm_path = sessions_dir(args) / args.session / "calibration" / "normals.exr"
    method = (
        read_exr(nm_path, with_metadata=True)[1].get("rig:method", "") if nm_path.is_file() else ""
    )
    source = normals_source(info, getattr(args, "normals", "auto"), method)
    fold_normals = {"session": None, "ps": fold_normals_ps,
                    "refine": lambda tr: fold_normals_refined(tr, basis)}[source]  # fmt: skip
    with progress_bar(mode=args.progress, total=len(folds), desc="validate folds",
                      unit="fold") as bar:  # fmt: skip
        res = validate_rows(rows, lights, folds, tuple(models), progress=bar.update,
                            fold_normals=fold_normals,
                            rebuild=lambda nm: spatial_rows(FramesWithNormals(frames, keys, nm),
                                                            basis, keys))  # fmt: skip
        bar.update(1)
    how = {"session": "the session's normal map (calibration/normals.exr)",
           "ps": "Lambertian photometric stereo of each fold's training frames",
           "refine": "photometric stereo refined with the material (calibrate.refine), from "
                     "each fold's training frames"}[source]  # fmt: skip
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
        "normals_source": source,
        "models": {
            m: {
                "normals": (
                    how
                    if m not in ("lambertian_ps", "lambertian_normals")
                    else "Lambertian photometric stereo of each fold's training frames"
                    if m == "lambertian_ps"
                    else "the session's normal map (calibration/normals.exr)"
                ),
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
    "FramesWithNormals",
    "fold_normals_ps",
    "fold_normals_refined",
    "holdout_folds",
    "light_keys",
    "normals_source",
    "validate_rows",
    "validate_session",
]
