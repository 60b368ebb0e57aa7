"""Spheres in images: find a ball's outline to sub-pixel accuracy and turn it into 3-D geometry.

A sphere seen by a perspective camera is bounded by a cone of rays tangent to it: every outline
ray u (unit, camera frame) satisfies ``a . u = cos(alpha)`` with ``a`` the direction of the
centre and ``sin(alpha) = R / D``. Writing ``m = a / cos(alpha)`` this is linear, ``u . m = 1``,
so the outline gives the centre direction and the half-angle in closed form (distortion handled
by undistorting the outline points first). The distance D = R / sin(alpha) needs the radius R in
metres; normals and mirror directions do not (they are scale invariant).

Outline: threshold + ``findContours`` + ``fitEllipse`` (NOTES.md) for a first guess, then each
edge is refined along radial profiles to the half-way crossing between the inside and outside
levels (sub-pixel, robust to the anti-aliased rim).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import cv2
import numpy as np

from calibrate.camera import CameraModel
from rig.errors import CalibrationError


@dataclass(frozen=True, eq=False)
class SphereFit:
    """A sphere located in an image.

    Perspective (``camera`` given): ``centre`` (3,) in the camera frame and ``radius`` in metres
    (in units of the radius, i.e. radius 1, when the true radius was not given).
    Orthographic (``camera`` None): ``centre`` = (u, v, 0) pixels, ``radius`` in pixels.
    ``edge_points`` (N, 2) px are the refined outline; ``edge_rms_px`` the fit residual.
    """

    centre: np.ndarray
    radius: float
    camera: CameraModel | None
    edge_points: np.ndarray
    edge_rms_px: float
    image_size: tuple[int, int]  # (width, height)

    @property
    def half_angle(self) -> float:
        """Half-angle (rad) of the tangent cone (perspective only)."""
        return float(np.arcsin(self.radius / np.linalg.norm(self.centre)))

    @property
    def centre_world(self) -> np.ndarray:
        cam = self._cam()
        return cam.R.T @ (self.centre - cam.t)

    def _cam(self) -> CameraModel:
        if self.camera is None:
            raise CalibrationError("sphere: this fit is orthographic; a camera is needed here")
        return self.camera

    def outline_radius_px(self) -> float:
        """Approximate radius of the outline in pixels."""
        if self.camera is None:
            return float(self.radius)
        return float(self.camera.K[0, 0] * np.tan(self.half_angle))

    def centre_px(self) -> np.ndarray:
        """Pixel (u, v) of the sphere centre's projection (not the outline's centre)."""
        if self.camera is None:
            return self.centre[:2].copy()
        return self.camera.project_camera(self.centre)

    def intersect(self, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Surface hits of the pixels uv (N, 2).

        Returns (hit (N,) bool, normals (N, 3) WORLD, toward-camera unit vectors (N, 3) WORLD).
        Orthographic: the world view is (0, 0, 1) for every pixel (DESIGN.md camera).
        """
        uv = np.asarray(uv, float).reshape(-1, 2)
        if self.camera is None:
            x = (uv[:, 0] - self.centre[0]) / self.radius
            y = -(uv[:, 1] - self.centre[1]) / self.radius
            rr = x * x + y * y
            hit = rr < 1.0
            n = np.stack([x, y, np.sqrt(np.clip(1 - rr, 0, None))], axis=1)
            v = np.broadcast_to([0.0, 0.0, 1.0], n.shape).copy()
            return hit, np.where(hit[:, None], n, 0.0), v
        cam = self.camera
        d = cam.rays_camera(uv)
        c = self.centre
        b = d @ c
        disc = b * b - (c @ c - self.radius**2)
        hit = disc > 0
        s = b - np.sqrt(np.clip(disc, 0, None))
        P = s[:, None] * d
        n = (P - c) / self.radius
        n = np.where(hit[:, None], n, 0.0)
        return hit, n @ cam.R, (-d) @ cam.R

    def pixels(self, margin_px: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """Integer pixel coordinates (rows, cols) whose centres lie inside the outline shrunk by
        ``margin_px``."""
        w, h = self.image_size
        cu, cv_ = self._outline_centre()
        r = self.outline_radius_px() * 1.2 + 2
        r0, r1 = max(0, int(cv_ - r)), min(h, int(cv_ + r) + 1)
        c0, c1 = max(0, int(cu - r)), min(w, int(cu + r) + 1)
        rows, cols = np.mgrid[r0:r1, c0:c1]
        rows, cols = rows.ravel(), cols.ravel()
        uv = np.column_stack([cols, rows]).astype(float)
        inside = self._inside(uv, margin_px)
        return rows[inside], cols[inside]

    def _outline_centre(self) -> tuple[float, float]:
        e = self.edge_points
        return float(e[:, 0].mean()), float(e[:, 1].mean())

    def _inside(self, uv: np.ndarray, margin_px: float) -> np.ndarray:
        if self.camera is None:
            return np.hypot(uv[:, 0] - self.centre[0], uv[:, 1] - self.centre[1]) < (
                self.radius - margin_px
            )
        d = self.camera.rays_camera(uv)
        a = self.centre / np.linalg.norm(self.centre)
        ang = np.arccos(np.clip(d @ a, -1, 1))
        return ang < self.half_angle - margin_px / self.camera.K[0, 0]


def _luminance(image: np.ndarray) -> np.ndarray:
    img = np.asarray(image, float)
    if img.ndim == 3:
        img = (
            img[..., :3] @ np.array([0.2126, 0.7152, 0.0722]) if img.shape[2] >= 3 else img[..., 0]
        )
    return img


def _candidate_mask(lum: np.ndarray, threshold: float | None) -> np.ndarray:
    if threshold is None:
        pos = lum[lum > 0]
        if pos.size == 0:
            return np.zeros(lum.shape, bool)
        top = np.percentile(pos, 99.5)
        g = (np.clip(lum / top, 0, 1) ** (1 / 2.2) * 255).astype(np.uint8)
        t, _ = cv2.threshold(g, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
        return g > t
    return lum > threshold


def find_sphere(
    image: np.ndarray,
    *,
    camera: CameraModel | None = None,
    radius_m: float | None = None,
    near_px: tuple[float, float] | None = None,
    roi: tuple[int, int, int, int] | None = None,
    threshold: float | None = None,
    saturation: float | None = None,
    name: str = "ball",
) -> SphereFit:
    """Locate a ball in an (H, W[, 3]) linear image.

    ``roi`` = (x0, y0, x1, y1) restricts the search; ``near_px`` picks the blob nearest that pixel
    (else the largest round blob). ``threshold`` on luminance (default: Otsu on a gamma view).
    ``saturation``: pixel level at which the sensor clipped; a ball saturated nearly everywhere is
    refused. ``camera`` None gives an orthographic fit (and a warning).
    Raises CalibrationError when no ball is found, it is clipped by the frame or ROI, or saturated.
    """
    lum = _luminance(image)
    h, w = lum.shape
    x0, y0, x1, y1 = roi if roi is not None else (0, 0, w, h)
    sub = lum[y0:y1, x0:x1]
    mask = _candidate_mask(sub, threshold).astype(np.uint8)
    mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8))
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    cands = []
    for c in contours:
        if len(c) < 12:
            continue
        area = cv2.contourArea(c)
        per = cv2.arcLength(c, True)
        if area < 50 or per <= 0:
            continue
        roundness = 4 * np.pi * area / per**2
        if roundness < 0.6:
            continue
        cands.append((c, area))
    if not cands:
        raise CalibrationError(
            f"{name}: no ball found in the image"
            + (f" region {roi}" if roi is not None else "")
            + "; check that it is in view and lit (or give its region)"
        )
    if near_px is not None:
        pt = np.array(near_px, float) - (x0, y0)

        def dist(ca):
            m = cv2.moments(ca[0])
            return np.hypot(m["m10"] / m["m00"] - pt[0], m["m01"] / m["m00"] - pt[1])

        contour = min(cands, key=dist)[0]
    else:
        contour = max(cands, key=lambda ca: ca[1])[0]
    pts = contour.reshape(-1, 2)
    bx0, by0 = pts.min(axis=0)
    bx1, by1 = pts.max(axis=0)
    if bx0 <= 0 or by0 <= 0 or bx1 >= sub.shape[1] - 1 or by1 >= sub.shape[0] - 1:
        raise CalibrationError(
            f"{name}: the ball is clipped by the {'region' if roi else 'frame'} edge "
            f"(outline spans x {bx0 + x0}..{bx1 + x0}, y {by0 + y0}..{by1 + y0} in a {w}x{h} "
            "image); move it fully into view"
        )
    (ex, ey), (ea, eb), _ = cv2.fitEllipse(pts.astype(np.float32))
    cx, cy, r0 = ex + x0, ey + y0, 0.25 * (ea + eb)
    if saturation is not None:
        inside = np.zeros((h, w), np.uint8)
        cv2.circle(inside, (round(cx), round(cy)), max(1, int(r0 * 0.9)), 1, -1)
        vals = np.asarray(image, float)
        vals = vals.max(axis=2) if vals.ndim == 3 else vals
        frac = float(np.mean(vals[inside > 0] >= saturation))
        if frac > 0.9:
            raise CalibrationError(
                f"{name}: {100 * frac:.0f}% of the ball is saturated; use a shorter exposure or "
                "HDR (bracketed) frames"
            )
    edge = _refine_edge(lum, cx, cy, r0)
    if len(edge) < 12:
        raise CalibrationError(f"{name}: the ball's outline has too little contrast to fit")
    if camera is None:
        warnings.warn(
            f"{name}: no calibrated camera; using the orthographic approximation (errors of a "
            "degree or more, tens of degrees near the rim off axis). Calibrate the camera first.",
            UserWarning,
            stacklevel=2,
        )
        return _fit_circle(edge, (w, h))
    return _fit_cone(edge, camera, radius_m, (w, h))


def _refine_edge(
    lum: np.ndarray, cx: float, cy: float, r0: float, max_slope: float = 0.1
) -> np.ndarray:
    """Sub-pixel outline points: half-way crossing along radial profiles around (cx, cy)."""
    # scipy.ndimage costs 0.3-0.7 s to import on a loaded machine, and calibrate.io reaches this
    # module (calibrate.lights), so `rig render` would pay it for nothing (issue 21)
    from scipy.ndimage import map_coordinates

    n_ang = int(np.clip(6 * r0, 90, 1440))
    ang = np.linspace(0, 2 * np.pi, n_ang, endpoint=False)
    span = max(4.0, 0.08 * r0)
    s = np.arange(-span, span + 1e-9, 0.1)
    rad = r0 + s
    xs = cx + np.cos(ang)[:, None] * rad[None]
    ys = cy + np.sin(ang)[:, None] * rad[None]
    prof = map_coordinates(lum, [ys, xs], order=1, mode="nearest")
    # the inside level is extrapolated linearly from 1.5-3 px inside the rim (limb darkening;
    # nearer the rim a lens blur of ~0.6 px already mixes in the background, farther in a
    # mirror ball's reflection is no longer the rim's). Worst of three positions, balls of
    # 27 px: centre / radius within 0.04 px sharp and 0.02 px blurred (mirror), 0.14 px
    # (Lambertian, limb-darkened); 1-2.5 px gave 0.26 px blurred, 2-4 px 0.06 px sharp mirror.
    inner = (s > -3.0) & (s < -1.5)
    outer = s > span - 2.0
    A = np.column_stack([np.ones(inner.sum()), s[inner]])
    coef, *_ = np.linalg.lstsq(A, prof[:, inner].T, rcond=None)  # (2, n_ang)
    lin = coef[0][:, None] + coef[1][:, None] * s[None, :]
    lout = np.median(prof[:, outer], axis=1)
    contrast = lin[:, np.searchsorted(s, 0.0)] - lout
    level0 = np.maximum(lin[:, np.searchsorted(s, 0.0)], 1e-30)
    # a steep inside profile (limb darkening under frontal light) biases the crossing: keep the
    # profiles whose inside level is nearly flat when there are enough of them
    flat = np.abs(coef[1]) / level0 < max_slope
    ok = contrast > 0.25 * np.median(np.abs(contrast))
    if (ok & flat).sum() >= max(24, 0.25 * ok.sum()):
        ok &= flat
    half = 0.5 * (lin + lout[:, None])
    pts = []
    for k in np.flatnonzero(ok):
        above = prof[k] > half[k]
        # last sample above the half level followed by one below: the outermost crossing
        idx = np.flatnonzero(above[:-1] & ~above[1:])
        if idx.size == 0:
            continue
        i = idx[-1]
        d0 = prof[k, i] - half[k, i]
        d1 = prof[k, i + 1] - half[k, i + 1]
        f = d0 / (d0 - d1)
        r = rad[i] + f * (rad[i + 1] - rad[i])
        pts.append((cx + np.cos(ang[k]) * r, cy + np.sin(ang[k]) * r))
    return np.asarray(pts, float).reshape(-1, 2)


def _fit_cone(edge, camera: CameraModel, radius_m, size) -> SphereFit:
    keep = np.ones(len(edge), bool)
    for _ in range(3):
        u = camera.rays_camera(edge[keep])
        m, *_ = np.linalg.lstsq(u, np.ones(len(u)), rcond=None)
        a = m / np.linalg.norm(m)
        alpha = float(np.arccos(1.0 / np.linalg.norm(m)))
        res = (np.arccos(np.clip(camera.rays_camera(edge) @ a, -1, 1)) - alpha) * camera.K[0, 0]
        mad = np.median(np.abs(res[keep] - np.median(res[keep]))) + 1e-6
        new = np.abs(res) < max(5 * 1.4826 * mad, 0.05)
        if np.array_equal(new, keep) or new.sum() < 12:
            break
        keep = new
    R = 1.0 if radius_m is None else float(radius_m)
    D = R / np.sin(alpha)
    return SphereFit(
        centre=a * D,
        radius=R,
        camera=camera,
        edge_points=edge[keep],
        edge_rms_px=float(np.sqrt(np.mean(res[keep] ** 2))),
        image_size=size,
    )


def _fit_circle(edge, size) -> SphereFit:
    x, y = edge[:, 0], edge[:, 1]
    A = np.column_stack([x, y, np.ones_like(x)])
    sol, *_ = np.linalg.lstsq(A, x * x + y * y, rcond=None)
    cx, cy = sol[0] / 2, sol[1] / 2
    r = float(np.sqrt(sol[2] + cx * cx + cy * cy))
    res = np.hypot(x - cx, y - cy) - r
    return SphereFit(
        centre=np.array([cx, cy, 0.0]),
        radius=r,
        camera=None,
        edge_points=edge,
        edge_rms_px=float(np.sqrt(np.mean(res**2))),
        image_size=size,
    )


def mirror_points(centre: np.ndarray, radius: float, lights: np.ndarray) -> np.ndarray:
    """Points (K, 3) on a mirror ball (centre (3,), radius; camera frame, camera at the origin)
    that reflect the points ``lights`` (K, 3) into the camera (fixed-point iteration of
    n = normalize(normalize(L - P) + normalize(-P)))."""
    c = np.asarray(centre, float)
    L = np.asarray(lights, float).reshape(-1, 3)

    def unit(v):
        return v / np.linalg.norm(v, axis=-1, keepdims=True)

    n = unit(unit(L - c) + unit(-c))
    for _ in range(12):
        P = c + radius * n
        n = unit(unit(L - P) + unit(-P))
    return c + radius * n


def find_spots(
    image: np.ndarray, *, size: int = 7, min_ratio: float = 0.05, exclude: np.ndarray | None = None
) -> np.ndarray:
    """Small isolated bright spots (highlights of point lights on a mirror ball): centroids
    (N, 2) px of the connected regions of a white top-hat (size x size) above ``min_ratio`` of
    its maximum, ignoring ``exclude`` (H, W) bool (e.g. the diffuse ball and the object)."""
    lum = _luminance(image).astype(np.float32)
    th = cv2.morphologyEx(lum, cv2.MORPH_TOPHAT, np.ones((size, size), np.uint8))
    if exclude is not None:
        th[exclude] = 0
    top = float(th.max())
    if top <= 0:
        return np.zeros((0, 2))
    mask = (th > min_ratio * top).astype(np.uint8)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    out = []
    for i in range(1, n):
        if stats[i, cv2.CC_STAT_AREA] > size * size:
            continue  # not a spot
        rr, cc = np.nonzero(lab == i)
        w = th[rr, cc]
        out.append(((cc * w).sum() / w.sum(), (rr * w).sum() / w.sum()))
    return np.asarray(out, float).reshape(-1, 2)


def mirror_ball_from_highlights(
    highlights_px: np.ndarray,
    light_positions_world: np.ndarray,
    camera: CameraModel,
    radius_m: float,
    *,
    initial_centre_world: np.ndarray | None = None,
) -> SphereFit:
    """Locate a mirror ball of known radius from the pixels (K, 2) where it reflects K point
    lights of known (nominal) world positions (K, 3): least squares on the reprojected highlight
    positions over the ball centre. For a chrome ball whose outline is invisible (its rim reflects
    what lies right behind it, the same as the background next to it). The ``edge_rms_px`` of the
    result is the highlight reprojection RMS."""
    from scipy.optimize import least_squares

    q = np.asarray(highlights_px, float).reshape(-1, 2)
    L = np.asarray(light_positions_world, float).reshape(-1, 3) @ camera.R.T + camera.t
    if len(q) < 3:
        raise CalibrationError(
            f"chrome ball: {len(q)} LED highlights found; at least 3 are needed to locate it"
        )
    if initial_centre_world is not None:
        c0 = camera.R @ np.asarray(initial_centre_world, float) + camera.t
    else:
        ray = camera.rays_camera(q.mean(axis=0))
        c0 = ray * float(np.linalg.norm(camera.t))

    def resid(c):
        return (camera.project_camera(mirror_points(c, radius_m, L)) - q).ravel()

    sol = least_squares(resid, c0, x_scale=0.01)
    r = resid(sol.x).reshape(-1, 2)
    fit = sphere_from_truth(camera.R.T @ (sol.x - camera.t), radius_m, camera)
    return SphereFit(
        fit.centre,
        fit.radius,
        camera,
        fit.edge_points,
        float(np.sqrt(np.mean(np.sum(r**2, axis=1)))),
        fit.image_size,
    )


def sphere_from_truth(centre_world: np.ndarray, radius_m: float, camera: CameraModel) -> SphereFit:
    """A SphereFit from known geometry (tests, or a bench with a measured ball position)."""
    c = camera.R @ np.asarray(centre_world, float) + camera.t
    fit = SphereFit(c, float(radius_m), camera, np.zeros((0, 2)), 0.0, camera.image_size)
    # outline points on the tangent cone, for `pixels()`
    a = c / np.linalg.norm(c)
    alpha = fit.half_angle
    t1 = np.cross(a, [0.0, 1.0, 0.0] if abs(a[1]) < 0.9 else [1.0, 0.0, 0.0])
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(a, t1)
    phi = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    rays = np.cos(alpha) * a + np.sin(alpha) * (
        np.cos(phi)[:, None] * t1 + np.sin(phi)[:, None] * t2
    )
    return SphereFit(c, float(radius_m), camera, camera.project_camera(rays), 0.0, fit.image_size)


__all__ = [
    "SphereFit",
    "find_sphere",
    "find_spots",
    "mirror_ball_from_highlights",
    "mirror_points",
    "sphere_from_truth",
]
