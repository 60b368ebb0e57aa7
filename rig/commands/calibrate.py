"""`rig calibrate camera|probe|lights|normals|turntable --session s1` (and `rig calibrate
--session s1`: every step the session's frames allow, in dependency order).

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

from rig.pipeline.defaults import CALIBRATION_STEPS
from rig.progress import add_progress_option


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "calibrate",
        help="calibrate camera, turntable, lights, light probe and normals from a session",
        description="Calibrate the camera, turntable, lights, light probe and normals of a session\n"
        "from its HDR images: one step, or every step the frames allow, in dependency order.\n\n"
        + (__doc__.split("\n\n", 1)[1] if __doc__ else ""),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "step", nargs="?", choices=CALIBRATION_STEPS, help="one step (default: all that apply)"
    )
    p.add_argument("--session", required=True, help="session name (a folder in --sessions-dir)")
    p.add_argument("--sessions-dir", metavar="DIR", help="default: $RIG_SESSIONS_DIR or ./sessions")
    p.add_argument("--config", help="bench rig.toml (LED positions, dome); default bench if absent")
    p.add_argument("--board", default="charuco", choices=("charuco", "chessboard"),
                   help="calibration board type (default charuco)")  # fmt: skip
    p.add_argument("--board-squares", default="11x8", help="squares COLSxROWS (default 11x8)")
    p.add_argument("--board-square-m", type=float, default=0.030,
                   help="board square side in metres (default 0.030)")  # fmt: skip
    p.add_argument("--board-marker-m", type=float, default=0.022,
                   help="ChArUco marker side in metres (default 0.022)")  # fmt: skip
    p.add_argument("--board-dictionary", default="DICT_5X5_100",
                   help="ArUco dictionary of the board's markers (default DICT_5X5_100)")  # fmt: skip
    p.add_argument("--chrome-radius-m", type=float, default=0.035, help="chrome ball radius")
    p.add_argument("--diffuse-radius-m", type=float, default=0.035, help="diffuse ball radius")
    p.add_argument("--diffuse-albedo", type=float, default=0.8, help="diffuse ball albedo")
    p.add_argument(
        "--chrome-ball",
        metavar="U,V,R",
        help="the chrome ball's circle in pixels, if it cannot be found from LED highlights",
    )
    p.add_argument("--env-height", type=int, default=64, help="environment map height (px)")
    p.add_argument(
        "--camera-cone-deg", type=float, default=0.0, help="drop the camera's reflection cone"
    )
    p.add_argument(
        "--normals", default="auto", choices=("auto", "sphere", "photometric"),
        help="normal estimator for the object (auto: sphere if its outline fits one)",
    )  # fmt: skip
    p.add_argument("--refine", action="store_true",
                   help="imported sets: refine the photometric-stereo normals and the light "
                        "intensities with a spatially varying material (shape and material "
                        "together)")  # fmt: skip
    p.add_argument("--materials", type=int, default=2,
                   help="materials of the refinement's model (default 2)")  # fmt: skip
    add_progress_option(p)
    p.set_defaults(func=cmd_calibrate)


def cmd_calibrate(args: argparse.Namespace) -> int:
    from rig.pipeline.calibration import calibrate_session

    return calibrate_session(args)


__all__ = ["register"]
