"""Validation folds of a session (``rig validate``): fit on all lights but K, predict the K
held-out lights' frames unscaled, beside the Lambertian photometric-stereo baselines; the
record goes to ``<session>/reconstruct/validate.json`` (issue 12).

Lights (``--lights``): ``given`` uses the session's lights.json as it is; ``calibrate`` (issue
24, sets whose lights are only nominal: relative intensities off by tens of percent, directions
by a degree or two) calibrates the lights inside every fold, the way a bench calibrates a light
from a target it sees: the training lights from the training frames only (with the fold's
normals: `fold_lights_ps`, `fold_lights_refined`), and each held-out light from the
*calibration* pixels of its own frame (`calibrate_light`: per-channel intensity in closed form,
direction by damped Gauss-Newton), with each model's own prediction, its error then scored on
the disjoint *scoring* pixels alone (`pixel_split`: interleaved image blocks). No fitted model
or light calibration of a fold reads a scored pixel of its held-out frames."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from calibrate.refine import angle_deg, lambertian_start, refine_normals, render_samples
from capture.exr import read_exr
from reconstruct.bases import make_basis
from reconstruct.envmap import NearLights, PointLights
from reconstruct.frames import tangent_frame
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
    pixel_coefficients,
    predict_frames,
    spatial_rows,
    valid_frames,
)
from rig.errors import ConfigError, InputError
from rig.pipeline.defaults import DEFAULT_CALIBRATION_BLOCK_PX, VALIDATE_FILE
from rig.pipeline.frames import fit_mask, frames_from_session
from rig.pipeline.sessions import sessions_dir
from rig.pipeline.spatial import view_keys
from rig.progress import progress_bar

#: lambda fractions ``rig validate`` chooses from inside each fold (on its training frames)
VALIDATE_LAMBDA_GRID = (1e-3, 1e-4, 1e-5, 1e-6)
#: refinement iterations inside each fold (``--normals refine``)
REFINE_ITERATIONS = 2
#: side (px) of the square image blocks dealt alternately (a checkerboard over the image) into
#: the calibration and the scoring pixels of a held-out frame (``--lights calibrate``)
CALIBRATION_BLOCK_PX = DEFAULT_CALIBRATION_BLOCK_PX
#: damped Gauss-Newton steps on a held-out light's direction
LIGHT_DIRECTION_STEPS = 5
#: largest change of a held-out light's direction per step (rad)
LIGHT_DIRECTION_STEP_RAD = math.radians(1.0)
#: finite-difference step of a light direction's tangent angles (rad)
LIGHT_FD_RAD = 1e-3
#: what the folds do with ``--lights calibrate`` (validate.json's ``what``)
CALIBRATED_WHAT = (
    "; lights calibrated in every fold: the training lights from the training frames, each "
    "held-out light from the calibration pixels of its frame, the model scored on the other pixels"
)
#: calibration pixels (valid, lit by the model's prediction) a held-out light needs; fewer: the
#: given light is kept (and validate.json says so)
MIN_CALIBRATION_PIXELS = 20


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
        stack = _distant_stack(tr, v)
        if stack is None:
            continue
        _, pix, ok, d, e = stack
        r = refine_normals(pix, ok, d, e, basis, n_materials=n_materials, iterations=iterations,
                           refine_intensities=False)  # fmt: skip
        out[v] = r.normals
    return out


def _single(lighting) -> bool:
    return isinstance(lighting, PointLights | NearLights) and len(lighting.directions) == 1


def _distant(lighting) -> bool:
    return isinstance(lighting, PointLights) and len(lighting.directions) == 1


def _distant_stack(tr, v):
    """The training rows' distant single-light frames of view ``v`` as (frame indices,
    (K, P, 3) pixels, (K, P) valid, (K, 3) directions, (K, C) irradiance), None when fewer
    than 3 (photometric stereo needs 3)."""
    idx = [i for i in tr.frames[v] if _distant(tr.lightings[i])]
    if len(idx) < 3:
        return None
    pix, ok = measured_frames(tr, idx), valid_frames(tr, idx)
    d = np.concatenate([tr.lightings[i].directions for i in idx])
    e = np.concatenate([tr.lightings[i].irradiance for i in idx])
    return idx, np.stack([pix[i] for i in idx]), np.stack([ok[i] for i in idx]), d, e


@dataclasses.dataclass(frozen=True)
class FoldLights:
    """What a fold's training frames give: ``normals`` {view: (P_v, 3)} and ``lightings``
    {training frame index: calibrated `PointLights`} (empty: the given lights kept)."""

    normals: dict
    lightings: dict = dataclasses.field(default_factory=dict)


def fold_lights_ps(tr) -> FoldLights:
    """The training lights' relative intensities (`calibrate.refine.lambertian_start`: robust
    photometric stereo with the eigenvector solution of f_k I_kp = d_k . g_p; their mean kept,
    directions as given) from the training rows' distant single-light frames, then the normals
    by photometric stereo (`fold_normals_ps`) with those intensities."""
    lightings = {}
    for v in tr.views:
        stack = _distant_stack(tr, v)
        if stack is None:
            continue
        idx, pix, ok, d, e = stack
        _, E, _ = lambertian_start(pix, ok, d, e)
        for k, i in enumerate(idx):
            lightings[i] = PointLights(d[k : k + 1], E[k : k + 1])
    lt = tuple(lightings.get(i, x) for i, x in enumerate(tr.lightings))
    return FoldLights(fold_normals_ps(dataclasses.replace(tr, lightings=lt)), lightings)


def fold_lights_refined(tr, basis, n_materials: int = 2, iterations: int = REFINE_ITERATIONS):
    """Normals, intensities and directions of the training lights refined together with the
    material (`calibrate.refine.refine_normals`, ``refine_intensities`` and
    ``refine_directions``) from the training rows' distant single-light frames; views without
    3 such frames: `fold_lights_ps`."""
    out = fold_lights_ps(tr)
    normals, lightings = dict(out.normals), dict(out.lightings)
    for v in tr.views:
        stack = _distant_stack(tr, v)
        if stack is None:
            continue
        idx, pix, ok, d, e = stack
        r = refine_normals(pix, ok, d, e, basis, n_materials=n_materials, iterations=iterations,
                           refine_intensities=True, refine_directions=True)  # fmt: skip
        normals[v] = r.normals
        for k, i in enumerate(idx):
            lightings[i] = PointLights(r.directions[k : k + 1], r.intensities[k : k + 1])
    return FoldLights(normals, lightings)


def pixel_split(coords: np.ndarray, block_px: int = CALIBRATION_BLOCK_PX) -> np.ndarray:
    """(P,) bool, True: a calibration pixel, False: a scoring pixel, of pixels at image
    (row, col) ``coords`` (P, 2): square blocks of ``block_px`` dealt as a checkerboard,
    (row // B + col // B) even -> calibration, so both sets cover the whole object."""
    if int(block_px) < 1:
        raise ConfigError(f"validate: --calibration-block {block_px} is not allowed; use >= 1 px")
    c = np.asarray(coords, int) // int(block_px)
    return (c[:, 0] + c[:, 1]) % 2 == 0


@dataclasses.dataclass(frozen=True)
class LightFit:
    """A held-out light calibrated by `calibrate_light`: ``intensity`` (C,), unit
    ``direction`` (3,), ``pixels`` the calibration samples used, ``residual`` their relative
    RMSE, ``fitted`` False when too few pixels: the given light kept."""

    intensity: np.ndarray
    direction: np.ndarray
    pixels: int
    residual: float
    fitted: bool = True


def calibrate_light(predict, measured: np.ndarray, direction: np.ndarray,
                    steps: int = LIGHT_DIRECTION_STEPS, given=None) -> LightFit:  # fmt: skip
    """One distant light from calibration pixels: ``measured`` (P, C) and ``predict(d) -> (P,
    C)`` the model's radiance there per unit intensity for a light of unit direction d (3,).
    Intensity per channel in closed form (least squares, for each direction); the direction by
    damped Gauss-Newton on its two tangent angles from ``direction``, at most
    `LIGHT_DIRECTION_STEP_RAD` per step, a step kept when the residual falls. Fewer than
    `MIN_CALIBRATION_PIXELS` lit pixels: ``given`` (C,) kept (``fitted`` False)."""
    m = np.asarray(measured, float)
    d = np.asarray(direction, float) / np.linalg.norm(direction)

    def solve(dd):
        p = predict(dd)
        den = np.sum(p * p, axis=0)
        e = np.where(den > 0, np.sum(p * m, axis=0) / np.where(den > 0, den, 1.0), 0.0)
        r = m - e * p
        return e, p, r, float(np.sum(r * r))

    e, p, r, cost = solve(d)
    lit = int(np.sum(np.any(p > 0, axis=1)))
    if lit < MIN_CALIBRATION_PIXELS:
        keep = np.ones(m.shape[1]) if given is None else np.asarray(given, float)
        return LightFit(keep, d, lit, math.nan, fitted=False)
    mu = 1e-3
    for _ in range(steps):
        fr = tangent_frame(d)
        J = np.stack([((e * predict(_unit(d + LIGHT_FD_RAD * t)) - e * p) / LIGHT_FD_RAD).ravel()
                      for t in (fr[0], fr[1])], axis=1)  # fmt: skip
        A = J.T @ J
        A = A + (mu * np.trace(A) + 1e-300) * np.eye(2)
        delta = np.linalg.solve(A, J.T @ r.ravel())
        delta *= min(1.0, LIGHT_DIRECTION_STEP_RAD / max(float(np.linalg.norm(delta)), 1e-300))
        cand = _unit(d + delta[0] * fr[0] + delta[1] * fr[1])
        e2, p2, r2, c2 = solve(cand)
        if c2 < cost:
            d, e, p, r, cost, mu = cand, e2, p2, r2, c2, mu * 0.3
        else:
            mu *= 10.0
    rel = math.sqrt(cost / max(float(np.sum(m * m)), 1e-300))
    return LightFit(e, d, lit, rel)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-300)


def model_predictor(fit, v, normals: np.ndarray, basis):
    """``predict(d, sel) -> (len(sel), C)``: a fitted model's radiance at view v's pixels
    ``sel`` per unit intensity of a distant light of direction d (view (0, 0, 1))."""
    coef = pixel_coefficients(fit.albedo[v], fit.weights[v], fit.materials, basis)
    return lambda d, sel: render_samples(coef[sel], normals[sel], d[None], basis)[0]


def lambertian_predictor(albedo: np.ndarray, normals: np.ndarray):
    """``predict(d, sel)`` of a Lambertian surface: albedo (P, C) x max(0, n . d) / pi."""
    return lambda d, sel: albedo[sel] * np.clip(normals[sel] @ d, 0.0, None)[:, None] / math.pi


class FramesWithNormals:
    """A frame source whose frames take other normals: ``normals[view key]`` (P_v, 3) in the
    order of the source's (subsampled) pixels (None: the source's), and other lightings:
    ``lightings[frame index]`` (absent: the source's)."""

    def __init__(self, source, keys, normals: dict | None, lightings: dict | None = None):
        self.source, self.keys, self.normals = source, list(keys), normals
        self.lightings = lightings or {}

    def __len__(self) -> int:
        return len(self.source)

    def load(self, i: int):
        fr = get_frame(self.source, i)
        change = {} if self.normals is None else {"normals": self.normals[self.keys[i]]}
        if i in self.lightings:
            change["lighting"] = self.lightings[i]
        return dataclasses.replace(fr, **change)


def _score_calibrated(results, calib, name, i, predict, measured, ok, cal_set, given):
    """Calibrate held-out frame i's light on ``cal_set`` & valid with ``predict``, score on the
    other valid pixels; the calibration into ``calib[name][i]``."""
    use, score = np.flatnonzero(cal_set & ok), np.flatnonzero(~cal_set & ok)
    fit = calibrate_light(lambda d: predict(d, use), measured[use], given.directions[0],
                          given=given.irradiance[0])  # fmt: skip
    pred = fit.intensity * predict(fit.direction, score)
    results[name][i] = rel_rmse(pred, measured[score])
    calib[name][i] = {
        "irradiance": fit.intensity.tolist(),
        "direction": fit.direction.tolist(),
        "direction_change_deg": float(angle_deg(fit.direction, given.directions[0])),
        "calibration_pixels": fit.pixels,
        "calibration_residual": fit.residual,
        "scored_pixels": int(score.size),
        "fitted": fit.fitted,
    }


def validate_rows(rows, lights: list, folds: list, models=("off", "albedo"), progress=None,
                  fold_normals=None, rebuild=None, split=None, record=None) -> dict:  # fmt: skip
    """Held-out relative RMSE (unweighted, unscaled, on each frame's valid pixels) of every
    held-out frame for each model (fit on the fold's training frames only, lambda chosen on
    them) and the Lambertian baselines (photometric-stereo normals from the training frames; the
    given normals). ``fold_normals(training rows) -> {view: normals}`` (or a `FoldLights`, its
    calibrated training lights too) with ``rebuild(normals, lightings) -> rows``: every model of
    a fold takes normals (and lights) computed from its training frames only (the session's
    own normals, from all frames, would have seen the held-out ones).

    ``split`` {view: (P_v,) bool, True = calibration pixel} (`pixel_split`): each held-out
    frame's light is calibrated (`calibrate_light`) on its calibration pixels with each model's
    own prediction, the same procedure for every model, and the model scored on the scoring
    pixels only (distant single lights). ``record``: a list that receives one dict per fold:
    ``held`` frames, ``training_lights`` {frame: PointLights}, ``fits`` {model: fit},
    ``held_lights`` {model: {frame: calibration}}."""
    results = {m: {} for m in (*models, "lambertian_ps", "lambertian_normals")}
    base = rows
    for n_done, held_lights in enumerate(folds):
        if progress is not None and n_done:
            progress(1)
        held = [i for i, lt in enumerate(lights) if lt in held_lights]
        train = [i for i in range(len(lights)) if i not in held]
        rows = base
        fold_lt = FoldLights({})
        if fold_normals is not None:
            got = fold_normals(base.restrict(train))
            fold_lt = got if isinstance(got, FoldLights) else FoldLights(got)
            rows = rebuild(fold_lt.normals, fold_lt.lightings)
        tr = rows.restrict(train)
        measured = measured_frames(rows, held)
        ok = valid_frames(rows, held)  # each frame scored on its own valid pixels
        view_of = {i: v for v in rows.views for i in rows.frames[v]}
        calib = {m: {} for m in results}
        fits = {}
        chosen = {}
        for m in sorted(models, key=lambda m: parse_spatial(m)[1]):
            _, K = parse_spatial(m)
            if K <= 1:  # lambda by held-out frames inside the training set
                errs = [heldout_error(tr, K, g, 3) for g in VALIDATE_LAMBDA_GRID]
                chosen[K] = VALIDATE_LAMBDA_GRID[int(np.argmin(errs))]
            # K >= 2 materials take the albedo model's lambda (as `select_spatial` does)
            g = chosen.get(K, chosen.get(1, VALIDATE_LAMBDA_GRID[1]))
            fit = _homogeneous(tr, g) if K == 0 else fit_spatial(tr, K, lambda_fraction=g)
            fits[m] = fit
            if split is None:
                for i, p in predict_frames(rows, fit, held).items():
                    results[m][i] = rel_rmse(p[ok[i]], measured[i][ok[i]])
                continue
            for i in held:
                v = view_of[i]
                if v not in fit.albedo:
                    continue
                _score_calibrated(results, calib, m, i,
                                  model_predictor(fit, v, rows.normals[v], rows.basis),
                                  measured[i], ok[i], split[v], rows.lightings[i])  # fmt: skip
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
                    if i not in held:
                        continue
                    if split is None:
                        results[name][i] = rel_rmse((a * shade[i])[ok[i]], measured[i][ok[i]])
                    else:
                        _score_calibrated(results, calib, name, i, lambertian_predictor(a, nrm),
                                          measured[i], ok[i], split[v], rows.lightings[i])  # fmt: skip
        if record is not None:
            record.append({"held": held, "training_lights": dict(fold_lt.lightings),
                           "fits": fits, "held_lights": calib})  # fmt: skip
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


def _given_lightings(frames, doc: dict) -> tuple[dict, str]:
    """{frame index: PointLights} of the lights as the set gave them when lights.json holds
    them beside a refined calibration (``irradiance_given``, ``directions_given`` of `rig
    calibrate normals --refine`, estimated from every frame), and where the start came from."""
    if "irradiance_given" not in doc or "directions_given" not in doc:
        return {}, "calibration/lights.json"
    irr = np.asarray(doc["irradiance_given"], float)
    dirs = np.asarray(doc["directions_given"], float)
    out = {}
    for i, e in enumerate(frames.entries):
        if e["kind"] == "leds" and len(e["leds"]) == 1:
            k = e["leds"][0]
            out[i] = PointLights(dirs[k : k + 1], irr[k : k + 1])
    return out, ("the lights as given (lights.json irradiance_given / directions_given; its "
                 "refined lights, from every frame, are not used)")  # fmt: skip


def _view_pixels(frames, keys: list) -> dict:
    """{view: (P_v, 2) image (row, col)} of the rows' pixels of a `SessionFrames`."""
    out = {}
    for a in dict.fromkeys(keys):
        nm = read_exr(frames.normal_files[a])
        coords = np.argwhere(fit_mask(np.linalg.norm(np.nan_to_num(nm), axis=2) >= 0.5))
        keep = None if frames.keep is None else frames.keep.get(a)
        out[a] = coords if keep is None else coords[keep]
    return out


def lights_mode(choice: str, radiometry: str, calibratable: bool) -> str:
    """``given`` or ``calibrate`` (module doc); ``auto``: calibrate the lights of a set whose
    intensities are relative (an imported set) when its frames allow it (distant single
    lights, the default camera), else the lights as given."""
    if choice != "auto":
        return choice
    return "calibrate" if radiometry == "relative" and calibratable else "given"


def validate_session(args: argparse.Namespace) -> tuple[dict, Path]:
    """Run the folds of ``rig validate`` on ``args.session`` and write the record; (the record,
    its path)."""
    if args.max_folds < 1:
        raise ConfigError(f"validate: --max-folds {args.max_folds} is not allowed; use >= 1")
    if not 1 <= args.materials <= MAX_MATERIALS:
        raise ConfigError(
            f"validate: --materials {args.materials} is not allowed; use 1..{MAX_MATERIALS}"
        )
    block = int(getattr(args, "calibration_block", CALIBRATION_BLOCK_PX))
    if block < 1:
        raise ConfigError(f"validate: --calibration-block {block} is not allowed; use >= 1 px")
    inp = frames_from_session(args)
    frames = inp.frames
    basis = make_basis(args.basis)
    lights = light_keys(frames)
    folds = holdout_folds(lights, args.holdout, args.max_folds)
    keys = view_keys(frames)
    root = sessions_dir(args) / args.session
    lt_path = root / "calibration" / "lights.json"
    lt_doc = json.loads(lt_path.read_text("utf-8")) if lt_path.is_file() else {}
    entries = getattr(frames, "entries", None)
    calibratable = (
        entries is not None
        and getattr(frames, "views", None) is None
        and all(e["kind"] == "leds" and len(e["leds"]) == 1 for e in entries)
        and not any(frames.near_field(a) for a in dict.fromkeys(keys))
    )
    mode = lights_mode(getattr(args, "lights", "auto"),
                       str(inp.description.get("radiometry", "absolute")), calibratable)  # fmt: skip
    if mode == "calibrate" and not calibratable:
        raise InputError(
            f"validate: --lights calibrate needs frames of one distant light each seen by the "
            f"default orthographic camera (an imported image set); session {args.session!r} "
            "has environment, multi-LED or near-field frames or a calibrated camera (use "
            "--lights given)"
        )
    start_lt, start_how = ({}, "calibration/lights.json")
    if mode == "calibrate":
        start_lt, start_how = _given_lightings(frames, lt_doc)
    source_frames = FramesWithNormals(frames, keys, None, start_lt) if start_lt else frames
    rows = spatial_rows(source_frames, basis, keys)
    models = ["off", "albedo", *([f"materials:{args.materials}"] if args.materials > 1 else [])]
    info = json.loads((root / "session.json").read_text("utf-8"))
    nm_path = root / "calibration" / "normals.exr"
    method = (
        read_exr(nm_path, with_metadata=True)[1].get("rig:method", "") if nm_path.is_file() else ""
    )
    source = normals_source(info, getattr(args, "normals", "auto"), method)
    if mode == "given":
        fold_normals = {"session": None, "ps": fold_normals_ps,
                        "refine": lambda tr: fold_normals_refined(tr, basis)}[source]  # fmt: skip
    else:
        fold_normals = {"session": lambda tr: FoldLights(dict(tr.normals),
                                                         fold_lights_ps(tr).lightings),
                        "ps": fold_lights_ps,
                        "refine": lambda tr: fold_lights_refined(tr, basis)}[source]  # fmt: skip
    split = None
    if mode == "calibrate":
        split = {v: pixel_split(c, block) for v, c in _view_pixels(frames, keys).items()}

    def rebuild(normals, lightings):
        return spatial_rows(FramesWithNormals(frames, keys, normals, {**start_lt, **lightings}),
                            basis, keys)  # fmt: skip

    record: list = []
    with progress_bar(mode=args.progress, total=len(folds), desc="validate folds",
                      unit="fold") as bar:  # fmt: skip
        res = validate_rows(rows, lights, folds, tuple(models), progress=bar.update,
                            fold_normals=fold_normals, rebuild=rebuild, split=split,
                            record=record)  # fmt: skip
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
            "frames predicted unscaled" + CALIBRATED_WHAT * (mode == "calibrate")
        ),
        "colour_space": inp.colour_space,
        "normals_source": source,
        "lights_mode": mode,
        "lights_start": start_how,
        "pixel_split": _split_doc(split, block, rows),
        "models": {},
        "fold_lights": _fold_lights_doc(record, names),
    }
    for m, r in res.items():
        held_lights = {names[i]: c for f in record for i, c in f["held_lights"][m].items()}
        doc["models"][m] = {
            "normals": _normals_doc(m, how),
            "light_calibration": _light_doc(m, mode, source, start_how),
            "frames": {names[i]: e for i, e in sorted(r.items())},
            "median": float(np.median(list(r.values()))) if r else math.nan,
            "max": float(np.max(list(r.values()))) if r else math.nan,
        }
        if held_lights:
            doc["models"][m]["held_out_lights"] = held_lights
    path = root / VALIDATE_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=2, sort_keys=True), encoding="utf-8")
    return doc, path


def _fold_lights_doc(record: list, names) -> list:
    """Per fold: its held-out frames and its training lights' calibration (validate.json)."""
    out = []
    for f in record:
        cal = {names[i]: {"irradiance": lt.irradiance[0].tolist(),
                          "direction": lt.directions[0].tolist()}
               for i, lt in sorted(f["training_lights"].items())}  # fmt: skip
        out.append({"held_out": [names[i] for i in f["held"]], "training_lights": cal})
    return out


def _normals_doc(model: str, how: str) -> str:
    if model == "lambertian_ps":
        return "Lambertian photometric stereo of each fold's training frames"
    if model == "lambertian_normals":
        return "the session's normal map (calibration/normals.exr)"
    return how


def _light_doc(model: str, mode: str, source: str, start: str) -> dict:
    """Where a model's lights came from in the folds (validate.json)."""
    if mode == "given":
        return {"training": f"{start} as given", "held_out": f"{start} as given"}
    training = {
        "refine": "refined with the normals and the material from the fold's training frames "
                  "(calibrate.refine: intensities and directions; their mean intensity kept)",
    }.get(source, "relative intensities from the fold's training frames (robust photometric "
                  "stereo, eigenvector solution; directions as given; their mean kept)")  # fmt: skip
    return {
        "start": start,
        "training": training,
        "held_out": f"calibrated on the calibration pixels of its own frame with {model}'s own "
                    "prediction (intensity per channel, direction by Gauss-Newton from the "
                    "given one); scored on the scoring pixels only",
    }  # fmt: skip


def _split_doc(split, block: int, rows) -> dict:
    if split is None:
        return {"scored": "every valid pixel of a held-out frame (no light calibration)"}
    return {
        "rule": f"checkerboard of {block} x {block} px image blocks: (row // {block} + col // "
                f"{block}) even -> calibration pixels, odd -> scoring pixels; the rows' pixels "
                "(--pixels, --seed) of the object",
        "block_px": block,
        "views": {str(v): {"calibration_pixels": int(s.sum()), "scoring_pixels": int((~s).sum())}
                  for v, s in split.items()},
    }  # fmt: skip


__all__ = [
    "CALIBRATION_BLOCK_PX",
    "VALIDATE_FILE",
    "FoldLights",
    "FramesWithNormals",
    "LightFit",
    "calibrate_light",
    "fold_lights_ps",
    "fold_lights_refined",
    "fold_normals_ps",
    "fold_normals_refined",
    "holdout_folds",
    "lambertian_predictor",
    "light_keys",
    "lights_mode",
    "model_predictor",
    "normals_source",
    "pixel_split",
    "validate_rows",
    "validate_session",
]
