"""calibrate: camera, light probes to environment maps, light directions, normals, turntable axis.

Pure functions on arrays returning frozen reports; file I/O lives in `calibrate.io` and the CLI.
"""

from calibrate.camera import (
    BoardDetection,
    BoardSpec,
    CameraCalibration,
    CameraModel,
    board_pose,
    calibrate_camera,
    detect_board,
    detect_boards,
)
from calibrate.lights import (
    LightCalibration,
    angular_error_deg,
    calibrate_lights,
    diffuse_irradiance,
    find_highlight,
    highlight_to_ray,
    intersect_dome,
    refine_on_diffuse,
    triangulate,
)
from calibrate.normals import (
    METHODS,
    PhotometricStereo,
    near_light_vectors,
    normal_error_deg,
    photometric_stereo,
    photometric_stereo_near,
    points_from_normals,
    proxy_points,
    sphere_normal_map,
    view_map,
)
from calibrate.probe import (
    ProbeEnvironment,
    ProbeView,
    ball_to_world,
    environment_features,
    probe_to_environment,
)
from calibrate.probes import (
    Probes,
    locate_probes,
    object_and_diffuse_blobs,
    round_blobs,
    sphere_from_circle,
)
from calibrate.sphere import (
    SphereFit,
    find_sphere,
    find_spots,
    mirror_ball_from_highlights,
    mirror_points,
    sphere_from_truth,
)
from calibrate.turntable import TurntableCalibration, calibrate_turntable

__all__ = [
    "METHODS",
    "BoardDetection",
    "BoardSpec",
    "CameraCalibration",
    "CameraModel",
    "LightCalibration",
    "PhotometricStereo",
    "ProbeEnvironment",
    "ProbeView",
    "Probes",
    "SphereFit",
    "TurntableCalibration",
    "angular_error_deg",
    "ball_to_world",
    "board_pose",
    "calibrate_camera",
    "calibrate_lights",
    "calibrate_turntable",
    "detect_board",
    "detect_boards",
    "diffuse_irradiance",
    "environment_features",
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
