"""Capture: plans, the session store, raw decoding, HDR merging, colour and EXR I/O, image sets
and camera responses.

The names below are imported on first use (PEP 562), so that importing one submodule of
``capture`` does not import them all."""

from __future__ import annotations

import importlib

#: public name -> the module that defines it
_EXPORTS = {
    "SPACES": "capture.colour",
    "camera_to_rgb": "capture.colour",
    "camera_to_xyz_matrix": "capture.colour",
    "Bench": "capture.executor",
    "RunReport": "capture.executor",
    "open_capture_session": "capture.executor",
    "run_plan": "capture.executor",
    "read_exr": "capture.exr",
    "write_exr": "capture.exr",
    "WEIGHTINGS": "capture.hdr",
    "HdrImage": "capture.hdr",
    "NoiseModel": "capture.hdr",
    "merge_exposures": "capture.hdr",
    "export_diligent": "capture.image_sets",
    "import_image_set": "capture.image_sets",
    "read_image_set": "capture.image_sets",
    "read_image": "capture.images",
    "DryRun": "capture.plan",
    "Expose": "capture.plan",
    "Move": "capture.plan",
    "Plan": "capture.plan",
    "Request": "capture.plan",
    "SetLights": "capture.plan",
    "check_plan": "capture.plan",
    "dry_run": "capture.plan",
    "load_plan": "capture.plan",
    "parse_plan": "capture.plan",
    "pattern_channels": "capture.plan",
    "plan_from_toml": "capture.plan",
    "ProcessReport": "capture.process",
    "process_session": "capture.process",
    "DEMOSAIC": "capture.raw",
    "DngTags": "capture.raw",
    "LinearImage": "capture.raw",
    "mosaic_to_linear": "capture.raw",
    "read_dng_tags": "capture.raw",
    "read_raw": "capture.raw",
    "Response": "capture.response",
    "parse_response": "capture.response",
    "pixel_validity": "capture.response",
    "recover_response": "capture.response",
    "FrameRecord": "capture.session",
    "Session": "capture.session",
    "VerifyReport": "capture.session",
    "frames_by_group": "capture.session",
    "list_sessions": "capture.session",
    "open_session": "capture.session",
    "session_path": "capture.session",
}


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'capture' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_EXPORTS})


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
