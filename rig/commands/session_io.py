"""`rig session import DIR --session NAME` and `rig session export --session NAME --format
diligent --out DIR`: image sets people already have, in and out of sessions
(`capture.image_sets`; the layouts and conventions are in docs/formats.md)."""

from __future__ import annotations

import argparse
import sys

from rig.commands import sessions_dir
from rig.errors import ConfigError
from rig.pipeline.defaults import IMAGE_SET_LAYOUTS, LIGHT_FRAMES
from rig.progress import add_progress_option, progress_bar


def add_session_actions(ss: argparse._SubParsersAction) -> None:
    """Add ``import`` and ``export`` to the ``rig session`` parser's actions."""
    q = ss.add_parser(
        "import",
        help="build a session from an image set (DiLiGenT or a plain folder of images)",
        description="Build a session from a photometric-stereo image set: DiLiGenT (filenames.txt, "
        "light_directions.txt, light_intensities.txt, mask.png, optional Normal_gt.mat) or a plain "
        "folder (images, lights.txt: [file] x y z [I | R G B] per line, mask.*, optional "
        "normals.exr). Then `rig reconstruct --session NAME` and `rig report --session NAME`.",
    )
    q.add_argument("folder", metavar="DIR", help="the image set's folder")
    q.add_argument("--session", required=True, help="name of the new session")
    q.add_argument("--layout", default="auto", choices=IMAGE_SET_LAYOUTS,
                   help="auto: diligent when DIR has filenames.txt, else plain")  # fmt: skip
    q.add_argument("--response", default="auto",
                   help="camera response: auto (the file's tags, else the Lambertian data test), "
                        "linear, srgb, gamma:G, debevec:DIR or robertson:DIR (an exposure bracket: "
                        "8-bit images and exposures.txt with 'file seconds' lines)")  # fmt: skip
    q.add_argument("--space", help="linear RGB space of the images (default: linear-sRGB)")
    q.add_argument("--reference-albedo", metavar="A[:MASK]",
                   help="make the relative light intensities absolute: the object's median "
                        "diffuse albedo is A, or that of a diffuse target (pixels of image MASK)")  # fmt: skip
    q.add_argument("--shadow-fraction", type=float, default=0.05, metavar="F",
                   help="a sample below F of its pixel's third-brightest is in shadow and left "
                        "out of its frame (default 0.05; 0: no shadow mask)")  # fmt: skip
    q.add_argument(
        "--lights", metavar="FILE", help="plain layout: the lights file (default DIR/lights.txt)"
    )
    q.add_argument("--light-frame", default="diligent", choices=LIGHT_FRAMES,
                   help="plain layout: frame of the directions (diligent: x right, y up, z toward "
                        "the camera; opencv: x right, y down, z away)")  # fmt: skip
    q.add_argument("--sessions-dir", metavar="DIR",
                   help="folder holding the sessions (default: $RIG_SESSIONS_DIR or ./sessions)")  # fmt: skip
    add_progress_option(q)
    q.set_defaults(func=cmd_session_import)

    q = ss.add_parser("export", help="write a session's single-LED frames as a DiLiGenT folder")
    q.add_argument("--session", required=True, help="session name")
    q.add_argument("--format", default="diligent", choices=("diligent",), help="layout written")
    q.add_argument("--out", required=True, metavar="DIR", help="folder to create")
    q.add_argument("--images", default="exr", choices=("exr", "png16"),
                   help="exr: float32, lossless (default); png16: 16-bit PNG of value / peak")  # fmt: skip
    q.add_argument("--sessions-dir", metavar="DIR",
                   help="folder holding the sessions (default: $RIG_SESSIONS_DIR or ./sessions)")  # fmt: skip
    q.set_defaults(func=cmd_session_export)


def cmd_session_import(args: argparse.Namespace) -> int:
    from capture.image_sets import import_image_set, read_image_set

    image_set = read_image_set(args.folder, args.layout, lights_file=args.lights,
                               light_frame=args.light_frame)  # fmt: skip
    bar = progress_bar(mode=args.progress, total=len(image_set.files), desc="import", unit="frame",
                       leave=False)  # fmt: skip
    with bar:
        report = import_image_set(
            image_set, sessions_dir(args), args.session, response=args.response, space=args.space,
            progress=lambda done, total: bar.update(1), reference_albedo=args.reference_albedo,
            shadow_fraction=args.shadow_fraction,
        )  # fmt: skip
    for w in report.warnings:
        print(f"rig session import: warning: {w}", file=sys.stderr)
    print(
        f"imported {report.frames} images ({image_set.layout} layout) into session "
        f"{args.session} at {report.session}: response {report.response} ({report.response_how}), "
        f"colour space {report.space}, normals {report.normals}; masked per frame: "
        f"{report.clipped_pixels} clipped, {report.near_black_pixels} near-black and "
        f"{report.shadowed_pixels} shadowed object pixels in all; light intensities "
        f"{report.radiometry.get('scale', 'relative')} ({report.radiometry.get('how', '')}). Next: `rig reconstruct --session {args.session}` and "
        f"`rig report --session {args.session}`."
    )
    return 0


def cmd_session_export(args: argparse.Namespace) -> int:
    from capture.image_sets import export_diligent
    from capture.session import open_session

    if args.format != "diligent":  # the one layout written (argparse's choices say so too)
        raise ConfigError(f"session export: --format {args.format!r} is unknown; valid: diligent")
    with open_session(sessions_dir(args), args.session, readonly=True) as session:
        session.check_inputs(
            ["processed/index.json", "calibration/lights.json", "calibration/normals.exr"]
        )
        root = session.path
    report = export_diligent(root, args.out, image_format=args.images)
    for note in report.notes:
        print(f"rig session export: note: {note}", file=sys.stderr)
    left = "; ".join(f"{n} x {why}" for why, n in report.dropped.items())
    print(
        f"exported {report.images} frames of session {args.session} to {report.folder} "
        f"(DiLiGenT layout, {report.image_format} images)" + (f"; left out: {left}" if left else "")
    )
    return 0


__all__ = ["add_session_actions", "cmd_session_export", "cmd_session_import"]
