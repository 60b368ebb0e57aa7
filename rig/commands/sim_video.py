"""`rig sim video --out DIR`: a clip of the simulated bench with a chrome ball in view, and the
files `rig reconstruct --video` needs beside it (`sim.video.write_bench_clip`)."""

from __future__ import annotations

import argparse

from rig.pipeline.defaults import VIDEO_ENCODINGS


def add_sim_video(ssub: argparse._SubParsersAction) -> None:
    """Add ``video`` to the ``rig sim`` parser's actions."""
    s = ssub.add_parser(
        "video",
        help="write a video of the simulated bench (object and chrome ball) to fit with --video",
    )
    s.add_argument("--out", required=True, metavar="DIR", help="folder to write")
    s.add_argument("--frames", type=int, default=6, help="frames (default 6)")
    s.add_argument("--scale", type=float, default=0.35,
                   help="fraction of the default camera's resolution (default 0.35)")  # fmt: skip
    s.add_argument("--environment", default="studio", help="synthetic environment (default studio)")
    s.add_argument("--turn-deg", type=float, default=60.0,
                   help="environment rotation per frame about +Y (default 60)")  # fmt: skip
    s.add_argument("--encoding", default="linear16", choices=list(VIDEO_ENCODINGS),
                   help="linear16: lossless 16-bit linear (.mkv); srgb8: 8-bit sRGB like a phone (.mp4)")  # fmt: skip
    s.set_defaults(func=cmd_sim_video)


def cmd_sim_video(args: argparse.Namespace) -> int:
    from sim.video import write_bench_clip

    clip = write_bench_clip(args.out, frames=args.frames, scale=args.scale,
                            environment=args.environment, turn_deg=args.turn_deg,
                            encoding=args.encoding)  # fmt: skip
    print(
        f"wrote {clip.video} ({args.frames} frames, {args.encoding}), {clip.normals.name}, "
        f"{clip.camera.name}, {clip.probes.name} and truth/ in {clip.folder}. Fit it with: "
        f"rig reconstruct --video {clip.video} --normals {clip.normals} --camera {clip.camera} "
        f"--probe {clip.probes} --out {clip.folder / 'brdf.npz'}"
    )
    return 0


__all__ = ["add_sim_video", "cmd_sim_video"]
