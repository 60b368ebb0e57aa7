"""Spatially varying BRDFs: a per-pixel diffuse albedo map plus K basis materials with per-pixel
non-negative weights (Goldman et al. 2005, "Shape and spatially-varying BRDFs from photometric
stereo"; Lensch et al. 2003, "Image-based reconstruction of spatial appearance and geometric
detail").

At pixel p of view v (a pixel grid: one turntable angle, or the one view of an imported set)

    rho_p(wi, wo) = a_p / pi + sum_k w_pk S_k(wi, wo),   S_k = basis @ X_k,  a_p >= 0, w_pk >= 0

a_p (C,) the diffuse albedo, S_k a material's specular part, sparse in the fit's basis (one SpaRSA
lasso per colour channel, the basis' own L1 weights). The image formation is linear in a_p for
fixed S and in X for fixed w, so (`fit_spatial`):

* ``K = 1`` (w = 1, "albedo"): exact and not alternating. Each pixel's albedo is eliminated in
  closed form (least squares over its frames), which projects the pixel's rows onto the
  complement of its Lambertian shading l_p; X is then one lasso on the projected normal
  equations ``sum_p A_p^T (I - l_p l_p^T / l_p^T l_p) A_p`` (SpaRSA on a `Gram`), and
  a_p = max(0, l_p^T (b_p - A_p x) / l_p^T l_p).
* ``K >= 2`` ("materials:K"): alternation. Weights step: per pixel a non-negative least squares
  in (a_p, w_p) over its frames and channels (scipy nnls). Materials step: the K materials
  jointly, a_p eliminated as above, on the normal equations in K J unknowns per channel. The
  weights sum to 1 at every pixel (a mixture of the materials; this also fixes the scale
  between w and S, which L1 on X alone would let drift) and are initialised from the K = 1 fit
  (k-means on each pixel's gains of its sharp and broad parts, `_initial_weights`).
  The first steps assign each pixel its single best material (clustering, as Lensch et al.
  do) until no pixel changes, then the weights are continuous. The objective (half the
  weighted squared residual plus the L1 term) is recorded per iteration (``history``, for the
  convergence plot) and the best iterate is kept.

The Lambertian function of the basis is left out of the materials (`lambertian_functions`: it
would be collinear with the albedo), and the L1 penalty falls on X only; a material's broad lobe
and the albedo still trade a few percent of diffuse level (docs/benchmarks.md). Rows are the frames' weighted rows (`reconstruct.multiframe.frame_rows`: the
system matrix of `reconstruct.system.assemble`, NearLights per-pixel terms, inverse noise
variance weights); the Lambertian shading is `lambert_shading` of the same lighting, weighted the
same way. Every frame of a view holds the same pixels in the same order; a pixel that is not
valid in one frame (clipped, near black, in shadow) has weight 0 there (`Frame`), so it drops
out of that frame only.

`select_spatial` compares models by the median relative RMSE of held-out frames (folds of whole
frames: held-out lighting) and adds materials while each one lowers it by more than
`SELECTION_MARGIN`; `photometric_stereo` and `lambertian_albedo` are the Lambertian baseline
(per-pixel albedo x n.l, normals from the training frames or given); `render_spatial` renders a
fit as a sum of per-component renders. Pure numpy/scipy: no files, no printing.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from reconstruct.blas import narrow_product_threads
from reconstruct.brdf import Lambert
from reconstruct.envmap import NearLights, PointLights
from reconstruct.fit import _samples
from reconstruct.frames import from_spherical, half_diff_to_io
from reconstruct.multiframe.frames import Frame, get_frame
from reconstruct.multiframe.normal_equations import frame_rows
from reconstruct.nonnegative import nonnegative_refit
from reconstruct.render import render
from reconstruct.sparsa import Gram, sparsa
from reconstruct.system import lighting_terms
from rig.errors import ConfigError, InputError

#: the spatial models `parse_spatial` accepts (``materials:K`` with K >= 2 as well)
SPATIAL_CHOICES = ("off", "albedo", "auto", "materials:K")
MAX_MATERIALS = 4
#: ``auto`` tries K = 1 .. AUTO_MAX_MATERIALS materials beside the homogeneous fit
AUTO_MAX_MATERIALS = 3
#: a more complex model is chosen only when it lowers the held-out error by more than this
#: fraction of the simpler one's (parsimony: a per-pixel map costs 3 unknowns per pixel)
SELECTION_MARGIN = 0.05
#: lambda fractions (of lambda_max) tried for the spatial fits, largest first
SPATIAL_LAMBDA_GRID = (1e-2, 3e-3, 1e-3, 3e-4, 1e-4, 3e-5, 1e-5)
#: ... and for the homogeneous candidate (the multi-frame fit's grid reaches 1e-6: its default
#: session fit takes 1e-6)
HOMOGENEOUS_LAMBDA_GRID = (1e-2, 1e-3, 1e-4, 1e-5, 1e-6)
MAX_ALTERNATIONS = 30
MAX_HARD_STEPS = 10
#: `sharp_functions`: the theta_h (deg) at which a narrow lobe's function has fallen below its peak
SHARP_THETA_H_DEG = 8.0
#: the alternation stops when the objective falls by less than this fraction in one iteration
TOL_ALTERNATION = 1e-4
#: photometric stereo drops samples below this fraction of the pixel's brightest (NOTES.md)
PS_SHADOW_FRACTION = 0.05
#: weight of the sum-to-one row of `_weights_step`, relative to the pixel's specular columns
SUM_WEIGHT = 30.0
#: strength of the pull of each pixel's weights toward the mean weights (`_weights_step`)
WEIGHT_RIDGE = 1e-3


def parse_spatial(spec: str) -> tuple[str, int]:
    """``off`` -> ("off", 0), ``albedo`` -> ("albedo", 1), ``auto`` -> ("auto", 0),
    ``materials:K`` -> ("materials", K) with 1 <= K <= `MAX_MATERIALS`."""
    s = str(spec).strip().lower()
    if s == "off":
        return "off", 0
    if s == "albedo":
        return "albedo", 1
    if s == "auto":
        return "auto", 0
    if s.startswith("materials:"):
        try:
            k = int(s.split(":", 1)[1])
        except ValueError:
            k = 0
        if 1 <= k <= MAX_MATERIALS:
            return ("albedo", 1) if k == 1 else ("materials", k)
    raise ConfigError(
        f"spatial model {spec!r} is not known; valid: off, albedo, auto, materials:K with "
        f"K = 1..{MAX_MATERIALS}"
    )


def lambert_shading(normals: np.ndarray, lighting, points: np.ndarray | None = None) -> np.ndarray:
    """(P, C) radiance of a Lambertian surface of albedo 1 (rho = 1/pi) at world normals (P, 3)
    under ``lighting`` (`NearLights` need the surface points (P, 3) m)."""
    n = np.asarray(normals, dtype=float)
    d, w = lighting_terms(lighting, points)
    if isinstance(lighting, NearLights):
        cos = np.clip(np.einsum("pkj,pj->pk", d, n), 0.0, None)
        return np.einsum("pk,pkc->pc", cos, w) / math.pi
    cos = np.clip(n @ d.T, 0.0, None)
    return cos @ w / math.pi


# -- rows --------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class SpatialRows:
    """The weighted rows of every frame, grouped by view.

    views: the view keys in order; per view v: ``A[v]`` (C, F_v, P_v, J) system-matrix rows,
    ``b[v]`` (C, F_v, P_v) measurements, ``shading[v]`` (C, F_v, P_v) Lambertian shading of
    albedo 1, all scaled by sqrt(row weight); ``frames[v]`` the indices of its frames in the
    source; ``normals[v]``, ``points[v]`` (P_v, 3) (points None for distant lighting);
    ``weights[v]`` (F_v, P_v) the row weights. ``lightings``, ``names``: per source frame.
    """

    basis: Any
    views: tuple
    A: dict
    b: dict
    shading: dict
    frames: dict
    normals: dict
    points: dict
    weights: dict
    lightings: tuple
    names: tuple

    @property
    def n_channels(self) -> int:
        return next(iter(self.b.values())).shape[0]

    @property
    def n_frames(self) -> int:
        return len(self.lightings)

    def restrict(self, keep: Sequence[int]) -> SpatialRows:
        """The same rows with only source frames ``keep`` (views left without frames drop)."""
        keep_set = {int(i) for i in keep}
        out = {k: {} for k in ("A", "b", "shading", "frames", "weights")}
        views = []
        for v in self.views:
            sel = [j for j, i in enumerate(self.frames[v]) if i in keep_set]
            if not sel:
                continue
            views.append(v)
            out["A"][v] = self.A[v][:, sel]
            out["b"][v] = self.b[v][:, sel]
            out["shading"][v] = self.shading[v][:, sel]
            out["weights"][v] = self.weights[v][sel]
            out["frames"][v] = tuple(self.frames[v][j] for j in sel)
        if not views:
            raise InputError("spatial fit: no frame left after the selection")
        return SpatialRows(self.basis, tuple(views), out["A"], out["b"], out["shading"],
                           out["frames"], {v: self.normals[v] for v in views},
                           {v: self.points[v] for v in views}, out["weights"], self.lightings,
                           self.names)  # fmt: skip


def spatial_rows(
    frames,
    basis: Any,
    view_keys: Sequence | None = None,
    *,
    progress: Callable[[int, int], object] | None = None,
    assemble: Callable | None = None,
) -> SpatialRows:
    """Assemble `SpatialRows` of a frame list or `FrameSource`. ``view_keys`` gives each frame's
    view (pixel grid), e.g. its turntable angle; None: one view. Frames of one view must hold the
    same pixels (same count and normals); their valid pixels (weight > 0) may differ."""
    n = len(frames)
    if n == 0:
        raise InputError("spatial fit: no frames")
    keys = [0] * n if view_keys is None else list(view_keys)
    if len(keys) != n:
        raise InputError(f"spatial fit: {len(keys)} view keys for {n} frames")
    acc: dict = {}
    lightings, names = [], []
    for i in range(n):
        fr: Frame = get_frame(frames, i)
        v = keys[i]
        A, b = frame_rows(fr, basis, assemble=assemble)
        s = np.sqrt(np.broadcast_to(np.asarray(fr.weight, dtype=float), (fr.n_pixels,)))
        shade = lambert_shading(fr.normals, fr.lighting, fr.points).T * s[None, :]
        if v not in acc:
            acc[v] = {"A": [], "b": [], "l": [], "f": [], "w": [], "n": fr.normals,
                      "x": fr.points}  # fmt: skip
        elif acc[v]["n"].shape != fr.normals.shape or not np.allclose(acc[v]["n"], fr.normals):
            raise InputError(
                f"spatial fit: frame {fr.name or i!r} of view {v!r} does not hold the pixels of "
                "the view's first frame; every frame of a view must show the same pixels (a "
                "pixel not valid in a frame takes weight 0 there)"
            )
        a = acc[v]
        a["A"].append(A)
        a["b"].append(b)
        a["l"].append(shade)
        a["f"].append(i)
        a["w"].append(s**2)
        lightings.append(fr.lighting)
        names.append(fr.name or f"frame {i}")
        if progress is not None:
            progress(i + 1, n)
    views = tuple(acc)
    return SpatialRows(
        basis,
        views,
        {v: np.stack(acc[v]["A"], axis=1) for v in views},
        {v: np.stack(acc[v]["b"], axis=1) for v in views},
        {v: np.stack(acc[v]["l"], axis=1) for v in views},
        {v: tuple(acc[v]["f"]) for v in views},
        {v: acc[v]["n"] for v in views},
        {v: acc[v]["x"] for v in views},
        {v: np.stack(acc[v]["w"]) for v in views},
        tuple(lightings),
        tuple(names),
    )


# -- the fit -----------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class SpatialFit:
    """A spatially varying fit: ``albedo[v]`` (P_v, C) >= 0 and ``weights[v]`` (P_v, K) >= 0 per
    view, ``materials`` (K, C, J) specular coefficients in ``basis``; ``lam`` (C,) the absolute
    lambda per channel and ``lambda_fraction``; ``history`` the objective per alternation
    iteration (one entry for K = 1); ``objective`` the final one."""

    basis: Any
    albedo: dict
    weights: dict
    materials: np.ndarray
    lam: np.ndarray
    lambda_fraction: float
    history: tuple
    views: tuple
    settings: dict = field(default_factory=dict)

    @property
    def n_materials(self) -> int:
        return int(self.materials.shape[0])

    @property
    def objective(self) -> float:
        return float(self.history[-1])


def _pixel_moments(A: np.ndarray, b: np.ndarray, ll: np.ndarray, shade: np.ndarray):
    """Per channel of one view: u_p = A_p^T l_p (P, J), t_p = A_p^T b_p - u_p l_p^T b_p / l_p^T
    l_p (P, J), the projected b^T b, and the pixels' inverse l^T l (0 where never lit)."""
    u = np.einsum("fpj,fp->pj", A, shade)
    lb = np.einsum("fp,fp->p", shade, b)
    inv = np.where(ll > 0, 1.0 / np.where(ll > 0, ll, 1.0), 0.0)
    t = np.einsum("fpj,fp->pj", A, b) - u * (lb * inv)[:, None]
    btb = float(np.sum(b * b) - np.sum(lb * lb * inv))
    return u, t, btb, inv


def _material_grams(rows: SpatialRows, weights: dict) -> list[Gram]:
    """Per channel, the normal equations in the K J material unknowns with each pixel's albedo
    eliminated (module doc), for per-view weights (P_v, K)."""
    C = rows.n_channels
    J = int(rows.basis.n_functions)
    K = next(iter(weights.values())).shape[1]
    with narrow_product_threads(K * J):  # tall, narrow products: one BLAS thread (blas.py)
        return _material_grams_of(rows, weights, C, J, K)


def _material_grams_of(rows: SpatialRows, weights: dict, C: int, J: int, K: int) -> list[Gram]:
    grams = []
    for c in range(C):
        G = np.zeros((K * J, K * J))
        h = np.zeros(K * J)
        btb = 0.0
        n_rows = 0
        for v in rows.views:
            A, b, shade = rows.A[v][c], rows.b[v][c], rows.shading[v][c]
            w = weights[v]
            ll = np.einsum("fp,fp->p", shade, shade)
            u, t, bb, inv = _pixel_moments(A, b, ll, shade)
            btb += bb
            n_rows += b.size
            flat = A.reshape(-1, J)
            for k in range(K):
                h[k * J : (k + 1) * J] = h[k * J : (k + 1) * J] + w[:, k] @ t
                for m in range(k, K):
                    wkm = w[:, k] * w[:, m]
                    blk = (flat * np.broadcast_to(wkm, A.shape[:2]).reshape(-1, 1)).T @ flat
                    blk -= (u * (wkm * inv)[:, None]).T @ u
                    G[k * J : (k + 1) * J, m * J : (m + 1) * J] += blk
                    if m != k:
                        G[m * J : (m + 1) * J, k * J : (k + 1) * J] += blk.T
        grams.append(Gram(0.5 * (G + G.T), h, max(btb, 0.0), n_rows))
    return grams


def lambertian_functions(basis) -> np.ndarray:
    """(J,) bool: the basis functions that are the constant 1/pi (the Lambertian term). They are
    left out of the materials: the albedo map is the diffuse part (a material's constant would
    be collinear with the per-pixel albedo)."""
    gen = np.random.default_rng(5)
    wi = from_spherical(np.arccos(gen.uniform(0.05, 1.0, 64)), gen.uniform(0, 2 * np.pi, 64))
    wo = from_spherical(np.arccos(gen.uniform(0.05, 1.0, 64)), gen.uniform(0, 2 * np.pi, 64))
    B = np.asarray(basis.eval(wi, wo), dtype=float)
    return np.all(np.abs(B - 1.0 / math.pi) < 1e-9, axis=0)


def _solve_materials(grams, penalty, K, fraction, free, x0=None, lam=None):
    """One lasso per channel on the material normal equations, over the ``free`` functions of
    each material: (K, C, J) and the lambdas."""
    J = penalty.size
    keep = np.tile(free, K)
    w = np.tile(penalty, K)[keep]
    X, lams = [], []
    for c, g in enumerate(grams):
        sub = Gram(g.ata[np.ix_(keep, keep)], g.atb[keep], g.btb, g.n_rows)
        start = None if x0 is None else x0[:, c, :].reshape(-1)[keep]
        kw = {"lam": float(lam[c])} if lam is not None else {"lambda_fraction": fraction}
        r = sparsa(gram=sub, weights=w, tol=1e-6, tol_objective=1e-8, max_iter=5000, x0=start,
                   **kw)  # fmt: skip
        x = np.zeros(K * J)
        x[keep] = r.x
        X.append(x.reshape(K, J))
        lams.append(r.lam)
    return np.stack(X, axis=1), np.array(lams)


def _specular_predictions(rows: SpatialRows, v, X: np.ndarray) -> np.ndarray:
    """(K, C, F, P) each material's (weighted) prediction at every row of view v."""
    return np.einsum("cfpj,kcj->kcfp", rows.A[v], X)


def _albedo_given(rows: SpatialRows, v, X, weights) -> np.ndarray:
    """(P, C) closed-form albedo of view v for materials X and weights (P, K), clipped at 0."""
    Y = np.einsum("kcfp,pk->cfp", _specular_predictions(rows, v, X), weights)
    shade = rows.shading[v]
    ll = np.einsum("cfp,cfp->cp", shade, shade)
    num = np.einsum("cfp,cfp->cp", shade, rows.b[v] - Y)
    return np.clip(np.where(ll > 0, num / np.where(ll > 0, ll, 1.0), 0.0), 0.0, None).T


def _objective(rows: SpatialRows, fit_albedo, weights, X, lam, penalty) -> float:
    total = 0.0
    for v in rows.views:
        pred = predict_rows(rows, v, fit_albedo[v], weights[v], X)
        total += 0.5 * float(np.sum((pred - rows.b[v]) ** 2))
    l1 = sum(float(lam[c]) * float(np.sum(np.tile(penalty, X.shape[0]) * np.abs(X[:, c].reshape(-1))))
             for c in range(X.shape[1]))  # fmt: skip
    return total + l1


def predict_rows(rows: SpatialRows, v, albedo: np.ndarray, weights: np.ndarray, X) -> np.ndarray:
    """(C, F, P) weighted prediction of view v's rows: albedo (P, C), weights (P, K)."""
    Y = np.einsum("kcfp,pk->cfp", _specular_predictions(rows, v, X), weights)
    return Y + rows.shading[v] * albedo.T[:, None, :]


def _weights_step(
    rows: SpatialRows, v, X, prior: np.ndarray, hard: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Per pixel of view v: (a_p (C,) >= 0, w_p (K,) >= 0 with sum_k w_pk = 1) by non-negative
    least squares, the sum held by a row of weight `SUM_WEIGHT` x the pixel's largest specular
    column norm, and the ridge ``mu ||w_p - prior||^2`` (mu = `WEIGHT_RIDGE` x the mean over
    pixels of the squared specular predictions), so a pixel whose frames show no specular takes
    the prior weights (its weights are otherwise undetermined) while the others follow their
    data. The weights are a partition of unity (a mixture of the materials, as in Goldman et
    al.), which also fixes the scale between w and S. ``hard``: each pixel takes the one material
    that fits it best (w = 1; clustering, as Lensch et al. do before their refinement).

    Every pixel's problem has C + K unknowns, so it is solved for all pixels at once
    (`batched_nnls`: the exact optimum over the active sets) on its normal equations."""
    Y = _specular_predictions(rows, v, X)  # (K, C, F, P)
    K, C, _, P = Y.shape
    shade, b = rows.shading[v], rows.b[v]
    mu = WEIGHT_RIDGE * float(np.mean(np.einsum("kcfp,kcfp->p", Y, Y))) / K
    ll = np.einsum("cfp,cfp->cp", shade, shade)
    if hard:  # the best single material per pixel (albedo in closed form, clipped)
        r = b[None] - Y  # (K, C, F, P)
        a = np.clip(np.einsum("cfp,kcfp->kcp", shade, r) / np.where(ll > 0, ll, 1.0)[None],
                    0.0, None)  # fmt: skip
        res = np.sum((r - a[:, :, None, :] * shade[None]) ** 2, axis=(1, 2))  # (K, P)
        k = np.argmin(res, axis=0)
        albedo = a[k, :, np.arange(P)]  # (P, C)
        return albedo, np.eye(K)[k]
    # normal equations of the rows [shade_c | Y_k] per pixel, the sum row and the ridge rows
    n = C + K
    G = np.zeros((P, n, n))
    h = np.zeros((P, n))
    G[:, np.arange(C), np.arange(C)] = ll.T
    G[:, :C, C:] = np.einsum("cfp,kcfp->pck", shade, Y)
    G[:, C:, :C] = G[:, :C, C:].transpose(0, 2, 1)
    G[:, C:, C:] = np.einsum("kcfp,mcfp->pkm", Y, Y)
    h[:, :C] = np.einsum("cfp,cfp->pc", shade, b)
    h[:, C:] = np.einsum("kcfp,cfp->pk", Y, b)
    norms = np.sqrt(np.einsum("kcfp,kcfp->pk", Y, Y))
    big = SUM_WEIGHT * np.maximum(np.maximum(norms.max(axis=1), math.sqrt(max(mu, 0.0))), 1e-300)
    G[:, C:, C:] += (big**2)[:, None, None] + mu * np.eye(K)[None]
    h[:, C:] += (big**2)[:, None] + mu * np.asarray(prior, float)[None, :]
    z = batched_nnls(G, h)
    return z[:, :C], z[:, C:]


def batched_nnls(G: np.ndarray, h: np.ndarray) -> np.ndarray:
    """argmin_{z >= 0} z^T G z / 2 - h^T z for every row of G (P, n, n) symmetric positive
    (semi)definite and h (P, n), n small: the least-squares solution on every support, kept
    where it is feasible; the best feasible one is the optimum (a convex problem's KKT point is
    the unconstrained optimum on its support). 2^n - 1 batched solves."""
    P, n = h.shape
    best = np.zeros((P, n))
    best_val = np.zeros(P)  # z = 0
    scale = np.maximum(np.einsum("pii->p", G), 1e-300)
    for mask in range(1, 2**n):
        idx = [i for i in range(n) if mask >> i & 1]
        Gs = G[:, idx][:, :, idx] + (1e-12 * scale)[:, None, None] * np.eye(len(idx))
        zs = np.linalg.solve(Gs, h[:, idx][..., None])[..., 0]
        feasible = np.all(zs >= 0, axis=1)
        val = -0.5 * np.einsum("pi,pi->p", h[:, idx], zs)  # at the optimum on the support
        take = feasible & (val < best_val)
        if np.any(take):
            best[take] = 0.0
            best[np.ix_(np.flatnonzero(take), idx)] = zs[take]
            best_val = np.where(take, val, best_val)
    return best


def sharp_functions(basis) -> np.ndarray:
    """(J,) bool: basis functions larger at the mirror direction (theta_h = 0) than at theta_h =
    `SHARP_THETA_H_DEG` (theta_d = 10 deg): the narrow part of a lobe."""
    th = np.radians([0.0, SHARP_THETA_H_DEG])
    wi, wo = half_diff_to_io(th, np.radians(10.0), 0.0)
    B = np.asarray(basis.eval(wi, wo), dtype=float)
    return B[0] > B[1]


def _initial_weights(rows: SpatialRows, one: SpatialFit, K: int) -> dict:
    """K groups of pixels by k-means on each pixel's (log) least-squares gains of the K = 1
    material's sharp and broad parts (`sharp_functions`) on its own residual after the K = 1
    albedo: materials differ by the width and the height of their lobes. Deterministic start:
    the pixels sorted by sharp-to-broad ratio, cut into K equal groups."""
    sharp = sharp_functions(rows.basis)
    parts = np.stack([one.materials[0] * sharp, one.materials[0] * ~sharp])  # (2, C, J)
    feats = {}
    for v in rows.views:
        Y = _specular_predictions(rows, v, parts)  # (2, C, F, P)
        r = rows.b[v] - rows.shading[v] * one.albedo[v].T[:, None, :]
        M = np.einsum("acfp,bcfp->pab", Y, Y) + 1e-12 * np.eye(2)
        g = np.linalg.solve(M, np.einsum("acfp,cfp->pa", Y, r)[..., None])[..., 0]
        feats[v] = np.log(np.clip(g, 1e-3, None))
    allf = np.concatenate(list(feats.values()))
    allf = (allf - allf.mean(axis=0)) / np.maximum(allf.std(axis=0), 1e-12)
    order = np.argsort(allf[:, 0] - allf[:, 1])
    lab = np.empty(len(allf), int)
    lab[order] = np.arange(len(allf)) * K // len(allf)
    for _ in range(100):
        centres = np.stack([allf[lab == k].mean(axis=0) if np.any(lab == k) else allf[0]
                            for k in range(K)])  # fmt: skip
        new = np.argmin(((allf[:, None, :] - centres[None]) ** 2).sum(axis=2), axis=1)
        if np.array_equal(new, lab):
            break
        lab = new
    out, start = {}, 0
    for v in rows.views:
        n = feats[v].shape[0]
        out[v] = np.eye(K)[lab[start : start + n]]
        start += n
    return out


def _check_fraction(fraction) -> float:
    f = float(fraction)
    if not 0 < f < 1:
        raise ConfigError(f"spatial fit: lambda fraction {fraction!r} must lie in (0, 1)")
    return f


def fit_spatial(
    rows: SpatialRows,
    n_materials: int = 1,
    *,
    lambda_fraction: float = 1e-3,
    max_iter: int = MAX_ALTERNATIONS,
    tol: float = TOL_ALTERNATION,
    nonnegative: bool = True,
) -> SpatialFit:
    """Fit an albedo map and ``n_materials`` materials to `SpatialRows` (module doc)."""
    K = int(n_materials)
    if not 1 <= K <= MAX_MATERIALS:
        raise ConfigError(f"spatial fit: {n_materials!r} materials; allowed 1..{MAX_MATERIALS}")
    fraction = _check_fraction(lambda_fraction)
    penalty = _penalty(rows.basis)
    ones = {v: np.ones((rows.normals[v].shape[0], 1)) for v in rows.views}
    free = ~lambertian_functions(rows.basis)
    grams = _material_grams(rows, ones)
    X, lam = _solve_materials(grams, penalty, 1, fraction, free)
    nonneg = []
    if nonnegative:
        X[0], nonneg = _keep_nonnegative(grams, X[0], lam, penalty, free, rows.basis)
    albedo = {v: _albedo_given(rows, v, X, ones[v]) for v in rows.views}
    history = [_objective(rows, albedo, ones, X, lam, penalty)]
    one = SpatialFit(rows.basis, albedo, ones, X, lam, fraction, tuple(history), rows.views,
                     {"nonnegative_penalty": nonneg})  # fmt: skip
    if K == 1:
        return one
    weights = _initial_weights(rows, one, K)
    X = np.repeat(one.materials, K, axis=0)
    lam_k = None
    best = None
    history = []
    hard, hard_steps = True, 0
    for _ in range(max_iter):
        grams = _material_grams(rows, weights)
        X, lam_k = _solve_materials(grams, penalty, K, fraction, free, x0=X, lam=lam_k)
        prior = np.concatenate([weights[v] for v in rows.views]).mean(axis=0)
        albedo, new = {}, {}
        for v in rows.views:
            albedo[v], new[v] = _weights_step(rows, v, X, prior, hard=hard)
        labels_kept = all(np.array_equal(new[v] > 0, weights[v] > 0) for v in rows.views)
        weights = new
        obj = _objective(rows, albedo, weights, X, lam_k, penalty)
        history.append(obj)
        if best is None or obj < best[0]:
            best = (obj, albedo, weights, X)
        if hard:
            hard_steps += 1
            # clustering until no pixel changes material, then the continuous refinement
            hard = not labels_kept and hard_steps < MAX_HARD_STEPS
            continue
        if len(history) > 1 and history[-2] - obj <= tol * abs(history[-2]):
            break
    _, albedo, weights, X = best
    return SpatialFit(rows.basis, albedo, weights, X, lam_k, fraction, tuple(history), rows.views,
                      {"alternations": len(history), "clustering_steps": hard_steps})  # fmt: skip


def _keep_nonnegative(grams, X, lam, penalty, free, basis):
    """The K = 1 material refitted with `reconstruct.nonnegative`'s penalty on its negative
    values (over the free functions; the albedo map, >= 0, is the rest of rho)."""
    G = _samples(basis)[:, free]
    out, diags = X.copy(), []
    for c, g in enumerate(grams):
        sub = Gram(g.ata[np.ix_(free, free)], g.atb[free], g.btb, g.n_rows)

        def solve(gr: Gram, x0: np.ndarray, c=c) -> np.ndarray:
            return sparsa(gram=gr, lam=float(lam[c]), weights=penalty[free], tol=1e-6,
                          tol_objective=1e-8, x0=x0).x  # fmt: skip

        out[c, free], d = nonnegative_refit(sub, X[c, free], G, solve)
        diags.append(d)
    return out, diags


def _penalty(basis) -> np.ndarray:
    pen = getattr(basis, "penalty", None)
    return np.asarray(pen(), dtype=float) if callable(pen) else np.ones(int(basis.n_functions))


# -- held-out frames ---------------------------------------------------------------------------


def _unweight(a: np.ndarray, w: np.ndarray) -> np.ndarray:
    """(P, C) of weighted rows (C, P) divided by sqrt(weight) (P,); 0 where the weight is 0."""
    s = np.sqrt(w)
    return np.where(s > 0, a / np.where(s > 0, s, 1.0)[None, :], 0.0).T


def predict_frames(rows: SpatialRows, fit: SpatialFit, frames: Sequence[int]) -> dict:
    """{source frame index: (P, C) unweighted radiance} of ``fit`` at frames of ``rows`` (rows
    of any frames of the fit's views: the fit's maps are per pixel of a view); 0 at the pixels
    not valid in the frame (`valid_frames`)."""
    out = {}
    for v in rows.views:
        if v not in fit.albedo:
            continue
        pred = predict_rows(rows, v, fit.albedo[v], fit.weights[v], fit.materials)
        for j, i in enumerate(rows.frames[v]):
            if i in frames:
                out[i] = _unweight(pred[:, j], rows.weights[v][j])
    return out


def measured_frames(rows: SpatialRows, frames: Sequence[int]) -> dict:
    """{source frame index: (P, C) unweighted measured radiance} (0 where not valid)."""
    out = {}
    for v in rows.views:
        for j, i in enumerate(rows.frames[v]):
            if i in frames:
                out[i] = _unweight(rows.b[v][:, j], rows.weights[v][j])
    return out


def valid_frames(rows: SpatialRows, frames: Sequence[int]) -> dict:
    """{source frame index: (P,) bool} the pixels valid in the frame (weight > 0)."""
    return {i: rows.weights[v][j] > 0 for v in rows.views
            for j, i in enumerate(rows.frames[v]) if i in frames}  # fmt: skip


def fold_frames(n_frames: int, n_folds: int) -> list[list[int]]:
    """Frames 0..n-1 dealt into ``n_folds`` folds (frame i -> fold i mod n_folds)."""
    k = max(1, min(int(n_folds), n_frames))
    return [list(range(f, n_frames, k)) for f in range(k)]


def _homogeneous(rows: SpatialRows, fraction: float) -> SpatialFit:
    """One BRDF for every pixel (no map) in the same form: albedo 0, weight 1."""
    J = int(rows.basis.n_functions)
    penalty = _penalty(rows.basis)
    X, lams = [], []
    for c in range(rows.n_channels):
        g = None
        for v in rows.views:
            flat = rows.A[v][c].reshape(-1, J)
            part = Gram.from_matrix(flat, rows.b[v][c].reshape(-1))
            g = part if g is None else g + part
        r = sparsa(gram=g, weights=penalty, lambda_fraction=fraction, tol=1e-6, tol_objective=1e-8)
        X.append(r.x)
        lams.append(r.lam)
    P = {v: rows.normals[v].shape[0] for v in rows.views}
    return SpatialFit(rows.basis, {v: np.zeros((P[v], rows.n_channels)) for v in rows.views},
                      {v: np.ones((P[v], 1)) for v in rows.views}, np.stack(X)[None],
                      np.array(lams), fraction, (0.0,), rows.views)  # fmt: skip


def _heldout_frames(rows: SpatialRows, n_materials: int, fraction: float, n_folds: int):
    """(prediction, measurement) (C, P) weighted rows of every frame, each predicted by the fit
    of its fold's training frames (folds of `fold_frames`)."""
    for held in fold_frames(rows.n_frames, n_folds):
        train = [i for i in range(rows.n_frames) if i not in held]
        tr = rows.restrict(train)
        fit = (_homogeneous(tr, fraction) if n_materials == 0  # the non-negative refit only
               else fit_spatial(tr, n_materials, lambda_fraction=fraction, nonnegative=False))  # fmt: skip
        for v in tr.views:
            sel = [j for j, i in enumerate(rows.frames[v]) if i in held]
            if not sel:
                continue
            sub = rows.restrict([rows.frames[v][j] for j in sel])
            pred = predict_rows(sub, v, fit.albedo[v], fit.weights[v], fit.materials)
            for j in range(len(sel)):
                yield pred[:, j], sub.b[v][:, j]


def heldout_error(rows: SpatialRows, n_materials: int, fraction: float, n_folds: int) -> float:
    """Relative squared error (weighted rows) on held-out frames summed over folds, of the
    model with ``n_materials`` (0: homogeneous, no map) at lambda ``fraction``."""
    num = den = 0.0
    for pred, b in _heldout_frames(rows, n_materials, fraction, n_folds):
        num += float(np.sum((pred - b) ** 2))
        den += float(np.sum(b**2))
    return num / max(den, 1e-300)


def heldout_frame_errors(rows: SpatialRows, n_materials: int, fraction: float, n_folds: int):
    """(F,) relative RMSE (weighted rows) of every frame predicted by the fit without its fold."""
    return np.array([math.sqrt(float(np.sum((p - b) ** 2)) / max(float(np.sum(b**2)), 1e-300))
                     for p, b in _heldout_frames(rows, n_materials, fraction, n_folds)])  # fmt: skip


@dataclass(frozen=True)
class SpatialChoice:
    """What `select_spatial` chose: ``n_materials`` (0 = homogeneous), the lambda fraction, the
    median held-out relative RMSE per frame per candidate {label: error}, the reason in words."""

    n_materials: int
    lambda_fraction: float
    errors: dict
    reason: str

    @property
    def label(self) -> str:
        return model_label(self.n_materials)


def model_label(n_materials: int) -> str:
    return {0: "off", 1: "albedo"}.get(n_materials, f"materials:{n_materials}")


def choose_fraction(
    rows: SpatialRows, n_folds: int = 4, grid=SPATIAL_LAMBDA_GRID, n_materials: int = 1
) -> tuple:
    """The lambda fraction of the model with ``n_materials`` (0: homogeneous, 1: albedo) with
    the smallest median held-out relative RMSE per frame (as `select_spatial` compares
    models), and those errors."""
    errs = [float(np.median(heldout_frame_errors(rows, n_materials, g, n_folds))) for g in grid]
    return float(grid[int(np.argmin(errs))]), errs


def select_spatial(
    rows: SpatialRows,
    *,
    max_materials: int = AUTO_MAX_MATERIALS,
    n_folds: int = 4,
    fraction: float | None = None,
    margin: float = SELECTION_MARGIN,
) -> SpatialChoice:
    """Choose among the homogeneous fit (0), albedo (1) and 2..max_materials materials by the
    median relative RMSE of held-out frames (``n_folds`` folds of whole frames; the median, as
    `rig validate` reports, so a few frames with bright highlights do not decide alone): K grows
    while each step lowers it by more than ``margin`` of the previous one. Lambda: ``fraction``
    for every candidate, or by the same criterion (`choose_fraction`) for the homogeneous fit
    (over `HOMOGENEOUS_LAMBDA_GRID`) and for the albedo model, whose lambda the K >= 2
    materials then share."""
    if rows.n_frames < 2:
        raise InputError("spatial model choice: needs >= 2 frames (held-out frames)")
    if fraction is None:
        fraction, _ = choose_fraction(rows, n_folds)
        off_fraction, off_errs = choose_fraction(rows, n_folds, HOMOGENEOUS_LAMBDA_GRID, 0)
        errors = {"off": min(off_errs)}
    else:
        off_fraction = fraction
        errors = {"off": float(np.median(heldout_frame_errors(rows, 0, fraction, n_folds)))}
    chosen = 0
    for k in range(1, max_materials + 1):
        e = float(np.median(heldout_frame_errors(rows, k, fraction, n_folds)))
        errors[model_label(k)] = e
        if e < (1.0 - margin) * errors[model_label(chosen)]:
            chosen = k
        else:
            break
    parts = ", ".join(f"{k} {v:.2%}" for k, v in errors.items())
    reason = (f"median held-out relative RMSE per frame over {min(n_folds, rows.n_frames)} folds "
              f"of frames: {parts}; a richer model must improve on the simpler by > {margin:.0%}")  # fmt: skip
    return SpatialChoice(chosen, off_fraction if chosen == 0 else fraction, errors, reason)


# -- the Lambertian photometric-stereo baseline ------------------------------------------------


def photometric_stereo(
    pixels: Sequence[np.ndarray],
    lightings: Sequence,
    points: np.ndarray | None = None,
    shadow_fraction: float = PS_SHADOW_FRACTION,
    valid: Sequence[np.ndarray] | None = None,
) -> np.ndarray:
    """(P, 3) unit normals by least-squares photometric stereo (Woodham) from frames (P, C) lit
    by point lights (`PointLights` of one light, or `NearLights`: per-pixel directions and 1/r^2
    from the surface points), on the channel mean, samples below ``shadow_fraction`` of the
    pixel's brightest valid one dropped, and those not ``valid`` (per frame (P,) bool) in their
    frame. Environment frames are ignored."""
    P = np.asarray(pixels[0]).shape[0]
    M = np.zeros((P, 3, 3))
    r = np.zeros((P, 3))
    grey = [np.asarray(p, float).mean(axis=1) for p in pixels]
    if valid is not None:
        grey = [np.where(np.asarray(ok, bool), g, 0.0) for g, ok in zip(grey, valid, strict=True)]
    use = [i for i, lt in enumerate(lightings)
           if isinstance(lt, PointLights | NearLights) and len(lt.directions) == 1]  # fmt: skip
    if len(use) < 3:
        raise InputError(f"photometric stereo: {len(use)} single-light frames; needs >= 3")
    peak = np.max(np.stack([grey[i] for i in use]), axis=0)
    for i in use:
        lt = lightings[i]
        d, w = lighting_terms(lt, points)
        if isinstance(lt, NearLights):
            d, e = d[:, 0, :], w[:, 0, :].mean(axis=1)
        else:
            d, e = np.broadcast_to(d[0], (P, 3)), np.full(P, w[0].mean())
        ok = grey[i] > shadow_fraction * peak
        s = np.where(ok, e / math.pi, 0.0)  # b = (e / pi) a (n . d): rows s d, rhs b
        M += (s * s)[:, None, None] * np.einsum("pi,pj->pij", d, d)
        r += (s * np.where(ok, grey[i], 0.0))[:, None] * d
    good = np.linalg.det(M) > 1e-12 * np.maximum(np.trace(M, axis1=1, axis2=2), 1e-300) ** 3
    g = np.zeros((P, 3))
    g[good] = np.linalg.solve(M[good], r[good][..., None])[..., 0]
    n = np.zeros((P, 3))
    length = np.linalg.norm(g, axis=1)
    ok = good & (length > 0)
    n[ok] = g[ok] / length[ok, None]
    n[~ok] = (0.0, 0.0, 1.0)
    return n


def lambertian_albedo(
    pixels: Sequence[np.ndarray],
    shadings: Sequence[np.ndarray],
    valid: Sequence[np.ndarray] | None = None,
) -> np.ndarray:
    """(P, C) least-squares albedo per pixel and channel: sum l b / sum l^2 over the frames in
    which the pixel is ``valid`` (per frame (P,) bool; None: every frame)."""
    if valid is not None:
        shadings = [np.asarray(s) * np.asarray(ok, float)[:, None]
                    for s, ok in zip(shadings, valid, strict=True)]  # fmt: skip
    num = sum(np.asarray(s) * np.asarray(p) for p, s in zip(pixels, shadings, strict=True))
    den = sum(np.asarray(s) ** 2 for s in shadings)
    return np.where(den > 0, num / np.where(den > 0, den, 1.0), 0.0)


__all__ = [
    "AUTO_MAX_MATERIALS",
    "HOMOGENEOUS_LAMBDA_GRID",
    "MAX_MATERIALS",
    "SELECTION_MARGIN",
    "SPATIAL_CHOICES",
    "SPATIAL_LAMBDA_GRID",
    "SpatialChoice",
    "SpatialFit",
    "SpatialRows",
    "batched_nnls",
    "choose_fraction",
    "fit_spatial",
    "fold_frames",
    "heldout_error",
    "heldout_frame_errors",
    "lambert_shading",
    "lambertian_albedo",
    "lambertian_functions",
    "maps_given_materials",
    "measured_frames",
    "model_label",
    "parse_spatial",
    "photometric_stereo",
    "pixel_coefficients",
    "predict_frames",
    "predict_rows",
    "render_spatial",
    "select_spatial",
    "spatial_rows",
    "valid_frames",
]


def maps_given_materials(rows: SpatialRows, fit: SpatialFit) -> tuple[dict, dict]:
    """Albedo (P_v, C) and weights (P_v, K) at the pixels of ``rows`` (e.g. every pixel of the
    views, where the fit used a subset) for the fit's materials, by the fit's own per-pixel
    step (closed form for K = 1; the non-negative least squares with the fit's mean weights as
    the prior for K >= 2)."""
    albedo, weights = {}, {}
    K = fit.n_materials
    prior = np.concatenate([fit.weights[v] for v in fit.views]).mean(axis=0)
    for v in rows.views:
        P = rows.normals[v].shape[0]
        if K == 1:
            weights[v] = np.ones((P, 1))
            albedo[v] = _albedo_given(rows, v, fit.materials, weights[v])
        else:
            albedo[v], weights[v] = _weights_step(rows, v, fit.materials, prior)
    return albedo, weights


def pixel_coefficients(albedo: np.ndarray, weights: np.ndarray, materials: np.ndarray, basis):
    """(P, C, J) per-pixel coefficients of rho_p in the basis: the albedo on the Lambertian
    function(s) plus the weighted materials (rho_p = a_p / pi + sum_k w_pk S_k)."""
    lam = lambertian_functions(basis)
    if not np.any(lam):
        raise InputError(f"basis {basis.name!r} has no Lambertian function to hold the albedo")
    out = np.einsum("pk,kcj->pcj", weights, materials)
    out[:, :, np.flatnonzero(lam)[0]] += albedo
    return out


def render_spatial(
    albedo: np.ndarray,
    weights: np.ndarray,
    materials: Sequence,
    normals: np.ndarray,
    lighting,
    views: np.ndarray | None = None,
    *,
    points: np.ndarray | None = None,
) -> np.ndarray:
    """Radiance (..., 3) of a spatially varying material: albedo (..., 3) x the render of a
    Lambertian of albedo 1, plus weights[..., k] x the render of ``materials[k]`` (any BRDF with
    ``eval``), every component through `reconstruct.render.render` (same arguments)."""
    w = np.asarray(weights, dtype=float)
    if w.shape[:-1] != np.shape(normals)[:-1] or w.shape[-1] != len(materials):
        raise InputError(
            f"spatial render: weights {w.shape} do not match normals {np.shape(normals)} and "
            f"{len(materials)} material(s)"
        )
    kw = {"points": points}
    out = np.asarray(albedo, float) * render(Lambert(albedo=(1.0, 1.0, 1.0)), normals, lighting,
                                             views, **kw)  # fmt: skip
    for k, m in enumerate(materials):
        out = out + w[..., k : k + 1] * render(m, normals, lighting, views, **kw)
    return out
