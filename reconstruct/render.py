"""The forward renderer: image formation of DESIGN.md section 2 by quadrature (pure numpy).

``I(p) = sum_d L_d dw_d rho(w_d, v_p) max(0, n_p . w_d)``: no shadowing or interreflection (a
convex object), any BRDF with ``eval(wi, wo)`` in local coordinates. Distant lighting (an
`Environment`, `PointLights`) shares its terms between pixels; `NearLights` gives each pixel's
surface point its own directions and 1/r^2 irradiances (``points``).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from reconstruct.brdf import BRDF
from reconstruct.envmap import Environment, NearLights, PointLights
from reconstruct.fastrender import (
    MapReport,
    has_compiled_rows,
    render_by_map,
    render_rows,
    row_block,
)
from reconstruct.frames import tangent_frame
from rig.errors import InputError

#: direction-pixel pairs evaluated at once: bounds the working memory and keeps the temporaries
#: in cache (2^16 was ~3x faster than 2^19 on this machine; see `render`).
PAIR_BUDGET = 1 << 16
#: ``reflectance_map=None`` uses the map (`reconstruct.fastrender`) from this many pixels on
MAP_MIN_PIXELS = 1 << 16


def render_sphere_normals(size: int) -> np.ndarray:
    """World normals (size, size, 3) of a unit sphere filling an orthographic image.

    The image covers [-1, 1]^2 of the x-y plane, camera at +Z: row 0 is the top (+Y), column 0
    the left (-X); the pixel (i, j) centre is x = -1 + (j + 0.5) 2 / size, y = 1 - (i + 0.5) 2 /
    size. Pixels whose centre is outside the disc are (0, 0, 0), i.e. outside the mask.
    """
    if int(size) != size or size < 1:
        raise InputError(f"sphere normals: size={size!r} is not allowed; expected an integer >= 1")
    size = int(size)
    c = -1.0 + (np.arange(size) + 0.5) * 2.0 / size
    x, y = np.meshgrid(c, -c)
    r2 = x * x + y * y
    inside = r2 < 1.0
    z = np.sqrt(np.clip(1.0 - r2, 0.0, None))
    n = np.stack([x, y, z], axis=-1)
    n[~inside] = 0.0
    return n


def _lighting(lighting) -> tuple[np.ndarray, np.ndarray]:
    if not isinstance(lighting, (Environment, PointLights, NearLights)):
        raise InputError(
            f"render: lighting of type {type(lighting).__name__} is not supported; "
            "expected an Environment, PointLights or NearLights"
        )
    dirs = np.asarray(lighting.directions, dtype=float)
    w = np.asarray(lighting.weighted, dtype=float)
    if w.ndim != 2 or w.shape[1] not in (1, 3):
        raise InputError(
            f"render: lighting has weights of shape {w.shape}; expected (D, 1) or (D, 3) channels"
        )
    keep = np.any(w != 0.0, axis=1)  # black texels contribute nothing: skip them exactly
    return dirs[keep], w[keep]


def render(
    brdf: BRDF,
    normals: np.ndarray,
    lighting: Environment | PointLights | NearLights,
    views: np.ndarray | None = None,
    *,
    points: np.ndarray | None = None,
    chunk_pixels: int = 4096,
    dtype=np.float64,
    progress: Callable[[int], object] | None = None,
    reflectance_map: bool | None = None,
) -> np.ndarray:
    """Render a BRDF on given normals; `render_report` documents it and says how it was done."""
    return render_report(brdf, normals, lighting, views, points=points, chunk_pixels=chunk_pixels,
                         dtype=dtype, progress=progress, reflectance_map=reflectance_map)[0]  # fmt: skip


def render_report(
    brdf: BRDF,
    normals: np.ndarray,
    lighting: Environment | PointLights | NearLights,
    views: np.ndarray | None = None,
    *,
    points: np.ndarray | None = None,
    chunk_pixels: int = 4096,
    dtype=np.float64,
    progress: Callable[[int], object] | None = None,
    reflectance_map: bool | None = None,
) -> tuple[np.ndarray, MapReport | None]:
    """Render a BRDF on given normals under distant or near-field lighting: (image, how).

    normals: (H, W, 3) or (P, 3) world unit normals; a vector shorter than 0.5 is outside the
    object (output 0 there). lighting: an `Environment` or `PointLights`; the quadrature runs
    over ``lighting.directions`` (D, 3) with weights ``lighting.weighted`` (D, C) (L dw for a map,
    irradiance for point lights). views: None for the orthographic camera at +Z (v = (0, 0, 1)),
    or world unit view directions (toward the camera) with the leading shape of normals, or one
    (3,) direction for all pixels. points: the world surface points (m) with the leading shape
    of normals, needed by `NearLights`. Returns radiance (..., 3) with the leading shape of normals
    in `dtype` (float32 also computes in float32; sums are accumulated in float64), and the
    `reconstruct.fastrender.MapReport` of the reflectance-map path (None when it was not used).

    Work is done in blocks of ``chunk_pixels`` pixels x ``PAIR_BUDGET / chunk_pixels``
    directions, so the working memory is bounded whatever the image or map size: measured peak
    (tracemalloc, 96 x 96 sphere, 32 x 64 map) ~7 MB for the analytic models (their `terms`:
    one matrix product per term) and ~16 MB for any other BRDF (``eval`` on the pairs above
    each pixel's horizon) at the default 2^16 pairs, plus the O(pixels) normals and output.
    ``progress``, if given, is called with the number of pixels finished after each pixel chunk.

    Fast paths (`reconstruct.fastrender`): a fitted BRDF renders through the compiled
    system-matrix loops (rows x coefficients, exact). ``reflectance_map``: True renders distant
    lighting seen from one view direction through a reflectance map over normals with a
    measured relative RMSE <= `reconstruct.fastrender.MAP_TOLERANCE` against this exact path
    (or exactly, when no map meets it); False never; None (default) from `MAP_MIN_PIXELS`
    object pixels on. Near lights and per-pixel views are always rendered pixel by pixel.
    """
    n = np.asarray(normals, dtype=float)
    if n.ndim < 2 or n.shape[-1] != 3:
        raise InputError(f"render: normals have shape {n.shape}; expected (H, W, 3) or (P, 3)")
    if not np.all(np.isfinite(n)):
        raise InputError("render: normals contain NaN or infinite values; expected finite vectors")
    if int(chunk_pixels) < 1:
        raise InputError(f"render: chunk_pixels={chunk_pixels!r}; expected an integer >= 1")
    dtype = np.dtype(dtype)
    if dtype not in (np.float32, np.float64):
        raise InputError(f"render: dtype {dtype} is not supported; expected float32 or float64")
    lead = n.shape[:-1]
    flat = n.reshape(-1, 3)
    npix = flat.shape[0]
    if views is None:
        v_all = None
    else:
        v = np.asarray(views, dtype=float)
        if v.shape == (3,):
            v = np.broadcast_to(v, n.shape)
        if v.shape != n.shape:
            raise InputError(
                f"render: views have shape {v.shape}; expected {n.shape} (like the normals) or (3,)"
            )
        if not np.all(np.isfinite(v)):
            raise InputError("render: views contain NaN or infinite values")
        v_all = v.reshape(-1, 3)
    dirs, weights = _lighting(lighting)
    near = isinstance(lighting, NearLights)
    if near:
        if points is None or np.shape(points) != n.shape:
            raise InputError(
                f"render: near lights need the surface points (m) of the pixels, shaped like the "
                f"normals {n.shape}; got {None if points is None else np.shape(points)}"
            )
        pts = np.asarray(points, dtype=float).reshape(-1, 3)
    out = np.zeros((npix, 3))
    length = np.linalg.norm(flat, axis=1)
    inside = np.flatnonzero(length >= 0.5)
    unit = flat[inside] / length[inside, None]
    vin = None if v_all is None else v_all[inside]
    if near:
        pts = pts[inside]
    use_map = (
        not near
        and _one_view(vin)
        and (reflectance_map or (reflectance_map is None and inside.size >= MAP_MIN_PIXELS))
    )
    report = None
    if use_map:
        view = np.array([0.0, 0.0, 1.0]) if vin is None else vin[0] / np.linalg.norm(vin[0])

        def exact_for(light):
            d, w = _lighting(light)

            def exact(nn: np.ndarray) -> np.ndarray:
                vv = None if vin is None else np.broadcast_to(view, nn.shape)
                return _render_exact(brdf, nn, vv, d, w, None, chunk_pixels, dtype, None)

            return exact

        out[inside], report = render_by_map(exact_for, lighting, unit, view)
        if progress is not None:
            progress(inside.size)
    else:
        out[inside] = _render_exact(
            brdf, unit, vin, dirs, weights, lighting if near else None, chunk_pixels, dtype,
            progress, pts if near else None,
        )  # fmt: skip
    return out.reshape(*lead, 3).astype(dtype, copy=False), report


def _one_view(views: np.ndarray | None) -> bool:
    """Every pixel seen from one direction (orthographic, or all views equal)."""
    return views is None or views.shape[0] == 0 or bool(np.all(views == views[0]))


def _render_exact(
    brdf, unit, views, dirs, weights, near, chunk_pixels, dtype, progress, points=None
) -> np.ndarray:
    """Radiance (P, 3) at unit normals (P, 3), pixel by pixel (no map): fitted BRDFs through
    the compiled rows, analytic ones by their terms, anything else by ``eval``."""
    if has_compiled_rows(brdf):
        vv = None if views is None else views / np.linalg.norm(views, axis=1, keepdims=True)
        d, w = (dirs, weights) if near is None else near.at(points)
        out = np.zeros((unit.shape[0], 3))
        step = max(row_block(brdf), int(chunk_pixels))
        for start in range(0, unit.shape[0], step):
            sl = slice(start, start + step)
            dd, ww = (d, w) if near is None else (d[sl], w[sl])
            out[sl] = render_rows(brdf, unit[sl], None if vv is None else vv[sl], dd, ww)
            if progress is not None:
                progress(out[sl].shape[0])
        return out
    out = np.zeros((unit.shape[0], 3))
    dirs = dirs.astype(dtype)
    chunk = int(chunk_pixels)
    dblock = max(1, PAIR_BUDGET // chunk)
    chunk_fn = _chunk_terms if callable(getattr(brdf, "terms", None)) else _chunk_general
    for start in range(0, unit.shape[0], chunk):
        sl = slice(start, start + chunk)
        nn = unit[sl].astype(dtype)
        vv = None if views is None else views[sl].astype(dtype)
        if near is not None:
            out[sl] = _chunk_near(brdf, nn, vv, *near.at(points[sl]))
        else:
            out[sl] = chunk_fn(brdf, nn, vv, dirs, weights, dblock)
        if progress is not None:
            progress(nn.shape[0])
    return out


def _chunk_terms(brdf, nn, vv, dirs, weights, dblock) -> np.ndarray:
    """Isotropic analytic BRDFs: rho = sum_k kernel_k(cos_i, cos_o, wi.wo) rgb_k, so each term
    of a pixel block is one matrix product (kernel_k cos_i) @ (L dw rgb_k); no local frames."""
    p = nn.shape[0]
    one = np.ones((), nn.dtype)
    co = (nn[:, 2] if vv is None else np.sum(nn * vv, axis=1))[:, None]  # (p, 1)
    seen = co > 0
    co_ = np.where(seen, co, one)
    acc = np.zeros((p, 3))
    for d0 in range(0, dirs.shape[0], dblock):
        dd = dirs[d0 : d0 + dblock]
        w = weights[d0 : d0 + dblock].astype(nn.dtype)
        ci = nn @ dd.T  # (p, d)
        valid = (ci > 0) & seen
        if not valid.any():
            continue
        dot = dd[:, 2][None, :] if vv is None else vv @ dd.T  # wi.wo = d.v
        # pairs below a horizon get cos_i = 1 (kernels stay finite for any cos in (0, 1] and
        # dot in [-1, 1]) and weight 0; dot keeps its (1, d) shape for the orthographic view
        ci_ = np.where(valid, ci, one)
        cosw = np.where(valid, ci, 0)
        for kernel, rgb in brdf.terms(ci_, co_, dot):
            if any(rgb):
                acc += (np.asarray(kernel, dtype=nn.dtype) * cosw) @ (w * np.asarray(rgb, nn.dtype))
    return acc


def _chunk_general(brdf, nn, vv, dirs, weights, dblock) -> np.ndarray:
    """Any BRDF: local frames, ``eval`` on the pairs above each pixel's horizon only."""
    p = nn.shape[0]
    frames = tangent_frame(nn).astype(nn.dtype)  # (p, 3, 3) rows t, b, n
    if vv is None:
        wo = frames[:, :, 2].copy()  # local coordinates of v = (0, 0, 1)
    else:
        wo = np.einsum("pij,pj->pi", frames, vv)
    acc = np.zeros((p, 3))
    rows = np.arange(p)
    for d0 in range(0, dirs.shape[0], dblock):
        dd = dirs[d0 : d0 + dblock]
        cos = nn @ dd.T  # (p, d): local z of every direction
        mask = cos > 0
        counts = mask.sum(axis=1)
        if not counts.any():
            continue
        # local directions of the pairs above each pixel's horizon, pixel-major order
        wi = np.stack(
            [(frames[:, 0] @ dd.T)[mask], (frames[:, 1] @ dd.T)[mask], cos[mask]], axis=-1
        )
        pix = np.repeat(rows, counts)
        di = np.broadcast_to(np.arange(dd.shape[0]), mask.shape)[mask]
        rho = brdf.eval(wi, wo[pix])  # (M, 3)
        contrib = rho * (wi[:, 2:3] * weights[d0 + di])
        lit = counts > 0
        starts = np.concatenate(([0], np.cumsum(counts)[:-1]))[lit]
        acc[lit] += np.add.reduceat(contrib, starts, axis=0)
    return acc


def _chunk_near(brdf, nn, vv, dirs, weights) -> np.ndarray:
    """Near lights: each pixel's own K directions (p, K, 3) and irradiances (p, K, C)."""
    p, k = dirs.shape[:2]
    frames = tangent_frame(nn.astype(float))  # (p, 3, 3) rows t, b, n
    wi = np.einsum("pij,pkj->pki", frames, dirs)  # (p, K, 3) local
    wo = frames[:, :, 2] if vv is None else np.einsum("pij,pj->pi", frames, vv)
    rho = brdf.eval(wi.reshape(-1, 3), np.repeat(wo, k, axis=0)).reshape(p, k, -1)
    cos = np.clip(wi[..., 2], 0.0, None)[..., None]
    return np.sum(rho * cos * weights, axis=1) * np.ones(3)


__all__ = ["MAP_MIN_PIXELS", "PAIR_BUDGET", "render", "render_report", "render_sphere_normals"]
