"""Multi-frame inputs of `rig reconstruct`: ``--session`` and ``--video`` (issue 6).

`install(parser, single_image_command)` is called by `rig.commands.reconstruct.register`: it adds
the multi-frame options to the ``reconstruct`` parser and routes a ``--session`` or ``--video``
request here, anything else to the single-image command. Each source is one function returning
a `FrameInput` (a lazy `FrameSource` plus a description); `fit_frames_and_save` then fits
(`reconstruct.multiframe.fit_frames`, on Dask when the normal equations are streamed), checks
plausibility, prints the same summary paragraph as a single-image fit plus which mode ran and
why, and saves the BRDF file (`reconstruct.brdffile.save_brdf`).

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
from types import SimpleNamespace

import numpy as np

from rig.commands import sessions_dir
from rig.errors import ConfigError, InputError

DEFAULT_SESSIONS_DIR = "sessions"
#: where ``rig reconstruct --session S`` writes the BRDF when no --out is given (in the session)
SESSION_BRDF = "reconstruct/brdf.npz"
DEFAULT_MIN_NOVELTY = 0.0
#: --pixels of a multi-frame input: random object pixels per frame (50 frames of the default
#: plan -> 100,000 rows for the 49 functions of the default basis)
DEFAULT_FRAME_PIXELS = 2000
DEFAULT_VIDEO_ENV_HEIGHT = 16


@dataclass(frozen=True, eq=False)
class FrameInput:
    """A multi-frame input: the frames (a `FrameSource` or a list of `Frame`), the number of
    object pixels per frame before subsampling, and a JSON-able description."""

    frames: object
    masked_pixels: int
    description: dict = field(default_factory=dict)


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
        from reconstruct.multiframe import Frame, get_frame

        f = get_frame(self.source, i)
        w = f.weight[self.keep] if isinstance(f.weight, np.ndarray) else f.weight
        views = None if f.views is None else f.views[self.keep]
        return Frame(
            f.pixels[self.keep], f.normals[self.keep], f.lighting, views, weight=w, name=f.name
        )


def _subsample(frames, n_pixels: int, pixels: int | None, seed: int):
    if pixels is None or pixels >= n_pixels:
        return frames
    keep = np.sort(np.random.default_rng(seed).choice(n_pixels, size=pixels, replace=False))
    return SubsampledFrames(frames, keep)


# ---------------------------------------------------------------------------------------------
# --video


def frames_from_video(args: argparse.Namespace) -> FrameInput:
    """--video V (a video file or a folder of EXR frames) + --normals N.exr + --probe SPEC."""
    from capture.exr import read_exr
    from capture.video import ProbeSpec, parse_probe, probe_video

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
        from calibrate.io import read_camera

        camera, _ = read_camera(args.camera)
    probe = parse_probe(args.probe, camera)
    probe.setdefault("radius_m", args.probe_radius)
    if camera is not None and probe["radius_m"] is None:
        raise ConfigError(
            "reconstruct: with --camera, give the ball's --probe-radius in metres or --probe "
            "calibration/probes.json"
        )
    spec = ProbeSpec(**probe, camera=camera, env_height=args.probe_env_height)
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
    """A lazy `FrameSource` over usable groups of a processed, calibrated session."""

    def __init__(self, root, entries, normals, lights, env_path, views, env_height=None, keep=None):
        self.root = root
        self.entries = entries  # {"file", "angle", "kind": "leds"|"environment", "leds": [...]}
        self.normal_files = normals  # angle -> normals EXR path
        self.lights = lights  # (directions (K, 3), irradiance (K, C)) or None
        self.env_path = env_path
        self.views = views  # angle -> (P, 3) world views, or None
        self.env_height = env_height
        self.keep = keep  # angle -> indices of the masked pixels fitted (--pixels), or None
        self._cache: dict = {}

    def __len__(self) -> int:
        return len(self.entries)

    def __getstate__(self):
        return {**self.__dict__, "_cache": {}}

    def _normals(self, angle):
        key = ("normals", angle)
        if key not in self._cache:
            from capture.exr import read_exr

            nm = read_exr(self.normal_files[angle]).astype(float)
            length = np.linalg.norm(np.nan_to_num(nm), axis=2)
            mask = length >= 0.5
            self._cache[key] = (mask, nm[mask] / length[mask][:, None])
        return self._cache[key]

    def _environment(self):
        if "env" not in self._cache:
            from rig.commands.reconstruct import read_environment

            self._cache["env"] = read_environment(self.env_path, self.env_height)
        return self._cache["env"]

    def load(self, i: int):
        from capture.exr import read_exr
        from reconstruct.envmap import PointLights
        from reconstruct.multiframe import Frame

        e = self.entries[i]
        mask, normals = self._normals(e["angle"])
        img = read_exr(Path(self.root) / e["file"])
        if img.shape[:2] != mask.shape:
            raise InputError(
                f"{e['file']}: image is {img.shape[1]}x{img.shape[0]}, its normal map "
                f"{mask.shape[1]}x{mask.shape[0]}; they must match"
            )
        if e["kind"] == "environment":
            lighting = self._environment()
        else:
            d, irr = self.lights
            lighting = PointLights(d[e["leds"]], irr[e["leds"]])
        views = None if self.views is None else self.views[e["angle"]]
        pixels = img[mask]
        keep = None if self.keep is None else self.keep.get(e["angle"])
        if keep is not None:
            pixels, normals = pixels[keep], normals[keep]
            views = None if views is None else views[keep]
        return Frame(pixels, normals, lighting, views=views, name=Path(e["file"]).stem)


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
    from calibrate.io import read_camera, read_lights
    from capture.session import open_session
    from capture.video import _pixel_views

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
    calib = root / "calibration"
    lights = None
    if (calib / "lights.json").is_file():
        cal, _ = read_lights(calib / "lights.json")
        irr = cal.irradiance if cal.irradiance is not None else np.ones((len(cal.found), 3))
        lights = (np.asarray(cal.directions, float), np.asarray(irr, float), cal.found)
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
            entries.append({"file": g["file"], "angle": angle, "kind": "environment"})
            continue
        if env_on:
            skip("LEDs and environment together")
            continue
        if lights is None:
            skip("LED frame without calibration/lights.json")
            continue
        idx = _led_indices(pattern, len(lights[2]))
        if not idx or any(k >= len(lights[2]) or not lights[2][k] for k in idx):
            skip(f"light pattern {pattern!r} not calibrated")
            continue
        entries.append({"file": g["file"], "angle": angle, "kind": "leds", "leds": idx})
    if not entries:
        why = "; ".join(f"{n} x {w}" for w, n in skipped.items()) or "no groups"
        raise InputError(f"session {args.session!r}: no usable frame ({why})")
    from capture.exr import read_exr

    views = None
    masks = {}
    for a, p in normals.items():
        nm = read_exr(p)
        masks[a] = np.linalg.norm(np.nan_to_num(nm), axis=2) >= 0.5
    if camera is not None:
        views = {a: _pixel_views(camera, m) for a, m in masks.items()}
    light_arrays = None if lights is None else (lights[0], lights[1])
    # the same number of random pixels (--pixels) of every frame, drawn once per turntable angle
    keep, n_rows = {}, 0
    for a, m in masks.items():
        n_a = int(m.sum())
        if args.pixels is not None and args.pixels < n_a:
            rng = np.random.default_rng([args.seed, len(keep)])
            keep[a] = np.sort(rng.choice(n_a, size=args.pixels, replace=False))
    for e in entries:
        n_rows += len(keep[e["angle"]]) if e["angle"] in keep else int(masks[e["angle"]].sum())
    frames = SessionFrames(
        str(root), entries, normals, light_arrays, str(env_path), views, args.env_height, keep
    )
    frames.n_rows = n_rows
    n_masked = int(np.mean([int(masks[e["angle"]].sum()) for e in entries]))
    desc = {
        "source": f"session {args.session}",
        "session": str(root),
        "frames_used": len(entries),
        "skipped": skipped,
        "angles_deg": sorted(normals),
        "perspective": camera is not None,
    }
    return FrameInput(frames, n_masked, desc)


#: multi-frame input sources: name -> (is it requested?, reader)
FRAME_SOURCES: dict[str, tuple[Callable[[argparse.Namespace], bool], Callable]] = {
    "session": (lambda a: getattr(a, "session", None) is not None, frames_from_session),
    "video": (lambda a: getattr(a, "video", None) is not None, frames_from_video),
}


# ---------------------------------------------------------------------------------------------
# the fit


def _bar(desc: str, unit: str, total, args):
    from rig.progress import progress_bar

    return progress_bar(mode=getattr(args, "progress", "auto"), total=total, desc=desc, unit=unit,
                        leave=False)  # fmt: skip


def fit_frames_and_save(inp: FrameInput, args: argparse.Namespace) -> int:
    """Fit every frame, check plausibility, print the summary and save the BRDF file."""
    from reconstruct.bases import make_basis
    from reconstruct.brdffile import save_brdf
    from reconstruct.fit import FittedBRDF
    from reconstruct.multiframe import count_rows, fit_frames, frames_basis, get_frame
    from reconstruct.plausibility import plausibility
    from rig.commands.reconstruct import _lambda_arg, _parse_basis_params, _summary

    frames = inp.frames
    if args.basis == "auto":
        if args.basis_param:
            raise ConfigError("--basis-param: not allowed with --basis auto (the rule sets them)")
        basis = frames_basis(frames)
    else:
        basis = make_basis(args.basis, **_parse_basis_params(args.basis_param))
    n = len(frames)
    C = get_frame(frames, 0).n_channels
    kw = {
        "lam": _lambda_arg(args.lam),
        "mode": args.mode,
        "memory_limit": None if args.memory_limit is None else int(args.memory_limit * 2**20),
        "dtype": np.float32 if args.float32 else np.float64,
        "batch_size": args.batch_frames,
    }
    from reconstruct.multiframe import choose_mode

    planned = choose_mode(count_rows(frames), basis.n_functions, C, dtype=kw["dtype"],
                          mode=args.mode, memory_limit=kw["memory_limit"], n_frames=n)  # fmt: skip
    use_dask = args.scheduler is not None or (planned.mode == "streamed" and not args.no_dask)
    bar = _bar("frames", "frame", n, args)
    last = [0]

    def progress(done: int, total: int) -> None:
        bar.update(done - last[0])
        last[0] = done

    try:
        if use_dask:
            from reconstruct.distributed import dask_client

            with dask_client(
                args.scheduler, n_workers=args.workers, dashboard=args.dashboard
            ) as client:
                result = fit_frames(frames, basis, client=client, progress=progress, **kw)
        else:
            result = fit_frames(frames, basis, progress=progress, **kw)
    finally:
        bar.close()
    fitted = result.brdf
    report = plausibility(fitted)
    settings = dict(fitted.settings, pixels_masked=inp.masked_pixels * n,
                    input=inp.description, seed=args.seed)  # fmt: skip
    diagnostics = dict(fitted.diagnostics, plausibility=report.summary())
    fitted = FittedBRDF(fitted.basis, fitted.coefficients, settings, diagnostics)
    out = save_brdf(args.out, fitted)
    meas = SimpleNamespace(description=inp.description)
    engine = "on Dask" if use_dask else "in this process"
    cv = (f"; lambda chosen on held-out {result.fold_by}s ({result.n_folds} folds)"
          if result.cv_error.size else "")  # fmt: skip
    head = _summary(fitted, report, meas, out)
    if result.cv_error.size:  # the single-image wording; here the folds may be whole frames
        head = head.replace("(auto, held-out pixels)", f"(auto, held-out {result.fold_by}s)")
    print(
        head + f" Multi-frame: {n} frames ({result.n_rows:,} rows), {result.choice.mode} mode "
        f"{engine} because {result.choice.reason}{cv}."
    )
    return 0


# ---------------------------------------------------------------------------------------------
# parser


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        v = 0
    if v < 1:
        raise argparse.ArgumentTypeError(f"{text!r} is not a positive integer")
    return v


def _fraction(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = -1.0
    if not 0.0 <= v <= 1.0:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number in [0, 1]")
    return v


def _mebibytes(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = 0.0
    if not v > 0:
        raise argparse.ArgumentTypeError(f"{text!r} is not a positive size in MiB")
    return v


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The multi-frame options of `rig reconstruct`."""
    from reconstruct.multiframe import DEFAULT_BATCH_FRAMES, MODES

    g = p.add_argument_group("multi-frame inputs")
    g.add_argument(
        "--session", help="fit every usable frame of this session (processed, calibrated)"
    )
    g.add_argument("--sessions-dir", metavar="DIR",
                   help=f"folder of sessions (default: $RIG_SESSIONS_DIR or ./{DEFAULT_SESSIONS_DIR})")  # fmt: skip
    g.add_argument("--video", help="video file or folder of EXR frames with a chrome ball in view")
    g.add_argument("--probe", default="auto",
                   help="the chrome ball in the video: auto, x0,y0,x1,y1 (region), u,v (pixel) "
                        "or calibration/probes.json (with --camera)")  # fmt: skip
    g.add_argument(
        "--probe-radius", type=float, help="chrome ball radius in metres (with --camera)"
    )
    g.add_argument("--probe-env-height", type=int, default=DEFAULT_VIDEO_ENV_HEIGHT,
                   help=f"environment read per frame: height (default {DEFAULT_VIDEO_ENV_HEIGHT})")  # fmt: skip
    g.add_argument("--camera", help="camera.json (calibrated camera: perspective probe and views)")
    g.add_argument("--step", type=_positive_int, default=1, help="use every STEP-th video frame")
    g.add_argument("--max-frames", type=_positive_int, help="keep at most this many frames")
    g.add_argument("--novelty", type=_fraction, default=DEFAULT_MIN_NOVELTY,
                   help="keep a frame only if its lighting is this novel (0..1, default 0)")  # fmt: skip
    g.add_argument("--mode", default="auto", choices=MODES,
                   help="stacked rows or streamed normal equations (default: auto, by size)")  # fmt: skip
    g.add_argument("--memory-limit", type=_mebibytes,
                   help="MiB the stacked system may take in auto mode (default: 1/4 of RAM, <= 2 GiB)")  # fmt: skip
    g.add_argument("--batch-frames", type=_positive_int, default=DEFAULT_BATCH_FRAMES,
                   help=f"frames per accumulation task (default {DEFAULT_BATCH_FRAMES})")  # fmt: skip
    g.add_argument(
        "--scheduler",
        help="a running Dask scheduler, tls://host:port with the Dask security configuration "
        "(tcp:// only on this machine; see docs/real-bench.md); default: a local cluster",
    )
    g.add_argument(
        "--dashboard",
        metavar="HOST:PORT",
        help="serve the local Dask cluster's dashboard there (default: no dashboard)",
    )
    g.add_argument(
        "--workers", type=_positive_int, help="local Dask workers (default: one per core)"
    )
    g.add_argument("--no-dask", action="store_true",
                   help="accumulate streamed normal equations in this process instead of on Dask")  # fmt: skip


def install(p: argparse.ArgumentParser, single_image: Callable[[argparse.Namespace], int]) -> None:
    """Add the multi-frame options to the ``reconstruct`` parser; ``--session`` / ``--video``
    run here, everything else goes to ``single_image`` (the single-image command)."""
    add_arguments(p)
    single_pixels = p.get_default("pixels")
    for action in p._actions:
        if action.dest == "out":  # optional with --session (a default place in the session)
            action.required = False
            action.help = (
                f"BRDF file to write (.npz); with --session default <session>/{SESSION_BRDF}"
            )
        elif action.dest == "pixels":  # per frame for multi-frame inputs, with its own default
            action.default = None
            action.help = (
                f"random object pixels used in the fit (default {single_pixels}; per frame with "
                f"--session / --video, default {DEFAULT_FRAME_PIXELS})"
            )

    def command(args: argparse.Namespace) -> int:
        chosen = [name for name, (wanted, _) in FRAME_SOURCES.items() if wanted(args)]
        if args.image is not None:
            chosen.insert(0, "image")
        if not chosen:
            raise ConfigError(
                "reconstruct: no input given; use --image with --normals and --env, "
                "--session NAME, or --video V with --normals and --probe"
            )
        if len(chosen) > 1:
            raise ConfigError(f"reconstruct: give one input source, not {', '.join(chosen)}")
        if args.out is None:
            if chosen != ["session"]:
                raise ConfigError(
                    f"reconstruct: --{chosen[0]} needs --out FILE.npz (the BRDF file to write); "
                    f"only --session has a default (<session>/{SESSION_BRDF})"
                )
            args.out = str(sessions_dir(args) / args.session / SESSION_BRDF)
        if args.pixels is None:
            args.pixels = single_pixels if chosen == ["image"] else DEFAULT_FRAME_PIXELS
        if chosen == ["image"]:
            return single_image(args)
        inp = FRAME_SOURCES[chosen[0]][1](args)
        return fit_frames_and_save(inp, args)

    p.set_defaults(func=command)


__all__ = [
    "FRAME_SOURCES",
    "FrameInput",
    "SessionFrames",
    "SubsampledFrames",
    "add_arguments",
    "fit_frames_and_save",
    "frames_from_session",
    "frames_from_video",
    "install",
]
