"""Calibration of a session, step by step (``rig calibrate``): camera, turntable, lights, light
probe and normals, each from the session's HDR images, in dependency order.

Inputs are the session's HDR images, ``processed/index.json`` (``rig process``; run here first
if missing). Each step prints its quality report (and what to do when it is poor), writes its
PNG and its files into ``calibration/``, atomically and only on success, and journals them:

- camera:    ChArUco/chessboard views (index entries with a ``board_view``) -> camera.json
- turntable: one board view shown at >= 2 turntable angles -> turntable.json, and the bench pose
             (world -> camera) written into camera.json
- lights:    single-LED frames ("led:K") -> lights.json, probes.json (chrome and diffuse balls:
             the diffuse ball's outline, the chrome ball from its LED highlights)
- probe:     environment frames + the chrome ball -> environment.exr (lat-long, DESIGN.md;
             compact sources such as the sun measured and checked on the diffuse ball) and
             probe.json (chrome reflectance from rig.toml [probes], the sources, the check)
- normals:   the object at each turntable angle: sphere outline or photometric stereo ->
             normals.exr (first angle) and normals-a<angle>.exr (world normals, 0 outside)

Bench constants a lab knows (ball radii, diffuse albedo, board) are options with the default
bench's values; LED positions (nominal, to locate the chrome ball) and the dome radius come from
the bench configuration (--config, default bench otherwise).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from calibrate import (
    BoardSpec,
    LightCalibration,
    ProbeView,
    board_pose,
    calibrate_camera,
    calibrate_stage,
    calibrate_turntable,
    check_with_diffuse,
    detect_board,
    diffuse_ball_samples,
    environment_features,
    find_compact_sources,
    find_sphere,
    photometric_stereo,
    photometric_stereo_near,
    points_map,
    probe_to_environment,
    proxy_points,
    sphere_from_truth,
    sphere_normal_map,
)
from calibrate.io import camera_doc, lights_doc, read_camera, read_json, read_lights, write_json
from calibrate.plots import plot_camera, plot_lights, plot_normals, plot_probe, plot_turntable
from calibrate.probes import (
    leds_in_view,
    locate_probes,
    object_and_diffuse_blobs,
    sphere_from_circle,
)
from capture.exr import read_exr, write_exr
from capture.image_sets import calibrate_imported
from capture.process import process_session
from capture.session import open_session
from rig.config import load_config
from rig.errors import CalibrationError, ConfigError
from rig.pipeline.sessions import sessions_dir
from rig.progress import progress_bar

STEPS = ("camera", "turntable", "lights", "probe", "normals")
#: an object outline that a sphere fits to better than this (RMS, px) gets exact sphere normals,
#: else photometric stereo: measured on the default bench, the 9 cm sphere fits to 0.16-0.25 px
#: (noise and demosaicing), the default 10 x 7.5 x 6.5 cm ellipsoid to 1.72 px; sphere normals
#: are exact while photometric stereo on a glossy sphere is 1.5 deg off on average (4.5 deg p95)
SPHERE_OUTLINE_PX = 0.5
#: The diffuse ball's factor on the probe map's light (compact sources aside) may differ from 1
#: by this much before the report blames the chrome reflectance: through the sensor it reads
#: 1.00-1.02 on the default session's geometry (1.00 on the true map); a ball of reflectance 0.8
#: calibrated as a perfect mirror reads 1.26-1.27 (1 / 0.8 = 1.25).
MAX_REST_SCALE_DEVIATION = 0.1
#: the bench file's LED layout, registered to the LEDs calibrated from their highlights, may miss
#: one of them by this much before the report asks to check it (the LEDs behind the object are
#: placed by it): on the default bench the residuals are 1-3 mm (docs/benchmarks.md, issue 22)
MAX_REGISTRATION_M = 0.01


# ---------------------------------------------------------------------------------- inputs
@dataclass
class _Ctx:
    session: object
    args: argparse.Namespace
    index: dict
    calib: Path

    def image(self, entry: dict) -> np.ndarray:
        return np.asarray(read_exr(self.session.path / entry["file"]), float)

    def progress(self, items, desc: str):
        return progress_bar(items, mode=self.args.progress, desc=desc, leave=False)

    def commit(self, name: str, what: str) -> None:
        self.session.record_file(f"calibration/{name}", what=what)


def _board(args):
    try:
        cols, rows = (int(x) for x in args.board_squares.lower().split("x"))
    except ValueError:
        raise ConfigError(
            f"--board-squares {args.board_squares!r}: expected COLSxROWS, e.g. 11x8"
        ) from None
    return BoardSpec(
        kind=args.board,
        squares=(cols, rows),
        square_m=args.board_square_m,
        marker_m=args.board_marker_m,
        dictionary=args.board_dictionary,
    )


def _entries(ctx: _Ctx, pred) -> list[dict]:
    return [
        {**e, "group": g} for g, e in sorted(ctx.index.items(), key=lambda kv: kv[0]) if pred(e)
    ]


def _board_entries(ctx):
    return _entries(ctx, lambda e: e.get("board_view") is not None)


def _led_of(e: dict) -> int | None:
    lights = e.get("lights")
    if isinstance(lights, str) and lights.startswith("led:") and not e.get("environment"):
        try:
            return int(lights[4:])
        except ValueError:
            return None
    return None


def _led_entries(ctx) -> dict[float, dict[int, dict]]:
    out: dict[float, dict[int, dict]] = {}
    for e in _entries(ctx, lambda e: e.get("board_view") is None and _led_of(e) is not None):
        out.setdefault(float(e.get("angle_deg") or 0.0), {})[_led_of(e)] = e
    return out


def _env_entries(ctx):
    return _entries(ctx, lambda e: e.get("environment") and e.get("board_view") is None)


def _turntable_views(ctx) -> dict[int, list[dict]]:
    by_view: dict[int, list[dict]] = {}
    for e in _board_entries(ctx):
        by_view.setdefault(int(e["board_view"]), []).append(e)
    return {
        v: es for v, es in by_view.items() if len({round(float(x["angle_deg"]), 3) for x in es}) > 1
    }


def _config(args):
    return load_config(args.config)


def _camera(ctx):
    cam, doc = read_camera(ctx.calib / "camera.json")
    return cam, doc


def _verdict(advice: list[str]) -> str:
    if not advice:
        return "quality: good"
    return "quality: POOR\n" + "\n".join(f"  - {a}" for a in advice)


# ------------------------------------------------------------------------------------ steps
def step_camera(ctx: _Ctx) -> list[str]:
    entries = _board_entries(ctx)
    if not entries:
        raise CalibrationError(
            f"camera: session {ctx.session.name} has no board views; capture some (plan "
            "board_views) and run `rig process`"
        )
    board = _board(ctx.args)
    dets = [detect_board(ctx.image(e), board) for e in ctx.progress(entries, "detect board")]
    cal = calibrate_camera(dets)
    K = cal.camera.K
    lines = [
        f"camera: {len(cal.used)} of {len(entries)} views used"
        + (f", rejected {[entries[i]['group'] for i in cal.rejected]}" if cal.rejected else ""),
        f"  RMS {cal.rms:.3f} px, mean {cal.mean_error:.3f} px, 95th percentile "
        f"{cal.p95_error:.3f} px, held-out RMS "
        + ("n/a" if cal.holdout_rms is None else f"{cal.holdout_rms:.3f} px"),
        f"  fx {K[0, 0]:.2f} +- {cal.std_intrinsics['fx']:.2f}, fy {K[1, 1]:.2f} +- "
        f"{cal.std_intrinsics['fy']:.2f}, cx {K[0, 2]:.2f}, cy {K[1, 2]:.2f} px; dist "
        + ", ".join(f"{d:.4f}" for d in cal.camera.dist),
        f"  coverage {100 * cal.coverage_fraction:.0f}% of the image",
    ]
    missing = [e["group"] for e, d in zip(entries, dets, strict=True) if d is None]
    if missing:
        lines.append(f"  no board found in {missing}")
    advice = cal.advice()
    lines.append(_verdict(advice))
    camera = cal.camera
    pose_source = "assumed"
    old = ctx.calib / "camera.json"
    if old.is_file():  # keep a calibrated bench pose
        try:
            prev, doc = _camera(ctx)
            if doc.get("pose_source") == "turntable":
                camera, pose_source = camera.with_pose(prev.R, prev.t), "turntable"
        except CalibrationError:
            pass
    plot_camera(cal, ctx.calib / "camera.png")
    ctx.commit("camera.png", "report")
    doc = camera_doc(
        camera,
        pose_source=pose_source,
        board={"kind": board.kind, "squares": list(board.squares), "square_m": board.square_m,
               "marker_m": board.marker_m, "dictionary": board.dictionary},
        report={**cal.summary(), "views": [e["group"] for e in entries],
                "per_view_rms_px": cal.per_view_rms.tolist(), "advice": advice},
    )  # fmt: skip
    write_json(ctx.calib / "camera.json", doc)
    ctx.commit("camera.json", "camera")
    return lines


def step_turntable(ctx: _Ctx) -> list[str]:
    cam, doc = _camera(ctx)
    views = _turntable_views(ctx)
    if not views:
        raise CalibrationError(
            "turntable: no board view was shown at two or more turntable angles; capture one "
            "board view on the turntable at several angles"
        )
    view, entries = max(views.items(), key=lambda kv: len(kv[1]))
    board = _board(ctx.args)
    poses, angles = [], []
    for e in ctx.progress(entries, "board poses"):
        det = detect_board(ctx.image(e), board)
        if det is None:
            continue
        R, t, _ = board_pose(det, cam)
        poses.append((R, t))
        angles.append(float(e["angle_deg"]))
    tt = calibrate_turntable(poses, angles)
    advice = tt.advice()
    centre = -tt.R_world_to_camera.T @ tt.t_world_to_camera
    lines = [
        f"turntable: board view {view} at {len(poses)} angles {angles}",
        f"  axis (camera frame) {np.round(tt.axis, 5).tolist()}, angle scale {tt.scale:.5f}, "
        f"offset {tt.offset_deg:.3f} deg, residual max {np.max(np.abs(tt.residual_deg)):.3f} deg",
        f"  camera centre in the world frame {np.round(centre, 4).tolist()} m",
        _verdict(advice),
    ]
    plot_turntable(tt, ctx.calib / "turntable.png")
    ctx.commit("turntable.png", "report")
    write_json(ctx.calib / "turntable.json", {"format": "rig-turntable/1", **tt.summary(),
               "measured_deg": tt.measured_deg.tolist(), "commanded_deg": angles,
               "residual_deg": tt.residual_deg.tolist(), "advice": advice})  # fmt: skip
    ctx.commit("turntable.json", "turntable")
    posed = cam.with_pose(tt.R_world_to_camera, tt.t_world_to_camera)
    write_json(ctx.calib / "camera.json", {**doc, **camera_doc(posed, pose_source="turntable")})
    ctx.commit("camera.json", "camera")
    return lines


def _load_led_frames(ctx, angle_entries: dict[int, dict]) -> dict[int, np.ndarray]:
    return {k: ctx.image(e) for k, e in ctx.progress(sorted(angle_entries.items()), "LED frames")}


def step_lights(ctx: _Ctx) -> list[str]:
    cam, camdoc = _camera(ctx)
    leds = _led_entries(ctx)
    if not leds:
        raise CalibrationError("lights: the session has no single-LED frames (pattern led:K)")
    angle = min(leds, key=abs)
    frames = _load_led_frames(ctx, leds[angle])
    nominal = np.asarray(_config(ctx.args).lightstage.positions_m, float)
    if len(nominal) == 0:
        raise CalibrationError("lights: the bench configuration lists no LED positions")
    dome = float(np.mean(np.linalg.norm(nominal, axis=1)))
    pr = locate_probes(
        frames, cam, nominal, chrome_radius_m=ctx.args.chrome_radius_m,
        diffuse_radius_m=ctx.args.diffuse_radius_m, chrome=_hand_chrome(ctx, cam),
    )  # fmt: skip
    chrome, diffuse = pr.chrome, pr.diffuse
    ks = sorted(frames)
    cal = calibrate_stage(
        [frames[k] for k in ks], nominal[ks], chrome, diffuse=diffuse,
        diffuse_albedo=ctx.args.diffuse_albedo, dome_radius=dome,
    )  # fmt: skip
    advice = cal.advice()
    if camdoc.get("pose_source") != "turntable":
        advice.append("the bench pose is assumed: run `rig calibrate turntable` first")
    full = _expand_lights(cal, ks, len(nominal))
    dev = np.degrees(np.arccos(np.clip(np.sum(full.directions * _unit(nominal), axis=1), -1, 1)))[
        full.found
    ]
    staged = np.flatnonzero(full.stage_model)
    lines = [
        f"lights: {int(cal.found.sum())} of {len(ks)} LEDs found from their chrome-ball highlights"
        f" (frames at {angle} deg)",
        f"  chrome ball at {np.round(chrome.centre_world, 4).tolist()} m (highlight fit "
        f"{chrome.edge_rms_px:.2f} px), diffuse ball at "
        f"{np.round(diffuse.centre_world, 4).tolist()} m (outline {diffuse.edge_rms_px:.2f} px)",
        f"  directions differ from the nominal layout by mean {dev.mean():.2f} deg, max "
        f"{dev.max():.2f} deg",
    ]
    if staged.size:
        reg = full.registration
        check = [c for c in reg["diffuse_check"] if c is not None]
        lines.append(
            f"  {staged.size} LED(s) {staged.tolist()} behind the object (highlight more than "
            f"{reg['max_highlight_deg']:g} deg from the view) from the stage's layout registered "
            f"to the {len(reg['leds'])} found: residual RMS {1e3 * reg['residual_rms_m']:.1f} mm, "
            f"max {1e3 * reg['residual_max_m']:.1f} mm, rotation {reg['rotation_deg']:.2f} deg"
            + (f"; diffuse ball / model irradiance {', '.join(f'{c:.3f}' for c in check)}"
               if check else "; the diffuse ball does not see them")
        )  # fmt: skip
        if reg["residual_max_m"] > MAX_REGISTRATION_M:
            advice.append(
                f"the stage layout fits the calibrated LEDs only to {1e3 * reg['residual_max_m']:.0f}"
                f" mm (> {1e3 * MAX_REGISTRATION_M:.0f} mm): check the LED positions in the bench"
                " file; the LEDs behind the object are placed by it"
            )
    if cal.irradiance is not None:
        irr = cal.irradiance[cal.found].mean(axis=1)
        lines.append(
            f"  irradiance at the object: {irr.min():.4g} .. {irr.max():.4g} (image units), "
            f"shading fit residual max {np.nanmax(cal.fit_residual):.3f}"
        )
    lines.append(_verdict(advice))
    plot_lights(full, ctx.calib / "lights.png")
    ctx.commit("lights.png", "report")
    probes = {"format": "rig-probes/1",
              "chrome_ball": {"center_m": chrome.centre_world.tolist(),
                              "radius_m": chrome.radius, "fit_px": chrome.edge_rms_px},
              "diffuse_ball": {"center_m": diffuse.centre_world.tolist(),
                               "radius_m": diffuse.radius, "albedo": ctx.args.diffuse_albedo,
                               "fit_px": diffuse.edge_rms_px}}  # fmt: skip
    write_json(ctx.calib / "probes.json", probes)
    ctx.commit("probes.json", "probes")
    write_json(ctx.calib / "lights.json", lights_doc(full, angle_deg=angle, advice=advice))
    ctx.commit("lights.json", "lights")
    return lines


def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _expand_lights(cal, ks: list[int], n: int):
    """A LightCalibration indexed by LED channel 0..n-1 (channels without a frame: not found)."""

    def grow(a, fill, dtype=float):
        if a is None:
            return None
        out = np.full((n, *np.shape(a)[1:]), fill, dtype=dtype)
        out[ks] = a
        return out

    return LightCalibration(
        ball_directions=grow(cal.ball_directions, 0.0),
        positions=grow(cal.positions, np.nan),
        directions=grow(cal.directions, 0.0),
        irradiance=grow(cal.irradiance, 0.0),
        reference=cal.reference,
        found=grow(cal.found, False, bool),
        highlight_px=grow(cal.highlight_px, np.nan),
        fit_residual=grow(cal.fit_residual, np.nan),
        refined=grow(cal.refined, False, bool),
        stage_model=grow(cal.stage_model, False, bool),
        registration=_channel_record(cal.registration, ks),
    )


def _channel_record(record: dict | None, ks: list[int]) -> dict | None:
    """The stage registration's record with frame positions turned into LED channel numbers."""
    if record is None:
        return None
    out = dict(record)
    for key in ("leds", "from_stage_model"):
        out[key] = [int(ks[i]) for i in record[key]]
    angles = np.full(max(ks) + 1, np.nan)
    angles[ks] = record["highlight_angle_deg"]
    out["highlight_angle_deg"] = [None if not np.isfinite(a) else float(a) for a in angles]
    return out


def _hand_chrome(ctx, cam):
    """The chrome ball's circle given with --chrome-ball U,V,R, or None."""
    if not ctx.args.chrome_ball:
        return None
    try:
        u, v, r = (float(x) for x in ctx.args.chrome_ball.split(","))
    except ValueError:
        raise ConfigError(
            f"--chrome-ball {ctx.args.chrome_ball!r}: expected U,V,R pixels"
        ) from None
    return sphere_from_circle(cam, u, v, r, ctx.args.chrome_radius_m)


def _probes_doc(ctx) -> dict:
    return read_json(ctx.calib / "probes.json", "probes (run `rig calibrate lights` first)")


def _chrome_from_probes(ctx, cam):
    hand = _hand_chrome(ctx, cam)
    if hand is not None:
        return hand
    c = _probes_doc(ctx)["chrome_ball"]
    return sphere_from_truth(np.asarray(c["center_m"], float), float(c["radius_m"]), cam)


def _diffuse_from_probes(ctx, cam):
    """The diffuse ball (SphereFit) and its albedo from probes.json, or (None, None)."""
    if not (ctx.calib / "probes.json").is_file():
        return None, None
    d = _probes_doc(ctx).get("diffuse_ball")
    if not d:
        return None, None
    fit = sphere_from_truth(np.asarray(d["center_m"], float), float(d["radius_m"]), cam)
    return fit, d.get("albedo", ctx.args.diffuse_albedo)


def _pct(x, sign: str = "+") -> str:
    return " / ".join(f"{100 * v:{sign}.1f}" for v in np.atleast_1d(x))


def _rgb(x, fmt=".4g") -> str:
    return "[" + ", ".join(f"{v:{fmt}}" for v in np.atleast_1d(x)) + "]"


def step_probe(ctx: _Ctx) -> list[str]:
    cam, _ = _camera(ctx)
    envs = _env_entries(ctx)
    if not envs:
        raise CalibrationError("probe: the session has no environment frames (pattern environment)")
    cfg = _config(ctx.args)
    refl = np.asarray(cfg.probes.chrome_reflectance, float)
    chrome = _chrome_from_probes(ctx, cam)
    # the balls do not move with the turntable: frames at other angles are the same view
    e = min(envs, key=lambda x: abs(float(x.get("angle_deg") or 0.0)))
    img = ctx.image(e)
    rows, cols = chrome.pixels(margin_px=1.0)
    vals = img[rows, cols].max(axis=1)
    if vals.size == 0:
        raise CalibrationError("probe: the chrome ball is outside the frame")
    pe = probe_to_environment(
        [ProbeView(img, chrome)], height=ctx.args.env_height, reflectance=refl,
        camera_cone_deg=ctx.args.camera_cone_deg,
    )  # fmt: skip
    advice = pe.advice()
    found = find_compact_sources(pe.environment, pe.coverage)
    diffuse, albedo = _diffuse_from_probes(ctx, cam)
    check = None
    if diffuse is not None and found.sources:
        n, v = diffuse_ball_samples(img, diffuse)
        try:
            found, check = check_with_diffuse(found, n, v, albedo)
        except CalibrationError as exc:  # the map stands; the report says why it is unchecked
            advice.append(f"compact sources not checked on the diffuse ball: {exc}")
    env = found.environment()
    lines = [
        f"probe: environment {env.height}x{env.width} from {e['group']}",
        f"  the ball saw {100 * pe.coverage_fraction:.1f}% of the sphere ("
        f"{100 * pe.lit_fraction:.2f}% of the light on the surfaces in view; the rest is filled "
        "from neighbouring directions)",
        f"  chrome reflectance {_rgb(refl, '.3f')} ([probes] chrome_reflectance of {cfg.source})",
    ]
    for k, src in enumerate(found.sources):
        sd = src.to_dict()
        lines.append(
            f"  compact source {k + 1} at elevation {sd['elevation_deg']:.2f} deg, azimuth "
            f"{sd['azimuth_deg']:.2f} deg (from +Z toward +X): power (sum L dw) "
            f"{_rgb(src.power)}, smeared over {src.footprint_deg:.1f} deg of the map"
        )
        if src.from_diffuse is not None:
            ratio = src.from_map / np.maximum(src.from_diffuse, 1e-300) - 1
            moved = np.degrees(np.arccos(np.clip(src.direction @ src.direction_from_map, -1, 1)))
            lines.append(
                f"    from the chrome ball {_rgb(src.from_map)}, from the diffuse ball "
                f"{_rgb(src.from_diffuse)} (chrome / diffuse {_pct(ratio)} %; direction "
                f"{moved:.2f} deg from the chrome ball's)"
            )
            if np.max(np.abs(ratio)) > 0.25:
                advice.append(
                    f"the chrome and diffuse balls disagree on compact source {k + 1}'s power by "
                    f"{_pct(ratio)} %: its image on the chrome ball may be saturated, or "
                    "[probes] chrome_reflectance or the diffuse albedo is wrong"
                )
        else:
            lines.append("    (power from the chrome ball only: the diffuse ball does not see it)")
    if not found.sources:
        top = environment_features(env)[0]
        lines.append(
            "  no compact bright source (sun, lamp); brightest feature at elevation "
            f"{np.degrees(np.arcsin(top[1])):.2f} deg, azimuth "
            f"{np.degrees(np.arctan2(top[0], top[2])):.2f} deg (from +Z toward +X)"
        )
    if check is not None:
        lines.append(
            f"  diffuse ball check ({check.n_pixels} px): relative RMS "
            f"{_pct(check.residual_before, '')} % with the chrome ball's source powers, "
            f"{_pct(check.residual_after, '')} % with the diffuse ball's; rest of the map x "
            f"{_rgb(check.rest_scale, '.3f')} by the diffuse ball (diagnostic, ~1)"
        )
        if np.any(np.abs(check.rest_scale - 1) > MAX_REST_SCALE_DEVIATION):
            advice.append(
                f"the diffuse ball sees {_rgb(check.rest_scale, '.2f')} x the light the probe map "
                f"holds (apart from its compact sources): check [probes] chrome_reflectance (now "
                f"{_rgb(refl, '.3f')}; the map is the ball's image divided by it) and the "
                "diffuse ball's albedo"
            )
        if check.residual_after.max() > 0.05:
            advice.append(
                f"the diffuse ball is not explained by the probe map ("
                f"{_pct(check.residual_after, '')} % RMS): check [probes] chrome_reflectance, "
                "the diffuse albedo and saturation"
            )
    elif found.sources:
        lines.append("  no diffuse ball in probes.json: source powers not checked")
    lines += [f"  power (sum L dw) {np.round(env.power(), 4).tolist()}", _verdict(advice)]
    feats = np.array([s.direction for s in found.sources]).reshape(-1, 3)
    shown = dataclasses.replace(pe, environment=env)  # the map as written
    plot_probe(shown, ctx.calib / "probe.png", feats if len(feats) else None)
    ctx.commit("probe.png", "report")
    meta = {"rig:source": json.dumps(e["group"]), "rig:coverage": repr(pe.coverage_fraction),
            "rig:orientation": "mitsuba-envmap (DESIGN.md section 2)",
            "rig:space": json.dumps(e.get("space", "ACEScg")),
            "rig:chrome_reflectance": json.dumps(refl.tolist())}  # fmt: skip
    write_exr(ctx.calib / "environment.exr", env.radiance.astype(np.float32), meta)
    ctx.commit("environment.exr", "environment")
    doc = {
        "format": "rig-probe/1",
        "environment": "environment.exr",
        "source_frame": e["group"],
        "space": e.get("space"),
        "units": e.get("units"),
        "chrome_reflectance": refl.tolist(),
        "height": env.height,
        "coverage_fraction": pe.coverage_fraction,
        "lit_fraction": pe.lit_fraction,
        "compact_sources": [s.to_dict() for s in found.sources],
        "diffuse_check": None if check is None else {
            "pixels": check.n_pixels, "albedo": np.atleast_1d(albedo).tolist(),
            "residual_before": check.residual_before.tolist(),
            "residual_after": check.residual_after.tolist(),
            "rest_scale": check.rest_scale.tolist(),
        },
        "quality": "GOOD" if not advice else "POOR",
        "advice": advice,
    }  # fmt: skip
    write_json(ctx.calib / "probe.json", doc)
    ctx.commit("probe.json", "probe")
    return lines


def step_normals(ctx: _Ctx) -> list[str]:
    cam, _ = _camera(ctx)
    leds = _led_entries(ctx)
    if not leds:
        raise CalibrationError("normals: the session has no single-LED frames (pattern led:K)")
    lights = None
    if (ctx.calib / "lights.json").is_file():
        lights, _ = read_lights(ctx.calib / "lights.json")
    lines = []
    first = True
    for angle in sorted(leds, key=lambda a: (abs(a), a)):
        frames = _load_led_frames(ctx, leds[angle])
        # the outline from the LEDs the chrome ball calibrated that the camera does not see
        # (one behind the object lights its rim alone, one in the frame adds its own blob)
        keep = list(frames)
        if lights is not None:
            keep = [k for k in keep if k < len(lights.found) and lights.found[k]]
            if lights.positions is not None and keep:
                seen = leds_in_view(cam, np.nan_to_num(lights.positions[keep], nan=0.0))
                keep = [k for k, s in zip(keep, seen, strict=True) if not s] or keep
        front = [frames[k] for k in keep]
        stack = np.max(np.stack(front or list(frames.values())), axis=0)
        ob, _ = object_and_diffuse_blobs(stack, cam)
        fit = find_sphere(stack, camera=cam, radius_m=None, near_px=ob[:2], name="object")
        # the outline gives the centre's direction and the apparent size; the object sits on the
        # turntable axis at the world origin, which fixes the scale
        scale = float(np.linalg.norm(cam.t)) / float(np.linalg.norm(fit.centre))
        obj = type(fit)(fit.centre * scale, scale, cam, fit.edge_points, fit.edge_rms_px,
                        fit.image_size)  # fmt: skip
        sphere_ok = fit.edge_rms_px < SPHERE_OUTLINE_PX
        method = ctx.args.normals
        if method == "auto":
            method = "sphere" if sphere_ok else "photometric"
        ps = None
        if method == "sphere":
            normals = sphere_normal_map(obj, margin_px=0.5)
            how = f"sphere outline (fit {fit.edge_rms_px:.2f} px)"
        else:
            if lights is None:
                raise CalibrationError(
                    "normals: photometric stereo needs calibrated lights; run `rig calibrate "
                    "lights` first"
                )
            ks = [k for k in sorted(frames) if lights.found[k]]
            mask = sphere_normal_map(obj, margin_px=-2.0).any(axis=2) & (
                stack.mean(axis=2) > 0.02 * np.percentile(stack.mean(axis=2), 99.5)
            )
            imgs = np.stack([frames[k] for k in ks])
            if lights.positions is not None and np.all(np.isfinite(lights.positions[ks])):
                ps = photometric_stereo_near(imgs, cam, mask, lights.positions[ks],
                                             lights.irradiance[ks], obj.centre_world, obj.radius)  # fmt: skip
            else:
                S = lights.directions[ks] * lights.irradiance[ks].mean(axis=1)[:, None]
                ps = photometric_stereo(imgs, S, mask)
            normals = ps.normals
            how = f"photometric stereo from {len(ks)} LEDs (median residual " + (
                f"{np.median(ps.residual[ps.mask]):.3f})"
            )
        name = "normals.exr" if first else f"normals-a{angle:g}.exr"
        meta = {"rig:angle_deg": repr(float(angle)), "rig:method": method}
        write_exr(ctx.calib / name, normals.astype(np.float32), meta)
        ctx.commit(name, "normals")
        # the pixels' world surface points (m): where near-field LEDs light each pixel from
        inside = np.linalg.norm(normals, axis=2) > 0.5
        if ps is not None and ps.points is not None:
            pts = points_map(mask, ps.points)
        else:
            pts = points_map(inside, proxy_points(cam, inside, obj.centre_world, obj.radius))
        pts[~inside] = 0.0
        points_name = name.replace("normals", "points")
        write_exr(ctx.calib / points_name, pts.astype(np.float32),
                  {**meta, "rig:units": "m, world frame"})  # fmt: skip
        ctx.commit(points_name, "normals")
        png = name.replace(".exr", ".png")
        plot_normals(normals, ctx.calib / png, ps)
        ctx.commit(png, "report")
        n_px = int((np.linalg.norm(normals, axis=2) > 0.5).sum())
        lines.append(f"normals: {name} at {angle:g} deg: {n_px} pixels by {how}")
        first = False
    advice = []
    if ctx.args.normals == "sphere" and not sphere_ok:
        advice.append(
            f"the object's outline is not a sphere ({fit.edge_rms_px:.2f} px): use --normals "
            "photometric"
        )
    lines.append(_verdict(advice))
    return lines


RUNNERS = {
    "camera": step_camera,
    "turntable": step_turntable,
    "lights": step_lights,
    "probe": step_probe,
    "normals": step_normals,
}


def _applicable(ctx: _Ctx) -> list[str]:
    steps = []
    if _board_entries(ctx):
        steps.append("camera")
    if _turntable_views(ctx):
        steps.append("turntable")
    if _led_entries(ctx):
        steps.append("lights")
    if _env_entries(ctx) and ("lights" in steps or ctx.args.chrome_ball):
        steps.append("probe")
    if _led_entries(ctx):
        steps.append("normals")
    return steps


def calibrate_session(args: argparse.Namespace) -> int:
    """``rig calibrate``: one step (``args.step``) or every step the session's frames allow, each
    report printed; the exit code (1 when a step of several failed)."""
    if args.env_height < 2:
        raise ConfigError(f"--env-height {args.env_height}: must be at least 2")
    session = open_session(sessions_dir(args), args.session, purpose="rig calibrate")
    try:
        if session.info().get("import") is not None:  # an image set: its own calibration
            print("\n".join(calibrate_imported(
                session, args.step, refine=getattr(args, "refine", False),
                materials=getattr(args, "materials", 2),
                progress=lambda text: print(f"refine normals: {text}", flush=True))))  # fmt: skip
            return 0
        index_path = session.path / "processed" / "index.json"
        if not index_path.is_file():
            print(f"calibrate: processing session {session.name} first", file=sys.stderr)
            process_session(session, progress=args.progress)
        # what calibration reads matches the journal, else the error names the file and the fix
        session.check_inputs(["processed/index.json"])
        index = json.loads(index_path.read_text("utf-8")).get("groups", {})
        session.check_inputs(str(e.get("file", "")) for e in index.values())
        if args.step:  # one step reads the earlier steps' results (all steps rewrite them)
            session.check_inputs(r for r in sorted(session.files) if r.startswith("calibration/"))
        calib = session.path / "calibration"
        calib.mkdir(exist_ok=True)
        ctx = _Ctx(session, args, index, calib)
        steps = [args.step] if args.step else _applicable(ctx)
        if not steps:
            raise CalibrationError(
                f"session {session.name}: nothing to calibrate (no board, LED or environment "
                "frames in processed/index.json)"
            )
        failed = 0
        for step in steps:
            try:
                lines = RUNNERS[step](ctx)
            except CalibrationError as exc:
                if args.step:
                    raise
                print(f"rig calibrate {step}: error: {exc}", file=sys.stderr)
                failed += 1
                continue
            print("\n".join(lines))
            print(f"  wrote {calib.relative_to(session.path)}/ ({step})")
        return 1 if failed else 0
    finally:
        session.close()
