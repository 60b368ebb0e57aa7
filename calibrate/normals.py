"""Normal maps: exact per-pixel normals of a sphere from its fitted outline, and photometric
stereo from light-stage frames for other shapes (DESIGN.md normal-map format: world unit normals,
zero vectors outside the object).

Photometric stereo (Woodham 1980): a Lambertian pixel lit by light k reads
I_k = (a / pi) E_k max(0, n . l_k), i.e. I = S g with S_k = E_k l_k and g = (a / pi) n, solved per
pixel by least squares. Estimators by name in ``METHODS``:

- ``woodham``: every sample, no rejection (biased by shadows and highlights);
- ``robust``: drops samples below ``shadow_frac`` of the pixel's third-brightest (attached shadow,
  NOTES.md: 5% removes the bias; the third so a highlight does not set the level) and where the
  fit predicts shadow, and iteratively drops samples whose positive residual exceeds
  ``highlight_k`` robust standard deviations (specular highlights), keeping at least 3.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from calibrate.sphere import SphereFit
from rig.errors import CalibrationError, ConfigError


def sphere_normal_map(sphere: SphereFit, margin_px: float = 0.5) -> np.ndarray:
    """(H, W, 3) world normals of the ball's pixels (centres inside the outline less
    ``margin_px``); zero elsewhere. Exact for the perspective camera the fit was made with."""
    w, h = sphere.image_size
    out = np.zeros((h, w, 3))
    rows, cols = sphere.pixels(margin_px=margin_px)
    hit, n, _ = sphere.intersect(np.column_stack([cols, rows]).astype(float))
    out[rows[hit], cols[hit]] = n[hit]
    return out


def view_map(sphere_or_camera, shape: tuple[int, int]) -> np.ndarray:
    """(H, W, 3) world unit vectors from each pixel's surface point toward the camera (the
    per-pixel view directions a perspective fit needs)."""
    cam = getattr(sphere_or_camera, "camera", sphere_or_camera)
    h, w = shape
    if cam is None:
        return np.broadcast_to([0.0, 0.0, 1.0], (h, w, 3)).copy()
    rows, cols = np.mgrid[0:h, 0:w]
    uv = np.column_stack([cols.ravel(), rows.ravel()]).astype(float)
    return (-cam.rays_world(uv)).reshape(h, w, 3)


@dataclass(frozen=True, eq=False)
class PhotometricStereo:
    """Result: ``normals`` (H, W, 3) world (zero outside the mask), ``albedo`` (H, W, C) (so a
    pixel reads albedo / pi x E x cos), ``used`` (H, W) samples kept per pixel, ``residual``
    (H, W) relative RMS of the kept samples, ``mask`` (H, W) pixels solved (lit by >= 3 kept
    samples; the others have zero normals); ``points`` (P, 3) the world surface points of the
    input mask's pixels the near-field solve used (None for distant lights)."""

    normals: np.ndarray
    albedo: np.ndarray
    used: np.ndarray
    residual: np.ndarray
    mask: np.ndarray
    points: np.ndarray | None = None


def _solve(S: np.ndarray, I: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """Per-pixel weighted least squares: S (P, K, 3) or (K, 3), I (P, K), keep (P, K) -> (P, 3)."""
    w = keep.astype(float)
    if S.ndim == 2:
        M = np.einsum("pk,ki,kj->pij", w, S, S)
        b = np.einsum("pk,pk,ki->pi", w, I, S)
    else:
        M = np.einsum("pk,pki,pkj->pij", w, S, S)
        b = np.einsum("pk,pk,pki->pi", w, I, S)
    tr = np.trace(M, axis1=1, axis2=2)
    M += np.eye(3) * (1e-9 * tr + 1e-300)[:, None, None]
    g = np.linalg.solve(M, b[..., None])[..., 0]
    g[keep.sum(axis=1) < 3] = 0.0  # under-determined: no normal
    return g


def _woodham(S, I, valid=None, **_):
    keep = np.ones(I.shape, bool) if valid is None else valid.copy()
    return _solve(S, I, keep), keep


def _robust(S, I, *, valid=None, shadow_frac=0.05, highlight_k=2.5, iterations=6, **_):
    K = I.shape[1]
    valid = np.ones(I.shape, bool) if valid is None else valid
    Iv = np.where(valid, I, -np.inf)
    # reference level: the third brightest valid sample, so that a highlight does not set the
    # shadow threshold (NOTES.md: 5% of the pixel's Lambertian maximum)
    ref = np.sort(Iv, axis=1)[:, -min(3, K)][:, None]
    ref = np.where(np.isfinite(ref), ref, 0.0)
    base = valid & (I > shadow_frac * ref)
    keep = base.copy()
    if K >= 6:  # start without each pixel's brightest sample, the likeliest highlight
        keep[np.arange(len(I)), np.argmax(Iv, axis=1)] = False
    g = _solve(S, I, keep)
    for _ in range(iterations):
        pred = np.einsum("pki,pi->pk", S, g) if S.ndim == 3 else g @ S.T
        lit = pred > shadow_frac * ref  # attached shadow of the current fit
        res = I - pred
        sig = 1.4826 * np.median(np.abs(np.where(keep, res, np.nan)), axis=1, keepdims=True)
        sig = np.nan_to_num(sig, nan=0.0) + 1e-6 * ref
        new = base & lit & (res < highlight_k * sig)
        few = new.sum(axis=1) < 3
        new[few] = keep[few]
        if np.array_equal(new, keep):
            break
        keep = new
        g = _solve(S, I, keep)
    return g, keep


METHODS: dict[str, Callable] = {"robust": _robust, "woodham": _woodham}


def photometric_stereo(
    images: np.ndarray,
    lights: np.ndarray,
    mask: np.ndarray,
    *,
    method: str = "robust",
    valid: np.ndarray | None = None,
    **options,
) -> PhotometricStereo:
    """Normals and albedo from K frames lit one LED at a time.

    images (K, H, W) or (K, H, W, C) linear; lights: (K, 3) light vectors E_k l_k (direction
    times irradiance, the same for every pixel) or (K, P, 3) per masked pixel (near LEDs: see
    `near_light_vectors`); mask (H, W) bool; ``valid`` (K, H, W) bool: the samples usable in
    each frame (not clipped, near black or shadowed; None: all), the others are never used.
    ``method`` is a name in METHODS.
    """
    if method not in METHODS:
        raise ConfigError(
            f"photometric stereo: unknown method {method!r}; valid: {', '.join(sorted(METHODS))}"
        )
    imgs = np.asarray(images, float)
    if imgs.ndim == 3:
        imgs = imgs[..., None]
    K, H, W, C = imgs.shape
    mask = np.asarray(mask, bool)
    if mask.shape != (H, W):
        raise CalibrationError(f"photometric stereo: mask {mask.shape} does not match {(H, W)}")
    S = np.asarray(lights, float)
    if S.shape[0] != K:
        raise CalibrationError(f"photometric stereo: {K} frames but {S.shape[0]} light vectors")
    if K < 3:
        raise CalibrationError(f"photometric stereo: {K} lights; at least 3 are needed")
    P = int(mask.sum())
    if P == 0:
        raise CalibrationError("photometric stereo: the object mask is empty")
    if S.ndim == 3:
        S = S.transpose(1, 0, 2)  # (P, K, 3)
    Ic = imgs[:, mask, :].transpose(1, 0, 2)  # (P, K, C)
    I = Ic.mean(axis=2)
    if valid is not None:
        valid = np.asarray(valid, bool)
        if valid.shape != (K, H, W):
            raise CalibrationError(f"photometric stereo: valid {valid.shape} is not {(K, H, W)}")
        options["valid"] = valid[:, mask].T
    g, keep = METHODS[method](S, I, **options)
    norm = np.linalg.norm(g, axis=1)
    n = g / np.maximum(norm, 1e-30)[:, None]
    shade = np.einsum("pki,pi->pk", S, n) if S.ndim == 3 else n @ S.T
    shade = np.clip(shade, 0, None) * keep
    alb = np.einsum("pk,pkc->pc", shade, Ic) / np.maximum((shade**2).sum(axis=1), 1e-30)[:, None]
    pred = norm[:, None] * np.clip(
        np.einsum("pki,pi->pk", S, n) if S.ndim == 3 else n @ S.T, 0, None
    )
    rr = np.sqrt(np.sum(keep * (I - pred) ** 2, axis=1) / np.maximum(keep.sum(axis=1), 1))
    rr = rr / np.maximum(I.max(axis=1), 1e-30)
    solved = norm > 0
    n[~solved] = 0.0
    normals = np.zeros((H, W, 3))
    normals[mask] = n
    albedo = np.zeros((H, W, C))
    albedo[mask] = alb * np.pi
    used = np.zeros((H, W), int)
    used[mask] = keep.sum(axis=1)
    resid = np.zeros((H, W))
    resid[mask] = rr
    out_mask = np.zeros((H, W), bool)
    out_mask[mask] = solved
    return PhotometricStereo(normals, albedo, used, resid, out_mask)


def near_light_vectors(
    points: np.ndarray, positions: np.ndarray, irradiance_at_ref: np.ndarray, reference=(0, 0, 0)
) -> np.ndarray:
    """(K, P, 3) light vectors at surface points (P, 3) for LEDs at positions (K, 3) whose
    irradiance (K,) or (K, C) (mean over channels used) is known at ``reference``: the direction
    from each point and the inverse-square change of irradiance."""
    X = np.asarray(points, float)[None]
    L = np.asarray(positions, float)[:, None]
    E = np.asarray(irradiance_at_ref, float)
    E = E.mean(axis=1) if E.ndim == 2 else E
    to = L - X
    d = np.linalg.norm(to, axis=2)
    dref = np.linalg.norm(L[:, 0] - np.asarray(reference, float), axis=1)
    return to / d[..., None] * (E[:, None] * (dref[:, None] / d) ** 2)[..., None]


def proxy_points(camera, mask: np.ndarray, centre, radius: float) -> np.ndarray:
    """(P, 3) world points of the masked pixels on a proxy sphere (centre, radius m) — where the
    pixel's ray hits it, else the ray's closest approach to the centre."""
    rows, cols = np.nonzero(mask)
    d = camera.rays_world(np.column_stack([cols, rows]).astype(float))
    O = camera.centre
    oc = O - np.asarray(centre, float)
    b = d @ oc
    disc = b * b - (oc @ oc - radius**2)
    s = np.where(disc > 0, -b - np.sqrt(np.clip(disc, 0, None)), -b)
    return O + s[:, None] * d


def points_from_normals(
    camera, mask: np.ndarray, normals: np.ndarray, centre, radius: float
) -> np.ndarray:
    """(P, 3) world surface points of the masked pixels whose SHAPE is integrated from their
    normals (H, W, 3 world) along the pixels' rays; the overall depth is the proxy sphere's
    (centre, radius m) on average (`photometric_stereo_near` then fits it to the shading).

    Perspective: a point is X = z r (camera frame, r the pixel's ray scaled to r_z = 1), and
    neighbouring points on one tangent plane satisfy z_j (r_j . n) = z_i (r_i . n), so
    log z_j - log z_i = log(r_i . n) - log(r_j . n) with n the pair's mean normal. These
    differences (pairs whose normals face the camera, r . n > 0.15) are solved by least squares
    with a faint pull (weight 1e-3) of every log z to the proxy's, which fixes the mean and keeps
    pixels without links defined.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.linalg import lsqr

    mask = np.asarray(mask, bool)
    h, w = mask.shape
    rows, cols = np.nonzero(mask)
    P = len(rows)
    index = -np.ones((h, w), int)
    index[rows, cols] = np.arange(P)
    d = camera.rays_camera(np.column_stack([cols, rows]).astype(float))  # unit, camera frame
    r = d / d[:, 2:3]
    n = np.asarray(normals, float)[rows, cols] @ camera.R.T  # camera frame
    proxy = proxy_points(camera, mask, centre, radius) @ camera.R.T + camera.t
    zp = np.log(np.maximum(proxy[:, 2], 1e-9))
    eq_i, eq_j, rhs = [], [], []
    for dr, dc in ((0, 1), (1, 0)):
        ok = (rows + dr < h) & (cols + dc < w)
        i = np.flatnonzero(ok)
        j = index[rows[i] + dr, cols[i] + dc]
        i, j = i[j >= 0], j[j >= 0]
        nm = n[i] + n[j]
        nm /= np.maximum(np.linalg.norm(nm, axis=1, keepdims=True), 1e-12)
        a, b = -np.sum(r[i] * nm, axis=1), -np.sum(r[j] * nm, axis=1)
        good = (a > 0.15) & (b > 0.15)
        eq_i.append(i[good])
        eq_j.append(j[good])
        rhs.append(np.log(a[good]) - np.log(b[good]))
    ei, ej, g = np.concatenate(eq_i), np.concatenate(eq_j), np.concatenate(rhs)
    m, wp = len(g), 1e-3
    data = np.concatenate([np.ones(m), -np.ones(m), np.full(P, wp)])
    ri = np.concatenate([np.arange(m), np.arange(m), m + np.arange(P)])
    ci = np.concatenate([ej, ei, np.arange(P)])
    A = coo_matrix((data, (ri, ci)), shape=(m + P, P)).tocsr()
    y = np.concatenate([g, wp * zp])
    logz = lsqr(A, y, atol=1e-12, btol=1e-12, iter_lim=20 * P, x0=zp)[0]
    X = np.exp(logz)[:, None] * r
    return (X - camera.t) @ camera.R


def photometric_stereo_near(
    images: np.ndarray,
    camera,
    mask: np.ndarray,
    positions: np.ndarray,
    irradiance: np.ndarray,
    centre,
    radius: float,
    *,
    method: str = "robust",
    search_px: int = 4000,
    **options,
) -> PhotometricStereo:
    """Photometric stereo with near LEDs (positions (K, 3) m, irradiance (K,) or (K, C) at the
    world origin) on an object whose surface is not known in advance.

    The light vector of a pixel depends on where its surface point is (direction and 1 / r^2),
    and a proxy sphere from the outline (centre, radius m) is off by centimetres for other
    shapes (~1.8 deg of normal error on the default ellipsoid at 1 m). So: solve on the proxy;
    integrate the normals to a surface shape (`points_from_normals`); slide that shape along the
    rays to the depth (within +- radius / 2) where the Lambertian model fits the frames best
    (mean relative residual on ``search_px`` pixels, bounded scalar search to 0.5 mm); solve
    again there.
    """
    from scipy.optimize import minimize_scalar

    mask = np.asarray(mask, bool)
    pts = proxy_points(camera, mask, centre, radius)
    first = photometric_stereo(
        images, near_light_vectors(pts, positions, irradiance), mask, method=method, **options
    )
    base = points_from_normals(camera, mask, first.normals, centre, radius)
    rows, cols = np.nonzero(mask)
    rays = camera.rays_world(np.column_stack([cols, rows]).astype(float))
    sub = np.zeros(len(rows), bool)
    sub[np.linspace(0, len(rows) - 1, min(search_px, len(rows))).astype(int)] = True
    sub_mask = np.zeros_like(mask)
    sub_mask[rows[sub], cols[sub]] = True

    def cost(offset: float) -> float:
        p = base[sub] + offset * rays[sub]
        ps = photometric_stereo(
            images, near_light_vectors(p, positions, irradiance), sub_mask, method=method,
            **options,
        )  # fmt: skip
        return float(np.mean(ps.residual[sub_mask & ps.mask]))

    best = minimize_scalar(
        cost, bounds=(-radius / 2, radius / 2), method="bounded", options={"xatol": 5e-4}
    )
    final = base + best.x * rays
    ps = photometric_stereo(
        images, near_light_vectors(final, positions, irradiance), mask, method=method, **options
    )
    return replace(ps, points=final)


def points_map(mask: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(H, W, 3) map of the masked pixels' world points (P, 3) (in `np.nonzero` order), zero
    elsewhere: the ``points.exr`` of a session's calibration."""
    out = np.zeros((*np.shape(mask), 3))
    out[np.asarray(mask, bool)] = points
    return out


def normal_error_deg(est: np.ndarray, truth: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Angles (deg) between estimated and true normals at the masked pixels."""
    a = est[mask]
    b = truth[mask]
    c = np.linalg.norm(np.cross(a, b), axis=1)
    return np.degrees(np.arctan2(c, np.sum(a * b, axis=1)))


__all__ = [
    "METHODS",
    "PhotometricStereo",
    "near_light_vectors",
    "normal_error_deg",
    "photometric_stereo",
    "photometric_stereo_near",
    "points_from_normals",
    "points_map",
    "proxy_points",
    "sphere_normal_map",
    "view_map",
]
