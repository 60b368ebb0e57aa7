"""calibrate: camera, light probes to environment maps, light directions, normals, turntable axis."""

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

__all__ = [
    "BoardDetection",
    "BoardSpec",
    "CameraCalibration",
    "CameraModel",
    "board_pose",
    "calibrate_camera",
    "detect_board",
    "detect_boards",
]
