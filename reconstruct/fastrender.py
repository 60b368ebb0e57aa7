"""Fast paths of `reconstruct.render` (issue 14): fitted BRDFs through the compiled system-matrix
loops, and the reflectance map for distant lighting and one view direction (pure numpy + numba).

Compiled rows: a `FittedBRDF` in a basis with a compiled assembly (``paper``, ``halfdiff``,
``halfdiff_td``) renders as ``A[c, p, :] @ coefficients[c]``: the same quadrature as ``eval`` on
every (pixel, direction) pair, exact to rounding, without the numpy temporaries. The halfdiff
loop dots each point's basis values with the coefficients in place (no rows are stored); the
paper rows are assembled on blocks of pixels and multiplied.

Reflectance map: under distant lighting and one view direction v a pixel's radiance depends on
its normal only. The visible hemisphere of normals (n . v > 0) is mapped onto the square
[-1, 1]^2 by the hemi-octahedral map (u, w) = (x, y) / (|x| + |y| + z) in the frame of v,
(a, b) = (u + w, u - w); the square's boundary is the silhouette n . v = 0. The exact renderer
runs on the G x G cell centres, pixels are interpolated bicubically (Catmull-Rom, `reconstruct.kernels.bicubic_lookup`: at
G = 96 under a 64 x 128 map, 0.06% relative RMSE for a GGX metal of roughness 0.2 where
bilinear interpolation gave 0.57%). Pixels in the outer half cell
(no four nodes around them: the silhouette band) and pixels facing away are rendered exactly.
The interpolation error is measured, not assumed: `CHECK_PIXELS` pixels drawn at random (fixed
seed) are rendered exactly too; the map is accepted when their relative RMSE is at most
tolerance / `SAFETY` (the sample estimates the whole image's error; the factor leaves room for
its sampling spread), else the grid is refined along `GRIDS`, and when no grid passes (or a grid
would cost as much as the pixels) every pixel is rendered exactly.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from reconstruct.bases import HalfDiffBasis, HalfDiffThetaDBasis, PaperBasis
from reconstruct.envmap import Environment, PointLights
from reconstruct.fit import FittedBRDF
from reconstruct.frames import tangent_frame
from reconstruct.kernels import bicubic_lookup
from reconstruct.quadrature import choose_threshold, rel_rmse
from reconstruct.system import _assemble_paper, assemble, halfdiff_radiance

#: grid sizes tried in order (nodes G x G); each costs G^2 exact pixels
GRIDS = (96, 192, 384)
#: default bound on the map's relative RMSE against the exact per-pixel render
MAP_TOLERANCE = 4e-3
#: texels holding more than this fraction of the map's energy (at most BRIGHT_MOST of them)
#: are rendered at every pixel, not through the map: a sun's highlight is too sharp for it
BRIGHT_FRACTION = 2e-3
BRIGHT_MOST = 64
#: the measured check error must be below tolerance / SAFETY, the merged quadrature's alone
#: below QUADRATURE_SHARE of that
SAFETY = 2.0
QUADRATURE_SHARE = 0.9
CHECK_PIXELS = 1024
#: pixels per block of the compiled-rows path: at least ROW_BLOCK, A (C x block x J float64)
#: of at most ROW_VALUES values
ROW_BLOCK = 2048
ROW_VALUES = 1 << 22


def has_compiled_rows(brdf) -> bool:
    """True for a `FittedBRDF` whose basis has a compiled assembly."""
    return isinstance(brdf, FittedBRDF) and (
        isinstance(brdf.basis, (PaperBasis, HalfDiffBasis, HalfDiffThetaDBasis))
        or hasattr(brdf.basis, "parts")
    )


def row_block(brdf) -> int:
    """Pixels per block of `render_rows` for a fitted BRDF."""
    return max(ROW_BLOCK, ROW_VALUES // (3 * brdf.basis.n_functions))


def render_rows(brdf, normals: np.ndarray, views: np.ndarray | None, dirs, weights) -> np.ndarray:
    """Radiance (P, 3) of a fitted BRDF (`has_compiled_rows`) at unit normals (P, 3), unit views
    (P, 3) or None (orthographic), under quadrature terms dirs (D, 3), weights (D, C) shared by
    every pixel or (P, K, 3), (P, K, C) per pixel (near lights): rows times coefficients."""
    n = np.ascontiguousarray(normals, dtype=float)
    v = np.broadcast_to([0.0, 0.0, 1.0], n.shape) if views is None else views
    v = np.ascontiguousarray(v, dtype=float)
    if hasattr(brdf.basis, "parts"):  # reconstruct.hybrid: the base's rows + the residual's
        base, residual = brdf.basis.parts()
        coef = np.broadcast_to(brdf.coefficients, (3, brdf.basis.n_functions))
        rows = base.rows(n, v, dirs, weights)  # (C, P, J of the base block)
        nb = base.n_functions
        out = np.einsum("cpj,cj->pc", np.broadcast_to(rows, (3, *rows.shape[1:])), coef[:, :nb])
        return out + halfdiff_radiance(residual, n, v, dirs, weights,
                                       np.ascontiguousarray(coef[:, nb:]))  # fmt: skip
    if not isinstance(brdf.basis, PaperBasis):
        coef = np.broadcast_to(brdf.coefficients, (3, brdf.basis.n_functions))
        return halfdiff_radiance(brdf.basis, n, v, dirs, weights, coef)
    coef = np.broadcast_to(brdf.coefficients, (3, brdf.basis.n_functions))
    out = np.zeros((n.shape[0], 3))
    block = row_block(brdf)
    for s in range(0, n.shape[0], block):
        sl = slice(s, min(n.shape[0], s + block))
        d, w = (dirs[sl], weights[sl]) if np.ndim(dirs) == 3 else (dirs, weights)
        A = _assemble_paper(brdf.basis, n[sl], v[sl], d, w, np.float64, None)  # (C, p, J)
        if A.shape[0] == 1:
            out[sl] = A[0] @ coef.T
        else:
            out[sl] = np.einsum("cpj,cj->pc", A, coef)
    return out


@dataclass(frozen=True)
class MapReport:
    """How `render_by_map` rendered. ``grid`` G of the accepted G x G map (0: none, every pixel
    exact); ``error`` the measured relative RMSE on the check pixels against the exact render
    with the full quadrature (nan when nothing was measured); ``terms`` the lighting terms used
    (``threshold`` of `reconstruct.quadrature.merge_dim_texels`, 0: the full quadrature, with
    its own measured ``quadrature_error``); ``bright_texels`` rendered at every pixel;
    ``check_pixels``; ``exact_pixels`` (silhouette band,
    checks, or all); ``tried`` the grids tried with their errors; ``reason`` in words."""

    grid: int
    error: float
    terms: int
    threshold: float
    quadrature_error: float
    bright_texels: int
    check_pixels: int
    exact_pixels: int
    tried: tuple[tuple[int, float], ...]
    reason: str


def hemioct_coordinates(local: np.ndarray) -> np.ndarray:
    """Square coordinates (..., 2) in [-1, 1]^2 of unit vectors (..., 3) with z >= 0."""
    s = np.abs(local[..., 0]) + np.abs(local[..., 1]) + local[..., 2]
    s = np.where(s > 0, s, 1.0)
    u, w = local[..., 0] / s, local[..., 1] / s
    return np.stack([u + w, u - w], axis=-1)


def hemioct_directions(ab: np.ndarray) -> np.ndarray:
    """Unit vectors (..., 3) (z >= 0) of square coordinates (..., 2): the inverse map."""
    u = 0.5 * (ab[..., 0] + ab[..., 1])
    w = 0.5 * (ab[..., 0] - ab[..., 1])
    z = 1.0 - np.abs(u) - np.abs(w)
    d = np.stack([u, w, z], axis=-1)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def split_bright(env: Environment, fraction: float = BRIGHT_FRACTION, most: int = BRIGHT_MOST):
    """(bright texels as `PointLights` or None, the environment without them): the at most
    ``most`` brightest texels each holding more than ``fraction`` of the map's energy."""
    w = env.weighted
    energy = np.clip(w, 0.0, None).sum(axis=1)
    order = np.argsort(energy)[::-1][:most]
    bright = order[energy[order] > fraction * energy.sum()]
    if bright.size == 0:
        return None, env
    dim = env.radiance.reshape(-1, env.radiance.shape[2]).copy()
    dim[bright] = 0.0
    lights = PointLights(env.directions[bright], w[bright])
    return lights, Environment(dim.reshape(env.radiance.shape))


def render_by_map(
    exact_for: Callable[[object], Callable[[np.ndarray], np.ndarray]],
    lighting,
    normals: np.ndarray,
    view: np.ndarray,
    *,
    tolerance: float = MAP_TOLERANCE,
    grids=GRIDS,
    check_pixels: int = CHECK_PIXELS,
) -> tuple[np.ndarray, MapReport]:
    """Radiance (P, 3) at unit normals (P, 3) seen from one unit view direction (3,) under
    distant ``lighting``, from the exact per-pixel renderer ``exact_for(lighting)(normals (m, 3))
    -> (m, 3)``, by a reflectance map with its measured error (module docstring). An
    `Environment`'s brightest texels (`split_bright`) are rendered exactly at every pixel, the
    rest through the map, its quadrature merged by `reconstruct.quadrature.choose_threshold`
    within QUADRATURE_SHARE x tolerance / SAFETY on the check
    pixels; the sum has to meet tolerance / SAFETY
    on the same pixels against the exact render with the full quadrature."""
    n = np.asarray(normals, dtype=float)
    frame = tangent_frame(np.asarray(view, dtype=float))  # rows t, b, v
    local = n @ frame.T
    P = n.shape[0]
    front = np.flatnonzero(local[:, 2] > 0)
    full = exact_for(lighting)
    terms = np.asarray(lighting.directions).shape[0]
    if front.size < 4 * grids[0] ** 2:
        values = full(n[front])
        out = np.zeros((P, values.shape[1]))
        out[front] = values
        return out, MapReport(0, float("nan"), terms, 0.0, 0.0, 0, 0, front.size, (),
                              "exact per pixel: too few pixels for a map")  # fmt: skip
    ab = hemioct_coordinates(local[front])
    pick = np.random.default_rng(0).choice(front.size, min(check_pixels, front.size), False)
    checks = np.sort(front[pick])
    truth = full(n[checks])
    out = np.zeros((P, truth.shape[1]))  # radiance (3) or any other per-pixel values
    bright, rest_light = None, lighting
    if isinstance(lighting, Environment):
        bright, rest_light = split_bright(lighting)
    sharp = (
        (lambda nn: np.zeros((nn.shape[0], out.shape[1]))) if bright is None else exact_for(bright)
    )
    sharp_checks = sharp(n[checks])
    fast, threshold, q_err = exact_for(rest_light), 0.0, 0.0
    if isinstance(rest_light, Environment):
        merged, threshold, q_err, _ = choose_threshold(
            rest_light,
            lambda q: rel_rmse(exact_for(q)(n[checks]) + sharp_checks, truth),
            QUADRATURE_SHARE * tolerance / SAFETY,
        )
        if threshold > 0.0:
            fast, terms = exact_for(merged), merged.directions.shape[0]
    n_bright = 0 if bright is None else bright.directions.shape[0]
    tried: list[tuple[int, float]] = []
    for G in grids:
        if G * G > P // 2:
            break
        g = (ab + 1.0) * (0.5 * G) - 0.5  # continuous node index, centres at integers
        inner = np.all((g >= 0.0) & (g <= G - 1.0), axis=1)
        on_map = front[inner]
        c = -1.0 + (2.0 * np.arange(G) + 1.0) / G
        nodes = hemioct_directions(np.stack(np.meshgrid(c, c, indexing="ij"), axis=-1))
        table = fast(nodes.reshape(-1, 3) @ frame).reshape(G, G, -1)
        values = np.empty((int(inner.sum()), out.shape[1]))
        bicubic_lookup(table, np.ascontiguousarray(g[inner]), values)
        at = np.isin(checks, on_map)
        # checks off the map are rendered exactly (with the merged quadrature)
        approx = sharp_checks.copy()
        approx[at] += values[np.searchsorted(on_map, checks[at])]
        if not at.all():
            approx[~at] += fast(n[checks[~at]])
        err = rel_rmse(approx, truth)
        tried.append((G, err))
        if err <= tolerance / SAFETY:
            out[on_map] = values
            rest = np.setdiff1d(front, on_map, assume_unique=True)
            if rest.size:
                out[rest] = fast(n[rest])
            if bright is not None:
                out[front] += sharp(n[front])
            out[checks] = truth
            report = MapReport(G, err, terms, threshold, q_err, n_bright, checks.size,
                               rest.size + checks.size, tuple(tried),
                               f"reflectance map {G}x{G} over normals ({terms} merged lighting "
                               f"terms) + {n_bright} bright texels per pixel, measured relative "
                               f"RMSE {err:.1e} on {checks.size} pixels")  # fmt: skip
            return out, report
    out[front] = fast(n[front]) + sharp(n[front])
    out[checks] = truth
    why = "no grid met the bound" if tried else "too few pixels for a finer map"
    return out, MapReport(0, q_err, terms, threshold, q_err, n_bright, checks.size, front.size,
                          tuple(tried), f"exact per pixel ({why}), {terms} merged lighting "
                          f"terms + {n_bright} bright texels")  # fmt: skip


def assemble_by_map(basis, normals: np.ndarray, view, lighting, *, tolerance: float):
    """System matrix (C, P, J) of unit normals (P, 3) seen from one view direction (3,) (None:
    orthographic) under distant ``lighting``, by `render_by_map` on the rows (each row is a
    function of the normal alone): bright texels exactly at every pixel, the rest through the
    map, the whole within relative RMSE ``tolerance`` / SAFETY of the exact rows on the check
    pixels (else exact). Returns (A, `MapReport`)."""
    v = np.array([0.0, 0.0, 1.0]) if view is None else np.asarray(view, dtype=float)
    n = np.asarray(normals, dtype=float)

    def exact_for(light):
        def rows(nn: np.ndarray) -> np.ndarray:
            A = assemble(basis, nn, None if view is None else np.broadcast_to(v, nn.shape), light)
            return A.transpose(1, 0, 2).reshape(nn.shape[0], -1)

        return rows

    flat, report = render_by_map(exact_for, lighting, n, v, tolerance=tolerance)
    J = basis.n_functions
    return np.ascontiguousarray(flat.reshape(n.shape[0], -1, J).transpose(1, 0, 2)), report


__all__ = [
    "GRIDS",
    "MAP_TOLERANCE",
    "MapReport",
    "assemble_by_map",
    "has_compiled_rows",
    "hemioct_coordinates",
    "hemioct_directions",
    "render_by_map",
    "render_rows",
    "row_block",
    "split_bright",
]
