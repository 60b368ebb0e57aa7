"""Light-stage LEDs: directions from their highlights on a chrome ball, positions where the dome
radius (or a second ball) allows, and irradiance from a diffuse ball of known albedo; LEDs whose
highlight the ball cannot show (behind the object: the highlight sits on the ball's rim) from the
stage's mechanical layout registered to the LEDs the ball does calibrate (`calibrate_stage`).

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
#: An LED whose highlight on the chrome ball would sit where the ball's normal is more than this
#: from the view is not calibrated from the highlight: the highlight is then within
#: R (1 - sin 65 deg) = 0.09 R of the outline (3.7 px on the default bench's 40 px ball), where
#: the outline's anti-aliasing and the rim's compression of the reflection bias its centroid; an
#: LED 160 deg from the view (theta_d = 80 deg) puts it at 80 deg, 0.6 px inside.
GRAZING_HIGHLIGHT_DEG = 65.0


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
    stage_model: np.ndarray | None = None
    registration: dict | None = None

    @property
    def calibrated(self) -> np.ndarray:
        """(K,) bool: the LED has a calibrated direction (from its highlight, ``found``, or from
        the registered stage model, ``stage_model``)."""
        if self.stage_model is None:
            return self.found
        return self.found | self.stage_model

    def point_lights(self) -> PointLights:
        """The LEDs as distant lights at the reference point (missing irradiance -> 1)."""
        irr = self.irradiance if self.irradiance is not None else np.ones((len(self.found), 3))
        use = self.calibrated
        return PointLights(self.directions[use], irr[use])

    def advice(self) -> list[str]:
        out = []
        missing = np.flatnonzero(~self.calibrated)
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
            "from_stage_model": lst(self.stage_model),
            "registration": self.registration,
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
                arr("from_stage_model", bool),
                d.get("registration"),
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
    An LED with a position that lights too little of the diffuse ball (behind it) gets the
    median radiant intensity of the measured LEDs over its r^2; its ``fit_residual`` is NaN.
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
        unseen = []
        for k in np.flatnonzero(found):
            placed = pos is not None and np.all(np.isfinite(pos[k]))
            try:
                if placed:
                    E, resid[k] = diffuse_irradiance(
                        frames[k], diffuse, diffuse_albedo, position=pos[k]
                    )
                    irr[k] = E * (np.linalg.norm(pos[k] - dc) / np.linalg.norm(pos[k] - ref)) ** 2
                else:
                    E, resid[k] = diffuse_irradiance(
                        frames[k], diffuse, diffuse_albedo, direction=dirs[k]
                    )
                    irr[k] = E
            except CalibrationError:
                if not placed:
                    raise
                unseen.append(k)  # an LED behind the diffuse ball lights only its rim
        if unseen:
            seen = np.setdiff1d(np.flatnonzero(found & np.all(np.isfinite(pos), axis=1)), unseen)
            if seen.size == 0:
                raise CalibrationError("lights: no LED lights enough of the diffuse ball")
            # alike LEDs: the median radiant intensity of those measured, over r^2
            intensity = np.median(irr[seen] * np.sum((pos[seen] - ref) ** 2, axis=1)[:, None], 0)
            for k in unseen:
                irr[k] = intensity / np.sum((pos[k] - ref) ** 2)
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


def highlight_angle_deg(chrome: SphereFit, positions: np.ndarray) -> np.ndarray:
    """(K,) angle (deg) between the chrome ball's normal at the highlight of an LED at each
    position (K, 3) m and the direction to the camera (0: the ball's centre, 90: its rim): the
    normal bisects the directions from the ball's centre to the LED and to the camera."""
    c = chrome.centre_world
    o = chrome._cam().centre
    to_cam = (o - c) / np.linalg.norm(o - c)
    to_led = np.asarray(positions, float).reshape(-1, 3) - c
    to_led /= np.linalg.norm(to_led, axis=1, keepdims=True)
    n = to_led + to_cam
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    return np.degrees(np.arccos(np.clip(n @ to_cam, -1.0, 1.0)))


@dataclass(frozen=True, eq=False)
class StageRegistration:
    """The rigid motion taking the stage's mechanical LED layout (the bench file) onto the LEDs
    calibrated from their highlights: ``position = rotation @ nominal + translation`` (m);
    ``residual_m`` (M,) the distance of each calibrated LED ``leds`` (M,) from its registered
    nominal position."""

    rotation: np.ndarray
    translation: np.ndarray
    leds: np.ndarray
    residual_m: np.ndarray

    def apply(self, nominal: np.ndarray) -> np.ndarray:
        return np.asarray(nominal, float) @ self.rotation.T + self.translation

    @property
    def rotation_deg(self) -> float:
        return float(np.degrees(np.arccos(np.clip((np.trace(self.rotation) - 1) / 2, -1, 1))))

    def to_dict(self) -> dict:
        return {
            "kind": "rigid (rotation + translation) of the bench file's LED positions",
            "rotation": self.rotation.tolist(),
            "translation_m": self.translation.tolist(),
            "rotation_deg": self.rotation_deg,
            "leds": self.leds.tolist(),
            "residual_m": self.residual_m.tolist(),
            "residual_rms_m": float(np.sqrt(np.mean(self.residual_m**2))),
            "residual_max_m": float(np.max(self.residual_m)),
        }


def register_stage(nominal: np.ndarray, measured: np.ndarray, leds=None) -> StageRegistration:
    """Least-squares rigid motion (Kabsch) from nominal (M, 3) onto measured (M, 3) positions
    (m), M >= 3 not on one line; ``leds`` (M,) their channel numbers (for the record)."""
    N = np.asarray(nominal, float).reshape(-1, 3)
    P = np.asarray(measured, float).reshape(-1, 3)
    if len(N) < 3 or len(N) != len(P) or not np.all(np.isfinite(P)):
        raise CalibrationError(
            f"lights: registering the stage layout needs >= 3 LEDs with calibrated positions, "
            f"got {int(np.all(np.isfinite(P), axis=1).sum())}"
        )
    cn, cp = N.mean(axis=0), P.mean(axis=0)
    U, sv, Vt = np.linalg.svd((P - cp).T @ (N - cn))
    if sv[1] < 1e-9 * max(sv[0], 1e-300):
        raise CalibrationError("lights: the calibrated LEDs lie on a line; cannot register")
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    t = cp - R @ cn
    res = np.linalg.norm(N @ R.T + t - P, axis=1)
    ids = np.arange(len(N)) if leds is None else np.asarray(leds, int)
    return StageRegistration(R, t, ids, res)


def calibrate_stage(
    frames: Sequence[np.ndarray],
    nominal: np.ndarray,
    chrome: SphereFit,
    *,
    diffuse: SphereFit | None = None,
    diffuse_albedo: float | Sequence[float] | None = None,
    dome_radius: float | None = None,
    reference=(0.0, 0.0, 0.0),
    max_highlight_deg: float = GRAZING_HIGHLIGHT_DEG,
    refine: bool | None = True,
) -> LightCalibration:
    """One frame per LED (K) and the stage's mechanical LED positions (K, 3) m -> the
    LightCalibration of every LED, as a light stage is calibrated.

    LEDs whose highlight on the chrome ball lies within ``max_highlight_deg`` of the view
    (`highlight_angle_deg` of the nominal position) are calibrated from it (`calibrate_lights`);
    the layout is registered to them (`register_stage`, a rigid fit; needs positions, so a dome
    radius or a diffuse ball) and the other LEDs (behind the object, whose highlights sit on the
    ball's rim) take their registered mechanical positions, marked ``stage_model``. Their
    irradiance is the highlight LEDs' median radiant intensity (E r^2 at the reference) over
    their r^2; the diffuse ball, where it sees such an LED, measures it as a check
    (``registration["diffuse_check"]``: measured / model per LED, NaN where unseen).
    """
    nominal = np.asarray(nominal, float).reshape(-1, 3)
    K = len(frames)
    if len(nominal) != K:
        raise CalibrationError(f"lights: {K} frames but {len(nominal)} nominal LED positions")
    angle = highlight_angle_deg(chrome, nominal)
    ball = np.flatnonzero(angle <= max_highlight_deg)
    staged = np.flatnonzero(angle > max_highlight_deg)
    if ball.size == 0:
        raise CalibrationError(
            f"lights: every LED's highlight is more than {max_highlight_deg:g} deg from the view "
            "on the chrome ball; none can be calibrated from it"
        )
    cal = calibrate_lights([frames[k] for k in ball], chrome, diffuse=diffuse,
                           diffuse_albedo=diffuse_albedo, dome_radius=dome_radius,
                           reference=reference, refine=refine)  # fmt: skip
    ref = np.asarray(reference, float)

    def grow(a, fill, dtype=float):
        if a is None:
            return None
        out = np.full((K, *np.shape(a)[1:]), fill, dtype=dtype)
        out[ball] = a
        return out

    pos = grow(cal.positions, np.nan)
    dirs = grow(cal.directions, 0.0)
    irr = grow(cal.irradiance, 0.0)
    stage = np.zeros(K, bool)
    record = None
    if staged.size:
        if pos is None:
            raise CalibrationError(
                f"lights: LED(s) {staged.tolist()} are behind the object (highlight more than "
                f"{max_highlight_deg:g} deg from the view); registering the stage layout needs "
                "calibrated positions (a dome radius)"
            )
        ok = ball[cal.found & np.all(np.isfinite(cal.positions), axis=1)]
        reg = register_stage(nominal[ok], pos[ok], ok)
        pos[staged] = reg.apply(nominal[staged])
        to = pos[staged] - ref
        dist = np.linalg.norm(to, axis=1)
        dirs[staged] = to / dist[:, None]
        stage[staged] = True
        check = np.full(len(staged), np.nan)
        if irr is not None:
            intensity = np.median(irr[ok] * np.sum((pos[ok] - ref) ** 2, axis=1)[:, None], axis=0)
            irr[staged] = intensity[None, :] / dist[:, None] ** 2
            if diffuse is not None and diffuse_albedo is not None:
                dc = diffuse.centre_world
                for i, k in enumerate(staged):
                    try:
                        E, _ = diffuse_irradiance(frames[k], diffuse, diffuse_albedo,
                                                  position=pos[k])  # fmt: skip
                    except CalibrationError:
                        continue  # the diffuse ball barely sees this LED
                    at_ref = E * (np.linalg.norm(pos[k] - dc) / dist[i]) ** 2
                    check[i] = float(np.mean(at_ref) / np.mean(irr[k]))
        record = {
            **reg.to_dict(),
            "from_stage_model": staged.tolist(),
            "highlight_angle_deg": angle.tolist(),
            "max_highlight_deg": max_highlight_deg,
            "irradiance": "median radiant intensity of the highlight LEDs / r^2",
            "irradiance_from_model": [
                int(k)
                for k in np.flatnonzero(
                    stage
                    | (grow(cal.found, False, bool) & ~np.isfinite(grow(cal.fit_residual, np.nan)))
                )
            ]
            if cal.fit_residual is not None
            else staged.tolist(),
            "diffuse_check": [None if not np.isfinite(c) else c for c in check],
        }
    return LightCalibration(
        ball_directions=grow(cal.ball_directions, 0.0),
        positions=pos,
        directions=dirs,
        irradiance=irr,
        reference=ref,
        found=grow(cal.found, False, bool),
        highlight_px=grow(cal.highlight_px, np.nan),
        fit_residual=grow(cal.fit_residual, np.nan),
        refined=grow(cal.refined, False, bool),
        stage_model=stage,
        registration=record,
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
    "GRAZING_HIGHLIGHT_DEG",
    "LightCalibration",
    "StageRegistration",
    "angular_error_deg",
    "calibrate_lights",
    "calibrate_stage",
    "diffuse_irradiance",
    "find_highlight",
    "highlight_angle_deg",
    "highlight_to_ray",
    "intersect_dome",
    "refine_on_diffuse",
    "register_stage",
    "triangulate",
]
