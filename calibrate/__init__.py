"""calibrate: camera, light probes to environment maps, light directions, normals, turntable axis.

Pure functions on arrays returning frozen reports; file I/O lives in `calibrate.io` and the CLI.

The names below are imported on first use (PEP 562), so that importing one submodule of
``calibrate`` does not import them all."""

from __future__ import annotations

import importlib

#: public name -> the module that defines it
_EXPORTS = {
    "BoardDetection": "calibrate.camera",
    "BoardSpec": "calibrate.camera",
    "CameraCalibration": "calibrate.camera",
    "CameraModel": "calibrate.camera",
    "board_pose": "calibrate.camera",
    "calibrate_camera": "calibrate.camera",
    "detect_board": "calibrate.camera",
    "detect_boards": "calibrate.camera",
    "ball_from_mask": "calibrate.chrome_ortho",
    "directions_from_chrome": "calibrate.chrome_ortho",
    "LightCalibration": "calibrate.lights",
    "angular_error_deg": "calibrate.lights",
    "calibrate_lights": "calibrate.lights",
    "diffuse_irradiance": "calibrate.lights",
    "find_highlight": "calibrate.lights",
    "highlight_to_ray": "calibrate.lights",
    "intersect_dome": "calibrate.lights",
    "refine_on_diffuse": "calibrate.lights",
    "triangulate": "calibrate.lights",
    "METHODS": "calibrate.normals",
    "PhotometricStereo": "calibrate.normals",
    "near_light_vectors": "calibrate.normals",
    "normal_error_deg": "calibrate.normals",
    "photometric_stereo": "calibrate.normals",
    "photometric_stereo_near": "calibrate.normals",
    "points_from_normals": "calibrate.normals",
    "points_map": "calibrate.normals",
    "proxy_points": "calibrate.normals",
    "sphere_normal_map": "calibrate.normals",
    "view_map": "calibrate.normals",
    "CompactSource": "calibrate.probe",
    "CompactSources": "calibrate.probe",
    "DiffuseCheck": "calibrate.probe",
    "ProbeEnvironment": "calibrate.probe",
    "ProbeView": "calibrate.probe",
    "ball_to_world": "calibrate.probe",
    "check_with_diffuse": "calibrate.probe",
    "diffuse_ball_samples": "calibrate.probe",
    "environment_features": "calibrate.probe",
    "find_compact_sources": "calibrate.probe",
    "probe_to_environment": "calibrate.probe",
    "Probes": "calibrate.probes",
    "locate_probes": "calibrate.probes",
    "object_and_diffuse_blobs": "calibrate.probes",
    "round_blobs": "calibrate.probes",
    "sphere_from_circle": "calibrate.probes",
    "SphereFit": "calibrate.sphere",
    "find_sphere": "calibrate.sphere",
    "find_spots": "calibrate.sphere",
    "mirror_ball_from_highlights": "calibrate.sphere",
    "mirror_points": "calibrate.sphere",
    "sphere_from_truth": "calibrate.sphere",
    "TurntableCalibration": "calibrate.turntable",
    "calibrate_turntable": "calibrate.turntable",
}


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'calibrate' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_EXPORTS})


__all__ = [
    "METHODS",
    "BoardDetection",
    "BoardSpec",
    "CameraCalibration",
    "CameraModel",
    "CompactSource",
    "CompactSources",
    "DiffuseCheck",
    "LightCalibration",
    "PhotometricStereo",
    "ProbeEnvironment",
    "ProbeView",
    "Probes",
    "SphereFit",
    "TurntableCalibration",
    "angular_error_deg",
    "ball_from_mask",
    "ball_to_world",
    "board_pose",
    "calibrate_camera",
    "calibrate_lights",
    "calibrate_turntable",
    "check_with_diffuse",
    "detect_board",
    "detect_boards",
    "diffuse_ball_samples",
    "diffuse_irradiance",
    "directions_from_chrome",
    "environment_features",
    "find_compact_sources",
    "find_highlight",
    "find_sphere",
    "find_spots",
    "highlight_to_ray",
    "intersect_dome",
    "locate_probes",
    "mirror_ball_from_highlights",
    "mirror_points",
    "near_light_vectors",
    "normal_error_deg",
    "object_and_diffuse_blobs",
    "photometric_stereo",
    "photometric_stereo_near",
    "points_from_normals",
    "points_map",
    "probe_to_environment",
    "proxy_points",
    "refine_on_diffuse",
    "round_blobs",
    "sphere_from_circle",
    "sphere_from_truth",
    "sphere_normal_map",
    "triangulate",
    "view_map",
]
