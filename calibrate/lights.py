"""Light-stage LEDs: directions from their highlights on a chrome ball, positions where the dome
radius (or a second ball) allows, and irradiance from a diffuse ball of known albedo.

Perspective throughout: the highlight pixel's ray hits the ball at P with normal n, and the LED
lies along the mirror reflection r = d - 2 (d . n) n of the ray direction d, from P. An LED at a
finite distance is seen from the object centre at a different direction than from the ball:
``positions`` (ray r from P intersected with the dome sphere, or triangulated from two balls)
give the direction and the 1/r^2 irradiance falloff at any other point.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from calibrate.sphere import SphereFit
from reconstruct.envmap import PointLights
from rig.errors import CalibrationError

#: Highlights narrower than this (weighted RMS radius, px) are refined on the diffuse ball.
MIN_SPREAD_PX = 0.5


def find_highlight(
    image: np.ndarray, sphere: SphereFit, *, level: float = 0.02, min_contrast: float = 5.0
) -> tuple[np.ndarray, float, float] | None:
    """Centroid (u, v) px of the brightest highlight inside the ball, its peak value and its
    spread (weighted RMS radius, px).

    The blob is the connected region around the peak above ``level`` x peak, grown by 2 px; the
    centroid is the first moment of (value - ball median) over it, which is exact for an
    anti-aliased (box-filtered) spot smaller than a pixel. Returns None when the peak is less
    than ``min_contrast`` x the median of the ball (no highlight: the LED is hidden).
    """
    img = np.asarray(image, float)
    lum = img[..., :3].mean(axis=2) if img.ndim == 3 else img
    rows, cols = sphere.pixels(margin_px=0.0)
    if rows.size == 0:
        raise CalibrationError("lights: the chrome ball covers no pixel")
    vals = lum[rows, cols]
    k = int(np.argmax(vals))
    peak = float(vals[k])
    bg = float(np.median(vals))
    if peak <= 0 or peak < min_contrast * max(bg, 1e-12) or peak - bg <= 0:
        return None
    r0, r1, c0, c1 = rows.min(), rows.max() + 1, cols.min(), cols.max() + 1
    win = np.zeros((r1 - r0, c1 - c0))
    inside = np.zeros(win.shape, bool)
    win[rows - r0, cols - c0] = vals - bg
    inside[rows - r0, cols - c0] = True
    mask = (win > level * (peak - bg)).astype(np.uint8)
    _, lab = cv2.connectedComponents(mask, connectivity=8)
    sel = (lab == lab[rows[k] - r0, cols[k] - c0]).astype(np.uint8)
    sel = cv2.dilate(sel, np.ones((5, 5), np.uint8)).astype(bool) & inside
    rr, cc = np.nonzero(sel)
    ww = np.clip(win[rr, cc], 0, None)
    mc, mr = (cc * ww).sum() / ww.sum(), (rr * ww).sum() / ww.sum()
    spread = float(np.sqrt((((cc - mc) ** 2 + (rr - mr) ** 2) * ww).sum() / ww.sum()))
    return np.array([mc + c0, mr + r0]), peak, spread


def highlight_to_ray(sphere: SphereFit, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World point on the ball (3,) and unit direction (3,) toward the light reflected at pixel
    uv (2,). Orthographic fits give the direction only (point is the ball centre in px units)."""
    hit, n, v = sphere.intersect(np.asarray(uv, float).reshape(1, 2))
    if not hit[0]:
        raise CalibrationError(f"lights: highlight pixel {tuple(np.round(uv, 1))} is off the ball")
    n, v = n[0], v[0]
    r = 2 * (n @ v) * n - v
    r /= np.linalg.norm(r)
    if sphere.camera is None:
        return sphere.centre.copy(), r
    P = sphere.centre_world + sphere.radius * n
    return P, r


def intersect_dome(
    points: np.ndarray, directions: np.ndarray, radius: float, centre=(0.0, 0.0, 0.0)
) -> np.ndarray:
    """Where rays (N, 3) + s (N, 3) leave the sphere |X - centre| = radius (metres)."""
    p = np.asarray(points, float) - np.asarray(centre, float)
    d = np.asarray(directions, float)
    b = np.sum(p * d, axis=-1)
    disc = b * b - (np.sum(p * p, axis=-1) - radius**2)
    if np.any(disc < 0):
        raise CalibrationError(f"lights: a reflected ray misses the {radius} m dome")
    s = -b + np.sqrt(disc)
    return np.asarray(centre, float) + p + s[..., None] * d


def triangulate(points: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """Least-squares closest point (3,) to rays points (M, 3) + s directions (M, 3), M >= 2."""
    A = np.zeros((3, 3))
    b = np.zeros(3)
    for p, d in zip(np.asarray(points, float), np.asarray(directions, float), strict=True):
        d = d / np.linalg.norm(d)
        Pm = np.eye(3) - np.outer(d, d)
        A += Pm
        b += Pm @ p
    return np.linalg.solve(A, b)


@dataclass(frozen=True, eq=False)
class LightCalibration:
    """Calibrated LEDs, K of them (world frame, metres).

    ``ball_directions`` (K, 3): unit directions from the chrome ball; ``positions`` (K, 3) or None;
    ``directions`` (K, 3) from ``reference`` (the object centre) — the ball's when no positions;
    ``irradiance`` (K, C) at ``reference`` in image units per unit albedo / pi (so a Lambertian
    surface of albedo a facing the LED reads a / pi x irradiance), or None; ``found`` (K,) bool:
    a highlight was seen; ``highlight_px`` (K, 2).
    """

    ball_directions: np.ndarray
    positions: np.ndarray | None
    directions: np.ndarray
    irradiance: np.ndarray | None
    reference: np.ndarray
    found: np.ndarray
    highlight_px: np.ndarray
    fit_residual: np.ndarray | None
    refined: np.ndarray | None = None

    def point_lights(self) -> PointLights:
        """The LEDs as distant lights at the reference point (missing irradiance -> 1)."""
        irr = self.irradiance if self.irradiance is not None else np.ones((len(self.found), 3))
        return PointLights(self.directions[self.found], irr[self.found])

    def advice(self) -> list[str]:
        out = []
        missing = np.flatnonzero(~self.found)
        if missing.size:
            out.append(
                f"no highlight for LED(s) {missing.tolist()} on the chrome ball: check that they "
                "light, or move the ball so they are not in its blind cone"
            )
        if self.irradiance is None:
            out.append("no diffuse ball: irradiance not calibrated (all LEDs assumed equal)")
        return out

    def to_dict(self) -> dict:
        def lst(a):
            return None if a is None else np.asarray(a).tolist()

        return {
            "ball_directions": lst(self.ball_directions),
            "positions_m": lst(self.positions),
            "directions": lst(self.directions),
            "irradiance": lst(self.irradiance),
            "reference_m": lst(self.reference),
            "found": lst(self.found),
            "highlight_px": lst(self.highlight_px),
            "fit_residual": lst(self.fit_residual),
            "refined_on_diffuse": lst(self.refined),
        }

    @classmethod
    def from_dict(cls, d: dict) -> LightCalibration:
        def arr(k, dtype=float):
            return None if d.get(k) is None else np.asarray(d[k], dtype=dtype)

        try:
            return cls(
                arr("ball_directions"),
                arr("positions_m"),
                arr("directions"),
                arr("irradiance"),
                arr("reference_m"),
                arr("found", bool),
                arr("highlight_px"),
                arr("fit_residual"),
                arr("refined_on_diffuse", bool),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise CalibrationError(f"lights: malformed calibration ({exc})") from exc


def diffuse_irradiance(
    image: np.ndarray,
    diffuse: SphereFit,
    albedo: float | Sequence[float],
    *,
    position: np.ndarray | None = None,
    direction: np.ndarray | None = None,
    min_cos: float = 0.2,
) -> tuple[np.ndarray, float]:
    """Irradiance (C,) at the diffuse ball's centre from one LED, and the relative RMS residual.

    Model: pixel = albedo / pi x E x max(0, n . l) x (|pos - c| / |pos - X|)^2 with l from each
    surface point X toward ``position`` (or the fixed ``direction`` for a distant light).
    """
    img = np.asarray(image, float)
    if img.ndim == 2:
        img = img[..., None]
    rows, cols = diffuse.pixels(margin_px=2.5)
    uv = np.column_stack([cols, rows]).astype(float)
    hit, n, _ = diffuse.intersect(uv)
    c = diffuse.centre_world
    if position is not None:
        X = c + diffuse.radius * n
        to = np.asarray(position, float) - X
        dist = np.linalg.norm(to, axis=1)
        lp = to / dist[:, None]
        fall = (np.linalg.norm(np.asarray(position, float) - c) / dist) ** 2
    elif direction is not None:
        lp = np.broadcast_to(np.asarray(direction, float), n.shape)
        fall = np.ones(len(n))
    else:
        raise CalibrationError("lights: diffuse irradiance needs a light position or direction")
    s = np.clip(np.sum(n * lp, axis=1), 0, None) * fall
    use = hit & (np.sum(n * lp, axis=1) > min_cos)
    if use.sum() < 10:
        raise CalibrationError("lights: the LED lights too little of the diffuse ball to measure")
    a = np.broadcast_to(np.asarray(albedo, float), (img.shape[2],))
    y = img[rows[use], cols[use]]  # (M, C)
    x = s[use]
    E = (x @ y) / (x @ x) * np.pi / a
    pred = np.outer(x, E * a / np.pi)
    resid = float(np.sqrt(np.mean((y - pred) ** 2)) / max(np.sqrt(np.mean(y**2)), 1e-12))
    return E, resid


def refine_on_diffuse(
    image: np.ndarray,
    diffuse: SphereFit,
    position: np.ndarray,
    albedo: float | Sequence[float],
    *,
    min_cos: float = 0.1,
) -> tuple[np.ndarray, float]:
    """Direction (3,) from the diffuse ball's centre toward an LED, fitted to the ball's shading
    with the near-field model (distance fixed at the initial ``position``'s), and the irradiance
    at its centre (mean over channels). The shading of thousands of pixels pins the direction far
    better than a highlight centroid, which a sub-pixel LED reflection quantises to the pixel."""
    from scipy.optimize import least_squares

    img = np.asarray(image, float)
    lum = img.mean(axis=2) if img.ndim == 3 else img
    rows, cols = diffuse.pixels(margin_px=2.5)
    hit, n, _ = diffuse.intersect(np.column_stack([cols, rows]).astype(float))
    n = n[hit]
    y = lum[rows[hit], cols[hit]]
    c = diffuse.centre_world
    X = c + diffuse.radius * n
    u0 = np.asarray(position, float) - c
    rho = float(np.linalg.norm(u0))
    u0 /= rho
    a = float(np.mean(np.broadcast_to(np.asarray(albedo, float), (3,))))
    use = (n @ u0) > min_cos
    if use.sum() < 20:
        raise CalibrationError("lights: the LED lights too little of the diffuse ball to measure")
    n, X, y = n[use], X[use], y[use]
    t1 = np.cross(u0, [0.0, 1.0, 0.0] if abs(u0[1]) < 0.9 else [1.0, 0.0, 0.0])
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(u0, t1)

    def direction(p):
        u = u0 + p[0] * t1 + p[1] * t2
        return u / np.linalg.norm(u)

    def model(p):
        L = c + rho * direction(p)
        to = L - X
        d = np.linalg.norm(to, axis=1)
        return a / np.pi * p[2] * np.clip(np.sum(n * to, axis=1) / d, 0, None) * (rho / d) ** 2

    x0 = np.array([0.0, 0.0, 1.0])
    s0 = model(x0)
    x0[2] = float(y @ s0 / max(s0 @ s0, 1e-30))
    scale = max(float(np.median(np.abs(y))), 1e-30)
    sol = least_squares(lambda p: (model(p) - y) / scale, x0, x_scale=[0.01, 0.01, x0[2]])
    return direction(sol.x), float(sol.x[2])


def calibrate_lights(
    frames: Sequence[np.ndarray],
    chrome: SphereFit,
    *,
    diffuse: SphereFit | None = None,
    diffuse_albedo: float | Sequence[float] | None = None,
    dome_radius: float | None = None,
    dome_centre=(0.0, 0.0, 0.0),
    reference=(0.0, 0.0, 0.0),
    second_chrome: SphereFit | None = None,
    refine: bool | None = True,
) -> LightCalibration:
    """One frame per LED (K, each (H, W[, 3]) linear, that LED alone on) -> LightCalibration.

    Positions come from a second chrome ball (triangulation) if given, else from the dome radius
    (ray from the ball to the dome sphere), else none (directions from the ball are used as the
    reference directions: fine for LEDs far away compared with the ball-object distance).
    With a diffuse ball and ``refine``, each LED's direction from the diffuse ball is fitted to
    its shading (`refine_on_diffuse`) and the position moved onto that ray (dome or
    triangulation with the highlight's ray). ``refine`` None (auto) does so only for LEDs whose
    highlight is sharper than ``MIN_SPREAD_PX``: the centroid of a reflection narrower than a
    pixel is quantised by the pixels (up to half a pixel, ~1 deg on a 40 px ball), while a
    blurred one can be located better than the shading fit, which is limited by the diffuse
    ball's outline (~0.2 deg). Measured: on the simulated bench auto gives 0.05 deg and True
    0.18 deg, but on the ray-cast bench of the tests (larger LEDs, 0.6 px blur) auto gives
    0.85 deg and True 0.17 deg; True is the default because it meets the 0.5 deg bar on both.
    """
    K = len(frames)
    if K == 0:
        raise CalibrationError("lights: no light-stage frames")
    dirs = np.zeros((K, 3))
    pts = np.zeros((K, 3))
    px = np.full((K, 2), np.nan)
    found = np.zeros(K, bool)
    pos = np.full((K, 3), np.nan) if (dome_radius or second_chrome) else None
    spread = np.full(K, np.nan)
    for k, img in enumerate(frames):
        hl = find_highlight(img, chrome)
        if hl is None:
            continue
        px[k] = hl[0]
        spread[k] = hl[2]
        pts[k], dirs[k] = highlight_to_ray(chrome, hl[0])
        found[k] = True
        if second_chrome is not None:
            hl2 = find_highlight(img, second_chrome)
            if hl2 is not None:
                p2, d2 = highlight_to_ray(second_chrome, hl2[0])
                pos[k] = triangulate([pts[k], p2], [dirs[k], d2])
                continue
        if dome_radius is not None and pos is not None:
            pos[k] = intersect_dome(pts[k], dirs[k], dome_radius, dome_centre)
    if not found.any():
        raise CalibrationError(
            f"lights: no LED highlight found on the chrome ball in any of the {K} frames"
        )
    refined = np.zeros(K, bool)
    if refine is not False and diffuse is not None and diffuse_albedo is not None:
        dc = diffuse.centre_world
        todo = found if refine else found & (spread < MIN_SPREAD_PX)
        for k in np.flatnonzero(todo):
            start = pos[k] if pos is not None and np.all(np.isfinite(pos[k])) else pts[k] + dirs[k]
            for _ in range(3):
                try:
                    u, _ = refine_on_diffuse(frames[k], diffuse, start, diffuse_albedo)
                except CalibrationError:
                    break  # the LED barely lights the diffuse ball: keep the highlight's answer
                if dome_radius is not None:
                    new = intersect_dome(dc, u, dome_radius, dome_centre)
                else:  # closest point of the highlight's ray and the diffuse ball's ray
                    new = triangulate([pts[k], dc], [dirs[k], u])
                moved = np.linalg.norm(new - start)
                start = new
                refined[k] = True
                if moved < 1e-5:
                    break
            if refined[k]:
                if pos is None:
                    pos = np.full((K, 3), np.nan)
                pos[k] = start
    ref = np.asarray(reference, float)
    ref_dirs = dirs.copy()
    if pos is not None:
        known = found & np.all(np.isfinite(pos), axis=1)
        to = pos[known] - ref
        ref_dirs[known] = to / np.linalg.norm(to, axis=1, keepdims=True)
    irr = resid = None
    if diffuse is not None and diffuse_albedo is not None:
        C = np.asarray(frames[0]).shape[2] if np.asarray(frames[0]).ndim == 3 else 1
        irr = np.zeros((K, C))
        resid = np.full(K, np.nan)
        dc = diffuse.centre_world
        for k in np.flatnonzero(found):
            if pos is not None and np.all(np.isfinite(pos[k])):
                E, resid[k] = diffuse_irradiance(
                    frames[k], diffuse, diffuse_albedo, position=pos[k]
                )
                irr[k] = E * (np.linalg.norm(pos[k] - dc) / np.linalg.norm(pos[k] - ref)) ** 2
            else:
                E, resid[k] = diffuse_irradiance(
                    frames[k], diffuse, diffuse_albedo, direction=dirs[k]
                )
                irr[k] = E
    return LightCalibration(
        ball_directions=dirs,
        positions=pos,
        directions=ref_dirs,
        irradiance=irr,
        reference=ref,
        found=found,
        highlight_px=px,
        fit_residual=resid,
        refined=refined,
    )


def angular_error_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle (deg) between unit vectors a and b (..., 3)."""
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    # atan2 form: accurate for tiny angles
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, axis=-1)))


__all__ = [
    "LightCalibration",
    "angular_error_deg",
    "calibrate_lights",
    "diffuse_irradiance",
    "find_highlight",
    "highlight_to_ray",
    "intersect_dome",
    "refine_on_diffuse",
    "triangulate",
]
