"""A session or a video -> the frames of a multi-frame fit (issue 6).

Each source is one function returning a `FrameInput` (a lazy `FrameSource` plus a description);
`rig.pipeline.fit.fit_frames_and_save` fits it.

Sessions (DESIGN.md section 4): every group of ``processed/index.json`` (``rig process``) that
shows no calibration board and is lit either by single LEDs / LED groups (``led:K``,
``leds:I,J``, ``all``; lighting from ``calibration/lights.json``) or by the environment alone
(``environment``; ``calibration/environment.exr``), at a turntable angle with a normal map
(``calibration/normals.exr`` for the first angle, ``normals-a<angle>.exr`` for others). View
directions come from ``calibration/camera.json`` when present (orthographic otherwise). Every
other group is skipped and the summary says why.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from scipy.ndimage import distance_transform_edt, uniform_filter

from calibrate.io import read_camera, read_lights
from capture.exr import read_exr
from capture.hdr import NoiseModel, bracket_information
from capture.image_sets import response_from_spec
from capture.process import noise_from_info
from capture.session import open_session
from capture.video import ProbeSpec, _pixel_views, parse_probe, probe_video
from reconstruct.colourspace import canonical_space
from reconstruct.envmap import NearLights, PointLights
from reconstruct.multiframe import Frame, get_frame
from rig.errors import ConfigError, InputError
from rig.pipeline.defaults import DEFAULT_FRAME_PIXELS, SESSION_BRDF
from rig.pipeline.inputs import read_environment
from rig.pipeline.sessions import sessions_dir
from rig.progress import progress_bar


@dataclass(frozen=True, eq=False)
class FrameInput:
    """A multi-frame input: the frames (a `FrameSource` or a list of `Frame`), the number of
    object pixels per frame before subsampling, a JSON-able description and the frames' linear
    RGB space (`reconstruct.colourspace`), which the fitted BRDF is in."""

    frames: object
    masked_pixels: int
    description: dict = field(default_factory=dict)
    colour_space: str = "linear-sRGB"


# ---------------------------------------------------------------------------------------------
# pixel subsampling shared by every source


class SubsampledFrames:
    """The same random subset of pixels of every frame of a source (``--pixels`` per frame)."""

    def __init__(self, source, keep: np.ndarray):
        self.source, self.keep = source, np.asarray(keep, dtype=int)
        self.n_rows = len(source) * len(self.keep)

    def __len__(self) -> int:
        return len(self.source)

    def load(self, i: int):
        return get_frame(self.source, i).subset(self.keep)


def _subsample(frames, n_pixels: int, pixels: int | None, seed: int):
    if pixels is None or pixels >= n_pixels:
        return frames
    keep = np.sort(np.random.default_rng(seed).choice(n_pixels, size=pixels, replace=False))
    return SubsampledFrames(frames, keep)


# ---------------------------------------------------------------------------------------------
# --video


def frames_from_video(args: argparse.Namespace) -> FrameInput:
    """--video V (a video file or a folder of EXR frames) + --normals N.exr + --probe SPEC."""
    if args.normals is None:
        raise ConfigError("reconstruct: --video needs --normals (the object's normal map)")
    if args.env is not None:
        raise ConfigError(
            "reconstruct: --video reads each frame's lighting from the chrome ball (--probe); "
            "do not give --env"
        )
    normals = read_exr(args.normals)
    if normals.ndim != 3 or normals.shape[2] != 3:
        raise InputError(f"{args.normals}: normal map has shape {normals.shape}; expected RGB")
    if not np.all(np.isfinite(normals)):
        raise InputError(f"{args.normals}: normal map contains NaN or infinite values")
    camera = None
    if args.camera is not None:
        camera, _ = read_camera(args.camera)
    probe = parse_probe(args.probe, camera)
    probe.setdefault("radius_m", args.probe_radius)
    if camera is not None and probe["radius_m"] is None:
        raise ConfigError(
            "reconstruct: with --camera, give the ball's --probe-radius in metres or --probe "
            "calibration/probes.json"
        )
    spec = ProbeSpec(**probe, camera=camera, env_height=args.probe_env_height)
    response = None
    if getattr(args, "response", None):  # 8-bit videos and image frames (capture.response)
        response = response_from_spec(args.response)
    bar = _bar("probe frames", "frame", None, args)
    try:
        frames, report = probe_video(
            args.video,
            normals,
            spec,
            step=args.step,
            max_frames=args.max_frames,
            min_novelty=args.novelty,
            progress=lambda done, total: bar.update(1),
            response=response,
            allow_partial=getattr(args, "allow_partial", False),
        )
    finally:
        bar.close()
    n_masked = int(frames.mask.sum())
    desc = {
        "source": f"video {args.video}",
        "video": str(args.video),
        "normals": str(args.normals),
        "probe": args.probe,
        "camera": None if args.camera is None else str(args.camera),
        **report,
    }
    return FrameInput(_subsample(frames, n_masked, args.pixels, args.seed), n_masked, desc)


# ---------------------------------------------------------------------------------------------
# --session


class SessionFrames:
    """A lazy `FrameSource` over usable groups of a processed, calibrated session.

    LED frames are lit by `NearLights` when calibration located the LEDs (``positions_m`` in
    lights.json) and wrote the pixels' surface points (``points.exr``), else by distant
    `PointLights`. Rows are weighted by inverse noise variance (`frame_noise_weights`) when the
    session records its sensor's noise model.
    """

    def __init__(self, root, entries, normals, lights, env_path, views, env_height=None, keep=None,
                 noise=None):  # fmt: skip
        self.root = root
        self.entries = entries  # {"file", "angle", "kind": "leds"|"environment", "leds", ...}
        self.normal_files = normals  # angle -> normals EXR path
        self.lights = lights  # {"directions", "irradiance", "positions", "reference"} or None
        self.env_path = env_path
        self.views = views  # angle -> (P, 3) world views, or None
        self.env_height = env_height
        self.keep = keep  # angle -> indices of the masked pixels fitted (--pixels), or None
        self.noise = noise  # (gain DN/e-, read noise DN, DN of X = 1) or None
        self._cache: dict = {}

    def __len__(self) -> int:
        return len(self.entries)

    def __getstate__(self):
        return {**self.__dict__, "_cache": {}}

    def subset(self, entries, keep) -> SessionFrames:
        """The same session's frames ``entries`` alone, fitting the pixels ``keep`` (angle ->
        indices of the masked pixels)."""
        return SessionFrames(self.root, entries, self.normal_files, self.lights, self.env_path,
                             self.views, self.env_height, keep, self.noise)  # fmt: skip

    def _normals(self, angle):
        key = ("normals", angle)
        if key not in self._cache:
            nm = read_exr(self.normal_files[angle]).astype(float)
            length = np.linalg.norm(np.nan_to_num(nm), axis=2)
            mask = fit_mask(length >= 0.5)
            points = None
            path = Path(self.normal_files[angle])
            points_path = path.with_name(path.name.replace("normals", "points"))
            if points_path.is_file():
                points = read_exr(points_path).astype(float)[mask]
            self._cache[key] = (mask, nm[mask] / length[mask][:, None], points)
        return self._cache[key]

    def _environment(self):
        if "env" not in self._cache:
            self._cache["env"] = read_environment(self.env_path, self.env_height)
        return self._cache["env"]

    def near_field(self, angle) -> bool:
        """Whether LED frames at ``angle`` are lit by the LEDs' calibrated positions."""
        return (
            self.lights is not None
            and self.lights["positions"] is not None
            and self._normals(angle)[2] is not None
        )

    def _lighting(self, e):
        if e["kind"] == "environment":
            return self._environment()
        L, k = self.lights, e["leds"]
        if self.near_field(e["angle"]):
            return NearLights(L["positions"][k], L["irradiance"][k], L["reference"])
        return PointLights(L["directions"][k], L["irradiance"][k])

    def load(self, i: int):
        e = self.entries[i]
        mask, normals, points = self._normals(e["angle"])
        img = read_exr(Path(self.root) / e["file"])
        if img.shape[:2] != mask.shape:
            raise InputError(
                f"{e['file']}: image is {img.shape[1]}x{img.shape[0]}, its normal map "
                f"{mask.shape[1]}x{mask.shape[0]}; they must match"
            )
        lighting = self._lighting(e)
        views = None if self.views is None else self.views[e["angle"]]
        weight = 1.0
        if self.noise is not None:
            weight = frame_noise_weights(img, e["exposures_s"], *self.noise)[mask]
        if e.get("valid"):  # clipped / near-black / shadowed pixels of this frame: weight 0
            valid = frame_validity(Path(self.root) / e["valid"], mask)
            weight = np.where(valid, weight, 0.0)
        frame = Frame(img[mask], normals, lighting, views=views, weight=weight,
                      name=Path(e["file"]).stem, points=points, kind=e["kind"])  # fmt: skip
        keep = None if self.keep is None else self.keep.get(e["angle"])
        return frame if keep is None else frame.subset(keep)


#: pixels closer than this to the object's outline are not fitted: the lens PSF and the
#: demosaic mix them with the background (on the default bench, sigma 0.6 px and 1 px; the
#: outer 2 px of the sphere held 50-75% of the per-frame squared error, the rim measured up to
#: 20% darker than its own surface)
SILHOUETTE_MARGIN_PX = 2.5


def frame_validity(path: Path, mask: np.ndarray) -> np.ndarray:
    """(P,) bool over the ``mask`` pixels: the frame's validity mask (``processed/<group>-valid.png``
    of an imported set, 255 where the pixel is neither clipped nor near black)."""
    valid = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if valid is None or valid.shape != mask.shape:
        got = "unreadable" if valid is None else f"{valid.shape[1]}x{valid.shape[0]}"
        raise InputError(
            f"{path}: frame validity mask is {got}; expected a {mask.shape[1]}x{mask.shape[0]} "
            "8-bit image"
        )
    return valid[mask] > 127


def fit_mask(object_mask: np.ndarray, margin_px: float | None = None) -> np.ndarray:
    """The object's pixels (H, W) more than ``margin_px`` (default `SILHOUETTE_MARGIN_PX`) from
    the outline (Euclidean distance from the pixel centre to the nearest pixel outside)."""
    margin_px = SILHOUETTE_MARGIN_PX if margin_px is None else margin_px
    m = np.asarray(object_mask, bool)
    return m & (distance_transform_edt(m) > margin_px)


def frame_noise_weights(
    image: np.ndarray, exposures_s, gain_dn_per_e: float, read_noise_dn: float, scale_dn: float
) -> np.ndarray:
    """(H, W) inverse noise variance of a processed HDR frame (image units^-2).

    The merged value R (white levels per second) of a bracket t_i has variance
    ``1 / sum_i t_i^2 / var(X_i)`` over the unsaturated exposures (X_i = R t_i < 1), with
    ``var(X_i) = (g s X_i + s_r^2) / s^2`` (g gain DN/e-, s_r read noise DN, s DN per X = 1):
    shot plus read noise of the exposures used (`capture.hdr`, noise-optimal weights). R is taken
    from the channel mean smoothed over 5 x 5 pixels, so a pixel's weight does not follow its
    own noise (which would bias the fit low).
    """
    noise = NoiseModel(gain_dn_per_e, read_noise_dn, scale_dn)
    rate = uniform_filter(np.clip(np.asarray(image, float).mean(axis=2), 0.0, None), size=5)
    return bracket_information(rate, exposures_s, noise)


def _led_indices(pattern: str | None, n_leds: int) -> list[int] | None:
    if pattern is None:
        return None
    if pattern == "all":
        return list(range(n_leds))
    if pattern.startswith("led:"):
        return [int(pattern[4:])]
    if pattern.startswith("leds:"):
        return [int(v) for v in pattern[5:].split(",")]
    return None


def frames_from_session(args: argparse.Namespace) -> FrameInput:
    """Every usable frame of a processed, calibrated session (see the module docstring)."""
    root = sessions_dir(args) / args.session
    if not (root / "session.json").is_file():
        raise InputError(f"session {args.session!r}: no session at {root} (see `rig session ls`)")
    index_path = root / "processed" / "index.json"
    if not index_path.is_file():
        raise InputError(
            f"session {args.session!r}: not processed ({index_path} missing); run "
            f"`rig process --session {args.session}` first"
        )
    with open_session(root.parent, root.name, readonly=True) as session:
        # each committed file read below matches its journal record, else the error names the
        # file and the command that rebuilds it
        calib = sorted(p.relative_to(root).as_posix() for p in (root / "calibration").glob("*"))
        session.check_inputs(["processed/index.json", *calib])
        try:
            groups = json.loads(index_path.read_text("utf-8")).get("groups", {})
        except ValueError as exc:
            raise InputError(f"{index_path}: not valid JSON ({exc})") from exc
        session.check_inputs(str(g.get("file", "")) for g in groups.values())
        session.check_inputs(str(g["valid"]) for g in groups.values() if g.get("valid"))
    spaces = sorted({str(g.get("space", "ACEScg")) for g in groups.values()})
    if len(spaces) != 1 or spaces[0] == "camera":
        raise InputError(
            f"session {args.session!r}: processed frames are in colour space(s) {spaces}; a fit "
            f"needs one named linear RGB space (rerun `rig process --session {args.session} "
            "--force --space ACEScg`)"
        )
    calib = root / "calibration"
    lights = None
    radiometry = "absolute"
    if (calib / "lights.json").is_file():
        cal, lights_json = read_lights(calib / "lights.json")
        radiometry = str(lights_json.get("intensity_scale", "absolute"))
        irr = cal.irradiance if cal.irradiance is not None else np.ones((len(cal.found), 3))
        positions = None
        if cal.positions is not None and cal.reference is not None:
            positions = np.asarray(cal.positions, float)
        lights = {
            "directions": np.asarray(cal.directions, float),
            "irradiance": np.asarray(irr, float),
            "positions": positions,
            "reference": None if cal.reference is None else np.asarray(cal.reference, float),
            "found": np.asarray(cal.calibrated, bool),  # from highlights or the stage model
        }
    env_path = calib / "environment.exr"
    camera = None
    if (calib / "camera.json").is_file():
        camera, _ = read_camera(calib / "camera.json")
    normals: dict = {}
    first = calib / "normals.exr"
    entries, skipped = [], {}
    angles_seen: list[float] = []

    def skip(why: str) -> None:
        skipped[why] = skipped.get(why, 0) + 1

    for name in sorted(groups):
        g = groups[name]
        if g.get("board_view") is not None:
            skip("calibration board in view")
            continue
        angle = float(g.get("angle_deg") or 0.0)
        if angle not in angles_seen:
            angles_seen.append(angle)
        path = first if angle == angles_seen[0] else calib / f"normals-a{angle:g}.exr"
        if not path.is_file():
            skip(f"no normal map for {angle:g} deg")
            continue
        normals[angle] = str(path)
        pattern = g.get("lights")
        env_on = bool(g.get("environment"))
        if env_on and pattern in (None, "off", "environment"):
            if not env_path.is_file():
                skip("environment frame without calibration/environment.exr")
                continue
            entries.append({"file": g["file"], "angle": angle, "kind": "environment",
                            "exposures_s": g.get("exposures_s")})  # fmt: skip
            continue
        if env_on:
            skip("LEDs and environment together")
            continue
        if lights is None:
            skip("LED frame without calibration/lights.json")
            continue
        found = lights["found"]
        idx = _led_indices(pattern, len(found))
        if not idx or any(k >= len(found) or not found[k] for k in idx):
            skip(f"light pattern {pattern!r} not calibrated")
            continue
        if lights["positions"] is not None and not np.all(np.isfinite(lights["positions"][idx])):
            skip(f"light pattern {pattern!r} without calibrated positions")
            continue
        entries.append({"file": g["file"], "angle": angle, "kind": "leds", "leds": idx,
                        "exposures_s": g.get("exposures_s"), "valid": g.get("valid")})  # fmt: skip
    if not entries:
        why = "; ".join(f"{n} x {w}" for w, n in skipped.items()) or "no groups"
        raise InputError(f"session {args.session!r}: no usable frame ({why})")
    views = None
    masks = {}
    for a, p in normals.items():
        nm = read_exr(p)
        masks[a] = fit_mask(np.linalg.norm(np.nan_to_num(nm), axis=2) >= 0.5)
    if camera is not None:
        views = {a: _pixel_views(camera, m) for a, m in masks.items()}
    # the same number of random pixels (--pixels) of every frame, drawn once per turntable angle
    keep, n_rows = {}, 0
    for a, m in masks.items():
        n_a = int(m.sum())
        if args.pixels is not None and args.pixels < n_a:
            rng = np.random.default_rng([args.seed, len(keep)])
            keep[a] = np.sort(rng.choice(n_a, size=args.pixels, replace=False))
    for e in entries:
        n_rows += len(keep[e["angle"]]) if e["angle"] in keep else int(masks[e["angle"]].sum())
    noise = _session_noise(root, entries)
    frames = SessionFrames(
        str(root), entries, normals, lights, str(env_path), views, args.env_height, keep, noise
    )
    frames.n_rows = n_rows
    n_masked = int(np.mean([int(masks[e["angle"]].sum()) for e in entries]))
    desc = {
        "source": f"session {args.session}",
        "radiometry": radiometry,
        "session": str(root),
        "frames_used": len(entries),
        "skipped": skipped,
        "angles_deg": sorted(normals),
        "perspective": camera is not None,
        "near_field_leds": bool(lights is not None and any(frames.near_field(a) for a in normals)),
        "row_weights": "inverse noise variance" if noise is not None else "uniform",
    }
    return FrameInput(frames, n_masked, desc, colour_space=canonical_space(spaces[0]))


def _session_noise(root: Path, entries: list[dict]) -> tuple[float, float, float] | None:
    """(gain DN/e-, read noise DN, DN of X = 1) for noise weights, when session.json records
    the sensor and the first raw frame its levels; None otherwise (rows weigh alike)."""
    try:
        info = json.loads((root / "session.json").read_text("utf-8"))
    except (OSError, ValueError):
        return None
    noise = noise_from_info(info)
    sensor = info.get("sensor") or {}
    if noise is None or any(e.get("exposures_s") is None for e in entries):
        return None
    scale = sensor.get("white_level"), sensor.get("black_level")
    if None in scale:
        return None
    return noise[0], noise[1], float(scale[0]) - float(np.max(scale[1]))


#: multi-frame input sources: name -> (is it requested?, reader)
FRAME_SOURCES: dict[str, tuple[Callable[[argparse.Namespace], bool], Callable]] = {
    "session": (lambda a: getattr(a, "session", None) is not None, frames_from_session),
    "video": (lambda a: getattr(a, "video", None) is not None, frames_from_video),
}


def _bar(desc: str, unit: str, total, args):
    return progress_bar(mode=getattr(args, "progress", "auto"), total=total, desc=desc, unit=unit,
                        leave=False)  # fmt: skip


__all__ = [
    "DEFAULT_FRAME_PIXELS",
    "FRAME_SOURCES",
    "SESSION_BRDF",
    "FrameInput",
    "SessionFrames",
    "SubsampledFrames",
    "fit_mask",
    "frame_noise_weights",
    "frame_validity",
    "frames_from_session",
    "frames_from_video",
]
