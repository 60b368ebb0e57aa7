"""Chrome-ball light probes to lat-long environment maps (DESIGN.md orientation).

Each texel direction w (world) is traced back to the ball point that reflects it toward the
camera: with P = C + R n on the ball and v the unit vector from P to the camera centre, the
mirror condition is n = normalize(w + v). v depends on P, so the fixed point is iterated (it
converges in a few steps because R << |C|). P is projected (with distortion) and the HDR image
sampled bilinearly; every texel is supersampled. Orthographic shortcut (no camera): v = (0, 0, 1),
n = normalize(w + v), with a warning.

Views are merged with weights n . v (a grazing view of the ball stretches the map and mixes the
rim), after removing each view's blind cone (texels within ``rim_cos`` of grazing) and the cone
around the direction back toward the camera (the camera's own reflection). Texels no view sees
are filled from their neighbours and reported in ``coverage``.

Compact sources (the sun, a lamp) are smaller than a pixel of the ball: the lens and the
demosaic smear them over ~15 deg of map and, below the 2-px Bayer period, alias their colour by
several percent (the sign flips with a one-pixel shift). `find_compact_sources` takes each out of
the map with its power integrated over that footprint; `check_with_diffuse` solves their powers
and directions from a Lambertian ball in the same frame (its image is the map convolved with the
clamped cosine, linear in the powers), and `CompactSources.environment` puts them back compact.
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import map_coordinates

from calibrate.sphere import SphereFit
from reconstruct.brdf import Lambert
from reconstruct.envmap import (
    Environment,
    direction_to_latlong,
    latlong_directions,
    latlong_solid_angles,
)
from reconstruct.render import render
from rig.errors import CalibrationError

#: Below this fraction of the lighting a camera-facing surface receives (`lit_fraction`), the
#: report says the probe is poor and to add a second view.
GOOD_COVERAGE = 0.995


@dataclass(frozen=True, eq=False)
class ProbeView:
    """One HDR image (H, W, 3) of the chrome ball with the ball located in it."""

    image: np.ndarray
    sphere: SphereFit


@dataclass(frozen=True, eq=False)
class ProbeEnvironment:
    """The recovered environment and where it came from.

    ``coverage`` (H, W) bool: texels some view saw (the rest were filled from neighbours);
    ``weight`` (H, W): summed view weights; ``n_views`` views merged; ``view_direction`` (3,)
    world unit vector from the ball toward the first view's camera.
    """

    environment: Environment
    coverage: np.ndarray
    weight: np.ndarray
    n_views: int
    orthographic: bool
    view_direction: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))

    @property
    def coverage_fraction(self) -> float:
        """Solid-angle fraction of the sphere that a view saw."""
        sin = np.sin(np.pi * (np.arange(self.coverage.shape[0]) + 0.5) / self.coverage.shape[0])
        w = np.broadcast_to(sin[:, None], self.coverage.shape)
        return float((w * self.coverage).sum() / w.sum())

    @property
    def lit_fraction(self) -> float:
        """Fraction of the light that the surfaces the camera sees receive which comes from
        texels a view saw. A direction w lights the visible hemisphere of normals (n . v > 0) in
        proportion to the integral over it of max(0, n . w), which is pi (1 + w . v) / 2 (the
        tilted-plane sky formula): the blind cone straight behind the ball lights almost
        nothing the camera sees, the camera's own direction lights everything."""
        d = latlong_directions(*self.coverage.shape).reshape(-1, 3)
        sin = np.sin(np.pi * (np.arange(self.coverage.shape[0]) + 0.5) / self.coverage.shape[0])
        w = np.broadcast_to(sin[:, None], self.coverage.shape).reshape(-1)
        w = w * (1.0 + d @ self.view_direction) / 2.0
        return float((w * self.coverage.reshape(-1)).sum() / w.sum())

    def advice(self) -> list[str]:
        out = []
        if self.lit_fraction < GOOD_COVERAGE:
            out.append(
                f"the ball saw {100 * self.coverage_fraction:.1f}% of the sphere of directions, "
                f"{100 * self.lit_fraction:.1f}% of the light on the surfaces in view: add a "
                "second probe view (camera or ball moved ~90 deg around) to fill the blind cone "
                "behind the ball and the camera's reflection"
            )
        if self.orthographic:
            out.append("no calibrated camera: run `rig calibrate camera` first")
        return out


def ball_to_world(
    sphere: SphereFit, directions: np.ndarray, iterations: int = 6
) -> tuple[np.ndarray, np.ndarray]:
    """Pixel (N, 2) at which the ball reflects each world direction (N, 3) toward the camera,
    and the cosine n . v there (N,) (<= 0 where the direction is in the blind cone)."""
    w = np.asarray(directions, float).reshape(-1, 3)
    if sphere.camera is None:
        v = np.array([0.0, 0.0, 1.0])
        n = w + v
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        uv = np.column_stack(
            [sphere.centre[0] + sphere.radius * n[:, 0], sphere.centre[1] - sphere.radius * n[:, 1]]
        )
        return uv, n @ v
    cam = sphere.camera
    wc = w @ cam.R.T  # camera frame
    c = sphere.centre
    v = -c / np.linalg.norm(c)
    v = np.broadcast_to(v, wc.shape)
    for _ in range(iterations):
        n = wc + v
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        P = c + sphere.radius * n
        v = -P / np.linalg.norm(P, axis=1, keepdims=True)
    cosv = np.sum(n * v, axis=1)
    return cam.project_camera(P), cosv


def _sample(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    img = np.asarray(image, float)
    if img.ndim == 2:
        img = img[..., None]
    coords = [uv[:, 1], uv[:, 0]]
    return np.stack(
        [
            map_coordinates(img[..., c], coords, order=1, mode="nearest")
            for c in range(img.shape[2])
        ],
        axis=1,
    )


def _fill_holes(L: np.ndarray, seen: np.ndarray, iterations: int = 400) -> np.ndarray:
    """Fill unseen texels by repeated neighbour averaging (wraps in phi, clamps at the poles)."""
    if seen.all() or not seen.any():
        return L
    out = np.where(seen[..., None], L, 0.0)
    known = seen.astype(float)
    for _ in range(iterations):
        if known.min() > 0:
            break
        acc = np.zeros_like(out)
        cnt = np.zeros_like(known)
        for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            src = np.roll(out, dc, axis=1) if dc else out
            k = np.roll(known, dc, axis=1) if dc else known
            if dr:
                src = (
                    np.concatenate([src[:1], src[:-1]])
                    if dr > 0
                    else np.concatenate([src[1:], src[-1:]])
                )
                k = np.concatenate([k[:1], k[:-1]]) if dr > 0 else np.concatenate([k[1:], k[-1:]])
            acc += src * k[..., None]
            cnt += k
        grow = (known == 0) & (cnt > 0)
        out[grow] = acc[grow] / cnt[grow][:, None]
        known = np.where(grow, 1.0, known)
    return out


def probe_to_environment(
    views: Sequence[ProbeView],
    height: int = 64,
    *,
    reflectance: float | Sequence[float] = 1.0,
    rim_cos: float = 0.25,
    camera_cone_deg: float = 0.0,
    supersample: int = 3,
    saturation: float | None = None,
) -> ProbeEnvironment:
    """Merge chrome-ball views into a lat-long Environment of size (height, 2 height, 3).

    ``reflectance``: the ball's mirror reflectance (scalar or RGB); pixel values are divided by it.
    ``rim_cos``: texels whose n . v is below this are not taken from that view (grazing rim and
    blind cone). The default 0.25 (reflections up to 151 deg from the camera) leaves out the
    outer rim, where one pixel spans ~2 / (R_px n.v) rad (~9 deg on a 40 px ball) radially and a
    lens blur shifts features by degrees; with one view those texels are filled, with two they
    come from the other view. ``camera_cone_deg``: half-angle of the cone around the direction back toward the
    camera that is dropped (the camera's own reflection; 0 keeps it). ``saturation``: pixels at
    or above this level are not used (an HDR input has none).
    """
    if not views:
        raise CalibrationError("probe: no chrome-ball view given")
    ortho = any(v.sphere.camera is None for v in views)
    if ortho:
        warnings.warn(
            "probe: no calibrated camera; unwrapping the ball orthographically (about 1-2 deg "
            "error on axis at 0.5-1 m, far more near the rim)",
            UserWarning,
            stacklevel=2,
        )
    H, W = height, 2 * height
    ss = int(supersample)
    # sub-texel directions (H, W, ss*ss, 3) via a finer lat-long grid
    fine = latlong_directions(H * ss, W * ss).reshape(H, ss, W, ss, 3)
    fine = fine.transpose(0, 2, 1, 3, 4).reshape(-1, 3)
    refl = np.broadcast_to(np.asarray(reflectance, float), (3,))
    num = np.zeros((H * W, 3))
    den = np.zeros(H * W)
    for view in views:
        img = np.asarray(view.image, float)
        if img.ndim == 2:
            img = np.repeat(img[..., None], 3, axis=2)
        uv, cosv = ball_to_world(view.sphere, fine)
        ok = cosv > rim_cos
        if camera_cone_deg > 0:
            s = view.sphere
            back = (
                np.array([0.0, 0.0, 1.0])
                if s.camera is None
                else (s.camera.centre - s.centre_world)
                / np.linalg.norm(s.camera.centre - s.centre_world)
            )
            ok &= fine @ back < np.cos(np.radians(camera_cone_deg))
        h, w = img.shape[:2]
        ok &= (uv[:, 0] >= 0) & (uv[:, 0] <= w - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= h - 1)
        val = np.zeros((len(fine), 3))
        val[ok] = _sample(img[..., :3], uv[ok]) / refl
        if saturation is not None:
            sat = np.zeros(len(fine), bool)
            sat[ok] = np.any(_sample(img[..., :3], uv[ok]) >= saturation * 0.999, axis=1)
            ok &= ~sat
        wgt = np.where(ok, cosv, 0.0)
        # per texel: average of its sub-samples seen by this view, weighted by n . v
        wt = wgt.reshape(H * W, ss * ss)
        num += np.einsum("ts,tsc->tc", wt, val.reshape(H * W, ss * ss, 3))
        den += wt.sum(axis=1)
    seen = den > 0
    L = np.zeros((H * W, 3))
    L[seen] = num[seen] / den[seen][:, None]
    L = L.reshape(H, W, 3)
    seen2 = seen.reshape(H, W)
    if not seen2.any():
        raise CalibrationError(
            "probe: no environment direction could be read from the ball (is the ball in view "
            "and the camera calibrated?)"
        )
    L = _fill_holes(L, seen2)
    s0 = views[0].sphere
    toward = (
        np.array([0.0, 0.0, 1.0])
        if s0.camera is None
        else (s0.camera.centre - s0.centre_world)
        / np.linalg.norm(s0.camera.centre - s0.centre_world)
    )
    return ProbeEnvironment(
        environment=Environment(np.clip(L, 0.0, None)),
        coverage=seen2,
        weight=den.reshape(H, W),
        n_views=len(views),
        orthographic=ortho,
        view_direction=toward,
    )


# ------------------------------------------------------------------------------ compact sources
#: A texel brighter than this many times the median radiance (luminance) of the seen map starts
#: a compact-source search (the sun in the default session is ~2000x; sky features are < 5x).
SOURCE_CONTRAST = 100.0
#: A source's footprint ends at the first one-texel ring whose brightest texel exceeds the local
#: background by less than this fraction of the peak's excess (a 2-D Gaussian smear leaves this
#: fraction of its power outside that contour).
SOURCE_TAIL = 1e-3
#: A bright region spread wider than this (RMS angle from its centroid, deg) is resolved by the
#: probe (a softbox, a window) and left in the map as it is.
MAX_SOURCE_SPREAD_DEG = 8.0
#: A source lights the diffuse ball usefully when at least this fraction of its visible pixels
#: face it; otherwise its power is the map's.
MIN_LIT_FRACTION = 0.1
_LUMINANCE = np.array([0.2126, 0.7152, 0.0722])


@dataclass(frozen=True, eq=False)
class CompactSource:
    """A light smaller than the probe resolves (the sun, a lamp), taken out of the map.

    ``direction`` (3,) world unit vector (``direction_from_map``, the centroid of its excess,
    or where the diffuse ball puts it); ``power`` (C,) its
    sum of L dw (the map's units x sr: the irradiance it gives a surface facing it), the one the
    map is rebuilt with: ``from_diffuse`` when the diffuse ball measured it, else ``from_map``
    (the excess over ``background`` (C,) integrated over the cap of ``footprint_deg``, where the
    lens and demosaic smeared it); ``spread_deg`` the RMS angle of that excess from the centroid.
    """

    direction: np.ndarray
    power: np.ndarray
    from_map: np.ndarray
    from_diffuse: np.ndarray | None
    footprint_deg: float
    spread_deg: float
    background: np.ndarray
    direction_from_map: np.ndarray

    def to_dict(self) -> dict:
        d = self.direction
        return {
            "direction": d.tolist(),
            "direction_from_map": self.direction_from_map.tolist(),
            "elevation_deg": float(np.degrees(np.arcsin(np.clip(d[1], -1, 1)))),
            "azimuth_deg": float(np.degrees(np.arctan2(d[0], d[2]))),
            "power": self.power.tolist(),
            "power_from_map": self.from_map.tolist(),
            "power_from_diffuse": None if self.from_diffuse is None else self.from_diffuse.tolist(),
            "footprint_deg": self.footprint_deg,
            "spread_deg": self.spread_deg,
        }


@dataclass(frozen=True, eq=False)
class CompactSources:
    """A probe map split into ``rest`` (the map with every compact source's footprint set to its
    local background) and its ``sources``; ``footprint`` (H, W) bool marks the texels replaced."""

    rest: Environment
    sources: tuple[CompactSource, ...]
    footprint: np.ndarray

    def environment(self) -> Environment:
        """The map rebuilt: ``rest`` plus each source's power deposited at its direction on the
        four nearest texel centres (bilinear weights), so sum(L dw) gains exactly the power."""
        L = self.rest.radiance.copy()
        for s in self.sources:
            L = _deposit(L, s.direction, s.power)
        return Environment(L)


def _lum(x: np.ndarray) -> np.ndarray:
    """Luminance-like weight of (..., C) values (Rec. 709 weights for RGB, the mean otherwise):
    used only to find and centre sources, never to scale a channel."""
    return x @ _LUMINANCE if x.shape[-1] == 3 else x.mean(axis=-1)


def _deposit(L: np.ndarray, direction: np.ndarray, power: np.ndarray) -> np.ndarray:
    h, w = L.shape[:2]
    r, c = direction_to_latlong(direction, h, w)
    r = float(np.clip(r, 0.0, h - 1.0))
    r0, c0 = int(np.floor(r)), int(np.floor(c))
    fr, fc = r - r0, float(c) - c0
    dw = latlong_solid_angles(h, w)
    out = L.copy()
    for dr, wr in ((0, 1 - fr), (1, fr)):
        for dc, wc in ((0, 1 - fc), (1, fc)):
            i, j = min(r0 + dr, h - 1), (c0 + dc) % w
            out[i, j] += wr * wc * np.asarray(power, float) / dw[i, j]
    return out


def find_compact_sources(
    env: Environment,
    coverage: np.ndarray | None = None,
    *,
    contrast: float = SOURCE_CONTRAST,
    tail: float = SOURCE_TAIL,
    max_spread_deg: float = MAX_SOURCE_SPREAD_DEG,
    max_sources: int = 4,
    max_footprint_deg: float = 30.0,
) -> CompactSources:
    """Compact bright sources of a probe map, brightest first, and the map without them.

    From the brightest seen texel (``coverage`` (H, W) bool, default all) above ``contrast``
    times the median luminance, a cap grows half a texel at a time until its outer one-texel ring
    is within ``tail`` of the peak's excess over the local background (the median of the next
    5 deg); one texel more is the footprint. The power is the excess integrated over it (whole Bayer
    periods and the whole lens smear, so demosaicing does not bias it the way a peak texel
    is biased), the direction its centroid. A region wider than ``max_spread_deg`` is resolved:
    it stays in the map and the search goes on past it.
    """
    L = np.asarray(env.radiance, float).reshape(-1, env.radiance.shape[2])
    d = env.directions
    dw = env.solid_angles
    seen = np.ones(len(L), bool) if coverage is None else np.asarray(coverage, bool).reshape(-1)
    texel = 180.0 / env.height
    ring_w = max(5.0, 2 * texel)
    lum = _lum(L)
    ref = float(np.median(lum[seen])) if seen.any() else 0.0
    work = L.copy()
    replaced = np.zeros(len(L), bool)
    blocked = ~seen
    sources: list[CompactSource] = []
    for _ in range(4 * max_sources):
        if len(sources) >= max_sources:
            break
        lw = _lum(work)
        cand = np.where(blocked, -np.inf, lw)
        i = int(np.argmax(cand))
        if not np.isfinite(cand[i]) or cand[i] <= max(contrast * ref, 0.0):
            break
        ang = np.degrees(np.arccos(np.clip(d @ d[i], -1.0, 1.0)))

        def background(r0, ang=ang):
            zone = (ang >= r0) & (ang < r0 + ring_w) & seen
            return np.median(work[zone], axis=0) if zone.any() else np.zeros(work.shape[1])

        r = texel
        while r < max_footprint_deg:
            ring = (ang >= r) & (ang < r + texel)
            b = background(r)
            b_lum = float(_lum(b))
            if ring.any() and lw[ring].max() - b_lum < tail * (lw[i] - b_lum):
                break
            r += 0.5 * texel
        cap = ang < r + texel
        b = background(r + texel)
        exc = (work[cap] - b) * dw[cap, None]
        wl = np.clip(_lum(exc), 0, None)
        blocked |= cap
        if wl.sum() <= 0:  # no excess over its surroundings (next to a brighter resolved region)
            continue
        cen = (d[cap] * wl[:, None]).sum(axis=0)
        cen /= np.linalg.norm(cen)
        spread = float(
            np.sqrt(
                np.sum(wl * np.degrees(np.arccos(np.clip(d[cap] @ cen, -1, 1))) ** 2) / wl.sum()
            )
        )
        if r >= max_footprint_deg or spread > max_spread_deg:
            continue  # resolved: leave it in the map
        power = exc.sum(axis=0)
        work[cap] = b
        replaced |= cap
        sources.append(CompactSource(cen, power, power, None, float(r + texel), spread, b, cen))
    rest = Environment(work.reshape(env.radiance.shape))
    return CompactSources(rest, tuple(sources), replaced.reshape(env.height, env.width))


@dataclass(frozen=True, eq=False)
class DiffuseCheck:
    """The diffuse ball of the same frame against the probe map (per channel).

    ``residual_before`` / ``residual_after`` (C,): relative RMS of the ball's predicted radiance
    (the map convolved with the clamped cosine, times albedo / pi) against its pixels, with the
    sources' powers as the map measured them and as solved from the ball; ``constrained`` (K,)
    bool: sources the ball's visible side faces enough to measure; ``rest_scale`` (C,): the
    factor the ball would put on the rest of the map (a diagnostic of the chrome reflectance and
    the diffuse albedo, fitted with the directions: it should read 1.00, reads 1.00-1.02 through
    the sensor on the default session and 1.26 for a ball of reflectance 0.8 calibrated as 1);
    ``n_pixels`` used.
    """

    residual_before: np.ndarray
    residual_after: np.ndarray
    constrained: np.ndarray
    rest_scale: np.ndarray
    n_pixels: int


def diffuse_ball_samples(
    image: np.ndarray, sphere: SphereFit, margin_px: float = 3.0
) -> tuple[np.ndarray, np.ndarray]:
    """World normals (P, 3) and pixel values (P, C) of a ball, ``margin_px`` inside its outline
    (the lens and demosaic mix the background into the outer pixels)."""
    img = np.asarray(image, float)
    if img.ndim == 2:
        img = img[..., None]
    rows, cols = sphere.pixels(margin_px=margin_px)
    hit, n, _ = sphere.intersect(np.column_stack([cols, rows]).astype(float))
    return n[hit], img[rows[hit], cols[hit]]


def check_with_diffuse(
    found: CompactSources,
    normals: np.ndarray,
    values: np.ndarray,
    albedo: float | Sequence[float],
    *,
    refine_directions: bool = True,
) -> tuple[CompactSources, DiffuseCheck]:
    """Solve the compact sources' powers (and directions) from a Lambertian ball lit by the
    same map.

    The ball's radiance is ``albedo / pi (sum_d L_rest(d) max(0, n . d) dw + sum_k E_k max(0,
    n . s_k))``: linear in the powers E_k (C,), solved per channel by non-negative least squares
    over the ball's pixels (normals (P, 3) world, values (P, C), in the map's units). With
    ``refine_directions`` the directions s_k move too (variable projection: two tangent angles
    per source by least squares, the powers solved inside, within the source's footprint): the
    ball's shading places a sun that demosaicing moved on the chrome ball (0.28 -> 0.02 deg on
    a strip of the default scene), with the rest of the map's scale free so that a wrong chrome
    reflectance does not pull them. Sources the ball hardly faces (< ``MIN_LIT_FRACTION`` of its pixels)
    keep the map's power and direction. Returns the sources with ``from_diffuse``, ``power``
    and ``direction`` set, and the check.
    """
    from scipy.optimize import least_squares, nnls

    n = np.asarray(normals, float).reshape(-1, 3)
    y = np.asarray(values, float).reshape(len(n), -1)
    if len(n) < 10:
        raise CalibrationError(
            f"probe: the diffuse ball shows {len(n)} pixels inside its outline; at least 10 are "
            "needed to check the probe map"
        )
    nc = y.shape[1]
    a = np.broadcast_to(np.asarray(albedo, float), (nc,))
    if np.any(a <= 0):
        raise CalibrationError(f"probe: diffuse albedo {a.tolist()} must be > 0 per channel")
    base = render(Lambert(albedo=tuple(np.broadcast_to(a, (3,)))), n, found.rest)[:, :nc]
    K = len(found.sources)
    dirs_map = np.array([s.direction for s in found.sources]).reshape(K, 3)
    E_map = np.array([s.from_map for s in found.sources]).reshape(K, nc)

    def shading(dirs):
        return np.clip(n @ dirs.T, 0.0, None) / np.pi  # (P, K), times the albedo per channel

    G_map = shading(dirs_map)
    con = (G_map > 0).mean(axis=0) >= MIN_LIT_FRACTION
    dirs = dirs_map.copy()
    if refine_directions and con.any():
        idx = np.flatnonzero(con)
        frames = []
        for k in idx:
            t1 = np.cross(dirs_map[k], [0.0, 1.0, 0.0] if abs(dirs_map[k, 1]) < 0.9 else [1, 0, 0])
            t1 /= np.linalg.norm(t1)
            frames.append((t1, np.cross(dirs_map[k], t1)))
        fixed = base + a * (G_map[:, ~con] @ E_map[~con])

        def moved(p):
            out = dirs_map.copy()
            for j, k in enumerate(idx):
                d = dirs_map[k] + p[2 * j] * frames[j][0] + p[2 * j + 1] * frames[j][1]
                out[k] = d / np.linalg.norm(d)
            return out

        def misfit(p):
            # the rest of the map's scale is free here, so a wrong chrome reflectance does not
            # pull the directions (it shows in rest_scale instead)
            G_con = shading(moved(p))[:, con]
            r = []
            for c in range(nc):
                A = np.column_stack([base[:, c], a[c] * G_con])
                t = y[:, c] - fixed[:, c] + base[:, c]
                r.append(A @ np.linalg.lstsq(A, t, rcond=None)[0] - t)
            return np.concatenate(r)

        reach = np.tan(np.radians([found.sources[k].footprint_deg for k in idx for _ in (0, 1)]))
        sol = least_squares(misfit, np.zeros(2 * len(idx)), bounds=(-reach, reach),
                            x_scale=np.full(2 * len(idx), 0.005))  # fmt: skip
        dirs = moved(sol.x)
    G = shading(dirs)
    E = E_map.copy()
    rest_scale = np.ones(nc)
    for c in range(nc):
        fixed = base[:, c] + a[c] * G[:, ~con] @ E_map[~con, c]
        if con.any():
            E[con, c], _ = nnls(a[c] * G[:, con], y[:, c] - fixed)
        A = np.column_stack([base[:, c], a[c] * G[:, con]])
        rest_scale[c] = np.linalg.lstsq(A, y[:, c] - a[c] * G[:, ~con] @ E_map[~con, c],
                                        rcond=None)[0][0]  # fmt: skip

    def residual(G, power):
        pred = base + a * (G @ power)
        return np.sqrt(np.sum((pred - y) ** 2, axis=0) / np.maximum(np.sum(y**2, axis=0), 1e-300))

    sources = tuple(
        dataclasses.replace(s, power=E[k], direction=dirs[k], from_diffuse=E[k] if con[k] else None)
        for k, s in enumerate(found.sources)
    )
    check = DiffuseCheck(residual(G_map, E_map), residual(G, E), con, rest_scale, len(n))
    return dataclasses.replace(found, sources=sources), check


def environment_features(
    env: Environment, *, top_fraction: float = 0.002, n_blobs: int = 0, sun_cap_deg: float = 10.0
) -> np.ndarray:
    """Directions (K, 3) of the brightest feature (a sun: radiance-weighted centroid of the
    texels among the brightest ``top_fraction`` of the sphere that lie within ``sun_cap_deg`` of
    the brightest texel, so that another bright region elsewhere does not pull it) followed by
    up to ``n_blobs`` further local maxima of a smoothed luminance map (coloured blobs), each as
    its radiance-weighted centroid."""
    from scipy.ndimage import gaussian_filter, maximum_filter

    lum = env.radiance @ np.array([0.2126, 0.7152, 0.0722])
    d = latlong_directions(env.height, env.width)
    dw = env.solid_angles.reshape(env.height, env.width)
    order = np.argsort(lum.ravel())[::-1]
    csum = np.cumsum(dw.ravel()[order])
    top = order[: max(1, int(np.searchsorted(csum, top_fraction * 4 * np.pi)) + 1)]
    # the top texels near the brightest one (texel size bounds the cap from below)
    cap = max(np.radians(sun_cap_deg), 3 * np.pi / env.height)
    top = top[d.reshape(-1, 3)[top] @ d.reshape(-1, 3)[order[0]] > np.cos(cap)]
    wts = (lum.ravel() * dw.ravel())[top]
    sun = (d.reshape(-1, 3)[top] * wts[:, None]).sum(axis=0)
    feats = [sun / np.linalg.norm(sun)]
    if n_blobs:
        sm = gaussian_filter(lum, 2.0, mode=("nearest", "wrap"))
        peaks = (sm == maximum_filter(sm, size=7, mode=("nearest", "wrap"))) & (sm > 0)
        cand = np.argwhere(peaks)
        vals = sm[peaks]
        for i in np.argsort(vals)[::-1]:
            r, c = cand[i]
            p = d[r, c]
            if any(np.degrees(np.arccos(np.clip(p @ f, -1, 1))) < 10 for f in feats):
                continue
            near = (d.reshape(-1, 3) @ p) > np.cos(np.radians(8))
            wv = (sm.ravel() * dw.ravel()) * near
            cen = (d.reshape(-1, 3) * wv[:, None]).sum(axis=0)
            feats.append(cen / np.linalg.norm(cen))
            if len(feats) > n_blobs:
                break
    return np.array(feats)


__all__ = [
    "CompactSource",
    "CompactSources",
    "DiffuseCheck",
    "ProbeEnvironment",
    "ProbeView",
    "ball_to_world",
    "check_with_diffuse",
    "diffuse_ball_samples",
    "environment_features",
    "find_compact_sources",
    "probe_to_environment",
]
