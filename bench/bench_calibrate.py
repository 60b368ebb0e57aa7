"""Calibration accuracy on frames from the simulated camera (issue 5), against its ground truth.

The whole chain, as `rig calibrate` runs it, each step using the previous steps' results (never
the simulator's truth): camera intrinsics from the ChArUco views, the bench pose from the board on
the turntable, the probes and LED directions from the single-LED frames, the environment from the
chrome ball, normals by photometric stereo. Baselines side by side in the same run:

- lights: the highlight on the chrome ball alone (perspective), and with the orthographic
  unwrapping NOTES.md warns about;
- probe: orthographic unwrapping of the same ball;
- photometric stereo: plain Woodham least squares (no shadow / highlight rejection).

Frames are the simulated camera's linear radiance (`SimCamera.radiance`, before the sensor),
except the probe's: its environment frame goes through the sensor, DNG, demosaic, HDR merge and
colour conversion as `rig process` does (`sensor_frame`), compared in ACEScg.
Run: ``python bench/bench_calibrate.py [--cache DIR] [--views N]``; prints a table.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from calibrate import (
    ProbeView,
    angular_error_deg,
    board_pose,
    calibrate_camera,
    calibrate_lights,
    calibrate_turntable,
    detect_board,
    environment_features,
    find_highlight,
    find_sphere,
    highlight_to_ray,
    locate_probes,
    near_light_vectors,
    normal_error_deg,
    object_and_diffuse_blobs,
    photometric_stereo,
    photometric_stereo_near,
    probe_to_environment,
    proxy_points,
    sphere_normal_map,
)
from reconstruct.envmap import Environment
from rig.config import load_config
from sim.camera import SceneState, SimCamera
from sim.environments import PRESETS, features, make_environment
from sim.scene import load_scene


def frames(cam: SimCamera, states, cache: Path | None, name: str) -> np.ndarray:
    if cache is not None and (cache / f"{name}.npy").is_file():
        return np.load(cache / f"{name}.npy")
    t0 = time.perf_counter()
    out = np.stack([cam.radiance(s) for s in states]).astype(np.float32)
    print(f"  rendered {len(states)} {name} frames in {time.perf_counter() - t0:.0f} s",
          file=sys.stderr)  # fmt: skip
    if cache is not None:
        cache.mkdir(parents=True, exist_ok=True)
        np.save(cache / f"{name}.npy", out)
    return out


def blob_errors(env, background, truth_dirs, seen=None) -> np.ndarray:
    """Angles (deg) between the blobs' true centres and those of von Mises-Fisher lobes fitted
    jointly (variable projection: colours linear, centres and widths by least squares) to the
    recovered map's excess over the blob-free ground-truth map (the same preset without blobs;
    the sky's gradient and overlapping lobes would pull any windowed centroid), over the texels
    the ball saw (``seen`` (H, W); the rest of a probe's map is filled in, not measured)."""
    from scipy.optimize import least_squares

    d = env.directions
    sw = np.sqrt(env.solid_angles)[:, None]
    if seen is not None:
        sw = sw * np.asarray(seen, float).reshape(-1, 1)
    exc = (env.radiance - background).reshape(-1, env.radiance.shape[2]) * sw
    mus0 = np.asarray(truth_dirs, float)
    frames = []
    for m in mus0:
        t1 = np.cross(m, [0.0, 1.0, 0.0] if abs(m[1]) < 0.9 else [1.0, 0.0, 0.0])
        t1 /= np.linalg.norm(t1)
        frames.append((m, t1, np.cross(m, t1)))

    def lobes(p):
        cols, mus = [], []
        for k, (m, t1, t2) in enumerate(frames):
            mu = m + p[3 * k] * t1 + p[3 * k + 1] * t2
            mu /= np.linalg.norm(mu)
            mus.append(mu)
            cols.append(np.exp(np.exp(p[3 * k + 2]) * (d @ mu - 1.0)))
        return np.column_stack(cols) * sw, np.array(mus)

    def resid(p):
        A, _ = lobes(p)
        coef, *_ = np.linalg.lstsq(A, exc, rcond=None)
        return (A @ coef - exc).ravel()

    p0 = np.tile([0.0, 0.0, np.log(1.0 / np.radians(12.0) ** 2)], len(frames))
    sol = least_squares(resid, p0, x_scale=np.tile([0.05, 0.05, 0.5], len(frames)))
    return angular_error_deg(lobes(sol.x)[1], mus0)


# -------------------------------------------------------------------- the chain (--chain SESSION)
def _srgb_to_space(space: str) -> np.ndarray:
    """(3, 3) linear sRGB -> ``space`` as `rig process` converts (colour-science, D65, Bradford)."""
    if space == "sRGB":
        return np.eye(3)
    import colour

    d65 = colour.CCS_ILLUMINANTS["CIE 1931 2 Degree Standard Observer"]["D65"]
    to = np.asarray(colour.XYZ_to_RGB(np.eye(3), space, illuminant=d65,
                                      chromatic_adaptation_transform="Bradford")).T  # fmt: skip
    frm = np.asarray(colour.XYZ_to_RGB(np.eye(3), "sRGB", illuminant=d65,
                                       chromatic_adaptation_transform="Bradford")).T  # fmt: skip
    return to @ np.linalg.inv(frm)


def _copy_session(src: Path, dst: Path, keep) -> None:
    """A light copy of a processed session (session.json, the index filtered by ``keep``, links
    to the processed EXRs) for `rig reconstruct --session`; calibration/ is filled by the caller."""
    import json
    import shutil

    if dst.exists():
        shutil.rmtree(dst)
    (dst / "processed").mkdir(parents=True)
    (dst / "calibration").mkdir()
    shutil.copy(src / "session.json", dst / "session.json")
    index = json.loads((src / "processed" / "index.json").read_text())
    index["groups"] = {g: e for g, e in index["groups"].items() if keep(g, e)}
    (dst / "processed" / "index.json").write_text(json.dumps(index))
    for e in index["groups"].values():
        (dst / e["file"]).symlink_to(src / e["file"])


def _fit_session(session: Path, out: Path):
    """`rig reconstruct --session` on the session copy; if it fails, the same fit through the
    python API (reconstruct.multiframe.fit_frames on the session's LED frames, the default
    basis, 3000 pixels per frame). Returns (BRDF, how it was fitted)."""
    import contextlib
    import io

    from rig.cli import main as rig

    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            code = rig(["reconstruct", "--session", session.name, "--sessions-dir",
                        str(session.parent), "--out", str(out), "--no-dask"])  # fmt: skip
    except Exception as exc:  # reported in the table, then the API is used
        code, last = 1, f"{type(exc).__name__}: {exc}"
    else:
        last = (err.getvalue().strip().splitlines() or [""])[-1]
    if code == 0:
        from reconstruct.brdffile import load_brdf

        return load_brdf(out), "rig reconstruct --session"
    print(f"  rig reconstruct --session failed: {last}; using reconstruct.multiframe",
          file=sys.stderr)  # fmt: skip
    import json

    from calibrate.io import read_camera, read_lights
    from capture.exr import read_exr
    from capture.video import _pixel_views
    from reconstruct.bases import make_basis
    from reconstruct.envmap import PointLights
    from reconstruct.multiframe import Frame, fit_frames

    cal = session / "calibration"
    lights, _ = read_lights(cal / "lights.json")
    cam, _ = read_camera(cal / "camera.json")
    groups = json.loads((session / "processed" / "index.json").read_text())["groups"]
    normals = {0.0: read_exr(cal / "normals.exr"), 90.0: read_exr(cal / "normals-a90.exr")}
    rng = np.random.default_rng(0)
    keep = {}
    frames = []
    for g, e in sorted(groups.items()):
        k = int(e["lights"][4:])
        a = float(e.get("angle_deg") or 0.0)
        nm = normals[a]
        mask = np.linalg.norm(nm, axis=2) > 0.5
        if a not in keep:
            keep[a] = np.sort(rng.choice(int(mask.sum()), size=min(3000, int(mask.sum())),
                                         replace=False))  # fmt: skip
        img = read_exr(session / e["file"])
        light = PointLights(lights.directions[k : k + 1], lights.irradiance[k : k + 1])
        frames.append(Frame(img[mask][keep[a]], nm[mask][keep[a]], light,
                            _pixel_views(cam, mask)[keep[a]], name=g))  # fmt: skip
    fit = fit_frames(frames, make_basis("halfdiff"))
    return fit.brdf(), f"reconstruct.multiframe (CLI failed: {last[:60]})"


def chain(session: Path, work: Path, rows: list) -> None:
    """Session captured on the simulated bench, processed and calibrated by `rig calibrate`:
    fit its LED frames with `rig reconstruct --session`, once with the session's calibration and
    once with the simulator's ground-truth calibration, render both BRDFs with `rig render` under
    the held-out environment frame's lighting (the calibrated probe, resp. the true map) and
    compare with that frame."""
    import json
    import shutil

    from calibrate import LightCalibration
    from calibrate.camera import CameraModel
    from calibrate.io import camera_doc, lights_doc, read_camera, write_json
    from capture.exr import read_exr, write_exr
    from capture.video import _pixel_views
    from reconstruct.render import render
    from sim.sensor import SensorModel

    index = json.loads((session / "processed" / "index.json").read_text())["groups"]
    test = next(g for g, e in sorted(index.items()) if e.get("environment") and
                float(e.get("angle_deg") or 0) == 0.0)  # fmt: skip
    space = index[test].get("space", "ACEScg")
    s = SensorModel()
    units = s.gain * s.electrons_per_unit / (s.white_level - s.black_level)
    M = _srgb_to_space(space) * units  # simulator radiance -> the processed images' units

    def train(g, e):
        return e.get("board_view") is None and not e.get("environment")

    scene = load_scene(None)
    K = len(scene.leds)
    sim = SimCamera(scene, SceneState())
    gt0 = sim.ground_truth(SceneState(levels=(1.0,) * K))
    inner = gt0["masks"]["object"] & (gt0["coverage"]["object"] > 0.999)
    # the comparison pixels: 4000 of the object's (rendering every pixel under a 64 x 128 map
    # takes minutes on this machine); a pixel the calibrated normal map leaves out counts
    # against the calibrated chain (predicted 0)
    rr, cc = np.nonzero(inner)
    pick = np.sort(np.random.default_rng(0).choice(len(rr), size=min(4000, len(rr)),
                                                   replace=False))  # fmt: skip
    test_rows, test_cols = rr[pick], cc[pick]
    test_px = np.ones(len(pick), bool)
    results = {}
    for label in ("calibrated", "ground truth"):
        dst = work / label.replace(" ", "_") / "s1"
        _copy_session(session, dst, train)
        cal = dst / "calibration"
        if label == "calibrated":
            for name in ("camera.json", "lights.json", "normals.exr", "normals-a90.exr",
                         "environment.exr"):  # fmt: skip
                shutil.copy(session / "calibration" / name, cal / name)
            env_path = cal / "environment.exr"
        else:
            c = scene.camera
            true_cam = CameraModel(c.K, c.dist, (c.width, c.height), c.R, c.t)
            write_json(cal / "camera.json", camera_doc(true_cam, pose_source="truth"))
            lt = sim.ground_truth(SceneState(levels=(1.0,) * K))["lights"]
            d = np.asarray(lt["directions_from_object"], float)
            irr = np.asarray(lt["irradiance_at_object"], float)
            irr = (np.repeat(irr[:, None], 3, axis=1) if irr.ndim == 1 else irr) @ M.T
            lc = LightCalibration(d, np.asarray(scene.leds, float), d, irr, np.zeros(3),
                                  np.ones(K, bool), np.zeros((K, 2)), None)  # fmt: skip
            write_json(cal / "lights.json", lights_doc(lc))
            for a, name in ((0.0, "normals.exr"), (90.0, "normals-a90.exr")):
                gt = sim.ground_truth(SceneState(angle_deg=a, levels=(1.0,) * K))
                n = np.where(gt["masks"]["object"][..., None], gt["normals"], 0.0)
                write_exr(cal / name, n.astype(np.float32))
            env_path = cal / "environment_true.exr"
            write_exr(env_path, (sim.environment.radiance @ M.T).astype(np.float32))
        t0 = time.perf_counter()
        brdf, how = _fit_session(dst, work / f"{label.replace(' ', '_')}.npz")
        t_fit = time.perf_counter() - t0
        normals0 = read_exr(cal / "normals.exr")
        cam_cal, _ = read_camera(cal / "camera.json")
        mask0 = np.linalg.norm(normals0, axis=2) > 0.5
        views = np.zeros_like(normals0)
        views[mask0] = _pixel_views(cam_cal, mask0)
        sel = test_px & mask0[test_rows, test_cols]
        r, c = test_rows[sel], test_cols[sel]
        img = np.zeros((len(test_rows), 3))
        img[sel] = render(brdf, normals0[r, c], Environment(read_exr(env_path)).downsample(64),
                          views[r, c])  # fmt: skip
        results[label] = (img, t_fit)
        fit_how = how
    observed = read_exr(session / index[test]["file"])
    errs = {}
    for label, (img, t_fit) in results.items():
        p, o = img, observed[test_rows, test_cols]
        errs[label] = float(np.sqrt(np.sum((p - o) ** 2) / np.sum(o**2)))
        med = float(np.median(np.abs(p / np.maximum(o, 1e-9) - 1)))
        rows.append((f"chain: novel lighting ({test}), fit from {label} calibration",
                     f"rel. RMS {100 * errs[label]:.2f}%, median {100 * med:.2f}%", "",
                     f"{len(test_rows)} of {inner.sum()} object pixels; {fit_how}; fit "
                     f"{t_fit:.0f} s"))  # fmt: skip
    ratio = errs["calibrated"] / errs["ground truth"]
    rows.append(("chain: calibrated / ground-truth prediction error", f"{ratio:.2f}", "<= 2",
                 "rig capture --sim, process, calibrate, reconstruct --session; reconstruct.render"))  # fmt: skip


def sensor_frame(sim: SimCamera, state, work: Path, name: str) -> tuple[np.ndarray, str]:
    """The frame of ``state`` through the sensor and demosaic: the default plan's environment
    bracket exposed by the simulated camera into DNG files and merged by `rig process`'s own
    code (capture.process: raw decoding, bilinear demosaic, noise-optimal HDR merge, DNG colour
    tags -> ACEScg through colour-science). Returns the image and its colour space."""
    from capture.exr import read_exr
    from capture.plan import load_plan
    from capture.process import _process_group
    from capture.session import FrameRecord

    block = next(b for b in load_plan(None).blocks if b.name == "environment")
    sim.state = state
    folder = work / name
    folder.mkdir(parents=True, exist_ok=True)
    frames = []
    for k, t in enumerate(block.exposures_s):
        ex = sim.expose(t, folder / f"e{k}.dng")
        rec = {"exposure_s": t, "angle_deg": state.angle_deg, "environment": True}
        frames.append(FrameRecord(f"e{k}", str(ex.path.relative_to(work)), "", 0, rec))
    s = sim.sensor
    entry = _process_group(name, frames, root=work, space="ACEScg", method="noise-optimal",
                           demosaic="bilinear", noise=(s.gain, s.gain * s.read_noise_e))  # fmt: skip
    return read_exr(work / entry["file"]).astype(float), entry["space"]


def true_sun_power(scene, direction, footprint_deg: float) -> np.ndarray:
    """The sun's sum of L dw in the simulator's linear sRGB: the map minus the same map without
    a sun (the disc and the aureole) over the footprint cap."""
    spec = scene.environment
    name, h, seed = str(spec["name"]), int(spec.get("height", 128)), int(spec.get("seed", 0))
    with_sun = make_environment(name, height=h, seed=seed)
    no_sun = make_environment(dataclasses.replace(PRESETS[name], sun=None), height=h, seed=seed)
    cap = with_sun.directions @ direction > np.cos(np.radians(footprint_deg))
    return (with_sun.weighted - no_sun.weighted)[cap].sum(axis=0) * float(spec.get("scale", 1.0))


def render_errors(env: Environment, truth: Environment) -> dict[str, float]:
    """Relative RMSE (unscaled) of spheres rendered under ``env`` against the same spheres under
    ``truth`` (both in one colour space): a Lambertian, a glossy and a sharp glossy sphere, all
    neutral (so their BRDF is the same in any RGB space)."""
    from reconstruct.brdf import make_brdf
    from reconstruct.render import render, render_sphere_normals

    n = render_sphere_normals(48)
    out = {}
    for label, brdf in (
        ("diffuse", make_brdf("lambert", albedo=[0.8, 0.8, 0.8])),
        ("glossy r=0.25", make_brdf("cook_torrance", diffuse=[0.4] * 3, specular=[0.04] * 3,
                                    roughness=0.25, fresnel="schlick")),
        ("glossy r=0.1", make_brdf("cook_torrance", diffuse=[0.2] * 3, specular=[0.04] * 3,
                                   roughness=0.1, fresnel="schlick")),
    ):  # fmt: skip
        p, t = render(brdf, n, env), render(brdf, n, truth)
        out[label] = float(np.sqrt(np.sum((p - t) ** 2) / np.sum(t**2)))
    return out


def probe_rows(args, scene, sim, pr, ortho, rows) -> None:
    """The probe rows: the map from the chrome ball, through the sensor (the default plan's
    environment bracket, DNG, demosaic, HDR, ACEScg), before and after the compact-source
    recovery, against the simulator's map converted to ACEScg through colour-science."""
    import tempfile

    from calibrate import check_with_diffuse, diffuse_ball_samples, find_compact_sources
    from sim.sensor import SensorModel

    K = len(scene.leds)
    state = SceneState(levels=(0.0,) * K, environment_on=True)
    with tempfile.TemporaryDirectory() as tmp:
        img, space = sensor_frame(sim, state, Path(tmp), "environment")
    s = SensorModel()
    units = s.gain * s.electrons_per_unit / (s.white_level - s.black_level)
    M = _srgb_to_space(space) * units  # simulator radiance -> the processed frames' units
    H = args.env_height
    truth_full = Environment(sim.environment.radiance @ M.T)
    truth = truth_full.downsample(H)
    pe = probe_to_environment([ProbeView(img, pr.chrome)], height=H)
    found = find_compact_sources(pe.environment, pe.coverage)
    n, v = diffuse_ball_samples(img, pr.diffuse)
    fixed, check = check_with_diffuse(found, n, v, scene.diffuse_albedo)
    after = fixed.environment()
    # the same map from the pre-sensor radiance (what this bench measured before)
    rad = frames(sim, [state], args.cache, f"environment-{scene.environment['name']}")[0]
    rad = rad.astype(float) @ M.T
    pe_rad = probe_to_environment([ProbeView(rad, pr.chrome)], height=H)
    found_rad = find_compact_sources(pe_rad.environment, pe_rad.coverage)

    name = scene.environment["name"]
    feats = features(name, seed=int(scene.environment.get("seed", 0)))
    spec = scene.environment
    blobfree = make_environment(
        dataclasses.replace(PRESETS[name], n_blobs=0), height=int(spec.get("height", 128)),
        seed=int(spec.get("seed", 0)),
    )  # fmt: skip
    bg = Environment(blobfree.radiance * float(spec.get("scale", 1.0)) @ M.T).downsample(H)
    seen = pe.coverage
    horizon = np.abs(np.pi * (np.arange(seen.shape[0]) + 0.5) / seen.shape[0] - np.pi / 2)
    edge = np.broadcast_to((horizon < 2 * np.pi / seen.shape[0])[:, None], seen.shape)
    fp_deg = max((src.footprint_deg for src in fixed.sources), default=0.0)
    away = seen & ~fixed.footprint & ~edge

    def texel_error(env):
        rel = np.abs(env.radiance - truth.radiance) / np.maximum(truth.radiance, 1e-9)
        return np.median(rel[away]), np.mean(rel[away])

    def sun(src_power, direction, footprint):
        t = M @ true_sun_power(scene, direction, footprint)
        return src_power / t - 1, src_power.sum() / t.sum() - 1

    maps = {"radiance (pre-sensor)": (pe_rad.environment, found_rad),
            "sensor, before": (pe.environment, found),
            "sensor, after (diffuse ball)": (after, fixed)}  # fmt: skip
    for label, (env, fs) in maps.items():
        if not fs.sources:
            rows.append((f"probe [{label}]: no compact source found", "", "", ""))
            continue
        src = fs.sources[0]
        power = src.power if label.endswith("(diffuse ball)") else src.from_map
        col, pw = sun(power, src.direction, src.footprint_deg)
        f_sun = angular_error_deg(src.direction, feats.sun)
        rows.append((f"probe [{label}]: sun colour error R / G / B (%)",
                     " / ".join(f"{100 * c:+.1f}" for c in col), "",
                     f"power {100 * pw:+.2f}%, direction {f_sun:.2f} deg, footprint "
                     f"{src.footprint_deg:.1f} deg"))  # fmt: skip
        if label.startswith("radiance"):
            continue
        med, mean = texel_error(env)
        rows.append((f"probe [{label}]: texels seen, > {fp_deg:.0f} deg from the sun (%)",
                     f"median {100 * med:.2f}, mean {100 * mean:.2f}", "<= 5",
                     "off the horizon row; the footprint of the lens/demosaic smear left out"))  # fmt: skip
        # at 16 x 32 (the simulator's shading resolution) the footprint is a few texels: compared
        # there, the sun's region counts too (a constant map downsamples to itself only to
        # quadrature accuracy, ~0.5% at 16 rows: texels the ball saw whole)
        cov16 = Environment(seen.astype(float)[..., None]).downsample(16).radiance[..., 0] > 0.98
        r16 = np.abs(env.downsample(16).radiance / truth_full.downsample(16).radiance - 1)
        rows.append((f"probe [{label}]: 16x32 texels seen whole, sun included (%)",
                     f"mean {100 * np.mean(r16[cov16]):.2f}, max {100 * np.max(r16[cov16]):.2f}",
                     "", ""))  # fmt: skip
        rend = render_errors(env, truth_full)
        rows.append((f"probe [{label}]: render rel. RMSE vs true map (%)",
                     ", ".join(f"{k} {100 * e:.2f}" for k, e in rend.items()), "",
                     "spheres under the map vs under the true map, ACEScg, unscaled"))  # fmt: skip
        pwm = env.power() / truth_full.power() - 1
        rows.append((f"probe [{label}]: map power error (sum L dw, %)",
                     " / ".join(f"{100 * c:+.2f}" for c in pwm), "", "unseen texels filled"))  # fmt: skip
    rows.append(("probe diffuse-ball residual before / after (%)",
                 " / ".join(f"{100 * r:.1f}" for r in check.residual_before) + " -> "
                 + " / ".join(f"{100 * r:.1f}" for r in check.residual_after), "",
                 f"{check.n_pixels} px; rest of the map x "
                 + " / ".join(f"{r:.3f}" for r in check.rest_scale) + " (diagnostic)"))  # fmt: skip
    errs = [angular_error_deg(fixed.sources[0].direction, feats.sun)] if fixed.sources else []
    errs += list(blob_errors(after, bg.radiance, feats.blobs, pe.coverage))
    bias = blob_errors(truth, bg.radiance, feats.blobs)
    rows.append((f"probe feature error, mean ({len(errs)} features, deg)", f"{np.mean(errs):.3f}",
                 "<= 1", "sun " + (f"{errs[0]:.3f}" if fixed.sources else "-")
                 + ", blobs " + ", ".join(f"{e:.2f}" for e in errs[1:])
                 + f" (method on the true map: {max(bias):.2f}); through the sensor"))  # fmt: skip
    pe_o = probe_to_environment([ProbeView(img, ortho)], height=H)
    sun_o = environment_features(pe_o.environment)[0]
    errs_o = [angular_error_deg(sun_o, feats.sun), *blob_errors(pe_o.environment, bg.radiance,
                                                                 feats.blobs, pe_o.coverage)]  # fmt: skip
    rows.append(("  baseline: orthographic unwrap", f"{np.mean(errs_o):.3f} deg", "", ""))


def steps(args, scene, nominal, K, sim, rows) -> str:
    """The per-step figures (rows appended); returns a header line."""
    # ---------------------------------------------------------------- camera
    world_views = [i for i, v in enumerate(scene.board.views) if v.mount == "world"]
    tt_view = next(i for i, v in enumerate(scene.board.views) if v.mount == "turntable")
    on = (1.0,) * K
    boards = frames(sim, [SceneState(levels=on, board_view=i) for i in world_views], args.cache,
                    "boards")  # fmt: skip
    t0 = time.perf_counter()
    dets = [detect_board(b) for b in boards]
    cal = calibrate_camera(dets)
    t_cam = time.perf_counter() - t0
    Kt = scene.camera.K
    ferr = np.abs(np.diag(cal.camera.K)[:2] / np.diag(Kt)[:2] - 1).max()
    rows.append(("camera RMS reprojection (px)", f"{cal.rms:.3f}", "<= 0.2", ""))
    rows.append(("camera mean / 95th pct (px)", f"{cal.mean_error:.3f} / {cal.p95_error:.3f}",
                 "", ""))  # fmt: skip
    rows.append(("camera held-out RMS (px)", f"{cal.holdout_rms:.3f}", "", ""))
    rows.append(("focal length error (%)", f"{100 * ferr:.3f}", "<= 0.1", ""))
    rows.append(("principal point error (px)",
                 f"{np.abs(cal.camera.K[:2, 2] - Kt[:2, 2]).max():.2f}", "", ""))  # fmt: skip
    rows.append(("views used / rejected", f"{len(cal.used)} / {len(cal.rejected)}", "", ""))

    # ---------------------------------------------------------------- turntable
    angles = [-60.0, -30.0, 0.0, 30.0, 60.0]
    tts = frames(sim, [SceneState(angle_deg=a, levels=on, board_view=tt_view) for a in angles],
                 args.cache, "turntable")  # fmt: skip
    tdet = [detect_board(b) for b in tts]
    used_angles = [a for a, d in zip(angles, tdet, strict=True) if d is not None]
    poses = [board_pose(d, cal.camera)[:2] for d in tdet if d is not None]
    tt = calibrate_turntable(poses, used_angles)
    camera = cal.camera.with_pose(tt.R_world_to_camera, tt.t_world_to_camera)
    true_centre = scene.camera.position
    rows.append(
        (
            "turntable axis error (deg)",
            f"{angular_error_deg(tt.axis, scene.camera.R @ [0, 1, 0]):.3f}",
            "",
            "",
        )
    )
    rows.append(("turntable angle offset (deg; true 0)", f"{tt.offset_deg:.3f}", "", ""))
    rows.append(
        (
            "camera position error (mm)",
            f"{1000 * np.linalg.norm(camera.centre - true_centre):.2f}",
            "",
            "",
        )
    )
    rot_err = np.degrees(np.arccos(np.clip((np.trace(camera.R @ scene.camera.R.T) - 1) / 2, -1, 1)))
    rows.append(("camera orientation error (deg)", f"{rot_err:.3f}", "", ""))  # fmt: skip

    # ---------------------------------------------------------------- lights
    def led_states(angle=0.0):
        out = []
        for k in range(K):
            lv = [0.0] * K
            lv[k] = 1.0
            out.append(SceneState(angle_deg=angle, levels=tuple(lv)))
        return out

    leds = frames(sim, led_states(), args.cache, "leds")
    led_dict = {k: leds[k].astype(float) for k in range(K)}
    pr = locate_probes(led_dict, camera, nominal, chrome_radius_m=scene.chrome_radius,
                       diffuse_radius_m=scene.diffuse_radius)  # fmt: skip
    dome = float(np.mean(np.linalg.norm(nominal, axis=1)))
    lc = calibrate_lights(list(led_dict.values()), pr.chrome, diffuse=pr.diffuse,
                          diffuse_albedo=scene.diffuse_albedo, dome_radius=dome)  # fmt: skip
    truth = sim.ground_truth(SceneState(levels=on))["lights"]
    d_obj = np.asarray(truth["directions_from_object"])
    d_ball = np.asarray(truth["directions_from_chrome_ball"])
    e = angular_error_deg(lc.directions, d_obj)
    rows.append(("light directions, mean / max (deg)", f"{e.mean():.3f} / {e.max():.3f}",
                 "<= 0.5", ""))  # fmt: skip
    e_hl = angular_error_deg(lc.ball_directions, d_ball)
    rows.append(("  baseline: chrome highlight only", f"{e_hl.mean():.3f} / {e_hl.max():.3f}", "",
                 "perspective"))  # fmt: skip
    ortho = dataclasses.replace(  # the same circle, unwrapped orthographically
        pr.chrome, centre=np.array([*pr.chrome.centre_px(), 0.0]),
        radius=pr.chrome.outline_radius_px(), camera=None,
    )  # fmt: skip
    e_o = []
    for k in range(K):
        hl = find_highlight(led_dict[k], pr.chrome)
        if hl is not None:
            e_o.append(angular_error_deg(highlight_to_ray(ortho, hl[0])[1], d_ball[k]))
    e_o = np.array(e_o)
    rows.append(("  baseline: orthographic highlight", f"{e_o.mean():.3f} / {e_o.max():.3f}", "",
                 "NOTES.md"))  # fmt: skip
    irr_true = np.asarray(truth["irradiance_at_object"])
    ie = np.abs(lc.irradiance.mean(axis=1) / irr_true - 1)
    rows.append(("LED irradiance error, mean / max (%)",
                 f"{100 * ie.mean():.2f} / {100 * ie.max():.2f}", "", ""))  # fmt: skip
    cc = 1000 * np.linalg.norm(pr.chrome.centre_world - np.asarray(scene.chrome_center))
    dc = 1000 * np.linalg.norm(pr.diffuse.centre_world - np.asarray(scene.diffuse_center))
    rows.append(("chrome / diffuse ball centre error (mm)", f"{cc:.2f} / {dc:.2f}", "", ""))

    # ---------------------------------------------------------------- probe
    probe_rows(args, scene, sim, pr, ortho, rows)
    if args.only_probe:
        return f"simulated camera {scene.width}x{scene.height}; camera, lights and probe only"

    # ---------------------------------------------------------------- normals
    for label, material, shape in (
        ("Lambertian sphere", {"model": "lambert", "albedo": [0.6, 0.5, 0.4]}, "sphere"),
        ("Lambertian ellipsoid", {"model": "lambert", "albedo": [0.6, 0.5, 0.4]}, "ellipsoid"),
        ("glossy sphere (scene default)", dict(scene.material), "sphere"),
        ("glossy ellipsoid", dict(scene.material), "ellipsoid"),
    ):
        sc = dataclasses.replace(scene, material=material, shape=shape)
        sim2 = SimCamera(sc, SceneState())
        tag = f"ps-{shape}-{material['model']}"
        imgs = frames(sim2, led_states(), args.cache, tag).astype(float)
        gt = sim2.ground_truth(SceneState(levels=on))
        stack = imgs.max(axis=0)
        ob, _ = object_and_diffuse_blobs(stack, camera)
        fit = find_sphere(stack, camera=camera, near_px=ob[:2], name="object")
        scale = float(np.linalg.norm(camera.t)) / float(np.linalg.norm(fit.centre))
        obj = dataclasses.replace(fit, centre=fit.centre * scale, radius=scale)
        lum = stack.mean(axis=2)
        solve = sphere_normal_map(obj, margin_px=-3.0).any(axis=2)
        solve &= lum > 0.02 * np.percentile(lum[solve], 99)
        pts = proxy_points(camera, solve, obj.centre_world, obj.radius)
        S = near_light_vectors(pts, lc.positions, lc.irradiance)
        ps = photometric_stereo_near(imgs, camera, solve, lc.positions, lc.irradiance,
                                     obj.centre_world, obj.radius)  # fmt: skip
        ps_p = photometric_stereo(imgs, S, solve)  # on the proxy sphere's points
        ps_w = photometric_stereo(imgs, S, solve, method="woodham")
        # evaluated where the pixel lies wholly on the object (silhouette pixels mix background)
        inner = gt["masks"]["object"] & (gt["coverage"]["object"] > 0.999)
        err = normal_error_deg(ps.normals, gt["normals"], ps.mask & inner)
        err_w = normal_error_deg(ps_w.normals, gt["normals"], ps_w.mask & inner)
        err_p = normal_error_deg(ps_p.normals, gt["normals"], ps_p.mask & inner)
        extra = ""
        if shape == "sphere":
            sn = sphere_normal_map(obj, margin_px=0.5)
            ms = (np.linalg.norm(sn, axis=2) > 0.5) & gt["masks"]["object"]
            extra = f"outline: {normal_error_deg(sn, gt['normals'], ms).mean():.3f}"
        target = "<= 1" if material["model"] == "lambert" else "(reported)"
        rows.append((f"PS normals, {label}: mean / median (deg)",
                     f"{err.mean():.3f} / {np.median(err):.3f}", target,
                     f"baselines: proxy-sphere points {err_p.mean():.3f}, Woodham on them "
                     f"{err_w.mean():.3f}; {extra}"))  # fmt: skip

    return (
        f"simulated camera {scene.width}x{scene.height}, {len(world_views)} board views, "
        f"{K} LEDs; camera calibration {t_cam:.2f} s"
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cache", type=Path, help="keep rendered frames here (reruns are instant)")
    ap.add_argument("--env-height", type=int, default=64)
    ap.add_argument("--chain", type=Path, metavar="SESSION",
                    help="also the chain on this session folder (rig capture --sim, rig process, "
                    "rig calibrate already run)")  # fmt: skip
    ap.add_argument(
        "--work",
        type=Path,
        default=Path("bench_calibrate_work"),
        help="scratch folder of the chain",
    )
    ap.add_argument("--only-chain", action="store_true", help="skip the per-step figures")
    ap.add_argument("--environment", choices=sorted(PRESETS),
                    help="the scene's environment preset (default: the scene's, sunny)")  # fmt: skip
    ap.add_argument("--only-probe", action="store_true",
                    help="stop after the probe rows (no photometric stereo)")  # fmt: skip
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore", UserWarning)  # the orthographic baselines warn, by design

    scene = load_scene(None)
    if args.environment:
        scene = dataclasses.replace(scene, environment={**scene.environment,
                                                        "name": args.environment})  # fmt: skip
    cfg = load_config(None)
    nominal = np.asarray(cfg.lightstage.positions_m, float)
    K = len(nominal)
    sim = SimCamera(scene, SceneState())
    rows = []

    header = "" if args.only_chain else steps(args, scene, nominal, K, sim, rows)
    if args.chain is not None:
        chain(args.chain.resolve(), args.work.resolve(), rows)
    print(f"# calibration accuracy (issue 5): {header}")
    model = next((ln.split(":", 1)[1].strip() for ln in Path("/proc/cpuinfo").read_text().splitlines()
                  if ln.startswith("model name")), platform.processor())  # fmt: skip
    print(f"# machine: {platform.machine()}, {os.cpu_count()} cores, {model}, python "
          f"{platform.python_version()}, {time.strftime('%Y-%m-%d', time.gmtime())}")  # fmt: skip
    w = max(len(r[0]) for r in rows)
    print(f"| {'quantity'.ljust(w)} | measured | target | note |")
    print(f"|{'-' * (w + 2)}|---|---|---|")
    for r in rows:
        print(f"| {r[0].ljust(w)} | {r[1]} | {r[2]} | {r[3]} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
