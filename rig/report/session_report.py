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
from collections.abc import Callable
from pathlib import Path

import numpy as np

from capture.exr import read_exr
from capture.session import open_session
from reconstruct.brdf import make_brdf
from reconstruct.brdffile import load_brdf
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
from rig.pipeline.novel import NOVEL_ENVIRONMENTS
from rig.pipeline.plots import plot_brdf
from rig.report.frames import _measured_vs_fitted, _reference_fit_error, _session_frames
from rig.report.html import Figure, Page, Section, figure_png, image_png
from rig.report.plan_section import plan_section
from rig.report.principled_section import principled_section
from rig.report.spatial_section import spatial_sections
from sim.environments import make_environment

CALIBRATION_STEPS = ("camera", "turntable", "lights", "probe", "normals")
#: frames shown as measured / fitted / error
SHOWN_FRAMES = 4
#: random object pixels per frame behind the per-frame error statistics
STAT_PIXELS = 4000
#: environment resolution of the report's re-renders (the fit's default is 64 rows)
REPORT_ENV_HEIGHT = 32


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list | tuple):
        if len(v) > 6:
            return f"[{len(v)} values]"
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return str(v)


def _scalars(doc: dict, prefix: str = "", depth: int = 0) -> list[tuple[str, object]]:
    """Flatten the short scalar fields of a JSON document (for tables)."""
    out: list[tuple[str, object]] = []
    for k, v in doc.items():
        key = f"{prefix}{k}"
        if isinstance(v, bool | int | float) or (isinstance(v, str) and len(v) < 80):
            out.append((key, v))
        elif isinstance(v, list) and 0 < len(v) <= 6 and all(isinstance(x, int | float) for x in v):
            out.append((key, v))
        elif isinstance(v, dict) and depth < 1:
            out.extend(_scalars(v, key + ".", depth + 1))
    return out


def _read_json(path: Path) -> dict:
    return json.loads(path.read_text("utf-8"))


def _thumb(image: np.ndarray, width: int = 320) -> np.ndarray:
    import cv2

    h, w = image.shape[:2]
    if w <= width:
        return image
    return cv2.resize(image, (width, round(h * width / w)), interpolation=cv2.INTER_AREA)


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
    patterns = sorted({str(f.get("lights")) for f in frames})
    numbers["capture.frames"] = len(frames)
    table = [
        ("plan", str(info.get("plan_name", "?"))),
        ("frames", str(len(frames))),
        ("blocks", ", ".join(f"{b}: {n}" for b, n in blocks.items())),
        ("turntable angles (deg)", ", ".join(f"{a:g}" for a in angles)),
        (
            "light patterns",
            f"{len(patterns)} ({', '.join(patterns[:6])}{', ...' if len(patterns) > 6 else ''})",
        ),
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
                       [("lights", str(g.get("lights"))), ("angle", f"{g.get('angle_deg')} deg"),
                        ("exposures", _fmt(g.get("exposures_s")))]),
            )  # fmt: skip
        numbers["capture.processed_groups"] = len(groups)
    return Section("Capture", f"Session {info.get('name', root.name)!r}: what the bench recorded.",
                   figures, table)  # fmt: skip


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


def _camera_rows(doc: dict, truth: dict | None) -> list[tuple[str, object]]:
    rep = doc.get("report", {})
    K = np.asarray(doc["camera"]["K"], float)
    rows = [(k, rep[k]) for k in ("rms_px", "mean_px", "p95_px", "holdout_rms_px", "views_used",
                                  "coverage_fraction") if k in rep]  # fmt: skip
    rows += [("fx_px", float(K[0, 0])), ("fy_px", float(K[1, 1])), ("pose", doc.get("pose_source"))]
    if truth is not None:
        fx = float(np.asarray(truth["camera"]["K"])[0, 0])
        rows.append(("fx_error_vs_truth_rel", abs(float(K[0, 0]) - fx) / fx))
    return rows


def _lights_rows(doc: dict, truth: dict | None) -> list[tuple[str, object]]:
    L = doc["lights"]
    found = np.asarray(L["found"], bool)
    rows: list[tuple[str, object]] = [("leds_found", int(found.sum())), ("leds", int(found.size))]
    irr = np.asarray(L["irradiance"], float)[found]
    if irr.size:
        rows.append(("irradiance_spread_rel", float(irr.std() / max(irr.mean(), 1e-300))))
    if truth is not None and found.any():
        err = _angle_deg(np.asarray(L["directions"])[found],
                         np.asarray(truth["lights"]["directions_from_object"])[found])  # fmt: skip
        rows += [("direction_error_mean_deg", float(err.mean())),
                 ("direction_error_max_deg", float(err.max()))]  # fmt: skip
    return rows


def _probe_rows(doc: dict, truth: dict | None) -> list[tuple[str, object]]:
    rows: list[tuple[str, object]] = []
    for ball in ("chrome_ball", "diffuse_ball"):
        if ball in doc:
            rows.append((f"{ball}.outline_fit_px", doc[ball].get("fit_px")))
            if truth is not None:
                d = np.asarray(doc[ball]["center_m"]) - np.asarray(truth[ball]["center"])
                rows.append((f"{ball}.centre_error_mm", float(np.linalg.norm(d) * 1e3)))
    return rows


def _normals_rows(root: Path, truth: dict | None) -> list[tuple[str, object]]:
    n = read_exr(root / "calibration" / "normals.exr")
    mask = np.linalg.norm(n, axis=2) >= 0.5
    rows: list[tuple[str, object]] = [("pixels", int(mask.sum()))]
    ref_path = root / "truth" / "normals-0.00deg.exr"
    if truth is not None and ref_path.is_file():
        ref = read_exr(ref_path)
        both = mask & (np.linalg.norm(ref, axis=2) >= 0.5)
        if both.any():
            err = _angle_deg(n[both], ref[both])
            rows += [("error_vs_truth_mean_deg", float(err.mean())),
                     ("error_vs_truth_p95_deg", float(np.percentile(err, 95)))]  # fmt: skip
    return rows


def calibration_sections(root: Path, numbers: dict) -> list[Section]:
    """One section per calibration step: its figures (the PNG the step wrote), its quality
    numbers and, on the simulated bench, its error against the simulator's ground truth."""
    calib = root / "calibration"
    truth = _truth(root)
    files = {"camera": "camera.json", "turntable": "turntable.json", "lights": "lights.json",
             "probe": "probes.json", "normals": "normals.exr"}  # fmt: skip
    out = []
    for step in CALIBRATION_STEPS:
        path = calib / files[step]
        pngs = sorted(calib.glob(f"{step}*.png"))
        if not path.is_file():
            out.append(Section(f"Calibration: {step}", f"not calibrated in this session (run `rig "
                               f"calibrate {step} --session {root.name}`)", status="missing"))  # fmt: skip
            continue
        doc = _read_json(path) if path.suffix == ".json" else {}
        try:
            if step == "camera":
                rows = _camera_rows(doc, truth)
            elif step == "lights":
                rows = _lights_rows(doc, truth)
            elif step == "probe":
                rows = _probe_rows(doc, truth)
            elif step == "normals":
                rows = _normals_rows(root, truth)
            else:
                rows = [(k, v) for k, v in _scalars(doc) if k != "format"]
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            rows = [("unreadable", f"{path.name}: {exc}")]
        for k, v in rows:
            if isinstance(v, int | float) and not isinstance(v, bool):
                numbers[f"calibration.{step}.{k}"] = v
        advice = doc.get("advice") or (doc.get("report") or {}).get("advice") or []
        text = "; ".join(advice) if advice else "quality: good"
        figs = [Figure(p.stem, p.read_bytes(), "") for p in pngs]
        out.append(Section(f"Calibration: {step}", text, figs, [(k, _fmt(v)) for k, v in rows],
                           "warn" if advice else "ok"))  # fmt: skip
    return out


def environment_section(root: Path, numbers: dict) -> Section:
    path = root / "calibration" / "environment.exr"
    if not path.is_file():
        return Section("Recovered environment", "no calibration/environment.exr", status="missing")
    env = Environment(read_exr(path))
    power = env.power()
    rows = [
        ("size", f"{env.height}x{env.width} lat-long"),
        ("power (sum L dw)", _fmt([float(x) for x in power])),
    ]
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
        rows += [("brightest texel vs truth (deg)", f"{err:.2f}"),
                 ("median relative radiance error per texel vs truth (after one scale)", f"{rel:.2%}")]  # fmt: skip
    numbers["environment.height"] = env.height
    return Section(
        "Recovered environment", "Lat-long map, fixed orientation (docs/formats.md).", figs, rows
    )


#: verdicts: a figure at most OK is reported "ok", at most WARN "warn", beyond it "bad"
FRAME_ERROR_OK, FRAME_ERROR_WARN = 0.03, 0.10
NOVEL_ERROR_OK, NOVEL_ERROR_WARN = 0.03, 0.10
CHANNEL_FACTOR_OK = 0.02  # |factor - 1| of a fit with the reference's colour and power


def _verdict(value: float, ok: float, warn: float) -> str:
    return "ok" if value <= ok else ("warn" if value <= warn else "bad")


def fit_sections(
    root: Path, brdf_path: Path, numbers: dict, progress: Callable[[str], None]
) -> list[Section]:
    brdf = load_brdf(brdf_path)
    sections = []
    diag = brdf.diagnostics or {}
    settings = brdf.settings or {}
    rows = [("basis", f"{brdf.basis.name} ({brdf.basis.n_functions} functions)"),
            ("non-zeros per channel", _fmt(brdf.nnz))]  # fmt: skip
    rows += [(k, _fmt(v)) for k, v in _scalars(settings)[:8]]
    rows += [
        (k, _fmt(v)) for k, v in _scalars({k: v for k, v in diag.items() if k != "channels"})[:10]
    ]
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
        sections.append(_measured_vs_fitted_section(brdf, source, full, numbers))

    progress("novel lighting")
    sections.append(novel_lighting_section(root, brdf, numbers))
    progress("plan coverage")

    sections.append(plan_section(root, numbers))
    progress("principled fit")

    sections.append(principled_section(brdf, numbers))

    progress("BRDF plots")
    tmp = root / "reconstruct" / ".report-brdf.png"
    plot_brdf(brdf, tmp, title=brdf_path.name)
    sections.append(Section("BRDF slices and lobes", "theta_h / theta_d slices, polar lobes at several "
                            "incidences, spheres under two environments.",
                            [Figure("fitted BRDF", tmp.read_bytes(), brdf_path.name)], rows))  # fmt: skip
    tmp.unlink()

    sections.append(convergence_section(diag, numbers))

    progress("plausibility")
    sections.append(plausibility_section(root, brdf, numbers))
    return sections


def plausibility_section(root: Path, brdf, numbers: dict) -> Section:
    """Negative values (sampled and on the MERL grid), reciprocity, the white furnace; against
    the true material's albedo when the session has ground truth (in the truth's space)."""
    truth_doc = (_truth(root) or {}).get("object", {})
    space = truth_doc.get("colour_space", "linear-sRGB")
    rep = plausibility(brdf.in_space(space))
    summ = rep.summary()
    for k, v in summ.items():
        if isinstance(v, int | float) and not isinstance(v, bool):
            numbers[f"plausibility.{k}"] = v
    neg_merl = negative_fraction_merl(brdf)
    numbers["plausibility.negative_fraction_merl"] = neg_merl
    rows = [(k, _fmt(v)) for k, v in summ.items()]
    rows.append(("negative values on the MERL grid", f"{neg_merl:.3%}"))
    mat = dict(truth_doc.get("material", {}))
    if mat:
        truth = make_brdf(mat.pop("model"), **mat)
        ratio = rep.albedo[0] / np.maximum(plausibility(truth).albedo[0], 1e-300)
        numbers["plausibility.albedo_ratio_vs_truth"] = [float(r) for r in ratio]
        rows.append((f"white-furnace albedo at normal incidence / truth ({space})",
                     ", ".join(f"{r:.3f}" for r in ratio)))  # fmt: skip
    status = "ok" if rep.plausible else "bad"
    text = (
        f"Negative values, reciprocity and directional albedo (white furnace) of the fitted BRDF "
        f"in {space}. Verdict: {'plausible' if rep.plausible else 'NOT plausible: ' + rep.problems()}."
    )
    return Section("Plausibility", text, [_albedo_plot(rep)], rows, status)


def _measured_vs_fitted_section(brdf, source, full, numbers: dict) -> Section:
    """Every usable frame predicted under its own calibrated lighting: per frame, per frame
    class and pooled (`reconstruct.metrics.frame_errors`), and a few frames as images."""
    fe = frame_errors(brdf, source)
    n = len(fe.errors)
    numbers["fit.frames"] = int(n)
    numbers["fit.frame_rel_rmse_median"] = fe.median
    numbers["fit.frame_rel_rmse_max"] = fe.max
    numbers["fit.pooled_rel_rmse"] = fe.pooled
    rows = [("per-frame median", f"{fe.median:.2%}"), ("per-frame max", f"{fe.max:.2%}"),
            ("all frames pooled", f"{fe.pooled:.2%}")]  # fmt: skip
    for kind, st in fe.by_kind().items():
        numbers[f"fit.{kind}.frames"] = st["frames"]
        numbers[f"fit.{kind}.frame_rel_rmse_median"] = st["median"]
        numbers[f"fit.{kind}.frame_rel_rmse_max"] = st["max"]
        rows.append((f"{kind} frames ({st['frames']}): median / max",
                     f"{st['median']:.2%} / {st['max']:.2%}"))  # fmt: skip
    figs = [Figure("relative RMSE per frame", _error_bars(fe), "bars coloured by frame class",
                   rows[:3])]  # fmt: skip
    show = np.linspace(0, n - 1, min(SHOWN_FRAMES, n)).round().astype(int).tolist()
    for i in show:
        fr = full.load(i)
        pred = predict_frame(brdf, fr)
        ok = valid_pixels(fr)  # scored on the frame's valid pixels
        figs.append(_measured_vs_fitted(full, i, fr, pred, rel_rmse(pred[ok], fr.pixels[ok])))
    status = _verdict(fe.median, FRAME_ERROR_OK, FRAME_ERROR_WARN)
    text = (
        f"Every usable frame of the session ({n}) rendered with the fitted BRDF under its own "
        f"calibrated lighting; {STAT_PIXELS} random object pixels per frame. The per-frame median "
        "says how well a typical frame is reproduced; the pooled figure is one relative RMSE over "
        "all pixels of all frames, so the brightest frames dominate it; the fit's own residual "
        "(fit summary) is weighted by each pixel's inverse noise variance, so it counts dim "
        f"frames as much as their information. Verdict: {status} (per-frame median <= "
        f"{FRAME_ERROR_OK:.0%} is ok, <= {FRAME_ERROR_WARN:.0%} warn)."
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


def novel_lighting_section(root: Path, brdf, numbers: dict) -> Section:
    """The fitted material on a sphere under environments it was never seen in; beside the
    simulator's true material when the session has ground truth, compared in the truth's colour
    space with no scale (the per-channel factor is a diagnostic that should read 1.00)."""
    size = 96
    truth_doc = (_truth(root) or {}).get("object", {})
    mat = dict(truth_doc.get("material", {}))
    truth = make_brdf(mat.pop("model"), **mat) if mat else None
    space = truth_doc.get("colour_space", "linear-sRGB")
    figs, rows, statuses = [], [], []
    for name in NOVEL_ENVIRONMENTS:
        env = make_environment(name, height=REPORT_ENV_HEIGHT, seed=0)
        if truth is None:
            normals = render_sphere_normals(size)
            mask = np.linalg.norm(normals, axis=2) > 0.5
            fit = brdf.in_space("linear-sRGB")  # the synthetic environments are linear sRGB
            pred = np.zeros((size, size, 3))
            pred[mask] = predict(fit, normals[mask], None, env)
            figs.append(Figure(f"fitted material under '{name}'", image_png(pred),
                               "sphere, orthographic view, linear sRGB"))  # fmt: skip
            continue
        ne = novel_lighting_error(brdf, truth, env, size=size, space=space)
        numbers[f"novel.{name}.rel_rmse_vs_truth"] = ne.rel_rmse
        numbers[f"novel.{name}.channel_factor"] = [float(f) for f in ne.channel_factor]
        status = _verdict(ne.rel_rmse, NOVEL_ERROR_OK, NOVEL_ERROR_WARN)
        if np.max(np.abs(ne.channel_factor - 1.0)) > CHANNEL_FACTOR_OK and status == "ok":
            status = "warn"
        statuses.append(status)
        nums = [
            ("relative RMSE vs true material (unscaled, " + space + ")", f"{ne.rel_rmse:.2%}"),
            ("per-channel factor fit / truth (diagnostic, should read 1.00)",
             ", ".join(f"{f:.3f}" for f in ne.channel_factor)),
        ]  # fmt: skip
        rows += [(f"{name}: {k}", v) for k, v in nums]
        png = _reference_fit_error(ne.reference, ne.fit, ("true material", "fitted"))
        figs.append(Figure(f"under '{name}'", png,
                           f"true | fitted | |error| / p99, {space}, no scale", nums))  # fmt: skip
    status = "ok"
    for s_ in ("warn", "bad"):
        if s_ in statuses:
            status = s_
    text = "Sphere renders of the fitted BRDF under environments not used in the fit."
    if truth is not None:
        text += (
            f" Compared with the simulator's true material in {space} (the fit converted from "
            f"{brdf.colour_space} through colour-science), unscaled. Verdict: {status} "
            f"(<= {NOVEL_ERROR_OK:.0%} ok with every channel factor within "
            f"{CHANNEL_FACTOR_OK:.0%} of 1, <= {NOVEL_ERROR_WARN:.0%} warn)."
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
            rows.append((f"channel {k}", f"{c.get('iterations')} iterations, stop: {c.get('stop_reason')}, "
                         f"relative gap {_fmt(c.get('relative_gap'))}, nnz {c.get('nnz')}"))  # fmt: skip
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


def _albedo_plot(rep) -> Figure:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3))
    alb = np.asarray(rep.albedo)
    for c, col in enumerate(("r", "g", "b")[: alb.shape[1]]):
        ax.plot(rep.incidence_deg, alb[:, c], col + "-o", ms=3)
    ax.axhline(1.0, color="k", lw=0.8, ls="--")
    ax.set_xlabel("incidence (deg)")
    ax.set_ylabel("directional albedo")
    ax.grid(alpha=0.3)
    return Figure(
        "white furnace", figure_png(fig), "directional albedo per channel; <= 1 conserves energy"
    )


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
    if brdf_path is None:
        sections.append(Section("Reconstruction", "no BRDF file in reconstruct/ (run `rig reconstruct "
                                f"--session {root.name}`)", status="missing"))  # fmt: skip
    else:
        sections += fit_sections(root, Path(brdf_path), numbers, progress)

    sections += spatial_sections(root, brdf_path, numbers)
    page = Page(f"rig report: session {root.name}", f"{root}", tuple(sections))
    return page, numbers


__all__ = ["build_report"]
