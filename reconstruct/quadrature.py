"""Hierarchical environment quadrature: bright texels kept, dim ones merged (issue 14; pure numpy).

A lat-long map's quadrature has one term per texel (8192 at 64 x 128), and every term costs
the same in the render and the system matrix, however little light it carries. `merge_dim_texels`
walks a quadtree of square texel blocks (at most ``max_block`` texels a side): a block whose
energy (sum of L dw over channels) is at most ``threshold`` times the map's total becomes one
term (its energy-weighted mean direction, the sum of its weights per channel: the power is
kept exactly), a brighter block is split into four, down to single texels, kept as they are.
Texels that carry no light are dropped (they contribute exactly nothing).

The error this makes depends on what is integrated (a sharp lobe sees a merged block as a point
source), so it is measured, not assumed: `choose_threshold` tries thresholds from the coarsest
down and keeps the first whose measured relative RMSE against the full quadrature, on sample
pixels the caller renders (or sample system-matrix rows), is within the bound.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from reconstruct.envmap import Environment, PointLights
from reconstruct.system import assemble

#: thresholds tried by `choose_threshold`, coarsest first (0: the full quadrature)
THRESHOLDS = (1e-2, 3e-3, 1e-3, 3e-4, 1e-4, 3e-5, 1e-5, 0.0)
MAX_BLOCK = 16


def merge_dim_texels(env: Environment, threshold: float, max_block: int = MAX_BLOCK) -> PointLights:
    """The quadrature of ``env`` with dim texel blocks merged (module docstring) as
    `PointLights` (directions (K, 3), weights (K, C)); ``threshold`` 0 keeps every lit texel."""
    H, W = env.height, env.width
    w = env.weighted.reshape(H, W, -1)
    energy = np.clip(w, 0.0, None).sum(axis=2)
    dirs = env.directions.reshape(H, W, 3)
    limit = float(threshold) * float(energy.sum())
    out_d: list[np.ndarray] = []
    out_w: list[np.ndarray] = []
    singles = np.zeros((H, W), dtype=bool)

    def visit(r0: int, c0: int, size: int) -> None:
        r1, c1 = min(H, r0 + size), min(W, c0 + size)
        e = energy[r0:r1, c0:c1]
        total = float(e.sum())
        if total <= 0.0 and not np.any(w[r0:r1, c0:c1]):
            return
        if size == 1:
            singles[r0, c0] = True
        elif total <= limit:
            s = np.einsum("ij,ijk->k", e, dirs[r0:r1, c0:c1])
            norm = float(np.linalg.norm(s))
            if norm <= 0.0:  # no positive energy to weight by: keep the texels
                singles[r0:r1, c0:c1] = True
                return
            out_d.append(s / norm)
            out_w.append(w[r0:r1, c0:c1].reshape(-1, w.shape[2]).sum(axis=0))
        else:
            half = (size + 1) // 2
            for dr in (0, half):
                for dc in (0, half):
                    if r0 + dr < r1 and c0 + dc < c1:
                        visit(r0 + dr, c0 + dc, half)

    for r in range(0, H, max_block):
        for c in range(0, W, max_block):
            visit(r, c, max_block)
    keep = singles & np.any(w != 0.0, axis=2)
    d = np.concatenate([np.array(out_d).reshape(-1, 3), dirs[keep]])
    ww = np.concatenate([np.array(out_w).reshape(-1, w.shape[2]), w[keep]])
    return PointLights(d, ww)


#: texels carrying more than this fraction of a map's energy (a sun: one 64 x 128 texel of the
#: "sunny" sun holds ~10%; a studio softbox texel < 1%) are split into SUB_TEXELS x SUB_TEXELS
#: sub-texels of their own solid angle by `split_bright_texels`
BRIGHT_TEXEL = 1e-2
SUB_TEXELS = 8


def split_bright_texels(
    env: Environment, bright: float = BRIGHT_TEXEL, k: int = SUB_TEXELS
) -> PointLights:
    """The quadrature of ``env``'s piecewise-constant radiance with its bright texels (more than
    ``bright`` of the map's energy: a sun) split into ``k`` x ``k`` sub-texels (their shares of
    the texel's solid angle exact, so the power is kept to rounding), as `PointLights`. One term per texel treats
    a sun texel as a point: a GGX lobe of alpha 0.05 under the 2 deg sun of a 64 x 128 map
    renders 2.4% (RMSE) off the integral of the same map (measured against it with every
    texel replicated 8 x 8); split 8 x 8, 0.05%."""
    H, W = env.height, env.width
    w = env.weighted.reshape(H, W, -1)
    e = np.clip(w, 0.0, None).sum(axis=2)
    lit = e > float(bright) * e.sum()
    keep = ~lit & np.any(w != 0, axis=2)
    dirs, wts = [env.directions.reshape(H, W, 3)[keep]], [w[keep]]
    o = (np.arange(k) + 0.5) / k
    for i, j in np.argwhere(lit):
        th, ph = np.pi * (i + o) / H, 2 * np.pi * (j + o) / W
        edge = np.pi * (i + np.arange(k + 1) / k) / H
        sa = np.cos(edge[:-1]) - np.cos(edge[1:])  # (k,) per sub-row, in the texel's share
        sa = sa / (k * sa.sum()) * env.solid_angles[i * W + j]
        st = np.sin(th)[:, None]
        d = np.stack(np.broadcast_arrays(st * np.sin(ph), np.cos(th)[:, None], -st * np.cos(ph)),
                     -1)  # fmt: skip
        dirs.append(d.reshape(-1, 3))
        wts.append(np.repeat(sa, k)[:, None] * env.radiance[i, j][None, :])
    return PointLights(np.concatenate(dirs), np.concatenate(wts))


def reference_lighting(env: Environment, threshold: float = 1e-4) -> PointLights:
    """`merge_dim_texels` at ``threshold`` with its bright single texels replaced by their
    `split_bright_texels` sub-texels: a converged quadrature of the piecewise-constant map at a
    fraction of the texel count (measured on a 64 x 128 "sunny" map, GGX alpha 0.05, pixel
    centres of a sphere: 0.1% RMSE from every texel split, with 4817 of 8570 terms)."""
    merged = merge_dim_texels(env, threshold)
    full = split_bright_texels(env)
    total = float(np.clip(env.weighted, 0.0, None).sum())
    bright = np.clip(merged.weighted, 0.0, None).sum(axis=1) > BRIGHT_TEXEL * total
    texel = np.clip(env.weighted, 0.0, None).sum(axis=1)
    n_sub = SUB_TEXELS**2 * int(np.sum(texel > BRIGHT_TEXEL * total))  # split's last terms
    first = full.directions.shape[0] - n_sub  # (with no bright texel: none; x[-0:] is all)
    return PointLights(
        np.concatenate([merged.directions[~bright], full.directions[first:]]),
        np.concatenate([merged.weighted[~bright], full.weighted[first:]]),
    )


def choose_threshold(
    env: Environment,
    error_of: Callable[[PointLights], float],
    bound: float,
    thresholds=THRESHOLDS,
) -> tuple[PointLights | Environment, float, float, list[tuple[float, int, float]]]:
    """The coarsest merged quadrature whose measured error ``error_of(lighting)`` (a relative
    RMSE against the full quadrature, computed by the caller on its own sample) is at most
    ``bound``. Returns (lighting, threshold, error, [(threshold, terms, error) tried]); the
    full map itself (error 0) when no threshold passes."""
    tried: list[tuple[float, int, float]] = []
    for t in thresholds:
        if t <= 0.0:
            break
        lights = merge_dim_texels(env, t)
        err = float(error_of(lights))
        tried.append((t, lights.directions.shape[0], err))
        if err <= bound:
            return lights, t, err, tried
    return env, 0.0, 0.0, tried


def merged_for_rows(
    basis,
    normals: np.ndarray,
    views: np.ndarray | None,
    env: Environment,
    bound: float,
    *,
    sample: int = 1024,
    rng=0,
) -> tuple[PointLights | Environment, dict]:
    """The coarsest merged quadrature of ``env`` whose system-matrix rows (`reconstruct.system.
    assemble` with ``basis``) on ``sample`` random pixels of ``normals`` (P, 3) / ``views`` are
    within relative RMSE ``bound`` of the full quadrature's. Returns (lighting, JSON-able
    record of the choice: threshold, terms, measured error, tried)."""
    n = np.asarray(normals, dtype=float)
    pick = np.sort(np.random.default_rng(rng).choice(n.shape[0], min(sample, n.shape[0]), False))
    vs = None if views is None else np.asarray(views)[pick]
    full = assemble(basis, n[pick], vs, env)
    lights, t, err, tried = choose_threshold(
        env, lambda q: rel_rmse(assemble(basis, n[pick], vs, q), full), bound
    )
    terms = int(lights.directions.shape[0]) if t > 0 else int(np.sum(np.any(env.weighted != 0, 1)))
    record = {"threshold": t, "terms": terms, "texels": int(env.directions.shape[0]),
              "row_error": err, "bound": bound, "sample_pixels": int(pick.size),
              "tried": [list(x) for x in tried]}  # fmt: skip
    return lights, record


def rel_rmse(a: np.ndarray, ref: np.ndarray) -> float:
    """sqrt(mean (a - ref)^2) / sqrt(mean ref^2) (0 for a zero reference)."""
    den = float(np.sqrt(np.mean(np.square(ref))))
    return float(np.sqrt(np.mean(np.square(a - ref))) / den) if den > 0 else 0.0


__all__ = [
    "BRIGHT_TEXEL",
    "MAX_BLOCK",
    "SUB_TEXELS",
    "THRESHOLDS",
    "choose_threshold",
    "merge_dim_texels",
    "merged_for_rows",
    "reference_lighting",
    "rel_rmse",
    "split_bright_texels",
]
