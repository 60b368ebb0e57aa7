"""Shape and spatially varying material together: photometric stereo refined by the fitted
material (Goldman, Curless, Hertzmann, Seitz, ICCV 2005 / TPAMI 2010, "Shape and
spatially-varying BRDFs from photometric stereo"; Alldrin, Zickler, Kriegman, CVPR 2008).

Lambertian photometric stereo takes every sample for a Lambertian one: highlights tilt the
normals toward the lights that make them, and a set whose light intensities are only nominal
(relative, off by tens of percent per light) tilts them toward the brighter lights. Here
(`refine_normals`, on pixel arrays (K lights, P pixels)):

1. start: robust Lambertian photometric stereo (`calibrate.normals` ``robust``: per-pixel
   least squares dropping attached shadows and highlights as outliers, each sample only where it
   is valid in its frame: not clipped, near black or in shadow), alternated with the per-light
   intensities when they are to be refined (``refine_intensities``): each light's intensity is
   the least-squares scale of its frame's prediction, the lights' mean kept (one global scale,
   which the albedo absorbs, is left);
2. alternate: the material given the normals (`reconstruct.svbrdf.fit_spatial`: an albedo map and
   ``n_materials`` specular materials mixed per pixel, on ``fit_pixels`` pixels, each pixel
   weighted by `material_weights` of its last residual), then each pixel's normal given the
   materials by damped Gauss-Newton on the two tangent angles (finite-difference Jacobian, at
   most `MAX_STEP_RAD` per step, a step kept only when the pixel's residual falls), the pixel's
   albedo and material weights solved again at every trial normal (`projected_maps`: variable
   projection), then the intensities again (`INTENSITY_ROUNDS` rounds of each light's
   least-squares intensity and each pixel's maps given them), and (``refine_directions``) each light's direction
   by the same damped Gauss-Newton on its two tangent angles over the material's pixels: a
   highlight is where the light's mirror direction is, so a glossy object locates its lights.
   Up to ``iterations`` rounds, until the median normal moves less than `STOP_CHANGE_DEG`; the
   iterate of the smallest residual (the lights it was fitted with) is kept.

Why the projection and the weights (measured on the glossy textured sphere of `sim.imageset`,
docs/benchmarks.md, issue 24): with the true normals and lights the material fit reaches the
noise (1.89% residual against 1.88% of the true model), and from the truth the alternation stays
there; from robust photometric stereo (7.4 deg off at the centre, where the rough lobe touches
every sample) the material fitted to wrong normals takes the wrong albedo and weights (median
albedo 37% off), and normal steps holding those maps fixed did not move (2.34 -> 2.21 deg in 3
iterations, 2.24 in 10, with the true lights): a fixed point of the alternation. With the maps
projected out the same alternation descends (2.34 -> 1.25 deg in 8 iterations). With the file's
lights the intensities were then the limit (up to 9.9% off after 8 iterations, srgb8 sphere):
one intensity step per iteration with the maps held fixed moved them by about 1% an iteration;
4 rounds with the maps following left 4.5% (normals 2.92 -> 2.04 deg).

Pure numpy/scipy over `reconstruct`; no files.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from threadpoolctl import threadpool_limits

from calibrate.normals import _robust
from reconstruct.envmap import PointLights
from reconstruct.frames import tangent_frame, to_local
from reconstruct.multiframe.frames import Frame
from reconstruct.svbrdf import (
    batched_nnls,
    fit_spatial,
    lambertian_functions,
    maps_given_materials,
    pixel_coefficients,
    spatial_rows,
)
from rig.errors import CalibrationError

#: largest number of refinement iterations (material | normals | lights) by default
ITERATIONS = 8
#: the alternation stops when the median normal moved less than this in an iteration (deg)
STOP_CHANGE_DEG = 0.03
#: scale of the material fit's robust pixel weights, x the median relative residual
ROBUST_SCALE = 2.0
#: damped Gauss-Newton steps on the normals per iteration
NORMAL_STEPS = 4
#: largest change of a normal per Gauss-Newton step (rad)
MAX_STEP_RAD = 0.15
#: largest change of a light direction per Gauss-Newton step (rad)
MAX_DIRECTION_STEP_RAD = math.radians(1.0)
#: finite-difference step of the tangent angles (rad)
FD_RAD = 1e-3
#: pixels the material is fitted on (evenly spread over the pixels)
FIT_PIXELS = 3000
#: rounds of (intensities | each pixel's maps) after the normal steps of an iteration
INTENSITY_ROUNDS = 4
#: lambda fraction of the material fits
LAMBDA_FRACTION = 1e-4
#: pixels per chunk of the rendered samples
CHUNK_PIXELS = 4000


@dataclass(frozen=True, eq=False)
class Refinement:
    """What `refine_normals` found: ``normals`` (P, 3) refined, ``start`` (P, 3) the robust
    Lambertian ones, ``intensities`` (K, C) (the given mean kept per channel), ``fit`` the last
    `reconstruct.svbrdf.SpatialFit`, ``albedo`` (P, C) and ``weights`` (P, K_materials) at every
    pixel, ``history`` one dict per iteration (relative residual, median normal change deg,
    largest intensity change)."""

    normals: np.ndarray
    start: np.ndarray
    intensities: np.ndarray
    fit: object
    albedo: np.ndarray
    weights: np.ndarray
    history: tuple = ()
    directions: np.ndarray | None = None
    settings: dict = field(default_factory=dict)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-300)


def angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angles (deg) between unit vectors (..., 3)."""
    c = np.linalg.norm(np.cross(a, b), axis=-1)
    return np.degrees(np.arctan2(c, np.sum(a * b, axis=-1)))


def _normalise(E: np.ndarray, given: np.ndarray) -> np.ndarray:
    """Intensities scaled per channel so that their mean over the lights is the given one."""
    return E * (given.mean(axis=0) / np.maximum(E.mean(axis=0), 1e-300))[None, :]


def lambertian_start(pixels, valid, directions, intensities, *, refine_intensities=True,
                     iterations=5):  # fmt: skip
    """(normals (P, 3), intensities (K, C), keep (P, K)) by robust Lambertian photometric stereo
    on the channel mean, alternated with the per-light intensities (module doc, step 1)."""
    I = np.asarray(pixels, float).mean(axis=2).T  # (P, K)
    E = np.asarray(intensities, float).copy()
    d = np.asarray(directions, float)
    given = E.copy()
    ok = np.asarray(valid, bool).T
    for it in range(iterations if refine_intensities else 1):
        S = d * E.mean(axis=1, keepdims=True)
        g, keep = _robust(S, I, valid=ok)
        if not refine_intensities or it == iterations - 1:
            break
        f = lambertian_light_scales(I, keep, d)  # 1 / relative intensity per light
        E = _normalise(given / f[:, None], given)
    n = _unit(g)
    n[np.linalg.norm(g, axis=1) == 0] = (0.0, 0.0, 1.0)
    return n, E, keep


def lambertian_light_scales(I: np.ndarray, keep: np.ndarray, d: np.ndarray) -> np.ndarray:
    """(K,) f_k = 1 / e_k of the lights' relative intensities e_k (mean f = 1) from Lambertian
    samples I (P, K) used where ``keep`` (P, K), unit directions d (K, 3): f_k I_kp = d_k . g_p
    is linear in (f, g); eliminating each pixel's g_p (weighted least squares) leaves
    f^T M f with M = sum_p diag(I_p) Q_p^T W_p Q_p diag(I_p), Q_p = 1 - D (D^T W_p D)^-1 D^T W_p:
    f is M's eigenvector of the smallest eigenvalue (global, not alternating)."""
    W = keep.astype(float)
    good = W.sum(axis=1) >= 5  # pixels with spare samples carry the information
    W, I = W[good], I[good]
    A = np.einsum("pk,ki,kj->pij", W, d, d) + 1e-12 * np.eye(3)
    Ainv = np.linalg.inv(A)
    H = np.einsum("ki,pij,lj->pkl", d, Ainv, d)  # D A^-1 D^T, (P, K, K)
    Q = np.eye(len(d))[None] - H * W[:, None, :]  # 1 - D A^-1 D^T W
    R = Q * I[:, None, :]  # Q diag(I)
    M = np.einsum("pmk,pm,pml->kl", R, W, R)
    _, vecs = np.linalg.eigh(0.5 * (M + M.T))
    f = vecs[:, 0]
    f = f * np.sign(f.sum())
    if np.any(f <= 0):
        return np.ones(len(d))
    return f / f.mean()


def _frames(pixels, valid, directions, E, normals, sel) -> list[Frame]:
    return [Frame(pixels[k, sel], normals[sel], PointLights(directions[k : k + 1], E[k : k + 1]),
                  weight=valid[k, sel].astype(float), name=f"light {k}")
            for k in range(len(directions))]  # fmt: skip


def basis_samples(normals: np.ndarray, directions: np.ndarray, basis) -> np.ndarray:
    """(K, P, J) cos x basis functions of pixels with normals (P, 3) under distant lights (K, 3),
    view (0, 0, 1); a light below a pixel's horizon gives 0."""
    frame = tangent_frame(normals)
    wo = to_local(frame, np.array([0.0, 0.0, 1.0]))  # (P, 3)
    K, P = len(directions), len(normals)
    wi = np.einsum("pij,kj->kpi", frame, directions)  # (K, P, 3)
    cos = np.clip(wi[..., 2], 0.0, None)
    wi_safe = np.where((cos > 0)[..., None], wi, wo[None])  # unlit pairs: harmless, weight 0
    B = np.asarray(
        basis.eval(wi_safe.reshape(-1, 3), np.broadcast_to(wo, (K, P, 3)).reshape(-1, 3))
    )
    return B.reshape(K, P, -1) * cos[..., None]


def render_samples(coef: np.ndarray, normals: np.ndarray, directions: np.ndarray, basis):
    """(K, P, C) radiance per unit intensity of pixels with basis coefficients (P, C, J) and
    normals (P, 3) under distant lights (K, 3), view (0, 0, 1): cos x rho."""
    return np.einsum("kpj,pcj->kpc", basis_samples(normals, directions, basis), coef)


def projected_maps(I, w, E, materials, normals, directions, basis):
    """The pixels' own maps given their normals and the materials (K_m, C, J): (residual
    (K, P, C), albedo (P, C), weights (P, K_m)), albedo and weights >= 0 by each pixel's exact
    non-negative least squares over its samples I (K, P, C) of weight w (K, P, C) under
    intensities E (K, C). The weights are free here (no partition of unity): a normal is judged
    with the best maps it can have, so stale maps cannot hold it where it is."""
    B = basis_samples(normals, directions, basis)
    lam = np.flatnonzero(lambertian_functions(basis))[0]
    L = E[:, None, :] * B[..., lam : lam + 1]  # (K, P, C) shading of albedo 1
    S = E[None, :, None, :] * np.einsum("kpj,mcj->mkpc", B, materials)  # (K_m, K, P, C)
    P, C, M = I.shape[1], I.shape[2], len(materials)
    G, h = np.zeros((P, C + M, C + M)), np.zeros((P, C + M))
    G[:, np.arange(C), np.arange(C)] = np.einsum("kpc,kpc->pc", w * L, L)
    G[:, :C, C:] = np.einsum("kpc,mkpc->pcm", w * L, S)
    G[:, C:, :C] = G[:, :C, C:].transpose(0, 2, 1)
    G[:, C:, C:] = np.einsum("mkpc,lkpc->pml", w * S, S)
    h[:, :C] = np.einsum("kpc,kpc->pc", w * L, I)
    h[:, C:] = np.einsum("mkpc,kpc->pm", w * S, I)
    G += (1e-9 * np.einsum("pii->p", G))[:, None, None] * np.eye(C + M)  # pixels seeing nothing
    z = batched_nnls(G, h)
    pred = L * z[None, :, :C] + np.einsum("mkpc,pm->kpc", S, z[:, C:])
    return I - pred, z[:, :C], z[:, C:]


def normal_steps(I, ok, E, materials, normals, directions, basis, steps=NORMAL_STEPS):
    """Damped Gauss-Newton on the tangent angles of every pixel's normal, the pixel's albedo and
    weights projected out at every trial (`projected_maps`; module doc): (normals, cost (P,),
    albedo (P, C), weights (P, K_m))."""
    n = normals.copy()
    w = np.broadcast_to(ok[..., None], I.shape).astype(float)

    def cost_of(nn):
        r, a, wts = projected_maps(I, w, E, materials, nn, directions, basis)
        return r, np.sum(w * r * r, axis=(0, 2)), a, wts

    mu = np.full(len(n), 1e-3)
    r, cost, albedo, weights = cost_of(n)
    for _ in range(steps):
        fr = tangent_frame(n)
        t1, t2 = fr[:, 0], fr[:, 1]
        J = np.stack([(r - cost_of(_unit(n + FD_RAD * t))[0]) / FD_RAD for t in (t1, t2)],
                     axis=-1)  # d pred / d angle, (K, P, C, 2)  # fmt: skip
        A = np.einsum("kpci,kpcj->pij", w[..., None] * J, J)
        g = np.einsum("kpci,kpc->pi", w[..., None] * J, r)
        A = A + (
            mu[:, None, None] * np.trace(A, axis1=1, axis2=2)[:, None, None] + 1e-300
        ) * np.eye(2)
        delta = np.linalg.solve(A, g[..., None])[..., 0]
        size = np.linalg.norm(delta, axis=1)
        delta *= np.minimum(1.0, MAX_STEP_RAD / np.maximum(size, 1e-300))[:, None]
        cand = _unit(n + delta[:, :1] * t1 + delta[:, 1:] * t2)
        r_new, c_new, a_new, w_new = cost_of(cand)
        better = c_new < cost
        n[better], albedo[better], weights[better] = cand[better], a_new[better], w_new[better]
        r[:, better] = r_new[:, better]
        cost = np.where(better, c_new, cost)
        mu = np.where(better, mu * 0.3, mu * 10.0)
    return n, cost, albedo, weights


def material_weights(cost: np.ndarray, I: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """(P,) weights of the pixels in the next material fit, Cauchy in each pixel's relative
    residual r_p (scale `ROBUST_SCALE` x the median): 1 / (1 + (r_p / s)^2). A pixel whose normal
    is still wrong (far off the others' fit) bends the shared materials less."""
    r = np.sqrt(cost / np.maximum(np.sum(ok[..., None] * I * I, axis=(0, 2)), 1e-300))
    s = ROBUST_SCALE * max(float(np.median(r)), 1e-300)
    return 1.0 / (1.0 + (r / s) ** 2)


def _direction_steps(I, ok, E, coef, n, d, basis, steps=3, max_step=MAX_DIRECTION_STEP_RAD):
    """Damped Gauss-Newton on each light's direction (two tangent angles, at most ``max_step``
    rad per step, kept when the frame's residual falls) given the pixels' normals and
    material: (K, 3) directions."""
    d = d.copy()
    w = ok.astype(float)[..., None]

    def cost_of(k, dk):
        r = I[k] - E[k][None, :] * render_samples(coef, n, dk[None], basis)[0]
        return r, float(np.sum(w[k] * r * r))

    for k in range(len(d)):
        mu = 1e-3
        r, cost = cost_of(k, d[k])
        for _ in range(steps):
            fr = tangent_frame(d[k])
            Jc = []
            for t in (fr[0], fr[1]):
                rt, _ = cost_of(k, _unit(d[k] + FD_RAD * t))
                Jc.append(((r - rt) / FD_RAD).reshape(-1))
            J = np.stack(Jc, axis=1) * np.sqrt(w[k].repeat(I.shape[2], axis=1).reshape(-1))[:, None]
            rw = r.reshape(-1) * np.sqrt(w[k].repeat(I.shape[2], axis=1).reshape(-1))
            A = J.T @ J
            A = A + (mu * np.trace(A) + 1e-300) * np.eye(2)
            delta = np.linalg.solve(A, J.T @ rw)
            size = float(np.linalg.norm(delta))
            delta *= min(1.0, max_step / max(size, 1e-300))
            cand = _unit(d[k] + delta[0] * fr[0] + delta[1] * fr[1])
            r_new, c_new = cost_of(k, cand)
            if c_new < cost:
                d[k], r, cost, mu = cand, r_new, c_new, mu * 0.3
            else:
                mu *= 10.0
    return d


def _intensity_step(I, ok, E, albedo, weights, materials, n, d, basis, given) -> np.ndarray:
    """(K, C) each light's least-squares intensity given the pixels' normals and maps (the
    given mean kept per channel)."""
    K, P, C = I.shape
    num, den = np.zeros((K, C)), np.zeros((K, C))
    for s in range(0, P, CHUNK_PIXELS):
        ch = slice(s, min(P, s + CHUNK_PIXELS))
        coef = pixel_coefficients(albedo[ch], weights[ch], materials, basis)
        m = render_samples(coef, n[ch], d, basis)  # per unit intensity
        w = ok[:, ch, None]
        num += np.sum(w * I[:, ch] * m, axis=1)
        den += np.sum(w * m * m, axis=1)
    return _normalise(np.where(den > 0, num / np.maximum(den, 1e-300), E), given)


def refine_normals(
    pixels: np.ndarray,
    valid: np.ndarray,
    directions: np.ndarray,
    intensities: np.ndarray,
    basis,
    *,
    n_materials: int = 2,
    start: np.ndarray | None = None,
    iterations: int = ITERATIONS,
    refine_intensities: bool = True,
    fit_pixels: int = FIT_PIXELS,
    lambda_fraction: float = LAMBDA_FRACTION,
    progress: Callable[[str], object] | None = None,
    refine_directions: bool = False,
) -> Refinement:
    """Normals, material and light intensities of pixels (K, P, C) linear, ``valid`` (K, P)
    bool, under distant lights (unit directions (K, 3), intensities (K, C)); ``start`` (P, 3)
    normals to start from instead of the robust Lambertian ones (module doc)."""
    with threadpool_limits(limits=1, user_api="blas"):  # small products (reconstruct/blas.py)
        return _refine(pixels, valid, directions, intensities, basis, n_materials, start,
                       iterations, refine_intensities, fit_pixels, lambda_fraction, progress,
                       refine_directions)  # fmt: skip


def _refine(pixels, valid, directions, intensities, basis, n_materials, start, iterations,
            refine_intensities, fit_pixels, lambda_fraction, progress,
            refine_directions) -> Refinement:  # fmt: skip
    I = np.asarray(pixels, float)
    if I.ndim != 3 or I.shape[0] != len(directions) or I.shape[0] < 3:
        raise CalibrationError(f"refine normals: pixels {I.shape} must be (K >= 3 lights, P, C) "
                               f"for {len(directions)} lights")  # fmt: skip
    ok = np.asarray(valid, bool) & np.all(np.isfinite(I), axis=2)
    d = np.asarray(directions, float)
    given = np.asarray(intensities, float)
    P, C = I.shape[1:]
    n0, E, _ = lambertian_start(I, ok, d, given, refine_intensities=refine_intensities)
    if start is not None:
        n0 = _unit(np.asarray(start, float))
    n = n0.copy()
    sel = np.unique(np.linspace(0, P - 1, min(P, fit_pixels)).astype(int))
    history = []
    best = None
    pixel_weight = np.ones(P)
    for it in range(iterations):
        rows = spatial_rows(_frames(I, ok * pixel_weight[None], d, E, n, sel), basis)
        fit = fit_spatial(rows, n_materials, lambda_fraction=lambda_fraction, nonnegative=False)
        before = n.copy()
        cost, albedo, weights = np.zeros(P), np.zeros((P, C)), np.zeros((P, fit.n_materials))
        for s in range(0, P, CHUNK_PIXELS):
            ch = slice(s, min(P, s + CHUNK_PIXELS))
            n[ch], cost[ch], albedo[ch], weights[ch] = normal_steps(
                I[:, ch], ok[:, ch], E, fit.materials, n[ch], d, basis
            )
        change = float(np.median(angle_deg(n, before)))
        rel = math.sqrt(float(cost.sum()) / max(float(np.sum(ok[..., None] * I * I)), 1e-300))
        if best is None or rel < best[0]:  # the alternation need not descend: keep the best
            best = (rel, n.copy(), E, d, fit)
        pixel_weight = material_weights(cost, I, ok)
        moved = 0.0
        if refine_directions:
            sub = sel  # the material's pixels carry enough of every highlight
            coef = pixel_coefficients(albedo[sub], weights[sub], fit.materials, basis)
            d = _direction_steps(I[:, sub], ok[:, sub], E, coef, n[sub], d, basis)
        if refine_intensities:
            E0, w = E, np.broadcast_to(ok[..., None], I.shape).astype(float)
            for _ in range(INTENSITY_ROUNDS):
                E = _intensity_step(I, ok, E, albedo, weights, fit.materials, n, d, basis, given)
                for s in range(0, P, CHUNK_PIXELS):  # the maps follow the intensities
                    ch = slice(s, min(P, s + CHUNK_PIXELS))
                    _, albedo[ch], weights[ch] = projected_maps(
                        I[:, ch], w[:, ch], E, fit.materials, n[ch], d, basis
                    )
            moved = float(np.max(np.abs(E / E0 - 1.0)))
        history.append({"iteration": it + 1, "relative_residual": rel,
                        "median_normal_change_deg": change, "max_intensity_change": moved})  # fmt: skip
        if progress is not None:
            progress(f"iteration {it + 1}: residual {rel:.2%}, normals moved {change:.2f} deg "
                     f"(median), intensities by up to {moved:.1%}")  # fmt: skip
        if change < STOP_CHANGE_DEG:
            break
    _, n, E, d, fit = best
    albedo, weights = np.zeros((P, C)), np.zeros((P, fit.n_materials))
    for s in range(0, P, CHUNK_PIXELS):  # the fit's own maps (weights a partition of unity)
        ch = np.arange(s, min(P, s + CHUNK_PIXELS))
        a, wts = maps_given_materials(spatial_rows(_frames(I, ok, d, E, n, ch), basis), fit)
        albedo[ch], weights[ch] = a[0], wts[0]
    return Refinement(n, n0, E, fit, albedo, weights, tuple(history), d,
                      {"n_materials": n_materials, "iterations": iterations,
                       "refine_intensities": refine_intensities, "fit_pixels": len(sel),
                       "refine_directions": refine_directions,
                       "lambda_fraction": lambda_fraction, "basis": basis.name})  # fmt: skip


__all__ = [
    "Refinement",
    "angle_deg",
    "basis_samples",
    "lambertian_light_scales",
    "lambertian_start",
    "material_weights",
    "normal_steps",
    "projected_maps",
    "refine_normals",
    "render_samples",
]
