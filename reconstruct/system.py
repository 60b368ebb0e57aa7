"""The system matrix A of the sparse BRDF fit (DESIGN.md section 3), numpy and compiled loops (numba).

``A[c, p, j] = sum_d W[d, c] B_j(w_d, v_p) max(0, n_p . w_d)`` with W = lighting.weighted
(radiance x solid angle for an `Environment`, irradiance for `PointLights`), one matrix per colour
channel c because the lighting differs per channel; the image is b[c] = A[c] @ x[c]. For
`NearLights` the directions and weights are each pixel's own (w_pd, W_pdc from the pixel's
surface point: `lighting_terms`); every path below takes either form.

`assemble` is the fast path; it exploits each basis' structure:

* ``paper``: B = cos(k theta_i) P~_lm(cos theta_o) cos(m phi_d) and theta_o is fixed per pixel,
  so a row is the K x M moment matrix ``sum_d W_d cos+(theta_i) T_k(cos theta_i) T_m(cos phi_d)``
  (one small batched matrix product over lighting directions, Chebyshev recurrences for the
  cosines) times a per-pixel table of Legendre values: K + M one-dimensional tables per
  direction instead of K L (L+1)/2 function values.
* ``halfdiff`` and ``halfdiff_td``: every (pixel, direction) point touches two theta_h hats only; one compiled loop
  per pixel (`reconstruct.kernels`, numba, parallel over pixels) adds each point into those two
  hats' theta_d / phi_d terms; points below either horizon are skipped.

`assemble_direct` is the straightforward per-function quadrature through ``basis.eval``: the
reference for tests and benchmarks only.

Pixels: ``pixels=None`` uses all rows; an index array picks rows; an int n picks n rows at random
(without replacement) by `select_pixels` with ``rng``, which the caller can call itself to learn
which rows were taken.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from threadpoolctl import threadpool_limits

from reconstruct.bases import (
    HalfDiffBasis,
    HalfDiffThetaDBasis,
    PaperBasis,
    chebyshev_cos,
    sh_index,
    sh_legendre,
)
from reconstruct.envmap import NearLights
from reconstruct.frames import tangent_frame
from reconstruct.kernels import halfdiff_rows_into, paper_rows
from rig.errors import ConfigError, InputError

_BUDGET_BYTES = 192 * 2**20  # working memory per chunk


def select_pixels(n_total: int, pixels=None, rng=None) -> np.ndarray:
    """Row indices: all (None), the given index array, or ``pixels`` random rows (sorted)."""
    if pixels is None:
        return np.arange(n_total)
    if isinstance(pixels, (int, np.integer)) and not isinstance(pixels, bool):
        if not 1 <= pixels:
            raise ConfigError(f"pixels: {pixels} is not a positive number of pixels")
        if pixels >= n_total:
            return np.arange(n_total)
        gen = np.random.default_rng(rng)
        return np.sort(gen.choice(n_total, size=int(pixels), replace=False))
    idx = np.asarray(pixels)
    if idx.ndim != 1 or not np.issubdtype(idx.dtype, np.integer):
        raise ConfigError(
            f"pixels: expected None, an int or a 1-D integer index array, got {idx!r}"
        )
    if idx.size and (idx.min() < 0 or idx.max() >= n_total):
        raise ConfigError(f"pixels: indices must lie in [0, {n_total - 1}]")
    return idx


def lighting_terms(lighting, points=None) -> tuple[np.ndarray, np.ndarray]:
    """Quadrature terms of ``lighting``: directions (D, 3) and weights (D, C) shared by every
    pixel, or for `NearLights` at surface ``points`` (P, 3) per pixel: (P, K, 3) and (P, K, C)."""
    if isinstance(lighting, NearLights):
        if points is None:
            raise InputError(
                "near lights: the lighting has light positions, so the surface points of the "
                "pixels (P, 3) are needed (pass points=...)"
            )
        return lighting.at(points)
    d = np.asarray(lighting.directions, dtype=float)
    w = np.asarray(lighting.weighted, dtype=float)
    if w.ndim == 1:
        w = w[:, None]
    keep = np.any(w != 0, axis=1)  # directions that carry no light in any channel do nothing
    return d[keep], w[keep]


def _prepare(normals, views, lighting, pixels, rng, points=None):
    n = np.asarray(normals, dtype=float)
    if n.ndim != 2 or n.shape[1] != 3:
        raise InputError(f"normals: shape {n.shape}; expected (P, 3)")
    if not np.all(np.isfinite(n)):
        raise InputError("normals: contain NaN or infinite values")
    length = np.linalg.norm(n, axis=1)
    if np.any(length < 0.5):
        raise InputError(
            f"normals: {int(np.sum(length < 0.5))} rows have length < 0.5 (outside the object); "
            "pass only pixels of the object"
        )
    n = n / length[:, None]
    if views is None:
        v = np.broadcast_to(np.array([0.0, 0.0, 1.0]), n.shape)
    else:
        v = np.asarray(views, dtype=float)
        if v.shape != n.shape:
            raise InputError(f"views: shape {v.shape} does not match normals {n.shape}")
        if not np.all(np.isfinite(v)):
            raise InputError("views: contain NaN or infinite values")
        v = v / np.linalg.norm(v, axis=1, keepdims=True)
    idx = select_pixels(n.shape[0], pixels, rng)
    if points is not None:
        x = np.asarray(points, dtype=float)
        if x.shape != n.shape:
            raise InputError(f"points: shape {x.shape} does not match normals {n.shape}")
        points = x[idx]
    d, w = lighting_terms(lighting, points)
    return n[idx], np.ascontiguousarray(v[idx]), d, w


def _check_dtype(dtype) -> np.dtype:
    dt = np.dtype(dtype)
    if dt not in (np.float32, np.float64):
        raise ConfigError(f"dtype: {dt} is not allowed; use float32 or float64")
    return dt


def assemble(
    basis,
    normals: np.ndarray,
    views: np.ndarray | None,
    lighting,
    *,
    dtype=np.float64,
    chunk_pixels: int | None = None,
    pixels=None,
    rng=None,
    progress: Callable[[int], object] | None = None,
    points: np.ndarray | None = None,
) -> np.ndarray:
    """System matrix (C, P, J) for world normals (P, 3) and view directions (P, 3) toward the
    camera (None: orthographic (0, 0, 1)) under ``lighting`` (Environment, PointLights, or
    NearLights with the pixels' world surface ``points`` (P, 3) m).

    Fast path by basis structure; bases without one fall back to `assemble_direct`.
    ``chunk_pixels`` bounds working memory (default: ~200 MB per chunk). ``progress``, if given,
    is called with the number of rows finished after each chunk.
    """
    dt = _check_dtype(dtype)
    n, v, d, w = _prepare(normals, views, lighting, pixels, rng, points)
    return _assemble_any(basis, n, v, d, w, dt, chunk_pixels, progress)


def _assemble_any(basis, n, v, d, w, dt, chunk_pixels, progress):
    parts = getattr(basis, "parts", None)
    if parts is not None:  # a basis made of blocks (reconstruct.hybrid): each its own way
        blocks = [_assemble_any(p, n, v, d, w, dt, chunk_pixels, None) for p in parts()]
        if progress is not None:
            progress(n.shape[0])
        return np.concatenate(blocks, axis=2)
    rows = getattr(basis, "rows", None)
    if rows is not None:  # a block with its own assembly (reconstruct.hybrid's base)
        return rows(n, v, d, w).astype(dt, copy=False)
    if isinstance(basis, PaperBasis):
        return _assemble_paper(basis, n, v, d, w, dt, chunk_pixels, progress)
    if isinstance(basis, (HalfDiffBasis, HalfDiffThetaDBasis)):
        return _assemble_halfdiff(basis, n, v, d, w, dt, chunk_pixels, progress)
    return _assemble_direct(basis, n, v, d, w, dt, chunk_pixels, progress)


def assemble_direct(
    basis,
    normals: np.ndarray,
    views: np.ndarray | None,
    lighting,
    *,
    dtype=np.float64,
    chunk_pixels: int | None = None,
    pixels=None,
    rng=None,
    points: np.ndarray | None = None,
) -> np.ndarray:
    """Reference system matrix (C, P, J) by direct quadrature of every basis function through
    ``basis.eval`` at every (pixel, lighting direction) pair. Slow: tests and benchmarks only."""
    dt = _check_dtype(dtype)
    n, v, d, w = _prepare(normals, views, lighting, pixels, rng, points)
    return _assemble_direct(basis, n, v, d, w, dt, chunk_pixels)


def _report(progress, sl: slice) -> None:
    if progress is not None:
        progress(sl.stop - sl.start)


def _chunks(total: int, size: int):
    for start in range(0, total, size):
        yield slice(start, min(total, start + size))


def _per_pixel(d: np.ndarray, w: np.ndarray, sl: slice) -> tuple[np.ndarray, np.ndarray]:
    """The lighting terms of the pixels ``sl`` as (p, D, 3) and (p, D, C)."""
    if d.ndim == 3:
        return d[sl], w[sl]
    p = sl.stop - sl.start
    return np.broadcast_to(d, (p, *d.shape)), np.broadcast_to(w, (p, *w.shape))


def _assemble_direct(basis, n, v, d, w, dt, chunk_pixels, progress=None):
    P, C, J, D = n.shape[0], w.shape[-1], basis.n_functions, d.shape[-2]
    out = np.zeros((C, P, J), dtype=dt)
    size = chunk_pixels or max(1, _BUDGET_BYTES // max(1, 8 * D * (J + 8)))
    for sl in _chunks(P, size):
        frames = tangent_frame(n[sl])  # (p, 3, 3)
        dd, ww = _per_pixel(d, w, sl)
        wi = np.einsum("pij,pdj->pdi", frames, dd)  # (p, D, 3)
        wo = np.einsum("pij,pj->pi", frames, v[sl])  # (p, 3)
        p = wi.shape[0]
        vals = basis.eval(wi.reshape(-1, 3), np.repeat(wo, D, axis=0)).reshape(p, D, J)
        cos = np.clip(wi[..., 2], 0.0, None)  # (p, D)
        out[:, sl, :] = np.einsum("pdc,pd,pdj->cpj", ww, cos, vals)
        _report(progress, sl)
    return out


def _assemble_paper_numpy(basis: PaperBasis, n, v, d, w, dt, chunk_pixels, progress=None):
    """The paper rows by numpy array expressions: the baseline `_assemble_paper` replaced
    (kept for bench/bench_reconstruct_speed.py and the equality test)."""
    P, C = n.shape[0], w.shape[-1]
    K, L, D = basis.n_cosines, basis.n_bands, d.shape[-2]
    _, ms = sh_index(L)
    out = np.zeros((C, P, K, basis.n_lm), dtype=dt)
    size = chunk_pixels or max(1, _BUDGET_BYTES // max(1, 8 * D * (2 * (K + L) + 6)))
    for sl in _chunks(P, size):
        nn, vv = n[sl], v[sl]
        if d.ndim == 3:  # per-pixel (near-field) lighting
            mu = np.einsum("pj,pdj->pd", nn, d[sl])
            mv = np.einsum("pj,pdj->pd", vv, d[sl])
            wt = np.moveaxis(w[sl], 2, 0).astype(dt)  # (C, p, D)
        else:
            mu = nn @ d.T  # (p, D) cos theta_i
            mv = vv @ d.T  # (p, D) w_i . v
            wt = w.T.astype(dt)[:, None, :]  # (C, 1, D)
        muo = np.sum(nn * vv, axis=1)  # (p,) cos theta_o
        denom = np.sqrt(np.clip(1.0 - mu * mu, 0.0, None))
        denom = denom * np.sqrt(np.clip(1.0 - muo * muo, 0.0, None))[:, None]
        nu = np.divide(mv - mu * muo[:, None], denom, out=np.ones_like(mu), where=denom > 1e-300)
        nu = np.clip(nu, -1.0, 1.0)
        cplus = np.clip(mu, 0.0, None)
        x = np.moveaxis(chebyshev_cos(np.clip(mu, -1.0, 1.0), K), 0, 1) * cplus[:, None, :]
        y = np.moveaxis(chebyshev_cos(nu, L), 0, 2)  # (p, D, M)
        x = x.astype(dt, copy=False)
        y = np.ascontiguousarray(y, dtype=dt)
        plm = sh_legendre(np.clip(muo, -1.0, 1.0), L).T * (muo > 0)[:, None]  # (p, n_lm)
        for c in range(C):
            mom = np.matmul(x * wt[c][:, None, :], y)  # (p, K, M)
            out[c, sl] = mom[:, :, ms] * plm[:, None, :].astype(dt)
        _report(progress, sl)
    return out.reshape(C, P, basis.n_functions)


def _assemble_paper(basis: PaperBasis, n, v, d, w, dt, chunk_pixels, progress=None):
    """The paper rows by the compiled loop `reconstruct.kernels.paper_rows`, pixel blocks on
    threads (the loop releases the GIL)."""
    P, C = n.shape[0], w.shape[-1]
    K, L = basis.n_cosines, basis.n_bands
    _, ms = sh_index(L)
    muo = np.sum(n * v, axis=1)
    plm = np.ascontiguousarray((sh_legendre(np.clip(muo, -1.0, 1.0), L) * (muo > 0)).T)
    dd = d if d.ndim == 3 else d[None]
    ww = w if w.ndim == 3 else w[None]
    out = np.zeros((C, P, K, basis.n_lm), dtype=np.float64)
    size = chunk_pixels or 256

    def arr(x):
        return np.require(x, dtype=np.float64, requirements=["C", "W"])

    def rows(sl: slice) -> np.ndarray:
        block = np.zeros((C, sl.stop - sl.start, K, basis.n_lm))
        q = sl if dd.shape[0] > 1 else slice(0, 1)
        paper_rows(arr(n[sl]), arr(v[sl]), arr(dd[q]), arr(ww[q]), K, L,
                   np.ascontiguousarray(ms, dtype=np.int64), plm[sl], block)  # fmt: skip
        return block

    # one BLAS thread per pixel thread: BLAS's own threads under ours ran 2x slower on 2 cores
    with threadpool_limits(limits=1, user_api="blas"), ThreadPoolExecutor(_cores()) as pool:
        for sl, block in zip(list(_chunks(P, size)), pool.map(rows, _chunks(P, size)), strict=True):
            out[:, sl] = block
            _report(progress, sl)
    return out.reshape(C, P, basis.n_functions).astype(dt, copy=False)


def _assemble_halfdiff(
    basis: HalfDiffBasis | HalfDiffThetaDBasis, n, v, d, w, dt, chunk_pixels, progress=None
):
    P, C = n.shape[0], w.shape[-1]
    out = np.zeros((C, P, basis.n_functions), dtype=np.float64)
    size = chunk_pixels or 512  # the kernel needs no working memory; blocks pace the progress

    def rows(sl: slice) -> np.ndarray:
        block = np.zeros((C, sl.stop - sl.start, basis.n_functions))
        dd, ww = (d[sl], w[sl]) if d.ndim == 3 else (d, w)
        halfdiff_rows_into(tangent_frame(n[sl]), v[sl], dd, ww, basis, block)
        return block

    # the compiled loop releases the GIL: one thread per core, blocks in order
    with ThreadPoolExecutor(max_workers=_cores()) as pool:
        for sl, block in zip(list(_chunks(P, size)), pool.map(rows, _chunks(P, size)), strict=True):
            out[:, sl] = block
            _report(progress, sl)
    return out.astype(dt, copy=False)


def halfdiff_radiance(basis, n, v, d, w, coef) -> np.ndarray:
    """Radiance (P, 3) ``A[c] @ coef[c]`` of a halfdiff-family basis with coefficients coef
    (3, J) at unit normals n, views v (P, 3) under terms d, w (shared or per pixel), without
    storing A: the compiled loop in its rendering mode, pixel blocks on threads."""
    P = n.shape[0]
    out = np.zeros((P, coef.shape[0]))

    def block(sl: slice) -> np.ndarray:
        rad = np.zeros((sl.stop - sl.start, coef.shape[0]))
        dd, ww = (d[sl], w[sl]) if d.ndim == 3 else (d, w)
        halfdiff_rows_into(tangent_frame(n[sl]), v[sl], dd, ww, basis, None, coef, rad)
        return rad

    size = max(512, -(-P // (4 * _cores())))
    with ThreadPoolExecutor(max_workers=_cores()) as pool:
        for sl, rad in zip(list(_chunks(P, size)), pool.map(block, _chunks(P, size)), strict=True):
            out[sl] = rad
    return out


def _cores() -> int:
    """Threads for the compiled loops: ``RIG_NUM_THREADS`` if set, else the usable cores."""
    env = os.environ.get("RIG_NUM_THREADS", "").strip()
    if env:
        if not env.isdigit() or int(env) < 1:
            raise ConfigError(f"RIG_NUM_THREADS={env!r} is not allowed; use a whole number >= 1")
        return int(env)
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


__all__ = ["assemble", "assemble_direct", "lighting_terms", "select_pixels"]
