"""`rig sim imageset --out DIR`: a simulated photometric-stereo set in the DiLiGenT layout with
its ground truth (`sim.imageset.write_imageset`)."""

from __future__ import annotations

import argparse

from rig.errors import ConfigError
from rig.pipeline.defaults import IMAGESET_ENCODINGS, IMAGESET_INTENSITY_FILES, IMAGESET_SHAPES


def add_sim_imageset(ssub: argparse._SubParsersAction) -> None:
    """Add ``imageset`` to the ``rig sim`` parser's actions."""
    s = ssub.add_parser("imageset", help="write a simulated DiLiGenT-layout image set with truth/")
    s.add_argument("--out", required=True, metavar="DIR", help="folder to write (must not exist)")
    s.add_argument("--shape", default="crater", choices=IMAGESET_SHAPES,
                   help="sphere, or crater (non-convex: cast shadows) (default crater)")  # fmt: skip
    s.add_argument("--encoding", default="linear16", choices=IMAGESET_ENCODINGS,
                   help="bit depth and curve of the PNGs (default linear16)")  # fmt: skip
    s.add_argument("--size", default="96x96", metavar="WxH", help="image size (default 96x96)")
    s.add_argument("--lights", type=int, default=12, help="lights (default 12)")
    s.add_argument("--intensities", default="ones", choices=IMAGESET_INTENSITY_FILES,
                   help="what light_intensities.txt says (the truth is off by up to 20%%)")  # fmt: skip
    s.add_argument("--seed", type=int, default=0, help="texture, light-error and noise seed")
    s.set_defaults(func=cmd_sim_imageset)


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ConfigError(f"--size {text!r}: expected WxH in pixels, e.g. 96x96") from None
    if not (16 <= w <= 4096 and 16 <= h <= 4096):
        raise ConfigError(f"--size {text!r}: each side must lie in 16..4096 px")
    return w, h


def cmd_sim_imageset(args: argparse.Namespace) -> int:
    from sim.imageset import write_imageset

    w, h = _size(args.size)
    s = write_imageset(args.out, args.shape, encoding=args.encoding, width=w, height=h,
                       n_lights=args.lights, seed=args.seed, intensity_file=args.intensities)  # fmt: skip
    clipped = float((s.images[:, s.mask] >= 1.0).any(axis=2).mean())
    print(f"wrote {args.lights} {args.encoding} images of a {args.shape} ({w}x{h}) in the "
          f"DiLiGenT layout to {args.out} ({clipped:.2%} of object samples clipped, "
          f"{1 - s.lit[:, s.mask].mean():.1%} in cast or attached shadow); the truth is in "
          f"{args.out}/truth. Import it with: rig session import {args.out} --session NAME")  # fmt: skip
    return 0


__all__ = ["add_sim_imageset", "cmd_sim_imageset"]
