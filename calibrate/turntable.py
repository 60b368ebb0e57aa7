"""Turntable axis and angle offset from board poses at several turntable angles, and the bench's
world frame that follows from them (DESIGN.md: +Y up along the axis, camera on +Z).

A board fixed to the turntable moves rigidly about the axis (unit a, point p, camera frame):
``R_k R_0^T = Rot(a, phi_k - phi_0)`` and ``t_k - p = Rot(a, phi_k - phi_0)(t_0 - p)``. The axis is
the mean rotation axis of the relative rotations, each angle its signed angle about it, and p the
least-squares solution of ``(I - Rot_k) p = t_k - Rot_k t_0`` (defined up to a shift along a).

World frame: Y = the axis pointing up in the image, origin = the axis point nearest the camera
centre shifted by ``origin_height`` along Y, Z = the horizontal direction toward the camera.
The angle offset is the yaw of the board's x axis about +Y, measured from world +X, minus the
commanded angle (circular mean over the views): a frame at commanded angle theta has the object
turned by theta + offset from the board-aligned object frame.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from rig.errors import CalibrationError

#: Residual (deg) above which the report suggests re-seating the board.
GOOD_RESIDUAL_DEG = 0.1


def _rot(axis: np.ndarray, angle: float) -> np.ndarray:
    R, _ = cv2.Rodrigues(np.asarray(axis, float) * angle)
    return R


def _wrap_deg(a):
    return (np.asarray(a, float) + 180.0) % 360.0 - 180.0


@dataclass(frozen=True, eq=False)
class TurntableCalibration:
    """Axis (unit, camera frame, pointing up), a point on it (m, camera frame), the measured
    turntable angles (deg, relative to the first view, right-handed about the axis), the
    direction sign and scale of the commanded angles, residuals (deg) per view, the world ->
    camera pose (R, t) of the bench and the angle offset (deg)."""

    axis: np.ndarray
    point: np.ndarray
    measured_deg: np.ndarray
    commanded_deg: np.ndarray
    scale: float
    residual_deg: np.ndarray
    offset_deg: float
    R_world_to_camera: np.ndarray
    t_world_to_camera: np.ndarray
    translation_residual_m: float

    def advice(self) -> list[str]:
        out = []
        if float(np.max(np.abs(self.residual_deg))) > GOOD_RESIDUAL_DEG:
            out.append(
                f"turntable angles disagree with the commanded ones by up to "
                f"{np.max(np.abs(self.residual_deg)):.2f} deg: check for slip or backlash, and "
                "that the board is fixed to the turntable"
            )
        if len(self.measured_deg) < 3:
            out.append("fewer than 3 turntable angles: add views for a reliable axis")
        return out

    def summary(self) -> dict:
        return {
            "axis_camera": self.axis.tolist(),
            "point_camera_m": self.point.tolist(),
            "scale": self.scale,
            "offset_deg": self.offset_deg,
            "residual_deg_max": float(np.max(np.abs(self.residual_deg))),
            "translation_residual_m": self.translation_residual_m,
        }


def calibrate_turntable(
    poses: Sequence[tuple[np.ndarray, np.ndarray]],
    commanded_deg: Sequence[float],
    *,
    origin_height: float = 0.0,
) -> TurntableCalibration:
    """Axis and offset from board -> camera poses (R (3, 3), t (3,) m) at commanded angles.

    Raises CalibrationError with fewer than 2 views or when the views do not turn.
    """
    if len(poses) != len(commanded_deg):
        raise CalibrationError(
            f"turntable: {len(poses)} board poses but {len(commanded_deg)} angles"
        )
    if len(poses) < 2:
        raise CalibrationError(
            f"turntable: {len(poses)} board view(s) on the turntable; at least 2 angles are "
            "needed (3 or more recommended)"
        )
    Rs = [np.asarray(R, float) for R, _ in poses]
    ts = [np.asarray(t, float).reshape(3) for _, t in poses]
    cmd = np.asarray(commanded_deg, float)
    # axis: rotation vectors of all relative rotations, aligned in sign, weighted by their angle
    acc = np.zeros(3)
    for i in range(len(Rs)):
        for j in range(i + 1, len(Rs)):
            rv, _ = cv2.Rodrigues(Rs[j] @ Rs[i].T)
            rv = rv.reshape(3)
            if np.linalg.norm(rv) < np.radians(1.0):
                continue
            if acc @ rv < 0:
                rv = -rv
            acc += rv
    if np.linalg.norm(acc) < 1e-9:
        raise CalibrationError(
            "turntable: the board does not turn between the views (all within 1 deg); use "
            "angles at least 20 deg apart"
        )
    a = acc / np.linalg.norm(acc)
    if a[1] > 0:  # OpenCV y points down: the upward axis has negative y
        a = -a
    # signed angles about a, relative to view 0
    phi = np.zeros(len(Rs))
    for k in range(1, len(Rs)):
        rv, _ = cv2.Rodrigues(Rs[k] @ Rs[0].T)
        rv = rv.reshape(3)
        ang = np.linalg.norm(rv)
        phi[k] = np.degrees(ang * np.sign(rv @ a)) if ang > 0 else 0.0
    # scale (+-1 x gear error) of the commanded angles; unwrap measured to follow commanded
    dc = cmd - cmd[0]
    for _ in range(2):
        s = np.sign(np.sum(dc * phi)) or 1.0
        phi = s * dc + _wrap_deg(phi - s * dc)
    scale = float(np.sum(dc * phi) / max(np.sum(dc * dc), 1e-12))
    residual = _wrap_deg(phi - scale * dc)
    # axis point
    A = []
    b = []
    for k in range(1, len(Rs)):
        Rk = _rot(a, np.radians(phi[k]))
        A.append(np.eye(3) - Rk)
        b.append(ts[k] - Rk @ ts[0])
    A = np.concatenate(A)
    b = np.concatenate(b)
    p, *_ = np.linalg.lstsq(A, b, rcond=None)
    tres = float(np.sqrt(np.mean((A @ p - b) ** 2)))
    p = p - (p @ a) * a  # nearest the camera centre (the origin of the camera frame)
    # world frame
    Y = a
    Z = -p / np.linalg.norm(p)
    X = np.cross(Y, Z)
    R_wc = np.column_stack([X, Y, Z])
    t_wc = p + origin_height * Y
    # offset: yaw of the board's x axis about +Y, from world +X
    yaw = []
    for R in Rs:
        bx = R_wc.T @ R[:, 0]
        yaw.append(np.degrees(np.arctan2(-bx[2], bx[0])))
    off = _wrap_deg(np.asarray(yaw) - scale * cmd)
    offset = float(np.degrees(np.angle(np.mean(np.exp(1j * np.radians(off))))))
    return TurntableCalibration(
        axis=a,
        point=p,
        measured_deg=phi,
        commanded_deg=cmd,
        scale=scale,
        residual_deg=residual,
        offset_deg=offset,
        R_world_to_camera=R_wc,
        t_world_to_camera=t_wc,
        translation_residual_m=tres,
    )


__all__ = ["TurntableCalibration", "calibrate_turntable"]
