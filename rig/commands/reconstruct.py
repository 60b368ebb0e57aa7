"""`rig reconstruct`, `rig render`, `rig brdf export|plot`: the sparse BRDF fit at the command line.

The options are parsed here; the work is `rig.pipeline` (`fit.reconstruct`: one image, a
session or a video; `render.render_file`; `plots.plot_brdf`) and `rig.exporters.export`. The
pipeline is imported when a command runs, so that ``--help`` stays quick.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from reconstruct.bases import BASES, DEFAULT_BASIS
from reconstruct.colourspace import ALIASES, SPACES
from rig.errors import ConfigError
from rig.pipeline.defaults import (
    DEFAULT_BATCH_FRAMES,
    DEFAULT_ENV_HEIGHT,
    DEFAULT_FRAME_PIXELS,
    DEFAULT_MIN_NOVELTY,
    DEFAULT_PIXELS,
    DEFAULT_SPATIAL,
    DEFAULT_VIDEO_ENV_HEIGHT,
    FIT_MODES,
    SESSION_BRDF,
)
from rig.pipeline.sessions import DEFAULT_SESSIONS_DIR
from rig.progress import add_progress_option


def cmd_reconstruct(args: argparse.Namespace) -> int:
    from rig.pipeline.fit import reconstruct

    return reconstruct(args)


def cmd_render(args: argparse.Namespace) -> int:
    from rig.pipeline.render import render_file

    print(render_file(args))
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from rig.exporters.export import export_brdf

    return export_brdf(args)


def cmd_plot(args: argparse.Namespace) -> int:
    from rig.pipeline.inputs import load_any_brdf
    from rig.pipeline.plots import plot_brdf

    brdf = load_any_brdf(args.brdf)
    plot_brdf(brdf, args.out, title=Path(args.brdf).name, size=args.size)
    print(f"Plotted {args.brdf} to {args.out}.")
    return 0


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        v = 0
    if v < 1:
        raise argparse.ArgumentTypeError(f"{text!r} is not a positive integer")
    return v


def _env_height(text: str) -> int:
    v = _positive_int(text)
    if v < 2:
        raise argparse.ArgumentTypeError(f"{text!r}: the environment height must be >= 2")
    return v


def _fraction(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = -1.0
    if not 0.0 <= v <= 1.0:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number in [0, 1]")
    return v


def _spatial(text: str) -> str:
    from reconstruct.svbrdf import parse_spatial  # at parse time: numba is slow to import

    try:
        parse_spatial(text)
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def _mebibytes(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = 0.0
    if not v > 0:
        raise argparse.ArgumentTypeError(f"{text!r} is not a positive size in MiB")
    return v


def add_frame_arguments(p: argparse.ArgumentParser) -> None:
    """The multi-frame options of `rig reconstruct`; --out and --pixels as they are with them."""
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
    g.add_argument("--response",
                   help="camera response of an 8-bit video or image frames: srgb (default for "
                        "8 bits), linear, gamma:G, debevec:DIR or robertson:DIR")  # fmt: skip
    g.add_argument("--step", type=_positive_int, default=1, help="use every STEP-th video frame")
    g.add_argument("--max-frames", type=_positive_int, help="keep at most this many frames")
    g.add_argument("--novelty", type=_fraction, default=DEFAULT_MIN_NOVELTY,
                   help="keep a frame only if its lighting is this novel (0..1, default 0)")  # fmt: skip
    g.add_argument("--mode", default="auto", choices=FIT_MODES,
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
    g.add_argument("--spatial", default=DEFAULT_SPATIAL, type=_spatial,
                   help="spatially varying material: off, albedo (an albedo map + one material), "
                        "materials:K, or auto (chosen on held-out frames); default off")  # fmt: skip
    g.add_argument("--no-dask", action="store_true",
                   help="accumulate streamed normal equations in this process instead of on Dask")  # fmt: skip
    for action in p._actions:
        if action.dest == "out":  # optional with --session (a default place in the session)
            action.required = False
            action.help = (
                f"BRDF file to write (.npz); with --session default <session>/{SESSION_BRDF}"
            )
        elif action.dest == "pixels":  # per frame for multi-frame inputs, with its own default
            action.default = None
            action.help = (
                "random object pixels used in the fit (default with --image: all when that "
                "costs little, else as many as the budget allows, with the reason printed; per "
                f"frame with --session / --video, default {DEFAULT_FRAME_PIXELS})"
            )


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "reconstruct", help="fit a sparse BRDF to an image with known normals and lighting"
    )
    p.add_argument("--image", help="linear HDR image of the object (EXR, RGB)")
    p.add_argument("--normals", help="world-space normal map (EXR; length < 0.5 = background)")
    p.add_argument("--env", help="lat-long environment map that lit the image (EXR)")
    p.add_argument("--basis", default=DEFAULT_BASIS, choices=[*sorted(BASES), "auto"],
                   help=f"basis (default {DEFAULT_BASIS}); auto: for --session / --video the "
                   "multi-frame default chosen by how widely the frames observe theta_d, for "
                   "--image the single-image default")  # fmt: skip
    p.add_argument("--basis-param", action="append", metavar="KEY=VALUE",
                   help="basis parameter (repeatable), e.g. n_theta_h=32")  # fmt: skip
    p.add_argument("--lambda", dest="lam", default="auto",
                   help="auto (held-out pixels), a number, or a fraction like 0.001max")  # fmt: skip
    p.add_argument("--pixels", type=_positive_int, default=DEFAULT_PIXELS,
                   help="random object pixels used in the fit (default: all when that costs "
                   "little, else as many as the budget allows, with the reason printed)")  # fmt: skip
    p.add_argument("--env-height", type=_env_height, default=DEFAULT_ENV_HEIGHT,
                   help=f"environment resolution of the fit (default {DEFAULT_ENV_HEIGHT})")  # fmt: skip
    p.add_argument("--seed", type=int, default=0, help="pixel sampling seed (default 0)")
    p.add_argument("--float32", action="store_true", help="assemble A in float32")
    p.add_argument("--out", required=True, help="BRDF file to write (.npz)")
    p.add_argument("--space", choices=[*SPACES, *ALIASES], help="linear RGB space of the image "
                   "and the map (default: their rig:space attribute, else linear-sRGB)")  # fmt: skip
    add_progress_option(p)
    add_frame_arguments(p)  # --session / --video
    p.set_defaults(func=cmd_reconstruct)

    r = subparsers.add_parser("render", help="render a BRDF on a normal map under an environment")
    r.add_argument("--brdf", required=True, help="rig BRDF file (.npz) or MERL .binary")
    r.add_argument("--normals", required=True, help="world-space normal map (EXR)")
    r.add_argument("--env", required=True, help="lat-long environment map (EXR)")
    r.add_argument("--env-height", type=_env_height, default=DEFAULT_ENV_HEIGHT,
                   help=f"environment resolution (default {DEFAULT_ENV_HEIGHT})")  # fmt: skip
    r.add_argument("--out", required=True, help="image to write (EXR)")
    r.add_argument("--view", type=float, help="a spatially varying BRDF: the turntable angle "
                   "(deg) of the maps to use (default: the maps whose size is the normal map's)")  # fmt: skip
    r.add_argument("--camera", help="calibration/camera.json: perspective views from the "
                   "calibrated camera (default: the orthographic camera at +Z)")  # fmt: skip
    r.add_argument("--space", choices=[*SPACES, *ALIASES], help="linear RGB space of the "
                   "environment and the output (default: the map's rig:space, else linear-sRGB)")  # fmt: skip
    add_progress_option(r)
    r.set_defaults(func=cmd_render)

    b = subparsers.add_parser("brdf", help="BRDF files: export, plot")
    bs = b.add_subparsers(dest="brdf_command", metavar="ACTION", required=True)
    e = bs.add_parser("export", help="export a BRDF: principled fit (mtlx, gltf, usd, mitsuba, "
                      "pbrt) or tabulated (merl)")  # fmt: skip
    e.add_argument("brdf", help="rig BRDF file (.npz); or MERL .binary (principled formats)")
    e.add_argument("--format", default="merl",
                   help="mtlx (.mtlx), gltf (.glb/.gltf), usd (.usda), mitsuba (.xml), pbrt "
                   "(.pbrt) or merl (.binary; default)")  # fmt: skip
    e.add_argument("--out", required=True, help="file to write (suffix as the format says)")
    e.add_argument("--name", default="rig_material", help="material name in the file")
    e.add_argument("--calibration", metavar="DIR",
                   help="calibration folder of the session whose spatial maps the BRDF file "
                   "has (mitsuba, gltf: albedo texture; default <session>/calibration beside "
                   "<session>/reconstruct)")  # fmt: skip
    e.set_defaults(func=cmd_export)
    pl = bs.add_parser("plot", help="plot slices, lobes and rendered spheres of a BRDF")
    pl.add_argument("brdf", help="rig BRDF file (.npz) or MERL .binary")
    pl.add_argument("--out", required=True, help="image to write (.png)")
    pl.add_argument("--size", type=_positive_int, default=64, help="sphere size in pixels")
    pl.set_defaults(func=cmd_plot)


__all__ = ["register"]
