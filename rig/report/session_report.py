"""`rig report`: one self-contained page about a session — what was captured, how well each
calibration step went, the recovered environment, measured vs fitted images with error maps,
the material under other lighting, BRDF slices and lobes, SpaRSA's convergence and the
plausibility checks, each figure with its numbers.

Everything is read from the session folder (DESIGN.md section 4); nothing is recomputed that a
step already wrote, except the renders of the fitted material. `build_report` returns the page
and a flat dict of the figures' numbers (also written as ``reconstruct/report.json``).
"""

from __future__ import annotations

import json
import os
import shlex
from collections.abc import Callable
from pathlib import Path

import numpy as np

from capture.exr import read_exr
from capture.session import open_session
from reconstruct.brdf import make_brdf
from reconstruct.brdffile import load_brdf
from reconstruct.colourspace import convert_rgb
from reconstruct.envmap import Environment
from reconstruct.metrics import (
    frame_errors,
    negative_fraction_merl,
    novel_lighting_error,
    predict,
    predict_frame,
    rel_rmse,
    valid_pixels,
)
from reconstruct.plausibility import plausibility
from reconstruct.render import render_sphere_normals
from rig.errors import InputError
from rig.report.frames import _measured_vs_fitted, _reference_fit_error, _session_frames
from rig.report.html import (
    STATUS_WORDS,
    Figure,
    Page,
    Section,
    figure_png,
    image_png,
    tonemap,
)
from rig.report.maps import REPORT_ENV_HEIGHT, REPORT_ENVIRONMENTS, SPHERE_SIZE
from rig.report.plan_section import plan_section
from rig.report.plots import brdf_slices_png, first_screen_png, turntable_png
from rig.report.principled_section import principled_section
from rig.report.spatial_section import spatial_sections
from rig.report.summary import summarize
from sim.environments import make_environment

CALIBRATION_STEPS = ("camera", "turntable", "lights", "probe", "normals")
#: frames shown as measured / fitted / error
SHOWN_FRAMES = 4
#: random object pixels per frame behind the per-frame error statistics
STAT_PIXELS = 4000


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list | tuple):
        return ", ".join(_fmt(x) for x in v)
    return str(v)


def _nums(values, digits: int = 3, unit: str = "") -> str:
    """``1.000, 2.500 deg``: numbers at a fixed number of decimals, one unit after them."""
    text = ", ".join(f"{float(v):.{digits}f}" for v in values)
    return f"{text} {unit}".rstrip()


def _read_json(path: Path) -> dict:
    return json.loads(path.read_text("utf-8"))


def _thumb(image: np.ndarray, width: int = 320) -> np.ndarray:
    import cv2

    h, w = image.shape[:2]
    if w <= width:
        return image
    return cv2.resize(image, (width, round(h * width / w)), interpolation=cv2.INTER_AREA)


def rerun_hint(command: str, root: Path) -> str:
    """``rig COMMAND --session NAME`` for the session at ``root``, with ``--sessions-dir`` when
    the session is not in the default folder; every path shell-quoted."""
    default = Path(os.environ.get("RIG_SESSIONS_DIR") or "sessions")
    words = f"rig {command} --session {shlex.quote(root.name)}"
    if Path(root).parent.resolve() != default.resolve():
        words += f" --sessions-dir {shlex.quote(str(root.parent))}"
    return words


def _frames_units(root: Path) -> tuple[str, str]:
    """(colour space, radiometric unit) of the session's processed frames."""
    path = root / "processed" / "index.json"
    if path.is_file():
        for g in _read_json(path).get("groups", {}).values():
            return str(g.get("space", "?")), str(g.get("units", "image units"))
    return "?", "image units"


# ---------------------------------------------------------------------------------------------
# sections


def capture_section(root: Path, numbers: dict) -> Section:
    with open_session(root.parent, root.name, readonly=True) as session:
        info = session.info()
        frames = [f.record for f in session.frame_records()]  # committed, voided ones left out
    blocks: dict[str, int] = {}
    for f in frames:
        blocks[f.get("block", "?")] = blocks.get(f.get("block", "?"), 0) + 1
    angles = sorted({float(f.get("angle_deg") or 0.0) for f in frames})
    patterns = {str(f.get("lights")) for f in frames}
    single = sorted(int(p[4:]) for p in patterns if p.startswith("led:") and p[4:].isdigit())
    others = sorted(p for p in patterns if not (p.startswith("led:") and p[4:].isdigit()))
    alone = [f"each LED alone (led:{single[0]} .. led:{single[-1]})"] if single else []
    numbers["capture.frames"] = len(frames)
    table = [
        ("capture plan", str(info.get("plan_name", "?"))),
        ("frames captured", str(len(frames))),
        ("frames per block", ", ".join(f"{b}: {n}" for b, n in blocks.items())),
        ("turntable angles", ", ".join(f"{a:g}" for a in angles) + " deg"),
        ("light patterns", f"{len(patterns)}: " + ", ".join(alone + others)),
    ]
    figures = []
    index_path = root / "processed" / "index.json"
    if index_path.is_file():
        groups = _read_json(index_path).get("groups", {})
        first_of_block: dict[str, str] = {}
        for name in sorted(groups):
            first_of_block.setdefault(groups[name].get("block", "?"), name)
        for block, name in first_of_block.items():
            g = groups[name]
            img = read_exr(root / g["file"])
            figures.append(
                Figure(f"{block}", image_png(_thumb(img)), name,
                       [("lights", str(g.get("lights"))),
                        ("turntable angle", f"{float(g.get('angle_deg') or 0.0):g} deg"),
                        ("exposures", _exposures(g.get("exposures_s") or []))]),
            )  # fmt: skip
        numbers["capture.processed_groups"] = len(groups)
    return Section("Capture", f"Session {info.get('name', root.name)!r}: what the bench recorded.",
                   figures, table)  # fmt: skip


def _exposures(seconds) -> str:
    """``4 ms, 500 us, 62.5 us``: exposure times in the unit that reads best."""
    out = []
    for t in seconds:
        t = float(t)
        out.append(
            f"{t:g} s" if t >= 1 else f"{t * 1e3:.3g} ms" if t >= 1e-3 else f"{t * 1e6:.3g} µs"
        )
    return ", ".join(out)


def _angle_deg(a, b) -> np.ndarray:
    """Angle (deg) between unit vectors (..., 3)."""
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    return np.degrees(np.arccos(np.clip(np.sum(a * b, axis=-1), -1.0, 1.0)))


def _truth(root: Path) -> dict | None:
    path = root / "truth" / "scene.json"
    return _read_json(path) if path.is_file() else None


def _camera_rows(doc: dict, truth: dict | None) -> list[tuple[str, str, str, object]]:
    """Rows (label, text, report.json key, value) of the camera calibration."""
    rep = doc.get("report", {})
    K = np.asarray(doc["camera"]["K"], float)
    rows: list[tuple[str, str, str, object]] = []
    if "rms_px" in rep:
        rows.append(("reprojection error, RMS", f"{rep['rms_px']:.3f} px", "rms_px", rep["rms_px"]))
    if "mean_px" in rep and "p95_px" in rep:
        rows.append(
            (
                "reprojection error, mean / 95th percentile",
                f"{rep['mean_px']:.3f} / {rep['p95_px']:.3f} px",
                "mean_px",
                rep["mean_px"],
            )
        )
        rows.append(("", "", "p95_px", rep["p95_px"]))
    if "holdout_rms_px" in rep:
        rows.append(
            (
                "reprojection error of held-out views, RMS",
                f"{rep['holdout_rms_px']:.3f} px",
                "holdout_rms_px",
                rep["holdout_rms_px"],
            )
        )
    if "views_used" in rep:
        rows.append(("board views used", str(rep["views_used"]), "views_used", rep["views_used"]))
    if "coverage_fraction" in rep:
        rows.append(
            (
                "image area the board covered",
                f"{rep['coverage_fraction']:.0%}",
                "coverage_fraction",
                rep["coverage_fraction"],
            )
        )
    rows.append(
        ("focal length fx / fy", f"{K[0, 0]:.1f} / {K[1, 1]:.1f} px", "fx_px", float(K[0, 0]))
    )
    rows.append(("", "", "fy_px", float(K[1, 1])))
    pose = {
        "turntable": "the turntable calibration (board on the turntable)",
        "assumed": "assumed (the nominal bench geometry)",
    }.get(doc.get("pose_source"), str(doc.get("pose_source")))
    rows.append(("camera pose from", pose, "", None))
    if truth is not None:
        fx = float(np.asarray(truth["camera"]["K"])[0, 0])
        err = abs(float(K[0, 0]) - fx) / fx
        rows.append(
            (
                "focal length fx vs the simulator's truth",
                f"{err:.3%} off",
                "fx_error_vs_truth_rel",
                err,
            )
        )
    return rows  # fmt: skip


def _turntable_rows(doc: dict, truth: dict | None) -> list[tuple[str, str, str, object]]:
    """Rows of the turntable calibration; the measured angles are rotations from the first
    board view, so they are shown beside the commanded angle of that view."""
    commanded = [float(a) for a in doc.get("commanded_deg", [])]
    measured = [float(a) for a in doc.get("measured_deg", [])]
    axis = doc.get("axis_camera", [])
    rows: list[tuple[str, str, str, object]] = []
    if commanded:
        rows.append(("commanded angles, in capture order", _nums(commanded, 0, "deg"), "", None))
    if measured and commanded:
        rows.append(
            (
                f"measured rotation from the first view (commanded {commanded[0]:g} deg)",
                _nums(measured, 2, "deg"),
                "",
                None,
            )
        )
        expected = [a - commanded[0] for a in commanded]
        rows.append(("commanded rotation from the first view", _nums(expected, 2, "deg"), "", None))
    if "scale" in doc:
        rows.append(
            ("angle scale, measured / commanded", f"{doc['scale']:.4f}", "scale", doc["scale"])
        )
    if "offset_deg" in doc:
        rows.append(
            ("angle offset", f"{doc['offset_deg']:.3f} deg", "offset_deg", doc["offset_deg"])
        )
    if "residual_deg_max" in doc:
        rows.append(
            (
                "largest residual, measured - scale x commanded",
                f"{doc['residual_deg_max']:.3f} deg",
                "residual_deg_max",
                doc["residual_deg_max"],
            )
        )
    if len(axis) == 3:
        rows.append(("rotation axis (camera frame, unit vector)", _nums(axis, 4), "", None))
    if "point_camera_m" in doc:
        rows.append(
            (
                "a point on the axis (camera frame)",
                _nums(np.asarray(doc["point_camera_m"]) * 1e3, 1, "mm"),
                "",
                None,
            )
        )
    if "translation_residual_m" in doc:
        rows.append(
            (
                "board position residual about the axis",
                f"{doc['translation_residual_m'] * 1e3:.2f} mm",
                "translation_residual_m",
                doc["translation_residual_m"],
            )
        )
    return rows  # fmt: skip


def _lights_rows(doc: dict, truth: dict | None) -> list[tuple[str, str, str, object]]:
    L = doc["lights"]
    found = np.asarray(L["found"], bool)
    rows: list[tuple[str, str, str, object]] = [
        ("LEDs found", f"{int(found.sum())} of {found.size}", "leds_found", int(found.sum())),
        ("", "", "leds", int(found.size)),
    ]
    irr = np.asarray(L["irradiance"], float)[found]
    if irr.size:
        spread = float(irr.std() / max(irr.mean(), 1e-300))
        rows.append(("irradiance at the object, spread over the LEDs (std / mean)",
                     f"{spread:.2%}", "irradiance_spread_rel", spread))  # fmt: skip
    if truth is not None and found.any():
        err = _angle_deg(np.asarray(L["directions"])[found],
                         np.asarray(truth["lights"]["directions_from_object"])[found])  # fmt: skip
        rows += [("LED direction vs the simulator's truth, mean / max",
                  f"{err.mean():.2f} / {err.max():.2f} deg", "direction_error_mean_deg",
                  float(err.mean())),
                 ("", "", "direction_error_max_deg", float(err.max()))]  # fmt: skip
    staged = np.asarray(L.get("from_stage_model") or [False] * found.size, bool)
    reg = L.get("registration")
    if staged.any() and reg:
        rows.append((f"LEDs behind the object, from the registered stage layout "
                     f"(residual RMS / max over the {len(reg['leds'])} found)",
                     f"{int(staged.sum())}: {1e3 * reg['residual_rms_m']:.1f} / "
                     f"{1e3 * reg['residual_max_m']:.1f} mm", "leds_from_stage_model",
                     int(staged.sum())))  # fmt: skip
        if truth is not None:
            err = _angle_deg(np.asarray(L["directions"])[staged],
                             np.asarray(truth["lights"]["directions_from_object"])[staged])  # fmt: skip
            rows.append(("their direction vs the simulator's truth, max",
                         f"{err.max():.2f} deg", "stage_direction_error_max_deg",
                         float(err.max())))  # fmt: skip
    return rows


def _probe_rows(doc: dict, truth: dict | None) -> list[tuple[str, str, str, object]]:
    rows: list[tuple[str, str, str, object]] = []
    for ball, words in (("chrome_ball", "chrome ball"), ("diffuse_ball", "diffuse ball")):
        if ball in doc:
            fit = doc[ball].get("fit_px")
            if fit is not None:
                rows.append((f"{words}: outline fit", f"{fit:.2f} px", f"{ball}.outline_fit_px",
                             fit))  # fmt: skip
            if truth is not None:
                d = np.asarray(doc[ball]["center_m"]) - np.asarray(truth[ball]["center"])
                mm = float(np.linalg.norm(d) * 1e3)
                rows.append((f"{words}: centre vs the simulator's truth", f"{mm:.1f} mm",
                             f"{ball}.centre_error_mm", mm))  # fmt: skip
    return rows


def _normals_rows(root: Path, truth: dict | None) -> list[tuple[str, str, str, object]]:
    n = read_exr(root / "calibration" / "normals.exr")
    mask = np.linalg.norm(n, axis=2) >= 0.5
    rows: list[tuple[str, str, str, object]] = [
        ("object pixels with a normal (turntable at 0 deg)", str(int(mask.sum())), "pixels",
         int(mask.sum()))
    ]  # fmt: skip
    ref_path = root / "truth" / "normals-0.00deg.exr"
    if truth is not None and ref_path.is_file():
        ref = read_exr(ref_path)
        both = mask & (np.linalg.norm(ref, axis=2) >= 0.5)
        if both.any():
            err = _angle_deg(n[both], ref[both])
            mean, p95 = float(err.mean()), float(np.percentile(err, 95))
            rows += [("normal vs the simulator's truth, mean / 95th percentile",
                      f"{mean:.2f} / {p95:.2f} deg", "error_vs_truth_mean_deg", mean),
                     ("", "", "error_vs_truth_p95_deg", p95)]  # fmt: skip
    return rows


def calibration_sections(root: Path, numbers: dict) -> list[Section]:
    """One section per calibration step: its figures (the PNG the step wrote; the turntable's
    redrawn in angle order), its quality numbers and, on the simulated bench, its error
    against the simulator's ground truth."""
    calib = root / "calibration"
    truth = _truth(root)
    files = {"camera": "camera.json", "turntable": "turntable.json", "lights": "lights.json",
             "probe": "probes.json", "normals": "normals.exr"}  # fmt: skip
    readers = {"camera": _camera_rows, "turntable": _turntable_rows, "lights": _lights_rows,
               "probe": _probe_rows}  # fmt: skip
    out = []
    for step in CALIBRATION_STEPS:
        path = calib / files[step]
        pngs = sorted(calib.glob(f"{step}*.png"))
        if not path.is_file():
            out.append(Section(f"Calibration: {step}", "not calibrated in this session (run `"
                               + rerun_hint(f"calibrate {step}", root) + "`)", status="missing"))  # fmt: skip
            continue
        doc = _read_json(path) if path.suffix == ".json" else {}
        try:
            rows = _normals_rows(root, truth) if step == "normals" else readers[step](doc, truth)
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            rows = [("unreadable", f"{path.name}: {exc}", "", None)]
        for _, _, key, v in rows:
            if key and isinstance(v, int | float) and not isinstance(v, bool):
                numbers[f"calibration.{step}.{key}"] = v
        advice = doc.get("advice") or (doc.get("report") or {}).get("advice") or []
        status = "warn" if advice else "ok"
        numbers[f"verdict.calibration.{step}"] = status
        text = "; ".join(advice) if advice else "quality: good"
        figs = [Figure(p.stem, p.read_bytes(), "") for p in pngs]
        if step == "turntable" and doc.get("commanded_deg") and doc.get("residual_deg"):
            figs = [Figure("residual per view", turntable_png(
                doc["commanded_deg"], doc["residual_deg"], float(doc.get("scale", 1.0)),
                float(doc.get("offset_deg", 0.0))), "in order of the commanded angle")]  # fmt: skip
        table = [(label, text_) for label, text_, _, _ in rows if label]
        out.append(Section(f"Calibration: {step}", text, figs, table, status))
    return out


def environment_section(root: Path, numbers: dict) -> Section:
    path = root / "calibration" / "environment.exr"
    if not path.is_file():
        return Section("Recovered environment", "no calibration/environment.exr", status="missing")
    env = Environment(read_exr(path))
    power = env.power()
    space, units = _frames_units(root)
    numbers["environment.power"] = [float(x) for x in power]
    rows = [
        ("size", f"{env.height} x {env.width} texels, lat-long"),
        (f"power Σ L dω, R / G / B ({space}; radiance in {units}, times sr)",
         " / ".join(f"{x:.0f}" for x in power)),
    ]  # fmt: skip
    figs = [Figure("from the chrome ball", image_png(env.radiance), "")]
    truth = root / "truth" / "environment.exr"
    if truth.is_file():
        true_env = Environment(read_exr(truth))
        if true_env.height > env.height:
            true_env = true_env.downsample(env.height)
        figs.append(
            Figure("simulator's ground truth", image_png(true_env.radiance), "same resolution")
        )
        lum, tlum = env.radiance.mean(axis=2).ravel(), true_env.radiance.mean(axis=2).ravel()
        dirs = env.directions.reshape(-1, 3)
        err = float(_angle_deg(dirs[np.argmax(lum)], dirs[np.argmax(tlum)]))
        # the map is in the session's image units: one scale (the median ratio), then the
        # median relative error per texel (robust to the few texels a sun smears over)
        e, t = env.radiance.mean(axis=2).ravel(), true_env.radiance.mean(axis=2).ravel()
        ok = (e > 0) & (t > 0)
        rel = float("nan")
        if ok.any():
            scale = float(np.median(t[ok] / e[ok]))
            rel = float(np.median(np.abs(scale * e[ok] - t[ok]) / t[ok]))
        numbers["environment.brightest_direction_error_deg"] = err
        numbers["environment.radiance_median_rel_error_vs_truth"] = rel
        rows += [("brightest texel vs the simulator's truth", f"{err:.1f} deg apart"),
                 ("radiance per texel vs truth, median relative error (after one overall "
                  "scale: the truth is in other units)", f"{rel:.1%}")]  # fmt: skip
    numbers["environment.height"] = env.height
    return Section(
        "Recovered environment", "Lat-long map, fixed orientation (docs/formats.md).", figs, rows
    )


#: verdicts: a figure at most OK is reported "ok", at most WARN "warn", beyond it "bad"
FRAME_ERROR_OK, FRAME_ERROR_WARN = 0.03, 0.10
NOVEL_ERROR_OK, NOVEL_ERROR_WARN = 0.03, 0.10


def _verdict(value: float, ok: float, warn: float) -> str:
    return "ok" if value <= ok else ("warn" if value <= warn else "bad")


def _bytes(n: float) -> str:
    return f"{n / 2**30:.1f} GiB" if n >= 2**30 else f"{n / 2**20:.1f} MiB"


def fit_rows(brdf) -> list[tuple[str, str]]:
    """The fit's settings and diagnostics in words (what the BRDF file records)."""
    diag = brdf.diagnostics or {}
    settings = brdf.settings or {}
    n = brdf.basis.n_functions
    params = settings.get("basis_params") or {}
    shape = " x ".join(f"{params[k]} {w}" for k, w in (("n_theta_h", "θh"), ("n_theta_d", "θd"),
                       ("n_phi_d", "φd")) if k in params)  # fmt: skip
    rows = [("basis", f"{brdf.basis.name}: {n} functions per colour channel"
             + (f" ({shape})" if shape else "")),
            ("non-zero coefficients, R / G / B", " / ".join(str(k) for k in brdf.nnz)
             + f" of {n}"),
            ("colour space of the BRDF file", str(brdf.colour_space))]  # fmt: skip
    inp = settings.get("input") or {}
    frames = settings.get("frames") or inp.get("frames_used")
    if frames:
        rows.append(("frames fitted", f"{frames} ({', '.join(f'{a:g}' for a in inp.get('angles_deg', []))} deg"
                     " turntable angles)" if inp.get("angles_deg") else str(frames)))  # fmt: skip
    for why, count in (inp.get("skipped") or {}).items():
        rows.append(("frames left out", f"{count} ({why})"))
    if settings.get("pixels"):
        rows.append(("pixels fitted", f"{settings['pixels']:,} of {settings.get('pixels_masked', 0):,} "
                     "object pixels (all frames)"))  # fmt: skip
    if inp.get("row_weights"):
        rows.append(("pixel weights", str(inp["row_weights"])))
    if "auto" in diag:
        rows.append(("regularisation λ", f"{diag['auto']['chosen_fraction']:.0e} x λmax, chosen "
                     "on held-out frames"))  # fmt: skip
    elif settings.get("lambda_kind") == "fraction":
        rows.append(("regularisation λ", f"{settings['lambda_value']:.0e} x λmax"))
    elif "lambda_value" in settings:
        rows.append(("regularisation λ", f"{settings['lambda_value']:.3g}"))
    mf = diag.get("multiframe") or {}
    if mf.get("cv_folds"):
        rows.append(("cross-validation", f"{mf['cv_folds']} folds, by {mf.get('cv_by', 'frame')}"))
    if mf.get("mode"):
        how = {
            "stacked": "the stacked system in memory",
            "normal": "normal equations accumulated frame by frame",
        }.get(mf["mode"], mf["mode"])
        size = (
            f" ({_bytes(mf['stacked_bytes'])} of a {_bytes(mf['memory_limit'])} limit)"
            if (mf.get("stacked_bytes") and mf.get("memory_limit"))
            else ""
        )
        engine = {"local": "this machine", "dask": "Dask"}.get(mf.get("engine"), mf.get("engine"))
        rows.append(("solved as", f"{how}{size}, on {engine or 'this machine'}"))
    res = mf.get("relative_residual") or [c.get("residual_rel") for c in diag.get("channels", [])
                                          if isinstance(c, dict)]  # fmt: skip
    if res and all(r is not None for r in res):
        rows.append(("fit residual, R / G / B (relative RMS, noise-weighted)",
                     " / ".join(f"{100 * r:.1f}" for r in res) + " %"))  # fmt: skip
    return rows


def fit_sections(
    root: Path,
    brdf_path: Path,
    numbers: dict,
    progress: Callable[[str], None],
    shared: dict | None = None,
) -> list[Section]:
    """The sections about the fitted BRDF; ``shared`` receives what the first screen shows
    (``measured``: a frame measured and fitted; ``spheres``: the material under each map)."""
    shared = {} if shared is None else shared
    brdf = load_brdf(brdf_path)
    sections = []
    diag = brdf.diagnostics or {}
    if "residual_rel" in diag:
        numbers["fit.residual_rel"] = float(diag["residual_rel"])

    # measured vs fitted, per frame
    progress("measured vs fitted")
    try:
        source = _session_frames(root, STAT_PIXELS)
        full = _session_frames(root, None)
    except InputError as exc:
        source = None
        sections.append(Section("Measured vs fitted", str(exc), status="missing"))
    if source is not None:
        sections.append(_measured_vs_fitted_section(brdf, source, full, numbers, shared))

    progress("novel lighting")
    sections.append(novel_lighting_section(root, brdf, numbers, shared))
    progress("plan coverage")

    sections.append(plan_section(root, numbers))
    progress("principled fit")

    spheres = shared.get("spheres") or {}
    sections.append(principled_section(brdf, numbers, references={k: img for k, (img, _) in
                                                                  spheres.items()}))  # fmt: skip

    progress("BRDF plots")
    figs = [Figure("slices and lobes", brdf_slices_png(brdf, brdf_path.name), brdf_path.name)]
    if spheres:
        strip = np.concatenate([tonemap(img) for img, _ in spheres.values()], axis=1)
        figs.append(Figure("spheres", image_png(strip),
                           " | ".join(f"under '{k}'" for k in spheres)
                           + f" ({SPHERE_SIZE} px, linear sRGB, each at its own exposure)"))  # fmt: skip
    sections.append(Section("BRDF slices and lobes", "θh / θd slices and polar lobes of the "
                            "fitted BRDF; the fitted material on a sphere under the report's maps.",
                            figs, fit_rows(brdf)))  # fmt: skip

    sections.append(convergence_section(diag, numbers))

    progress("plausibility")
    sections.append(plausibility_section(root, brdf, numbers))
    return sections


def plausibility_section(root: Path, brdf, numbers: dict) -> Section:
    """Negative values (sampled and on the MERL grid), reciprocity, the white furnace, in the
    BRDF file's own colour space (the numbers `rig reconstruct` printed); the albedo against the
    true material's when the session has ground truth (in the truth's space)."""
    space = str(brdf.colour_space)
    rep = plausibility(brdf)
    numbers["plausibility.colour_space"] = space
    numbers["plausibility.negative_fraction"] = rep.negative_fraction
    numbers["plausibility.reciprocity_error"] = rep.reciprocity_error
    numbers["plausibility.max_albedo"] = rep.max_albedo
    neg_merl = negative_fraction_merl(brdf)
    numbers["plausibility.negative_fraction_merl"] = neg_merl
    normal = rep.albedo[0]
    rows = [
        ("negative values, sampled over the hemisphere", f"{rep.negative_fraction:.2%}"),
        ("negative values on the MERL grid", f"{neg_merl:.2%}"),
        ("reciprocity error, ρ(ωi, ωo) vs ρ(ωo, ωi) (relative)", f"{rep.reciprocity_error:.1e}"),
        (f"directional albedo (white furnace) at normal incidence, R / G / B ({space})",
         " / ".join(f"{a:.3f}" for a in normal)),
        (f"directional albedo, largest over incidences {rep.incidence_deg.min():g}-"
         f"{rep.incidence_deg.max():g} deg and channels ({space})", f"{rep.max_albedo:.3f}"
         + (" (<= 1: conserves energy)" if rep.energy_conserving else " (> 1: gains energy)")),
    ]  # fmt: skip
    truth_doc = (_truth(root) or {}).get("object", {})
    truth_space = truth_doc.get("colour_space", "linear-sRGB")
    mat = dict(truth_doc.get("material", {}))
    if mat:
        truth = make_brdf(mat.pop("model"), **mat)
        ratio = plausibility(brdf.in_space(truth_space)).albedo[0] / np.maximum(
            plausibility(truth).albedo[0], 1e-300
        )
        numbers["plausibility.albedo_ratio_vs_truth"] = [float(r) for r in ratio]
        rows.append((f"albedo at normal incidence, fit / the simulator's truth, R / G / B "
                     f"(both in {truth_space})", " / ".join(f"{r:.3f}" for r in ratio)))  # fmt: skip
    status = "ok" if rep.plausible else "bad"
    numbers["verdict.plausibility"] = status
    text = (
        "Negative values, reciprocity and directional albedo (white furnace) of the fitted BRDF "
        f"in its own colour space, {space}. Verdict: "
        + ("plausible." if rep.plausible else f"NOT plausible: {rep.problems()}.")
    )
    return Section("Plausibility", text, [_albedo_plot(rep, space)], rows, status)


def _measured_vs_fitted_section(
    brdf, source, full, numbers: dict, shared: dict | None = None
) -> Section:
    """Every usable frame predicted under its own calibrated lighting: per frame, per frame
    class and pooled (`reconstruct.metrics.frame_errors`), and a few frames as images (the
    first environment frame, or the first shown, goes to ``shared['measured']``)."""
    fe = frame_errors(brdf, source)
    n = len(fe.errors)
    numbers["fit.frames"] = int(n)
    numbers["fit.frame_rel_rmse_median"] = fe.median
    numbers["fit.frame_rel_rmse_max"] = fe.max
    numbers["fit.pooled_rel_rmse"] = fe.pooled
    pooled = [("relative RMSE per frame, median / max", f"{fe.median:.1%} / {fe.max:.1%}"),
              ("relative RMSE over all pixels of all frames", f"{fe.pooled:.1%}")]  # fmt: skip
    rows = []
    for kind, st in fe.by_kind().items():
        numbers[f"fit.{kind}.frames"] = st["frames"]
        numbers[f"fit.{kind}.frame_rel_rmse_median"] = st["median"]
        numbers[f"fit.{kind}.frame_rel_rmse_max"] = st["max"]
        words = {"leds": "LED", "environment": "environment"}.get(kind, kind)
        rows.append((f"{words} frames ({st['frames']}): relative RMSE median / max",
                     f"{st['median']:.1%} / {st['max']:.1%}"))  # fmt: skip
    figs = [Figure("relative RMSE per frame", _error_bars(fe), "bars coloured by frame class",
                   pooled)]  # fmt: skip
    show = np.linspace(0, n - 1, min(SHOWN_FRAMES, n)).round().astype(int).tolist()
    kinds = list(fe.kinds)
    first = next((i for i in show if kinds[i] == "environment"), show[0] if show else None)
    for i in show:
        fr = full.load(i)
        pred = predict_frame(brdf, fr)
        ok = valid_pixels(fr)  # scored on the frame's valid pixels
        err = rel_rmse(pred[ok], fr.pixels[ok])
        fig, (meas_img, fit_img) = _measured_vs_fitted(full, i, fr, pred, err, images=True)
        figs.append(fig)
        if shared is not None and i == first:
            shared["measured"] = (fr.name or f"frame {i}", meas_img, fit_img, err)
    status = _verdict(fe.median, FRAME_ERROR_OK, FRAME_ERROR_WARN)
    numbers["verdict.fit"] = status
    text = (
        f"Every usable frame of the session ({n}) rendered with the fitted BRDF under its own "
        f"calibrated lighting; {STAT_PIXELS} random object pixels per frame. The per-frame median "
        "says how well a typical frame is reproduced; the figure over all pixels of all frames "
        "is dominated by the brightest frames; the fit's own residual (BRDF section) is weighted "
        "by each pixel's inverse noise variance, so it counts dim frames as much as their "
        f"information. Verdict: {STATUS_WORDS[status]} (per-frame median <= {FRAME_ERROR_OK:.0%} "
        f"good, <= {FRAME_ERROR_WARN:.0%} check, above it poor)."
    )
    return Section("Measured vs fitted", text, figs, rows, status=status)


def _error_bars(fe) -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 2.6))
    kinds = sorted(set(fe.kinds))
    colours = ("#3b7dd8", "#d8823b", "#3bd87d", "#8a3bd8")
    for j, kind in enumerate(kinds):
        idx = np.flatnonzero(np.array(fe.kinds) == kind)
        ax.bar(idx, fe.errors[idx] * 100, color=colours[j % len(colours)], label=kind or "frames")
    ax.axhline(FRAME_ERROR_OK * 100, color="k", lw=0.8, ls="--")
    ax.set_xlabel("frame")
    ax.set_ylabel("relative RMSE (%)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return figure_png(fig)


def novel_lighting_section(
    root: Path, brdf, numbers: dict, shared: dict | None = None, *, size: int = SPHERE_SIZE
) -> Section:
    """The fitted material on a sphere under `REPORT_ENVIRONMENTS`, which the fit never saw on
    a sphere; beside the simulator's true material when the session has ground truth, compared
    in the truth's colour space with no scale. The verdict is the unscaled error's; the
    per-channel least-squares factor is a diagnostic (docs/getting-started.md) that reads 1.00
    when the fit has the truth's colour and power. The renders go to ``shared['spheres']``."""
    truth_doc = (_truth(root) or {}).get("object", {})
    mat = dict(truth_doc.get("material", {}))
    truth = make_brdf(mat.pop("model"), **mat) if mat else None
    space = truth_doc.get("colour_space", "linear-sRGB")
    figs, rows, statuses = [], [], []
    spheres: dict = {}
    for name in REPORT_ENVIRONMENTS:
        env = make_environment(name, height=REPORT_ENV_HEIGHT, seed=0)
        if truth is None:
            normals = render_sphere_normals(size)
            mask = np.linalg.norm(normals, axis=2) > 0.5
            fit = brdf.in_space("linear-sRGB")  # the synthetic environments are linear sRGB
            pred = np.zeros((size, size, 3))
            pred[mask] = predict(fit, normals[mask], None, env)
            spheres[name] = (pred, None)
            figs.append(Figure(f"fitted material under '{name}'", image_png(pred),
                               "sphere, orthographic view, linear sRGB"))  # fmt: skip
            continue
        ne = novel_lighting_error(brdf, truth, env, size=size, space=space)
        numbers[f"novel.{name}.rel_rmse_vs_truth"] = ne.rel_rmse
        numbers[f"novel.{name}.channel_factor"] = [float(f) for f in ne.channel_factor]
        status = _verdict(ne.rel_rmse, NOVEL_ERROR_OK, NOVEL_ERROR_WARN)
        statuses.append(status)
        shown = ne.fit if space == "linear-sRGB" else convert_rgb(
            ne.fit.reshape(-1, 3), space, "linear-sRGB").reshape(ne.fit.shape)  # fmt: skip
        spheres[name] = (shown, ne.rel_rmse)
        nums = [
            (f"relative RMSE vs the true material, unscaled ({space})", f"{ne.rel_rmse:.1%}"),
            ("diagnostic: least-squares factor fit / truth per channel, R / G / B",
             " / ".join(f"{f:.3f}" for f in ne.channel_factor)),
        ]  # fmt: skip
        rows += [(f"under '{name}': {k}", v) for k, v in nums]
        png = _reference_fit_error(ne.reference, ne.fit, ("true material", "fitted"))
        figs.append(Figure(f"under '{name}'", png,
                           f"true | fitted | |error| / p99, {space}, no scale", nums))  # fmt: skip
    if shared is not None:
        shared["spheres"] = spheres
    status = "ok"
    for s_ in ("warn", "bad"):
        if s_ in statuses:
            status = s_
    if truth is not None:
        numbers["verdict.novel"] = status
    text = (f"The fitted BRDF on a sphere ({size} px, orthographic view) under "
            f"{', '.join(repr(k) for k in REPORT_ENVIRONMENTS)}.")  # fmt: skip
    if truth is not None:
        text += (
            f" Compared with the simulator's true material in {space} (the fit converted from "
            f"{brdf.colour_space} through colour-science), unscaled. Verdict: "
            f"{STATUS_WORDS[status]} (worst relative RMSE <= {NOVEL_ERROR_OK:.0%} good, "
            f"<= {NOVEL_ERROR_WARN:.0%} check, above it poor). The per-channel factor is a "
            "diagnostic, not part of the verdict: 1.00 when the fit has the truth's colour and "
            "power; a few percent off in one channel says where the colour error is."
        )
    return Section("Material under other lighting", text, figs, rows, status=status)


def convergence_section(diag: dict, numbers: dict) -> Section:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    channels = diag.get("channels") or []
    hist = [c for c in channels if isinstance(c, dict) and c.get("history")]
    rows = []
    for k, c in enumerate(channels):
        if isinstance(c, dict):
            stop = {
                "gap": "duality gap small enough",
                "objective": "objective stopped changing",
                "max_iter": "iteration limit",
            }.get(c.get("stop_reason"), c.get("stop_reason"))
            gap = c.get("relative_gap")
            rows.append((f"channel {'RGB'[k] if k < 3 else k}",
                         f"{c.get('iterations')} iterations, stopped: {stop}"
                         + (f" (relative duality gap {gap:.0e})" if isinstance(gap, float) else "")
                         + f", {c.get('nnz')} non-zero coefficients"))  # fmt: skip
            if c.get("iterations") is not None:
                numbers[f"sparsa.channel{k}.iterations"] = c.get("iterations")
    if not hist:
        return Section(
            "SpaRSA convergence",
            "the BRDF file holds no per-iteration history",
            table=rows,
            status="missing",
        )
    fig, ax = plt.subplots(1, 2, figsize=(9, 3))
    for k, c in enumerate(hist):
        h = c["history"]
        it = np.asarray(h.get("iteration", range(len(h["objective"]))), float)
        obj = np.asarray(h["objective"], float)
        ax[0].semilogy(it, (obj - obj.min()) / max(abs(obj.min()), 1e-300) + 1e-16,
                       label=f"channel {k}")  # fmt: skip
        ax[1].semilogy(it, np.maximum(np.asarray(h["gap"], float), 1e-16), label=f"channel {k}")
    ax[0].set_title("(objective - final) / final")
    ax[1].set_title("relative duality gap")
    for a in ax:
        a.set_xlabel("iteration")
        a.grid(alpha=0.3)
        a.legend()
    return Section("SpaRSA convergence", "Per colour channel at the final lambda (SpaRSA with continuation; history downsampled).",
                   [Figure("convergence", figure_png(fig))], rows)  # fmt: skip


def _albedo_plot(rep, space: str) -> Figure:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3))
    alb = np.asarray(rep.albedo)
    for c, col in enumerate(("r", "g", "b")[: alb.shape[1]]):
        ax.plot(rep.incidence_deg, alb[:, c], col + "-o", ms=3)
    ax.axhline(1.0, color="k", lw=0.8, ls="--")
    ax.set_xlabel("incidence (deg)")
    ax.set_ylabel(f"directional albedo ({space})")
    ax.grid(alpha=0.3)
    return Figure("white furnace", figure_png(fig),
                  f"directional albedo per channel R, G, B ({space}); <= 1 conserves energy")  # fmt: skip


# ---------------------------------------------------------------------------------------------


def build_report(
    root: Path, brdf_path: Path | None = None, progress: Callable[[str], None] | None = None
):
    """(Page, numbers) for the session at ``root``; ``brdf_path`` defaults to the newest
    ``reconstruct/*.npz``."""
    root = Path(root)
    progress = progress or (lambda stage: None)
    if not (root / "session.json").is_file():
        raise InputError(f"report: {root} is not a session (no session.json); see `rig session ls`")
    numbers: dict = {}
    progress("capture")
    sections = [capture_section(root, numbers)]
    progress("calibration")
    sections += calibration_sections(root, numbers)
    sections.append(environment_section(root, numbers))
    if brdf_path is None:
        found = sorted((root / "reconstruct").glob("*.npz"), key=lambda p: p.stat().st_mtime)
        brdf_path = found[-1] if found else None
    shared: dict = {}
    if brdf_path is None:
        sections.append(Section("Reconstruction", "no BRDF file in reconstruct/ (run `"
                                + rerun_hint("reconstruct", root) + "`)", status="missing"))  # fmt: skip
    else:
        sections += fit_sections(root, Path(brdf_path), numbers, progress, shared)

    sections += spatial_sections(root, brdf_path, numbers)
    figure = None
    if shared.get("measured") is not None or shared.get("spheres"):
        figure = Figure("the material", first_screen_png(shared.get("measured"),
                        shared.get("spheres") or {}),
                        "a measured frame beside the fit under the same lighting, then the fitted "
                        f"material on a sphere under {len(shared.get('spheres') or {})} maps "
                        "(linear sRGB, tone-mapped)")  # fmt: skip
    summary = summarize(root, numbers, sections, hint=lambda c: rerun_hint(c, root),
                        figure=figure, brdf_path=brdf_path)  # fmt: skip
    page = Page(f"rig report: session {root.name}", f"{root}", tuple(sections), summary)
    return page, numbers


__all__ = ["REPORT_ENVIRONMENTS", "SPHERE_SIZE", "build_report", "rerun_hint"]
