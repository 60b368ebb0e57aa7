"""Compiled inner loops of the system-matrix assembly (numba; pure functions on arrays).

The halfdiff rows touch every (pixel, lighting direction) pair: ~40 million points for 10,000
pixels under a 64 x 128 map. As numpy array expressions each point costs a dozen temporaries and
a sparse scatter; one fused loop per pixel does the same arithmetic in registers. The loop
releases the GIL, so callers run pixel blocks on threads (`reconstruct.system`); numba's own
parallel layer is not used: its GNU OpenMP backend kills a forked child that calls it again.

`halfdiff_rows` is the same arithmetic as `reconstruct.bases.half_diff_cosines`, `hat_weights`,
`HalfDiffBasis.factors` and `HalfDiffBasis.scale`, point by point; tests compare it with the
direct per-function quadrature through `HalfDiffBasis.eval`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

THETA_D_EVEN, THETA_D_COS, THETA_D_HAT = 0, 1, 2


@njit(cache=True, nogil=True, boundscheck=False)
def halfdiff_rows(
    frames, views, dirs, weights, n_theta_h, n_theta_d, theta_d_kind, n_phi_d, cos_floor, out,
    coef, radiance, phi_d_hat, theta_d_lo,
):  # fmt: skip
    """Accumulate halfdiff system-matrix rows into ``out`` (C, P, J), zero on entry; or, when
    ``coef`` (C', J) has rows, the radiance ``A[c] @ coef[c]`` into ``radiance`` (P, C') (a
    fitted BRDF's render: each point's basis values dotted with the coefficients, no rows).

    frames (P, 3, 3): rows (t, b, n) of each pixel's tangent frame; views (P, 3) world unit
    directions to the camera; dirs (Q, D, 3) world unit lighting directions; weights (Q, D, C)
    radiance x solid angle (or irradiance) per channel; Q = 1 (every pixel lit alike) or P (each
    pixel its own terms: near-field lights). ``cos_floor < 0`` means lobe_scale
    "none"; otherwise the microfacet scale 1 / (4 max(cos_i, f) max(cos_o, f)).
    ``theta_d_kind``: the theta_d factors g_b, `THETA_D_EVEN` cos(2 b theta_d) (``halfdiff``),
    `THETA_D_COS` cos(b theta_d) or `THETA_D_HAT` hats on theta_d / (pi/2) (``halfdiff_td``).
    ``phi_d_hat``: the phi_d factors are hats on sin^2 phi_d = (1 - cos 2 phi_d) / 2 (else
    cos(2 m phi_d)). ``theta_d_lo`` (rad): the theta_d hats span [theta_d_lo, pi/2], and a
    smaller theta_d takes the value at theta_d_lo (0: hats on [0, pi/2]).
    """
    n_pix = frames.shape[0]
    n_dir = dirs.shape[1]
    n_ch = weights.shape[2]
    per_pixel = dirs.shape[0] > 1
    rendering = coef.shape[0] > 0
    n_out = coef.shape[0]
    bm = n_theta_d * n_phi_d
    half_pi = 0.5 * math.pi
    inv_pi = 1.0 / math.pi
    for p in range(n_pix):
        f = frames[p]
        vx, vy, vz = views[p, 0], views[p, 1], views[p, 2]
        ox = f[0, 0] * vx + f[0, 1] * vy + f[0, 2] * vz
        oy = f[1, 0] * vx + f[1, 1] * vy + f[1, 2] * vz
        oz = f[2, 0] * vx + f[2, 1] * vy + f[2, 2] * vz
        if oz <= 0.0:
            continue
        gb = np.empty(n_theta_d)
        gm = np.empty(n_phi_d)
        if cos_floor >= 0.0:
            so = max(oz, cos_floor)
        else:
            so = 1.0
        q = p if per_pixel else 0
        for k in range(n_dir):
            dx0, dy0, dz0 = dirs[q, k, 0], dirs[q, k, 1], dirs[q, k, 2]
            iz = f[2, 0] * dx0 + f[2, 1] * dy0 + f[2, 2] * dz0
            if iz <= 0.0:
                continue
            ix = f[0, 0] * dx0 + f[0, 1] * dy0 + f[0, 2] * dz0
            iy = f[1, 0] * dx0 + f[1, 1] * dy0 + f[1, 2] * dz0
            # half vector and the angles (as in bases.half_diff_cosines)
            sx, sy, sz = ix + ox, iy + oy, iz + oz
            ns = math.sqrt(sx * sx + sy * sy + sz * sz)
            if ns <= 0.0:
                ns = 1.0
            hx, hy, hz = sx / ns, sy / ns, sz / ns
            cd = min(1.0, max(-1.0, ix * hx + iy * hy + iz * hz))
            uh = math.sqrt(math.acos(min(1.0, max(-1.0, hz))) / half_pi)
            hxy = math.sqrt(hx * hx + hy * hy)
            if hxy > 1e-12:
                cph, sph = hx / hxy, hy / hxy
            else:
                cph, sph = 1.0, 0.0
            ddx = ix * (hz * cph) + iy * (hz * sph) + iz * (-hxy)
            ddy = ix * (-sph) + iy * cph
            r2 = ddx * ddx + ddy * ddy
            c2 = (ddx * ddx - ddy * ddy) / r2 if r2 > 1e-300 else 1.0
            # hats on u_h (as in bases.hat_weights)
            g = min(1.0, max(0.0, uh)) * (n_theta_h - 1)
            a = min(int(g), n_theta_h - 2)  # g >= 0: truncation is the floor
            t = g - a
            # factor tables cos(2 b theta_d), cos(2 m phi_d) by Chebyshev recurrences
            if theta_d_kind == THETA_D_HAT:
                td = max(math.acos(min(1.0, max(0.0, cd))), theta_d_lo)
                gd = (td - theta_d_lo) / (half_pi - theta_d_lo) * (n_theta_d - 1)
                for b in range(n_theta_d):
                    gb[b] = max(0.0, 1.0 - abs(gd - b))
            else:
                if theta_d_kind == THETA_D_EVEN:
                    x2 = 2.0 * cd * cd - 1.0  # cos 2 theta_d
                else:
                    x2 = min(1.0, max(0.0, cd))  # theta_d <= pi/2 above the horizon
                for b in range(n_theta_d):
                    gb[b] = 1.0 if b == 0 else (x2 if b == 1 else 2.0 * x2 * gb[b - 1] - gb[b - 2])
            if phi_d_hat and n_phi_d > 1:
                gp = min(1.0, max(0.0, 0.5 * (1.0 - c2))) * (n_phi_d - 1)
                for m in range(n_phi_d):
                    gm[m] = max(0.0, 1.0 - abs(gp - m))
            else:
                for m in range(n_phi_d):
                    gm[m] = 1.0 if m == 0 else (c2 if m == 1 else 2.0 * c2 * gm[m - 1] - gm[m - 2])
            if cos_floor >= 0.0:
                scale = 0.25 / (max(iz, cos_floor) * so)
            else:
                scale = 1.0
            j0 = 1 + a * bm
            if rendering:  # rows x coefficients, without the rows
                for c in range(n_out):
                    lam = weights[q, k, c if n_ch > 1 else 0] * iz
                    acc = coef[c, 0] * inv_pi
                    lo = scale * (1.0 - t)
                    hi = scale * t
                    for b in range(n_theta_d):
                        for m in range(n_phi_d):
                            j = j0 + b * n_phi_d + m
                            acc += gb[b] * gm[m] * (lo * coef[c, j] + hi * coef[c, j + bm])
                    radiance[p, c] += lam * acc
                continue
            for c in range(n_ch):
                lam = weights[q, k, c] * iz
                out[c, p, 0] += lam * inv_pi
                lo = lam * scale * (1.0 - t)
                hi = lam * scale * t
                for b in range(n_theta_d):
                    for m in range(n_phi_d):
                        fac = gb[b] * gm[m]
                        j = j0 + b * n_phi_d + m
                        out[c, p, j] += lo * fac
                        out[c, p, j + bm] += hi * fac


def halfdiff_rows_into(frames, views, dirs, weights, basis, out, coef=None, radiance=None) -> None:
    """`halfdiff_rows` for a ``halfdiff`` or ``halfdiff_td`` basis (``out`` (C, P, J) float64,
    zeroed); ``dirs``, ``weights`` (D, 3), (D, C) shared or (P, D, 3), (P, D, C) per pixel.
    With ``coef`` (C', J): the radiance (P, C') into ``radiance`` (zeroed float64) instead.

    Inputs are passed as writeable C-contiguous float64 (numba compiles one version per array
    type, and a read-only array is another type: this keeps it to the one cached version)."""
    floor = -1.0 if basis.lobe_scale == "none" else float(basis.cos_floor)
    kind = {"cos": THETA_D_COS, "hat": THETA_D_HAT}.get(getattr(basis, "theta_d", ""), THETA_D_EVEN)

    def arr(x):
        return np.require(x, dtype=np.float64, requirements=["C", "W"])

    if np.ndim(dirs) == 2:
        dirs, weights = np.asarray(dirs)[None], np.asarray(weights)[None]
    if coef is None:
        coef, radiance = np.zeros((0, out.shape[2])), np.zeros((0, 3))
    else:
        coef, out = arr(coef), np.zeros((0, 0, 0))
    halfdiff_rows(
        arr(frames),
        arr(views),
        arr(dirs),
        arr(weights),
        int(basis.n_theta_h),
        int(basis.n_theta_d),
        kind,
        int(basis.n_phi_d),
        floor,
        out,
        coef,
        radiance,
        getattr(basis, "phi_d", "cos") == "hat",
        math.radians(float(getattr(basis, "theta_d_min_deg", 0.0))),
    )


@njit(cache=True, nogil=True, boundscheck=False)
def paper_rows(normals, views, dirs, weights, n_cosines, n_bands, ms, plm, out):
    """Accumulate paper-basis system-matrix rows into ``out`` (C, P, K, n_lm), zero on entry.

    normals, views (P, 3) world unit vectors; dirs (Q, D, 3), weights (Q, D, C) as in
    `halfdiff_rows`; ms (n_lm,) the m of each SH term; plm (P, n_lm) the N_lm P_l^m(cos theta_o)
    table of each pixel (0 where cos theta_o <= 0). Per pixel the lit directions give two small
    tables, X[d, k] = cos+(theta_i) T_k(cos theta_i) and Y[d, (c, m)] = W_dc T_m(cos phi_d), and
    the moments X^T Y (one BLAS product: call it with BLAS on one thread, see
    `reconstruct.system`); the row is then moment[k, (c, m_lm)] * plm[lm]. The same arithmetic
    as the numpy path of `reconstruct.system` (``_assemble_paper_numpy``).
    """
    n_pix = normals.shape[0]
    n_dir = dirs.shape[1]
    n_ch = weights.shape[2]
    per_pixel = dirs.shape[0] > 1
    K, L = n_cosines, n_bands
    X = np.empty((n_dir, K))
    Y = np.empty((n_dir, L * n_ch))
    for p in range(n_pix):
        nx, ny, nz = normals[p, 0], normals[p, 1], normals[p, 2]
        vx, vy, vz = views[p, 0], views[p, 1], views[p, 2]
        muo = nx * vx + ny * vy + nz * vz
        if muo <= 0.0:
            continue  # plm is 0 there
        so = math.sqrt(max(0.0, 1.0 - muo * muo))
        q = p if per_pixel else 0
        used = 0
        for k in range(n_dir):
            dx, dy, dz = dirs[q, k, 0], dirs[q, k, 1], dirs[q, k, 2]
            mu = nx * dx + ny * dy + nz * dz
            if mu <= 0.0:
                continue  # cos+(theta_i) = 0
            mv = vx * dx + vy * dy + vz * dz
            denom = math.sqrt(max(0.0, 1.0 - mu * mu)) * so
            nu = (mv - mu * muo) / denom if denom > 1e-300 else 1.0
            nu = min(1.0, max(-1.0, nu))
            mc = min(1.0, mu)
            t0, t1 = 1.0, mc
            X[used, 0] = mu
            for i in range(1, K):
                X[used, i] = t1 * mu
                t0, t1 = t1, 2.0 * mc * t1 - t0
            for c in range(n_ch):
                w = weights[q, k, c]
                s0, s1 = 1.0, nu
                Y[used, c * L] = w
                for m in range(1, L):
                    Y[used, c * L + m] = s1 * w
                    s0, s1 = s1, 2.0 * nu * s1 - s0
            used += 1
        if used == 0:
            continue
        mom = np.dot(X[:used].T, Y[:used])  # (K, C L)
        for c in range(n_ch):
            for i in range(K):
                for lm in range(ms.shape[0]):
                    out[c, p, i, lm] = mom[i, c * L + ms[lm]] * plm[p, lm]


@njit(cache=True, nogil=True, boundscheck=False)
def bicubic_lookup(table, g, out):
    """Catmull-Rom interpolation of ``table`` (G, G, C) at node coordinates ``g`` (N, 2) in
    [0, G - 1]^2 into ``out`` (N, C); taps beyond the grid are clamped to its edge."""
    G = table.shape[0]
    n_ch = table.shape[2]
    wa = np.empty(4)
    wb = np.empty(4)
    for p in range(g.shape[0]):
        ga, gb = g[p, 0], g[p, 1]
        a0 = min(math.floor(ga), G - 2)
        b0 = min(math.floor(gb), G - 2)
        for w, t in ((wa, ga - a0), (wb, gb - b0)):
            t2 = t * t
            t3 = t2 * t
            w[0] = 0.5 * (-t3 + 2.0 * t2 - t)
            w[1] = 0.5 * (3.0 * t3 - 5.0 * t2 + 2.0)
            w[2] = 0.5 * (-3.0 * t3 + 4.0 * t2 + t)
            w[3] = 0.5 * (t3 - t2)
        for c in range(n_ch):
            out[p, c] = 0.0
        for da in range(4):
            ia = min(G - 1, max(0, a0 + da - 1))
            for db in range(4):
                ib = min(G - 1, max(0, b0 + db - 1))
                wt = wa[da] * wb[db]
                for c in range(n_ch):
                    out[p, c] += wt * table[ia, ib, c]


# ----------------------------------------------------------------------------------------------
# SpaRSA iterations (reconstruct.sparsa validates, scales and wraps; this is the loop itself)

STOP_MAX_ITER, STOP_GAP, STOP_OBJECTIVE = 0, 1, 2


@njit(cache=True)
def _matvec(M, x):
    return np.dot(M, x)


@njit(cache=True)
def lasso_gap(atb, btb, x, loss, g, lam_w):
    """(primal, relative duality gap) at x; the dual point is the residual scaled into the dual
    feasible set: s = min(1, 1 / max_j |A^T r|_j / lam w_j), dual = s b^T r - s^2 loss."""
    primal = loss + np.dot(lam_w, np.abs(x))
    worst = np.max(np.abs(g) / lam_w) if g.size else 0.0
    s = 1.0 if worst <= 1.0 else 1.0 / worst
    dual = s * (btb - np.dot(atb, x)) - s * s * loss
    if primal <= 0.0:
        return primal, 0.0
    return primal, max(0.0, (primal - dual) / primal)


@njit(cache=True)
def nonneg_lasso_gap(atb, btb, x, loss, g, lam_w):
    """`lasso_gap` of the non-negative lasso (x >= 0): its dual feasible set is one-sided,
    -A^T r <= lam w, so the residual is scaled by s = min(1, 1 / max_j (-A^T r)_j / lam w_j)."""
    primal = loss + np.dot(lam_w, x)
    worst = np.max(-g / lam_w) if g.size else 0.0
    s = 1.0 if worst <= 1.0 else 1.0 / worst
    dual = s * (btb - np.dot(atb, x)) - s * s * loss
    if primal <= 0.0:
        return primal, 0.0
    return primal, max(0.0, (primal - dual) / primal)


@njit(cache=True)
def _gap(nonneg, atb, btb, x, loss, g, lam_w):
    if nonneg:
        return nonneg_lasso_gap(atb, btb, x, loss, g, lam_w)
    return lasso_gap(atb, btb, x, loss, g, lam_w)


@njit(cache=True)
def _lam_top(nonneg, g, lam_w_unit):
    """The smallest lambda at which x = 0 is optimal for gradient g: max |g| / w (max of -g / w
    when x >= 0)."""
    if nonneg:
        return max(0.0, np.max(-g / lam_w_unit))
    return np.max(np.abs(g) / lam_w_unit)


@njit(cache=True)
def _loss(gram, b, atb, btb, x, u):
    """1/2 ||A x - b||^2 from u = A x (matrix) or u = A^T A x (Gram)."""
    if gram:
        return max(0.0, 0.5 * (np.dot(x, u) - 2.0 * np.dot(atb, x) + btb))
    r = u - b
    return 0.5 * np.dot(r, r)


@njit(cache=True)
def _grad(gram, M, b, atb, u):
    """A^T (A x - b)."""
    if gram:
        return u - atb
    return np.dot(u - b, M)


@njit(cache=True)
def sparsa_loop(
    gram, M, b, atb, btb, lam_w_unit, lam_final, dead, z, tol, tol_objective, max_iter,
    continuation, m_nonmonotone, sigma, alpha_min, alpha_max, cont_factor, window, nonneg,
):  # fmt: skip
    """SpaRSA with BB steps, safeguarded non-monotone acceptance and continuation, in the
    column-scaled variables z (modified in place and returned).

    ``gram``: M is A^T A (J, J) (else A (n, J) with b). ``tol_objective < 0``: no objective
    stop. ``nonneg``: x >= 0, the projected soft threshold max(0, v - lam w / alpha) (the
    proximal step of lam w.x plus the indicator of x >= 0). Returns (z, objectives, gaps, nnz per iteration (measured at lam_final), iterations,
    stop code `STOP_*`).
    """
    objs = np.empty(max_iter)
    gaps = np.empty(max_iter)
    nnzs = np.empty(max_iter, dtype=np.int64)
    hist = np.empty(max_iter + 1)  # objectives of the current stage, for the acceptance test
    best = np.empty(max_iter + 1)  # best objective so far in the stage
    u = _matvec(M, z)
    g = _grad(gram, M, b, atb, u)
    z_new, u_new, du = z.copy(), u.copy(), u.copy()
    loss_new = phi_new = 0.0
    iterations = 0
    stop = STOP_MAX_ITER
    lam_k = lam_final
    if continuation:
        lam_k = max(lam_final, cont_factor * _lam_top(nonneg, g, lam_w_unit))
    while True:
        final_stage = lam_k <= lam_final
        stage_tol = tol if final_stage else max(tol, 1e-2)
        obj_tol = -1.0
        if tol_objective > 0:
            obj_tol = tol_objective if final_stage else max(tol_objective, 1e-3)
        lw = lam_k * lam_w_unit
        lw_final = lam_final * lam_w_unit
        alpha = 1.0
        loss = _loss(gram, b, atb, btb, z, u)
        phi = loss + np.dot(lw, np.abs(z))
        hist[0] = phi
        n_hist = 1
        best[0] = phi
        n_best = 1
        prev_phi = phi
        while iterations < max_iter:
            ref = hist[max(0, n_hist - m_nonmonotone) : n_hist].max()
            while True:
                v = z - g / alpha
                if nonneg:
                    z_new = np.maximum(v - lw / alpha, 0.0)
                else:
                    z_new = np.sign(v) * np.maximum(np.abs(v) - lw / alpha, 0.0)
                z_new[dead] = 0.0
                dz = z_new - z
                dz2 = np.dot(dz, dz)
                if dz2 == 0.0:
                    break
                du = _matvec(M, dz)
                u_new = u + du
                loss_new = _loss(gram, b, atb, btb, z_new, u_new)
                phi_new = loss_new + np.dot(lw, np.abs(z_new))
                if phi_new <= ref - 0.5 * sigma * alpha * dz2:
                    break
                alpha = min(alpha_max, 2.0 * alpha)
                if alpha >= alpha_max:
                    break
            iterations += 1
            if dz2 == 0.0:
                quad = 0.0
            else:
                quad = np.dot(du, du) if not gram else np.dot(dz, du)
                z, u, phi, loss = z_new, u_new, phi_new, loss_new
            g = _grad(gram, M, b, atb, u)
            hist[n_hist] = phi
            n_hist += 1
            if dz2 > 0.0:
                alpha = min(alpha_max, max(alpha_min, quad / dz2))
            primal, rel_gap = _gap(nonneg, atb, btb, z, loss, g, lw)
            k = iterations - 1
            if final_stage:
                objs[k], gaps[k] = primal, rel_gap
            else:  # the history is measured at the final lambda in every stage
                objs[k], gaps[k] = _gap(nonneg, atb, btb, z, loss, g, lw_final)
            nnzs[k] = np.count_nonzero(z)
            if rel_gap <= stage_tol:
                stop = STOP_GAP
                break
            if dz2 == 0.0 or abs(prev_phi - phi) <= 1e-15 * max(abs(phi), 1e-300):
                stop = STOP_OBJECTIVE
                break
            best[n_best] = min(best[n_best - 1], phi)
            n_best += 1
            if (
                obj_tol > 0
                and n_best > window
                and best[n_best - window - 1] - best[n_best - 1] <= obj_tol * abs(best[n_best - 1])
            ):
                stop = STOP_OBJECTIVE
                break
            prev_phi = phi
        if final_stage or iterations >= max_iter:
            if iterations >= max_iter and not (
                final_stage and (stop == STOP_GAP or stop == STOP_OBJECTIVE)
            ):
                stop = STOP_MAX_ITER
            break
        lam_k = max(lam_final, cont_factor * min(lam_k, _lam_top(nonneg, g, lam_w_unit)))
        stop = STOP_MAX_ITER
    return z, objs[:iterations], gaps[:iterations], nnzs[:iterations], iterations, stop


__all__ = [
    "STOP_GAP",
    "STOP_MAX_ITER",
    "STOP_OBJECTIVE",
    "bicubic_lookup",
    "halfdiff_rows",
    "halfdiff_rows_into",
    "lasso_gap",
    "nonneg_lasso_gap",
    "paper_rows",
    "sparsa_loop",
]
