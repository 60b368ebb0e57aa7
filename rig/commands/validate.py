"""`rig validate --session S [--holdout K]`: leave-K-lights-out relighting error of a session's
fitted models beside Lambertian photometric stereo (the folds: `rig.pipeline.validate`)."""

from __future__ import annotations

import argparse

from rig.pipeline.defaults import (
    BASIS_NAMES,
    DEFAULT_BASIS,
    DEFAULT_CALIBRATION_BLOCK_PX,
    DEFAULT_FRAME_PIXELS,
    DEFAULT_MAX_FOLDS,
    VALIDATE_FILE,
)
from rig.progress import add_progress_option


def cmd_validate(args: argparse.Namespace) -> int:
    from rig.pipeline.validate import validate_session

    doc, path = validate_session(args)
    print(doc["what"] + ".")
    print(f"  lights: {doc['lights_mode']} (start: {doc['lights_start']}); normals: "
          f"{doc['normals_source']}")  # fmt: skip
    for m, r in doc["models"].items():
        print(f"  {m:20s} held-out relative RMSE median {r['median']:.2%}, max {r['max']:.2%} "
              f"over {len(r['frames'])} frames")  # fmt: skip
    print(f"Wrote {path}.")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "validate",
        help="leave-K-lights-out relighting error beside Lambertian photometric stereo",
        description="Fit on all lights but K, predict the K held-out lights' frames unscaled; "
        "per held-out frame, beside the Lambertian photometric-stereo baseline. Writes "
        f"<session>/{VALIDATE_FILE}.",
    )
    p.add_argument("--session", required=True, help="a processed, calibrated session")
    p.add_argument("--sessions-dir", metavar="DIR", help="folder of sessions")
    p.add_argument("--holdout", type=int, default=1, help="lights held out per fold (default 1)")
    p.add_argument("--max-folds", type=int, default=DEFAULT_MAX_FOLDS,
                   help=f"folds at most (default {DEFAULT_MAX_FOLDS}), spread over the lights")  # fmt: skip
    p.add_argument("--materials", type=int, default=1,
                   help="also validate materials:K with this K (default 1: only off and albedo)")  # fmt: skip
    p.add_argument("--basis", default=DEFAULT_BASIS, choices=BASIS_NAMES,
                   help=f"basis of the fitted materials (default {DEFAULT_BASIS})")  # fmt: skip
    p.add_argument("--pixels", type=int, default=DEFAULT_FRAME_PIXELS,
                   help=f"random object pixels per frame (default {DEFAULT_FRAME_PIXELS})")  # fmt: skip
    p.add_argument("--seed", type=int, default=0, help="pixel sampling seed (default 0)")
    p.add_argument("--env-height", type=int, default=64, help="environment height (default 64)")
    p.add_argument("--normals", default="auto", choices=("auto", "session", "ps", "refine"),
                   help="the models' normals in each fold: auto (the session's, unless they came "
                        "from photometric stereo of its frames: then recomputed from the fold's "
                        "training frames only, refined if the session's were), session, ps, "
                        "refine")  # fmt: skip
    p.add_argument("--lights", default="auto", choices=("auto", "given", "calibrate"),
                   help="the lights in each fold: given (lights.json as it is), calibrate (the "
                        "training lights from the training frames, each held-out light from "
                        "the calibration pixels of its own frame, scored on the other pixels), "
                        "auto (calibrate when the intensities are relative, e.g. an imported "
                        "set, and the frames are single distant lights; else given)")  # fmt: skip
    p.add_argument("--calibration-block", type=int, default=DEFAULT_CALIBRATION_BLOCK_PX,
                   metavar="PX",
                   help="side of the image blocks dealt as a checkerboard into calibration and "
                        "scoring pixels with --lights calibrate (default "
                        f"{DEFAULT_CALIBRATION_BLOCK_PX})")  # fmt: skip
    add_progress_option(p)
    p.set_defaults(func=cmd_validate)


__all__ = ["register"]
