"""Capture: plans, the session store, raw decoding, HDR merging, colour and EXR I/O, image sets
and camera responses."""

from capture.colour import SPACES, camera_to_rgb, camera_to_xyz_matrix
from capture.executor import Bench, RunReport, open_capture_session, run_plan
from capture.exr import read_exr, write_exr
from capture.hdr import WEIGHTINGS, HdrImage, NoiseModel, merge_exposures
from capture.image_sets import export_diligent, import_image_set, read_image_set
from capture.images import read_image
from capture.plan import (
    DryRun,
    Expose,
    Move,
    Plan,
    Request,
    SetLights,
    check_plan,
    dry_run,
    load_plan,
    parse_plan,
    pattern_channels,
    plan_from_toml,
)
from capture.process import ProcessReport, process_session
from capture.raw import DEMOSAIC, DngTags, LinearImage, mosaic_to_linear, read_dng_tags, read_raw
from capture.response import Response, parse_response, pixel_validity, recover_response
from capture.session import (
    FrameRecord,
    Session,
    VerifyReport,
    frames_by_group,
    list_sessions,
    open_session,
    session_path,
)

__all__ = [
    "DEMOSAIC",
    "SPACES",
    "WEIGHTINGS",
    "Bench",
    "DngTags",
    "DryRun",
    "Expose",
    "FrameRecord",
    "HdrImage",
    "LinearImage",
    "Move",
    "NoiseModel",
    "Plan",
    "ProcessReport",
    "Request",
    "Response",
    "RunReport",
    "Session",
    "SetLights",
    "VerifyReport",
    "camera_to_rgb",
    "camera_to_xyz_matrix",
    "check_plan",
    "dry_run",
    "export_diligent",
    "frames_by_group",
    "import_image_set",
    "list_sessions",
    "load_plan",
    "merge_exposures",
    "mosaic_to_linear",
    "open_capture_session",
    "open_session",
    "parse_plan",
    "parse_response",
    "pattern_channels",
    "pixel_validity",
    "plan_from_toml",
    "process_session",
    "read_dng_tags",
    "read_exr",
    "read_image",
    "read_image_set",
    "read_raw",
    "recover_response",
    "run_plan",
    "session_path",
    "write_exr",
]
