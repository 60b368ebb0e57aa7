"""The report's sections of issue 12: the spatially varying material (its albedo map beside the
simulator's truth when there is one, weight maps, the alternation's objective) and the
held-out-light validation (``rig validate``: relighting error per held-out frame beside the
Lambertian photometric-stereo baselines). Unscaled, in one colour space."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from capture.exr import read_exr
from reconstruct.colourspace import convert_rgb
from reconstruct.metrics import rel_rmse, valid_pixels
from reconstruct.svbrdf import render_spatial
from rig.errors import RigError
from rig.pipeline.defaults import VALIDATE_FILE
from rig.pipeline.spatial import load_spatial
from rig.report.frames import _measured_vs_fitted, _session_frames
from rig.report.html import Figure, Section, figure_png, image_png

TITLE_MAPS = "Spatially varying material"
TITLE_VALIDATE = "Held-out lights (rig validate)"


def model_words(name: str) -> str:
    """A spatial model's name (``off``, ``albedo``, ``materials:K``) in words."""
    if name == "off":
        return "one material, no maps"
    if name == "albedo":
        return "albedo map + one material"
    if name.startswith("materials:"):
        return f"albedo map + {name.split(':', 1)[1]} materials with per-pixel weights"
    return name


def _albedo_error(fitted: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Per pixel ||a_fit - a_true|| / ||a_true|| (RGB) where both are set; NaN elsewhere."""
    ok = (np.linalg.norm(fitted, axis=2) > 0) & (np.linalg.norm(truth, axis=2) > 0)
    err = np.full(fitted.shape[:2], np.nan)
    err[ok] = np.linalg.norm(fitted[ok] - truth[ok], axis=1) / np.linalg.norm(truth[ok], axis=1)
    return err


def maps_section(root: Path, brdf_path: Path, numbers: dict) -> Section | None:
    """The albedo and weight maps of ``brdf_path`` (None when it has none)."""
    sm = load_spatial(brdf_path)
    if sm is None:
        return None
    man = sm.manifest
    figs = []
    table = [("model", model_words(str(man["model"]))),
             ("colour space of the maps and materials", sm.mean.colour_space)]  # fmt: skip
    truth_dir = Path(root) / "truth"
    for name, albedo in sm.albedo.items():
        angle = sm.angles[name]
        panels = [albedo]
        t_path = truth_dir / f"albedo-{angle:.2f}deg.exr"
        nums = []
        if t_path.is_file():  # against the simulator's map, in its space (linear sRGB)
            t = read_exr(t_path).astype(float)
            fitted = convert_rgb(albedo.reshape(-1, 3).astype(float), sm.mean.colour_space,
                                 "linear-sRGB").reshape(albedo.shape)  # fmt: skip
            err = _albedo_error(fitted, t)
            t = convert_rgb(t.reshape(-1, 3), "linear-sRGB", sm.mean.colour_space).reshape(t.shape)
            med = float(np.nanmedian(err))
            numbers[f"spatial.{name}.albedo_median_error"] = med
            nums.append(("albedo error, median per pixel", f"{med:.2%}"))
            panels.append(t.astype(np.float32))
        peak = float(np.percentile(albedo[albedo > 0], 99)) if np.any(albedo > 0) else 1.0
        caption = "fitted albedo" + (" | simulator's truth" if len(panels) > 1 else "")
        figs.append(Figure(f"albedo at {angle:g} deg", image_png(np.concatenate(panels, axis=1),
                           exposure=0.9 / peak), caption, nums))  # fmt: skip
        w = sm.weights[name]
        if w.shape[2] > 1:
            grey = np.concatenate([np.repeat(w[..., k : k + 1], 3, axis=2)
                                   for k in range(w.shape[2])], axis=1)  # fmt: skip
            figs.append(Figure(f"weights at {angle:g} deg", image_png(grey, exposure=0.9),
                               "material 1 | material 2 | ...: weight per pixel"))  # fmt: skip
    figs += _fitted_vs_measured(root, sm, numbers)
    hist = man.get("history") or []
    if len(hist) > 1:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(4, 3))
        ax.semilogy(np.arange(1, len(hist) + 1), hist, "o-")
        ax.set_xlabel("alternation (weights | materials)")
        ax.set_ylabel("objective")
        figs.append(Figure("convergence", figure_png(fig), "objective per alternation"))
    choice = man.get("choice")
    if choice:
        table.append(("model choice", choice["reason"]))
    text = (f"albedo map + {man['n_materials']} material(s) with per-pixel weights, in the BRDF "
            f"file's basis; maps per turntable angle ({', '.join(sm.albedo)})")  # fmt: skip
    return Section(TITLE_MAPS, text, tuple(figs), tuple(table))


#: LED frames shown measured | fitted by the spatially varying material (spread over them)
SHOWN_FRAMES = 3


def _fitted_vs_measured(root: Path, sm, numbers: dict) -> list:
    """A few frames of the session predicted by the maps and materials under their own
    calibrated lighting (`reconstruct.svbrdf.render_spatial`), beside the measured frame (the
    maps are in the frames' colour space: the fit's)."""
    try:
        full = _session_frames(Path(root), None)
    except RigError:
        return []
    entries = getattr(full, "entries", [])
    # LED frames only: a render under a full environment map costs minutes at every pixel
    leds = [i for i, e in enumerate(entries) if e["kind"] == "leds"]
    figs = []
    for i in [leds[int(k)] for k in np.unique(np.linspace(0, len(leds) - 1, SHOWN_FRAMES).round())
              if leds]:  # fmt: skip
        view = f"a{float(entries[i]['angle']):g}"
        mask = full._normals(entries[i]["angle"])[0]
        if view not in sm.albedo or sm.albedo[view].shape[:2] != mask.shape:
            continue
        fr = full.load(int(i))
        pred = render_spatial(sm.albedo[view][mask], sm.weights[view][mask], sm.materials,
                              fr.normals, fr.lighting, fr.views, points=fr.points)  # fmt: skip
        ok = valid_pixels(fr)  # scored on the frame's valid pixels
        err = rel_rmse(pred[ok], fr.pixels[ok])
        numbers[f"spatial.frame.{fr.name}.rel_rmse"] = err
        figs.append(_measured_vs_fitted(full, int(i), fr, pred, err))
    return figs


def validate_section(root: Path, numbers: dict) -> Section | None:
    """``reconstruct/validate.json`` of ``rig validate`` (None when it was not run)."""
    path = Path(root) / VALIDATE_FILE
    if not path.is_file():
        return None
    doc = json.loads(path.read_text("utf-8"))
    table = []
    for m, r in doc["models"].items():
        numbers[f"validate.{m}.median"] = r["median"]
        numbers[f"validate.{m}.max"] = r["max"]
        table.append((f"{model_words(m)}: relative RMSE of the held-out frames, unscaled",
                      f"median {r['median']:.1%}, max {r['max']:.1%} over {len(r['frames'])} "
                      "frames"))  # fmt: skip
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3))
    models = list(doc["models"])
    frames = sorted(doc["models"][models[0]]["frames"]) if models else []
    width = 0.8 / max(len(models), 1)
    for k, m in enumerate(models):
        vals = [doc["models"][m]["frames"].get(f, np.nan) for f in frames]
        ax.bar(np.arange(len(frames)) + k * width, vals, width, label=model_words(m))
    ax.set_xticks(np.arange(len(frames)) + 0.4, frames, rotation=60, fontsize=6)
    ax.set_ylabel("relative RMSE (unscaled)")
    ax.legend(fontsize=6)
    figs = (Figure("per held-out frame", figure_png(fig), doc["what"]),)
    return Section(TITLE_VALIDATE, doc["what"], figs, tuple(table))


def spatial_sections(root: Path, brdf_path: Path | None, numbers: dict) -> list[Section]:
    """The sections that apply to this session (none, one or both)."""
    out = [] if brdf_path is None else [maps_section(root, Path(brdf_path), numbers)]
    out.append(validate_section(root, numbers))
    return [s for s in out if s is not None]


__all__ = ["maps_section", "spatial_sections", "validate_section"]
